"""The bridge core in injected time: watchdog, safety stops, discrete actions, garbage input.

A small kinematic robot (``Plant``) closes the loop: it decodes the bytes the bridge writes with
the real parser, integrates the last Base Control and answers with feedback frames, so the
bridge is exercised through its public inputs and outputs only.
"""

from __future__ import annotations

import math
import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lrognav.geometry import wrap_angle
from lrognav.kobuki.bridge import (
    ActionOutcome,
    ActionResult,
    BridgeConfig,
    BridgeEvent,
    CommandOutcome,
    CommandSource,
    EventKind,
    KobukiBridge,
    Led,
    LedColour,
)
from lrognav.kobuki.kinematics import (
    METRES_PER_TICK,
    AccelerationLimits,
    base_control_to_velocity,
    wheel_speeds_mps,
)
from lrognav.kobuki.odometry import HeadingSource
from lrognav.kobuki.protocol import (
    BaseControl,
    BumperFlag,
    CliffFlag,
    CoreSensors,
    FeedbackFrame,
    GeneralPurposeOutput,
    GpOutputBit,
    Inertia,
    PacketDirection,
    PacketParser,
    WheelDropFlag,
)
from lrognav.messages import DiscreteAction

PERIOD_S = 0.02


class Plant:
    """A kinematic Kobuki: last Base Control in, encoder ticks and gyro angle out."""

    def __init__(self, heading_rad: float = 0.0, tau_s: float = 0.0, frozen: bool = False):
        self.parser = PacketParser(PacketDirection.COMMAND)
        self.command = BaseControl(0, 0)
        self.commands: list[BaseControl] = []
        self.x = self.y = self.yaw = 0.0
        self.heading = heading_rad
        self.v = self.w = 0.0
        self.left = self.right = 0.0
        self.ts = 0
        self.tau_s = tau_s
        self.frozen = frozen  # wheels stuck: commands are received but nothing moves
        self.bumper = self.cliff = self.wheel_drop = 0
        self.battery_dv = 160

    def receive(self, writes: list[bytes]) -> None:
        for packet in self.parser.feed(b"".join(writes)):
            for sp in packet.sub_payloads:
                if isinstance(sp, BaseControl):
                    self.command = sp
                    self.commands.append(sp)

    def step(self, dt: float = PERIOD_S) -> FeedbackFrame:
        tv, tw = base_control_to_velocity(self.command.speed_mmps, self.command.radius_mm)
        if self.frozen:
            tv = tw = 0.0
        a = 1.0 if self.tau_s <= 0 else 1.0 - math.exp(-dt / self.tau_s)
        self.v += (tv - self.v) * a
        self.w += (tw - self.w) * a
        mid = self.yaw + 0.5 * self.w * dt
        self.x += self.v * math.cos(mid) * dt
        self.y += self.v * math.sin(mid) * dt
        self.yaw = wrap_angle(self.yaw + self.w * dt)
        self.heading = wrap_angle(self.heading + self.w * dt)
        lw, rw = wheel_speeds_mps(self.v, self.w)
        self.left += lw * dt / METRES_PER_TICK
        self.right += rw * dt / METRES_PER_TICK
        self.ts = (self.ts + 20) & 0xFFFF
        core = CoreSensors(
            timestamp_ms=self.ts,
            bumper=self.bumper,
            wheel_drop=self.wheel_drop,
            cliff=self.cliff,
            left_encoder=int(round(self.left)) & 0xFFFF,
            right_encoder=int(round(self.right)) & 0xFFFF,
            battery_dv=self.battery_dv,
        )
        inertia = Inertia(
            int(round(math.degrees(self.heading) * 100)), int(round(math.degrees(self.w) * 100))
        )
        return FeedbackFrame(core=core, inertia=inertia)


class Rig:
    """Bridge + plant + injected clock; collects every output."""

    def __init__(self, config: BridgeConfig | None = None, plant: Plant | None = None):
        self.bridge = KobukiBridge(config)
        self.plant = plant or Plant()
        self.now = 0.0
        self.events: list[BridgeEvent] = []
        self.results: list[ActionResult] = []
        self.writes: list[bytes] = []

    def drain(self) -> None:
        out = self.bridge.take_output()
        self.plant.receive(out.writes)
        self.writes += out.writes
        self.events += out.events
        self.results += out.action_results

    def feedback(self, n: int = 1) -> None:
        for _ in range(n):
            self.now += PERIOD_S
            self.bridge.on_feedback(self.plant.step(), self.now)
            self.drain()

    def until(self, predicate, max_s: float = 15.0) -> None:
        end = self.now + max_s
        while not predicate() and self.now < end:
            self.feedback()
        assert predicate(), f"condition not reached within {max_s} s of simulated time"

    def kinds(self) -> list[EventKind]:
        return [e.kind for e in self.events]


def started_rig(**kwargs) -> Rig:
    rig = Rig(**kwargs)
    rig.feedback(3)
    return rig


# ---------------------------------------------------------------------------- watchdog


def test_watchdog_stops_within_cmd_timeout_with_injected_time() -> None:
    rig = started_rig()
    t_cmd = rig.now
    assert rig.bridge.set_velocity(0.2, 0.0, t_cmd) is CommandOutcome.ACCEPTED
    assert rig.bridge.next_deadline_s() == pytest.approx(min(t_cmd + 0.5, rig.now + 0.1))
    rig.feedback()
    assert rig.plant.command == BaseControl(200, 0)
    # Feedback keeps coming, but no command: every packet re-sends the set-point until 500 ms.
    while rig.now + PERIOD_S < t_cmd + 0.5 - 1e-9:
        rig.feedback()
        assert rig.plant.command == BaseControl(200, 0)
    # The timer's tick lands exactly on the deadline and writes the stop at once.
    rig.bridge.tick(t_cmd + 0.5)
    rig.drain()
    assert rig.plant.command == BaseControl(0, 0)
    (event,) = [e for e in rig.events if e.kind is EventKind.WATCHDOG_STOP]
    assert event.stamp_s - t_cmd == pytest.approx(0.5)
    assert event.stopped_base
    assert rig.bridge.command_source is CommandSource.IDLE
    rig.feedback(5)
    assert rig.plant.command == BaseControl(0, 0)
    assert rig.plant.v == 0.0


def test_watchdog_without_ticks_stops_at_the_next_feedback() -> None:
    rig = started_rig(config=BridgeConfig(cmd_timeout_ms=200))
    t_cmd = rig.now
    rig.bridge.set_velocity(0.1, 0.3, t_cmd)
    rig.feedback()
    assert rig.plant.command != BaseControl(0, 0)
    rig.until(lambda: rig.plant.command == BaseControl(0, 0), max_s=1.0)
    assert t_cmd + 0.2 - 1e-9 <= rig.now <= t_cmd + 0.2 + PERIOD_S + 1e-9


def test_a_steady_command_stream_keeps_the_base_moving() -> None:
    rig = started_rig()
    for i in range(100):
        if i % 5 == 0:
            rig.bridge.set_velocity(0.3, 0.0, rig.now)
        rig.feedback()
        rig.bridge.tick(rig.now)
        rig.drain()
        assert rig.plant.command.speed_mmps == 300
    assert EventKind.WATCHDOG_STOP not in rig.kinds()
    assert rig.plant.x == pytest.approx(0.3 * 100 * PERIOD_S, abs=0.01)
    assert rig.bridge.odometry.x_m == pytest.approx(rig.plant.x, abs=0.002)


def test_a_zero_command_lapsing_raises_no_event() -> None:
    rig = started_rig()
    rig.bridge.set_velocity(0.0, 0.0, rig.now)
    rig.feedback(40)
    assert EventKind.WATCHDOG_STOP not in rig.kinds()


# ---------------------------------------------------------------------------- safety


@pytest.mark.parametrize(
    ("attr", "mask", "pressed", "released"),
    [
        ("bumper", BumperFlag.CENTRE, EventKind.BUMPER_PRESSED, EventKind.BUMPER_RELEASED),
        ("cliff", CliffFlag.LEFT, EventKind.CLIFF_DETECTED, EventKind.CLIFF_CLEARED),
    ],
)
def test_bumper_or_cliff_stops_and_refuses_forward(attr, mask, pressed, released) -> None:
    rig = started_rig()
    rig.bridge.set_velocity(0.3, 0.0, rig.now)
    rig.feedback(5)
    assert rig.plant.command.speed_mmps == 300
    setattr(rig.plant, attr, int(mask))
    rig.feedback()
    assert rig.plant.command == BaseControl(0, 0)
    (event,) = [e for e in rig.events if e.kind is pressed]
    assert event.mask == mask and event.stopped_base
    assert rig.bridge.forward_blocked
    assert rig.bridge.base_state is not None and rig.bridge.base_state.forward_blocked

    assert rig.bridge.set_velocity(0.3, 0.0, rig.now) is CommandOutcome.FORWARD_REFUSED
    rig.feedback(3)
    assert rig.plant.command == BaseControl(0, 0)
    # An arc forward keeps only its turn.
    assert rig.bridge.set_velocity(0.2, 0.5, rig.now) is CommandOutcome.FORWARD_REFUSED
    rig.feedback()
    assert rig.plant.command == BaseControl(57, 1)
    # Backing away is what the safety controller does; it must be allowed.
    assert rig.bridge.set_velocity(-0.1, 0.0, rig.now) is CommandOutcome.ACCEPTED
    rig.feedback()
    assert rig.plant.command == BaseControl(-100, 0)
    assert rig.bridge.start_action(DiscreteAction.MOVE_FORWARD, rig.now)
    rig.drain()
    assert rig.results[-1].outcome is ActionOutcome.BLOCKED

    setattr(rig.plant, attr, 0)
    rig.feedback()
    assert released in rig.kinds()
    assert rig.bridge.set_velocity(0.3, 0.0, rig.now) is CommandOutcome.ACCEPTED
    rig.feedback()
    assert rig.plant.command.speed_mmps == 300


def test_wheel_drop_refuses_all_motion() -> None:
    rig = started_rig()
    rig.bridge.set_velocity(-0.2, 0.4, rig.now)
    rig.feedback(3)
    rig.plant.wheel_drop = int(WheelDropFlag.LEFT)
    rig.feedback()
    assert rig.plant.command == BaseControl(0, 0)
    assert EventKind.WHEEL_DROPPED in rig.kinds()
    assert rig.bridge.set_velocity(-0.1, 0.5, rig.now) is CommandOutcome.MOTION_REFUSED
    rig.feedback(3)
    assert rig.plant.command == BaseControl(0, 0)
    rig.bridge.start_action(DiscreteAction.TURN_LEFT, rig.now)
    rig.drain()
    assert rig.results[-1].outcome is ActionOutcome.BLOCKED
    rig.plant.wheel_drop = 0
    rig.feedback()
    assert EventKind.WHEEL_RAISED in rig.kinds()
    assert rig.bridge.set_velocity(0.0, 0.5, rig.now) is CommandOutcome.ACCEPTED


def test_a_bumper_already_pressed_at_start_blocks_forward() -> None:
    rig = Rig()
    rig.plant.bumper = int(BumperFlag.LEFT)
    rig.feedback()
    assert EventKind.BUMPER_PRESSED in rig.kinds()
    assert rig.bridge.set_velocity(0.1, 0.0, rig.now) is CommandOutcome.FORWARD_REFUSED


# ---------------------------------------------------------------------------- discrete actions


def run_action(rig: Rig, action: DiscreteAction) -> ActionResult:
    before = len(rig.results)
    action_id = rig.bridge.start_action(action, rig.now)
    rig.drain()
    rig.until(lambda: len(rig.results) > before)
    result = rig.results[-1]
    assert result.action_id == action_id
    return result


@pytest.mark.parametrize("heading_source", list(HeadingSource))
def test_discrete_forward_and_turns_finish_within_tolerance(heading_source) -> None:
    # Start near +170 deg so a left turn crosses the +-180 wrap in the gyro angle.
    rig = started_rig(
        config=BridgeConfig(heading_source=heading_source),
        plant=Plant(heading_rad=math.radians(170.0)),
    )
    x0, y0, yaw0 = rig.plant.x, rig.plant.y, rig.plant.yaw
    result = run_action(rig, DiscreteAction.MOVE_FORWARD)
    assert result.outcome is ActionOutcome.SUCCEEDED
    travelled = math.hypot(rig.plant.x - x0, rig.plant.y - y0)
    assert travelled == pytest.approx(0.25, abs=0.005)
    assert result.distance_m == pytest.approx(0.25, abs=0.005)
    assert rig.plant.command == BaseControl(0, 0)
    peak = max(c.speed_mmps for c in rig.plant.commands)
    assert 290 <= peak <= 300

    for action, sign in ((DiscreteAction.TURN_LEFT, 1.0), (DiscreteAction.TURN_RIGHT, -1.0)):
        yaw0 = rig.plant.yaw
        result = run_action(rig, action)
        assert result.outcome is ActionOutcome.SUCCEEDED
        turned = wrap_angle(rig.plant.yaw - yaw0)
        assert math.degrees(turned) == pytest.approx(sign * 30.0, abs=1.0)
        assert math.degrees(result.rotation_rad) == pytest.approx(sign * 30.0, abs=1.0)
        assert rig.plant.command == BaseControl(0, 0)
    rig.feedback(5)
    assert rig.plant.v == 0.0 and rig.plant.w == 0.0


def test_discrete_actions_with_motor_lag_end_without_oscillating() -> None:
    rig = started_rig(plant=Plant(tau_s=0.1))
    result = run_action(rig, DiscreteAction.MOVE_FORWARD)
    rig.feedback(25)  # let the lagging wheels coast to rest
    assert result.outcome is ActionOutcome.SUCCEEDED
    assert math.hypot(rig.plant.x, rig.plant.y) == pytest.approx(0.25, abs=0.02)
    yaw0 = rig.plant.yaw
    result = run_action(rig, DiscreteAction.TURN_RIGHT)
    rig.feedback(25)
    assert result.outcome is ActionOutcome.SUCCEEDED
    assert math.degrees(wrap_angle(rig.plant.yaw - yaw0)) == pytest.approx(-30.0, abs=3.0)
    # Never commanded the wrong way round (no oscillation about the target).
    assert all(c.speed_mmps <= 0 or c.radius_mm != 1 for c in rig.plant.commands)


def test_stop_action_is_immediate_and_preempts() -> None:
    rig = started_rig()
    first = rig.bridge.start_action(DiscreteAction.MOVE_FORWARD, rig.now)
    rig.feedback(10)
    assert rig.plant.command.speed_mmps > 0
    stop = rig.bridge.start_action(DiscreteAction.STOP, rig.now)
    rig.drain()
    assert rig.plant.command == BaseControl(0, 0)
    assert [(r.action_id, r.outcome) for r in rig.results] == [
        (first, ActionOutcome.PREEMPTED),
        (stop, ActionOutcome.SUCCEEDED),
    ]
    assert 0.0 < rig.results[0].distance_m < 0.25


def test_velocity_command_preempts_an_action() -> None:
    rig = started_rig()
    rig.bridge.start_action(DiscreteAction.TURN_LEFT, rig.now)
    rig.feedback(5)
    rig.bridge.set_velocity(0.0, 0.0, rig.now)
    rig.drain()
    assert rig.results[-1].outcome is ActionOutcome.PREEMPTED
    assert rig.bridge.command_source is CommandSource.VELOCITY


def test_bumper_during_a_move_blocks_it() -> None:
    rig = started_rig()
    rig.bridge.start_action(DiscreteAction.MOVE_FORWARD, rig.now)
    rig.feedback(10)
    rig.plant.bumper = int(BumperFlag.RIGHT)
    rig.feedback()
    assert rig.results[-1].outcome is ActionOutcome.BLOCKED
    assert rig.plant.command == BaseControl(0, 0)


def test_action_times_out_when_the_base_does_not_move() -> None:
    rig = started_rig(plant=Plant(frozen=True))
    rig.bridge.start_action(DiscreteAction.TURN_LEFT, rig.now)
    rig.until(lambda: bool(rig.results), max_s=11.0)
    assert rig.results[-1].outcome is ActionOutcome.TIMED_OUT
    assert rig.results[-1].duration_s == pytest.approx(10.0, abs=PERIOD_S + 1e-6)
    assert rig.plant.command == BaseControl(0, 0)


def test_unknown_action_is_refused_and_stops() -> None:
    rig = started_rig()
    rig.bridge.set_velocity(0.2, 0.0, rig.now)
    rig.feedback()
    with pytest.raises(ValueError, match="unknown discrete action 7"):
        rig.bridge.start_action(7, rig.now)
    rig.drain()
    assert rig.plant.command == BaseControl(0, 0)


# ---------------------------------------------------------------------------- link loss


def test_feedback_silence_stops_and_a_recovered_link_stays_stopped() -> None:
    rig = started_rig()
    rig.bridge.set_velocity(0.2, 0.0, rig.now)
    rig.feedback()
    silent_from = rig.now
    rig.bridge.tick(silent_from + 0.099)
    rig.drain()
    assert EventKind.FEEDBACK_LOST not in rig.kinds()
    rig.bridge.tick(silent_from + 0.1)
    rig.drain()
    assert EventKind.FEEDBACK_LOST in rig.kinds()
    assert rig.plant.command == BaseControl(0, 0)
    rig.now = silent_from + 0.2
    rig.feedback(3)
    assert EventKind.FEEDBACK_RESTORED in rig.kinds()
    assert rig.plant.command == BaseControl(0, 0)


def test_link_down_aborts_an_action() -> None:
    rig = started_rig()
    rig.bridge.start_action(DiscreteAction.MOVE_FORWARD, rig.now)
    rig.feedback(5)
    rig.bridge.on_link_down(rig.now, "unplugged")
    rig.drain()
    assert rig.results[-1].outcome is ActionOutcome.LINK_LOST
    assert rig.events[-1].kind is EventKind.LINK_DOWN and rig.events[-1].stopped_base
    rig.feedback()
    assert rig.plant.command == BaseControl(0, 0)


# ---------------------------------------------------------------------------- garbage in


@pytest.mark.parametrize(
    ("linear", "angular"),
    [(math.nan, 0.0), (0.1, math.inf), (-math.inf, 0.0), ("fast", 0.0), (None, 1.0), (True, 0)],
)
def test_non_finite_or_non_numeric_commands_stop_the_base(linear, angular) -> None:
    rig = started_rig()
    rig.bridge.set_velocity(0.2, 0.0, rig.now)
    rig.feedback()
    assert rig.bridge.set_velocity(linear, angular, rig.now) is CommandOutcome.REJECTED_INVALID
    rig.drain()
    assert rig.plant.command == BaseControl(0, 0)
    rig.feedback(3)
    assert rig.plant.command == BaseControl(0, 0)


def test_commands_are_clamped_to_the_limits() -> None:
    rig = started_rig()
    assert rig.bridge.set_velocity(5.0, 0.0, rig.now) is CommandOutcome.CLAMPED
    rig.feedback()
    assert rig.plant.command == BaseControl(700, 0)


def test_noise_on_the_feedback_line_never_moves_the_base() -> None:
    rng = random.Random(3)
    bridge = KobukiBridge()
    parser = PacketParser(PacketDirection.FEEDBACK)
    now = 0.0
    sent = []
    noise = rng.randbytes(200_000) + b"".join(
        b"\xaa\x55" + bytes([rng.randrange(256)]) + rng.randbytes(rng.randrange(20))
        for _ in range(20_000)
    )
    for i in range(0, len(noise), 512):
        now += 0.005
        for packet in parser.feed(noise[i : i + 512]):
            bridge.on_packet(packet, now)
        bridge.tick(now)
        sent += bridge.take_output().writes
    commands = [
        sp
        for p in PacketParser(PacketDirection.COMMAND).feed(b"".join(sent))
        for sp in p.sub_payloads
    ]
    assert all(c == BaseControl(0, 0) for c in commands if isinstance(c, BaseControl))


@settings(max_examples=100, deadline=None)
@given(
    st.lists(
        st.builds(
            CoreSensors,
            st.integers(0, 0xFFFF),
            st.integers(0, 255),
            st.integers(0, 255),
            st.integers(0, 255),
            st.integers(0, 0xFFFF),
            st.integers(0, 0xFFFF),
            st.integers(-128, 127),
            st.integers(-128, 127),
            st.integers(0, 255),
            st.integers(0, 255),
            st.integers(0, 255),
            st.integers(0, 255),
        ),
        min_size=1,
        max_size=30,
    )
)
def test_arbitrary_feedback_alone_never_commands_motion(cores) -> None:
    bridge = KobukiBridge()
    for i, core in enumerate(cores):
        bridge.on_feedback(FeedbackFrame(core=core, inertia=Inertia(i * 7, -i)), i * 0.02)
        bridge.tick(i * 0.02 + 0.01)
        assert bridge.last_base_control == BaseControl(0, 0)
        assert math.isfinite(bridge.odometry.x_m) and math.isfinite(bridge.odometry.yaw_rad)


# ---------------------------------------------------------------------------- extras


def test_acceleration_limiter_ramps_but_stops_are_immediate() -> None:
    rig = started_rig(config=BridgeConfig(acceleration=AccelerationLimits()))
    t_cmd = rig.now
    rig.bridge.set_velocity(0.3, 0.0, t_cmd)
    rig.feedback(10)
    speeds = [c.speed_mmps for c in rig.plant.commands[-10:]]
    assert speeds == sorted(speeds) and speeds[-1] < 300
    for _ in range(6):
        rig.bridge.set_velocity(0.3, 0.0, rig.now)
        rig.feedback(5)
    assert rig.plant.command.speed_mmps == 300
    rig.bridge.tick(rig.now + 0.5)
    rig.drain()
    assert rig.plant.command == BaseControl(0, 0)


def test_leds_keep_the_other_gp_output_bits() -> None:
    bridge = KobukiBridge()
    bridge.set_led(Led.LED1, LedColour.ORANGE)
    bridge.set_led(Led.LED2, LedColour.GREEN)
    bridge.set_led(Led.LED1, LedColour.OFF)
    writes = bridge.take_output().writes
    sent = [p.sub_payloads[0] for p in PacketParser(PacketDirection.COMMAND).feed(b"".join(writes))]
    assert sent[-1] == GeneralPurposeOutput(0x00F0 | GpOutputBit.LED2_GREEN)
    with pytest.raises(ValueError, match="set_velocity"):
        bridge.write_command(BaseControl(100, 0))


def test_base_state_reports_battery_and_setpoint() -> None:
    rig = started_rig()
    rig.plant.battery_dv = 150
    rig.bridge.set_velocity(0.1, 0.0, rig.now)
    rig.feedback()
    state = rig.bridge.base_state
    assert state is not None
    assert state.battery_v == pytest.approx(15.0)
    assert state.battery_percent == pytest.approx(5 + 95 * 1.8 / 3.3)
    assert state.linear_setpoint_mps == pytest.approx(0.1)
    assert state.base_control == BaseControl(100, 0)
    assert state.feedback_alive
