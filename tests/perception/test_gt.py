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
    assert GroundTruthSegmenter().corrupt(labels) is labels


def test_small_segments_are_missed_and_erosion_shrinks_masks():
    out = GroundTruthSegmenter(DetectorErrorModel(min_area_px=10, erode_px=2)).corrupt(_scene())
    assert not (out == 1).any()
    assert (out == 4).sum() == (30 - 4) * (40 - 4)


def test_miss_rate_is_seeded_and_close_to_the_probability():
    labels = np.zeros((100, 100), np.uint8)
    for i in range(10):
        for j in range(10):
            labels[i * 10 + 1 : i * 10 + 9, j * 10 + 1 : j * 10 + 9] = 1
    seg = GroundTruthSegmenter(DetectorErrorModel(miss_probability=0.3), seed=5)
    a = seg.corrupt(labels)
    seg.reset(0)
    assert np.array_equal(a, seg.corrupt(labels))
    kept = (a == 1).sum() / (labels == 1).sum()
    assert 0.55 < kept < 0.85


def test_confusions_change_category_only():
    out = GroundTruthSegmenter(DetectorErrorModel(confusion_probability=1.0), seed=1).corrupt(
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
        GroundTruthSegmenter(DetectorErrorModel(erode_px=1)).corrupt(np.zeros((4, 4, 3), np.uint8))


def test_backend_reads_the_frames_simulator_labels():
    from lrognav import messages as m
    from lrognav import stages

    seg = stages.build("segmenter", "gt", {"min_area_px": 10, "seed": 3})
    frame = stages.Frame(seq=0, pose=m.Pose2D(x_m=0, y_m=0, yaw_rad=0), truth_labels=_scene())
    assert not (seg.segment(frame) == 1).any() and (seg.segment(frame) == 4).any()
    with pytest.raises(ValueError, match="sim/semantic"):
        seg.segment(stages.Frame(0, rgb=np.zeros((120, 160, 3), np.uint8)))
