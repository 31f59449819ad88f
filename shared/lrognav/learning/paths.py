"""Random shortest paths through a house and the area seen along them (lrog_spec 3.4 steps 1-3).

Consumes :class:`~lrognav.learning.complete.HouseMaps` (floor and its 4-connected components) and
a ``numpy.random.Generator``; produces a start and a goal cell, the greedy FMM path between them
(waypoint cells ``(N, 2) int``, row/col of the house grid) and the visibility mask of the squares
around the waypoints.

PONI, and where this differs:
- Start: a random floor cell whose FMM from it reaches >= 20 cells; goal: a random reached cell.
  The cells an FMM from a floor cell reaches are exactly its 4-connected floor component (scikit-
  fmm only marches through edge neighbours; the tests check it), so the component labels answer
  the reachability question without that first FMM.
- Path: FMM from the goal over the floor, then PONI's ``FMMPlanner.get_short_term_goal`` from the
  start: the 11 x 11 block's ring ``16 < d^2 <= 25`` measured from the cell corner (PONI's half-cell
  offset, kept), steps whose drop exceeds 1.5 x their length set to 1, first argmin in raster
  order, stop within 0.25 m (5 cells) of the goal, at most 10 000 steps. The FMM runs on the
  component's bounding box only (bit-identical: every other cell is masked anyway). Where the
  descent stops decreasing (PONI's ``replan``), PONI keeps stepping until its 10 000-step limit;
  we end the path there, which gives the same visible area without the wasted iterations.
- Visibility: PONI's square ``[y - S, y + S)`` is one cell off-centre; we use the centred square
  ``[y - S, y + S]`` (side 2S + 1 = 61 cells = 3.05 m), so that the visible area turns with the
  house (the rotation test relies on it).
"""

from __future__ import annotations

import numpy as np

from lrognav.errors import LrognavError
from lrognav.learning.complete import HouseMaps, multi_goal_fmm
from lrognav.learning.config import DatasetConfig


class PathError(LrognavError, RuntimeError):
    """No start with enough reachable floor was found."""


def choose_start_goal(
    maps: HouseMaps, rng: np.random.Generator, config: DatasetConfig
) -> tuple[tuple[int, int], tuple[int, int]]:
    """PONI's random start (>= ``min_reachable_cells`` reachable) and random reachable goal."""
    labels = maps.floor_labels
    floor_flat = np.flatnonzero(labels.reshape(-1))
    width = labels.shape[1]
    for _ in range(config.max_start_tries):
        start = int(floor_flat[rng.integers(floor_flat.size)])
        component = int(labels.reshape(-1)[start])
        if maps.component_sizes[component] < config.min_reachable_cells:
            continue
        reachable = np.flatnonzero(labels.reshape(-1) == component)
        goal = int(reachable[rng.integers(reachable.size)])
        return divmod(start, width), divmod(goal, width)
    raise PathError(
        f"house {maps.name}: no start with {config.min_reachable_cells} reachable cells in "
        f"{config.max_start_tries} tries"
    )


def _ring(step: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Offsets of PONI's step ring (plus the centre) and its ``dist_mask`` values."""
    size = 2 * step + 1
    i, j = np.mgrid[0:size, 0:size]
    d2 = (i + 0.5 - step) ** 2 + (j + 0.5 - step) ** 2
    mask = (d2 <= step**2) & (d2 > (step - 1) ** 2)
    mask[step, step] = True
    dist = np.where(d2 <= step**2, np.maximum(5.0, np.sqrt(d2)), 1e-10)
    di, dj = np.nonzero(mask)  # raster order, as PONI's argmin over the block
    return di - step, dj - step, dist[di, dj]


def fmm_path(
    maps: HouseMaps,
    start: tuple[int, int],
    goal: tuple[int, int],
    config: DatasetConfig,
) -> np.ndarray:
    """Greedy FMM descent from ``start`` to ``goal``: waypoints ``(N, 2) int32`` (row, col)."""
    labels = maps.floor_labels
    component = labels[start]
    if component == 0 or labels[goal] != component:
        raise PathError(f"house {maps.name}: {start} and {goal} are not on one floor component")
    rows, cols = np.nonzero(labels == component)
    r0, r1, c0, c1 = rows.min(), rows.max() + 1, cols.min(), cols.max() + 1
    window = labels[r0:r1, c0:c1] == component
    goal_mask = np.zeros(window.shape, bool)
    goal_mask[goal[0] - r0, goal[1] - c0] = True
    dist = multi_goal_fmm(window, goal_mask).astype(np.float64)

    step = config.step_size_cells
    di, dj, dist_mask = _ring(step)
    # PONI pads with shape[0] ** 2; any value above every distance acts the same.
    big = float(max(maps.shape) ** 2)
    padded = np.pad(dist, step, constant_values=big)
    centre = int(np.flatnonzero((di == 0) & (dj == 0))[0])
    r, c = start[0] - r0, start[1] - c0
    path = [(start[0], start[1])]
    for _ in range(config.max_path_steps):
        values = padded[r + step + di, c + step + dj]
        here = values[centre]
        if here < config.stop_distance_cells:
            break
        delta = values - here
        delta[delta / dist_mask < -1.5] = 1.0
        k = int(np.argmin(delta))
        if delta[k] > -0.0001:
            break  # PONI's replan: no neighbour is closer; see the module doc
        r, c = r + int(di[k]), c + int(dj[k])
        path.append((r + r0, c + c0))
    return np.asarray(path, dtype=np.int32)


def visibility_mask(shape: tuple[int, int], path: np.ndarray, config: DatasetConfig) -> np.ndarray:
    """Union of the centred ``(2S + 1)^2`` squares around the waypoints, ``(H, W) bool``."""
    s = config.visibility_half_cells
    h, w = shape
    vis = np.zeros(shape, bool)
    for r, c in np.asarray(path, dtype=np.int64).reshape(-1, 2):
        vis[max(r - s, 0) : min(r + s + 1, h), max(c - s, 0) : min(c + s + 1, w)] = True
    return vis
