"""Room beliefs as the goal model reads them: message <-> pairs, and the simulated belief noise.

Consumes a :class:`~lrognav.messages.RoomBelief` (or a true room index and a confusion matrix);
produces the ``[(room index, probability)]`` pairs, most likely first, that
:func:`lrognav.inference.inputs.belief_arrays` turns into tokens, and back a ``RoomBelief``.

:class:`RoomConfusion` is the room classifier the training data simulates: a true room through a
row of P(reported room | true room) (:func:`default_confusion`, or one measured by
``lrognav eval-rooms``: :func:`load_confusion`). Training draws its beliefs with it and the ``gt``
rooms backend (:mod:`lrognav.perception.rooms`) reports through the same model, so a policy sees
at run time the belief noise it was trained on.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lrognav import messages as m
from lrognav.categories import GIBSON_ROOMS, room_index
from lrognav.inference.inputs import N_BELIEF_ROOMS, N_ROOMS

NO_ROOM = -1  # a room index for "no room here" (a map cell, a frame between rooms)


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


def default_confusion(accuracy: float = 0.7) -> np.ndarray:
    """A ``(19, 19)`` row-stochastic P(reported room | true room): ``accuracy`` on the diagonal,
    the rest spread evenly. Stands in until a room classifier's measured matrix replaces it."""
    if not 0.0 <= accuracy <= 1.0:
        raise ValueError(f"accuracy must be in [0, 1], got {accuracy}")
    off = (1.0 - accuracy) / (N_ROOMS - 1)
    matrix = np.full((N_ROOMS, N_ROOMS), off)
    np.fill_diagonal(matrix, accuracy)
    return matrix


def measured_confusion(counts: np.ndarray, fallback_accuracy: float = 0.7) -> np.ndarray:
    """P(reported top room | true room) from a room classifier's measured counts: ``counts[t, p]``
    frames of true room ``t`` whose top room was ``p`` (``(19, 19)``, or ``(19, 20)`` as
    ``lrognav eval-rooms`` writes it, whose last column, no room reported, is dropped: the
    belief model always reports rooms). A true room with no counted frame keeps the
    :func:`default_confusion` row at ``fallback_accuracy``."""
    counts = np.asarray(counts, np.float64)
    if (
        counts.ndim != 2
        or counts.shape[0] != N_ROOMS
        or counts.shape[1] not in (N_ROOMS, N_ROOMS + 1)
    ):
        raise ValueError(
            f"a room confusion matrix is {N_ROOMS} x {N_ROOMS} (or {N_ROOMS + 1} columns with "
            f"'none'), got shape {counts.shape}"
        )
    if (counts < 0).any() or not np.isfinite(counts).all():
        raise ValueError("room confusion counts must be finite and not negative")
    counts = counts[:, :N_ROOMS]
    matrix = default_confusion(fallback_accuracy)
    seen = counts.sum(axis=1) > 0
    matrix[seen] = counts[seen] / counts[seen].sum(axis=1, keepdims=True)
    return matrix


def load_confusion(path: str | Path, fallback_accuracy: float = 0.7) -> np.ndarray:
    """:func:`measured_confusion` of a JSON file: ``lrognav eval-rooms --json`` output (key
    ``confusion``) or a room model card (``evaluation.confusion``)."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except OSError as exc:
        raise ValueError(f"room confusion file {path}: {exc.strerror or exc}") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"room confusion file {path} is not JSON: {exc}") from None
    counts = data.get("confusion") if isinstance(data, dict) else None
    if counts is None and isinstance(data, dict):
        counts = (data.get("evaluation") or {}).get("confusion")
    if counts is None:
        raise ValueError(
            f"room confusion file {path} has no 'confusion' (write one with "
            "`lrognav eval-rooms --json FILE`)"
        )
    try:
        return measured_confusion(np.asarray(counts, np.float64), fallback_accuracy)
    except ValueError as exc:
        raise ValueError(f"room confusion file {path}: {exc}") from None


@dataclass(frozen=True)
class RoomConfusion:
    """Turns a true room into the top-3 belief a room classifier would report.

    The reported distribution is a Dirichlet draw around the confusion row of the true room
    (``concentration`` sets how peaked single reports are), so its mean is the row: a classifier
    right ``accuracy`` of the time, unsure in proportion. ``NO_ROOM`` gives an empty belief.
    """

    matrix: np.ndarray
    concentration: float = 4.0

    def __post_init__(self) -> None:
        matrix = np.asarray(self.matrix, np.float64)
        if matrix.shape != (N_ROOMS, N_ROOMS):
            raise ValueError(f"confusion matrix must be {N_ROOMS}x{N_ROOMS}, got {matrix.shape}")
        if (matrix < 0).any() or not np.allclose(matrix.sum(axis=1), 1.0, atol=1e-6):
            raise ValueError("confusion matrix rows must be probability distributions")
        if not self.concentration > 0:
            raise ValueError(f"concentration must be positive, got {self.concentration}")
        object.__setattr__(self, "matrix", matrix)

    def belief(self, true_room: int, rng: np.random.Generator) -> list[tuple[int, float]]:
        if int(true_room) == NO_ROOM:
            return []
        alpha = self.concentration * self.matrix[int(true_room)] + 1e-3
        probs = rng.dirichlet(alpha)
        top = np.argsort(-probs, kind="stable")[:N_BELIEF_ROOMS]
        return [(int(r), float(probs[r])) for r in top]
