"""Wheel-encoder (and gyro) odometry for the Kobuki, as kobuki_core computes it.

Consumes one :class:`~lrognav.kobuki.protocol.CoreSensors` per feedback packet (uint16 encoder
ticks that wrap, the firmware's uint16 millisecond clock) and optionally the packet's
:class:`~lrognav.kobuki.protocol.Inertia`; produces :class:`OdometryState`: pose
``x_m, y_m, yaw_rad`` in the odometry frame (origin and heading zero where it started) and body
rates ``linear_mps, angular_radps``, plus the wheel angles for joint states.
Source: the reference specs/kobuki_ros.md A.7.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

from lrognav.geometry import wrap_angle
from lrognav.kobuki.kinematics import TICK_TO_RAD, WHEEL_RADIUS_M, WHEELBASE_M
from lrognav.kobuki.protocol import CoreSensors, Inertia

# The driver leaves dt unset until the firmware clock first moves; 20 ms is the stream period.
DEFAULT_DT_S = 0.02


class HeadingSource(Enum):
    GYRO = "gyro"  # the official default (use_imu_heading = true)
    ENCODERS = "encoders"


def wrap_int16_delta(current: int, previous: int) -> int:
    """Signed difference of two uint16 counters; exact while |delta| < 32768."""
    d = (current - previous) & 0xFFFF
    return d - 0x10000 if d >= 0x8000 else d


@dataclass(frozen=True, slots=True)
class OdometryConfig:
    heading_source: HeadingSource = HeadingSource.GYRO
    tick_to_rad: float = TICK_TO_RAD
    wheel_radius_m: float = WHEEL_RADIUS_M
    wheelbase_m: float = WHEELBASE_M


@dataclass(frozen=True, slots=True)
class OdometryState:
    x_m: float = 0.0
    y_m: float = 0.0
    yaw_rad: float = 0.0
    linear_mps: float = 0.0
    angular_radps: float = 0.0
    left_wheel_rad: float = 0.0  # total wheel angle since start
    right_wheel_rad: float = 0.0
    left_wheel_radps: float = 0.0
    right_wheel_radps: float = 0.0
    timestamp_ms: int = 0  # firmware clock of the packet this came from
    heading_from_gyro: bool = False


class OdometryIntegrator:
    """Integrates encoder ticks into a pose; heading from the gyro or the encoders."""

    def __init__(self, config: OdometryConfig | None = None) -> None:
        self.config = config or OdometryConfig()
        self.reset()

    def reset(self) -> None:
        """Back to the origin; the next gyro sample becomes heading zero again."""
        self._last_left: int | None = None
        self._last_right: int | None = None
        self._last_timestamp_ms: int | None = None
        self._dt_s = DEFAULT_DT_S
        self._heading_offset_rad: float | None = None
        self._x = self._y = self._yaw = 0.0
        self._left_rad = self._right_rad = 0.0
        self.state = OdometryState()

    def update(self, core: CoreSensors, inertia: Inertia | None = None) -> OdometryState:
        cfg = self.config
        if self._last_left is None or self._last_right is None:
            d_left = d_right = 0
        else:
            d_left = wrap_int16_delta(core.left_encoder, self._last_left)
            d_right = wrap_int16_delta(core.right_encoder, self._last_right)
        self._last_left, self._last_right = core.left_encoder, core.right_encoder

        if self._last_timestamp_ms is not None and core.timestamp_ms != self._last_timestamp_ms:
            dt_ms = wrap_int16_delta(core.timestamp_ms, self._last_timestamp_ms)
            # A backwards clock is a firmware reset or corruption; keep the last good period.
            if dt_ms > 0:
                self._dt_s = dt_ms / 1000.0
        self._last_timestamp_ms = core.timestamp_ms

        dphi_left = cfg.tick_to_rad * d_left
        dphi_right = cfg.tick_to_rad * d_right
        self._left_rad += dphi_left
        self._right_rad += dphi_right
        ds = cfg.wheel_radius_m * (dphi_left + dphi_right) / 2.0
        dtheta = wrap_angle(cfg.wheel_radius_m * (dphi_right - dphi_left) / cfg.wheelbase_m)

        # kobuki_core moves along the heading from before this step, not a mid-point heading.
        self._x += math.cos(self._yaw) * ds
        self._y += math.sin(self._yaw) * ds
        dt = self._dt_s
        angular = dtheta / dt
        from_gyro = False
        if cfg.heading_source is HeadingSource.GYRO and inertia is not None:
            if self._heading_offset_rad is None:
                self._heading_offset_rad = inertia.angle_rad
            self._yaw = wrap_angle(inertia.angle_rad - self._heading_offset_rad)
            angular = inertia.angle_rate_radps
            from_gyro = True
        else:
            # Packets without inertia fall back to the encoders for that step.
            self._yaw = wrap_angle(self._yaw + dtheta)

        self.state = OdometryState(
            x_m=self._x,
            y_m=self._y,
            yaw_rad=self._yaw,
            linear_mps=ds / dt,
            angular_radps=angular,
            left_wheel_rad=self._left_rad,
            right_wheel_rad=self._right_rad,
            left_wheel_radps=dphi_left / dt,
            right_wheel_radps=dphi_right / dt,
            timestamp_ms=core.timestamp_ms,
            heading_from_gyro=from_gyro,
        )
        return self.state
