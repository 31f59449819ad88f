"""The Kobuki bridge core: a pure state machine between a command API and the serial protocol.

Consumes, each call stamped with an injected ``now_s`` (monotonic seconds; no threads, no I/O):
decoded feedback (:class:`~lrognav.kobuki.protocol.FeedbackFrame` or a parsed ``Packet``),
velocity commands (``linear_mps``, ``angular_radps``), discrete actions (:class:`lrognav.messages.DiscreteAction`),
link up/down notices and periodic :meth:`KobukiBridge.tick` calls.
Produces, collected by :meth:`KobukiBridge.take_output`: command packet bytes to write, odometry
samples, the latest :class:`KobukiState`, :class:`BridgeEvent` s and :class:`ActionResult` s.

Behaviour (the reference specs/kobuki_ros.md A.5, A.7-A.10, B, D):
- Like the official driver, a Base Control packet goes out after every core feedback packet
  (50 Hz), so the firmware, which has no documented command timeout of its own, always holds a
  fresh command; nothing but stops is sent while no feedback arrives.
- Watchdog: a velocity set-point older than ``cmd_timeout_ms`` becomes zero, and the stop is
  written at once from :meth:`tick` rather than at the next feedback packet.
- Feedback silence for ``feedback_timeout_ms`` (the driver's 100 ms ``is_alive``) zeroes the
  set-point and aborts a running action, so a recovered link never resumes stale motion.
- A rising bumper, cliff or wheel-drop bit stops the base and emits an event. While a bumper or
  cliff bit is set, positive linear speed is refused (backing away and turning stay allowed);
  while a wheel is dropped every motion is refused, because the robot is lifted or stuck.
- Discrete actions (ROS4VSN's discrete_move, closed loop on this odometry at 50 Hz): STOP,
  MOVE_FORWARD 0.25 m with a ramped speed profile, TURN_LEFT/TURN_RIGHT 30 deg with a
  proportional slow-down; each ends with an :class:`ActionResult`.
- Anything that is not a finite number stops the base; feedback never creates motion.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum, IntEnum

from lrognav.geometry import wrap_angle
from lrognav.kobuki.battery import BatteryLevel, BatteryMonitor, BatteryThresholds
from lrognav.kobuki.kinematics import (
    AccelerationLimiter,
    AccelerationLimits,
    VelocityLimits,
    velocity_to_base_control,
)
from lrognav.kobuki.odometry import (
    HeadingSource,
    OdometryConfig,
    OdometryIntegrator,
    OdometryState,
)
from lrognav.kobuki.protocol import (
    GP_OUTPUT_DEFAULT,
    BaseControl,
    ChargerState,
    CliffAdc,
    CoreSensors,
    Current,
    DockInfrared,
    FeedbackFrame,
    GeneralPurposeInput,
    GeneralPurposeOutput,
    GpOutputBit,
    Packet,
    PowerSource,
    Sound,
    SoundSequence,
    SoundSequenceId,
    SubPayload,
    encode_command,
)
from lrognav.messages import BaseEventKind, DiscreteAction

_TIME_EPS_S = 1e-9


class CommandOutcome(Enum):
    ACCEPTED = "accepted"
    CLAMPED = "clamped"  # applied after cutting to the velocity limits
    FORWARD_REFUSED = "forward_refused"  # bumper/cliff: applied with linear speed cut to 0
    MOTION_REFUSED = "motion_refused"  # wheel drop: nothing applied, base held still
    REJECTED_INVALID = "rejected_invalid"  # not finite numbers: base stopped


class ActionOutcome(Enum):
    SUCCEEDED = "succeeded"
    PREEMPTED = "preempted"  # a newer action or velocity command took over
    BLOCKED = "blocked"  # refused at start or stopped by a bumper, cliff or wheel drop
    TIMED_OUT = "timed_out"
    LINK_LOST = "link_lost"  # feedback stopped, so odometry could not close the loop


class CommandSource(Enum):
    IDLE = "idle"
    VELOCITY = "velocity"
    ACTION = "action"


# The bus contract's enum itself: the events the bridge emits are the ones the stack publishes.
EventKind = BaseEventKind


SAFETY_EVENTS = frozenset(
    {EventKind.BUMPER_PRESSED, EventKind.CLIFF_DETECTED, EventKind.WHEEL_DROPPED}
)


class Led(IntEnum):
    LED1 = 1
    LED2 = 2


class LedColour(Enum):
    OFF = "off"
    RED = "red"
    GREEN = "green"
    ORANGE = "orange"


_LED_BITS = {
    Led.LED1: (GpOutputBit.LED1_RED, GpOutputBit.LED1_GREEN),
    Led.LED2: (GpOutputBit.LED2_RED, GpOutputBit.LED2_GREEN),
}


@dataclass(frozen=True, slots=True)
class DiscreteMoveConfig:
    """ROS4VSN discrete_move, with a proportional slow-down on turns.

    ROS4VSN stops a turn as soon as it is within 0.08 rad (4.6 deg) of the target at a constant
    0.7 rad/s, and a move within 5 mm. Slowing down over the last ``turn_slowdown_rad`` (and
    the last 30 % of a move) makes much tighter tolerances reachable: at the minimum speeds one
    20 ms step is 3 mrad or 2 mm. A move or turn that overshoots its target (motor lag on a
    real base) ends there instead of reversing, so it can never oscillate.
    """

    forward_distance_m: float = 0.25
    forward_max_mps: float = 0.3
    forward_min_mps: float = 0.1  # ROS4VSN starts at max / 3 and ramps from there
    forward_ramp_fraction: float = 0.3  # ramp up over the first and down over the last 30 %
    forward_tolerance_m: float = 0.002
    turn_angle_rad: float = math.radians(30.0)
    turn_max_radps: float = 0.7
    turn_min_radps: float = 0.15
    turn_slowdown_rad: float = 0.25
    turn_tolerance_rad: float = 0.005
    action_timeout_s: float = 10.0


@dataclass(frozen=True, slots=True)
class BridgeConfig:
    cmd_timeout_ms: float = 500.0
    feedback_timeout_ms: float = 100.0
    limits: VelocityLimits = VelocityLimits()
    # None = off, as in the ROS 2 node; stops (watchdog, safety, link) always bypass it.
    acceleration: AccelerationLimits | None = None
    heading_source: HeadingSource = HeadingSource.GYRO
    battery: BatteryThresholds = BatteryThresholds()
    discrete: DiscreteMoveConfig = DiscreteMoveConfig()
    gp_output_bits: int = GP_OUTPUT_DEFAULT

    def __post_init__(self) -> None:
        if not (self.cmd_timeout_ms > 0 and self.feedback_timeout_ms > 0):
            raise ValueError(
                f"cmd_timeout_ms and feedback_timeout_ms must be > 0, got {self.cmd_timeout_ms} "
                f"and {self.feedback_timeout_ms}"
            )


@dataclass(frozen=True, slots=True)
class BridgeEvent:
    kind: EventKind
    stamp_s: float
    mask: int = 0  # the sensor bits that changed (BumperFlag, CliffFlag, ...), where relevant
    stopped_base: bool = False  # the event made the bridge stop a moving base
    detail: str = ""


@dataclass(frozen=True, slots=True)
class ActionResult:
    action_id: int
    action: DiscreteAction
    outcome: ActionOutcome
    distance_m: float  # straight-line distance from the start pose
    rotation_rad: float  # yaw change from the start pose, wrapped
    duration_s: float


@dataclass(frozen=True, slots=True)
class OdometrySample:
    stamp_s: float
    odometry: OdometryState


@dataclass(frozen=True, slots=True)
class KobukiState:
    stamp_s: float
    bumper: int  # BumperFlag bits
    cliff: int  # CliffFlag bits
    wheel_drop: int  # WheelDropFlag bits
    buttons: int  # ButtonFlag bits
    over_current: int  # OverCurrentFlag bits
    charger_state: ChargerState | None
    power_source: PowerSource
    battery_v: float
    battery_percent: float
    battery_level: BatteryLevel
    forward_blocked: bool
    motion_blocked: bool
    command_source: CommandSource
    linear_setpoint_mps: float  # what the last Base Control packet asked for
    angular_setpoint_radps: float
    base_control: BaseControl
    feedback_alive: bool
    firmware_timestamp_ms: int
    cliff_adc: CliffAdc | None = None
    current: Current | None = None
    dock_ir: DockInfrared | None = None
    gp_input: GeneralPurposeInput | None = None


@dataclass(slots=True)
class BridgeOutput:
    writes: list[bytes] = field(default_factory=list)
    odometry: list[OdometrySample] = field(default_factory=list)
    base_state: KobukiState | None = None  # the latest, if any core packet arrived since
    events: list[BridgeEvent] = field(default_factory=list)
    action_results: list[ActionResult] = field(default_factory=list)

    def __bool__(self) -> bool:
        return bool(
            self.writes or self.odometry or self.base_state or self.events or self.action_results
        )


@dataclass(slots=True)
class _ActiveAction:
    action_id: int
    action: DiscreteAction
    started_s: float
    deadline_s: float
    start: OdometryState | None = None  # set from the first odometry after the start
    target_yaw_rad: float = 0.0


_STOP = BaseControl(0, 0)


class KobukiBridge:
    """Not thread-safe: one owner calls it (see :mod:`lrognav.kobuki.driver` for the threads)."""

    def __init__(self, config: BridgeConfig | None = None) -> None:
        self.config = config or BridgeConfig()
        cfg = self.config
        self._odometry = OdometryIntegrator(OdometryConfig(heading_source=cfg.heading_source))
        self._battery = BatteryMonitor(cfg.battery)
        self._limiter = AccelerationLimiter(cfg.acceleration) if cfg.acceleration else None
        self._gp_out = cfg.gp_output_bits
        self._out = BridgeOutput()
        self._source = CommandSource.IDLE
        self._cmd_linear = 0.0
        self._cmd_angular = 0.0
        self._last_cmd_s = -math.inf
        self._action: _ActiveAction | None = None
        self._next_action_id = 1
        self._bumper = self._cliff = self._wheel_drop = 0
        self._buttons = self._over_current = 0
        self._charger: int | None = None
        self._battery_level: BatteryLevel | None = None
        self._last_feedback_s: float | None = None
        self._feedback_alive = False
        self._last_send_s: float | None = None
        self._sent_linear = 0.0
        self._sent_angular = 0.0
        self._sent = _STOP
        self._base_state: KobukiState | None = None

    # ---------------------------------------------------------------- read-only state

    @property
    def odometry(self) -> OdometryState:
        return self._odometry.state

    @property
    def base_state(self) -> KobukiState | None:
        return self._base_state

    @property
    def command_source(self) -> CommandSource:
        return self._source

    @property
    def forward_blocked(self) -> bool:
        return bool(self._bumper or self._cliff or self._wheel_drop)

    @property
    def motion_blocked(self) -> bool:
        return bool(self._wheel_drop)

    @property
    def feedback_alive(self) -> bool:
        return self._feedback_alive

    @property
    def last_base_control(self) -> BaseControl:
        return self._sent

    # ---------------------------------------------------------------- inputs

    def set_velocity(self, linear_mps: float, angular_radps: float, now_s: float) -> CommandOutcome:
        """Stream a body-velocity set-point; it lapses after ``cmd_timeout_ms``.

        It goes out with the next feedback packet; while no feedback arrives it is only stored.
        """
        try:
            # bool is an int to Python, but True as a speed is a bug upstream, not 1 m/s.
            if isinstance(linear_mps, bool) or isinstance(angular_radps, bool):
                raise TypeError("bool is not a speed")
            lin, ang = float(linear_mps), float(angular_radps)
        except (TypeError, ValueError):
            lin = ang = math.nan
        self._preempt_action(now_s)
        if not (math.isfinite(lin) and math.isfinite(ang)):
            self._halt(now_s)
            return CommandOutcome.REJECTED_INVALID
        lin, ang, clamped = self.config.limits.clamp(lin, ang)
        outcome = CommandOutcome.CLAMPED if clamped else CommandOutcome.ACCEPTED
        if self.motion_blocked:
            lin = ang = 0.0
            outcome = CommandOutcome.MOTION_REFUSED
        elif self.forward_blocked and lin > 0.0:
            lin = 0.0
            outcome = CommandOutcome.FORWARD_REFUSED
        self._source = CommandSource.VELOCITY
        self._cmd_linear, self._cmd_angular = lin, ang
        self._last_cmd_s = now_s
        return outcome

    def start_action(self, action: DiscreteAction | int, now_s: float) -> int:
        """Start a discrete action; returns its id. Its :class:`ActionResult` comes in an output.

        A newer action or velocity command preempts a running one.
        """
        action_id = self._next_action_id
        self._next_action_id += 1
        try:
            action = DiscreteAction(action)
        except ValueError:
            self._preempt_action(now_s)
            self._halt(now_s)
            raise ValueError(
                f"unknown discrete action {action!r}; expected one of "
                f"{[f'{a.value}={a.name}' for a in DiscreteAction]}"
            ) from None
        self._preempt_action(now_s)
        if action is DiscreteAction.STOP:
            self._halt(now_s)
            self._result(action_id, action, ActionOutcome.SUCCEEDED, now_s, now_s)
            return action_id
        if self.motion_blocked or (action is DiscreteAction.MOVE_FORWARD and self.forward_blocked):
            self._halt(now_s)
            self._result(action_id, action, ActionOutcome.BLOCKED, now_s, now_s)
            return action_id
        self._action = _ActiveAction(
            action_id, action, now_s, now_s + self.config.discrete.action_timeout_s
        )
        self._source = CommandSource.ACTION
        return action_id

    def cancel_action(self, now_s: float) -> None:
        """Stop a running action (result PREEMPTED) and hold the base still."""
        self._preempt_action(now_s)
        self._halt(now_s)

    def stop(self, now_s: float) -> None:
        """Zero the set-point and write a stop packet now."""
        self._preempt_action(now_s)
        self._halt(now_s)

    def reset_odometry(self) -> None:
        self._odometry.reset()

    def on_packet(self, packet: Packet, now_s: float) -> None:
        self.on_feedback(FeedbackFrame.from_packet(packet), now_s)

    def on_feedback(self, frame: FeedbackFrame, now_s: float) -> None:
        """One valid feedback packet: odometry, events, safety, actions, then Base Control."""
        self._last_feedback_s = now_s
        if not self._feedback_alive:
            self._feedback_alive = True
            self._event(EventKind.FEEDBACK_RESTORED, now_s)
        core = frame.core
        if core is None:
            # Version or gain replies come in packets of their own; the 50 Hz core stream
            # carries the control loop.
            return
        odom = self._odometry.update(core, frame.inertia)
        self._out.odometry.append(OdometrySample(now_s, odom))
        self._sensor_edges(core, now_s)
        # The Base Control sent below carries any stop decided here.
        self._check_timeouts(now_s, send_stops=False)
        self._step_action(odom, now_s)
        self._send_base(now_s)
        self._update_base_state(core, frame, now_s)

    def tick(self, now_s: float) -> None:
        """Check the watchdog, feedback liveness and action timeouts; call at least every 10 ms
        or at :meth:`next_deadline_s`."""
        self._check_timeouts(now_s, send_stops=True)

    def next_deadline_s(self) -> float | None:
        """The earliest time :meth:`tick` has something to do, or None."""
        deadlines = []
        if self._source is CommandSource.VELOCITY:
            deadlines.append(self._last_cmd_s + self.config.cmd_timeout_ms / 1000.0)
        if self._feedback_alive and self._last_feedback_s is not None:
            deadlines.append(self._last_feedback_s + self.config.feedback_timeout_ms / 1000.0)
        if self._action is not None:
            deadlines.append(self._action.deadline_s)
        return min(deadlines) if deadlines else None

    def on_link_up(self, now_s: float, detail: str = "") -> None:
        self._event(EventKind.LINK_UP, now_s, detail=detail)

    def on_link_down(self, now_s: float, detail: str = "") -> None:
        moving = self._moving()
        self._abort_action(ActionOutcome.LINK_LOST, now_s)
        self._zero_setpoint()
        self._feedback_alive = False
        self._event(EventKind.LINK_DOWN, now_s, stopped_base=moving, detail=detail)

    def set_gp_output(self, bits: int) -> None:
        """Digital outputs, power rails and LEDs as one word (GpOutputBit)."""
        if not 0 <= bits <= 0xFFFF:
            raise ValueError(f"gp output bits must be 0..0xFFFF, got {bits:#x}")
        self._gp_out = bits
        self._write(GeneralPurposeOutput(bits))

    def set_led(self, led: Led, colour: LedColour) -> None:
        red, green = _LED_BITS[Led(led)]
        bits = self._gp_out & ~(red | green)
        if colour in (LedColour.RED, LedColour.ORANGE):
            bits |= red
        if colour in (LedColour.GREEN, LedColour.ORANGE):
            bits |= green
        self.set_gp_output(bits)

    @property
    def gp_output_bits(self) -> int:
        return self._gp_out

    def play_sound_sequence(self, sequence: SoundSequenceId) -> None:
        self._write(SoundSequence(SoundSequenceId(sequence)))

    def play_tone(self, frequency_hz: float, duration_ms: int) -> None:
        self._write(Sound.from_frequency(frequency_hz, duration_ms))

    def write_command(self, command: SubPayload) -> None:
        """Queue any other command sub-payload (controller gains, extra requests, ...).

        Base Control is refused here: motion goes through the set-point so the watchdog and the
        safety rules always apply.
        """
        if isinstance(command, BaseControl):
            raise ValueError("BaseControl must go through set_velocity or start_action")
        self._write(command)

    def take_output(self) -> BridgeOutput:
        out, self._out = self._out, BridgeOutput()
        return out

    # ---------------------------------------------------------------- internals

    def _write(self, command: SubPayload) -> None:
        self._out.writes.append(encode_command(command))

    def _event(
        self,
        kind: EventKind,
        now_s: float,
        mask: int = 0,
        stopped_base: bool = False,
        detail: str = "",
    ) -> None:
        self._out.events.append(BridgeEvent(kind, now_s, mask, stopped_base, detail))

    def _moving(self) -> bool:
        return self._sent != _STOP or self._setpoint() != (0.0, 0.0)

    def _zero_setpoint(self) -> None:
        self._source = CommandSource.IDLE
        self._cmd_linear = self._cmd_angular = 0.0

    def _halt(self, now_s: float) -> None:
        """Zero the set-point and write the stop now, bypassing the acceleration limiter."""
        self._zero_setpoint()
        self._send_stop(now_s)

    def _send_stop(self, now_s: float) -> None:
        if self._limiter is not None:
            self._limiter.reset()
        self._sent_linear = self._sent_angular = 0.0
        self._sent = _STOP
        self._last_send_s = now_s
        self._write(_STOP)

    def _result(
        self,
        action_id: int,
        action: DiscreteAction,
        outcome: ActionOutcome,
        started_s: float,
        now_s: float,
        start: OdometryState | None = None,
    ) -> None:
        distance = rotation = 0.0
        if start is not None:
            odom = self._odometry.state
            distance = math.hypot(odom.x_m - start.x_m, odom.y_m - start.y_m)
            rotation = wrap_angle(odom.yaw_rad - start.yaw_rad)
        self._out.action_results.append(
            ActionResult(action_id, action, outcome, distance, rotation, now_s - started_s)
        )

    def _abort_action(self, outcome: ActionOutcome, now_s: float) -> None:
        act = self._action
        if act is None:
            return
        self._action = None
        if self._source is CommandSource.ACTION:
            self._source = CommandSource.IDLE
        self._result(act.action_id, act.action, outcome, act.started_s, now_s, act.start)

    def _preempt_action(self, now_s: float) -> None:
        self._abort_action(ActionOutcome.PREEMPTED, now_s)

    def _sensor_edges(self, core: CoreSensors, now_s: float) -> None:
        moving = self._moving()
        hazard = False
        for attr, value, on_kind, off_kind in (
            ("_bumper", core.bumper, EventKind.BUMPER_PRESSED, EventKind.BUMPER_RELEASED),
            ("_cliff", core.cliff, EventKind.CLIFF_DETECTED, EventKind.CLIFF_CLEARED),
            ("_wheel_drop", core.wheel_drop, EventKind.WHEEL_DROPPED, EventKind.WHEEL_RAISED),
        ):
            prev = getattr(self, attr)
            setattr(self, attr, value)
            rising, falling = value & ~prev, prev & ~value
            if rising:
                hazard = True
                self._event(on_kind, now_s, rising, stopped_base=moving)
            if falling:
                self._event(off_kind, now_s, falling)
        if hazard:
            self._abort_action(ActionOutcome.BLOCKED, now_s)
            self._zero_setpoint()
            # The Base Control sent at the end of this feedback step carries the stop.

        rising, falling = core.buttons & ~self._buttons, self._buttons & ~core.buttons
        if rising:
            self._event(EventKind.BUTTON_PRESSED, now_s, rising)
        if falling:
            self._event(EventKind.BUTTON_RELEASED, now_s, falling)
        self._buttons = core.buttons
        rising = core.over_current & ~self._over_current
        if rising:
            self._event(EventKind.OVER_CURRENT, now_s, rising)
        self._over_current = core.over_current
        if self._charger is not None and core.charger != self._charger:
            self._event(EventKind.CHARGER_CHANGED, now_s, core.charger)
        self._charger = core.charger

    def _check_timeouts(self, now_s: float, send_stops: bool) -> None:
        cfg = self.config
        if (
            self._feedback_alive
            and self._last_feedback_s is not None
            and now_s - self._last_feedback_s >= cfg.feedback_timeout_ms / 1000.0 - _TIME_EPS_S
        ):
            moving = self._moving()
            self._feedback_alive = False
            self._abort_action(ActionOutcome.LINK_LOST, now_s)
            self._zero_setpoint()
            self._event(EventKind.FEEDBACK_LOST, now_s, stopped_base=moving)
            if moving and send_stops:
                self._send_stop(now_s)
        if (
            self._source is CommandSource.VELOCITY
            and now_s - self._last_cmd_s >= cfg.cmd_timeout_ms / 1000.0 - _TIME_EPS_S
        ):
            moving = self._moving()
            self._zero_setpoint()
            if moving:
                self._event(EventKind.WATCHDOG_STOP, now_s, stopped_base=True)
                if send_stops:
                    self._send_stop(now_s)
        act = self._action
        if act is not None and now_s >= act.deadline_s:
            self._abort_action(ActionOutcome.TIMED_OUT, now_s)
            self._zero_setpoint()
            if send_stops:
                self._send_stop(now_s)

    def _action_command(self, act: _ActiveAction, odom: OdometryState) -> tuple[float, float, bool]:
        """(linear, angular, finished) for the action at this odometry."""
        d = self.config.discrete
        start = act.start
        if start is None:
            act.start = start = odom
            sign = 1.0 if act.action is DiscreteAction.TURN_LEFT else -1.0
            act.target_yaw_rad = wrap_angle(start.yaw_rad + sign * d.turn_angle_rad)
        if act.action is DiscreteAction.MOVE_FORWARD:
            travelled = math.hypot(odom.x_m - start.x_m, odom.y_m - start.y_m)
            remaining = d.forward_distance_m - travelled
            if remaining <= d.forward_tolerance_m:
                return 0.0, 0.0, True
            ramp = max(d.forward_ramp_fraction * d.forward_distance_m, 1e-6)
            span = d.forward_max_mps - d.forward_min_mps
            up = d.forward_min_mps + span * travelled / ramp
            down = d.forward_min_mps + span * remaining / ramp
            speed = min(max(min(up, down), d.forward_min_mps), d.forward_max_mps)
            return speed, 0.0, False
        error = wrap_angle(act.target_yaw_rad - odom.yaw_rad)
        direction = 1.0 if act.action is DiscreteAction.TURN_LEFT else -1.0
        if abs(error) <= d.turn_tolerance_rad or error * direction < 0.0:
            return 0.0, 0.0, True
        rate = d.turn_max_radps * abs(error) / max(d.turn_slowdown_rad, 1e-6)
        rate = min(max(rate, d.turn_min_radps), d.turn_max_radps)
        return 0.0, math.copysign(rate, error), False

    def _step_action(self, odom: OdometryState, now_s: float) -> None:
        act = self._action
        if act is None:
            return
        lin, ang, done = self._action_command(act, odom)
        if done:
            self._action = None
            self._source = CommandSource.IDLE
            self._cmd_linear = self._cmd_angular = 0.0
            self._result(
                act.action_id, act.action, ActionOutcome.SUCCEEDED, act.started_s, now_s, act.start
            )
            return
        self._cmd_linear, self._cmd_angular = lin, ang

    def _setpoint(self) -> tuple[float, float]:
        if self._source is CommandSource.IDLE:
            return 0.0, 0.0
        lin, ang = self._cmd_linear, self._cmd_angular
        if self.motion_blocked:
            return 0.0, 0.0
        if self.forward_blocked and lin > 0.0:
            lin = 0.0
        return lin, ang

    def _send_base(self, now_s: float) -> None:
        lin, ang = self._setpoint()
        if self._limiter is not None:
            if (lin, ang) == (0.0, 0.0) and self._source is CommandSource.IDLE:
                # Idle means a stop was decided (watchdog, safety, link, action end): no ramp.
                self._limiter.reset()
            else:
                dt = 0.0 if self._last_send_s is None else now_s - self._last_send_s
                lin, ang = self._limiter.limit(lin, ang, dt)
        self._sent_linear, self._sent_angular = lin, ang
        self._sent = velocity_to_base_control(lin, ang)
        self._last_send_s = now_s
        self._write(self._sent)

    def _update_base_state(self, core: CoreSensors, frame: FeedbackFrame, now_s: float) -> None:
        charger_state = core.charger_state
        battery = self._battery.update(core.battery_v, charger_state)
        if battery.level is not self._battery_level:
            if self._battery_level is not None:
                self._event(EventKind.BATTERY_LEVEL_CHANGED, now_s, detail=battery.level.value)
            self._battery_level = battery.level
        self._base_state = KobukiState(
            stamp_s=now_s,
            bumper=core.bumper,
            cliff=core.cliff,
            wheel_drop=core.wheel_drop,
            buttons=core.buttons,
            over_current=core.over_current,
            charger_state=charger_state,
            power_source=core.power_source,
            battery_v=battery.voltage_v,
            battery_percent=battery.percent,
            battery_level=battery.level,
            forward_blocked=self.forward_blocked,
            motion_blocked=self.motion_blocked,
            command_source=self._source,
            linear_setpoint_mps=self._sent_linear,
            angular_setpoint_radps=self._sent_angular,
            base_control=self._sent,
            feedback_alive=self._feedback_alive,
            firmware_timestamp_ms=core.timestamp_ms,
            cliff_adc=frame.cliff_adc,
            current=frame.current,
            dock_ir=frame.dock_ir,
            gp_input=frame.gp_input,
        )
        self._out.base_state = self._base_state
