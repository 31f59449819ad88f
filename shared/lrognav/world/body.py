"""The agent's body: where its centre may stand, given what the renderer draws.

Consumes a :class:`~lrognav.world.house.House`; produces :class:`BodyFootprint`, the
:class:`~lrognav.world.motion.DiscFootprint` that motion, the sampler and the reachability check
use, and :func:`rendered_geometry`, the cells :mod:`lrognav.world.scene` draws solid above the
floor (walls, furniture, supports: ``obstacle``; objects: every cell of ``object_map``).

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

from lrognav.world.house import NO_INSTANCE, House
from lrognav.world.motion import AGENT_RADIUS_M, DiscFootprint

_VALID_EPS_M = 1e-9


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
        from lrognav.world.motion import centre_clearance_m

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
