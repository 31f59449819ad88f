"""``lrognav eval`` with a learned method: the model path reaches the agent, and an episode that
explored with FBE because the model could not run says why in its row."""

from __future__ import annotations

import pytest

from lrognav import evaluation as ev
from tests.onnx_models import write_model


@pytest.mark.parametrize("model", ["constant", "missing"])
def test_eval_rows_say_whether_the_model_ran(tmp_path, model):
    path = tmp_path / "lrognav.onnx"
    if model == "constant":
        write_model(path, "lrognav")
    cfg = ev.EvalConfig(method="lrognav", max_steps=6, failure_pictures=False, model_path=str(path))
    (row,) = ev.run_job(ev.procedural_jobs(1, 0, 1)[0], cfg, str(tmp_path))
    assert row.steps <= 6
    if model == "constant":
        assert row.fallback_reason is None
    else:
        assert "no such file" in row.fallback_reason and str(path) in row.fallback_reason


def test_eval_policy_settings_reach_the_backend_or_fail_clearly(tmp_path):
    cfg = ev.EvalConfig(
        method="lrognav", model_path="m.onnx", policy_settings=(("fusion", "uncertainty"),)
    )
    assert cfg.goal_settings() == {"model_path": "m.onnx", "fusion": "uncertainty"}
    with pytest.raises(ValueError, match="has no setting fusion"):
        ev.EvalConfig(method="fbe", policy_settings=(("fusion", "uncertainty"),))


def test_the_paper_policy_is_a_setting_of_the_learned_backends(tmp_path, capsys):
    from lrognav.cli import main

    cfg = ev.EvalConfig(method="lrognav", policy_settings=(("policy", "paper"),))
    assert cfg.goal_settings()["policy"] == "paper"
    cfg = ev.EvalConfig(method="poni", policy_settings=(("goal_support", "frontier"),))
    assert cfg.goal_settings()["goal_support"] == "frontier"
    # a bad value is one line from lrognav eval, before any episode runs
    for setting, message in (
        ("policy=greedy", "policy must be one of ('committed', 'paper'), got 'greedy'"),
        ("switch_margin=-1", "switch_margin must be >= 0, got -1"),
    ):
        args = ["eval", "--method", "lrognav", "--policy-set", setting, "--out", str(tmp_path)]
        assert main(args) == 2
        err = capsys.readouterr().err.strip()
        assert err == f"lrognav eval: error: {message}"
    assert not (tmp_path / ev.ROWS_FILE).exists()


def test_a_learned_methods_failure_picture_shows_its_potentials(tmp_path):
    """The failure picture of an lrognav episode gains a row: the agent's map and one panel
    per potential (fused, object, area, O2R); FBE's has the trajectory alone."""
    import cv2

    path = tmp_path / "lrognav.onnx"
    write_model(path, "lrognav")
    heights = {}
    for method in ("fbe", "lrognav"):
        out = tmp_path / method
        cfg = ev.EvalConfig(method=method, max_steps=6, model_path=str(path))
        (row,) = ev.run_job(ev.procedural_jobs(1, 0, 1)[0], cfg, str(out))
        assert not row.success
        (picture,) = (out / "failures").glob("*.png")
        heights[method] = cv2.imread(str(picture)).shape
    fbe, learned = heights["fbe"], heights["lrognav"]
    assert learned[0] > fbe[0] + 100  # the panel row under the same trajectory plot
    assert learned[1] >= fbe[1]
