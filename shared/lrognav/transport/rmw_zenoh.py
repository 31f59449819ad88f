"""The Zenoh side of speaking rmw_zenoh: publishers that attach what ROS 2 subscribers require,
and the liveliness tokens that put a node and its endpoints in the ROS graph.

Consumes an open :class:`~lrognav.transport.bus.Bus` and the endpoints ``lrognav.ros2.wire``
names; produces Zenoh publishers and tokens. Samples from ROS arrive through the ordinary raw
subscriptions (:meth:`Service.subscribe_raw`), whose :class:`RawSample` carries the attachment.

QoS on Zenoh as rmw_zenoh maps it: reliable or best-effort delivery, congestion control BLOCK
only for KEEP_ALL + RELIABLE (a slow ROS subscriber must not stall the bridge otherwise).
TRANSIENT_LOCAL is advertised in the token but not served: late joiners get the next sample.
"""

from __future__ import annotations

import logging
import time
from typing import Any

import zenoh

from lrognav.ros2.wire import Attachment, Durability, Endpoint, History, Reliability
from lrognav.transport.bus import Bus

log = logging.getLogger("lrognav.rmw_zenoh")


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
        if qos.durability == Durability.TRANSIENT_LOCAL:
            log.warning("%s: transient_local is advertised but not served", endpoint.topic)
        self._pub = bus.session.declare_publisher(
            endpoint.key,
            congestion_control=(
                zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP
            ),
            reliability=(
                zenoh.Reliability.RELIABLE
                if qos.reliability == Reliability.RELIABLE
                else zenoh.Reliability.BEST_EFFORT
            ),
        )

    def put(self, payload: bytes) -> int:
        """Send one CDR payload (header included); returns its size in bytes."""
        self._seq += 1  # rmw_zenoh counts from 1
        attachment = Attachment(self._seq, time.time_ns(), self.endpoint.gid).encode()
        self._pub.put(payload, attachment=attachment)
        self.messages += 1
        self.bytes += len(payload)
        return len(payload)

    def has_subscribers(self) -> bool:
        """Whether any subscriber matches now (so large messages need not be built for nobody)."""
        return bool(self._pub.matching_status.matching)

    def undeclare(self) -> None:
        self._pub.undeclare()


def declare_tokens(bus: Bus, tokens: list[str]) -> list[Any]:
    """Declare liveliness tokens (node first, as rmw_zenoh does); keep the handles alive."""
    return [bus.declare_token(token) for token in tokens]
