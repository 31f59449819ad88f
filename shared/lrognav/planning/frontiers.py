"""Frontiers of the online map, their clusters, and the nearest reachable one by geodesic distance.

Consumes the online map's obstacle and explored channels ``(H, W)`` (values in [0, 1], or bool),
a traversible mask (:func:`lrognav.planning.fmm_planner.traversible_map`) and the agent's cell;
produces frontier masks ``(H, W) bool``, :class:`FrontierClusters` (labels and sizes), geodesic
distance fields from the agent (:class:`~lrognav.planning.geodesic.DistanceField`, cells) and a
:class:`FrontierChoice`.

Frontier (PONI's rule, lrog_spec 3.5, on the online map): free = explored and not obstacle, with
PONI's thresholds (``explored >= 0.5``, ``obstacle < 0.5``); unknown = not explored; a frontier
cell is a free cell with an unknown 4-neighbour, cells beyond the map counting as known (PONI's
zero padding). PONI dilates its GT free channel 7 x 7 first because those maps have gaps;
``dilate_free_cells`` reproduces that, off by default for the online map.

Reaching a frontier means what it means to the planner: the planner dilates a goal cell by
``reach_cells`` (disk(10), 50 cm) and walks into that disk, so a frontier cell's geodesic distance
here is the smallest agent distance within ``reach_cells`` of it (a grey erosion of the field by
the same disk). A frontier whose disk holds no reachable cell is unreachable. Frontier cells are
often not traversible themselves (the obstacle dilation covers free cells near walls), which is
why the plain field value at the cell would not do.

The nearest reachable frontier is searched with a growing narrow band: a field exact below
``limit`` gives exact reach distances below ``limit`` (a disk's minimum is below the limit only if
one of its cells is), so the first band holding a candidate holds the nearest one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from lrognav.grid import disk as grid_disk
from lrognav.planning.geodesic import DistanceField, geodesic_field, window_for

_FREE_THRESHOLD = 0.5


def free_cells(obstacle: np.ndarray, explored: np.ndarray) -> np.ndarray:
    """Explored, non-obstacle cells ``(H, W) bool`` (PONI's ``do_proc`` free channel)."""
    obstacle = np.asarray(obstacle)
    explored = np.asarray(explored)
    if obstacle.ndim != 2 or obstacle.shape != explored.shape:
        raise ValueError(
            f"obstacle and explored must be equal 2-D maps, got {obstacle.shape}, {explored.shape}"
        )
    return (obstacle < _FREE_THRESHOLD) & (explored >= _FREE_THRESHOLD)


def frontier_mask(
    obstacle: np.ndarray, explored: np.ndarray, *, dilate_free_cells: int = 0
) -> np.ndarray:
    """Free cells with an unknown 4-neighbour, ``(H, W) bool``.

    ``dilate_free_cells=3`` is PONI's 7 x 7 max-pool of the free channel before the test (its
    explored channel then includes the dilated free cells, as PONI's does).
    """
    free = free_cells(obstacle, explored)
    known = np.asarray(explored) >= _FREE_THRESHOLD
    if dilate_free_cells > 0:
        size = 2 * dilate_free_cells + 1
        free = cv2.dilate(free.astype(np.uint8), np.ones((size, size), np.uint8)).astype(bool)
        known = known | free
    unknown = ~known
    near_unknown = np.zeros_like(free)
    near_unknown[1:, :] |= unknown[:-1, :]
    near_unknown[:-1, :] |= unknown[1:, :]
    near_unknown[:, 1:] |= unknown[:, :-1]
    near_unknown[:, :-1] |= unknown[:, 1:]
    return free & near_unknown


@dataclass(frozen=True)
class FrontierClusters:
    """Connected frontier clusters: ``labels`` (H, W) int32 (0 = none, k = cluster k)."""

    labels: np.ndarray
    sizes_cells: np.ndarray  # (K + 1,), index 0 unused (0)
    centroids: np.ndarray  # (K + 1, 2) row, col; index 0 unused

    @property
    def count(self) -> int:
        return int(self.sizes_cells.shape[0] - 1)

    def mask(self, min_cells: int = 1) -> np.ndarray:
        """Frontier cells that belong to clusters of at least ``min_cells`` cells."""
        keep = self.sizes_cells >= max(min_cells, 1)
        keep[0] = False
        return keep[self.labels]


def frontier_clusters(frontier: np.ndarray, *, connectivity: int = 8) -> FrontierClusters:
    """Label the connected clusters of a frontier mask (8-connected: frontiers run diagonally)."""
    frontier = np.asarray(frontier, dtype=bool)
    if frontier.ndim != 2:
        raise ValueError(f"frontier must be a 2-D mask, got shape {frontier.shape}")
    if connectivity not in (4, 8):
        raise ValueError(f"connectivity must be 4 or 8, got {connectivity}")
    n, labels, stats, centroids = cv2.connectedComponentsWithStats(
        frontier.astype(np.uint8), connectivity=connectivity, ltype=cv2.CV_32S
    )
    sizes = stats[:, cv2.CC_STAT_AREA].astype(np.int64)
    sizes[0] = 0
    rc = np.zeros((n, 2))
    rc[:, 0], rc[:, 1] = centroids[:, 1], centroids[:, 0]  # OpenCV gives (x, y)
    rc[0] = np.nan
    return FrontierClusters(labels=labels, sizes_cells=sizes, centroids=rc)


def _agent_source(shape: tuple[int, int], row: int, col: int) -> np.ndarray:
    h, w = shape
    if not (0 <= row < h and 0 <= col < w):
        raise ValueError(f"agent cell ({row}, {col}) is outside the {h} x {w} map")
    source = np.zeros(shape, dtype=bool)
    source[row, col] = True
    return source


def agent_distance_field(
    traversible: np.ndarray,
    agent_row: int,
    agent_col: int,
    *,
    limit_cells: float = math.inf,
) -> DistanceField:
    """FMM distance (cells) from the agent's cell over ``traversible``; exact below the limit."""
    traversible = np.asarray(traversible, dtype=bool)
    return geodesic_field(
        traversible, _agent_source(traversible.shape, agent_row, agent_col), limit_cells
    )


def reach_distances(field: DistanceField, reach_cells: int) -> DistanceField:
    """Per cell, the smallest field value within ``disk(reach_cells)``: distance to reach it.

    Exact where below the field's limit (see the module doc); ``inf`` elsewhere. The window is
    the field's grown by ``reach_cells`` (a cell just outside the field's window can still be
    within reach of one inside it).
    """
    if reach_cells < 0:
        raise ValueError(f"reach_cells must be >= 0, got {reach_cells}")
    h, w = field.grid_shape
    r0, r1, c0, c1 = field.bounds
    g0, g1 = max(r0 - reach_cells, 0), min(r1 + reach_cells, h)
    k0, k1 = max(c0 - reach_cells, 0), min(c1 + reach_cells, w)
    values = np.full((g1 - g0, k1 - k0), np.inf)
    values[r0 - g0 : r1 - g0, c0 - k0 : c1 - k0] = field.values_cells
    if reach_cells > 0:
        # cv2.erode pads with DBL_MAX, so the array edge invents no distances; it also turns
        # every inf into DBL_MAX, undone below.
        values = cv2.erode(values, grid_disk(reach_cells, np.uint8))
    values[(values >= field.limit_cells) | (values >= np.finfo(np.float64).max)] = np.inf
    return DistanceField(
        values_cells=values,
        row0=g0,
        col0=k0,
        grid_shape=field.grid_shape,
        limit_cells=field.limit_cells,
        marched_cells=field.marched_cells,
    )


@dataclass(frozen=True)
class FrontierChoice:
    """The chosen frontier cell, its reach distance (cells) and the fields it was chosen on."""

    row: int
    col: int
    distance_cells: float
    field: DistanceField  # agent distance, exact below field.limit_cells
    reach: DistanceField  # reach distance of every cell, same window and limit
    excluded_fallback: bool  # True when only frontiers inside the exclusion square were left


def nearest_reachable_frontier(
    traversible: np.ndarray,
    frontier: np.ndarray,
    agent_row: int,
    agent_col: int,
    *,
    reach_cells: int = 10,
    exclude_radius_cells: int = 20,
    initial_limit_cells: float = 100.0,
) -> FrontierChoice | None:
    """The frontier cell with the smallest geodesic reach distance from the agent, or None.

    Frontier cells inside the ``(2r + 1)^2`` square around the agent are ignored (PONI's
    ``mask_nearest_locations``, 1 m = 20 cells at 5 cm) unless no other frontier is reachable.
    Ties go to the first cell in raster order. The band starts at ``initial_limit_cells`` and
    doubles until a candidate appears or the whole map is marched.
    """
    traversible = np.asarray(traversible, dtype=bool)
    frontier = np.asarray(frontier, dtype=bool)
    if frontier.shape != traversible.shape:
        raise ValueError(
            f"frontier shape {frontier.shape} differs from traversible {traversible.shape}"
        )
    if not initial_limit_cells > 0:
        raise ValueError(f"initial_limit_cells must be > 0, got {initial_limit_cells}")
    if not frontier.any():
        return None
    source = _agent_source(traversible.shape, agent_row, agent_col)
    allowed = frontier.copy()
    allowed[
        max(agent_row - exclude_radius_cells, 0) : agent_row + exclude_radius_cells + 1,
        max(agent_col - exclude_radius_cells, 0) : agent_col + exclude_radius_cells + 1,
    ] = False
    box = (agent_row, agent_row + 1, agent_col, agent_col + 1)
    full = (0, traversible.shape[0], 0, traversible.shape[1])
    limit = initial_limit_cells
    while True:
        if window_for(box, traversible.shape, limit) == full:
            limit = math.inf
        field = geodesic_field(traversible, source, limit)
        reach = reach_distances(field, reach_cells)
        r0, r1, c0, c1 = reach.bounds
        for candidates, fallback in ((allowed, False), (frontier, True)):
            if fallback and math.isfinite(limit):
                break  # excluded frontiers only count once nothing else can be reached at all
            values = np.where(candidates[r0:r1, c0:c1], reach.values_cells, np.inf)
            flat = int(np.argmin(values))
            i, j = divmod(flat, values.shape[1])
            if math.isfinite(values[i, j]):
                return FrontierChoice(
                    row=r0 + i,
                    col=c0 + j,
                    distance_cells=float(values[i, j]),
                    field=field,
                    reach=reach,
                    excluded_fallback=fallback,
                )
        if not math.isfinite(limit):
            return None
        limit *= 2.0
