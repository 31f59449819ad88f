"""Scoring and drawing an exported predictor against cache labels (a real onnxruntime model)."""

from __future__ import annotations

import numpy as np
import pytest

from lrognav.cli import main
from lrognav.inference.inputs import InputSpec
from lrognav.inference.onnx_model import OnnxPotentialModel
from lrognav.learning.cache import TrainingCache, build_cache
from lrognav.learning.dataset import build_dataset
from lrognav.learning.predictions import head_errors, o2r_correlation
from tests.onnx_models import write_model


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("pred")
    build_dataset(root / "ds", ["procedural:2"], 6, seed=1, samples_per_shard=6, progress=False)
    return build_cache(
        [root / "ds"], root / "cache", InputSpec(input_size_cells=96), workers=1, progress=False
    )


def test_a_model_that_predicts_zero_scores_its_labels_mean_error(cache_dir, tmp_path):
    spec = InputSpec(input_size_cells=96)
    model = OnnxPotentialModel.load(write_model(tmp_path / "zero.onnx", "lrognav", spec=spec))
    cache = TrainingCache(cache_dir)
    scores = head_errors(model, cache, list(range(len(cache))))
    # object and area heads predict 0, so their error is the mean label on the support cells
    want = []
    for i in range(len(cache)):
        inputs, labels = cache.example(i, np.random.default_rng([7, i]))
        if labels.support.any():
            want.append(labels.object[int(inputs.target_index)][labels.support].mean())
    assert scores["examples"] == len(want)
    assert scores["object_mae"] == pytest.approx(np.mean(want), rel=1e-5)
    assert 0.0 <= scores["pick_quality_random"] <= 1.0
    assert "o2r_mae" in scores


def test_predict_cli_draws_and_rejects_other_resolutions(cache_dir, tmp_path, capsys):
    spec = InputSpec(input_size_cells=96)
    path = write_model(tmp_path / "m.onnx", "poni", spec=spec)
    out = tmp_path / "p.png"
    assert (
        main(["dataset", "predict", str(cache_dir), "--model", str(path), "--out", str(out)]) == 0
    )
    assert out.stat().st_size > 10_000 and "object_mae" in capsys.readouterr().out
    other = write_model(tmp_path / "o.onnx", "poni", spec=InputSpec(input_size_cells=48))
    assert main(["dataset", "predict", str(cache_dir), "--model", str(other)]) != 0
    assert "48^2 inputs" in capsys.readouterr().err


def test_o2r_correlation_is_one_for_the_labels_and_undefined_for_a_constant(cache_dir, tmp_path):
    spec = InputSpec(input_size_cells=96)
    cache = TrainingCache(cache_dir)
    i = next(
        k
        for k in range(len(cache))
        if np.ptp(cache.example(k, np.random.default_rng([7, k]))[1].o2r[:, :, :]) > 0
    )
    inputs, labels = cache.example(i, np.random.default_rng([7, i]))
    t = int(inputs.target_index)
    assert labels.o2r_support.any() and np.ptp(labels.o2r[t][labels.o2r_support]) > 0
    echo = write_model(tmp_path / "echo.onnx", "lrognav", {"o2r": labels.o2r}, spec=spec)
    scores = head_errors(OnnxPotentialModel.load(echo), cache, [i])
    assert scores["o2r_corr"] == pytest.approx(1.0, abs=1e-4)
    assert scores["o2r_cells"] == int(labels.o2r_support.sum())
    assert scores["o2r_label_std"] == pytest.approx(scores["o2r_pred_std"], rel=1e-3)
    flat = write_model(tmp_path / "flat.onnx", "lrognav", spec=spec)
    scores = head_errors(OnnxPotentialModel.load(flat), cache, [i])
    assert np.isnan(scores["o2r_corr"]) and scores["o2r_pred_std"] == 0.0


def test_o2r_correlation_takes_each_targets_mean_out():
    rng = np.random.default_rng(0)
    target = np.repeat([0, 1], 200)
    label = np.where(target == 0, -0.6, 0.6) + 0.2 * rng.standard_normal(400)
    knows_means = np.where(target == 0, -0.5, 0.5)  # the per-target mean, no room knowledge
    scores = o2r_correlation(knows_means, label, target)
    assert scores["o2r_corr_pooled"] > 0.9 and np.isnan(scores["o2r_corr"])
    ranks = knows_means + (label - np.where(target == 0, -0.6, 0.6))  # also ranks within targets
    assert o2r_correlation(ranks, label, target)["o2r_corr"] == pytest.approx(1.0)


def test_zero_room_map_feeds_the_same_examples_without_room_evidence(cache_dir, tmp_path, capsys):
    spec = InputSpec(input_size_cells=96)
    inputs = ("map", "room_index", "room_weight", "target_index", "room_map")
    path = write_model(tmp_path / "r.onnx", "lrognav", spec=spec, inputs=inputs)
    model = OnnxPotentialModel.load(path)
    cache = TrainingCache(cache_dir)
    fed = []
    run = model.run
    model.run = lambda x: fed.append((x.room_map.any(), int(x.target_index))) or run(x)
    head_errors(model, cache, list(range(len(cache))))
    head_errors(model, cache, list(range(len(cache))), room_map=False)
    n = len(fed) // 2
    assert any(seen for seen, _ in fed[:n]) and not any(seen for seen, _ in fed[n:])
    assert [t for _, t in fed[:n]] == [t for _, t in fed[n:]]  # the same draws
    assert (
        main(["dataset", "predict", str(cache_dir), "--model", str(path), "--zero-room-map"]) == 0
    )
    assert "o2r_corr" in capsys.readouterr().out


def test_fused_pick_quality_scores_the_fusion_the_goal_stage_runs(cache_dir, tmp_path):
    spec = InputSpec(input_size_cells=96)
    cache = TrainingCache(cache_dir)
    i = next(
        k
        for k in range(len(cache))
        if np.ptp(cache.example(k, np.random.default_rng([7, k]))[1].object) > 0
    )
    inputs, labels = cache.example(i, np.random.default_rng([7, i]))
    t = int(inputs.target_index)
    shape = labels.object.shape
    # object and area heads flat; the O2R head (in [-1, 1]) ranks cells as the object label does,
    # so only a fusion that reads O2R picks the best frontier
    o2r = 2.0 * labels.object - 1.0
    sigma = {
        "object_log_sigma": np.full(shape, 3.0, np.float32),
        "area_log_sigma": np.full((1, *shape[1:]), 3.0, np.float32),
        "o2r_log_sigma": np.full(shape, -3.0, np.float32),
    }
    flat_object = np.zeros(shape, np.float32)
    flat_object[t][labels.support] = 0.5
    path = write_model(
        tmp_path / "fused.onnx", "lrognav", {"object": flat_object, "o2r": o2r, **sigma}, spec=spec
    )
    scores = head_errors(OnnxPotentialModel.load(path), cache, [i])
    label = labels.object[t][labels.support]
    assert label[0] < label.max()  # the object head alone picks worse than the best
    assert scores["pick_quality"] == pytest.approx(label[0] / label.max())  # first of a tie
    assert scores["pick_quality_weighted"] == pytest.approx(1.0)
    assert scores["pick_quality_uncertainty"] == pytest.approx(1.0)
    assert scores["pick_quality_poni"] == pytest.approx(scores["pick_quality"])
    # a PONI model has no O2R head and no sigma planes: only its own fusion is scored
    poni = write_model(tmp_path / "p.onnx", "poni", {"object": labels.object}, spec=spec)
    scores = head_errors(OnnxPotentialModel.load(poni), cache, [i])
    assert scores["pick_quality_poni"] == pytest.approx(1.0)
    assert "pick_quality_weighted" not in scores and "pick_quality_uncertainty" not in scores
