"""Exact Fast-Marching geodesic distances on occupancy grids, on the smallest window that is exact.

Consumes a passable mask ``(H, W) bool`` and a source mask ``(H, W) bool`` (the zero contour: the
dilated goal for the planner, the agent's cell for frontier search); produces a
:class:`DistanceField`: scikit-fmm ``distance`` (order 2, ``dx`` = 1 cell) in **cells** over a
window of the grid, ``+inf`` where a cell is unreachable or at least ``limit_cells`` away.
Source cells are always marched (as SemExp does: a goal cell inside an obstacle is still a goal);
every other non-passable cell is masked.

Why the window is exact (bit for bit, the tests check it). Fast Marching accepts cells in
increasing distance order, and a cell's value only depends on neighbours already accepted. Run
with a narrow band ``limit_cells`` on a window that holds every source, the march is the full-grid
march, step for step, until it accepts a cell on the window's edge: only then could a cell outside
the window join in. So if no cell on an inner edge of the window (an edge that is not the grid's
own edge) ends up below the limit, every value below the limit is the full-grid value and every
cell left at ``+inf`` is at least ``limit_cells`` away in the full grid too. The window is the
sources' bounding box grown by the limit plus 5 % and 3 cells (FMM distances are not shorter than
straight lines by more than that), and :func:`geodesic_field` checks the edge condition after
every windowed march, re-marching on the whole grid when it fails, so the shortcut is never taken
on trust. Without a limit the whole grid is marched.

Pitfall found here: scikit-fmm reads the buffer of a non-contiguous array as if it were contiguous
(a sliced window gives wrong answers or "no zero contour"), so every window is copied.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import skfmm

# Relative and absolute slack between the narrow-band limit and the window margin; see module doc.
_WINDOW_SLACK = 1.05
_WINDOW_PAD_CELLS = 3


@dataclass(frozen=True)
class DistanceField:
    """FMM distances (cells) on a window of a grid; exact wherever finite.

    ``values_cells[i, j]`` is the distance of grid cell ``(row0 + i, col0 + j)``; ``+inf`` means
    unreachable or at least ``limit_cells`` away (``limit_cells`` is ``inf`` when the march was not
    cut short, and then ``+inf`` means unreachable). Cells outside the window are at least
    ``limit_cells`` away or unreachable.
    """

    values_cells: np.ndarray
    row0: int
    col0: int
    grid_shape: tuple[int, int]
    limit_cells: float
    marched_cells: int

    @property
    def bounds(self) -> tuple[int, int, int, int]:
        """(row0, row1, col0, col1) of the window, half-open."""
        h, w = self.values_cells.shape
        return self.row0, self.row0 + h, self.col0, self.col0 + w

    def at(self, row: int, col: int) -> float:
        """Distance of one grid cell; ``inf`` outside the window."""
        r, c = row - self.row0, col - self.col0
        h, w = self.values_cells.shape
        if 0 <= r < h and 0 <= c < w:
            return float(self.values_cells[r, c])
        return math.inf

    def patch(self, row: int, col: int, radius_cells: int) -> np.ndarray:
        """The ``(2r+1, 2r+1)`` block centred on a cell, ``inf`` where outside the window."""
        size = 2 * radius_cells + 1
        out = np.full((size, size), np.inf)
        r0, r1, c0, c1 = self.bounds
        top, left = row - radius_cells, col - radius_cells
        a0, a1 = max(top, r0), min(top + size, r1)
        b0, b1 = max(left, c0), min(left + size, c1)
        if a0 < a1 and b0 < b1:
            out[a0 - top : a1 - top, b0 - left : b1 - left] = self.values_cells[
                a0 - r0 : a1 - r0, b0 - c0 : b1 - c0
            ]
        return out

    def to_grid(self) -> np.ndarray:
        """The field on the whole grid, ``(H, W) float64``, ``inf`` outside the window."""
        out = np.full(self.grid_shape, np.inf)
        r0, r1, c0, c1 = self.bounds
        out[r0:r1, c0:c1] = self.values_cells
        return out


def _check_masks(passable: np.ndarray, sources: np.ndarray) -> None:
    if passable.ndim != 2:
        raise ValueError(f"passable must be a 2-D mask, got shape {passable.shape}")
    if sources.shape != passable.shape:
        raise ValueError(
            f"sources shape {sources.shape} differs from passable shape {passable.shape}"
        )


def _bbox(mask: np.ndarray) -> tuple[int, int, int, int] | None:
    rows = np.flatnonzero(mask.any(axis=1))
    if rows.size == 0:
        return None
    cols = np.flatnonzero(mask.any(axis=0))
    return int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1


def _march(
    passable: np.ndarray,
    sources: np.ndarray,
    bounds: tuple[int, int, int, int],
    limit_cells: float,
) -> tuple[DistanceField, bool]:
    """One scikit-fmm run on a window; returns the field and whether an inner edge was reached."""
    r0, r1, c0, c1 = bounds
    src = sources[r0:r1, c0:c1]
    phi = np.where(src, 0.0, 1.0)  # a fresh contiguous array, see the module's pitfall note
    mask = np.ascontiguousarray(~(passable[r0:r1, c0:c1] | src))
    narrow = limit_cells if math.isfinite(limit_cells) else 0.0
    raw = skfmm.distance(np.ma.MaskedArray(phi, mask), dx=1.0, narrow=narrow)
    values = np.ma.filled(np.ma.asarray(raw, dtype=np.float64), np.inf)
    if math.isfinite(limit_cells):
        values[values >= limit_cells] = np.inf
    h, w = passable.shape
    touched = False
    if math.isfinite(limit_cells):
        edges = []
        if r0 > 0:
            edges.append(values[0, :])
        if r1 < h:
            edges.append(values[-1, :])
        if c0 > 0:
            edges.append(values[:, 0])
        if c1 < w:
            edges.append(values[:, -1])
        touched = any(bool(np.isfinite(e).any()) for e in edges)
    field = DistanceField(
        values_cells=values,
        row0=r0,
        col0=c0,
        grid_shape=(h, w),
        limit_cells=limit_cells,
        marched_cells=(r1 - r0) * (c1 - c0),
    )
    return field, touched


def window_for(
    sources_bounds: tuple[int, int, int, int], grid_shape: tuple[int, int], limit_cells: float
) -> tuple[int, int, int, int]:
    """The window :func:`geodesic_field` marches for sources in ``sources_bounds``."""
    h, w = grid_shape
    if not math.isfinite(limit_cells):
        return 0, h, 0, w
    margin = math.ceil(limit_cells * _WINDOW_SLACK) + _WINDOW_PAD_CELLS
    r0, r1, c0, c1 = sources_bounds
    return max(r0 - margin, 0), min(r1 + margin, h), max(c0 - margin, 0), min(c1 + margin, w)


def geodesic_field(
    passable: np.ndarray,
    sources: np.ndarray,
    limit_cells: float = math.inf,
    *,
    windowed: bool = True,
) -> DistanceField:
    """FMM distance (cells) from ``sources`` through ``passable`` cells, exact below the limit.

    ``limit_cells=inf`` marches everything (the result equals one plain scikit-fmm call on the
    whole grid). A finite limit marches a narrow band on a window around the sources and falls back
    to the whole grid (same limit) if the window's exactness condition fails. ``windowed=False``
    keeps the narrow band but always uses the whole grid, the reference the tests compare with.
    """
    passable = np.asarray(passable, dtype=bool)
    sources = np.asarray(sources, dtype=bool)
    _check_masks(passable, sources)
    if not limit_cells > 0:
        raise ValueError(f"limit_cells must be > 0 (inf for no limit), got {limit_cells}")
    box = _bbox(sources)
    if box is None:
        raise ValueError("sources is empty: Fast Marching needs at least one source cell")
    full = (0, passable.shape[0], 0, passable.shape[1])
    bounds = window_for(box, passable.shape, limit_cells) if windowed else full
    field, touched = _march(passable, sources, bounds, limit_cells)
    if touched:
        field, _ = _march(passable, sources, full, limit_cells)
        field = DistanceField(
            values_cells=field.values_cells,
            row0=0,
            col0=0,
            grid_shape=field.grid_shape,
            limit_cells=limit_cells,
            marched_cells=field.marched_cells + (bounds[1] - bounds[0]) * (bounds[3] - bounds[2]),
        )
    return field


def connected_to_sources(passable: np.ndarray, sources: np.ndarray) -> np.ndarray:
    """Cells 4-connected to a source through passable cells (sources count as passable).

    4-connectivity because scikit-fmm's stencil only looks along rows and columns: a region that
    touches the rest only diagonally is never marched, so it is not connected here either.
    """
    passable = np.asarray(passable, dtype=bool)
    sources = np.asarray(sources, dtype=bool)
    _check_masks(passable, sources)
    open_cells = (passable | sources).astype(np.uint8)
    n_labels, labels = cv2.connectedComponents(open_cells, connectivity=4, ltype=cv2.CV_32S)
    lut = np.zeros(n_labels, dtype=bool)
    lut[np.unique(labels[sources])] = True
    lut[0] = False  # label 0 is the closed cells
    return lut[labels]


# scikit-fmm's second-order update of a cell reads up to 2 cells along its row and its column.
_STENCIL_REACH_CELLS = 2
_STENCIL_KERNEL = np.ones((2 * _STENCIL_REACH_CELLS + 1,) * 2, np.uint8)


def exact_below(field: DistanceField, marched_on: np.ndarray, passable: np.ndarray) -> float:
    """Below what distance ``field`` (marched on ``marched_on``, same sources, any limit) is
    still, value for value, the field a march on ``passable`` gives.

    Fast Marching fixes cells in increasing distance order, each from already fixed neighbours
    within the stencil's reach (2 cells along a row or column). A cell whose passability changed
    is only read once a cell within that reach is fixed, and a newly open cell is fixed no
    earlier than its first fixed neighbour, so the two marches agree on every cell below the
    smallest old distance within reach of a changed cell; cells past the old march's limit were
    never fixed, so the bound is at most that limit. The local planner reads no cell farther than
    the agent (:mod:`lrognav.planning.fmm_planner`), so its last field serves as long as the
    agent is below this bound: a map that changed behind the agent, beside it or beyond the goal
    costs no march. ``inf`` when nothing changed and the march was not cut short.
    """
    changed = marched_on != passable
    bound = field.limit_cells
    if not changed.any():
        return bound
    r0, r1, c0, c1 = field.bounds
    # Only the window's values are known; a changed cell outside it sits past the limit or is
    # unreachable, and so is every cell it could make smaller (the induction above).
    near = cv2.dilate(changed[r0:r1, c0:c1].astype(np.uint8), _STENCIL_KERNEL).astype(bool)
    values = field.values_cells[near]
    if values.size:
        bound = min(bound, float(values.min()))
    return bound
