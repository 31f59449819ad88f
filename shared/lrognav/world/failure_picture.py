"""A failed episode a reviewer can read at a glance.

Consumes a :class:`~lrognav.world.house.House`, the path taken, the target category, a title and
the path indices where the body collided; produces an RGB picture: the house from above, the
goal region (the target's cells dilated by SemExp's 1 m on the navigable map) shaded, every
instance of the target outlined and named in the legend (with its height range), the path with
start and end, and collisions as crosses.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy import ndimage

from lrognav.world.house import House
from lrognav.world.metrics import GOAL_RADIUS_M, goal_distance_field

_INSTANCE_COLOURS = ("#d62728", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf")


def failure_picture(
    house: House,
    path_xy: Sequence[tuple[float, float]],
    target: str,
    title: str,
    collision_indices: Sequence[int] = (),
) -> np.ndarray:
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    from lrognav.world.draw import house_raster

    raster = house_raster(house)
    w_m, h_m = house.size_m
    extent = (house.origin_x_m, house.origin_x_m + w_m, house.origin_y_m, house.origin_y_m + h_m)
    fig = Figure(figsize=(8, 8 * h_m / max(w_m, 1e-6) + 0.6), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    ax.imshow(raster, origin="lower", extent=extent, interpolation="nearest")
    handles: list = []
    goal = house.category_mask(target)
    if goal.any():
        region = goal_distance_field(house, target, GOAL_RADIUS_M).distance_m <= 1e-6
        shade = np.zeros((*goal.shape, 4), np.float32)
        shade[region & ~goal] = (0.1, 0.75, 0.2, 0.35)
        ax.imshow(shade, origin="lower", extent=extent, interpolation="nearest")
        handles.append(Patch(color=(0.1, 0.75, 0.2, 0.5), label="goal region (1 m)"))
        xs = house.origin_x_m + (np.arange(goal.shape[1]) + 0.5) * house.resolution_m
        ys = house.origin_y_m + (np.arange(goal.shape[0]) + 0.5) * house.resolution_m
        labels, n = ndimage.label(goal, np.ones((3, 3), bool))
        heights = {
            o.instance_id: (o.z_min_m, o.z_max_m) for o in house.objects if o.category == target
        }
        for i in range(1, n + 1):
            colour = _INSTANCE_COLOURS[(i - 1) % len(_INSTANCE_COLOURS)]
            mask = labels == i
            ax.contour(xs, ys, mask.astype(float), levels=[0.5], colors=[colour], linewidths=1.8)
            ids = np.unique(house.object_map[mask])
            z = [heights[j] for j in ids.tolist() if j in heights]
            span = f", {min(a for a, _ in z):.2f}-{max(b for _, b in z):.2f} m high" if z else ""
            handles.append(Line2D([], [], color=colour, lw=2, label=f"{target} {i}{span}"))
    if path_xy:
        px, py = (np.asarray(v) for v in zip(*path_xy, strict=True))
        ax.plot(px, py, "-", color="#1e5adc", lw=1.6)
        handles.append(Line2D([], [], color="#1e5adc", lw=2, label="path"))
        ax.plot(px[0], py[0], "o", color="#1e5adc", ms=8)
        ax.plot(px[-1], py[-1], "s", color="#111111", ms=7)
        handles.append(Line2D([], [], marker="o", ls="", color="#1e5adc", label="start"))
        handles.append(Line2D([], [], marker="s", ls="", color="#111111", label="end"))
        idx = [i for i in collision_indices if 0 <= i < len(px)]
        if idx:
            ax.plot(px[idx], py[idx], "x", color="#e31a1c", ms=5, mew=1.2)
            handles.append(
                Line2D([], [], marker="x", ls="", color="#e31a1c", label=f"collision ({len(idx)})")
            )
    ax.legend(handles=handles, loc="upper right", fontsize=7, framealpha=0.85)
    ax.set_title(title, fontsize=9)
    ax.set_xlabel("x (m, east)")
    ax.set_ylabel("y (m, north)")
    fig.tight_layout()
    fig.canvas.draw()
    return np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
