"""The map-anchored crop: block boundaries stay on the same map cells as the agent moves."""

from __future__ import annotations

import numpy as np
import pytest

from lrognav.inference.inputs import InputSpec, block_edges, block_period_cells, crop_window

SPEC = InputSpec(crop_size_cells=480, input_size_cells=128)


def edges_on_map(window) -> set[int]:
    return {window.top + int(e) for e in block_edges(SPEC.crop_size_cells, SPEC.input_size_cells)}


def test_the_block_period_is_the_smallest_shift_that_keeps_the_edges() -> None:
    assert block_period_cells(SPEC) == 15  # 480 / 128 = 3.75 cells a block: 4 blocks a period
    assert block_period_cells(InputSpec(crop_size_cells=480, input_size_cells=240)) == 2


def test_anchored_blocks_keep_their_map_cells_and_the_agent_stays_near_the_centre() -> None:
    rows = np.arange(200.0, 260.0, 0.7)
    anchored = [crop_window(r, 240.0, SPEC, "map") for r in rows]
    moving = [crop_window(r, 240.0, SPEC, "agent") for r in rows]
    period = block_period_cells(SPEC)
    union = set().union(*(edges_on_map(w) for w in anchored))
    first = edges_on_map(anchored[0])
    # every anchored edge lies on the one lattice of edges (shifted by whole periods)
    assert all(
        (e - min(first)) % period in {(x - min(first)) % period for x in first} for e in union
    )
    assert len({w.top for w in moving}) > 3 * len({w.top for w in anchored})
    for r, w in zip(rows, anchored, strict=True):
        assert abs((np.floor(r) - w.top) - SPEC.crop_size_cells // 2) <= period / 2
    with pytest.raises(ValueError, match="window anchor must be one of"):
        crop_window(0.0, 0.0, SPEC, "world")
