"""The ROS 2 bridge process (``python -m services.ros2_bridge``, ``lrognav-ros2-bridge``); see
README.md.

Consumes ``sensor/odom``, ``sensor/rgbd``, ``map/semantic``, ``goal/long_term`` and
``episode/status`` from the bus, and ``/cmd_vel`` and ``/lrognav/target`` from ROS 2 nodes on
rmw_zenoh; produces the ROS 2 topics (``lrognav.ros2.bridge.TOPICS``) and ``cmd/vel`` and
``task/goal``. The node and each endpoint hold rmw_zenoh liveliness tokens, so ``ros2 node
list`` and ``ros2 topic list`` show them. The bridge only forwards: it never repeats a velocity
command, so when ROS stops sending, the base's watchdog stops the base. A ROS sample with a bad
attachment, malformed CDR or an impossible value is counted by reason, logged and dropped.
"""

from __future__ import annotations

import collections
import math
import os
import time
from dataclasses import dataclass, field
from typing import Literal, NoReturn

from lrognav import messages as m
from lrognav.errors import LrognavError
from lrognav.ros2 import bridge as b
from lrognav.ros2.convert import CdrError, Frames, RosCodec
from lrognav.ros2.wire import (
    PUBLISHER_KIND,
    Attachment,
    AttachmentError,
    Distro,
    History,
    RosNode,
    check_domain_id,
    check_namespace,
    check_node_name,
    parse_qos_overrides,
)
from lrognav.topics import topic
from lrognav.transport.bus import RawSample
from lrognav.transport.rmw_zenoh import RmwPublisher, declare_tokens, session_zid
from lrognav.transport.service import DEFAULT_QUEUE_LENGTH, Service, service_main

NAME = "ros2_bridge"
REPORT_PERIOD_S = 30.0
# With no /lrognav/map subscriber, how old the transient-local map cache may get.
MAP_CACHE_PERIOD_S = 1.0


@dataclass(frozen=True)
class Ros2BridgeConfig:
    """Show the stack to ROS 2 nodes on rmw_zenoh, and take /cmd_vel and a target from them."""

    distro: Literal["humble", "jazzy"] = field(
        default="jazzy", metadata={"help": "rmw_zenoh key form: humble (no type hash) or jazzy"}
    )
    domain_id: int | None = field(
        default=None, metadata={"help": "ROS domain id (default $ROS_DOMAIN_ID, else 0)"}
    )
    namespace: str = field(default="/", metadata={"help": "ROS namespace of the node and topics"})
    node_name: str = field(default="lrognav_bridge", metadata={"help": "ROS node name"})
    qos: tuple[str, ...] = field(
        default=(),
        metadata={
            "help": "per-topic QoS, e.g. camera/color/image_raw=sensor_data,odom=best_effort/10"
        },
    )
    odom_frame: str = field(default="odom", metadata={"help": "odometry frame id"})
    base_frame: str = field(default="base_link", metadata={"help": "robot body frame id"})
    camera_frame: str = field(
        default="camera_color_optical_frame", metadata={"help": "camera optical frame id"}
    )
    map_frame: str = field(
        default="odom", metadata={"help": "frame of /lrognav/map and /lrognav/goal"}
    )

    def __post_init__(self) -> None:
        if self.domain_id is not None:
            check_domain_id(self.domain_id)
        check_namespace(self.namespace)
        check_node_name(self.node_name)
        b.endpoints(  # validates the overrides against the topic table (any zid will do)
            RosNode(Distro(self.distro), 0, self.namespace, self.node_name, "0"),
            RosCodec(Distro(self.distro)),
            parse_qos_overrides(self.qos),
        )

    def resolved_domain_id(self) -> int:
        if self.domain_id is not None:
            return self.domain_id
        text = os.environ.get("ROS_DOMAIN_ID", "").strip()
        try:
            return check_domain_id(int(text)) if text else 0
        except ValueError:
            raise ValueError(f"ROS_DOMAIN_ID={text!r} is not a domain id in 0..232") from None


class RejectedSample(LrognavError, ValueError):
    """A ROS sample the bridge dropped (the details are in the message)."""

    reason = "rejected"


class BadAttachment(RejectedSample):
    reason = "attachment"


class BadPayload(RejectedSample):
    """Malformed CDR, or a value the stack cannot take (a NaN speed, an unknown category)."""

    reason = "payload"


class Ros2Bridge:
    """Every handler runs on the service's spin thread."""

    def __init__(self, cfg: Ros2BridgeConfig, svc: Service) -> None:
        self.cfg = cfg
        self.svc = svc
        bus = svc.bus
        assert bus is not None
        self.codec = RosCodec(Distro(cfg.distro))
        self.frames = Frames(cfg.odom_frame, cfg.base_frame, cfg.camera_frame, cfg.map_frame)
        self.node = RosNode(
            Distro(cfg.distro),
            cfg.resolved_domain_id(),
            cfg.namespace,
            cfg.node_name,
            session_zid(bus),
        )
        self.endpoints = b.endpoints(self.node, self.codec, parse_qos_overrides(cfg.qos))
        self.rejected: collections.Counter[str] = collections.Counter()
        self._cmd_seq = 0
        self._target_seq = 0
        self._camera_height_m: float | None = None  # the last one sent on /tf_static
        self._map_held: m.SemanticMap | None = None  # not yet in the map's cache
        self._map_sent_s = -math.inf
        self.pubs = {
            name: RmwPublisher(bus, ep)
            for name, ep in self.endpoints.items()
            if ep.kind == PUBLISHER_KIND
        }
        for name, handler in ((b.CMD_VEL.name, self.on_cmd_vel), (b.TARGET.name, self.on_target)):
            ep = self.endpoints[name]
            keep_last = ep.qos.history == History.KEEP_LAST and ep.qos.depth > 0
            depth = ep.qos.depth if keep_last else DEFAULT_QUEUE_LENGTH
            svc.subscribe_raw(ep.key, handler, queue_length=depth)
        self._cmd_vel = svc.publisher(topic("cmd/vel"))
        self._task = svc.publisher(topic("task/goal"))
        svc.subscribe(topic("sensor/odom"), self.on_odom, latest=True)
        svc.subscribe(topic("sensor/rgbd"), self.on_rgbd, latest=True)
        svc.subscribe(topic("map/semantic"), self.on_map, latest=True)
        svc.subscribe(topic("goal/long_term"), self.on_goal)
        svc.subscribe(topic("episode/status"), self.on_status)
        svc.every(REPORT_PERIOD_S, self.report_rejections)
        svc.every(MAP_CACHE_PERIOD_S, self.flush_map)
        self._reported = 0
        # Tokens last: a ROS tool that sees the node can subscribe at once and get data.
        tokens = [self.node.token, *(ep.token for ep in self.endpoints.values())]
        self._tokens = declare_tokens(bus, tokens)
        svc.log.info(
            "ROS 2 node %s%s%s on domain %d (%s keys); /cmd_vel key %s",
            cfg.namespace.rstrip("/"),
            "/",
            cfg.node_name,
            self.node.domain_id,
            cfg.distro,
            self.endpoints[b.CMD_VEL.name].key,
        )

    def _put(self, ros_topic: b.RosTopic, msg: object) -> None:
        self.pubs[ros_topic.name].put(self.codec.encode(msg))

    def _wanted(self, ros_topic: b.RosTopic) -> bool:
        return self.pubs[ros_topic.name].has_subscribers()

    # ---- lrognav -> ROS ---------------------------------------------------------------------
    def on_odom(self, msg: m.Odometry) -> None:
        self._put(b.ODOM, self.codec.odometry(msg, self.frames))
        self._put(b.TF, self.codec.odometry_tf(msg, self.frames))

    def on_rgbd(self, msg: m.RgbdFrame) -> None:
        # Images are megabytes of CDR: build them only for a subscriber.
        if self._wanted(b.COLOR):
            self._put(b.COLOR, self.codec.color_image(msg, self.frames))
        if self._wanted(b.DEPTH):
            self._put(b.DEPTH, self.codec.depth_image(msg, self.frames))
        self._put(b.CAMERA_INFO, self.codec.camera_info(msg, self.frames))
        # The camera is fixed on the body: /tf_static, once (and again only if the height in the
        # frames changes), kept in the publisher's cache for late joiners, as tf2's static
        # broadcaster does. Sending it on /tf too would give tf2 one frame as both.
        if msg.camera_height_m != self._camera_height_m:
            self._put(b.TF_STATIC, self.codec.camera_tf(msg, self.frames))
            self._camera_height_m = msg.camera_height_m

    def on_map(self, msg: m.SemanticMap) -> None:
        """Every map while someone subscribes. With nobody there, a transient-local map (the
        default) still goes into the publisher's cache for a late RViz, but at most every
        ``MAP_CACHE_PERIOD_S`` (a 480-cell grid is about 7 ms to build and 230 kB, at the map's
        10 Hz); ``flush_map`` sends the last one held back, so once the maps stop the cache
        holds the last map."""
        if self._wanted(b.MAP):
            self._send_map(msg)
        elif self.pubs[b.MAP.name].latched:
            self._map_held = msg
            if time.monotonic() - self._map_sent_s >= MAP_CACHE_PERIOD_S:
                self._send_map(msg)

    def _send_map(self, msg: m.SemanticMap) -> None:
        self._put(b.MAP, self.codec.occupancy_grid(msg, self.frames))
        self._map_sent_s = time.monotonic()
        self._map_held = None

    def flush_map(self) -> None:
        if self._map_held is not None:
            self._send_map(self._map_held)

    def on_goal(self, msg: m.LongTermGoal) -> None:
        self._put(b.GOAL, self.codec.goal_pose(msg, self.frames))

    def on_status(self, msg: m.EpisodeStatus) -> None:
        self._put(b.STATUS, self.codec.status_string(msg))

    def report_rejections(self) -> None:
        """One line with the totals by topic and reason, when something new was rejected."""
        total = sum(self.rejected.values())
        if total != self._reported:
            self._reported = total
            summary = ", ".join(f"{k}={v}" for k, v in sorted(self.rejected.items()))
            self.svc.log.warning("ROS samples rejected so far: %s", summary)

    # ---- ROS -> lrognav -----------------------------------------------------------------------
    def _reject(self, what: str, error: type[RejectedSample], exc: Exception) -> NoReturn:
        """Count, then raise for the service's rate-limited log (one line per kind of error)
        and its handler_errors counter."""
        self.rejected[f"{what}:{error.reason}"] += 1
        raise error(f"{what}: {error.reason}: {exc}") from None

    def _check_attachment(self, what: str, sample: RawSample) -> None:
        try:
            Attachment.decode(sample.attachment)
        except AttachmentError as exc:
            # rmw_zenoh's own subscribers drop such samples too.
            self._reject(what, BadAttachment, exc)

    def on_cmd_vel(self, sample: RawSample) -> None:
        self._check_attachment(b.CMD_VEL.name, sample)
        try:
            cmd = self.codec.velocity_command(sample.payload, seq=self._cmd_seq)
        except CdrError as exc:
            self._reject(b.CMD_VEL.name, BadPayload, exc)
        self._cmd_vel.put(cmd)
        self._cmd_seq += 1

    def on_target(self, sample: RawSample) -> None:
        self._check_attachment(b.TARGET.name, sample)
        try:
            goal = self.codec.task_goal(sample.payload, seq=self._target_seq)
        except CdrError as exc:
            self._reject(b.TARGET.name, BadPayload, exc)
        self._task.put(goal)
        self._target_seq += 1
        self.svc.log.info("target from ROS: %s", goal.target)


def build(cfg: Ros2BridgeConfig, svc: Service) -> Ros2Bridge:
    return Ros2Bridge(cfg, svc)


def main(argv: list[str] | None = None) -> int:
    return service_main(NAME, Ros2BridgeConfig, build, argv)
