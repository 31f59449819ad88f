"""Grid helpers every map module shares (one definition of the SemExp/PONI disc).

Consumes radii in cells; produces the structuring element ``skimage.morphology.disk`` gives:
the cells with ``dx^2 + dy^2 <= r^2``. SemExp and PONI dilate with it everywhere (traversible
maps, goal regions, object boundaries), so every module must use exactly this one.
"""

from __future__ import annotations

import numpy as np


def disk(radius_cells: int, dtype: type = bool) -> np.ndarray:
    """The (2r + 1) x (2r + 1) disc; ``dtype=np.uint8`` for an OpenCV kernel."""
    r = int(radius_cells)
    if r < 0:
        raise ValueError(f"radius_cells must be >= 0, got {radius_cells}")
    yy, xx = np.mgrid[-r : r + 1, -r : r + 1]
    return ((xx * xx + yy * yy) <= r * r).astype(dtype)
