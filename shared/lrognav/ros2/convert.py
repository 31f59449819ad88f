"""Our messages in ROS 2 form and back, as CDR bytes through rosbags' type stores.

Consumes lrognav messages (``lrognav.messages``) and CDR payloads; produces the CDR payloads of
the standard ROS 2 messages (nav_msgs/Odometry, tf2_msgs/TFMessage, sensor_msgs/Image and
CameraInfo, nav_msgs/OccupancyGrid, geometry_msgs/PoseStamped, std_msgs/String) and, the other
way, VelocityCommand and TaskGoal from geometry_msgs/Twist and std_msgs/String. rosbags does the
serialisation (4-byte little-endian encapsulation header + classic CDR, as Fast-CDR writes it);
nothing here writes CDR by hand.

Frames (REP 103 / REP 105): our world is x east, y north, z up, yaw counter-clockwise from +x,
which is ROS's ENU convention, so the odometry frame (``odom``) is our world frame unchanged and
``base_link`` is the robot's body with x forward, y left, z up at floor height. The camera is
level at ``camera_height_m`` above ``base_link``, and its images are in the optical frame
(z forward, x right, y down). The semantic map is built from the frames' odometry poses, so its
grid lies in the odometry frame too.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from functools import cache
from typing import Any

import numpy as np
from rosbags.typesys import Stores, get_typestore

from lrognav import messages as m
from lrognav.categories import GIBSON_OBJECTS
from lrognav.errors import LrognavError
from lrognav.mapping.projection import pinhole_from_hfov
from lrognav.ros2.wire import Distro

TWIST = "geometry_msgs/msg/Twist"
ODOMETRY = "nav_msgs/msg/Odometry"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
IMAGE = "sensor_msgs/msg/Image"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
OCCUPANCY_GRID = "nav_msgs/msg/OccupancyGrid"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
STRING = "std_msgs/msg/String"

# OccupancyGrid cell values (nav_msgs: probability 0..100, -1 unknown).
CELL_FREE = 0
CELL_OCCUPIED = 100
CELL_UNKNOWN = -1
# Map channels are probabilities (or value x 255 for uint8 maps); above half counts.
_CHANNEL_THRESHOLD = 0.5

# base_link -> optical frame: optical x = -y_body, y = -z_body, z = x_body (REP 103).
OPTICAL_ROTATION_XYZW = (-0.5, 0.5, -0.5, 0.5)

_STORES = {Distro.HUMBLE: Stores.ROS2_HUMBLE, Distro.JAZZY: Stores.ROS2_JAZZY}


class CdrError(LrognavError, ValueError):
    """A payload that is not a valid CDR serialisation of the expected type."""


@dataclass(frozen=True)
class Frames:
    """The TF frame ids the bridge stamps (REP 105 names by default)."""

    odom: str = "odom"
    base: str = "base_link"
    camera: str = "camera_color_optical_frame"
    map: str = "odom"  # the grid is in odometry coordinates (see the module docstring)


@cache
def _store(distro: Distro) -> Any:
    return get_typestore(_STORES[Distro(distro)])


class RosCodec:
    """CDR for one distribution's standard messages (rosbags' built-in type store)."""

    def __init__(self, distro: Distro = Distro.JAZZY) -> None:
        self.distro = Distro(distro)
        self.store = _store(self.distro)
        self.t = self.store.types

    def type_hash(self, ros_type: str) -> str:
        """The REP-2016 RIHS01 hash of a type (what Jazzy keys and tokens carry)."""
        return self.store.hash_rihs01(ros_type)

    def encode(self, msg: Any) -> bytes:
        return bytes(self.store.serialize_cdr(msg, msg.__msgtype__))

    def decode(self, payload: bytes, ros_type: str) -> Any:
        """Deserialise, or raise :class:`CdrError` for anything that is not ``ros_type``."""
        if len(payload) < 4 or payload[0] != 0 or payload[1] not in (0, 1):
            raise CdrError(f"{ros_type}: no CDR encapsulation header in {len(payload)} bytes")
        try:
            msg = self.store.deserialize_cdr(payload, ros_type)
        except Exception as exc:  # rosbags raises struct, index, unicode and value errors
            raise CdrError(f"{ros_type}: {type(exc).__name__}: {exc}") from None
        # rosbags reads what it needs and ignores the rest; more than alignment padding left
        # over means the payload was something else.
        if len(self.store.serialize_cdr(msg, ros_type)) + 8 < len(payload):
            raise CdrError(f"{ros_type}: {len(payload)} bytes is more than the message holds")
        return msg

    # ---- builders -----------------------------------------------------------------------------
    def header(self, stamp_ns: int, frame_id: str) -> Any:
        sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
        t = self.t
        return t["std_msgs/msg/Header"](
            stamp=t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec), frame_id=frame_id
        )

    def _vector(self, x: float = 0.0, y: float = 0.0, z: float = 0.0) -> Any:
        return self.t["geometry_msgs/msg/Vector3"](x=float(x), y=float(y), z=float(z))

    def _quaternion(self, x: float, y: float, z: float, w: float) -> Any:
        return self.t["geometry_msgs/msg/Quaternion"](x=x, y=y, z=z, w=w)

    def _yaw(self, yaw_rad: float) -> Any:
        return self._quaternion(0.0, 0.0, math.sin(yaw_rad / 2.0), math.cos(yaw_rad / 2.0))

    def _pose(self, x_m: float, y_m: float, yaw_rad: float, z_m: float = 0.0) -> Any:
        point = self.t["geometry_msgs/msg/Point"](x=float(x_m), y=float(y_m), z=float(z_m))
        return self.t["geometry_msgs/msg/Pose"](position=point, orientation=self._yaw(yaw_rad))

    def _transform(self, stamp_ns: int, parent: str, child: str, xyz: tuple, xyzw: tuple) -> Any:
        t = self.t
        return t["geometry_msgs/msg/TransformStamped"](
            header=self.header(stamp_ns, parent),
            child_frame_id=child,
            transform=t["geometry_msgs/msg/Transform"](
                translation=self._vector(*xyz), rotation=self._quaternion(*xyzw)
            ),
        )

    # ---- lrognav -> ROS ---------------------------------------------------------------------
    def odometry(self, odom: m.Odometry, frames: Frames = Frames()) -> Any:
        """nav_msgs/Odometry: the pose in ``odom``, the twist in ``base_link``. Covariances stay
        zero: the sources give none (a zero matrix is what "unknown" looks like to most tools)."""
        p = odom.pose
        t = self.t
        return t[ODOMETRY](
            header=self.header(odom.stamp_ns, frames.odom),
            child_frame_id=frames.base,
            pose=t["geometry_msgs/msg/PoseWithCovariance"](
                pose=self._pose(p.x_m, p.y_m, p.yaw_rad), covariance=np.zeros(36)
            ),
            twist=t["geometry_msgs/msg/TwistWithCovariance"](
                twist=t[TWIST](
                    linear=self._vector(odom.linear_mps), angular=self._vector(z=odom.angular_radps)
                ),
                covariance=np.zeros(36),
            ),
        )

    def odometry_tf(self, odom: m.Odometry, frames: Frames = Frames()) -> Any:
        """tf2_msgs/TFMessage with odom -> base_link."""
        p = odom.pose
        yaw = self._yaw(p.yaw_rad)
        tf = self._transform(
            odom.stamp_ns,
            frames.odom,
            frames.base,
            (p.x_m, p.y_m, 0.0),
            (yaw.x, yaw.y, yaw.z, yaw.w),
        )
        return self.t[TF_MESSAGE](transforms=[tf])

    def camera_tf(self, frame: m.RgbdFrame, frames: Frames = Frames()) -> Any:
        """tf2_msgs/TFMessage with base_link -> the camera's optical frame."""
        tf = self._transform(
            frame.stamp_ns,
            frames.base,
            frames.camera,
            (0.0, 0.0, frame.camera_height_m),
            OPTICAL_ROTATION_XYZW,
        )
        return self.t[TF_MESSAGE](transforms=[tf])

    def color_image(self, frame: m.RgbdFrame, frames: Frames = Frames()) -> Any:
        h, w, _ = frame.rgb.shape
        return self.t[IMAGE](
            header=self.header(frame.stamp_ns, frames.camera),
            height=h,
            width=w,
            encoding="rgb8",
            is_bigendian=0,
            step=3 * w,
            data=np.ascontiguousarray(frame.rgb).reshape(-1),
        )

    def depth_image(self, frame: m.RgbdFrame, frames: Frames = Frames()) -> Any:
        """REP 118 depth: 32FC1 metres along the optical axis; our 0 ("no reading") is NaN."""
        depth = np.where(frame.depth_m > 0, frame.depth_m, np.float32(np.nan)).astype("<f4")
        h, w = depth.shape
        return self.t[IMAGE](
            header=self.header(frame.stamp_ns, frames.camera),
            height=h,
            width=w,
            encoding="32FC1",
            is_bigendian=0,
            step=4 * w,
            data=depth.reshape(-1).view(np.uint8),
        )

    def camera_info(self, frame: m.RgbdFrame, frames: Frames = Frames()) -> Any:
        """sensor_msgs/CameraInfo of the (undistorted, pinhole) camera. Without intrinsics in the
        frame they come from ``hfov_rad`` with square pixels and the principal point at the
        image centre, in pixel-index coordinates (pixel centres at integers, as ROS and
        ``lrognav.mapping.projection`` both count)."""
        h, w, _ = frame.rgb.shape
        if frame.intrinsics is not None:
            k = frame.intrinsics
            fx, fy, cx, cy = k.fx_px, k.fy_px, k.cx_px, k.cy_px
        else:
            fx, cx, cy = pinhole_from_hfov(w, h, frame.hfov_rad, tan=math.tan)
            fy = fx
        t = self.t
        return t[CAMERA_INFO](
            header=self.header(frame.stamp_ns, frames.camera),
            height=h,
            width=w,
            distortion_model="plumb_bob",
            d=np.zeros(5),
            k=np.array([fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0]),
            r=np.eye(3).reshape(-1),
            p=np.array([fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0]),
            binning_x=0,
            binning_y=0,
            roi=t["sensor_msgs/msg/RegionOfInterest"](
                x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
            ),
        )

    def occupancy_grid(self, smap: m.SemanticMap, frames: Frames = Frames()) -> Any:
        """nav_msgs/OccupancyGrid from the obstacle and explored channels: obstacle 100,
        explored and free 0, never seen -1. Row r, column c of our grid is ROS's cell
        (x = c, y = r): both count rows along +y from the origin corner, so no flip."""
        names = list(smap.channel_names)
        try:
            obstacle = _channel(smap, names.index("obstacle"))
            explored = _channel(smap, names.index("explored"))
        except ValueError:
            raise ValueError(
                f"the map has no obstacle/explored channels (it has {', '.join(names)})"
            ) from None
        cells = np.full(obstacle.shape, CELL_UNKNOWN, dtype=np.int8)
        cells[explored] = CELL_FREE
        cells[obstacle] = CELL_OCCUPIED
        rows, cols = cells.shape
        t = self.t
        return t[OCCUPANCY_GRID](
            header=self.header(smap.stamp_ns, frames.map),
            info=t["nav_msgs/msg/MapMetaData"](
                map_load_time=self.header(smap.stamp_ns, "").stamp,
                resolution=float(smap.resolution_m),
                width=cols,
                height=rows,
                origin=self._pose(smap.origin_x_m, smap.origin_y_m, 0.0),
            ),
            data=cells.reshape(-1),
        )

    def goal_pose(self, goal: m.LongTermGoal, frames: Frames = Frames()) -> Any:
        """geometry_msgs/PoseStamped at the goal's world position (no heading: identity)."""
        return self.t[POSE_STAMPED](
            header=self.header(goal.stamp_ns, frames.map), pose=self._pose(goal.x_m, goal.y_m, 0.0)
        )

    def status_string(self, status: m.EpisodeStatus) -> Any:
        """std_msgs/String holding the episode status as JSON (our field names and units)."""
        return self.t[STRING](data=json.dumps(status.model_dump(mode="json"), sort_keys=True))

    # ---- ROS -> lrognav -------------------------------------------------------------------------
    def velocity_command(self, payload: bytes, seq: int = 0) -> m.VelocityCommand:
        """geometry_msgs/Twist in base_link -> VelocityCommand (linear.x, angular.z). A
        differential base cannot follow the other four components, so they are ignored."""
        twist = self.decode(payload, TWIST)
        try:
            return m.VelocityCommand(
                seq=seq, linear_mps=twist.linear.x, angular_radps=twist.angular.z
            )
        except ValueError as exc:  # NaN or infinite speeds
            raise CdrError(f"{TWIST}: {exc}") from None

    def task_goal(self, payload: bytes, seq: int = 0) -> m.TaskGoal:
        """std_msgs/String holding an object category (``chair``, ``couch``, ...)."""
        text = self.decode(payload, STRING).data.strip()
        if text not in GIBSON_OBJECTS:
            raise CdrError(
                f"unknown target category {text!r}; expected one of {', '.join(GIBSON_OBJECTS)}"
            )
        return m.TaskGoal(seq=seq, target=text)


def _channel(smap: m.SemanticMap, index: int) -> np.ndarray:
    layer = smap.channels[index]
    if layer.dtype == np.uint8:
        return layer > int(_CHANNEL_THRESHOLD * 255)
    return np.asarray(layer, dtype=np.float32) > _CHANNEL_THRESHOLD
