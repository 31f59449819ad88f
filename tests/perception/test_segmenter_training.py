"""``lrognav train-segmenter``'s parts: IoU arithmetic, class weights, poses that see objects,
the frame cache, and (slow) a whole tiny run that resumes, exports and evaluates."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from lrognav.learning.segmenter_frames import SegmenterFrameSettings, load_frames, sample_poses
from lrognav.training.segmenter import class_weights, confusion, iou_report


def test_iou_is_tp_over_tp_fp_fn_and_miou_skips_absent_classes():
    truth = np.array([0, 0, 0, 1, 1, 2, 2, 2])
    pred = np.array([0, 0, 1, 1, 1, 2, 0, 3])
    report = iou_report(confusion(pred, truth, 4), ["none", "a", "b", "c"])
    assert report["iou"]["none"] == pytest.approx(2 / 4)  # tp 2, fp 1, fn 1
    assert report["iou"]["a"] == pytest.approx(2 / 3)  # tp 2, fp 1
    assert report["iou"]["b"] == pytest.approx(1 / 3)  # tp 1, fn 2
    assert report["iou"]["c"] == 0.0  # predicted, never true: in the table, not the mean
    assert report["miou_objects"] == pytest.approx((2 / 3 + 1 / 3) / 2)
    assert report["miou_with_none"] == pytest.approx((2 / 4 + 2 / 3 + 1 / 3) / 3)
    assert report["pixel_accuracy"] == pytest.approx(5 / 8)
    assert report["classes_present"] == ["none", "a", "b"]


def test_class_weights_favour_rare_classes_within_the_cap():
    labels = np.zeros(10_000, np.uint8)
    labels[:100] = 3  # 1 %
    labels[100:101] = 5  # 0.01 %
    w = class_weights(labels, 16)
    assert w[0] == 1.0
    assert w[3] == pytest.approx(math.sqrt(0.9899 / 0.01), rel=1e-3)
    assert w[5] == 10.0  # capped
    assert w[7] == 1.0  # absent: any weight, it never counts


def test_object_poses_stand_on_valid_cells_and_face_an_object():
    from lrognav.world.body import DiscFootprint
    from lrognav.world.procedural import generate_house

    house = generate_house(0)
    poses = sample_poses(house, 40, np.random.default_rng(0), object_fraction=1.0)
    valid = DiscFootprint.for_agent(house).valid_cells
    centres = []
    for obj in house.objects:
        cells = np.argwhere(house.object_map == obj.instance_id)
        if len(cells):
            centres.append(house.cell_to_world(*cells.mean(axis=0)))
    centres = np.array(centres)
    for x, y, yaw in poses:
        assert valid[house.world_to_cell(x, y)]
        d = np.hypot(centres[:, 0] - x, centres[:, 1] - y)
        bearing = np.arctan2(centres[:, 1] - y, centres[:, 0] - x)
        off = np.abs((bearing - yaw + np.pi) % (2 * np.pi) - np.pi)
        # some object 0.6-3 m away lies within 4 sigma of the heading noise
        assert ((d >= 0.6 - 1e-6) & (d <= 3.0 + 1e-6) & (off < 1.2)).any()


def test_frames_are_rendered_once_then_read_from_the_cache(tmp_path):
    settings = SegmenterFrameSettings(frames_per_house=3, input_width=64, input_height=32)
    lines: list[str] = []
    first = load_frames(["procedural:0"], settings, tmp_path, log=lines.append, progress=False)
    (path,) = tmp_path.glob("*.npz")
    stamp = path.stat().st_mtime_ns
    again = load_frames(["procedural:0"], settings, tmp_path, log=lines.append, progress=False)
    assert path.stat().st_mtime_ns == stamp
    assert "1 rendered" in lines[0] and "0 rendered" in lines[1]
    assert first.rgb.shape == (3, 32, 64, 3) and first.labels.shape == (3, 32, 64)
    assert np.array_equal(first.rgb, again.rgb) and np.array_equal(first.labels, again.labels)
    assert np.allclose(first.depth_m, again.depth_m, atol=5e-3)  # float16 on disk
    assert first.labels.max() < 16 and (first.labels > 0).any()
    other = SegmenterFrameSettings(frames_per_house=3, input_width=64, input_height=32, seed=1)
    load_frames(["procedural:0"], other, tmp_path, log=lines.append, progress=False)
    assert len(list(tmp_path.glob("*.npz"))) == 2  # other settings, another file


@pytest.mark.slow
def test_a_tiny_run_resumes_exports_and_evaluates(tmp_path):
    pytest.importorskip("torch")
    from lrognav.training.segmenter import SegmenterTrainOptions, train_segmenter

    def options(steps: int) -> SegmenterTrainOptions:
        return SegmenterTrainOptions(
            out_dir=tmp_path / "run",
            train_houses=("procedural:0",),
            eval_houses=("procedural:1",),
            frames=SegmenterFrameSettings(frames_per_house=6),
            eval_frames_per_house=3,
            steps=steps,
            batch_size=2,
            log_every=1,
            progress=False,
        )

    lines: list[str] = []
    train_segmenter(options(2), log=lines.append)
    report = train_segmenter(options(4), log=lines.append)
    assert any("resuming" in ln and "at step 2" in ln for ln in lines)
    rows = (tmp_path / "run" / "train_log.csv").read_text().splitlines()
    assert [r.split(",")[0] for r in rows[1:]] == ["1", "2", "3", "4"]
    assert report["steps"] == 4
    saved = json.loads((tmp_path / "run" / "eval.json").read_text())
    assert saved["onnx"]["pixels"] == 3 * 96 * 128
    # the exported file and torch agree on nearly every pixel, so on the IoUs
    assert abs(saved["onnx"]["pixel_accuracy"] - saved["torch"]["pixel_accuracy"]) < 1e-3
    card = (tmp_path / "run" / "rednet-small.md").read_text()
    assert "sha256" in card and "| chair |" in card
