"""The agent's body: where its centre may stand, and how its disc slides along what blocks it.

Consumes a navigable grid (``House.navigable`` or any bool grid with its placement) or a
:class:`~lrognav.world.house.House`; produces :class:`DiscFootprint` (where a disc fits on a
navigable grid, exact clearances, translation with sliding), :class:`BodyFootprint`, the
footprint that motion (:mod:`lrognav.world.motion`), the sampler and the reachability check use,
and :func:`rendered_geometry`, the cells :mod:`lrognav.world.scene` draws solid above the floor
(walls, furniture, supports: ``obstacle``; objects: every cell of ``object_map``).

Geometry. The agent is a disc of ``radius_m`` (0.18 m, lrog_spec 2.3). A position is *valid* when
a disc of the house's *clearance* radius lies inside the union of navigable cell squares, i.e.
the exact Euclidean distance from the centre to the nearest non-navigable cell square (cells
outside the grid count as non-navigable) is at least that radius.
:attr:`DiscFootprint.valid_cells` is the same rule at cell centres: the navigable grid eroded by
the disc, with a structuring element built from exact point-to-square distances.

The clearance radius depends on what ``navigable`` means (:func:`centre_clearance_m`): on
procedural houses it is free floor, so the clearance is the body radius. On Gibson floors it is
Habitat's navmesh, which already holds agent *centre* positions (built with the body radius
kept off obstacles), sampled and dilated by disk(2); eroding it again by 0.18 m drops 19-36 % of
the navmesh samples and cuts 16 of the 25 training floors into pieces (the largest keeps 37-89 %
of the area; measured on train_info.pbz2), so there the centre only has to stay half a cell
inside navigable cells, which keeps every navigable cell, and so the connectivity, on all 25.
The body's radius is kept from what is drawn instead (:class:`BodyFootprint`, the agent's
footprint by default): Gibson walls are drawn the radius beyond the navigable map.

Collision and sliding (the rule, mimicking Habitat's navmesh ``try_step`` with sliding on):
a translation is cut into sub-steps no longer than ``substep_m``. A valid sub-step is taken.
A blocked one is shortened by bisection to the contact; the rest of it is projected onto the
tangent of the contact (the component along the normal that points from the nearest blocked
point to the agent is removed when it points into the obstacle) and taken if valid; failing
that, its two axis components are tried, the larger first. Against a straight wall the agent
therefore ends where Habitat's would: at the end point projected onto the wall line. Any blocked
sub-step marks the step as collided. Turning never collides (the disc is rotation-invariant).

Two rules hold together at every valid centre position (Habitat keeps the centre its radius,
0.18 m in SemExp's Gibson task config, from geometry):

- the centre keeps ``radius_m`` from every rendered geometry cell square, so the camera is never
  closer to a drawn wall or object than the body, and a collision happens where the body touches
  drawn geometry, which is where SemExp's collision rule (cells 0.1-0.3 m ahead) expects it;
- the centre keeps ``navigable_clearance_m`` from non-navigable cells, so it stays where
  geodesic distances, success and SPL are defined (SemExp's traversible map on Gibson floors).

On procedural houses the navigable grid is free floor and the clearance the body radius, so the
first rule adds only the few objects standing on navigable cells. On Gibson floors the
navigable grid already holds centre positions and the clearance is half a cell; walls are drawn
the body radius beyond it (:mod:`lrognav.world.gibson`), so the first rule binds only at objects,
furniture and thin walls.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import ndimage

from lrognav.world.house import NO_INSTANCE, House

AGENT_RADIUS_M = 0.18

# Bisection depth when shortening a blocked sub-step: 2**-10 of 2 cm is 0.02 mm.
_BISECTION_STEPS = 10
# Validity is compared with this slack so that sliding exactly along a wall at contact distance
# is not refused by round-off.
_VALID_EPS_M = 1e-9
# Re-projections of a blocked sub-step's remainder: enough to follow a staircase (45 deg) wall.
_MAX_SLIDES = 4


def centre_clearance_m(house: House, radius_m: float = AGENT_RADIUS_M) -> float:
    """How far the agent's centre must stay from ``house``'s non-navigable cells.

    ``radius_m`` for free-floor grids (procedural houses); half a cell for Gibson floors, whose
    navigable grid is already the set of centre positions (see the module docstring).
    """
    if house.source == "gibson":
        return 0.5 * house.resolution_m
    return radius_m


class DiscFootprint:
    """Where a disc of ``radius_m`` fits on a navigable grid; exact clearance queries.

    ``navigable[row, col]`` covers the square ``x in [origin_x_m + col*res, +res)``,
    ``y in [origin_y_m + row*res, +res)`` (the House convention: rows grow with +y).
    """

    def __init__(
        self,
        navigable: np.ndarray,
        resolution_m: float,
        origin_x_m: float = 0.0,
        origin_y_m: float = 0.0,
        radius_m: float = AGENT_RADIUS_M,
    ) -> None:
        navigable = np.asarray(navigable)
        if navigable.ndim != 2 or navigable.dtype != bool:
            raise ValueError(
                f"navigable must be a 2-D bool grid, got {navigable.dtype} {navigable.shape}"
            )
        if resolution_m <= 0 or radius_m <= 0:
            raise ValueError(
                f"resolution_m and radius_m must be positive, got {resolution_m}, {radius_m}"
            )
        self.resolution_m = float(resolution_m)
        self.origin_x_m = float(origin_x_m)
        self.origin_y_m = float(origin_y_m)
        self.radius_m = float(radius_m)
        self.shape: tuple[int, int] = navigable.shape  # type: ignore[assignment]
        # Cells farther than k cells (Chebyshev) cannot touch the disc: k * res >= radius + res.
        self._k = int(math.ceil(self.radius_m / self.resolution_m)) + 1
        k = self._k
        self._blocked = np.pad(~navigable, k, constant_values=True)
        window = np.ones((2 * k + 1, 2 * k + 1), bool)
        # Cells whose whole (2k+1)^2 window is navigable: clearance >= k cells from any point
        # inside them, so queries there skip the exact window scan.
        self._far = ndimage.binary_erosion(navigable, window, border_value=0)
        offs = np.arange(-k, k + 1, dtype=float)
        gap = np.maximum(np.abs(offs) - 0.5, 0.0)
        centre_to_square = np.hypot(gap[:, None], gap[None, :]) * self.resolution_m
        touching = centre_to_square < self.radius_m - _VALID_EPS_M
        self.valid_cells: np.ndarray = ndimage.binary_erosion(navigable, touching, border_value=0)
        self.valid_cells.setflags(write=False)

    @classmethod
    def from_house(cls, house: House, radius_m: float = AGENT_RADIUS_M) -> DiscFootprint:
        """The footprint of a disc of exactly ``radius_m`` on ``house.navigable``."""
        return cls(
            house.navigable, house.resolution_m, house.origin_x_m, house.origin_y_m, radius_m
        )

    @classmethod
    def for_agent(
        cls, house: House, radius_m: float = AGENT_RADIUS_M, clearance_m: float | None = None
    ) -> DiscFootprint:
        """The agent's footprint.

        ``clearance_m`` None: the body (:class:`BodyFootprint`): ``radius_m``
        from all rendered geometry and :func:`centre_clearance_m` inside the navigable grid.
        Given: the navigable grid eroded by ``clearance_m`` alone (the rule before the body).
        """
        if clearance_m is None:
            return BodyFootprint.for_house(house, radius_m)
        return cls.from_house(house, clearance_m)

    @property
    def horizon_m(self) -> float:
        """Clearances at or beyond this are reported as exactly this (a lower bound)."""
        return self._k * self.resolution_m

    def _nearest_blocked(self, x_m: float, y_m: float) -> tuple[float, float, float]:
        """(clearance_m, nearest blocked x, y); clearance saturates at ``horizon_m``."""
        u = (x_m - self.origin_x_m) / self.resolution_m
        v = (y_m - self.origin_y_m) / self.resolution_m
        col, row = math.floor(u), math.floor(v)
        h, w = self.shape
        if not (0 <= row < h and 0 <= col < w):
            return 0.0, x_m, y_m
        if self._far[row, col]:
            return self.horizon_m, math.nan, math.nan
        k = self._k
        # Padded index of cell (row, col) is (row + k, col + k); the window spans +-k around it.
        win = self._blocked[row : row + 2 * k + 1, col : col + 2 * k + 1]
        rr, cc = np.nonzero(win)
        if rr.size == 0:
            return self.horizon_m, math.nan, math.nan
        c0 = cc + (col - k)
        r0 = rr + (row - k)
        qx = np.clip(u, c0, c0 + 1)
        qy = np.clip(v, r0, r0 + 1)
        d = np.hypot(qx - u, qy - v)
        i = int(np.argmin(d))
        clearance = min(float(d[i]) * self.resolution_m, self.horizon_m)
        return (
            clearance,
            self.origin_x_m + float(qx[i]) * self.resolution_m,
            self.origin_y_m + float(qy[i]) * self.resolution_m,
        )

    def clearance_m(self, x_m: float, y_m: float) -> float:
        """Distance from a point to the nearest non-navigable cell square (0 off the grid).

        Exact below ``horizon_m`` (radius plus one cell), ``horizon_m`` beyond.
        """
        return self._nearest_blocked(x_m, y_m)[0]

    def is_valid(self, x_m: float, y_m: float) -> bool:
        """Whether the disc centred at (x, y) lies in navigable cells."""
        return self.clearance_m(x_m, y_m) >= self.radius_m - _VALID_EPS_M

    def contact_normal(self, x_m: float, y_m: float) -> tuple[float, float] | None:
        """Unit vector from the nearest blocked point to (x, y); None when nothing is near."""
        d, qx, qy = self._nearest_blocked(x_m, y_m)
        if math.isnan(qx) or d <= 0.0:
            return None
        return (x_m - qx) / d, (y_m - qy) / d

    def nearest_valid(
        self, x_m: float, y_m: float, max_distance_m: float
    ) -> tuple[float, float] | None:
        """The valid cell centre nearest to (x, y) within ``max_distance_m``, if any."""
        if self.is_valid(x_m, y_m):
            return x_m, y_m
        rows, cols = np.nonzero(self.valid_cells)
        if rows.size == 0:
            return None
        cx = self.origin_x_m + (cols + 0.5) * self.resolution_m
        cy = self.origin_y_m + (rows + 0.5) * self.resolution_m
        d = np.hypot(cx - x_m, cy - y_m)
        i = int(np.argmin(d))
        if d[i] > max_distance_m:
            return None
        return float(cx[i]), float(cy[i])

    # ---- translation with sliding -------------------------------------------------------------
    def _advance(self, x: float, y: float, dx: float, dy: float) -> tuple[float, float, bool]:
        """Take as much of (dx, dy) as fits: (x, y, whether all of it fitted)."""
        if self.is_valid(x + dx, y + dy):
            return x + dx, y + dy, True
        lo, hi = 0.0, 1.0
        for _ in range(_BISECTION_STEPS):
            mid = 0.5 * (lo + hi)
            if self.is_valid(x + mid * dx, y + mid * dy):
                lo = mid
            else:
                hi = mid
        return x + lo * dx, y + lo * dy, False

    def _slide(self, x: float, y: float, rx: float, ry: float) -> tuple[float, float]:
        """From a contact at (x, y), take what fits of the blocked remainder (rx, ry)."""
        for _ in range(_MAX_SLIDES):
            if math.hypot(rx, ry) < 1e-12:
                break
            candidates: list[tuple[float, float]] = []
            normal = self.contact_normal(x, y)
            if normal is not None:
                into = rx * normal[0] + ry * normal[1]
                if into < 0.0:
                    candidates.append((rx - into * normal[0], ry - into * normal[1]))
            axes = [(rx, 0.0), (0.0, ry)]
            if abs(ry) > abs(rx):
                axes.reverse()
            candidates.extend(a for a in axes if a != (0.0, 0.0))
            for cx, cy in candidates:
                x2, y2, free = self._advance(x, y, cx, cy)
                if (x2, y2) == (x, y):
                    continue
                taken = math.hypot(x2 - x, y2 - y) / math.hypot(cx, cy)
                x, y = x2, y2
                if free:
                    return x, y
                rx, ry = (1.0 - taken) * cx, (1.0 - taken) * cy
                break
            else:
                break
        return x, y

    def translate(
        self, x_m: float, y_m: float, dx_m: float, dy_m: float, substep_m: float = 0.02
    ) -> tuple[float, float, bool]:
        """Move a valid disc by (dx, dy) with sliding; returns (x, y, collided)."""
        length = math.hypot(dx_m, dy_m)
        if length == 0.0:
            return x_m, y_m, False
        n = max(1, math.ceil(length / substep_m))
        sx, sy = dx_m / n, dy_m / n
        x, y = x_m, y_m
        collided = False
        for _ in range(n):
            x1, y1, free = self._advance(x, y, sx, sy)
            if free:
                x, y = x1, y1
                continue
            collided = True
            taken = math.hypot(x1 - x, y1 - y) / math.hypot(sx, sy)
            x2, y2 = self._slide(x1, y1, (1.0 - taken) * sx, (1.0 - taken) * sy)
            if (x2, y2) == (x, y):
                # Wedged: later sub-steps point the same way and would be refused too.
                break
            x, y = x2, y2
        return x, y, collided


def rendered_geometry(house: House) -> np.ndarray:
    """Cells the scene draws solid above the floor: obstacles and every object cell."""
    return house.obstacle | (house.object_map != NO_INSTANCE)


class BodyFootprint(DiscFootprint):
    """A disc of ``radius_m`` off rendered geometry whose centre keeps ``navigable_clearance_m``
    inside the navigable grid. ``radius_m`` (the attribute) is the body radius."""

    def __init__(
        self,
        navigable: np.ndarray,
        geometry: np.ndarray,
        resolution_m: float,
        origin_x_m: float = 0.0,
        origin_y_m: float = 0.0,
        radius_m: float = AGENT_RADIUS_M,
        navigable_clearance_m: float = AGENT_RADIUS_M,
    ) -> None:
        geometry = np.asarray(geometry, bool)
        self._nav = DiscFootprint(
            navigable, resolution_m, origin_x_m, origin_y_m, navigable_clearance_m
        )
        super().__init__(~geometry, resolution_m, origin_x_m, origin_y_m, radius_m)
        self.navigable_clearance_m = float(navigable_clearance_m)
        valid = self.valid_cells & self._nav.valid_cells
        valid.setflags(write=False)
        self.valid_cells = valid

    @classmethod
    def for_house(
        cls,
        house: House,
        radius_m: float = AGENT_RADIUS_M,
        navigable_clearance_m: float | None = None,
    ) -> BodyFootprint:
        c = (
            centre_clearance_m(house, radius_m)
            if navigable_clearance_m is None
            else navigable_clearance_m
        )
        return cls(
            house.navigable,
            rendered_geometry(house),
            house.resolution_m,
            house.origin_x_m,
            house.origin_y_m,
            radius_m,
            c,
        )

    def clearance_m(self, x_m: float, y_m: float) -> float:
        """Distance to the nearest rendered geometry (0 off the navigable grid's margin)."""
        if not self._nav.is_valid(x_m, y_m):
            return 0.0
        return super().clearance_m(x_m, y_m)

    def is_valid(self, x_m: float, y_m: float) -> bool:
        return self._nav.is_valid(x_m, y_m) and (
            DiscFootprint.clearance_m(self, x_m, y_m) >= self.radius_m - _VALID_EPS_M
        )

    def contact_normal(self, x_m: float, y_m: float) -> tuple[float, float] | None:
        """Normal of the binding constraint: geometry or the navigable edge, the tighter."""
        slack_geometry = DiscFootprint.clearance_m(self, x_m, y_m) - self.radius_m
        slack_nav = self._nav.clearance_m(x_m, y_m) - self._nav.radius_m
        if slack_nav < slack_geometry:
            return self._nav.contact_normal(x_m, y_m)
        return super().contact_normal(x_m, y_m)

    def geometry_clearance_m(self, x_m: float, y_m: float) -> float:
        """Exact distance to the nearest rendered geometry cell, capped at ``horizon_m``."""
        return DiscFootprint.clearance_m(self, x_m, y_m)


def valid_cell_share(house: House, radius_m: float = AGENT_RADIUS_M) -> float:
    """Share of navigable cells where the body's centre may stand."""
    fp = BodyFootprint.for_house(house, radius_m)
    n = int(house.navigable.sum())
    return float(fp.valid_cells.sum()) / n if n else math.nan
