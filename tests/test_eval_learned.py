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
