"""Room beliefs: the ``gt`` rooms backend, and the conversions between beliefs and model tokens.

Consumes a :class:`~lrognav.stages.Frame` (``truth_room``: the simulator's room under the agent)
or a :class:`~lrognav.messages.RoomBelief`; produces a ``RoomBelief`` (most likely first) or the
``[(room index, probability)]`` pairs that :func:`lrognav.learning.inputs.belief_arrays` reads.

The ``gt`` backend stands in until a room classifier (CLIP, trained) exists: the true room goes
through :class:`~lrognav.learning.inputs.RoomConfusion` with the same model the training data
simulates (:func:`~lrognav.learning.inputs.default_confusion` at ``confusion_accuracy``), seeded
per episode, so a policy sees at run time the belief noise it was trained on.
"""

from __future__ import annotations

import numpy as np

from lrognav import messages as m
from lrognav.categories import GIBSON_ROOMS, room_index
from lrognav.learning.inputs import RoomConfusion, default_confusion, load_confusion
from lrognav.stages import Frame, GroundTruthRoomSettings


def belief_pairs(belief: m.RoomBelief | None) -> list[tuple[int, float]]:
    """A RoomBelief as ``[(GIBSON_ROOMS index, probability)]``, most likely first (empty for
    None or an empty belief: the model's "unknown room" token)."""
    if belief is None:
        return []
    return [(room_index(r.room), float(r.probability)) for r in belief.rooms]


def belief_message(
    pairs: list[tuple[int, float]], seq: int = 0, stamp_ns: int = 0, backend: str = ""
) -> m.RoomBelief:
    """``[(room index, probability)]`` -> a RoomBelief (sorted, probabilities clipped to [0, 1])."""
    ordered = sorted(pairs, key=lambda p: -p[1])
    return m.RoomBelief(
        stamp_ns=stamp_ns,
        seq=seq,
        rooms=tuple(
            m.RoomScore(room=GIBSON_ROOMS[int(r)], probability=float(np.clip(p, 0.0, 1.0)))
            for r, p in ordered
        ),
        backend=backend,
    )


class GroundTruthRoomClassifier:
    """The ``gt`` rooms backend: ``frame.truth_room`` through a seeded confusion model.
    ``seed + episode_seed`` seeds each episode's draws."""

    def __init__(self, confusion: RoomConfusion, seed: int = 0) -> None:
        self.confusion = confusion
        self.seed = seed
        self._rng = np.random.default_rng(seed)

    def reset(self, episode_seed: int = 0) -> None:
        self._rng = np.random.default_rng(self.seed + episode_seed)

    def classify(self, frame: Frame) -> m.RoomBelief:
        pairs = self.confusion.belief(int(frame.truth_room), self._rng)
        return belief_message(pairs, seq=frame.seq, stamp_ns=frame.stamp_ns, backend="gt")


def build_ground_truth(settings: GroundTruthRoomSettings) -> GroundTruthRoomClassifier:
    matrix = (
        load_confusion(settings.confusion_file, settings.confusion_accuracy)
        if settings.confusion_file
        else default_confusion(settings.confusion_accuracy)
    )
    confusion = RoomConfusion(matrix, settings.confusion_concentration)
    return GroundTruthRoomClassifier(confusion, settings.seed)
