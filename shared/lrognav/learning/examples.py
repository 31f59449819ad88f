"""Training examples of the goal predictor: a sample's network inputs and labels.

Consumes a :class:`~lrognav.learning.sample.Sample`, the target category and a (simulated) room
belief; produces the :class:`~lrognav.inference.inputs.ModelInputs` the network reads, built by
the same :mod:`lrognav.inference.inputs` code as the online map's at run time, and
:class:`ModelLabels` (the object, area and O2R potentials at the model's resolution, with their
masks).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lrognav.inference.inputs import (
    N_MAP_CHANNELS,
    InputSpec,
    ModelInputs,
    assemble_inputs,
    block_centres,
    block_edges,
    block_or,
    check_target,
    geometry_arrays,
    unpack_channels,
)
from lrognav.inference.rooms import NO_ROOM
from lrognav.learning.complete import room_index_from_code
from lrognav.learning.sample import PF_SCALE, Sample, crop_to_house


@dataclass(frozen=True, eq=False)
class ModelLabels:
    """Training targets at the model's resolution.

    ``object`` ``(15, S, S)`` in [0, 1], ``area`` ``(1, S, S)`` in [0, 1], ``o2r`` ``(15, S, S)``
    in [-1, 1]: the mean label over the support cells of each block, 0 where a block has none
    (PONI learns zeros away from the frontiers). ``support`` ``(S, S)``: blocks holding frontier
    support; ``loss_mask`` ``(S, S)``: blocks holding any mapped cell of the complete map
    (PONI's ``loss_masks``); ``o2r_support`` ``(S, S)``: the support blocks with an O2R label
    (all of ``support`` for the release's labels, where a cell outside every room counts as 0;
    those with a cell in a room for :func:`~lrognav.learning.o2r_labels.room_labelled_o2r`'s,
    whose O2R mean is then over those cells only).
    """

    object: np.ndarray
    area: np.ndarray
    o2r: np.ndarray
    support: np.ndarray
    loss_mask: np.ndarray
    o2r_support: np.ndarray


def inputs_from_sample(
    sample: Sample,
    target_index: int,
    belief: list[tuple[int, float]],
    o2r_score: np.ndarray,
    spec: InputSpec,
) -> ModelInputs:
    """The network inputs of a training sample for one target and one (simulated) room belief."""
    target_index = check_target(target_index)
    if sample.crop_size_cells != spec.crop_size_cells:
        raise ValueError(
            f"sample crop is {sample.crop_size_cells} cells, the spec wants {spec.crop_size_cells}"
        )
    planes = unpack_channels(
        block_or(sample.object_code * sample.visible, spec.input_size_cells), N_MAP_CHANNELS
    ).astype(np.float32)
    mod = sample.modalities
    distance, direction = geometry_arrays(
        mod.nearest_present, mod.nearest_distance_m, mod.nearest_direction_rad
    )
    return assemble_inputs(planes, target_index, belief, o2r_score, spec, distance, direction)


def labels_from_sample(
    sample: Sample,
    spec: InputSpec,
    o2r: tuple[np.ndarray, np.ndarray] | None = None,
) -> ModelLabels:
    """The object, area and O2R targets of a sample at the model's resolution. ``o2r``: O2R
    labels ``(15, n)`` (``value * PF_SCALE``) at the sample's support cells and which of them
    are labelled ``(n,)``, instead of the sample's own (every support cell labelled)."""
    out = spec.input_size_cells
    size = sample.crop_size_cells
    # Labels live at the support cells only (Sample keeps them so): reduce those, not dense maps.
    flat = np.flatnonzero(sample.support.reshape(-1))
    mapped = sample.object_code.reshape(-1)[flat] != 0
    cells = flat[mapped]
    block_of = np.searchsorted(block_edges(size, out), np.arange(size), side="right") - 1
    block = block_of[cells // size] * out + block_of[cells % size]

    def reduce(values_q: np.ndarray, keep: np.ndarray | None = None):
        """Block means of the mapped support cells (those of ``keep`` among them), and which
        blocks have one."""
        values = np.asarray(values_q, np.float64)[:, mapped] / PF_SCALE
        cell_block = block if keep is None else block[keep]
        if keep is not None:
            values = values[:, keep]
        counts = np.bincount(cell_block, minlength=out * out)
        sums = np.stack([np.bincount(cell_block, v, minlength=out * out) for v in values])
        means = sums / np.where(counts > 0, counts, 1)
        return means.astype(np.float32).reshape(-1, out, out), (counts > 0).reshape(out, out)

    obj, has = reduce(sample.object_pf_q[2:])
    area, _ = reduce(sample.area_pf_q[None])
    if o2r is None:
        o2r_map, o2r_support = reduce(sample.o2r_q)
    else:
        o2r_q, labelled = o2r
        o2r_map, o2r_support = reduce(o2r_q, np.asarray(labelled, bool)[mapped])
    loss_mask = block_or(sample.object_code, out) != 0
    return ModelLabels(
        object=obj,
        area=area,
        o2r=o2r_map,
        support=has,
        loss_mask=loss_mask,
        o2r_support=o2r_support,
    )


def view_rooms(sample: Sample, spec: InputSpec, visibility_half_cells: int) -> np.ndarray:
    """``(S_in, S_in) int16``: for each model block the sample's path saw, the true room of the
    first waypoint whose view square covered the block's centre (the nearest waypoint's when no
    square covers the centre itself); ``NO_ROOM`` where nothing saw the block, or the waypoint
    stood outside every room or outside the crop. What a room classifier would have been asked
    about when the cell was first seen: :class:`~lrognav.inference.inputs.RoomViewMap` keeps
    the same at run time."""
    out = spec.input_size_cells
    size = sample.crop_size_cells
    result = np.full((out, out), NO_ROOM, np.int16)
    seen = block_or(sample.visible.astype(np.uint32), out) != 0
    if not seen.any() or len(sample.path_cells) == 0:
        return result
    centres = block_centres(size, out)
    bi, bj = np.nonzero(seen)
    house_row, house_col = crop_to_house(
        centres[bi], centres[bj], sample.centre_cell, sample.rotation_rad, size
    )
    path = np.asarray(sample.path_cells, np.float64).reshape(-1, 2)
    # Chebyshev distance beyond the view square, per (block, waypoint); the first waypoint at
    # the least excess is the first that saw it (excess 0) or the nearest one
    first = np.empty(len(bi), np.int64)
    chunk = max(1, 2**22 // len(path))  # about 32 MB of distances at a time
    for a in range(0, len(bi), chunk):
        excess = np.maximum(
            np.maximum(
                np.abs(house_row[a : a + chunk, None] - path[None, :, 0]),
                np.abs(house_col[a : a + chunk, None] - path[None, :, 1]),
            )
            - visibility_half_cells,
            0.0,
        )
        first[a : a + chunk] = np.argmin(excess, axis=1)
    waypoints = np.rint(sample.house_to_crop(path)).astype(np.int64)
    inside = ((waypoints >= 0) & (waypoints < size)).all(axis=1)
    rooms = room_index_from_code(sample.room_code)
    waypoint_room = np.full(len(path), NO_ROOM, np.int16)
    w = waypoints[inside]
    waypoint_room[inside] = rooms[w[:, 0], w[:, 1]]
    result[bi, bj] = waypoint_room[first]
    return result
