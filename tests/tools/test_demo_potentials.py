"""``lrognav demo --policy-set`` and ``--potentials``: the goal backend's settings reach the goal
predictor's environment, and the video and map.png pick the learned policy's maps in force."""

from __future__ import annotations

import argparse

import numpy as np
import pytest

from lrognav import messages as m
from lrognav import stages
from lrognav.cli import build_parser
from lrognav.config import load_config
from lrognav.tools.demo import DemoConfig, _potentials_at


def _demo_args(*argv: str) -> argparse.Namespace:
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return sub.choices["demo"].parse_args(list(argv))


def test_demo_flags_become_goal_settings_and_the_service_reads_them():
    from lrognav.cli.nav import _demo_config

    ns = _demo_args("--method", "lrognav", "--policy-set", "policy=paper", "--policy-set",
                    "give_up_steps=30", "--potentials")  # fmt: skip
    cfg = _demo_config(ns, 160, 120)
    assert cfg.policy_settings == (("policy", "paper"), ("give_up_steps", 30))
    assert cfg.potentials
    assert not _demo_config(_demo_args(), 160, 120).potentials  # off unless asked
    with pytest.raises(ValueError, match="goal backend 'fbe' has no setting policy"):
        DemoConfig(method="fbe", policy_settings=(("policy", "paper"),))
    with pytest.raises(ValueError, match="policy must be one of"):
        DemoConfig(method="lrognav", policy_settings=(("policy", "greedy"),))
    # what run_demo puts in the goal predictor's environment, read as the service reads it
    from services.goal_predictor.service import GoalPredictorConfig

    env = {f"LROGNAV_GOAL_PREDICTOR_{k.upper()}": str(v) for k, v in cfg.policy_settings}
    env["LROGNAV_GOAL_PREDICTOR_METHOD"] = "lrognav"
    service_cfg, _ = load_config(GoalPredictorConfig, "goal_predictor", [], env=env)
    settings = stages.settings_for(stages.backend("goal", "lrognav"), service_cfg)
    assert settings.commitment_values() == {
        "switch_margin": 0.0,
        "give_up_steps": 30,
        "blacklist_unexplored": False,
    }
    # unset, the service keeps the committed policy (the default is unchanged)
    plain, _ = load_config(GoalPredictorConfig, "goal_predictor", [], env={})
    default = stages.settings_for(stages.backend("goal", "poni"), plain)
    assert default.commitment_values()["switch_margin"] == 1.0


def test_the_maps_in_force_at_a_frame():
    names = ("fused", "object", "area", "o2r")
    early = np.full((4, 8, 8), 51, np.uint8)
    late = np.full((4, 8, 8), 255, np.uint8)
    published = {3: (names, early), 7: (names, late), 9: (("fbe_value",), late[:1])}
    goal = m.LongTermGoal(
        row=2, col=5, x_m=0.0, y_m=0.0, source=m.GoalSource.PREDICTOR, target="bed",
        method="lrognav",
    )  # fmt: skip
    assert _potentials_at(published, 2, goal, (8, 8)) is None  # none published yet
    at5 = _potentials_at(published, 5, goal, (8, 8))  # a kept goal: the step-3 maps
    assert at5.names == names and at5.goal_cell == (2, 5)
    assert np.allclose(at5.values, 0.2)
    assert np.allclose(_potentials_at(published, 8, None, (8, 8)).values, 1.0)
    assert _potentials_at(published, 9, goal, (8, 8)) is None  # FBE's value map: no panels
    assert _potentials_at(published, 8, goal, (16, 16)) is None  # not on this map's grid
