"""The room models' numpy resampling is PIL's (what open_clip's and torchvision's PIL transforms
run), to within two 8-bit levels, shrinking and enlarging; the centre crop is torchvision's."""

from __future__ import annotations

import numpy as np
import pytest

from lrognav.perception.rooms_onnx import (
    ImageInputSpec,
    image_input,
    resample_matrix,
    resize_rgb,
    shorter_side_size,
)

Image = pytest.importorskip("PIL.Image", reason="PIL is the reference")


@pytest.mark.parametrize("kernel", ["bilinear", "bicubic"])
@pytest.mark.parametrize(
    "size", [(120, 160, 60, 80), (120, 160, 224, 298), (480, 640, 224, 298), (97, 61, 33, 45)]
)
def test_resize_is_pils_to_two_levels(kernel, size):
    h, w, oh, ow = size
    rng = np.random.default_rng(h * w)
    # smooth content plus noise: both the interpolation and the antialiasing matter
    yy, xx = np.mgrid[0:h, 0:w]
    base = 127 + 80 * np.sin(xx / 7.0)[..., None] * np.cos(yy / 5.0)[..., None]
    rgb = np.clip(base + rng.normal(0, 30, (h, w, 3)), 0, 255).astype(np.uint8)
    resample = Image.BILINEAR if kernel == "bilinear" else Image.BICUBIC
    want = np.asarray(Image.fromarray(rgb).resize((ow, oh), resample), np.float32)
    got = resize_rgb(rgb, oh, ow, kernel)
    assert got.shape == want.shape
    # PIL rounds fixed-point weights between its passes; we use floats: a level, rarely two
    assert np.abs(got - want).max() <= 2.0
    assert np.abs(got - want).mean() < 0.25


def test_resample_rows_sum_to_one_and_stay_local():
    m = resample_matrix(640, 224, "bicubic")
    assert np.allclose(m.sum(axis=1), 1.0)
    assert np.count_nonzero(m[100]) <= 2 * 2 * (640 / 224) + 2


def test_shorter_side_crop_is_torchvisions_resize_then_centre_crop():
    assert shorter_side_size(120, 160, 224) == (224, 298)
    assert shorter_side_size(640, 480, 224) == (298, 224)
    rgb = np.zeros((120, 160, 3), np.uint8)
    rgb[:, :80] = 255  # left half white: the crop keeps the middle 224 of 298 columns
    x = image_input(rgb, ImageInputSpec("rgb", 224, 224, "shorter_side_crop", "bicubic"))
    assert x.shape == (1, 3, 224, 224)
    white = (x[0, 0, 112] > 0.5).sum()
    assert abs(white - (149 - 37)) <= 2  # column 149 of 298 is the edge, the crop starts at 37
