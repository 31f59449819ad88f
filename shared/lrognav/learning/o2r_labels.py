"""O2R labels from one prompt of the LLM matrix: the paper's prompt ablation rows.

Consumes a built :class:`~lrognav.learning.sample.Sample` (its complete room map and floor
potential at the label-support cells) and a label table; produces the sample's ``o2r_q``
recomputed with that table, as :func:`~lrognav.learning.labels.o2r_potential` made it from
the dataset's own (a test checks that the dataset's table gives back the stored labels).

Label kinds (:data:`lrognav.models.config.O2R_LABELS`), from one
:class:`~lrognav.knowledge.o2r.O2RMatrix`:
- ``score``: ``positive - negative`` in [-1, 1], the release's labels (what datasets store);
- ``positive``: the positive prompt alone ("how likely is X found in room Y"), in [0, 1];
- ``negative``: the negative prompt alone, as ``-negative`` in [-1, 0], so that higher still
  means likelier and the three kinds are the two terms of the score and their sum.
A cell outside every room is 0 whatever the kind (:func:`o2r_potential`), as the release has it;
:func:`room_labelled_o2r` instead gives such a cell its nearest room's label, or none (issue 24.1:
27 % of the release's O2R-labelled frontier cells lie outside every 3D Scene Graph room box and
taught the head zeros that say nothing about rooms).
"""

from __future__ import annotations

import numpy as np

from lrognav.categories import FLOOR_CHANNEL
from lrognav.inference.rooms import NO_ROOM
from lrognav.learning.complete import room_index_from_code
from lrognav.learning.labels import o2r_potential
from lrognav.learning.sample import PF_SCALE, Sample
from lrognav.models.config import O2R_LABELS


def label_table(matrix, kind: str) -> np.ndarray:
    """``(15, 19) float32``: the O2R label of each (object, room) for label ``kind``."""
    if kind == "score":
        return np.asarray(matrix.score, np.float32)
    if kind == "positive":
        return np.asarray(matrix.positive, np.float32)
    if kind == "negative":
        return -np.asarray(matrix.negative, np.float32)
    raise ValueError(f"O2R labels must be one of {O2R_LABELS}, got {kind!r}")


def relabel_o2r(sample: Sample, table: np.ndarray) -> np.ndarray:
    """``(15, n) int16``: the sample's O2R labels at its ``n`` support cells from ``table``
    (stored ``value * PF_SCALE`` like ``sample.o2r_q``)."""
    support = sample.support.reshape(-1)
    rooms = room_index_from_code(sample.room_code).reshape(-1)[support]
    floor = sample.object_pf_q[FLOOR_CHANNEL].astype(np.float32) / PF_SCALE
    o2r = o2r_potential(rooms, floor, table)
    return np.rint(o2r * PF_SCALE).astype(np.int16)


def nearest_rooms(rooms: np.ndarray, cells: np.ndarray, max_cells: float) -> np.ndarray:
    """Room of each flat cell of ``cells`` in the ``(S, S)`` room-index map ``rooms``; a cell
    outside every room takes the room of the nearest roomed cell within ``max_cells``
    (Euclidean), else ``NO_ROOM``."""
    rooms = np.asarray(rooms)
    out = rooms.reshape(-1)[cells].astype(np.int16)
    outside = out == NO_ROOM
    if not outside.any() or max_cells <= 0 or not (rooms != NO_ROOM).any():
        return out
    from scipy.ndimage import distance_transform_edt

    # A room within max_cells of a query cell lies in the queries' bounding box grown by
    # max_cells: the transform runs on that window only (a few percent of a 480 x 480 crop).
    flat = cells[outside]
    h, w = rooms.shape
    qr, qc = flat // w, flat % w
    grow = int(np.ceil(max_cells)) + 1
    r0, r1 = max(int(qr.min()) - grow, 0), min(int(qr.max()) + grow + 1, h)
    c0, c1 = max(int(qc.min()) - grow, 0), min(int(qc.max()) + grow + 1, w)
    window = rooms[r0:r1, c0:c1]
    if not (window != NO_ROOM).any():
        return out
    distance, (near_r, near_c) = distance_transform_edt(window == NO_ROOM, return_indices=True)
    r, c = qr - r0, qc - c0
    filled = window[near_r[r, c], near_c[r, c]].astype(np.int16)
    filled[distance[r, c] > max_cells] = NO_ROOM
    out[outside] = filled
    return out


def room_labelled_o2r(
    sample: Sample, table: np.ndarray, fill_cells: float
) -> tuple[np.ndarray, np.ndarray]:
    """``(o2r_q (15, n) int16, labelled (n,) bool)`` at the sample's ``n`` support cells: the O2R
    label of each cell's room from ``table``, a cell outside every room taking its nearest room
    within ``fill_cells`` (:func:`nearest_rooms`); ``labelled`` is False where no room is near
    (and where the floor potential is 0, where the release has no O2R label either)."""
    support = np.flatnonzero(sample.support.reshape(-1))
    rooms = nearest_rooms(room_index_from_code(sample.room_code), support, fill_cells)
    floor = sample.object_pf_q[FLOOR_CHANNEL].astype(np.float32) / PF_SCALE
    o2r = o2r_potential(rooms, floor, table)
    labelled = (rooms != NO_ROOM) & (floor > 0)
    return np.rint(o2r * PF_SCALE).astype(np.int16), labelled
