"""Kinematics (the driver's (v, w) -> (speed, radius) rule and its inverse), limits, the
acceleration limiter, odometry on known tick sequences, and the battery estimate."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lrognav.geometry import wrap_angle
from lrognav.kobuki.battery import BatteryLevel, BatteryMonitor
from lrognav.kobuki.kinematics import (
    METRES_PER_TICK,
    TICKS_PER_M,
    AccelerationLimiter,
    AccelerationLimits,
    VelocityLimits,
    base_control_to_velocity,
    velocity_to_base_control,
)
from lrognav.kobuki.odometry import (
    HeadingSource,
    OdometryConfig,
    OdometryIntegrator,
    wrap_int16_delta,
)
from lrognav.kobuki.protocol import BaseControl, ChargerState, CoreSensors, Inertia

# ---------------------------------------------------------------------------- conversion


@pytest.mark.parametrize(
    ("v", "w", "expected"),
    [
        (0.2, 0.0, BaseControl(200, 0)),
        (0.0, 1.0, BaseControl(115, 1)),
        (0.0, -1.0, BaseControl(-115, 1)),
        (0.2, 0.5, BaseControl(257, 400)),  # 257.5 truncates toward zero
        (0.2, -0.5, BaseControl(257, -400)),
        (-0.2, 0.5, BaseControl(-257, -400)),  # -257.5 truncates toward zero
        (0.0, 0.00005, BaseControl(0, 0)),  # below epsilon: straight
        (0.0001, 0.5, BaseControl(57, 1)),  # |radius| <= 1 mm: spin
        (0.003, 2.0, BaseControl(233, 1)),  # R = 1.5 mm is an arc, truncated into the spin code
        (0.5, 0.0002, BaseControl(500, 32767)),  # a huge radius clamps to int16
        (50.0, 0.0, BaseControl(32767, 0)),
        (-50.0, 0.0, BaseControl(-32768, 0)),
    ],
)
def test_official_conversion(v: float, w: float, expected: BaseControl) -> None:
    assert velocity_to_base_control(v, w) == expected


def test_conversion_refuses_non_finite() -> None:
    with pytest.raises(ValueError, match="finite"):
        velocity_to_base_control(math.nan, 0.0)


@settings(max_examples=300, deadline=None)
@given(st.floats(-0.7, 0.7), st.floats(-3.0, 3.0))
def test_inverse_recovers_the_velocity_within_quantisation(v: float, w: float) -> None:
    bc = velocity_to_base_control(v, w)
    v2, w2 = base_control_to_velocity(bc.speed_mmps, bc.radius_mm)
    if abs(w) < 1e-4:
        assert v2 == pytest.approx(v, abs=1e-3)
        assert w2 == 0.0
    elif abs(v) < 1e-4 or abs(v * 1000.0 / w) <= 1.0:
        assert v2 == 0.0
        assert w2 == pytest.approx(w, abs=1e-3 / 0.115 + 1e-9)
    elif bc.radius_mm == 1:
        # Driver quirk, copied on purpose: an arc of 1 < R < 2 mm passes the "|radius| <= 1"
        # test, then truncates to radius 1, which the firmware reads as "spin on the spot".
        assert 1.0 < v * 1000.0 / w < 2.0
        assert v2 == 0.0
    elif abs(v * 1000.0 / w) < 32767:
        # Both fields truncate to whole units (1 mm/s, 1 mm): that bounds the error exactly, and
        # on tight arcs (a radius of a few mm) it is large relative to v.
        radius_mm = v * 1000.0 / w
        denominator = abs(bc.radius_mm) + 115.0
        assert abs(w2 - w) <= (1.0 + abs(w)) / denominator + 1e-9
        assert abs(v2 - v) <= abs(w2 - w) * abs(radius_mm) / 1000.0 + abs(w2) / 1000.0 + 1e-9


def test_velocity_limits_clamp_and_report() -> None:
    limits = VelocityLimits(0.5, 1.0)
    assert limits.clamp(0.3, -0.2) == (0.3, -0.2, False)
    assert limits.clamp(0.9, -3.0) == (0.5, -1.0, True)
    with pytest.raises(ValueError, match="must be >= 0"):
        VelocityLimits(-1.0, 1.0)


def test_acceleration_limiter_ramps_and_resets() -> None:
    limiter = AccelerationLimiter(AccelerationLimits(0.5, 0.6, 3.5, 4.2))
    v = 0.0
    for _ in range(10):
        v, _w = limiter.limit(0.3, 0.0, 0.02)
    assert v == pytest.approx(0.1)  # 10 steps x 0.02 s x 0.5 m/s^2
    for _ in range(5):
        v, _w = limiter.limit(0.0, 0.0, 0.02)
    assert v == pytest.approx(0.1 - 5 * 0.02 * 0.6)
    # Crossing zero: decel down to 0, then accel the other way, within one step.
    limiter.reset(0.005, 0.0)
    v, _ = limiter.limit(-0.3, 0.0, 0.02)
    assert v == pytest.approx(-(0.02 - 0.005 / 0.6) * 0.5)
    limiter.reset()
    assert limiter.limit(0.0, 0.0, 0.02) == (0.0, 0.0)


# ---------------------------------------------------------------------------- odometry


def core(left: int, right: int, ts_ms: int) -> CoreSensors:
    return CoreSensors(
        timestamp_ms=ts_ms & 0xFFFF, left_encoder=left & 0xFFFF, right_encoder=right & 0xFFFF
    )


def test_wrap_helpers() -> None:
    assert wrap_int16_delta(5, 65530) == 11
    assert wrap_int16_delta(65530, 5) == -11
    assert wrap_angle(math.pi) == pytest.approx(-math.pi)
    assert wrap_angle(-3 * math.pi / 2) == pytest.approx(math.pi / 2)


def test_straight_line_one_metre() -> None:
    odom = OdometryIntegrator(OdometryConfig(heading_source=HeadingSource.ENCODERS))
    ticks_per_step = 117  # about 0.5 m/s at 50 Hz
    steps = round(TICKS_PER_M / ticks_per_step)
    for i in range(steps + 1):
        state = odom.update(core(i * ticks_per_step, i * ticks_per_step, i * 20))
    assert state.x_m == pytest.approx(steps * ticks_per_step * METRES_PER_TICK, abs=1e-9)
    assert state.x_m == pytest.approx(1.0, abs=0.01)
    assert state.y_m == pytest.approx(0.0, abs=1e-12)
    assert state.yaw_rad == pytest.approx(0.0, abs=1e-12)
    assert state.linear_mps == pytest.approx(ticks_per_step * METRES_PER_TICK / 0.02)


def test_pure_rotation_quarter_turn_from_encoders() -> None:
    odom = OdometryIntegrator(OdometryConfig(heading_source=HeadingSource.ENCODERS))
    # Each wheel travels b/2 * pi/2 for a quarter turn on the spot.
    arc_ticks = 0.115 * (math.pi / 2) * TICKS_PER_M
    steps = 100
    for i in range(steps + 1):
        d = round(arc_ticks * i / steps)
        state = odom.update(core(-d, d, i * 20))
    assert state.yaw_rad == pytest.approx(math.pi / 2, abs=0.002)
    assert math.hypot(state.x_m, state.y_m) == pytest.approx(0.0, abs=1e-9)
    assert state.angular_radps > 0


def test_wrap_around_at_65535_is_continuous() -> None:
    odom = OdometryIntegrator(OdometryConfig(heading_source=HeadingSource.ENCODERS))
    start = 65535 - 500
    for i in range(21):
        # Left counts up through 65535 -> 0; right counts down through 0 -> 65535 (reverse).
        state = odom.update(core(start + 50 * i, 500 - 50 * i, 65500 + 20 * i))
    assert state.left_wheel_rad == pytest.approx(1000 * 0.002436916871363930187454)
    assert state.right_wheel_rad == pytest.approx(-1000 * 0.002436916871363930187454)
    assert state.x_m == pytest.approx(0.0, abs=1e-3)
    # The firmware clock wrapped too; dt stayed 20 ms, so the wheel rate is exact.
    assert state.left_wheel_radps == pytest.approx(50 * 0.002436916871363930187454 / 0.02)


def test_wrap_around_straight_line_matches_unwrapped() -> None:
    a = OdometryIntegrator(OdometryConfig(heading_source=HeadingSource.ENCODERS))
    b = OdometryIntegrator(OdometryConfig(heading_source=HeadingSource.ENCODERS))
    for i in range(200):
        sa = a.update(core(65000 + 37 * i, 65000 + 41 * i, 20 * i))
        sb = b.update(core(1000 + 37 * i, 1000 + 41 * i, 20 * i))
    assert (sa.x_m, sa.y_m, sa.yaw_rad) == pytest.approx((sb.x_m, sb.y_m, sb.yaw_rad))


def test_gyro_heading_overrides_encoders_with_offset_from_first_sample() -> None:
    odom = OdometryIntegrator()  # GYRO is the default, like use_imu_heading
    odom.update(core(0, 0, 0), Inertia(angle_cdeg=4500, angle_rate_cdegps=0))
    state = odom.update(core(100, 100, 20), Inertia(angle_cdeg=7500, angle_rate_cdegps=1000))
    assert state.yaw_rad == pytest.approx(math.radians(30.0))
    assert state.angular_radps == pytest.approx(math.radians(10.0))
    assert state.heading_from_gyro
    # The move used the heading from before the step (0), as kobuki_core does.
    assert state.y_m == pytest.approx(0.0)
    state = odom.update(core(200, 200, 40), Inertia(angle_cdeg=7500, angle_rate_cdegps=0))
    assert state.y_m == pytest.approx(100 * METRES_PER_TICK * math.sin(math.radians(30.0)))
    odom.reset()
    odom.update(core(200, 200, 60), Inertia(angle_cdeg=-9000, angle_rate_cdegps=0))
    assert odom.state.yaw_rad == pytest.approx(0.0)


def test_gyro_heading_falls_back_to_encoders_without_inertia() -> None:
    odom = OdometryIntegrator()
    odom.update(core(0, 0, 0))
    state = odom.update(core(-100, 100, 20))
    assert not state.heading_from_gyro
    assert state.yaw_rad == pytest.approx(200 * METRES_PER_TICK / 0.23)


# ---------------------------------------------------------------------------- battery


def test_battery_percent_and_level() -> None:
    monitor = BatteryMonitor()
    full = monitor.update(16.5, ChargerState.DISCHARGING)
    assert full.percent == pytest.approx(100.0)
    assert full.level is BatteryLevel.HEALTHY
    low = monitor.update(13.6, ChargerState.DISCHARGING)
    assert low.percent == pytest.approx(5 + 95 * 0.4 / 3.3)
    assert low.level is BatteryLevel.LOW
    assert monitor.update(13.0, ChargerState.DISCHARGING).level is BatteryLevel.DANGEROUS
    assert monitor.update(13.0, ChargerState.DISCHARGING).percent == pytest.approx(0.0)
    charged = monitor.update(16.0, ChargerState.CHARGED)
    assert charged.level is BatteryLevel.MAXIMUM
    assert monitor.capacity_v == pytest.approx(16.0)
    assert monitor.update(16.0, ChargerState.DISCHARGING).percent == pytest.approx(100.0)
