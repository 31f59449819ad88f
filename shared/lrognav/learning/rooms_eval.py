"""Scoring a rooms backend on labelled frames: top-1 / top-3 accuracy and the confusion matrix.

Consumes a built rooms backend (:data:`lrognav.stages.BACKENDS`, kind ``rooms``) and
:class:`~lrognav.learning.rooms_frames.RoomFrames`; produces a :class:`RoomScores` (JSON-able,
and a Markdown table). The truth is each frame's label, the room under the view centre. The
``gt`` backend reads a frame's ``truth_room``: ``truth="view"`` feeds it that label (so it
scores the confusion model itself), ``truth="agent"`` feeds it the room of the camera's own cell,
which is what the simulator gives it in an episode. A frame whose belief is empty counts as
wrong in both top-1 and top-3 (the "unknown room" column of the matrix). Frames made with
``room-frames --with-labels`` also hand each backend the depth and the simulator's labels
(``truth_labels``), which the ``cooccurrence`` backend's segmenter reads.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np

from lrognav.categories import GIBSON_ROOMS, room_index
from lrognav.learning.rooms_frames import RoomFrames
from lrognav.stages import Frame

N_ROOMS = len(GIBSON_ROOMS)
UNKNOWN = N_ROOMS  # the confusion matrix's last column: an empty belief


@dataclass(frozen=True)
class RoomScores:
    """``confusion[t, p]``: frames of true room t whose top room was p (column 19: none)."""

    backend: str
    frames: int
    top1: float
    top3: float
    chance_top1: float  # always guessing the most frequent room of these frames
    confusion: list[list[int]]
    per_room_frames: list[int]
    per_room_top1: list[float | None]

    def to_dict(self) -> dict:
        return asdict(self)

    def markdown(self) -> str:
        """Per-room recall and the confusion matrix (rows: truth, columns: top-1 guess) over the
        rooms that occur in the frames or the guesses."""
        conf = np.asarray(self.confusion)
        used = [i for i in range(N_ROOMS) if conf[i].sum() or conf[:, i].sum()]
        cols = [*used, UNKNOWN] if conf[:, UNKNOWN].sum() else used
        short = [*GIBSON_ROOMS, "none"]
        lines = [
            f"**{self.backend}**: {self.frames} frames, top-1 {self.top1:.3f}, top-3 "
            f"{self.top3:.3f} (most-frequent-room guess: {self.chance_top1:.3f})",
            "",
            "| truth \\ top-1 | frames | recall | " + " | ".join(short[c] for c in cols) + " |",
            "|---|---|---|" + "---|" * len(cols),
        ]
        for t in used:
            if not conf[t].sum():
                continue
            recall = self.per_room_top1[t]
            lines.append(
                f"| {GIBSON_ROOMS[t]} | {self.per_room_frames[t]} | "
                f"{'-' if recall is None else f'{recall:.2f}'} | "
                + " | ".join(str(int(conf[t, c])) for c in cols)
                + " |"
            )
        return "\n".join(lines)


def score_pairs(backend: str, truth: np.ndarray, beliefs: list[list[int]]) -> RoomScores:
    """Scores of ranked guesses (``beliefs[i]``: room indices, most likely first) against
    ``truth`` (room indices)."""
    conf = np.zeros((N_ROOMS, N_ROOMS + 1), np.int64)
    top1 = top3 = 0
    for t, ranked in zip(truth, beliefs, strict=True):
        guess = ranked[0] if ranked else UNKNOWN
        conf[int(t), guess] += 1
        top1 += bool(ranked) and ranked[0] == t
        top3 += int(t) in ranked[:3]
    n = len(truth)
    counts = np.bincount(np.asarray(truth, np.int64), minlength=N_ROOMS)
    per_room = [float(conf[i, i] / counts[i]) if counts[i] else None for i in range(N_ROOMS)]
    return RoomScores(
        backend=backend,
        frames=n,
        top1=top1 / n if n else 0.0,
        top3=top3 / n if n else 0.0,
        chance_top1=float(counts.max() / n) if n else 0.0,
        confusion=conf.tolist(),
        per_room_frames=counts.tolist(),
        per_room_top1=per_room,
    )


def score_backend(
    name: str,
    classifier: object,
    frames: RoomFrames,
    truth: str = "view",
    progress: Callable[[int], None] | None = None,
) -> RoomScores:
    """Run ``classifier`` (a RoomClassifier) on every frame and score its top-3."""
    if truth not in ("view", "agent"):
        raise ValueError(f"truth must be view or agent, got {truth!r}")
    fed = frames.room if truth == "view" else frames.agent_room
    frame_args = frames.frame_args()
    classifier.reset(0)
    beliefs: list[list[int]] = []
    for i in range(len(frames)):
        frame = Frame(seq=i, truth_room=int(fed[i]), **frame_args(i))
        belief = classifier.classify(frame)
        beliefs.append([room_index(r.room) for r in belief.rooms])
        if progress is not None:
            progress(i)
    return score_pairs(name, frames.room, beliefs)
