"""The distributed stack and the in-process agent take the same actions on the same episode.

``lrognav`` runs a model whose O2R head follows the room belief it is fed (``room_sensitive``),
so its goals, and with them the actions, hold only if room_clip's belief of each frame is the
in-process agent's belief of that frame and the goal predictor decides with it."""

from __future__ import annotations

import os

import pytest

from lrognav.evaluation import EvalConfig, HouseJob, run_job
from lrognav.tools.eval_distributed import evaluate_distributed
from tests.bus.helpers import endpoint


# lrognav runs every service fbe runs, and room_clip and the model besides: the default suite
# runs it; fbe's run is slow.
@pytest.mark.parametrize("method", [pytest.param("fbe", marks=pytest.mark.slow), "lrognav"])
def test_distributed_and_in_process_episodes_take_the_same_actions(method, port, tmp_path):
    os.environ.setdefault("MUJOCO_GL", "egl")
    model_path = ""
    if method == "lrognav":
        from tests.onnx_models import write_model

        model_path = str(write_model(tmp_path / "lrognav.onnx", "lrognav", room_sensitive=True))
    cfg = EvalConfig(
        method=method,
        width=160,
        height=120,
        max_steps=60,
        failure_pictures=False,
        model_path=model_path,
    )
    job = HouseJob("procedural:1", (3,), n_sampled=5, seed=0)
    distributed = []
    evaluate_distributed([job], cfg, distributed.extend, listen=endpoint(port))
    in_process = run_job(job, cfg, str(tmp_path))
    assert len(distributed) == len(in_process) == 1
    d, p = distributed[0], in_process[0]
    assert d.key == p.key
    assert len(p.actions) >= 20  # a real episode, not a trivial one
    assert d.fallback_reason is None and p.fallback_reason is None  # the model ran
    assert d.actions == p.actions
    assert (d.success, d.steps, d.outcome) == (p.success, p.steps, p.outcome)
    assert abs(d.spl - p.spl) < 1e-9 and abs(d.dts_m - p.dts_m) < 1e-9
    assert abs(d.path_length_m - p.path_length_m) < 1e-9
