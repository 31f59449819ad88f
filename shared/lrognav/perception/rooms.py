"""The ``gt`` rooms backend: the simulator's true room through the simulated room classifier.

Consumes a :class:`~lrognav.stages.Frame` (``truth_room``: the simulator's room under the agent);
produces a :class:`~lrognav.messages.RoomBelief` (most likely first).

It stands in until a room classifier (CLIP, trained) exists: the true room goes through
:class:`~lrognav.inference.rooms.RoomConfusion` with the same model the training data simulates
(:func:`~lrognav.inference.rooms.default_confusion` at ``confusion_accuracy``), seeded per
episode, so a policy sees at run time the belief noise it was trained on.
"""

from __future__ import annotations

import numpy as np

from lrognav import messages as m
from lrognav.inference.rooms import (
    RoomConfusion,
    belief_message,
    default_confusion,
    load_confusion,
)
from lrognav.stages import Frame, GroundTruthRoomSettings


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
