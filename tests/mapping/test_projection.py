"""Depth -> agent-frame points: the pinhole rule, invalid-depth handling, SemExp subsampling."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lrognav.mapping import DepthProjector, PinholeIntrinsics, depth_to_points, subsample
from lrognav.mapping.projection import pinhole_from_hfov
from tests.mapping.scenes import Panel, render

INTR = PinholeIntrinsics.from_hfov(160, 120, 79.0)
CAMERA_H = 0.88


def test_from_hfov_matches_the_renderer_rule() -> None:
    f = 80.0 / np.tan(np.deg2rad(79.0) / 2)
    assert INTR.fx_px == pytest.approx(f) and INTR.fy_px == pytest.approx(f)
    assert (INTR.cx_px, INTR.cy_px) == (79.5, 59.5)
    assert INTR.shape == (120, 160)


@pytest.mark.parametrize("size", [(160, 120), (640, 480), (128, 96), (256, 192), (6, 4)])
def test_the_one_pinhole_rule_keeps_each_callers_bits(size: tuple[int, int]) -> None:
    # The mapper/renderer (numpy's tan of np.deg2rad) and the ROS CameraInfo (math.tan of the
    # frame's hfov_rad) each computed the rule themselves; the one function gives their bits.
    w, h = size
    angles = [79.0, 90.0, 60.0, 69.4, 42.0, 87.0, *np.random.default_rng(0).uniform(1, 179, 500)]
    for deg in angles:
        k = PinholeIntrinsics.from_hfov(w, h, deg)
        f = (w / 2.0) / float(np.tan(np.deg2rad(deg) / 2.0))
        assert (k.fx_px, k.fy_px, k.cx_px, k.cy_px) == (f, f, (w - 1) / 2.0, (h - 1) / 2.0)
        rad = math.radians(deg)
        ros = pinhole_from_hfov(w, h, rad, tan=math.tan)
        assert ros == ((w / 2.0) / math.tan(rad / 2.0), (w - 1) / 2.0, (h - 1) / 2.0)


def test_constant_depth_gives_a_plane_ahead() -> None:
    depth = np.full((120, 160), 2.0, np.float32)
    cloud = depth_to_points(depth, INTR, CAMERA_H)
    assert len(cloud) == 120 * 160
    pts = cloud.points_m.reshape(120, 160, 3)
    np.testing.assert_allclose(pts[..., 0], 2.0)
    # Column 0 is the left edge: positive y (left); row 0 the top: above the camera.
    half_w = 2.0 * INTR.cx_px / INTR.fx_px
    assert pts[60, 0, 1] == pytest.approx(half_w, rel=1e-6)
    assert pts[60, -1, 1] == pytest.approx(-half_w, rel=1e-6)
    assert pts[0, 80, 2] == pytest.approx(CAMERA_H + 2.0 * INTR.cy_px / INTR.fy_px, rel=1e-6)
    assert pts[-1, 80, 2] == pytest.approx(CAMERA_H - 2.0 * INTR.cy_px / INTR.fy_px, rel=1e-6)
    np.testing.assert_array_equal(cloud.pixel_index, np.arange(120 * 160))


def test_points_lie_on_the_surfaces_that_produced_the_depth() -> None:
    # Camera at the origin looking along +x at a wall x = 3 m; the agent frame is then the world.
    wall = Panel(3.0, -5.0, 3.0, 5.0)
    depth, _ = render([wall], 0.0, 0.0, 0.0, INTR, CAMERA_H)
    cloud = depth_to_points(depth, INTR, CAMERA_H)
    pts = cloud.points_m
    on_wall = np.abs(pts[:, 0] - 3.0) < 1e-4
    on_floor = np.abs(pts[:, 2]) < 1e-4
    assert on_wall.sum() > 1000 and on_floor.sum() > 1000
    assert np.all(on_wall | on_floor)


def test_invalid_pixels_contribute_nothing() -> None:
    depth = np.full((120, 160), 2.0, np.float32)
    depth[0, 0] = 0.0  # no reading
    depth[0, 1] = -1.0
    depth[0, 2] = np.nan
    depth[0, 3] = np.inf
    depth[0, 4] = 5.01  # beyond the 5 m vision range
    depth[0, 5] = 5.0  # the range itself is kept
    projector = DepthProjector(INTR, CAMERA_H, max_depth_m=5.0)
    cloud = projector.project(depth)
    assert len(cloud) == 120 * 160 - 5
    assert set(range(5)).isdisjoint(cloud.pixel_index.tolist())
    assert 5 in cloud.pixel_index
    assert np.isfinite(cloud.points_m).all()
    assert projector.valid_mask(depth).sum() == len(cloud)
    assert len(projector.project(np.zeros((120, 160), np.float32))) == 0


def test_explicit_intrinsics_are_used() -> None:
    intr = PinholeIntrinsics(160, 120, fx_px=100.0, fy_px=50.0, cx_px=10.0, cy_px=20.0)
    depth = np.full((120, 160), 1.0, np.float32)
    pts = depth_to_points(depth, intr, 0.5).points_m.reshape(120, 160, 3)
    assert pts[20, 110, 1] == pytest.approx(-1.0)  # 100 px right of cx at fx 100
    assert pts[70, 10, 2] == pytest.approx(0.5 - 1.0)  # 50 px below cy at fy 50


def test_errors_name_the_problem() -> None:
    projector = DepthProjector(INTR, CAMERA_H)
    with pytest.raises(ValueError, match=r"shape \(480, 640\).*\(120, 160\)"):
        projector.project(np.zeros((480, 640), np.float32))
    with pytest.raises(ValueError, match="float array in metres"):
        projector.project(np.zeros((120, 160), np.uint16))
    with pytest.raises(ValueError, match="hfov_deg"):
        PinholeIntrinsics.from_hfov(160, 120, 180.0)
    with pytest.raises(ValueError, match="focal"):
        PinholeIntrinsics(160, 120, 0.0, 1.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="max_depth_m"):
        DepthProjector(INTR, CAMERA_H, max_depth_m=0.0)


def test_subsample_is_semexps_offset_2_stride_4() -> None:
    img = np.arange(480 * 640).reshape(480, 640)
    out = subsample(img, 4)
    assert out.shape == (120, 160)
    assert out[0, 0] == img[2, 2] and out[1, 3] == img[6, 14]
    rgb = np.zeros((480, 640, 3), np.uint8)
    assert subsample(rgb, 4).shape == (120, 160, 3)
    assert subsample(img, 1) is img
    with pytest.raises(ValueError, match="factor"):
        subsample(img, 0)
