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
A cell outside every room is 0 whatever the kind (:func:`o2r_potential`).
"""

from __future__ import annotations

import numpy as np

from lrognav.categories import FLOOR_CHANNEL
from lrognav.learning.complete import room_index_map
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
    rooms = room_index_map(sample.rooms).reshape(-1)[support]
    floor = sample.object_pf_q[FLOOR_CHANNEL].astype(np.float32) / PF_SCALE
    o2r = o2r_potential(rooms, floor, table)
    return np.rint(o2r * PF_SCALE).astype(np.int16)
