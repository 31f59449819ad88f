"""Kobuki differential-drive kinematics, velocity limits and the acceleration limiter.

Consumes body velocities (``linear_mps``, ``angular_radps``) or Base Control fields
(``speed_mmps``, ``radius_mm``); produces the other one, wheel speeds, and limited set-points.
The forward conversion is the official driver's ``DiffDrive::velocityCommands`` step for step,
including its int16 clamp-and-truncate; the inverse is what a firmware simulator needs.
Source: the reference specs/kobuki_ros.md A.5, A.7 and part B (limits).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from lrognav.base_limits import MAX_ANGULAR_RADPS, MAX_LINEAR_MPS, clamp_velocity
from lrognav.kobuki.protocol import BaseControl

WHEELBASE_M = 0.230
WHEEL_RADIUS_M = 0.035
TICK_TO_RAD = 0.002436916871363930187454
# ticks -> metres along the floor: TICK_TO_RAD * WHEEL_RADIUS_M (conversions.rst gives the same)
METRES_PER_TICK = 0.000085292090497737556558
TICKS_PER_M = 1.0 / METRES_PER_TICK

# The driver's threshold below which a speed counts as zero.
_EPSILON = 1e-4

INT16_MIN = -32768
INT16_MAX = 32767


def _bound_int16(value: float) -> int:
    # C++ static_cast<short> after clamping: truncates toward zero.
    if value > INT16_MAX:
        return INT16_MAX
    if value < INT16_MIN:
        return INT16_MIN
    return int(value)


def velocity_to_base_control(
    linear_mps: float, angular_radps: float, wheelbase_m: float = WHEELBASE_M
) -> BaseControl:
    """(v, w) -> Base Control (speed mm/s, radius mm), exactly as the official driver does.

    Quirks kept on purpose, since the firmware was tuned against them: fields truncate toward
    zero, and an arc with 1 < |R| < 2 mm truncates to radius +-1, so R in (1, 2) becomes the
    spin code and R in (-2, -1) the radius -1 that the driver otherwise never sends.
    """
    if not (math.isfinite(linear_mps) and math.isfinite(angular_radps)):
        raise ValueError(
            f"velocity must be finite, got linear_mps={linear_mps} angular_radps={angular_radps}"
        )
    vx, wz, bias = float(linear_mps), float(angular_radps), wheelbase_m
    if abs(wz) < _EPSILON:
        return BaseControl(_bound_int16(1000.0 * vx), 0)
    radius = vx * 1000.0 / wz
    if abs(vx) < _EPSILON or abs(radius) <= 1.0:
        return BaseControl(_bound_int16(1000.0 * bias * wz / 2.0), 1)
    if radius > 0.0:
        speed = (radius + 1000.0 * bias / 2.0) * wz
    else:
        speed = (radius - 1000.0 * bias / 2.0) * wz
    return BaseControl(_bound_int16(speed), _bound_int16(radius))


def base_control_to_velocity(
    speed_mmps: int, radius_mm: int, wheelbase_m: float = WHEELBASE_M
) -> tuple[float, float]:
    """Base Control -> (linear_mps, angular_radps): what the firmware does with a command.

    The driver never sends radius -1; it is read as an arc like any other radius.
    """
    half_b_mm = 1000.0 * wheelbase_m / 2.0
    if radius_mm == 0:
        return speed_mmps / 1000.0, 0.0
    if radius_mm == 1:
        return 0.0, speed_mmps / half_b_mm
    angular = speed_mmps / (radius_mm + math.copysign(half_b_mm, radius_mm))
    return angular * radius_mm / 1000.0, angular


def wheel_speeds_mps(
    linear_mps: float, angular_radps: float, wheelbase_m: float = WHEELBASE_M
) -> tuple[float, float]:
    """(left, right) wheel rim speeds."""
    half = angular_radps * wheelbase_m / 2.0
    return linear_mps - half, linear_mps + half


@dataclass(frozen=True, slots=True)
class VelocityLimits:
    """Symmetric caps on the set-point; defaults are the hardware limits from part B."""

    max_linear_mps: float = MAX_LINEAR_MPS
    max_angular_radps: float = MAX_ANGULAR_RADPS

    def __post_init__(self) -> None:
        if not (self.max_linear_mps >= 0 and self.max_angular_radps >= 0):
            raise ValueError(
                f"velocity limits must be >= 0, got max_linear_mps={self.max_linear_mps} "
                f"max_angular_radps={self.max_angular_radps}"
            )

    def clamp(self, linear_mps: float, angular_radps: float) -> tuple[float, float, bool]:
        """Clamped (linear, angular) and whether anything was cut."""
        return clamp_velocity(
            linear_mps, angular_radps, self.max_linear_mps, self.max_angular_radps
        )


@dataclass(frozen=True, slots=True)
class AccelerationLimits:
    """Rate limits on the set-point; defaults are kobuki_core's limiter (A.5).

    ``*_accel_*`` bounds growth of |value| (speeding up), ``*_decel_*`` its shrinking (slowing
    down). kobuki_core applies +0.5/-0.6 to the signed value instead, which makes slowing down
    from reverse use the acceleration bound; bounding the magnitude keeps stops symmetric.
    """

    linear_accel_mps2: float = 0.5
    linear_decel_mps2: float = 0.6
    angular_accel_radps2: float = 3.5
    angular_decel_radps2: float = 4.2

    def __post_init__(self) -> None:
        values = (
            self.linear_accel_mps2,
            self.linear_decel_mps2,
            self.angular_accel_radps2,
            self.angular_decel_radps2,
        )
        if not all(v > 0 and math.isfinite(v) for v in values):
            raise ValueError(f"acceleration limits must be positive and finite, got {values}")


def _step_toward(current: float, target: float, accel: float, decel: float, dt_s: float) -> float:
    if target == current:
        return target
    # Crossing zero: first slow to zero with the decel bound, then speed up with accel.
    if current != 0.0 and (target == 0.0 or (target > 0) != (current > 0)):
        step = decel * dt_s
        if abs(current) <= step:
            remaining = dt_s - abs(current) / decel
            return _step_toward(0.0, target, accel, decel, remaining) if target else 0.0
        return current - math.copysign(step, current)
    bound = accel if abs(target) > abs(current) else decel
    step = bound * dt_s
    if abs(target - current) <= step:
        return target
    return current + math.copysign(step, target - current)


@dataclass(slots=True)
class AccelerationLimiter:
    """Stateful limiter: call :meth:`limit` once per send with the time since the last send."""

    limits: AccelerationLimits = AccelerationLimits()
    linear_mps: float = 0.0
    angular_radps: float = 0.0

    def limit(self, linear_mps: float, angular_radps: float, dt_s: float) -> tuple[float, float]:
        dt = max(0.0, dt_s)
        lim = self.limits
        self.linear_mps = _step_toward(
            self.linear_mps, linear_mps, lim.linear_accel_mps2, lim.linear_decel_mps2, dt
        )
        self.angular_radps = _step_toward(
            self.angular_radps,
            angular_radps,
            lim.angular_accel_radps2,
            lim.angular_decel_radps2,
            dt,
        )
        return self.linear_mps, self.angular_radps

    def reset(self, linear_mps: float = 0.0, angular_radps: float = 0.0) -> None:
        """Jump to a value with no ramp (emergency stops must not be smoothed)."""
        self.linear_mps = linear_mps
        self.angular_radps = angular_radps
