"""Pairing messages of one frame across topics, for lock-step services.

Consumes messages from several topics, each carrying the ``seq`` and ``stamp_ns`` of the frame
it came from (derived messages copy both from their frame); produces, once per frame, one
message per topic for that frame. A frame is identified by (seq, stamp_ns): frame numbers
restart at 0 with each episode, and the capture stamp tells a new episode's frame 0 from a
resent one. A frame seen again (the simulator resends frames nobody answered, with their
original stamp) is reported as a repeat, so the service answers it with its previous output
instead of running its stage twice.

Nothing vanishes uncounted: a part whose frame never completes (evicted beyond ``window`` open
frames, when a burst outruns the service or a frame's other part was dropped upstream) and a
late copy of an older frame are reported to ``on_drop(name)``, which the services turn into the
``dropped`` counter of that part's topic.
"""

from __future__ import annotations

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

    def _drop(self, names) -> None:  # noqa: ANN001 - iterable of part names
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
        elif self.last is not None and frame[1] < self.last[1]:
            self._drop(parts)  # a late copy of an older frame
            return None
        else:
            event = JoinEvent.NEW
        self.last = frame
        return event, parts
