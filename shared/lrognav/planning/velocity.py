"""Continuous mode: the planner's short-term goal -> a bounded body velocity for a real base.

Consumes a :class:`~lrognav.planning.fmm_planner.PlanStep` (its short-term goal cell and STOP
decision), the agent's pose in map cells (float row, col, yaw CCW from +x) and the control
period; produces a :class:`Twist` ``(linear_mps, angular_radps)``, angular positive =
counter-clockwise = to the left, the convention of the sim's ``step_velocity`` and of
``VelocityCommand``.

Law: heading error ``e = wrap(bearing(STG centre) - yaw)``; ``angular = clip(k_h * e)``;
``linear = min(v_max, k_d * distance) * cos(e)`` when ``|e|`` is below the rotate-in-place angle,
else 0 (a differential base turns on the spot rather than arcing into a wall); STOP -> (0, 0).
Both outputs are then rate-limited by the acceleration bounds against the previous command, so a
jump in the STG never produces a step in wheel speed. Braking is rate-limited too; an emergency
stop is the base's job (bumpers, the watchdog), not this controller's.

The STG cell's centre ``(stg + 0.5)`` and the float agent position are used here (not SemExp's
integer cells), because a continuous controller would otherwise chatter at cell boundaries.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from lrognav.geometry import wrap_angle
from lrognav.messages import DiscreteAction
from lrognav.planning.fmm_planner import PlanStep


@dataclass(frozen=True)
class VelocityConfig:
    """Speed, acceleration and gain limits of the continuous controller."""

    max_linear_mps: float = 0.25
    max_angular_radps: float = 1.0
    max_linear_accel_mps2: float = 0.5
    max_angular_accel_radps2: float = 2.0
    rotate_in_place_rad: float = math.radians(45.0)
    heading_gain_per_s: float = 2.0
    distance_gain_per_s: float = 1.0

    def __post_init__(self) -> None:
        for name in (
            "max_linear_mps",
            "max_angular_radps",
            "max_linear_accel_mps2",
            "max_angular_accel_radps2",
            "heading_gain_per_s",
            "distance_gain_per_s",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0, got {value}")
        if not 0 < self.rotate_in_place_rad <= math.pi:
            raise ValueError(
                f"rotate_in_place_rad must be in (0, pi], got {self.rotate_in_place_rad}"
            )


@dataclass(frozen=True)
class Twist:
    """A body velocity: forward speed and yaw rate (positive = counter-clockwise)."""

    linear_mps: float = 0.0
    angular_radps: float = 0.0


def _toward(previous: float, target: float, max_change: float) -> float:
    return previous + min(max(target - previous, -max_change), max_change)


def velocity_command(
    heading_error_rad: float,
    distance_m: float,
    previous: Twist,
    dt_s: float,
    config: VelocityConfig,
    *,
    stop: bool = False,
) -> Twist:
    """The rate-limited velocity toward a point ``distance_m`` away at ``heading_error_rad``.

    ``heading_error_rad`` is positive when the point is to the left (counter-clockwise).
    """
    if not (math.isfinite(dt_s) and dt_s > 0):
        raise ValueError(f"dt_s must be finite and > 0, got {dt_s}")
    if not (math.isfinite(heading_error_rad) and math.isfinite(distance_m)):
        raise ValueError(
            f"heading error and distance must be finite, got {heading_error_rad}, {distance_m}"
        )
    if stop:
        linear = angular = 0.0
    else:
        error = wrap_angle(heading_error_rad)
        angular = config.heading_gain_per_s * error
        angular = min(max(angular, -config.max_angular_radps), config.max_angular_radps)
        if abs(error) >= config.rotate_in_place_rad:
            linear = 0.0
        else:
            speed = min(config.max_linear_mps, config.distance_gain_per_s * max(distance_m, 0.0))
            linear = speed * max(math.cos(error), 0.0)
    return Twist(
        linear_mps=_toward(previous.linear_mps, linear, config.max_linear_accel_mps2 * dt_s),
        angular_radps=_toward(
            previous.angular_radps, angular, config.max_angular_accel_radps2 * dt_s
        ),
    )


class VelocityController:
    """Turns successive plan steps into rate-limited velocities; one per base."""

    def __init__(self, config: VelocityConfig | None = None, resolution_m: float = 0.05) -> None:
        if not resolution_m > 0:
            raise ValueError(f"resolution_m must be > 0, got {resolution_m}")
        self.config = config or VelocityConfig()
        self.resolution_m = resolution_m
        self._last = Twist()

    def reset(self) -> None:
        """Forget the last command (the base is at rest)."""
        self._last = Twist()

    @property
    def last(self) -> Twist:
        return self._last

    def command(
        self,
        step: PlanStep,
        agent_row: float,
        agent_col: float,
        agent_yaw_rad: float,
        dt_s: float,
    ) -> Twist:
        """The velocity for one control period toward ``step``'s short-term goal."""
        d_row = step.stg_row + 0.5 - agent_row
        d_col = step.stg_col + 0.5 - agent_col
        error = wrap_angle(math.atan2(d_row, d_col) - agent_yaw_rad)
        distance_m = math.hypot(d_row, d_col) * self.resolution_m
        self._last = velocity_command(
            error,
            distance_m,
            self._last,
            dt_s,
            self.config,
            stop=step.action == DiscreteAction.STOP,
        )
        return self._last
