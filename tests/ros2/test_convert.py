"""CDR round trips through rosbags for every message the bridge emits, the spec's byte layouts,
the frame conventions (REP 103/105), and what happens to bad input from ROS.

Every payload we build is read back with a type store of its own (``get_typestore`` here, not
the codec's), so the check does not go through the code that wrote it.
"""

from __future__ import annotations

import json
import math
import random

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from lrognav import messages as m
from lrognav.categories import ONLINE_MAP_CHANNELS
from lrognav.ros2.convert import (
    CELL_FREE,
    CELL_OCCUPIED,
    CELL_UNKNOWN,
    CdrError,
    Frames,
    RosCodec,
)
from lrognav.ros2.wire import Distro

STAMP_NS = 1_700_000_123_456_789_012
STORES = {Distro.HUMBLE: Stores.ROS2_HUMBLE, Distro.JAZZY: Stores.ROS2_JAZZY}


@pytest.fixture(params=list(Distro), ids=str)
def pair(request):
    """(our codec, an independent rosbags store) for one distribution."""
    return RosCodec(request.param), get_typestore(STORES[request.param])


def _read(store, payload: bytes, ros_type: str):
    assert payload[:4] == b"\x00\x01\x00\x00"  # CDR little-endian encapsulation
    return store.deserialize_cdr(payload, ros_type)


def _stamp(header) -> int:
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


def _frame(h: int = 4, w: int = 6, seed: int = 0, **kw) -> m.RgbdFrame:
    rng = np.random.default_rng(seed)
    depth = rng.uniform(0.5, 5.0, (h, w)).astype(np.float32)
    depth[0, 0] = 0.0  # no reading
    return m.RgbdFrame(
        stamp_ns=STAMP_NS,
        rgb=rng.integers(0, 256, (h, w, 3), dtype=np.uint8),
        depth_m=depth,
        hfov_rad=math.radians(79),
        camera_height_m=0.88,
        pose=m.Pose2D(x_m=1.0, y_m=2.0, yaw_rad=0.3),
        **kw,
    )


def _rotate(q, v):
    """Rotate vector v by quaternion q = (x, y, z, w) (Hamilton, active)."""
    x, y, z, w = q
    u = np.array([x, y, z])
    v = np.asarray(v, dtype=float)
    return 2 * u.dot(v) * u + (w * w - u.dot(u)) * v + 2 * w * np.cross(u, v)


# ---- the spec's byte layouts (§C.3) -------------------------------------------------------


def test_twist_bytes_match_the_spec():
    store = get_typestore(Stores.ROS2_JAZZY)
    t = store.types
    payload = bytes(
        store.serialize_cdr(
            t["geometry_msgs/msg/Twist"](
                linear=t["geometry_msgs/msg/Vector3"](x=0.2, y=0.0, z=0.0),
                angular=t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.5),
            ),
            "geometry_msgs/msg/Twist",
        )
    )
    spec = bytes.fromhex("00010000 9a9999999999c93f" + "00" * 32 + "000000000000e03f")
    assert payload == spec
    cmd = RosCodec().velocity_command(spec)
    assert (cmd.linear_mps, cmd.angular_radps) == (0.2, 0.5)


def test_odometry_is_724_bytes_with_odom_and_base_link():
    odom = m.Odometry(pose=m.Pose2D(x_m=0, y_m=0, yaw_rad=0))
    codec = RosCodec()
    assert len(codec.encode(codec.odometry(odom))) == 724


def test_image_bytes_match_the_spec_example():
    frame = m.RgbdFrame(
        stamp_ns=1_000_000_002,  # sec 1, nanosec 2
        rgb=np.arange(18, dtype=np.uint8).reshape(2, 3, 3),
        depth_m=np.ones((2, 3), np.float32),
        hfov_rad=1.0,
        camera_height_m=1.0,
        pose=m.Pose2D(x_m=0, y_m=0, yaw_rad=0),
    )
    codec = RosCodec()
    payload = codec.encode(codec.color_image(frame, Frames(camera="cam")))
    fields = [
        "00010000",  # encapsulation
        "01000000 02000000",  # stamp
        "04000000 63616d00",  # frame_id "cam"
        "02000000 03000000",  # height, width
        "05000000 7267623800",  # encoding "rgb8"
        "00 0000",  # is_bigendian, padding to 4
        "09000000 12000000",  # step, data length
    ]
    spec = bytes.fromhex(" ".join(fields)) + bytes(range(18))
    assert payload == spec
    assert len(payload) == 66


# ---- round trips, lrognav -> ROS ------------------------------------------------------------


def test_odometry_and_tf_round_trip(pair):
    codec, store = pair
    odom = m.Odometry(
        stamp_ns=STAMP_NS,
        pose=m.Pose2D(x_m=1.5, y_m=-2.25, yaw_rad=2.0),
        linear_mps=0.3,
        angular_radps=-0.4,
    )
    ros = _read(store, codec.encode(codec.odometry(odom)), "nav_msgs/msg/Odometry")
    assert _stamp(ros.header) == STAMP_NS
    assert (ros.header.frame_id, ros.child_frame_id) == ("odom", "base_link")
    p, q = ros.pose.pose.position, ros.pose.pose.orientation
    assert (p.x, p.y, p.z) == (1.5, -2.25, 0.0)
    # REP 103: yaw about +z, counter-clockwise from +x (east); the body's x axis points along it.
    heading = _rotate((q.x, q.y, q.z, q.w), (1.0, 0.0, 0.0))
    assert heading == pytest.approx([math.cos(2.0), math.sin(2.0), 0.0])
    assert ros.twist.twist.linear.x == 0.3 and ros.twist.twist.angular.z == -0.4
    assert ros.twist.twist.linear.y == 0.0 and ros.twist.twist.angular.x == 0.0
    assert ros.pose.covariance.shape == (36,)

    tf = _read(store, codec.encode(codec.odometry_tf(odom)), "tf2_msgs/msg/TFMessage")
    (t,) = tf.transforms
    assert (t.header.frame_id, t.child_frame_id) == ("odom", "base_link")
    assert _stamp(t.header) == STAMP_NS
    assert (t.transform.translation.x, t.transform.translation.y) == (1.5, -2.25)
    r = t.transform.rotation
    assert (r.x, r.y, r.z, r.w) == (q.x, q.y, q.z, q.w)


def test_camera_images_info_and_tf_round_trip(pair):
    codec, store = pair
    frame = _frame()
    color = _read(store, codec.encode(codec.color_image(frame)), "sensor_msgs/msg/Image")
    assert (color.height, color.width, color.encoding, color.step) == (4, 6, "rgb8", 18)
    assert color.header.frame_id == "camera_color_optical_frame"
    assert _stamp(color.header) == STAMP_NS
    np.testing.assert_array_equal(color.data.reshape(4, 6, 3), frame.rgb)

    depth = _read(store, codec.encode(codec.depth_image(frame)), "sensor_msgs/msg/Image")
    assert (depth.encoding, depth.step, depth.is_bigendian) == ("32FC1", 24, 0)
    metres = depth.data.view("<f4").reshape(4, 6)
    assert math.isnan(metres[0, 0])  # 0 (no reading) travels as NaN (REP 118)
    np.testing.assert_array_equal(metres.ravel()[1:], frame.depth_m.ravel()[1:])

    info = _read(store, codec.encode(codec.camera_info(frame)), "sensor_msgs/msg/CameraInfo")
    f = 3.0 / math.tan(math.radians(79) / 2)
    assert info.k == pytest.approx([f, 0, 2.5, 0, f, 1.5, 0, 0, 1])
    assert info.p[[0, 2, 5, 6, 10]] == pytest.approx([f, 2.5, f, 1.5, 1.0])
    assert (info.height, info.width, info.distortion_model) == (4, 6, "plumb_bob")
    given = _frame(intrinsics=m.CameraIntrinsics(fx_px=5.0, fy_px=6.0, cx_px=2.0, cy_px=1.0))
    info = _read(store, codec.encode(codec.camera_info(given)), "sensor_msgs/msg/CameraInfo")
    assert info.k == pytest.approx([5, 0, 2, 0, 6, 1, 0, 0, 1])

    tf = _read(store, codec.encode(codec.camera_tf(frame)), "tf2_msgs/msg/TFMessage")
    (t,) = tf.transforms
    assert (t.header.frame_id, t.child_frame_id) == ("base_link", "camera_color_optical_frame")
    assert t.transform.translation.z == 0.88
    r = t.transform.rotation
    q = (r.x, r.y, r.z, r.w)
    # Optical axes (REP 103 "_optical"): z looks forward, x right, y down.
    assert _rotate(q, (0, 0, 1)) == pytest.approx([1, 0, 0])
    assert _rotate(q, (1, 0, 0)) == pytest.approx([0, -1, 0])
    assert _rotate(q, (0, 1, 0)) == pytest.approx([0, 0, -1])


@pytest.mark.parametrize("dtype", ["uint8", "float32"])
def test_occupancy_grid_round_trip_puts_cells_where_ros_looks(pair, dtype):
    codec, store = pair
    rows, cols, res = 30, 40, 0.05
    channels = np.zeros((len(ONLINE_MAP_CHANNELS), rows, cols), np.float32)
    channels[1, 5:20, 3:30] = 1.0  # explored
    channels[0, 12, 7] = 1.0  # one obstacle cell, at row 12 (y), column 7 (x)
    channels[0, 25, 35] = 1.0  # an obstacle outside the explored area still counts
    if dtype == "uint8":
        channels = (channels * 255).astype(np.uint8)
    smap = m.SemanticMap(
        stamp_ns=STAMP_NS,
        channels=channels,
        channel_names=ONLINE_MAP_CHANNELS,
        resolution_m=res,
        origin_x_m=-1.0,
        origin_y_m=-0.5,
        agent_pose=m.Pose2D(x_m=0, y_m=0, yaw_rad=0),
        agent_row=0,
        agent_col=0,
    )
    grid = _read(store, codec.encode(codec.occupancy_grid(smap)), "nav_msgs/msg/OccupancyGrid")
    assert grid.header.frame_id == "odom"
    assert (grid.info.width, grid.info.height) == (cols, rows)
    assert grid.info.resolution == pytest.approx(res)  # float32 on the wire
    assert (grid.info.origin.position.x, grid.info.origin.position.y) == (-1.0, -0.5)
    assert grid.info.origin.orientation.w == 1.0

    def cell_at(x_m: float, y_m: float) -> int:  # nav_msgs: row-major from the origin corner
        i = int((x_m - grid.info.origin.position.x) / grid.info.resolution)
        j = int((y_m - grid.info.origin.position.y) / grid.info.resolution)
        return int(grid.data[j * grid.info.width + i])

    # The centre of our cell [row, col] is origin + ((col, row) + 0.5) * resolution.
    assert cell_at(-1.0 + 7.5 * res, -0.5 + 12.5 * res) == CELL_OCCUPIED
    assert cell_at(-1.0 + 35.5 * res, -0.5 + 25.5 * res) == CELL_OCCUPIED
    assert cell_at(-1.0 + 8.5 * res, -0.5 + 12.5 * res) == CELL_FREE
    assert cell_at(-1.0 + 1.5 * res, -0.5 + 1.5 * res) == CELL_UNKNOWN
    counts = {v: int((grid.data == v).sum()) for v in (CELL_OCCUPIED, CELL_FREE, CELL_UNKNOWN)}
    assert counts == {
        CELL_OCCUPIED: 2,
        CELL_FREE: 15 * 27 - 1,
        CELL_UNKNOWN: rows * cols - 15 * 27 - 1,
    }


def test_goal_and_status_round_trip(pair):
    codec, store = pair
    goal = m.LongTermGoal(
        stamp_ns=STAMP_NS,
        row=3,
        col=4,
        x_m=2.5,
        y_m=-1.0,
        source=m.GoalSource.PREDICTOR,
        target="chair",
    )
    pose = _read(
        store,
        codec.encode(codec.goal_pose(goal, Frames(map="map"))),
        "geometry_msgs/msg/PoseStamped",
    )
    assert pose.header.frame_id == "map" and _stamp(pose.header) == STAMP_NS
    assert (pose.pose.position.x, pose.pose.position.y, pose.pose.orientation.w) == (2.5, -1.0, 1.0)

    status = m.EpisodeStatus(
        episode_id="e1",
        house="procedural:0",
        target="bed",
        phase=m.EpisodePhase.RUNNING,
        step=3,
        max_steps=500,
    )
    text = _read(store, codec.encode(codec.status_string(status)), "std_msgs/msg/String").data
    assert m.EpisodeStatus.model_validate(json.loads(text)) == status


# ---- ROS -> lrognav, and bad input ----------------------------------------------------------


def _twist(store, lx=0.0, az=0.0, **other) -> bytes:
    t = store.types
    v = t["geometry_msgs/msg/Vector3"]
    msg = t["geometry_msgs/msg/Twist"](
        linear=v(x=lx, y=other.get("ly", 0.0), z=0.0), angular=v(x=0.0, y=0.0, z=az)
    )
    return bytes(store.serialize_cdr(msg, "geometry_msgs/msg/Twist"))


def _string(store, text: str) -> bytes:
    return bytes(
        store.serialize_cdr(store.types["std_msgs/msg/String"](data=text), "std_msgs/msg/String")
    )


def test_twist_and_target_from_ros(pair):
    codec, store = pair
    cmd = codec.velocity_command(_twist(store, 0.25, -0.75, ly=9.0), seq=4)
    assert (cmd.linear_mps, cmd.angular_radps, cmd.seq) == (0.25, -0.75, 4)
    assert codec.task_goal(_string(store, "chair")).target == "chair"
    with pytest.raises(CdrError, match="unknown target"):
        codec.task_goal(_string(store, "unicorn"))


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_twist_is_refused(bad):
    store = get_typestore(Stores.ROS2_JAZZY)
    with pytest.raises(CdrError):
        RosCodec().velocity_command(_twist(store, bad, 0.0))
    with pytest.raises(CdrError):
        RosCodec().velocity_command(_twist(store, 0.0, bad))


def test_malformed_cdr_is_refused_with_cdr_error_only():
    store = get_typestore(Stores.ROS2_JAZZY)
    codec = RosCodec()
    good = _twist(store, 0.3, 0.1)
    odom = codec.encode(codec.odometry(m.Odometry(pose=m.Pose2D(x_m=0, y_m=0, yaw_rad=0))))
    for payload in (
        b"",
        good[:4],
        good[:-1],  # truncated
        b"\x00\x01\x00\x00" + b"\x01",  # empty-message form, but Twist is not empty
        b"\x07\x07\x00\x00" + good[4:],  # not a CDR encapsulation
        _string(store, "hello"),  # another type's payload
        odom,  # a longer type whose first 48 bytes would parse as a Twist
    ):
        with pytest.raises(CdrError):
            codec.velocity_command(payload)
    rng = random.Random(12)
    for _ in range(500):
        junk = bytearray(good if rng.random() < 0.5 else _string(store, "chair"))
        i = rng.randrange(len(junk))
        junk[i : i + rng.randint(1, 6)] = rng.randbytes(rng.randint(0, 6))
        for decode in (codec.velocity_command, codec.task_goal):
            try:
                decode(bytes(junk))
            except CdrError:
                pass  # anything else is a bug: it would escape the bridge's handler
