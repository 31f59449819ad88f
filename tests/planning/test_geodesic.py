"""The windowed narrow-band FMM equals a whole-map scikit-fmm run, bit for bit."""

from __future__ import annotations

import math

import numpy as np
import pytest
import skfmm

from lrognav.planning import connected_to_sources, geodesic_field
from lrognav.planning.geodesic import _march, exact_below, window_for
from tests.planning.maps import random_rectangles


def reference(passable: np.ndarray, sources: np.ndarray) -> np.ndarray:
    """One plain scikit-fmm call on the whole grid, SemExp's way; inf where unreachable."""
    phi = np.ma.MaskedArray(np.where(sources, 0.0, 1.0), mask=~(passable | sources))
    return np.ma.filled(np.ma.asarray(skfmm.distance(phi, dx=1)), np.inf)


@pytest.mark.parametrize("seed", range(6))
def test_windowed_band_equals_full_march(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = 160
    passable = random_rectangles(rng, n, 30, 30) < 0.5
    sources = np.zeros((n, n), dtype=bool)
    r, c = rng.integers(10, n - 10, 2)
    sources[r - 2 : r + 3, c - 2 : c + 3] = True
    full = reference(passable, sources)
    for limit in (15.0, 40.0, 90.0, math.inf):
        field = geodesic_field(passable, sources, limit)
        got = field.to_grid()
        below = full < limit
        assert np.array_equal(np.isfinite(got), below), limit
        assert np.array_equal(got[below], full[below]), limit  # bitwise, not approximately
        if math.isfinite(limit):
            assert field.marched_cells < n * n or limit > n / 2


def test_sources_inside_obstacles_are_marched() -> None:
    # An object inside an obstacle whose dilated goal spills into free space, as in the planner.
    passable = np.ones((40, 40), dtype=bool)
    passable[10:20, 10:20] = False
    sources = np.zeros_like(passable)
    sources[13:18, 17:22] = True
    field = geodesic_field(passable, sources, 30.0)
    assert field.at(15, 17) == 0.0
    assert math.isinf(field.at(15, 16))  # a masked obstacle cell next to the source
    assert math.isfinite(field.at(25, 25))


def test_connectivity_matches_fmm_reachability() -> None:
    rng = np.random.default_rng(7)
    for _ in range(4):
        passable = random_rectangles(rng, 120, 60, 25) < 0.5
        sources = np.zeros_like(passable)
        sources[60, 60] = True
        assert np.array_equal(
            connected_to_sources(passable, sources), np.isfinite(reference(passable, sources))
        )


def test_diagonal_gap_is_not_a_passage() -> None:
    passable = np.zeros((5, 5), dtype=bool)
    passable[1, 1] = passable[2, 2] = True  # touch only at a corner
    sources = np.zeros_like(passable)
    sources[1, 1] = True
    assert not connected_to_sources(passable, sources)[2, 2]
    assert math.isinf(geodesic_field(passable, sources).at(2, 2))


def test_non_contiguous_inputs_give_the_same_field() -> None:
    rng = np.random.default_rng(3)
    passable = random_rectangles(rng, 200, 40, 30) < 0.5
    sources = np.zeros_like(passable)
    sources[100, 100] = True
    big_p = np.zeros((200, 400), dtype=bool)
    big_s = np.zeros_like(big_p)
    big_p[:, ::2], big_s[:, ::2] = passable, sources
    a = geodesic_field(passable, sources, 50.0).to_grid()
    b = geodesic_field(big_p[:, ::2], big_s[:, ::2], 50.0).to_grid()
    assert np.array_equal(a, b)


def test_errors_name_the_problem() -> None:
    passable = np.ones((10, 10), dtype=bool)
    with pytest.raises(ValueError, match="sources is empty"):
        geodesic_field(passable, np.zeros_like(passable))
    with pytest.raises(ValueError, match="differs"):
        geodesic_field(passable, np.ones((9, 10), dtype=bool))
    with pytest.raises(ValueError, match="limit_cells"):
        geodesic_field(passable, passable, 0.0)


def test_window_edge_guard_detects_a_band_that_reaches_the_edge() -> None:
    # The exactness guard itself: a window too small for the band must report it, so that
    # geodesic_field re-marches on the whole grid instead of trusting the window.
    passable = np.ones((60, 60), dtype=bool)
    sources = np.zeros_like(passable)
    sources[30, 30] = True
    _, touched = _march(passable, sources, (20, 41, 20, 41), 15.0)
    assert touched
    field, touched = _march(passable, sources, window_for((30, 31, 30, 31), (60, 60), 15.0), 15.0)
    assert not touched
    assert np.array_equal(field.to_grid(), geodesic_field(passable, sources, 15.0).to_grid())


@pytest.mark.parametrize("seed", range(4))
def test_exact_below_bounds_where_a_march_on_the_changed_map_agrees(seed: int) -> None:
    """Below the bound, the old field is the new map's field bit for bit; above it they differ
    somewhere (the bound is not vacuous)."""
    rng = np.random.default_rng(100 + seed)
    n = 160
    compared = differs_above = 0
    for trial in range(8):
        passable = random_rectangles(rng, n, 30, 30) < 0.5
        sources = np.zeros((n, n), dtype=bool)
        r, c = rng.integers(10, n - 10, 2)
        sources[r - 2 : r + 3, c - 2 : c + 3] = True
        limit = (40.0, 90.0, math.inf)[trial % 3]
        old = geodesic_field(passable, sources, limit)
        changed = passable.copy()
        for _ in range(int(rng.integers(1, 4))):  # a few cells seen anew: opened or closed
            cr, cc = rng.integers(0, n - 6, 2)
            changed[cr : cr + int(rng.integers(1, 6)), cc : cc + int(rng.integers(1, 6))] = (
                rng.random() < 0.5
            )
        bound = exact_below(old, passable, changed)
        new = geodesic_field(changed, sources, limit).to_grid()
        before = old.to_grid()
        keep = (before < bound) | (new < bound)
        assert np.array_equal(before[keep], new[keep]), (trial, bound)  # bitwise
        compared += int(keep.sum())
        differs_above += bool((before != new).any())
        if np.array_equal(changed, passable):
            assert bound == limit
    assert compared > 10_000  # the bound left most of the field usable
    assert differs_above > 0  # and the changes did change the field beyond it


def test_exact_below_of_a_change_next_to_the_sources_is_near_zero() -> None:
    passable = np.ones((60, 60), dtype=bool)
    sources = np.zeros_like(passable)
    sources[30, 30] = True
    field = geodesic_field(passable, sources)
    changed = passable.copy()
    changed[30, 32] = False
    assert exact_below(field, passable, changed) <= 1.0
    assert exact_below(field, passable, passable) == math.inf
