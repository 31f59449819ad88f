"""A consumer's way back to the whole map: ask the mapper's ``map/keyframe`` queryable.

Consumes a running :class:`~lrognav.transport.service.Service`; produces the mapper's current
map as a keyframe :class:`~lrognav.messages.SemanticMapDelta` (or None, said once per outage),
the ``fetch_keyframe`` that :meth:`lrognav.mapping.delta.MapReceiver.take` calls on a gap.
"""

from __future__ import annotations

import time

from lrognav import codec
from lrognav import messages as m
from lrognav.codec import DecodeError
from lrognav.topics import MAP_KEYFRAME, query_key
from lrognav.transport.service import Service

KEYFRAME_TIMEOUT_S = 2.0
# After a query that got nothing, deltas go on arriving (each a gap until a keyframe): asking
# again for each would block the consumer for KEYFRAME_TIMEOUT_S per delta, so it would fall
# behind and rarely reach the mapper's own periodic keyframe in its queue. Ask at most this often.
RETRY_AFTER_S = 1.0


class KeyframeFetcher:
    """``fetch()`` -> the mapper's whole map now, or None when it does not answer."""

    def __init__(
        self,
        svc: Service,
        timeout_s: float = KEYFRAME_TIMEOUT_S,
        retry_after_s: float = RETRY_AFTER_S,
    ) -> None:
        self.svc = svc
        self.timeout_s = timeout_s
        self.retry_after_s = retry_after_s
        self.failed = False  # the last fetch got nothing (said once until one succeeds)
        self._retry_at = 0.0

    def __call__(self) -> m.SemanticMapDelta | None:
        assert self.svc.bus is not None
        if self.failed and time.monotonic() < self._retry_at:
            return None
        key = query_key(self.svc.bus_config.robot, MAP_KEYFRAME)
        reasons = []
        for _key, payload, encoding, ok in self.svc.bus.get(key, timeout_s=self.timeout_s):
            if not ok:
                reasons.append(payload.decode(errors="replace"))
                continue
            try:
                keyframe = codec.decode(payload, m.SemanticMapDelta, encoding)
            except DecodeError as exc:
                reasons.append(str(exc))
                continue
            assert isinstance(keyframe, m.SemanticMapDelta)
            if keyframe.keyframe:
                if self.failed:
                    self.svc.log.info("map resync: the mapper answers again")
                self.failed = False
                return keyframe
            reasons.append("a reply that is not a keyframe")
        if not self.failed:
            self.svc.log.warning(
                "missed a map delta and the mapper gave no keyframe on %s (%s); "
                "waiting for its next keyframe",
                key,
                "; ".join(reasons) or f"no reply within {self.timeout_s:.1f} s",
            )
        self.failed = True
        self._retry_at = time.monotonic() + self.retry_after_s
        return None
