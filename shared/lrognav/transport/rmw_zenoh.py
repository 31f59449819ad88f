"""The Zenoh side of speaking rmw_zenoh: publishers that attach what ROS 2 subscribers require,
and the liveliness tokens that put a node and its endpoints in the ROS graph.

Consumes an open :class:`~lrognav.transport.bus.Bus` and the endpoints ``lrognav.ros2.wire``
names; produces Zenoh publishers and tokens. Samples from ROS arrive through the ordinary raw
subscriptions (:meth:`Service.subscribe_raw`), whose :class:`RawSample` carries the attachment.

QoS on Zenoh as rmw_zenoh maps it (``rmw_publisher_data.cpp``): reliable or best-effort
delivery, congestion control BLOCK only for KEEP_ALL + RELIABLE (a slow ROS subscriber must not
stall the bridge otherwise). TRANSIENT_LOCAL is a zenoh-ext AdvancedPublisher with a cache of
``depth`` samples and publisher detection, plus sporadic 500 ms heartbeats for sample-miss
detection when reliable: an rmw_zenoh transient-local subscription (an AdvancedSubscriber with
history and late-publisher detection) queries that cache when it starts, so a late joiner gets
the last ``depth`` samples.
"""

from __future__ import annotations

import logging
import time
from typing import Any

import zenoh
import zenoh.ext as zext

from lrognav.ros2.wire import Attachment, Durability, Endpoint, History, Reliability
from lrognav.transport.bus import Bus

log = logging.getLogger("lrognav.rmw_zenoh")

# rmw_zenoh's SAMPLE_MISS_DETECTION_HEARTBEAT_PERIOD for a reliable transient-local publisher.
MISS_DETECTION_HEARTBEAT_S = 0.5


def session_zid(bus: Bus) -> str:
    """The session id as Zenoh prints it (what rmw_zenoh puts in its tokens)."""
    return str(bus.session.zid())


class RmwPublisher:
    """Puts CDR payloads on one endpoint's data key with a fresh rmw_zenoh attachment each."""

    def __init__(self, bus: Bus, endpoint: Endpoint) -> None:
        self.endpoint = endpoint
        self.key = endpoint.key
        self.messages = 0
        self.bytes = 0
        self._seq = 0
        qos = endpoint.qos
        block = qos.history == History.KEEP_ALL and qos.reliability == Reliability.RELIABLE
        reliable = qos.reliability == Reliability.RELIABLE
        options: dict[str, Any] = {
            "congestion_control": (
                zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP
            ),
            "reliability": (
                zenoh.Reliability.RELIABLE if reliable else zenoh.Reliability.BEST_EFFORT
            ),
        }
        self.latched = qos.durability == Durability.TRANSIENT_LOCAL
        if self.latched:
            # KEEP_ALL has no depth; its cache keeps rmw_zenoh's default depth.
            depth = qos.depth if qos.history == History.KEEP_LAST and qos.depth > 0 else 42
            miss = zext.MissDetectionConfig(sporadic_heartbeat=MISS_DETECTION_HEARTBEAT_S)
            self._pub: Any = zext.declare_advanced_publisher(
                bus.session,
                endpoint.key,
                cache=zext.CacheConfig(depth),
                publisher_detection=True,
                sample_miss_detection=miss if reliable else None,
                **options,
            )
            # An AdvancedPublisher has no matching status; a plain publisher on the same key,
            # which never puts, says whether a subscriber is there now.
            self._matching: Any = bus.session.declare_publisher(endpoint.key)
        else:
            self._pub = bus.session.declare_publisher(endpoint.key, **options)
            self._matching = self._pub

    def put(self, payload: bytes) -> int:
        """Send one CDR payload (header included); returns its size in bytes."""
        self._seq += 1  # rmw_zenoh counts from 1
        attachment = Attachment(self._seq, time.time_ns(), self.endpoint.gid).encode()
        self._pub.put(payload, attachment=attachment)
        self.messages += 1
        self.bytes += len(payload)
        return len(payload)

    def has_subscribers(self) -> bool:
        """Whether any subscriber matches now (so large messages need not be built for nobody;
        a transient-local publisher's cache is for subscribers to come, see ``latched``)."""
        return bool(self._matching.matching_status.matching)

    def undeclare(self) -> None:
        if self._matching is not self._pub:
            self._matching.undeclare()
        self._pub.undeclare()


def declare_tokens(bus: Bus, tokens: list[str]) -> list[Any]:
    """Declare liveliness tokens (node first, as rmw_zenoh does); keep the handles alive."""
    return [bus.declare_token(token) for token in tokens]
