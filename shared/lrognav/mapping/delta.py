"""The map as per-frame deltas: the mapper's encoder and a consumer's receiver (no Zenoh here).

Consumes the mapper's :class:`~lrognav.mapping.snapshot.MapSnapshot` after each frame (encoder)
or the :class:`~lrognav.messages.SemanticMapDelta` messages of ``map/delta`` (receiver);
produces deltas (the channels and the window a frame changed; a keyframe, the whole map, for a
new map and every ``keyframe_every`` updates) and, on the receiving side, the same snapshot the
mapper holds, bit for bit.

Why: the whole 20 x 480 x 480 map is 4.6 MB per frame; encoding it, copying it through shared
memory and decoding it in two consumers cost more than mapping the frame. One frame changes a
window of at most the 5 m vision range, and in it a few channels.

The receiver never guesses. It applies update ``n`` only on top of update ``n - 1`` of the same
map, takes a keyframe whatever it holds (unless it is an older update of the map it holds), and
calls anything else a gap: then :meth:`MapReceiver.take` asks for the whole map (the service
passes a function that queries the mapper's ``map/keyframe``), so a late joiner or a dropped
message gets a full map, never a wrong one.

Map stamps are names, not ranks: a keyframe of a map other than the one held is a new map,
whatever its stamp, and a delta of another map is a gap. Ranking maps by stamp let one keyframe
stamped in the future (``2**63``, or a map from another robot) make every later map "older",
so every delta after it was ignored until a restart. Now the mapper's own keyframe (fetched on
the next gap, or its next periodic one) replaces any map that came from elsewhere within one
frame, and a late delta of a map already left costs one keyframe query and is STALE.
"""

from __future__ import annotations

from collections.abc import Callable
from enum import StrEnum

import numpy as np

from lrognav import codec
from lrognav import messages as m
from lrognav.categories import ONLINE_MAP_CHANNELS
from lrognav.errors import LrognavError
from lrognav.mapping.snapshot import MAP_SCALE, MapSnapshot, dequantize_map

DEFAULT_KEYFRAME_EVERY = 50
# A keyframe is mostly unmapped cells: deflated it is a few percent of its 4.6 MB (12 ms at
# level 1, once per keyframe_every frames), so a consumer behind a 5 Mbit/s link can resync
# within its query timeout. Deltas stay raw: their windows are small and change every frame.
KEYFRAME_CODECS: dict[str, codec.ArrayCodec] = {"values": codec.ArrayCodec("zlib", level=1)}


class MapDeltaError(LrognavError, ValueError):
    """A map delta that cannot be part of a map a consumer holds (another layout or shape)."""


class Applied(StrEnum):
    APPLIED = "applied"  # the receiver now holds this update
    REPEAT = "repeat"  # it held this update already (a resent frame): nothing changed
    STALE = "stale"  # older than what it holds (a late copy, an older map): ignored
    GAP = "gap"  # an update it cannot apply (one before it is missing): ask for a keyframe


class MapDeltaEncoder:
    """The mapper's side: a mirror of the map as last published, and the next delta of it."""

    def __init__(self, keyframe_every: int = DEFAULT_KEYFRAME_EVERY) -> None:
        if keyframe_every < 1:
            raise ValueError(f"keyframe_every must be at least 1, got {keyframe_every}")
        self.keyframe_every = keyframe_every
        self._mirror: np.ndarray | None = None
        self.map_stamp_ns: int | None = None
        self.update = -1
        self.last: m.SemanticMapDelta | None = None

    def start(self, map_stamp_ns: int) -> None:
        """A new map (a new episode); its first delta is a keyframe."""
        self.map_stamp_ns = map_stamp_ns
        self.update = -1
        self.last = None

    def delta(
        self,
        snapshot: MapSnapshot,
        stamp_ns: int,
        box: tuple[slice, slice] | None = None,
    ) -> m.SemanticMapDelta:
        """The next update: what changed since the last one. ``box`` bounds where the frame may
        have changed the map (the mapper's ``last_update_box``); None compares all of it."""
        if self.map_stamp_ns is None:
            raise RuntimeError("MapDeltaEncoder.delta before start()")
        u8 = snapshot.channels_u8
        self.update += 1
        if (
            self._mirror is None
            or self._mirror.shape != u8.shape
            or self.update % self.keyframe_every == 0
        ):
            self._mirror = np.array(u8, np.uint8, copy=True)
            self.last = self._message(snapshot, stamp_ns, keyframe=True)
            return self.last
        rows, cols = box or (slice(None), slice(None))
        old = self._mirror[:, rows, cols]
        new = u8[:, rows, cols]
        diff = old != new
        changed = np.flatnonzero(diff.reshape(diff.shape[0], -1).any(axis=1))
        if changed.size == 0:
            values = np.zeros((0, 0, 0), np.uint8)
            r0 = c0 = 0
        else:
            any_channel = diff[changed].any(axis=0)
            rr = np.flatnonzero(any_channel.any(axis=1))
            cc = np.flatnonzero(any_channel.any(axis=0))
            window = (slice(rr[0], rr[-1] + 1), slice(cc[0], cc[-1] + 1))
            values = np.ascontiguousarray(new[changed][:, window[0], window[1]])
            # back to whole-map coordinates
            r0 = (rows.start or 0) + int(rr[0])
            c0 = (cols.start or 0) + int(cc[0])
        old[:] = new
        self.last = self._message(
            snapshot, stamp_ns, keyframe=False, values=values, changed=changed, r0=r0, c0=c0
        )
        return self.last

    def keyframe(self) -> m.SemanticMapDelta | None:
        """The current map whole, as of the last update (a consumer's resync); None before the
        first update."""
        last = self.last
        if last is None or self._mirror is None:
            return None
        if last.keyframe:
            return last
        return last.model_copy(
            update={
                "keyframe": True,
                "row0": 0,
                "col0": 0,
                "changed": tuple(range(self._mirror.shape[0])),
                "values": self._mirror.copy(),
            }
        )

    def _message(
        self,
        snapshot: MapSnapshot,
        stamp_ns: int,
        *,
        keyframe: bool,
        values: np.ndarray | None = None,
        changed: np.ndarray | None = None,
        r0: int = 0,
        c0: int = 0,
    ) -> m.SemanticMapDelta:
        assert self._mirror is not None and self.map_stamp_ns is not None
        header = snapshot.to_message(stamp_ns)  # agent cell and pose exactly as a whole map's
        n = self._mirror.shape[0]
        if keyframe:
            # A copy: the mirror changes in place with the next delta, a sent message must not.
            values, changed_t = self._mirror.copy(), tuple(range(n))
        else:
            assert values is not None and changed is not None
            changed_t = tuple(int(c) for c in changed)
        return m.SemanticMapDelta(
            stamp_ns=stamp_ns,
            seq=snapshot.seq,
            map_stamp_ns=self.map_stamp_ns,
            update=self.update,
            keyframe=keyframe,
            map_shape=tuple(int(s) for s in self._mirror.shape),
            channel_names=header.channel_names,
            row0=r0,
            col0=c0,
            changed=changed_t,
            values=values,
            resolution_m=header.resolution_m,
            origin_x_m=header.origin_x_m,
            origin_y_m=header.origin_y_m,
            agent_pose=header.agent_pose,
            agent_row=header.agent_row,
            agent_col=header.agent_col,
        )


class MapReceiver:
    """A consumer's side: the map rebuilt from deltas, as uint8 and dequantised float32."""

    def __init__(self) -> None:
        self._u8: np.ndarray | None = None
        self._f32: np.ndarray | None = None
        self.header: m.SemanticMapDelta | None = None  # the update it holds
        self.resyncs = 0  # keyframes asked for after a gap

    @property
    def position(self) -> tuple[int, int] | None:
        """(map stamp, update) of the map it holds; None before its first keyframe."""
        h = self.header
        return None if h is None else (h.map_stamp_ns, h.update)

    def holds(self, delta: m.SemanticMapDelta) -> bool:
        """Whether the map it holds is the one after ``delta``."""
        return self.position == (delta.map_stamp_ns, delta.update)

    @staticmethod
    def check(delta: m.SemanticMapDelta) -> None:
        """Raise :class:`MapDeltaError` for a delta no map of ours can be built from (checked
        on arrival, so it is neither kept nor waited on)."""
        if tuple(delta.channel_names) != ONLINE_MAP_CHANNELS:
            raise MapDeltaError(
                f"map delta seq {delta.seq}: {len(delta.channel_names)} channels "
                f"({', '.join(delta.channel_names[:3])}, ...) are not the SemExp layout"
            )

    def apply(self, delta: m.SemanticMapDelta) -> Applied:
        self.check(delta)
        here = self.position
        there = (delta.map_stamp_ns, delta.update)
        if here == there:
            return Applied.REPEAT
        same_map = here is not None and here[0] == delta.map_stamp_ns
        if same_map and delta.update < here[1]:  # type: ignore[index]
            return Applied.STALE
        if delta.keyframe:
            self._take_keyframe(delta)
            return Applied.APPLIED
        if not same_map or delta.update != here[1] + 1 or self._u8 is None:  # type: ignore[index]
            return Applied.GAP
        if tuple(delta.map_shape) != self._u8.shape:
            raise MapDeltaError(
                f"map delta update {delta.update}: map shape {delta.map_shape} differs from "
                f"its map's {self._u8.shape}"
            )
        if delta.changed:
            k, h, w = delta.values.shape
            window = (slice(delta.row0, delta.row0 + h), slice(delta.col0, delta.col0 + w))
            index = list(delta.changed)
            self._writable(True)
            self._u8[index, window[0], window[1]] = delta.values
            self._f32[index, window[0], window[1]] = dequantize_map(delta.values)  # type: ignore[index]
            self._writable(False)
        self.header = delta
        return Applied.APPLIED

    def take(
        self,
        delta: m.SemanticMapDelta,
        fetch_keyframe: Callable[[], m.SemanticMapDelta | None],
    ) -> Applied:
        """:meth:`apply`, and on a gap the whole map from ``fetch_keyframe()`` first. Returns
        APPLIED when it then holds ``delta``'s map; STALE when the keyframe is already newer or
        of another map (the mapper moved on: its next deltas follow); GAP when no keyframe
        came."""
        result = self.apply(delta)
        if result != Applied.GAP:
            return result
        self.resyncs += 1
        keyframe = fetch_keyframe()
        if keyframe is None:
            return Applied.GAP
        self.apply(keyframe)
        if self.holds(delta):
            return Applied.APPLIED
        again = self.apply(delta)  # the keyframe was the update just before it
        return Applied.APPLIED if again == Applied.APPLIED else Applied.STALE

    def snapshot(self) -> MapSnapshot:
        """The map it holds (read-only views: the next delta updates these arrays in place)."""
        h = self.header
        if h is None or self._u8 is None:
            raise RuntimeError("MapReceiver.snapshot before its first keyframe")
        return MapSnapshot(
            seq=h.seq,
            channels_u8=self._u8,
            resolution_m=h.resolution_m,
            origin_x_m=h.origin_x_m,
            origin_y_m=h.origin_y_m,
            pose=h.agent_pose,
            channels=self._f32,
        )

    def _take_keyframe(self, delta: m.SemanticMapDelta) -> None:
        shape = tuple(delta.map_shape)
        if self._u8 is None or self._u8.shape != shape:
            self._u8 = np.zeros(shape, np.uint8)
            self._f32 = np.zeros(shape, np.float32)
        self._writable(True)
        self._u8[:] = delta.values
        # dequantize_map's arithmetic (uint8 -> float32, / 255 in float32) without its 18 MB
        # temporaries: the same bits
        np.divide(self._u8, np.float32(MAP_SCALE), out=self._f32, dtype=np.float32)
        self._writable(False)
        self.header = delta

    def _writable(self, flag: bool) -> None:
        for a in (self._u8, self._f32):
            if a is not None:
                a.setflags(write=flag)
