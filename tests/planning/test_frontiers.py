"""Frontiers on hand-made maps with known answers, and the geodesically nearest one."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lrognav.planning import (
    agent_distance_field,
    frontier_clusters,
    frontier_mask,
    nearest_reachable_frontier,
    reach_distances,
    traversible_map,
)
from tests.planning.maps import box_walls, empty, random_rectangles


def room(explored_cols: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """A 40 x 40 room (walls 1 cell) in a 60 x 60 map, explored over a column range."""
    obstacle = empty(60)
    box_walls(obstacle, 10, 50, 10, 50)
    explored = np.zeros_like(obstacle)
    explored[10:50, explored_cols[0] : explored_cols[1]] = 1
    return obstacle, explored


def test_half_explored_room_has_its_frontier_exactly_on_the_boundary() -> None:
    obstacle, explored = room((10, 30))
    frontier = frontier_mask(obstacle, explored)
    expected = np.zeros_like(frontier)
    expected[11:49, 29] = True  # interior cells of the last explored column
    assert np.array_equal(frontier, expected)


def test_fully_explored_closed_room_has_no_frontier() -> None:
    obstacle, explored = room((10, 50))
    assert not frontier_mask(obstacle, explored).any()


def test_cells_beyond_the_map_count_as_known() -> None:
    obstacle = empty(20)
    explored = np.ones_like(obstacle)
    assert not frontier_mask(obstacle, explored).any()


def test_poni_free_dilation_option() -> None:
    obstacle, explored = room((10, 30))
    dilated = frontier_mask(obstacle, explored, dilate_free_cells=3)
    # free grows 3 cells into the unknown half (and through the walls), so the boundary moves
    assert dilated[20, 32] and not dilated[20, 29]


def test_clusters_and_their_sizes() -> None:
    frontier = np.zeros((30, 30), dtype=bool)
    frontier[5, 2:10] = True
    frontier[20:26, 20] = True
    frontier[21, 21] = True  # diagonal neighbours join with 8-connectivity
    frontier[10, 28] = True
    clusters = frontier_clusters(frontier)
    assert clusters.count == 3
    assert sorted(clusters.sizes_cells[1:].tolist()) == [1, 7, 8]
    assert clusters.mask(min_cells=5).sum() == 15
    label = clusters.labels[5, 2]
    assert clusters.centroids[label].tolist() == pytest.approx([5.0, 5.5])


def wall_between() -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
    """A wall hides the straight-line nearest frontier; the other one is nearer to walk to."""
    obstacle = empty(120)
    obstacle[0:100, 40:45] = 1  # open only at the bottom (rows 100..119)
    frontier = np.zeros_like(obstacle, dtype=bool)
    frontier[60, 60] = True  # 40 cells away in a straight line, ~120 on foot
    frontier[20, 5] = True  # 42.7 cells away, in the open
    return obstacle, frontier, (60, 20)


def test_nearest_reachable_frontier_is_the_geodesic_nearest() -> None:
    obstacle, frontier, (ar, ac) = wall_between()
    trav = traversible_map(obstacle, agent_cell=(ar, ac))
    choice = nearest_reachable_frontier(trav, frontier, ar, ac)
    assert choice is not None
    assert (choice.row, choice.col) == (20, 5)
    assert choice.distance_cells == pytest.approx(math.hypot(40, 15) - 10, abs=1.5)
    hidden = choice.reach.at(60, 60)
    assert math.isinf(hidden) or hidden > 80  # behind the wall: far, or beyond the band
    assert not choice.excluded_fallback


def test_frontiers_near_the_agent_are_ignored_unless_nothing_else_is_left() -> None:
    obstacle, frontier, (ar, ac) = wall_between()
    trav = traversible_map(obstacle, agent_cell=(ar, ac))
    frontier[60, 30] = True  # 10 cells away: inside PONI's 1 m square
    choice = nearest_reachable_frontier(trav, frontier, ar, ac)
    assert (choice.row, choice.col) == (20, 5)
    only_near = np.zeros_like(frontier)
    only_near[60, 30] = True
    choice = nearest_reachable_frontier(trav, only_near, ar, ac)
    assert (choice.row, choice.col) == (60, 30) and choice.excluded_fallback


def test_unreachable_frontier_is_not_chosen() -> None:
    obstacle = empty(80)
    box_walls(obstacle, 40, 80, 40, 80, t=3)
    frontier = np.zeros_like(obstacle, dtype=bool)
    frontier[60, 60] = True  # inside a closed box, 13+ cells from any reachable cell
    trav = traversible_map(obstacle, agent_cell=(10, 10))
    assert nearest_reachable_frontier(trav, frontier, 10, 10) is None
    assert nearest_reachable_frontier(trav, np.zeros_like(frontier), 10, 10) is None


def test_reach_counts_the_planner_goal_disk() -> None:
    obstacle = empty(100)
    obstacle[50, 80] = 1
    trav = traversible_map(obstacle, agent_cell=(50, 20))
    field = agent_distance_field(trav, 50, 20)
    assert math.isinf(field.at(50, 78))  # inside the obstacle dilation: not traversible
    reach = reach_distances(field, 10)
    assert reach.at(50, 78) == pytest.approx(48.0, abs=1.0)  # 10 cells short of the cell
    assert reach.at(50, 20) == 0.0


def test_band_search_equals_a_whole_map_search() -> None:
    rng = np.random.default_rng(5)
    for _ in range(5):
        obstacle = random_rectangles(rng, 200, 40, 35)
        ar, ac = (int(v) for v in rng.integers(0, 200, 2))
        trav = traversible_map(obstacle, agent_cell=(ar, ac))
        frontier = (rng.random((200, 200)) > 0.9995) & (obstacle < 0.5)
        got = nearest_reachable_frontier(trav, frontier, ar, ac, initial_limit_cells=20.0)
        reach = reach_distances(agent_distance_field(trav, ar, ac), 10).to_grid()
        allowed = frontier.copy()
        allowed[max(ar - 20, 0) : ar + 21, max(ac - 20, 0) : ac + 21] = False
        values = np.where(allowed, reach, np.inf)
        if not np.isfinite(values).any():
            values = np.where(frontier, reach, np.inf)
        if not np.isfinite(values).any():
            assert got is None
            continue
        expected = np.unravel_index(int(np.argmin(values)), values.shape)
        assert (got.row, got.col) == expected
        assert got.distance_cells == values[expected]


def test_errors_name_the_problem() -> None:
    with pytest.raises(ValueError, match="equal 2-D"):
        frontier_mask(empty(10), empty(11))
    with pytest.raises(ValueError, match="outside"):
        agent_distance_field(np.ones((10, 10), bool), 10, 3)
    with pytest.raises(ValueError, match="differs"):
        nearest_reachable_frontier(np.ones((10, 10), bool), np.ones((9, 9), bool), 1, 1)
