"""Continuous mode: bounded, rate-limited velocities toward the short-term goal."""

from __future__ import annotations

import math

import pytest

from lrognav.messages import DiscreteAction
from lrognav.planning import (
    FieldSource,
    PlanStatus,
    PlanStep,
    Twist,
    VelocityConfig,
    VelocityController,
    velocity_command,
)

CFG = VelocityConfig()


def stg(row: int, col: int, action: DiscreteAction = DiscreteAction.MOVE_FORWARD) -> PlanStep:
    return PlanStep(
        action=action,
        stg_row=row,
        stg_col=col,
        stop=action == DiscreteAction.STOP,
        replan=False,
        distance_m=1.0,
        status=PlanStatus.FOLLOWING,
        field_source=FieldSource.MARCHED,
        fmm_runs=1,
        fmm_cells=1,
    )


def settle(controller: VelocityController, step: PlanStep, yaw: float, n: int = 100) -> Twist:
    for _ in range(n):
        out = controller.command(step, 50.5, 50.5, yaw, 0.1)
    return out


def test_goal_ahead_drives_straight_at_the_speed_limit() -> None:
    out = settle(VelocityController(), stg(50, 60), 0.0)
    assert out.linear_mps == pytest.approx(CFG.max_linear_mps)
    assert out.angular_radps == pytest.approx(0.0, abs=1e-9)


def test_goal_to_the_left_turns_counter_clockwise_in_place() -> None:
    out = settle(VelocityController(), stg(60, 50), 0.0)  # +row = +y = left of +x
    assert out.linear_mps == 0.0
    assert out.angular_radps == pytest.approx(CFG.max_angular_radps)
    right = settle(VelocityController(), stg(40, 50), 0.0)
    assert right.linear_mps == 0.0 and right.angular_radps == pytest.approx(-CFG.max_angular_radps)


def test_small_error_arcs_with_reduced_speed() -> None:
    out = settle(VelocityController(), stg(52, 60), 0.0)
    assert 0 < out.linear_mps < CFG.max_linear_mps
    assert 0 < out.angular_radps < CFG.max_angular_radps


def test_acceleration_bounds_hold_at_every_step() -> None:
    controller = VelocityController()
    dt = 0.05
    prev = Twist()
    targets = [stg(50, 60)] * 20 + [stg(60, 50)] * 20 + [stg(50, 60, DiscreteAction.STOP)] * 20
    for step in targets:
        out = controller.command(step, 50.5, 50.5, 0.0, dt)
        assert abs(out.linear_mps - prev.linear_mps) <= CFG.max_linear_accel_mps2 * dt + 1e-12
        assert abs(out.angular_radps - prev.angular_radps) <= (
            CFG.max_angular_accel_radps2 * dt + 1e-12
        )
        assert abs(out.linear_mps) <= CFG.max_linear_mps
        assert abs(out.angular_radps) <= CFG.max_angular_radps
        prev = out
    assert prev == Twist(0.0, 0.0)  # STOP brought it to rest within the bounds


def test_speed_falls_off_near_the_goal_and_errors_are_checked() -> None:
    near = velocity_command(0.0, 0.05, Twist(0.05, 0.0), 0.1, CFG)
    assert near.linear_mps == pytest.approx(0.05)
    with pytest.raises(ValueError, match="dt_s"):
        velocity_command(0.0, 1.0, Twist(), 0.0, CFG)
    with pytest.raises(ValueError, match="max_linear_mps"):
        VelocityConfig(max_linear_mps=-1.0)
    assert velocity_command(math.pi, 1.0, Twist(), 0.1, CFG).linear_mps == 0.0
