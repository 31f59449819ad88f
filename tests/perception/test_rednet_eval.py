"""``lrognav eval`` / ``lrognav demo`` with ``--perception rednet``: the model path and the other
segmenter settings reach the agent (and the services' environment), a wrong one is one clear
error."""

from __future__ import annotations

import argparse

import pytest

pytest.importorskip("torch")  # to export the test model

from lrognav import evaluation as ev
from lrognav.cli import build_parser, main
from lrognav.cli.nav import perception_settings
from lrognav.inference.onnx_model import ModelLoadError
from lrognav.tools.demo import DemoConfig


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    from tests.perception.models import export_small_rednet

    path, _, _ = export_small_rednet(tmp_path_factory.mktemp("eval") / "rednet.onnx")
    return path


def _parse(command: str, *argv: str) -> argparse.Namespace:
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return sub.choices[command].parse_args(list(argv))


def test_the_flags_become_segmenter_settings(model):
    for command in ("eval", "demo"):
        ns = _parse(
            command,
            "--perception",
            "rednet",
            "--perception-model",
            str(model),
            "--perception-set",
            "min_score=0.4",
            *(["--out", "x"] if command == "eval" else []),
        )
        assert perception_settings(ns) == (("model_path", str(model)), ("min_score", 0.4))
    demo = DemoConfig(perception="rednet", perception_settings=(("model_path", str(model)),))
    assert demo.perception_settings == (("model_path", str(model)),)
    with pytest.raises(ValueError, match="segmenter backend 'gt' has no setting model_path"):
        DemoConfig(perception="gt", perception_settings=(("model_path", "m.onnx"),))


def test_an_eval_episode_runs_rednet_and_a_missing_model_stops_it(model, tmp_path):
    cfg = ev.EvalConfig(
        perception="rednet",
        perception_settings=(("model_path", str(model)),),
        max_steps=4,
        failure_pictures=False,
    )
    (row,) = ev.run_job(ev.procedural_jobs(1, 0, 1)[0], cfg, str(tmp_path))
    assert 1 <= row.steps <= 4
    missing = ev.EvalConfig(
        perception="rednet",
        perception_settings=(("model_path", str(tmp_path / "none.onnx")),),
        max_steps=4,
        failure_pictures=False,
    )
    with pytest.raises(ModelLoadError, match="none.onnx: no such file"):
        ev.run_job(ev.procedural_jobs(1, 0, 1)[0], missing, str(tmp_path / "b"))


def test_a_setting_the_segmenter_lacks_is_one_cli_error(capsys, tmp_path):
    code = main(
        ["eval", "--perception", "gt", "--perception-model", "m.onnx", "--out", str(tmp_path)]
    )
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert err.endswith(
        "segmenter backend 'gt' has no setting model_path; known: "
        "confusion_probability, erode_px, min_area_px, miss_probability, seed"
    )
    assert "\n" not in err


def test_a_missing_segmenter_model_stops_a_run_with_workers_in_one_line(capsys, tmp_path):
    """The model fails in the workers, before any episode: the run stops with the model's
    error (rc 2, one line), not a table of per-episode error rows."""
    args = ["eval", "--perception", "rednet", "--perception-model", str(tmp_path / "none.onnx")]
    args += ["--episodes", "2", "--workers", "2", "--max-steps", "4"]
    args += ["--no-failure-pictures", "--out", str(tmp_path / "run")]
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err == f"lrognav eval: error: segmenter model {tmp_path / 'none.onnx'}: no such file"
    assert ev.load_rows(tmp_path / "run") == []
