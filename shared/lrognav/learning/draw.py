"""Pictures of training samples, for eyeballing a dataset.

Consumes a :class:`~lrognav.learning.sample.Sample` and an object category; produces a PNG with
six panels in the crop frame (x right, y up, 24 m across): the partial input map with the path,
the frontier cells and the agent; the complete map with the visible area outlined; the object,
area and O2R potentials; and the frontier cells with the label support. Colours are those of
:mod:`lrognav.world.draw`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lrognav.categories import GIBSON_OBJECTS, GIBSON_ROOMS, GOAL_CATEGORIES, OBJECT_CHANNEL_OFFSET
from lrognav.learning.sample import Sample
from lrognav.world.draw import FLOOR_RGB, OBJECT_RGB, OUTSIDE_RGB, WALL_RGB


def semantic_rgb(objects: np.ndarray) -> np.ndarray:
    """``(17, H, W) bool`` object map -> ``(H, W, 3) uint8`` (objects over wall over floor)."""
    out = np.empty((*objects.shape[1:], 3), np.uint8)
    out[:] = OUTSIDE_RGB
    out[objects[0]] = FLOOR_RGB
    out[objects[1]] = WALL_RGB
    for k, name in enumerate(GIBSON_OBJECTS):
        out[objects[OBJECT_CHANNEL_OFFSET + k]] = OBJECT_RGB[name]
    return out


def default_category(sample: Sample) -> str:
    """The goal category with the strongest object potential in the sample (chair if none)."""
    best = [
        int(sample.object_pf_q[OBJECT_CHANNEL_OFFSET + k].max(initial=0))
        for k in range(len(GOAL_CATEGORIES))
    ]
    return GOAL_CATEGORIES[int(np.argmax(best))] if max(best) > 0 else GOAL_CATEGORIES[0]


def draw_sample(
    sample: Sample, path: str | Path, category: str | None = None, dpi: int = 90
) -> Path:
    """Write the six-panel picture of ``sample`` to ``path``; returns the path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    category = category or default_category(sample)
    if category not in GIBSON_OBJECTS:
        raise ValueError(
            f"unknown object category {category!r}; expected one of {', '.join(GIBSON_OBJECTS)}"
        )
    channel = OBJECT_CHANNEL_OFFSET + GIBSON_OBJECTS.index(category)
    size_m = sample.crop_size_cells * sample.resolution_m
    extent = (-size_m / 2, size_m / 2, -size_m / 2, size_m / 2)
    objects = sample.objects
    inputs = sample.input_objects
    path_crop = sample.house_to_crop(sample.path_cells)
    half = sample.crop_size_cells // 2

    def to_m(rc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return (rc[:, 1] - half) * sample.resolution_m, (rc[:, 0] - half) * sample.resolution_m

    px, py = to_m(path_crop)
    fr, fc = np.nonzero(sample.frontier)
    fx, fy = to_m(np.stack([fr, fc], 1).astype(float))
    fig, axes = plt.subplots(2, 3, figsize=(15, 10.4))
    base = semantic_rgb(objects).astype(np.float32) / 255.0
    grey = 0.55 + 0.45 * base.mean(axis=2, keepdims=True).repeat(3, axis=2)

    def show(ax, image, title="", **kw):
        im = ax.imshow(image, origin="lower", extent=extent, interpolation="nearest", **kw)
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("crop x (m)")
        ax.set_ylabel("crop y (m)")
        return im

    def agent(ax):
        ax.plot(px, py, "-", color="#1f77b4", lw=1.2)
        ax.plot([0], [0], marker="*", ms=14, color="gold", mec="black")

    ax = axes[0, 0]
    show(ax, semantic_rgb(inputs), "input (partial) map, path, frontiers, agent")
    ax.plot(fx, fy, ",", color="red")
    agent(ax)
    ax = axes[0, 1]
    show(ax, base, f"complete map ({sample.house}, sample {sample.sample_id})")
    ax.contour(
        sample.visible, levels=[0.5], colors="black", linewidths=0.8, origin="lower", extent=extent
    )
    agent(ax)

    def overlay(ax, values, title, cmap, vmin, vmax):
        show(ax, grey)
        masked = np.ma.masked_where(sample.support == 0, values)
        im = ax.imshow(
            masked,
            origin="lower",
            extent=extent,
            cmap=cmap,
            vmin=vmin,
            vmax=vmax,
            interpolation="nearest",
        )
        ax.set_title(title, fontsize=10)
        fig.colorbar(im, ax=ax, fraction=0.046, pad=0.02)
        agent(ax)

    overlay(
        axes[0, 2], sample.object_pf[channel], f"object potential: {category}", "magma", 0.0, 1.0
    )
    overlay(axes[1, 0], sample.area_pf[0], "area potential", "viridis", 0.0, 1.0)
    overlay(axes[1, 1], sample.o2r_pf[channel], f"O2R potential: {category}", "coolwarm", -1.0, 1.0)
    ax = axes[1, 2]
    panel = np.ones((*sample.support.shape, 3), np.float32)
    panel[sample.visible] = (0.85, 0.85, 0.85)
    panel[sample.support] = (1.0, 0.75, 0.4)
    panel[sample.frontier] = (0.85, 0.1, 0.1)
    m = sample.modalities
    room = GIBSON_ROOMS[m.agent_room] if m.agent_room >= 0 else "none"
    show(ax, panel, f"frontiers (red), label support (orange); agent room: {room}")
    agent(ax)
    k = GIBSON_OBJECTS.index(category)
    if m.nearest_present[k]:
        d, a = float(m.nearest_distance_m[k]), float(m.nearest_direction_rad[k])
        ax.annotate(
            "",
            xy=(d * np.cos(a), d * np.sin(a)),
            xytext=(0, 0),
            arrowprops={"arrowstyle": "->", "color": "green"},
        )
    fig.suptitle(
        f"{sample.house}  sample {sample.sample_id}  centre cell {sample.centre_cell}  "
        f"rotation {np.degrees(sample.rotation_rad):.1f} deg  config {sample.config_hash}",
        fontsize=11,
    )
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=dpi)
    plt.close(fig)
    return out
