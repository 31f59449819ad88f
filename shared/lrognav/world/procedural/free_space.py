"""Where the agent fits: free space eroded by its radius, and its connected pieces."""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from lrognav.world.house import House
from lrognav.world.procedural.config import AGENT_RADIUS_M


def agent_free_space(navigable: np.ndarray, resolution_m: float, radius_m: float) -> np.ndarray:
    """Cells where a disc of ``radius_m`` centred on the cell touches only navigable cells.

    The grid is ``navigable`` eroded by a disc of ``ceil(radius / resolution)`` cells: a cell is
    free when no non-navigable cell centre lies within that many cells.
    """
    r_cells = int(np.ceil(radius_m / resolution_m - 1e-9))
    padded = np.pad(navigable, 1, constant_values=False)
    dist = ndimage.distance_transform_edt(padded)[1:-1, 1:-1]
    return dist > r_cells


def agent_components(house: House, radius_m: float = AGENT_RADIUS_M) -> tuple[np.ndarray, int]:
    """(labels, count) of the 4-connected pieces of the agent's free space (0 = not free)."""
    free = agent_free_space(house.navigable, house.resolution_m, radius_m)
    labels, n = ndimage.label(free)
    return labels, int(n)


def is_connected_for_agent(house: House, radius_m: float = AGENT_RADIUS_M) -> bool:
    """True when the agent's free space is one piece (every free cell reaches every other)."""
    return agent_components(house, radius_m)[1] == 1
