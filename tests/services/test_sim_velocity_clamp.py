"""The free-running sim cuts ``cmd/vel`` to the Kobuki's limits, as the base's bridge does, and
counts every command it cut (issue 26, item 6: 1e6 m/s teleported the agent 4.9 m)."""

from __future__ import annotations

import logging
import math

import pytest

from lrognav import messages as m
from lrognav.base_limits import MAX_ANGULAR_RADPS, MAX_LINEAR_MPS
from lrognav.kobuki.kinematics import VelocityLimits
from lrognav.transport.service import Service
from services.sim.service import SimConfig, SimService
from tests.bus.helpers import client_config

RATE_HZ = 10.0


def test_a_command_beyond_the_base_limits_is_clamped_and_counted(router, port, caplog):
    cfg = SimConfig(
        house="procedural:1", n_episodes=3, width=64, height=48, autostart=False,
        lockstep=False, rate_hz=RATE_HZ,
    )  # fmt: skip
    with Service("sim", client_config(port), cfg) as svc:
        sim = SimService(cfg, svc)
        try:
            sim.load(cfg.house)
            sim.reset(m.SimReset(house="procedural:1", episode_index=0))

            def moved_by(linear: float, angular: float) -> tuple[float, float]:
                before = sim.obs.pose
                sim.on_velocity(m.VelocityCommand(linear_mps=linear, angular_radps=angular))
                sim.tick()
                after = sim.obs.pose
                turn = math.remainder(after.yaw_rad - before.yaw_rad, 2 * math.pi)
                return math.hypot(after.x_m - before.x_m, after.y_m - before.y_m), turn

            with caplog.at_level(logging.WARNING):
                dist, turn = moved_by(1e6, -50.0)
            assert dist <= MAX_LINEAR_MPS / RATE_HZ + 1e-9  # was 4.9 m in one tick
            assert turn == pytest.approx(-MAX_ANGULAR_RADPS / RATE_HZ, abs=1e-6)
            assert sim.clamped_commands == 1
            assert "beyond the base's limits" in caplog.text and "1 command(s)" in caplog.text
            dist, turn = moved_by(0.3, 0.5)  # within the limits: as commanded, not counted
            assert sim.clamped_commands == 1
            assert turn == pytest.approx(0.5 / RATE_HZ, abs=1e-6)
            moved_by(-2.0, 0.0)
            assert sim.clamped_commands == 2
            assert sim.motions[-1][1:3] == [-MAX_LINEAR_MPS, 0.0]  # the state file has the cut
        finally:
            sim.sim.close()


def test_the_sim_and_the_bridge_clamp_to_one_set_of_limits():
    limits = VelocityLimits()
    assert (limits.max_linear_mps, limits.max_angular_radps) == (MAX_LINEAR_MPS, MAX_ANGULAR_RADPS)
    assert limits.clamp(1e6, -1e6) == (MAX_LINEAR_MPS, -MAX_ANGULAR_RADPS, True)
