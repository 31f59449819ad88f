"""What the ROS 2 bridge advertises: its topics, their types and default QoS, and the node's
endpoints in rmw_zenoh form.

Consumes a :class:`~lrognav.ros2.wire.RosNode` (distribution, domain, namespace, session id) and
per-topic QoS overrides; produces one :class:`~lrognav.ros2.wire.Endpoint` per topic, with the
data key, liveliness token and GID. Topic names are relative, so the node's namespace applies
to all of them (``/robot1/odom``, ``/robot1/tf``), as Nav2's multi-robot setups expect.
"""

from __future__ import annotations

from dataclasses import dataclass

from lrognav.ros2 import convert as c
from lrognav.ros2.wire import (
    DEFAULT_QOS,
    LATCHED_QOS,
    PUBLISHER_KIND,
    SUBSCRIPTION_KIND,
    Endpoint,
    QoS,
    RosNode,
)


@dataclass(frozen=True)
class RosTopic:
    name: str  # relative to the node's namespace
    ros_type: str
    kind: str  # PUBLISHER_KIND or SUBSCRIPTION_KIND
    source: str  # the lrognav topic it comes from or goes to
    description: str
    qos: QoS = DEFAULT_QOS


ODOM = RosTopic(
    "odom", c.ODOMETRY, PUBLISHER_KIND, "sensor/odom", "pose in odom, twist in base_link"
)
TF = RosTopic(
    "tf",
    c.TF_MESSAGE,
    PUBLISHER_KIND,
    "sensor/odom",
    "odom -> base_link, with each odometry sample",
)
COLOR = RosTopic("camera/color/image_raw", c.IMAGE, PUBLISHER_KIND, "sensor/rgbd", "rgb8 image")
DEPTH = RosTopic(
    "camera/depth/image_raw",
    c.IMAGE,
    PUBLISHER_KIND,
    "sensor/rgbd",
    "32FC1 depth in metres along the optical axis, NaN where there is no reading (REP 118)",
)
CAMERA_INFO = RosTopic(
    "camera/color/camera_info",
    c.CAMERA_INFO,
    PUBLISHER_KIND,
    "sensor/rgbd",
    "pinhole intrinsics of both images (they share the optical frame)",
)
MAP = RosTopic(
    "lrognav/map",
    c.OCCUPANCY_GRID,
    PUBLISHER_KIND,
    "map/semantic",
    "obstacle 100, explored 0, unknown -1, in the odometry frame; the last one kept",
    LATCHED_QOS,
)
GOAL = RosTopic(
    "lrognav/goal", c.POSE_STAMPED, PUBLISHER_KIND, "goal/long_term", "the long-term goal"
)
STATUS = RosTopic(
    "lrognav/status", c.STRING, PUBLISHER_KIND, "episode/status", "episode status as JSON"
)
CMD_VEL = RosTopic(
    "cmd_vel",
    c.TWIST,
    SUBSCRIPTION_KIND,
    "cmd/vel",
    "linear.x and angular.z in base_link; the base's watchdog stops it when they stop",
)
TARGET = RosTopic(
    "lrognav/target", c.STRING, SUBSCRIPTION_KIND, "task/goal", "object category to find"
)

TF_STATIC = RosTopic(
    "tf_static",
    c.TF_MESSAGE,
    PUBLISHER_KIND,
    "sensor/rgbd",
    "base_link -> camera, sent when it first appears or changes; the last one kept",
    LATCHED_QOS,
)

# Entity ids follow this order; /tf_static came last, so the older topics kept their ids.
TOPICS: tuple[RosTopic, ...] = (
    ODOM,
    TF,
    COLOR,
    DEPTH,
    CAMERA_INFO,
    MAP,
    GOAL,
    STATUS,
    CMD_VEL,
    TARGET,
    TF_STATIC,
)


def endpoints(
    node: RosNode, codec: c.RosCodec, qos_overrides: dict[str, QoS] | None = None
) -> dict[str, Endpoint]:
    """Every bridge topic's endpoint, by relative name. Entity ids follow the node's, in table
    order, as rmw_zenoh's context counts them."""
    overrides = dict(qos_overrides or {})
    unknown = set(overrides) - {t.name for t in TOPICS}
    if unknown:
        known = ", ".join(t.name for t in TOPICS)
        raise ValueError(f"QoS override for unknown topic(s) {sorted(unknown)}; known: {known}")
    out = {}
    for i, t in enumerate(TOPICS, start=node.node_id + 1):
        out[t.name] = node.endpoint(
            i, t.kind, t.name, t.ros_type, codec.type_hash(t.ros_type), overrides.get(t.name, t.qos)
        )
    return out
