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


def test_goal_frames_see_goal_categories_at_the_distances_asked():
    from lrognav.categories import GOAL_CATEGORIES, LABEL_OFFSET, object_index
    from lrognav.learning.segmenter_frames import render_house_frames
    from lrognav.world.procedural import generate_house

    house = generate_house(3)
    goal_labels = [LABEL_OFFSET + object_index(c) for c in GOAL_CATEGORIES]

    def goal_share(settings: SegmenterFrameSettings) -> float:
        frames = render_house_frames(house, settings, np.random.default_rng(5))
        return float(np.mean([np.isin(lab, goal_labels).any() for lab in frames.labels]))

    base = dict(frames_per_house=24, input_width=64, input_height=32, object_fraction=1.0)
    plain = goal_share(SegmenterFrameSettings(**base))
    aimed = goal_share(
        SegmenterFrameSettings(
            **base,
            goal_fraction=1.0,
            visible_retries=3,
            min_object_distance_m=0.5,
            max_object_distance_m=5.0,
            uniform_distance=True,
        )
    )
    assert aimed >= 0.8 and aimed > plain
    with pytest.raises(ValueError, match="object distance range"):
        SegmenterFrameSettings(min_object_distance_m=3.0, max_object_distance_m=1.0)


def test_lovasz_loss_is_low_for_the_right_answer_and_counts_small_classes():
    torch = pytest.importorskip("torch")
    from lrognav.models.rednet import lovasz_softmax_loss

    labels = torch.zeros(1, 8, 8, dtype=torch.long)
    labels[0, 0, 0] = 3  # one pixel of a small class
    right = torch.full((1, 4, 8, 8), -10.0)
    right[:, 0] = 10.0
    right[0, :, 0, 0] = torch.tensor([-10.0, -10.0, -10.0, 10.0])
    missed = right.clone()
    missed[0, :, 0, 0] = torch.tensor([10.0, -10.0, -10.0, -10.0])
    assert float(lovasz_softmax_loss(right, labels)) < 1e-3
    # missing the single pixel costs its class's whole IoU: about half the mean over 2 classes
    assert float(lovasz_softmax_loss(missed, labels)) > 0.45


def test_the_height_channel_puts_the_floor_low_and_a_wall_top_high():
    torch = pytest.importorskip("torch")
    from lrognav.models.rednet import (
        HEIGHT_MEAN_M,
        HEIGHT_STD_M,
        RedNet,
        RedNetSegmenter,
        rednet_config,
    )

    cfg = rednet_config("small-height")
    seg = RedNetSegmenter(RedNet(cfg))
    h, w = cfg.input_height, cfg.input_width
    # a flat floor: the pixel row r at depth = camera height / (drop per metre of that row)
    drop = seg.drop_per_m.view(-1)
    depth = torch.zeros(1, 1, h, w)
    below = drop > 0.05
    depth[0, 0, below] = (cfg.camera_height_m / drop[below]).clamp(max=cfg.depth_max_m)[:, None]
    _, d = seg.normalise(torch.zeros(1, 3, h, w), depth)
    assert d.shape == (1, 2, h, w)
    height_m = d[0, 1] * HEIGHT_STD_M + HEIGHT_MEAN_M
    rows = below & (cfg.camera_height_m / drop < cfg.depth_max_m)
    assert torch.allclose(height_m[rows], torch.zeros(1), atol=1e-4)
    # one channel for configs without it (the published layout)
    assert RedNet(rednet_config("small")).conv1_d.in_channels == 1
    assert "height_channel" not in rednet_config("small").to_dict()


def test_a_run_starts_from_shipped_weights_and_validates(tmp_path):
    pytest.importorskip("torch")
    from lrognav.training.segmenter import (
        SegmenterTrainError,
        SegmenterTrainOptions,
        train_segmenter,
    )

    def options(out: str, **kw) -> SegmenterTrainOptions:
        return SegmenterTrainOptions(
            out_dir=tmp_path / out,
            train_houses=("procedural:0",),
            eval_houses=("procedural:1",),
            val_houses=("procedural:2",),
            val_frames_per_house=2,
            val_every=2,
            frames=SegmenterFrameSettings(frames_per_house=4),
            eval_frames_per_house=2,
            cache_dir=tmp_path / "frames",
            steps=2,
            batch_size=2,
            log_every=1,
            progress=False,
            lovasz_weight=0.5,
            augment=True,
            **kw,
        )

    train_segmenter(options("a"), log=lambda _: None)
    weights = tmp_path / "a" / "rednet-small.pt"
    assert weights.is_file() and (tmp_path / "a" / "rednet-small_learning_curves.png").is_file()
    val = (tmp_path / "a" / "val_log.csv").read_text().splitlines()
    assert val[0].startswith("step,miou_goals") and val[1].startswith("2,")
    lines: list[str] = []
    train_segmenter(options("b", init_from=weights), log=lines.append)
    assert any("starting from the weights of" in ln for ln in lines)
    with pytest.raises(SegmenterTrainError, match="same network"):
        train_segmenter(options("c", init_from=weights, config="small-height"), log=print)
    with pytest.raises(SegmenterTrainError, match="both the training and validation"):
        train_segmenter(dataclass_replace(options("d"), val_houses=("procedural:0",)), log=print)


def dataclass_replace(obj, **kw):
    import dataclasses

    return dataclasses.replace(obj, **kw)


@pytest.mark.shared_data
def test_gibson_training_houses_get_their_own_frame_count(tmp_path, data_dir):
    from lrognav.learning.dataset import HousePaths
    from lrognav.training.segmenter import SegmenterTrainOptions, _training_frames

    def frames(gibson_frames: int | None):
        opts = SegmenterTrainOptions(
            out_dir=tmp_path / "run",
            train_houses=("procedural:0", "gibson:Allensville"),
            eval_houses=("procedural:1",),
            frames=SegmenterFrameSettings(frames_per_house=2),
            paths=HousePaths(data_dir=data_dir),
            progress=False,
            gibson_frames_per_house=gibson_frames,
        )
        return opts, _training_frames(opts, tmp_path / "cache", log=lambda _: None)

    opts, weighted = frames(5)
    assert sorted(weighted.houses) == ["gibson:Allensville"] * 5 + ["procedural:0"] * 2
    assert len(weighted.rgb) == len(weighted.labels) == 7
    assert opts.resumable()["gibson_frames_per_house"] == 5
    _, plain = frames(None)
    assert sorted(plain.houses) == ["gibson:Allensville"] * 2 + ["procedural:0"] * 2
    with pytest.raises(ValueError, match="gibson-frames-per-house"):
        frames(0)
