"""Pairing messages of one frame across topics: lock-step, free-running, and side inputs.

Consumes messages from several topics, each carrying the ``seq`` and ``stamp_ns`` of the frame
it came from (derived messages copy both from their frame); produces, once per frame, one
message per topic for that frame. A frame is identified by (seq, stamp_ns): frame numbers
restart at 0 with each episode, and the capture stamp tells a new episode's frame 0 from a
resent one. A frame seen again (the simulator resends frames nobody answered, with their
original stamp) is reported as a repeat, so the service answers it with its previous output
instead of running its stage twice. A frame whose stage raised was not handled: the service
tells :meth:`SeqJoiner.failed`, and a resend of it runs the stage again (a frame marked done
before its stage ran would be answered with nothing, or with an older frame's output, for good).

Nothing vanishes uncounted: a part whose frame never completes (evicted beyond ``window`` open
frames, when a burst outruns the service or a frame's other part was dropped upstream) and a
late copy of an older frame are reported to ``on_drop(name)``, which the services turn into the
``dropped`` counter of that part's topic.

Free-running (a real robot), :class:`FreeRunningJoiner` pairs a frame with its own side message
(the mapper: depth with its labels) while they come together, and with the newest of its episode
when the next frame comes first, unless the camera has moved on more than ``max_age_ns`` since
that one was captured (perception slow or gone: old labels projected onto new depth land where
the camera no longer looks); skipped and late-paired frames are both counted.
:class:`SideInputJoiner` gives each main message (a map) the side input of its own frame (a room
belief) in lock-step, waiting for it a bounded time, and the latest one otherwise. No Zenoh
here: the services feed these and publish what they give back.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any


class JoinEvent(StrEnum):
    NEW = "new"  # the first complete set of this frame: run the stage
    REPEAT = "repeat"  # the frame was handled already: resend the last output
    NEW_EPISODE = "new_episode"  # frame 0 of an episode: reset, then run the stage


@dataclass
class SeqJoiner:
    """Collects one message per name for each frame; keeps at most ``window`` open frames."""

    names: tuple[str, ...]
    window: int = 8
    on_drop: Callable[[str], None] | None = None
    _parts: dict[tuple[int, int], dict[str, Any]] = field(default_factory=dict)
    last: tuple[int, int] | None = None
    dropped: dict[str, int] = field(default_factory=dict)
    _before: tuple[int, int] | None = None  # ``last`` before the frame just joined

    def _drop(self, names) -> None:
        for name in names:
            self.dropped[name] = self.dropped.get(name, 0) + 1
            if self.on_drop is not None:
                self.on_drop(name)

    def open_frames(self) -> list[tuple[int, int]]:
        """The frames (seq, stamp) that have some parts and wait for the rest, oldest first."""
        return sorted(self._parts, key=lambda f: f[1])

    def add(self, name: str, message: Any) -> tuple[JoinEvent, dict[str, Any]] | None:
        if name not in self.names:
            raise KeyError(f"unknown part {name!r}; expected one of {self.names}")
        frame = (int(message.seq), int(message.stamp_ns))
        parts = self._parts.setdefault(frame, {})
        parts[name] = message
        if len(parts) < len(self.names):
            while len(self._parts) > self.window:
                oldest = min(self._parts, key=lambda f: f[1])
                self._drop(self._parts.pop(oldest))
            return None
        del self._parts[frame]
        if frame == self.last:
            return JoinEvent.REPEAT, parts
        if frame[0] == 0:
            event = JoinEvent.NEW_EPISODE
            # Parts captured before this episode began never complete in it (a frame another
            # episode left open, a stray message of no frame of ours): they must not stay open.
            for older in [f for f in self._parts if f[1] < frame[1]]:
                self._drop(self._parts.pop(older))
        elif self.last is not None and frame[1] < self.last[1]:
            self._drop(parts)  # a late copy of an older frame
            return None
        else:
            event = JoinEvent.NEW
        self._before, self.last = self.last, frame
        return event, parts

    def failed(self, frame: tuple[int, int]) -> None:
        """The stage of ``frame``, just joined, raised: forget that it was handled, so its
        resend runs the stage again (REPEAT would resend an output that never came) and the
        next frame is joined as if ``frame`` had not come."""
        if self.last == frame:
            self.last = self._before


# Why a free-running frame was not paired: no side message of its episode yet, one that does not
# fit it, or only one captured too long before or after it.
SKIP_REASONS = ("none", "unfit", "old")


def _frame(message: Any) -> tuple[int, int]:
    return (message.seq, message.stamp_ns)


@dataclass
class FreeRunningJoiner:
    """Free-running pairing of frames with side messages (the mapper's depth and labels).

    A frame is paired with its own side message (whichever of the two comes first waits for the
    other) unless the next frame comes before it; then it is paired with the newest side message
    of its episode, whatever frame that came from (``late`` counts those), unless the camera
    has moved on more than ``max_age_ns`` since it was captured (None: any age): its age is
    measured from the newest frame's capture stamp, so a frame paired when the next one comes
    is judged as of then, by the sender's clock alone. A new episode shows as frame 0 or as a
    frame number going back; side messages captured before its first frame are never used in
    it, nor any that ``fits(frame, side)`` refuses. Each pair goes to
    ``on_pair(event, frame, side)``, with :attr:`JoinEvent.NEW_EPISODE` for the first pair of an
    episode; each frame left unpaired to ``on_skip(frame, reason)`` and counted in ``skipped``
    by reason (:data:`SKIP_REASONS`).
    """

    on_pair: Callable[[JoinEvent, Any, Any], None]
    fits: Callable[[Any, Any], bool] = lambda _frame, _side: True
    max_age_ns: int | None = None
    on_skip: Callable[[Any, str], None] | None = None
    late: int = 0  # frames paired with another frame's side message
    skipped: dict[str, int] = field(default_factory=dict)
    latest: Any = None  # the newest side message
    waiting: Any = None  # the frame waiting for its side message
    last_seq: int | None = None
    episode_start_ns: int = 0  # the capture stamp of the episode's first frame
    episode_paired: bool = False
    newest_ns: int = 0  # the capture stamp of the newest frame

    def add_frame(self, msg: Any) -> None:
        self.newest_ns = msg.stamp_ns
        if self.waiting is not None:  # its own side message did not come before this frame
            waiting, self.waiting = self.waiting, None
            self._pair(waiting, self.latest)
        if msg.seq == 0 or (self.last_seq is not None and msg.seq < self.last_seq):
            self.episode_start_ns = msg.stamp_ns
            self.episode_paired = False
        self.last_seq = msg.seq
        side = self.latest
        if side is not None and _frame(side) == _frame(msg):
            self._pair(msg, side)  # its side message overtook it (a large frame travels slower)
        else:
            self.waiting = msg

    def add_side(self, msg: Any) -> None:
        self.latest = msg
        w = self.waiting
        if w is not None and _frame(w) == _frame(msg):
            self.waiting = None
            self._pair(w, msg)

    def _pair(self, frame: Any, side: Any) -> None:
        if side is None or side.stamp_ns < self.episode_start_ns:  # none of this episode yet
            self._skip(frame, "none")
            return
        if not self.fits(frame, side):
            self._skip(frame, "unfit")
            return
        if self.max_age_ns is not None and self.age_ns(frame, side) > self.max_age_ns:
            self._skip(frame, "old")
            return
        if _frame(side) != _frame(frame):
            self.late += 1
        event = JoinEvent.NEW if self.episode_paired else JoinEvent.NEW_EPISODE
        self.episode_paired = True
        self.on_pair(event, frame, side)

    def age_ns(self, frame: Any, side: Any) -> int:
        """How far ``side`` is from what the camera sees now: the newest frame's stamp after
        its own (labels from before), or ``frame``'s before it (labels from a later frame)."""
        return max(
            max(self.newest_ns, frame.stamp_ns) - side.stamp_ns, side.stamp_ns - frame.stamp_ns
        )

    def _skip(self, frame: Any, reason: str) -> None:
        self.skipped[reason] = self.skipped.get(reason, 0) + 1
        if self.on_skip is not None:
            self.on_skip(frame, reason)


@dataclass
class SideInputJoiner:
    """The side input (a room belief) each main message (a map) is decided with.

    ``join`` (lock-step): the side input of the main message's own frame, matched by (seq,
    stamp); a main message whose side input has not come waits for it, at most ``wait_s`` (a
    newer main message replaces a waiting older one). Otherwise, and for a main message whose
    wait ran out, the latest side input (None before the first). The newest ``window`` side
    inputs are kept by frame.
    """

    join: bool
    wait_s: float
    window: int = 8
    clock: Callable[[], float] = time.monotonic
    latest: Any = None
    by_frame: dict[tuple[int, int], Any] = field(default_factory=dict)
    waiting: tuple[Any, float] | None = None  # a main message, since when

    def add(self, side: Any) -> Any:
        """Take a side input; returns the waiting main message it releases, if any."""
        self.latest = side
        if not self.join:
            return None
        frame = _frame(side)
        self.by_frame[frame] = side
        while len(self.by_frame) > self.window:
            del self.by_frame[min(self.by_frame, key=lambda f: f[1])]
        if self.waiting is not None and _frame(self.waiting[0]) == frame:
            waiting, self.waiting = self.waiting[0], None
            return waiting
        return None

    def side_input(self, msg: Any, *, wait: bool = True) -> tuple[bool, Any]:
        """(ready, side input) for main message ``msg``; not ready: ``msg`` now waits for its
        own (:meth:`add` or :meth:`expired` hands it back)."""
        if not self.join:
            return True, self.latest
        frame = _frame(msg)
        side = self.by_frame.get(frame)
        if side is not None:
            return True, side
        if wait:
            if self.waiting is None or _frame(self.waiting[0]) != frame:
                self.waiting = (msg, self.clock())  # a newer main message replaces an older one
            return False, None
        return True, self.latest

    def expired(self) -> Any:
        """The waiting main message, once it has waited ``wait_s`` (decide it with the latest
        side input: :meth:`side_input` with ``wait=False``); else None."""
        if self.waiting is None or self.clock() - self.waiting[1] < self.wait_s:
            return None
        waiting, self.waiting = self.waiting[0], None
        return waiting
