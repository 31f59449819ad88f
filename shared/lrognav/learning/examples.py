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
    block_edges,
    block_or,
    check_target,
    geometry_arrays,
    unpack_channels,
)
from lrognav.learning.sample import PF_SCALE, Sample


@dataclass(frozen=True, eq=False)
class ModelLabels:
    """Training targets at the model's resolution.

    ``object`` ``(15, S, S)`` in [0, 1], ``area`` ``(1, S, S)`` in [0, 1], ``o2r`` ``(15, S, S)``
    in [-1, 1]: the mean label over the support cells of each block, 0 where a block has none
    (PONI learns zeros away from the frontiers). ``support`` ``(S, S)``: blocks holding frontier
    support; ``loss_mask`` ``(S, S)``: blocks holding any mapped cell of the complete map
    (PONI's ``loss_masks``).
    """

    object: np.ndarray
    area: np.ndarray
    o2r: np.ndarray
    support: np.ndarray
    loss_mask: np.ndarray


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


def labels_from_sample(sample: Sample, spec: InputSpec) -> ModelLabels:
    """The object, area and O2R targets of a sample at the model's resolution."""
    out = spec.input_size_cells
    size = sample.crop_size_cells
    # Labels live at the support cells only (Sample keeps them so): reduce those, not dense maps.
    flat = np.flatnonzero(sample.support.reshape(-1))
    mapped = sample.object_code.reshape(-1)[flat] != 0
    cells = flat[mapped]
    block_of = np.searchsorted(block_edges(size, out), np.arange(size), side="right") - 1
    block = block_of[cells // size] * out + block_of[cells % size]
    counts = np.bincount(block, minlength=out * out).astype(np.float64)
    has = counts > 0
    denom = np.where(has, counts, 1.0)

    def reduce(values_q: np.ndarray) -> np.ndarray:
        values = np.asarray(values_q, np.float64)[:, mapped] / PF_SCALE
        sums = np.stack([np.bincount(block, v, minlength=out * out) for v in values])
        return (sums / denom).astype(np.float32).reshape(-1, out, out)

    obj = reduce(sample.object_pf_q[2:])
    area = reduce(sample.area_pf_q[None])
    o2r = reduce(sample.o2r_q)
    loss_mask = block_or(sample.object_code, out) != 0
    has = has.reshape(out, out)
    return ModelLabels(object=obj, area=area, o2r=o2r, support=has, loss_mask=loss_mask)
