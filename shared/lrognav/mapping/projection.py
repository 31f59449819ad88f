"""Depth image -> point cloud in the agent frame (SemExp's ``get_point_cloud_from_z``, metric).

Consumes a metric depth image ``depth_m`` (H, W) float32, metres **along the optical axis**, with
0 meaning "no reading" (the convention of :mod:`lrognav.world.render` and of the RGB-D messages),
and pinhole intrinsics; produces a :class:`PointCloud`: points ``(N, 3)`` float32 in the agent
frame (x forward, y left, z up from the floor, metres) and, per point, the flat index of the
pixel it came from so label images can be looked up without a second projection.

Pixel rule (the renderer's :attr:`~lrognav.world.render.Renderer.intrinsics`, which is SemExp's
``get_camera_matrix``): pixel (row v, col u) sees the camera direction ``((u - cx) / fx,
(v - cy) / fy, 1)`` with x right, y down, z forward; from frame size and hfov
(:func:`pinhole_from_hfov`), ``cx = (W - 1) / 2``, ``cy = (H - 1) / 2``,
``fx = fy = (W / 2) / tan(hfov / 2)``. The camera is
level (SemExp's ObjectNav camera has elevation 0) and sits ``camera_height_m`` above the floor on
the agent's vertical axis.

Invalid depth, SemExp's rules expressed for metric depth. SemExp receives Habitat's normalised
depth ``d`` in [0, 1] over [0.5, 5.0] m and, in ``_preprocess_depth``:
1. fills ``d == 0`` (too near) with the column's maximum;
2. sets ``d > 0.99`` (at or beyond ~4.955 m, including "nothing hit") to 0 and then every 0 to
   100, i.e. pushes it ~500 m away, so it falls outside the 5 m egocentric grid and contributes
   nothing.
With metric depth, 0 already means "no reading" for every cause (too near, too far, nothing hit,
dropout), so too-near and too-far cannot be told apart; rule 1 would invent a surface where the
sensor saw none, so it is not copied: **a pixel whose depth is 0, negative or not finite
contributes nothing**. Rule 2 becomes: **pixels deeper than** ``max_depth_m`` (default 5.0 m, the
vision range) **are dropped**; the mapper additionally keeps only points inside its
vision_range x vision_range egocentric window (5 m ahead, 2.5 m either side), as SemExp's splat
does. Using 5.0 m rather than 4.955 m keeps the last 4.5 cm of the sensor range.

:func:`subsample` is SemExp's 640x480 -> 160x120 reduction (offset ``factor // 2``, stride
``factor``) for depth and label images.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np


def pinhole_from_hfov(
    width: int, height: int, hfov_rad: float, *, tan: Callable[[float], float] = np.tan
) -> tuple[float, float, float]:
    """``(f, cx, cy)`` of a level pinhole camera from its frame size and horizontal field of
    view: square pixels, ``f = (W / 2) / tan(hfov / 2)``, principal point at the image centre
    in pixel-index coordinates, ``cx = (W - 1) / 2``, ``cy = (H - 1) / 2`` (SemExp's
    ``get_camera_matrix``, the renderer's and the mapper's rule, ROS's CameraInfo too).

    ``tan``: numpy's by default (:meth:`PinholeIntrinsics.from_hfov`); the ROS CameraInfo
    conversion passes :func:`math.tan`, as it always has: on a numpy built with AVX-512 the two
    differ in the last bit for about 1 angle in 200, and each caller keeps its bits."""
    f = (width / 2.0) / float(tan(hfov_rad / 2.0))
    return f, (width - 1) / 2.0, (height - 1) / 2.0


@dataclass(frozen=True)
class PinholeIntrinsics:
    """Pinhole intrinsics in pixel-index coordinates (see the module docstring for the rule)."""

    width: int
    height: int
    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float

    def __post_init__(self) -> None:
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"image size must be positive, got {self.width}x{self.height}")
        if not (self.fx_px > 0 and self.fy_px > 0):
            raise ValueError(f"focal lengths must be positive, got {self.fx_px}, {self.fy_px}")

    @classmethod
    def from_hfov(cls, width: int, height: int, hfov_deg: float) -> PinholeIntrinsics:
        """Square pixels, principal point at the image centre, horizontal field of view."""
        if not 0.0 < hfov_deg < 180.0:
            raise ValueError(f"hfov_deg must be in (0, 180), got {hfov_deg}")
        f, cx, cy = pinhole_from_hfov(width, height, np.deg2rad(hfov_deg))
        return cls(int(width), int(height), f, f, cx, cy)

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W) of the images these intrinsics describe."""
        return self.height, self.width

    def to_message(self):
        from lrognav.messages import CameraIntrinsics

        return CameraIntrinsics(
            fx_px=self.fx_px, fy_px=self.fy_px, cx_px=self.cx_px, cy_px=self.cy_px
        )


@dataclass(frozen=True)
class PointCloud:
    """Points of one depth image in the agent frame.

    ``points_m``: (N, 3) float32, columns x forward, y left, z up (above the floor).
    ``pixel_index``: (N,) int64, ``row * W + col`` of each point's pixel.
    """

    points_m: np.ndarray
    pixel_index: np.ndarray

    def __len__(self) -> int:
        return int(self.points_m.shape[0])


class DepthProjector:
    """Projects depth images of one camera; the per-pixel ray factors are computed once."""

    def __init__(
        self, intrinsics: PinholeIntrinsics, camera_height_m: float, max_depth_m: float = 5.0
    ) -> None:
        if max_depth_m <= 0:
            raise ValueError(f"max_depth_m must be positive, got {max_depth_m}")
        self.intrinsics = intrinsics
        self.camera_height_m = float(camera_height_m)
        self.max_depth_m = float(max_depth_m)
        h, w = intrinsics.shape
        u = np.arange(w, dtype=np.float64)
        v = np.arange(h, dtype=np.float64)
        # Per pixel: metres of "left" and of "up" per metre of depth. Flattened so the valid
        # pixels can be gathered with one index array.
        left = -(u - intrinsics.cx_px) / intrinsics.fx_px
        up = -(v - intrinsics.cy_px) / intrinsics.fy_px
        self._left_per_m = np.broadcast_to(left[None, :], (h, w)).astype(np.float32).ravel()
        self._up_per_m = np.broadcast_to(up[:, None], (h, w)).astype(np.float32).ravel()

    def valid_mask(self, depth_m: np.ndarray) -> np.ndarray:
        """(H, W) bool: pixels that hold a reading within ``(0, max_depth_m]``."""
        depth = self._check(depth_m)
        # NaN compares False, so non-finite readings drop out here as well (+inf via the bound).
        return (depth > 0.0) & (depth <= self.max_depth_m)

    def project(self, depth_m: np.ndarray) -> PointCloud:
        """Points of every valid pixel (see the module docstring for what is dropped)."""
        depth = self._check(depth_m).ravel()
        index = np.flatnonzero((depth > 0.0) & (depth <= self.max_depth_m))
        d = depth[index].astype(np.float32, copy=False)
        # (3, N) storage returned as its (N, 3) transpose: each coordinate stays contiguous,
        # which the mapper's per-coordinate arithmetic over 300k points notices.
        xyz = np.empty((3, index.size), np.float32)
        xyz[0] = d
        np.multiply(self._left_per_m[index], d, out=xyz[1])
        np.multiply(self._up_per_m[index], d, out=xyz[2])
        xyz[2] += np.float32(self.camera_height_m)
        return PointCloud(points_m=xyz.T, pixel_index=index)

    def _check(self, depth_m: np.ndarray) -> np.ndarray:
        depth = np.asarray(depth_m)
        if depth.shape != self.intrinsics.shape:
            raise ValueError(
                f"depth image has shape {depth.shape}, expected (H, W) = {self.intrinsics.shape} "
                "from the camera intrinsics"
            )
        if not np.issubdtype(depth.dtype, np.floating):
            raise ValueError(
                f"depth_m must be a float array in metres, got dtype {depth.dtype} "
                "(convert millimetre images with depth_mm / 1000)"
            )
        return depth


def depth_to_points(
    depth_m: np.ndarray,
    intrinsics: PinholeIntrinsics,
    camera_height_m: float,
    max_depth_m: float = 5.0,
) -> PointCloud:
    """One-off projection; build a :class:`DepthProjector` to project many frames."""
    return DepthProjector(intrinsics, camera_height_m, max_depth_m).project(depth_m)


def subsample(image: np.ndarray, factor: int) -> np.ndarray:
    """SemExp's frame reduction: every ``factor``-th pixel from offset ``factor // 2``.

    For depth and label images (nearest, no averaging, so no depth is invented across edges and
    labels stay labels). ``factor`` 4 turns 640x480 into 160x120.
    """
    if factor < 1:
        raise ValueError(f"factor must be >= 1, got {factor}")
    arr = np.asarray(image)
    if arr.ndim < 2:
        raise ValueError(f"expected an image of shape (H, W, ...), got shape {arr.shape}")
    if factor == 1:
        return arr
    o = factor // 2
    return np.ascontiguousarray(arr[o::factor, o::factor])
