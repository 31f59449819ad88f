"""The ROS 2 bridge end to end, seen by an independent client.

The client is what a ROS 2 node on rmw_zenoh does, written with ``zenoh`` and ``rosbags`` alone:
it spells the rmw_zenoh keys by hand, builds attachments with zenoh-ext's serialiser and decodes
CDR with its own rosbags type store. No lrognav code touches what it sends or reads; the stack
behind the bridge (sim, perception, mapper; or the Kobuki service over a pty) is the real one.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time

import pytest
import xxhash
import zenoh
import zenoh.ext as zext
from rosbags.typesys import Stores, get_typestore

from tests.bus.helpers import ROOT, LineReader, child_env, endpoint, wait_for

H_ODOM = "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0"
H_GRID = "RIHS01_8d348150c12913a31ee0ec170fbf25089e4745d17035792a1ba94d6f0bc0cfc7"
H_IMAGE = "RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47"
H_STRING = "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
H_TF = "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087"
ODOM_T = "nav_msgs::msg::dds_::Odometry_"
TWIST_T = "geometry_msgs::msg::dds_::Twist_"
WATCHDOG_S = 0.5


def _start(port: int, module: str, *args: str) -> tuple[subprocess.Popen, LineReader]:
    proc = subprocess.Popen(
        [sys.executable, "-m", module, *args],
        cwd=ROOT,
        env=child_env(port),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    return proc, LineReader(proc.stdout)


def _stop(procs) -> None:
    for proc, _ in procs:
        proc.send_signal(signal.SIGTERM)
    for proc, out in procs:
        assert proc.wait(timeout=20) == 0, out.text()[-3000:]


class RosClient:
    """A bare rmw_zenoh participant: a Zenoh client session, rosbags for CDR."""

    def __init__(self, port: int, store: Stores) -> None:
        conf = zenoh.Config()
        conf.insert_json5("mode", '"client"')
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("connect/endpoints", json.dumps([endpoint(port)]))
        self.session = zenoh.open(conf)
        self.ts = get_typestore(store)
        self.samples: dict[str, list[tuple[int, bytes, object]]] = {}
        self._subs = []
        self._lock = threading.Lock()

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        self.session.close()

    def tokens(self, domain: int) -> list[str]:
        replies = self.session.liveliness().get(f"@ros2_lv/{domain}/**", timeout=2.0)
        return sorted(str(r.ok.key_expr) for r in replies if r.ok is not None)

    def subscribe(self, key: str, ros_type: str) -> list[tuple[int, bytes, object]]:
        got: list[tuple[int, bytes, object]] = []

        def on_sample(sample: zenoh.Sample) -> None:
            msg = self.ts.deserialize_cdr(sample.payload.to_bytes(), ros_type)
            attachment = sample.attachment.to_bytes() if sample.attachment else b""
            with self._lock:
                got.append((time.time_ns(), attachment, msg))

        self._subs.append(self.session.declare_subscriber(key, on_sample))
        return got

    def twist(self, linear_x: float, angular_z: float) -> bytes:
        t = self.ts.types
        v = t["geometry_msgs/msg/Vector3"]
        msg = t["geometry_msgs/msg/Twist"](
            linear=v(x=linear_x, y=0.0, z=0.0), angular=v(x=0.0, y=0.0, z=angular_z)
        )
        return bytes(self.ts.serialize_cdr(msg, "geometry_msgs/msg/Twist"))


def _attachment(seq: int, gid: bytes) -> bytes:
    return zext.z_serialize((zext.Int64(seq), zext.Int64(time.time_ns()), gid)).to_bytes()


def _check_attachments(samples, token: str) -> None:
    """33 bytes each: rising sequence numbers from 1, stamps near now, the token's GID."""
    gid = xxhash.xxh3_128_intdigest(token.encode()).to_bytes(16, "little")
    seqs = []
    for arrival_ns, att, _ in samples:
        seq, stamp_ns, their_gid = zext.z_deserialize(
            tuple[zext.Int64, zext.Int64, bytes], zenoh.ZBytes(att)
        )
        assert len(att) == 33 and their_gid == gid
        assert abs(arrival_ns - stamp_ns) < 5e9
        seqs.append(seq)
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs) and seqs[0] >= 1


# ---- sim -> ROS: odometry, the map and the camera -------------------------------------------


def test_a_ros_client_sees_odometry_map_and_camera_while_the_sim_runs(router, port):
    procs = [
        _start(
            port,
            "services.sim",
            *("--house", "procedural:1", "--width", "160", "--height", "120"),
            *("--lockstep", "false", "--rate-hz", "5", "--n-episodes", "1"),
        ),
        _start(port, "services.perception"),
        _start(port, "services.mapper", "--lockstep", "false", "--map-size-cells", "160"),
        _start(port, "services.ros2_bridge"),
    ]
    client = RosClient(port, Stores.ROS2_JAZZY)
    try:
        wait_for(
            lambda: any(t.endswith("/NN/%/%/lrognav_bridge") for t in client.tokens(0)),
            timeout_s=20,
            what="the bridge node in the ROS graph",
        )
        tokens = client.tokens(0)
        odom_tokens = [t for t in tokens if f"/MP/%/%/lrognav_bridge/%odom/{ODOM_T}/" in t]
        assert odom_tokens == [
            t for t in tokens if t.endswith(f"/%odom/{ODOM_T}/{H_ODOM}/::,:,:,:,,")
        ]
        assert any("/MS/%/%/lrognav_bridge/%cmd_vel/" + TWIST_T in t for t in tokens)

        odom = client.subscribe(f"0/odom/{ODOM_T}/{H_ODOM}", "nav_msgs/msg/Odometry")
        grids = client.subscribe(
            f"0/lrognav/map/nav_msgs::msg::dds_::OccupancyGrid_/{H_GRID}",
            "nav_msgs/msg/OccupancyGrid",
        )
        statuses = client.subscribe(
            f"0/lrognav/status/std_msgs::msg::dds_::String_/{H_STRING}", "std_msgs/msg/String"
        )
        tfs = client.subscribe(
            f"0/tf/tf2_msgs::msg::dds_::TFMessage_/{H_TF}", "tf2_msgs/msg/TFMessage"
        )
        images = client.subscribe(
            f"0/camera/color/image_raw/sensor_msgs::msg::dds_::Image_/{H_IMAGE}",
            "sensor_msgs/msg/Image",
        )
        wait_for(lambda: len(odom) >= 3, timeout_s=60, what="/odom")
        wait_for(lambda: grids and images, timeout_s=30, what="/lrognav/map and the image")
        wait_for(lambda: statuses, timeout_s=10, what="/lrognav/status")
        assert json.loads(statuses[-1][2].data)["phase"] == "running"
        pairs = {(t.header.frame_id, t.child_frame_id) for _, _, m in tfs for t in m.transforms}
        assert pairs == {("odom", "base_link")}  # the camera's transform is on /tf_static

        msg = odom[-1][2]
        assert (msg.header.frame_id, msg.child_frame_id) == ("odom", "base_link")
        q = msg.pose.pose.orientation
        assert q.x == 0.0 and q.y == 0.0 and abs(q.z**2 + q.w**2 - 1.0) < 1e-9
        _check_attachments(odom[:3], odom_tokens[0])

        grid = grids[-1][2]
        assert grid.header.frame_id == "odom"
        assert (grid.info.width, grid.info.height) == (160, 160)
        assert abs(grid.info.resolution - 0.05) < 1e-6
        values = set(grid.data.tolist())
        assert {-1, 0} <= values <= {-1, 0, 100}  # the sim's first views show free floor
        image = images[-1][2]
        assert (image.height, image.width, image.encoding) == (120, 160, "rgb8")
        assert image.data.size == 120 * 160 * 3
    finally:
        client.close()
        _stop(procs)


# ---- ROS -> the base: /cmd_vel through the Kobuki service's watchdog ------------------------


@pytest.fixture
def kobuki_and_bridge(router, port):
    from lrognav.kobuki.virtual import VirtualKobuki  # the robot, not the client

    with VirtualKobuki() as vk:
        procs = [
            _start(
                port,
                "services.kobuki",
                *("--device", vk.device_path, "--cmd-timeout-ms", str(int(WATCHDOG_S * 1e3))),
            ),
            # Humble key form, a namespace and a domain: the other half of the golden tests.
            _start(
                port,
                "services.ros2_bridge",
                *("--distro", "humble", "--domain-id", "5", "--namespace", "/robot1"),
            ),
        ]
        client = RosClient(port, Stores.ROS2_HUMBLE)
        try:
            wait_for(
                lambda: any(t.endswith("/NN/%/%robot1/lrognav_bridge") for t in client.tokens(5)),
                timeout_s=20,
                what="the bridge node in the ROS graph",
            )
            procs[0][1].wait_for("Kobuki hardware", timeout_s=20)
            yield vk, client, procs
        finally:
            client.close()
            _stop(procs)
        assert not vk.moving


CMD_VEL_KEY = f"5/robot1/cmd_vel/{TWIST_T}/TypeHashNotSupported"
ODOM_KEY = f"5/robot1/odom/{ODOM_T}/TypeHashNotSupported"


def test_cmd_vel_from_ros_moves_the_base_and_the_watchdog_stops_it(kobuki_and_bridge):
    vk, client, _ = kobuki_and_bridge
    odom = client.subscribe(ODOM_KEY, "nav_msgs/msg/Odometry")
    wait_for(lambda: len(odom) > 5, what="/robot1/odom")
    assert odom[-1][2].pose.pose.position.x == 0.0
    pub = client.session.declare_publisher(CMD_VEL_KEY)
    wait_for(lambda: pub.matching_status.matching, what="the bridge's /cmd_vel subscription")
    gid = bytes(range(16))
    last_cmd_ns = 0
    for seq in range(1, 16):  # 1.5 s at 10 Hz, as teleop_twist_keyboard repeats a key
        pub.put(client.twist(0.2, 0.0), attachment=_attachment(seq, gid))
        last_cmd_ns = time.time_ns()
        time.sleep(0.1)
    wait_for(
        lambda: odom[-1][2].pose.pose.position.x > 0.2 and odom[-1][2].twist.twist.linear.x == 0.0,
        timeout_s=3,
        what="the base to stop",
    )
    # The stop as the ROS client sees it: the first /odom after the last Twist at zero speed.
    first_still = next(
        msg
        for _, _, msg in list(odom)
        if msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec > last_cmd_ns
        and msg.twist.twist.linear.x == 0.0
    )
    stamp_ns = first_still.header.stamp.sec * 10**9 + first_still.header.stamp.nanosec
    stop_s = (stamp_ns - last_cmd_ns) / 1e9
    print(f"/odom reports zero speed {stop_s * 1e3:.0f} ms after the last /cmd_vel")
    # The watchdog (0.5 s) plus a feedback period and the speed estimate; the lower bound shows
    # the bridge repeats nothing and stops nothing early.
    assert WATCHDOG_S - 0.05 < stop_s < WATCHDOG_S + 0.2
    # 1.5 s of commands, plus the half second the watchdog lets the last one run.
    assert vk.pose.x_m == pytest.approx(0.2 * 2.0, abs=0.06)
    assert not vk.moving


def test_bad_samples_on_cmd_vel_never_move_the_base(kobuki_and_bridge, port):
    vk, client, procs = kobuki_and_bridge
    pub = client.session.declare_publisher(CMD_VEL_KEY)
    wait_for(lambda: pub.matching_status.matching, what="the bridge's /cmd_vel subscription")
    good = client.twist(0.3, 0.0)
    gid = bytes(16)
    bad = [
        (good, None),  # no attachment: rmw_zenoh drops these too
        (good, b"sequence_number=1"),  # the pre-release key/value form
        (good, zext.z_serialize([1, 2, 3]).to_bytes()),  # int32s, not the 33-byte form
        (good[:-3], _attachment(1, gid)),  # truncated CDR
        (b"\x07\x07\x00\x00" + good[4:], _attachment(2, gid)),  # not a CDR header
        (client.twist(float("nan"), 0.0), _attachment(3, gid)),
        (client.twist(float("inf"), 0.0), _attachment(4, gid)),
        (b"", _attachment(5, gid)),
    ]
    for _ in range(3):
        for payload, attachment in bad:
            if attachment is None:
                pub.put(payload)
            else:
                pub.put(payload, attachment=attachment)
            time.sleep(0.005)  # within the subscription's KEEP_LAST depth: none is dropped
    time.sleep(0.7)
    assert not vk.moving
    assert vk.pose.x_m == pytest.approx(0.0, abs=1e-4)
    # Every one counted (the service's handler_errors on the /cmd_vel key), none dropped unseen.
    from lrognav.transport.bus import Bus
    from lrognav.transport.service import fetch_stats
    from tests.bus.helpers import client_config

    with Bus(client_config(port)) as bus:
        (stats,) = fetch_stats(bus, "robot0", "ros2_bridge")
    (counters,) = [c for c in stats.topics if c.key == CMD_VEL_KEY]
    assert (counters.messages, counters.handler_errors, counters.dropped) == (24, 24, 0)
    bridge_out = procs[1][1]
    bridge_out.wait_for("cmd_vel: attachment")
    bridge_out.wait_for("cmd_vel: payload")
    # Still alive and still listening: a good sample after the junk moves the base.
    pub.put(good, attachment=_attachment(100, gid))
    wait_for(lambda: vk.moving, timeout_s=3, what="the base to move on a good Twist")


def test_a_target_category_from_ros_becomes_the_task_goal(kobuki_and_bridge, port):
    from lrognav import messages as m
    from lrognav.topics import topic
    from lrognav.transport.bus import Bus
    from tests.bus.helpers import client_config

    _, client, _ = kobuki_and_bridge
    key = "5/robot1/lrognav/target/std_msgs::msg::dds_::String_/TypeHashNotSupported"
    pub = client.session.declare_publisher(key)
    wait_for(lambda: pub.matching_status.matching, what="the bridge's target subscription")
    with Bus(client_config(port)) as bus:
        goals: list[m.TaskGoal] = []
        bus.subscribe(topic("task/goal"), lambda msg, _: goals.append(msg))
        time.sleep(0.3)  # let the subscription reach the router
        ts = client.ts
        for seq, text in enumerate(["unicorn", "chair"], start=1):
            msg = ts.types["std_msgs/msg/String"](data=text)
            payload = bytes(ts.serialize_cdr(msg, "std_msgs/msg/String"))
            pub.put(payload, attachment=_attachment(seq, bytes(16)))
        wait_for(lambda: goals, what="task/goal")
        time.sleep(0.2)
        assert [g.target for g in goals] == ["chair"]  # the unknown category was dropped
