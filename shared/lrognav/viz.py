"""Pictures of episodes: the agent's map with its path and goal, video frames, trajectory plots.

Consumes semantic maps (SemExp layout, float or uint8), camera frames, poses and houses;
produces RGB uint8 images, an episode video (MP4 through imageio-ffmpeg, GIF otherwise) and a
trajectory PNG on the house's top-down picture. No Zenoh here.
"""

from __future__ import annotations

from collections.abc import Sequence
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

    c = channels.astype(np.float32) / (255.0 if channels.dtype == np.uint8 else 1.0)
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
    seen = np.argwhere((c[ONLINE_EXPLORED] > 0.5) | (c[ONLINE_OBSTACLE] > 0.5))
    if len(path_cells):
        seen = (
            np.vstack([seen, np.array(path_cells, int)]) if len(seen) else np.array(path_cells, int)
        )
    if len(seen):
        r0, c0 = np.maximum(seen.min(axis=0) - margin_cells, 0)
        r1, c1 = np.minimum(seen.max(axis=0) + margin_cells + 1, (h, w))
        side = max(r1 - r0, c1 - c0)
        rc, cc = (r0 + r1) // 2, (c0 + c1) // 2
        r0, c0 = max(0, rc - side // 2), max(0, cc - side // 2)
        img = img[r0 : r0 + side, c0 : c0 + side]
    img = img[::-1]  # rows grow north; pictures have north up
    return cv2.resize(img, (size_px, size_px), interpolation=cv2.INTER_NEAREST)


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
    house,  # noqa: ANN001 - lrognav.world.house.House, imported lazily by callers
    path_xy: Sequence[tuple[float, float]],
    target: str,
    title: str,
) -> np.ndarray:
    """The house from above with the goal category's cells and the path taken."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from lrognav.world.draw import house_raster

    raster = house_raster(house)
    w_m, h_m = house.size_m
    extent = (house.origin_x_m, house.origin_x_m + w_m, house.origin_y_m, house.origin_y_m + h_m)
    fig = Figure(figsize=(7, 7 * h_m / max(w_m, 1e-6) + 0.5), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    ax.imshow(raster, origin="lower", extent=extent, interpolation="nearest")
    goal = house.category_mask(target)
    if goal.any():
        overlay = np.zeros((*goal.shape, 4), np.float32)
        overlay[goal] = (0.86, 0.16, 0.16, 0.9)
        ax.imshow(overlay, origin="lower", extent=extent, interpolation="nearest")
    if path_xy:
        xs, ys = zip(*path_xy, strict=True)
        ax.plot(xs, ys, "-", color="#1e5adc", lw=2, label="path")
        ax.plot(xs[0], ys[0], "o", color="#1e5adc", ms=8, label="start")
        ax.plot(xs[-1], ys[-1], "s", color="#111111", ms=7, label="end")
        ax.legend(loc="upper right", fontsize=8)
    ax.set_title(title, fontsize=10)
    ax.set_xlabel("x (m, east)")
    ax.set_ylabel("y (m, north)")
    fig.tight_layout()
    fig.canvas.draw()
    return np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
