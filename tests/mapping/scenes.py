"""Analytic depth and label images of vertical panels on a floor, for the mapping tests.

A panel is a vertical rectangle over a 2-D segment ``(x0, y0) -> (x1, y1)`` (world metres) from
``z0_m`` to ``z1_m``, with a label. Rays leave a level pinhole camera (the renderer's pixel rule:
direction ``((u - cx) / f, (v - cy) / f, 1)``, x right, y down, z forward) and stop at the
nearest panel or at the floor z = 0. Depth is the optical-axis distance; hits outside the sensor
range ``[0.5, 5.0]`` m and rays that hit nothing read 0, as the MuJoCo renderer reports them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lrognav.categories import LABEL_NONE
from lrognav.mapping import PinholeIntrinsics

DEPTH_MIN_M = 0.5
DEPTH_MAX_M = 5.0


@dataclass(frozen=True)
class Panel:
    x0_m: float
    y0_m: float
    x1_m: float
    y1_m: float
    z0_m: float = 0.0
    z1_m: float = 2.5
    label: int = LABEL_NONE


def rotate_panel(p: Panel, cx_m: float, cy_m: float, quarter_turns: int) -> Panel:
    """The panel turned by ``quarter_turns`` x 90 deg counter-clockwise about (cx, cy)."""

    def rot(x: float, y: float) -> tuple[float, float]:
        dx, dy = x - cx_m, y - cy_m
        for _ in range(quarter_turns % 4):
            dx, dy = -dy, dx
        return cx_m + dx, cy_m + dy

    x0, y0 = rot(p.x0_m, p.y0_m)
    x1, y1 = rot(p.x1_m, p.y1_m)
    return Panel(x0, y0, x1, y1, p.z0_m, p.z1_m, p.label)


def render(
    panels: list[Panel],
    x_m: float,
    y_m: float,
    yaw_rad: float,
    intrinsics: PinholeIntrinsics,
    camera_height_m: float = 0.88,
) -> tuple[np.ndarray, np.ndarray]:
    """(depth_m float32, labels uint8) of the scene seen from a pose."""
    h, w = intrinsics.shape
    a = (np.arange(w) - intrinsics.cx_px) / intrinsics.fx_px  # right per metre of depth
    b = (np.arange(h) - intrinsics.cy_px) / intrinsics.fy_px  # down per metre of depth
    a, b = np.meshgrid(a, b)
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    dx, dy, dz = c + a * s, s - a * c, -b
    best = np.full((h, w), np.inf)
    labels = np.full((h, w), LABEL_NONE, np.uint8)
    with np.errstate(divide="ignore", invalid="ignore"):
        floor_t = np.where(dz < 0, camera_height_m / -dz, np.inf)
    best = np.minimum(best, floor_t)
    for p in panels:
        ex, ey = p.x1_m - p.x0_m, p.y1_m - p.y0_m
        qx, qy = p.x0_m - x_m, p.y0_m - y_m
        den = dx * ey - dy * ex
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (qx * ey - qy * ex) / den
            u = (qx * dy - qy * dx) / den
        z = camera_height_m + t * dz
        hit = (t > 0) & (u >= 0) & (u <= 1) & (z >= p.z0_m) & (z <= p.z1_m) & (t < best)
        best = np.where(hit, t, best)
        labels = np.where(hit, np.uint8(p.label), labels)
    depth = np.where((best >= DEPTH_MIN_M) & (best <= DEPTH_MAX_M), best, 0.0).astype(np.float32)
    labels[depth == 0] = LABEL_NONE
    return depth, labels
