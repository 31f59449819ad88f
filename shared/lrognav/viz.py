"""Pictures of episodes: the agent's map with its path and goal, video frames, trajectory plots.

Consumes semantic maps (SemExp layout, float or uint8), camera frames, poses and houses, and a
learned goal policy's potentials (:class:`PotentialMaps`: ``goal/potentials``, Potentials/v1,
or ``PotentialPolicyStage.last_potentials``); produces RGB uint8 images, an episode video (MP4
through imageio-ffmpeg, GIF otherwise) and the one trajectory plot on the house's top-down
picture (the demo's trajectory picture, and eval's picture of a failed episode). No Zenoh here.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lrognav.categories import (
    GIBSON_OBJECTS,
    ONLINE_CATEGORY_OFFSET,
    ONLINE_EXPLORED,
    ONLINE_OBSTACLE,
    goal_index,
)

UNKNOWN_RGB = (245, 245, 245)
EXPLORED_RGB = (214, 226, 238)
OBSTACLE_RGB = (90, 90, 100)
OBJECT_RGB = (150, 190, 150)
TARGET_RGB = (220, 40, 40)
PATH_RGB = (30, 90, 220)
GOAL_RGB = (250, 160, 0)
CAPTION_PX = 18  # the name bar above each potential panel


@dataclass(frozen=True)
class PotentialMaps:
    """What a learned goal policy chose its goal from, on the agent's map grid: ``values``
    ``(K, H, W)`` in [0, 1], one plane per name (``fused``, as masked for the argmax, then the
    target's ``object``, ``area`` and, for lrognav, ``o2r``), and the goal cell chosen from
    them (None: unknown)."""

    names: tuple[str, ...]
    values: np.ndarray
    goal_cell: tuple[int, int] | None = None

    def __post_init__(self) -> None:
        values = np.asarray(self.values)
        if values.ndim != 3 or values.shape[0] != len(self.names):
            raise ValueError(
                f"{len(self.names)} potential names for values of shape {values.shape}"
            )


def _to_unit(channels: np.ndarray) -> np.ndarray:
    return channels.astype(np.float32) / (255.0 if channels.dtype == np.uint8 else 1.0)


def view_window(
    channels: np.ndarray,
    path_cells: Sequence[tuple[float, float]] = (),
    margin_cells: int = 20,
) -> tuple[int, int, int] | None:
    """``(row0, col0, side)``: the square of the map :func:`map_view` shows (what was seen and
    walked, plus ``margin_cells``); None when nothing was."""
    c = _to_unit(channels)
    h, w = c.shape[1:]
    seen = np.argwhere((c[ONLINE_EXPLORED] > 0.5) | (c[ONLINE_OBSTACLE] > 0.5))
    if len(path_cells):
        seen = (
            np.vstack([seen, np.array(path_cells, int)]) if len(seen) else np.array(path_cells, int)
        )
    if not len(seen):
        return None
    r0, c0 = np.maximum(seen.min(axis=0) - margin_cells, 0)
    r1, c1 = np.minimum(seen.max(axis=0) + margin_cells + 1, (h, w))
    side = max(r1 - r0, c1 - c0)
    rc, cc = (r0 + r1) // 2, (c0 + c1) // 2
    return int(max(0, rc - side // 2)), int(max(0, cc - side // 2)), int(side)


def _crop_north_up(img: np.ndarray, window: tuple[int, int, int] | None, size_px: int):
    import cv2

    if window is not None:
        r0, c0, side = window
        img = img[r0 : r0 + side, c0 : c0 + side]
    img = img[::-1]  # rows grow north; pictures have north up
    return cv2.resize(
        np.ascontiguousarray(img), (size_px, size_px), interpolation=cv2.INTER_NEAREST
    )


def map_view(
    channels: np.ndarray,
    target: str,
    path_cells: Sequence[tuple[float, float]] = (),
    goal_cell: tuple[int, int] | None = None,
    size_px: int = 240,
    margin_cells: int = 20,
) -> np.ndarray:
    """The agent's map, north up, cropped to what it has seen: obstacles, explored floor,
    objects, the target's cells, the path so far and the long-term goal."""
    import cv2

    c = _to_unit(channels)
    h, w = c.shape[1:]
    img = np.empty((h, w, 3), np.uint8)
    img[:] = UNKNOWN_RGB
    img[c[ONLINE_EXPLORED] > 0.5] = EXPLORED_RGB
    objects = (
        c[ONLINE_CATEGORY_OFFSET : ONLINE_CATEGORY_OFFSET + len(GIBSON_OBJECTS)].max(axis=0) > 0
    )
    img[objects] = OBJECT_RGB
    img[c[ONLINE_OBSTACLE] > 0.5] = OBSTACLE_RGB
    img[c[ONLINE_CATEGORY_OFFSET + goal_index(target)] > 0] = TARGET_RGB
    pts = np.array([(col, row) for row, col in path_cells], np.int32).reshape(-1, 1, 2)
    if len(pts) > 1:
        cv2.polylines(img, [pts], False, PATH_RGB, 2)
    if len(pts):
        cv2.circle(img, tuple(int(v) for v in pts[-1, 0]), 4, PATH_RGB, -1)
    if goal_cell is not None:
        cv2.drawMarker(
            img, (int(goal_cell[1]), int(goal_cell[0])), GOAL_RGB, cv2.MARKER_CROSS, 12, 2
        )
    return _crop_north_up(img, view_window(channels, path_cells, margin_cells), size_px)


def potential_panels(
    channels: np.ndarray,
    potentials: PotentialMaps,
    path_cells: Sequence[tuple[float, float]] = (),
    size_px: int = 240,
    margin_cells: int = 20,
) -> list[np.ndarray]:
    """One picture per potential plane, each ``(size_px + CAPTION_PX, size_px, 3)``: the plane
    in viridis over the same window as :func:`map_view` (so the panels line up with it), the
    map's obstacles in grey, the goal as a cross, the name and the plane's maximum above."""
    import cv2

    c = _to_unit(channels)
    values = np.asarray(potentials.values, np.float32)
    if values.shape[1:] != c.shape[1:]:
        raise ValueError(f"potentials {values.shape[1:]} are not on the map grid {c.shape[1:]}")
    window = view_window(channels, path_cells, margin_cells)
    obstacle = c[ONLINE_OBSTACLE] > 0.5
    panels = []
    for name, plane in zip(potentials.names, values, strict=True):
        unit = np.clip(np.nan_to_num(plane), 0.0, 1.0)
        img = cv2.applyColorMap((unit * 255).astype(np.uint8), cv2.COLORMAP_VIRIDIS)[..., ::-1]
        img = np.ascontiguousarray(img)
        img[obstacle] = OBSTACLE_RGB
        if potentials.goal_cell is not None:
            row, col = potentials.goal_cell
            cv2.drawMarker(img, (int(col), int(row)), GOAL_RGB, cv2.MARKER_CROSS, 12, 2)
        view = _crop_north_up(img, window, size_px)
        bar = np.full((CAPTION_PX, size_px, 3), 255, np.uint8)
        _caption(bar, f"{name} (max {float(unit.max()):.2f})")
        panels.append(np.concatenate([bar, view], axis=0))
    return panels


def with_potentials(
    view: np.ndarray,
    channels: np.ndarray,
    potentials: PotentialMaps | None,
    path_cells: Sequence[tuple[float, float]] = (),
) -> np.ndarray:
    """``view`` (a :func:`map_view` picture) with the potential panels to its right, at its
    size (``view`` unchanged when ``potentials`` is None); 1 + K panels side by side."""
    if potentials is None:
        return view
    size_px = view.shape[0]
    panels = potential_panels(channels, potentials, path_cells, size_px - CAPTION_PX)
    return np.concatenate([view, *panels], axis=1)


def compose_frame(rgb: np.ndarray, view: np.ndarray, caption: str) -> np.ndarray:
    """Camera image and map side by side with a caption line (for the episode video)."""
    import cv2

    h = view.shape[0]
    cam = cv2.resize(rgb, (int(rgb.shape[1] * h / rgb.shape[0]), h), interpolation=cv2.INTER_AREA)
    frame = np.concatenate([cam, view], axis=1)
    bar = np.full((22, frame.shape[1], 3), 255, np.uint8)
    cv2.putText(bar, caption, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (20, 20, 20), 1, cv2.LINE_AA)
    out = np.concatenate([bar, frame], axis=0)
    # Even sizes keep H.264 encoders happy.
    return out[: out.shape[0] // 2 * 2, : out.shape[1] // 2 * 2]


def write_video(frames: Sequence[np.ndarray], path: Path, fps: float = 8.0) -> Path:
    """Write an MP4 (imageio-ffmpeg) or, without it, a GIF next to ``path``; returns the path."""
    import imageio.v2 as imageio

    if not frames:
        raise ValueError("no frames to write")
    path = Path(path)
    try:
        import imageio_ffmpeg  # noqa: F401

        mp4 = path.with_suffix(".mp4")
        with imageio.get_writer(mp4, fps=fps, codec="libx264", quality=7, macro_block_size=2) as w:
            for f in frames:
                w.append_data(f)
        return mp4
    except ImportError:
        gif = path.with_suffix(".gif")
        imageio.mimsave(gif, list(frames), duration=1.0 / fps)
        return gif


def trajectory_picture(
    house,
    path_xy: Sequence[tuple[float, float]],
    target: str,
    title: str,
    collision_indices: Sequence[int] = (),
    *,
    failure: bool = False,
) -> np.ndarray:
    """The house from above with the goal category and the path taken (start, end) as an RGB
    picture; the path indices in ``collision_indices`` (where the body collided) as crosses.

    ``failure=False`` (``lrognav demo``'s trajectory.png): the target's cells filled in red.
    ``failure=True`` (:func:`failure_picture`, ``lrognav eval``'s pictures of failed episodes, a
    reviewer can read at a glance): the goal region (the target's cells dilated by SemExp's 1 m
    on the navigable map) shaded, every instance of the target outlined and named in the legend
    with its height range, and a larger figure with smaller type.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

    from lrognav.world.draw import house_raster

    raster = house_raster(house)
    w_m, h_m = house.size_m
    extent = (house.origin_x_m, house.origin_x_m + w_m, house.origin_y_m, house.origin_y_m + h_m)
    width_in, pad_in = (8, 0.6) if failure else (7, 0.5)
    fig = Figure(figsize=(width_in, width_in * h_m / max(w_m, 1e-6) + pad_in), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    ax.imshow(raster, origin="lower", extent=extent, interpolation="nearest")
    handles: list = []
    goal = house.category_mask(target)
    if goal.any() and failure:
        handles += _goal_region_and_instances(ax, house, target, goal, extent)
    elif goal.any():
        overlay = np.zeros((*goal.shape, 4), np.float32)
        overlay[goal] = (0.86, 0.16, 0.16, 0.9)
        ax.imshow(overlay, origin="lower", extent=extent, interpolation="nearest")
    if path_xy:
        px, py = (np.asarray(v) for v in zip(*path_xy, strict=True))
        (line,) = ax.plot(px, py, "-", color=_PATH_COLOUR, lw=1.6 if failure else 2)
        (start,) = ax.plot(px[0], py[0], "o", color=_PATH_COLOUR, ms=8)
        (end,) = ax.plot(px[-1], py[-1], "s", color=_END_COLOUR, ms=7)
        if failure:  # legend keys at the legend's own sizes
            line = Line2D([], [], color=_PATH_COLOUR, lw=2)
            start = Line2D([], [], marker="o", ls="", color=_PATH_COLOUR)
            end = Line2D([], [], marker="s", ls="", color=_END_COLOUR)
        for artist, label in ((line, "path"), (start, "start"), (end, "end")):
            artist.set_label(label)
            handles.append(artist)
        idx = [i for i in collision_indices if 0 <= i < len(px)]
        if idx:
            ax.plot(px[idx], py[idx], "x", color=_COLLISION_COLOUR, ms=5, mew=1.2)
            handles.append(
                Line2D(
                    [],
                    [],
                    marker="x",
                    ls="",
                    color=_COLLISION_COLOUR,
                    label=f"collision ({len(idx)})",
                )
            )
    if failure:
        ax.legend(handles=handles, loc="upper right", fontsize=7, framealpha=0.85)
    elif handles:
        ax.legend(handles=handles, loc="upper right", fontsize=8)
    ax.set_title(title, fontsize=9 if failure else 10)
    ax.set_xlabel("x (m, east)")
    ax.set_ylabel("y (m, north)")
    fig.tight_layout()
    fig.canvas.draw()
    return np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()


def failure_picture(
    house,
    path_xy: Sequence[tuple[float, float]],
    target: str,
    title: str,
    collision_indices: Sequence[int] = (),
    *,
    channels: np.ndarray | None = None,
    path_cells: Sequence[tuple[float, float]] = (),
    potentials: PotentialMaps | None = None,
) -> np.ndarray:
    """A failed episode a reviewer can read at a glance: :func:`trajectory_picture` with
    ``failure=True``; with the agent's final map ``channels`` (its path on that grid in
    ``path_cells``) and a learned policy's last ``potentials``, a row under it: the agent's map
    and goal, then one panel per potential (object, area, O2R, and the fused map the goal is
    the argmax of)."""
    picture = trajectory_picture(house, path_xy, target, title, collision_indices, failure=True)
    if channels is None or potentials is None:
        return picture
    goal = potentials.goal_cell
    n = 1 + len(potentials.names)
    size_px = max(120, min(320, picture.shape[1] // n))
    view = map_view(channels, target, path_cells, goal, size_px=size_px)
    bar = np.full((CAPTION_PX, size_px, 3), 255, np.uint8)
    _caption(bar, "agent's map and goal")
    row = with_potentials(np.concatenate([bar, view], axis=0), channels, potentials, path_cells)
    width = max(picture.shape[1], row.shape[1])
    return np.concatenate([_pad_width(picture, width), _pad_width(row, width)], axis=0)


def _caption(bar: np.ndarray, text: str) -> None:
    import cv2

    cv2.putText(bar, text, (4, 13), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (20, 20, 20), 1, cv2.LINE_AA)


def _pad_width(img: np.ndarray, width: int) -> np.ndarray:
    if img.shape[1] >= width:
        return img
    pad = np.full((img.shape[0], width - img.shape[1], 3), 255, np.uint8)
    return np.concatenate([img, pad], axis=1)


_PATH_COLOUR = "#1e5adc"
_END_COLOUR = "#111111"
_COLLISION_COLOUR = "#e31a1c"
_INSTANCE_COLOURS = ("#d62728", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf")


def _goal_region_and_instances(ax, house, target: str, goal: np.ndarray, extent) -> list:
    """Shade the goal region (SemExp's 1 m on the navigable map) and outline each instance of
    the target; the legend keys, one per instance with its height range."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch
    from scipy import ndimage

    from lrognav.world.metrics import GOAL_RADIUS_M, goal_distance_field

    region = goal_distance_field(house, target, GOAL_RADIUS_M).distance_m <= 1e-6
    shade = np.zeros((*goal.shape, 4), np.float32)
    shade[region & ~goal] = (0.1, 0.75, 0.2, 0.35)
    ax.imshow(shade, origin="lower", extent=extent, interpolation="nearest")
    handles: list = [Patch(color=(0.1, 0.75, 0.2, 0.5), label="goal region (1 m)")]
    xs = house.origin_x_m + (np.arange(goal.shape[1]) + 0.5) * house.resolution_m
    ys = house.origin_y_m + (np.arange(goal.shape[0]) + 0.5) * house.resolution_m
    labels, n = ndimage.label(goal, np.ones((3, 3), bool))
    heights = {o.instance_id: (o.z_min_m, o.z_max_m) for o in house.objects if o.category == target}
    for i in range(1, n + 1):
        colour = _INSTANCE_COLOURS[(i - 1) % len(_INSTANCE_COLOURS)]
        mask = labels == i
        ax.contour(xs, ys, mask.astype(float), levels=[0.5], colors=[colour], linewidths=1.8)
        ids = np.unique(house.object_map[mask])
        z = [heights[j] for j in ids.tolist() if j in heights]
        span = f", {min(a for a, _ in z):.2f}-{max(b for _, b in z):.2f} m high" if z else ""
        handles.append(Line2D([], [], color=colour, lw=2, label=f"{target} {i}{span}"))
    return handles
