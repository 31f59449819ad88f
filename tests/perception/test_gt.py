"""The ground-truth segmenter and its detector-error model."""

from __future__ import annotations

import numpy as np
import pytest

from lrognav.perception.gt import DetectorErrorModel, GroundTruthSegmenter


def _scene() -> np.ndarray:
    labels = np.zeros((120, 160), np.uint8)
    labels[10:40, 10:50] = 4  # bed (object 3)
    labels[60:100, 80:150] = 2  # couch
    labels[5:7, 150:152] = 1  # a 4-pixel chair
    return labels


def test_identity_by_default():
    labels = _scene()
    assert GroundTruthSegmenter().segment(labels) is labels


def test_small_segments_are_missed_and_erosion_shrinks_masks():
    out = GroundTruthSegmenter(DetectorErrorModel(min_area_px=10, erode_px=2)).segment(_scene())
    assert not (out == 1).any()
    assert (out == 4).sum() == (30 - 4) * (40 - 4)


def test_miss_rate_is_seeded_and_close_to_the_probability():
    labels = np.zeros((100, 100), np.uint8)
    for i in range(10):
        for j in range(10):
            labels[i * 10 + 1 : i * 10 + 9, j * 10 + 1 : j * 10 + 9] = 1
    seg = GroundTruthSegmenter(DetectorErrorModel(miss_probability=0.3), seed=5)
    a = seg.segment(labels)
    seg.reset(5)
    assert np.array_equal(a, seg.segment(labels))
    kept = (a == 1).sum() / (labels == 1).sum()
    assert 0.55 < kept < 0.85


def test_confusions_change_category_only():
    out = GroundTruthSegmenter(DetectorErrorModel(confusion_probability=1.0), seed=1).segment(
        _scene()
    )
    assert ((out > 0) == (_scene() > 0)).all()
    assert not (out[10:40, 10:50] == 4).any()


@pytest.mark.parametrize("bad", [{"miss_probability": 1.5}, {"erode_px": -1}])
def test_bad_parameters(bad):
    with pytest.raises(ValueError):
        DetectorErrorModel(**bad)


def test_bad_input_shape():
    with pytest.raises(ValueError, match="HxW uint8"):
        GroundTruthSegmenter(DetectorErrorModel(erode_px=1)).segment(np.zeros((4, 4, 3), np.uint8))
