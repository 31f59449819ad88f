"""The ROS 2 bridge seen by a client we did not write: ``zenoh-ros2-sdk`` (PyPI), an rmw_zenoh
participant with its own keys, liveliness tokens, attachments, type hashes and QoS.

It lists the bridge's topics as ``ros2 topic list`` would, echoes ``/odom`` and drives
``/cmd_vel`` until the virtual Kobuki moves, and joins late to get the static camera transform
from the bridge's cache. The map's late joiner is what rmw_zenoh's transient-local subscription
is, a zenoh-ext AdvancedSubscriber with history and late-publisher detection: the SDK's own
history query spells a nested topic such as ``/lrognav/map`` unmangled, so it finds no
publisher there (nor would it for a native rmw_zenoh one).

The SDK loads message definitions by cloning ROS's interface repositories, which no test can
reach; it reads a local directory first, so a fixture writes the ``.msg`` files there from the
rosbags type store. The SDK then computes the type hashes itself from those files, and a test
checks they are the published ones, so a wrong definition could not pass unseen.
"""

from __future__ import annotations

import math
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh.ext as zext
import zenoh_ros2_sdk as sdk
import zenoh_ros2_sdk.message_registry as sdk_registry
from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.store import Nodetype
from zenoh_ros2_sdk.qos import QosDurability, QosProfile
from zenoh_ros2_sdk.utils import get_type_hash, load_dependencies_recursive

from lrognav import messages as m
from lrognav.topics import topic
from lrognav.transport.bus import Bus
from tests.bus.helpers import client_config, wait_for
from tests.ros2.test_bridge_service import _start, _stop

BRIDGE_TYPES = {
    "/odom": "nav_msgs/msg/Odometry",
    "/tf": "tf2_msgs/msg/TFMessage",
    "/tf_static": "tf2_msgs/msg/TFMessage",
    "/camera/color/image_raw": "sensor_msgs/msg/Image",
    "/camera/depth/image_raw": "sensor_msgs/msg/Image",
    "/camera/color/camera_info": "sensor_msgs/msg/CameraInfo",
    "/lrognav/map": "nav_msgs/msg/OccupancyGrid",
    "/lrognav/goal": "geometry_msgs/msg/PoseStamped",
    "/lrognav/status": "std_msgs/msg/String",
    "/cmd_vel": "geometry_msgs/msg/Twist",
    "/lrognav/target": "std_msgs/msg/String",
}
# What `ros2 interface show` reports for Jazzy (REP 2016), independent of both rosbags and the SDK.
PUBLISHED_HASH = {
    "nav_msgs/msg/Odometry": "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0",
    "nav_msgs/msg/OccupancyGrid": "RIHS01_8d348150c12913a31ee0ec170fbf25089e4745d17035792a1ba94d6f0bc0cfc7",
    "tf2_msgs/msg/TFMessage": "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087",
    "geometry_msgs/msg/Twist": "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a",
}
GRID = "nav_msgs/msg/OccupancyGrid"
WATCHDOG_S = 0.5


def _field_type(spec) -> str:
    kind, rest = spec
    if kind == Nodetype.BASE:
        name, bound = rest
        return f"{name}<={bound}" if bound else name
    if kind == Nodetype.NAME:
        pkg, _, name = rest.split("/")
        return f"{pkg}/{name}"
    inner, size = rest
    if kind == Nodetype.ARRAY:
        return f"{_field_type(inner)}[{size}]"
    return f"{_field_type(inner)}[<={size}]" if size else f"{_field_type(inner)}[]"


def write_msg_files(out: Path, roots) -> None:
    """``<out>/<pkg>/msg/<Type>.msg`` for ``roots`` and every type they contain, as ``.msg`` text
    (constants, then ``type name`` lines), from the Jazzy type store."""
    store = get_typestore(Stores.ROS2_JAZZY)
    todo, done = list(roots), set()
    while todo:
        name = todo.pop()
        if name in done:
            continue
        done.add(name)
        consts, fields = store.fielddefs[name]
        lines = [f"{typ} {cname}={value}" for cname, typ, value in consts]
        for fname, spec in fields:
            lines.append(f"{_field_type(spec)} {fname}")
            while spec[0] in (Nodetype.ARRAY, Nodetype.SEQUENCE):
                spec = spec[1][0]
            if spec[0] == Nodetype.NAME:
                todo.append(spec[1])
        path = out / f"{name}.msg"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text("\n".join(lines) + "\n")


@pytest.fixture
def ros(tmp_path, port, router, monkeypatch):
    """The SDK pointed at this test's router, its registry at a local message directory. The SDK
    keeps one session and one registry per process: both are reset around each test."""
    msgs = tmp_path / "msgs"
    write_msg_files(msgs, sorted(set(BRIDGE_TYPES.values())))
    monkeypatch.setenv("ZENOH_ROS2_SDK_CACHE", str(tmp_path / "cache"))  # never used: local files
    monkeypatch.setenv("ROS_DOMAIN_ID", "0")
    monkeypatch.setattr(sdk_registry, "_registry", None)
    sdk.get_registry(str(msgs))
    sdk.ZenohSession._instance = None
    session = sdk.ZenohSession.get_instance("127.0.0.1", port)
    try:
        yield session
    finally:
        session.session.close()
        sdk.ZenohSession._instance = None


def _stamp_ns(header) -> int:
    return header.stamp.sec * 10**9 + header.stamp.nanosec


def test_the_sdk_computes_the_published_type_hashes(ros):
    registry = sdk.get_registry()
    for ros_type, expected in PUBLISHED_HASH.items():
        text = registry.get_msg_file_path(ros_type).read_text()
        deps = load_dependencies_recursive(ros_type, text, registry)
        assert get_type_hash(ros_type, msg_definition=text, dependencies=deps) == expected


def _frame(stamp_ns: int, camera_height_m: float) -> m.RgbdFrame:
    return m.RgbdFrame(
        stamp_ns=stamp_ns,
        rgb=np.zeros((12, 16, 3), np.uint8),
        depth_m=np.ones((12, 16), np.float32),
        hfov_rad=math.radians(79),
        camera_height_m=camera_height_m,
        pose=m.Pose2D(x_m=0.0, y_m=0.0, yaw_rad=0.0),
    )


def _map(stamp_ns: int, explored_cells: int) -> m.SemanticMap:
    """A 120-cell map whose first ``explored_cells`` cells of row 0 are explored."""
    channels = np.zeros((4, 120, 120), np.uint8)
    channels[1, 0, :explored_cells] = 255
    return m.SemanticMap(
        stamp_ns=stamp_ns,
        channels=channels,
        channel_names=("obstacle", "explored", "agent", "past"),
        resolution_m=0.05,
        origin_x_m=-3.0,
        origin_y_m=-3.0,
        agent_pose=m.Pose2D(x_m=0.0, y_m=0.0, yaw_rad=0.0),
        agent_row=60,
        agent_col=60,
    )


def test_a_late_joiner_gets_the_last_map_and_the_static_camera_transform(ros, port):
    """What RViz (fixed frame ``odom``, a Map display, TF) gets on joining after the fact: the
    last map and the camera's transform from the bridge's transient-local caches. No ROS node
    subscribes before, so the bridge's held-back map path is the one under test: of three maps
    within a second one goes out at once and the last within ``MAP_CACHE_PERIOD_S``."""
    bridge = _start(port, "services.ros2_bridge")
    bus = Bus(client_config(port))
    try:
        bridge[1].wait_for("ROS 2 node", timeout_s=20)
        frames = bus.publisher(topic("sensor/rgbd"))
        maps = bus.publisher(topic("map/semantic"))
        wait_for(lambda: maps.has_subscribers(), timeout_s=10, what="the bridge's map subscription")
        wait_for(
            lambda: frames.has_subscribers(), timeout_s=10, what="the bridge's frame subscription"
        )
        for i in range(3):
            frames.put(_frame(1_000 + i, camera_height_m=0.88))
            maps.put(_map(2_000 + i, explored_cells=10 * (i + 1)))
            time.sleep(0.1)  # the bridge keeps only the newest map and frame it has not handled
        time.sleep(1.5)  # past MAP_CACHE_PERIOD_S: the held-back map is in the cache

        late_static = []
        sub = sdk.ROS2Subscriber(
            "/tf_static",
            "tf2_msgs/msg/TFMessage",
            late_static.append,
            router_port=port,
            qos=QosProfile(durability=QosDurability.TRANSIENT_LOCAL, history_depth=1),
        )
        try:
            # The SDK queries the publishers' caches while it declares the subscription.
            assert len(late_static) == 1
        finally:
            sub.close()
        (tf,) = late_static[0].transforms
        assert (tf.header.frame_id, tf.child_frame_id) == (
            "base_link",
            "camera_color_optical_frame",
        )
        assert tf.transform.translation.z == pytest.approx(0.88)
        assert _stamp_ns(tf.header) == 1_000  # sent once, with the first frame

        late_maps = []
        key = f"0/lrognav/map/nav_msgs::msg::dds_::OccupancyGrid_/{PUBLISHED_HASH[GRID]}"
        late = zext.declare_advanced_subscriber(
            ros.session,
            key,
            lambda sample: late_maps.append(sample.payload.to_bytes()),
            history=zext.HistoryConfig(detect_late_publishers=True, max_samples=1),
        )
        try:
            wait_for(lambda: late_maps, timeout_s=10, what="the cached map")
            time.sleep(0.5)
        finally:
            late.undeclare()
        assert len(late_maps) == 1
        assert sdk.get_message_class(GRID) is not None  # registers it with the SDK's store
        grid = ros.store.deserialize_cdr(late_maps[0], GRID)
        assert _stamp_ns(grid.header) == 2_002
        assert (grid.info.width, grid.info.height) == (120, 120)
        assert (grid.data.reshape(120, 120) == 0).sum() == 30  # explored, not an obstacle
    finally:
        bus.close()
        _stop([bridge])


@pytest.fixture
def kobuki_and_bridge(ros, port):
    from lrognav.kobuki.virtual import VirtualKobuki  # the robot, not the client

    with VirtualKobuki() as vk:
        procs = [
            _start(
                port,
                "services.kobuki",
                *("--device", vk.device_path, "--cmd-timeout-ms", str(int(WATCHDOG_S * 1e3))),
            ),
            _start(port, "services.ros2_bridge"),
        ]
        try:
            procs[0][1].wait_for("Kobuki hardware", timeout_s=20)
            yield vk
        finally:
            _stop(procs)
        assert not vk.moving


def test_the_sdk_lists_the_topics_echoes_odom_and_drives_the_base(kobuki_and_bridge, port):
    vk = kobuki_and_bridge
    # `ros2 topic list -t`: every bridge topic with its type, in the SDK's reading of the tokens.
    topics = dict(sdk.get_topic_names_and_types(router_port=port, timeout=1.0))
    assert {name: topics.get(name) for name in BRIDGE_TYPES} == {
        name: [t] for name, t in BRIDGE_TYPES.items()
    }
    # `ros2 topic info -v`: one publisher, the bridge node, with the QoS its token advertises.
    for name, durability in (("/lrognav/map", "1"), ("/tf_static", "1"), ("/odom", "")):
        info = sdk.get_topic_info(name, router_port=port, timeout=1.0, verbose=True)
        (pub,) = info.publishers
        assert (pub.node_name, pub.node_namespace) == ("lrognav_bridge", "/")
        assert pub.qos.split(":")[1] == durability  # 1: transient local; empty: volatile

    # `ros2 topic echo /odom` and `ros2 topic pub /cmd_vel` as teleop does.
    lock = threading.Lock()
    odom = []

    def on_odom(msg):
        with lock:
            odom.append(msg)

    sub = sdk.ROS2Subscriber("/odom", "nav_msgs/msg/Odometry", on_odom, router_port=port)
    pub = sdk.ROS2Publisher("/cmd_vel", "geometry_msgs/msg/Twist", router_port=port)
    try:
        wait_for(lambda: len(odom) > 3, timeout_s=20, what="/odom from the Kobuki")
        assert odom[-1].pose.pose.position.x == 0.0
        wait_for(
            lambda: pub.pub.matching_status.matching, what="the bridge's /cmd_vel subscription"
        )
        vector = sdk.get_message_class("geometry_msgs/msg/Vector3")
        for _ in range(10):  # 1 s at 10 Hz, as teleop_twist_keyboard repeats a key
            pub.publish(linear=vector(x=0.2, y=0.0, z=0.0), angular=vector(x=0.0, y=0.0, z=0.0))
            time.sleep(0.1)
        wait_for(
            lambda: odom[-1].twist.twist.linear.x == 0.0 and odom[-1].pose.pose.position.x > 0.1,
            timeout_s=3,
            what="the base to move and the watchdog to stop it",
        )
        with lock:
            fastest = max(m.twist.twist.linear.x for m in odom)
        assert fastest == pytest.approx(0.2, abs=0.03)
        # 1 s of commands plus the half second the watchdog lets the last one run.
        assert vk.pose.x_m == pytest.approx(0.2 * 1.5, abs=0.06)
        assert odom[-1].pose.pose.position.x == pytest.approx(vk.pose.x_m, abs=0.02)
    finally:
        pub.close()
        sub.close()
