"""The Kobuki bridge process (``python -m services.kobuki``, ``lrognav-kobuki``); see README.md.

Consumes ``cmd/vel`` and ``cmd/action`` from the bus and the base's serial feedback; produces
``sensor/odom``, ``sensor/base`` and ``sensor/base_event``. This process is the Zenoh-facing part
and the supervisor; the serial port belongs to a child process, the serial owner
(:mod:`lrognav.kobuki.owner`), which runs the driver and its watchdog. So a crash or hang of this
process stops the base (the owner sees its pipe close or its heartbeat stop), and a death or hang
of the owner is met here with a stop written to the port and a new owner. The driver owns
safety: its watchdog zeroes the speed ``cmd_timeout_ms`` after the last command, and bumpers,
cliffs and wheel drops stop the base whatever the bus says. A payload that does not decode never
reaches the driver, so it can neither move nor stop the base.
"""

from __future__ import annotations

import contextlib
import logging
import math
import threading
import time
from dataclasses import dataclass, field
from typing import Literal

from lrognav import messages as m
from lrognav.config import BusConfig
from lrognav.kobuki import (
    BridgeConfig,
    BridgeOutput,
    DeviceInfo,
    HeadingSource,
    KobukiDriverConfig,
    LinkEvent,
    SerialLinkConfig,
    VelocityLimits,
)
from lrognav.kobuki.bridge import KobukiState
from lrognav.kobuki.owner import OwnerConfig, SerialOwner
from lrognav.kobuki.protocol import BumperFlag, ChargerState, CliffFlag, WheelDropFlag
from lrognav.kobuki.virtual import VirtualKobuki, VirtualKobukiConfig
from lrognav.topics import topic
from lrognav.transport.service import Service, service_main

VIRTUAL = "virtual"
ODOMETRY_WAIT_S = 3.0
log = logging.getLogger("lrognav.kobuki")


@dataclass(frozen=True)
class KobukiConfig:
    """Bridge a Kobuki base to the bus."""

    device: str = field(
        default="/dev/kobuki",
        metadata={"help": "serial device, or 'virtual' for the built-in emulator on a pty"},
    )
    cmd_timeout_ms: float = field(
        default=500.0, metadata={"help": "zero speed this long after the last command, ms"}
    )
    max_linear_mps: float = field(default=0.7, metadata={"help": "linear speed limit, m/s"})
    max_angular_radps: float = field(default=math.pi, metadata={"help": "turn rate limit, rad/s"})
    heading_source: Literal["gyro", "encoders"] = field(
        default="gyro", metadata={"help": "odometry heading from the gyro or the encoders"}
    )
    base_state_period_s: float = field(
        default=0.1, metadata={"help": "publish sensor/base at most this often, s"}
    )

    def __post_init__(self) -> None:
        if self.cmd_timeout_ms <= 0 or self.max_linear_mps <= 0 or self.max_angular_radps <= 0:
            raise ValueError("cmd_timeout_ms and the speed limits must be positive")


def _state_message(s: KobukiState, seq: int) -> m.BaseState:
    return m.BaseState(
        seq=seq,
        bumper_left=bool(s.bumper & BumperFlag.LEFT),
        bumper_center=bool(s.bumper & BumperFlag.CENTRE),
        bumper_right=bool(s.bumper & BumperFlag.RIGHT),
        cliff_left=bool(s.cliff & CliffFlag.LEFT),
        cliff_center=bool(s.cliff & CliffFlag.CENTRE),
        cliff_right=bool(s.cliff & CliffFlag.RIGHT),
        wheel_drop_left=bool(s.wheel_drop & WheelDropFlag.LEFT),
        wheel_drop_right=bool(s.wheel_drop & WheelDropFlag.RIGHT),
        battery_v=s.battery_v,
        battery_percent=min(100.0, max(0.0, s.battery_percent)),
        charging=s.charger_state == ChargerState.CHARGING,
        motion_inhibited=s.forward_blocked or s.motion_blocked,
    )


class KobukiBridgeService:
    """The glue: bus messages in, driver calls; driver outputs in, bus messages out."""

    def __init__(self, cfg: KobukiConfig, device_path: str) -> None:
        self.cfg = cfg
        self.svc: Service | None = None
        self._odom = self._state = self._events = None
        self.first_odometry = threading.Event()
        self._lock = threading.Lock()  # owner callbacks come from its reader and monitor threads
        self._odom_seq = 0
        self._state_seq = 0
        self._event_seq = 0
        self._last_state_s = 0.0
        driver_cfg = KobukiDriverConfig(
            link=SerialLinkConfig(device_path=device_path),
            bridge=BridgeConfig(
                cmd_timeout_ms=cfg.cmd_timeout_ms,
                limits=VelocityLimits(cfg.max_linear_mps, cfg.max_angular_radps),
                heading_source=HeadingSource(cfg.heading_source),
            ),
        )
        self.owner = SerialOwner(
            OwnerConfig(driver=driver_cfg),
            on_output=self._on_output,
            on_link_event=self._on_link,
            on_device_info=self._on_device_info,
            on_owner_lost=self._on_owner_lost,
        )

    def attach(self, svc: Service) -> None:
        """Join the bus: until now the owner's outputs were dropped (the base was not on it)."""
        with self._lock:
            self._odom = svc.publisher(topic("sensor/odom"))
            self._state = svc.publisher(topic("sensor/base"))
            self._events = svc.publisher(topic("sensor/base_event"))
            self.svc = svc
        svc.subscribe(topic("cmd/vel"), self._on_velocity)
        svc.subscribe(topic("cmd/action"), self._on_action)

    # ---- bus -> base ------------------------------------------------------------------------
    # The owner applies the command and logs a refused one (the outcome stays on its side).
    def _on_velocity(self, msg: m.VelocityCommand) -> None:
        self.owner.set_velocity(msg.linear_mps, msg.angular_radps, msg.seq)

    def _on_action(self, msg: m.ActionCommand) -> None:
        if msg.action == m.DiscreteAction.STOP:
            self.owner.stop()
            return
        self.owner.start_action(msg.action)

    # ---- base -> bus ------------------------------------------------------------------------
    def _on_output(self, out: BridgeOutput) -> None:
        if out.odometry:
            self.first_odometry.set()
        with self._lock:
            if self._odom is None or self._state is None:
                return
            for sample in out.odometry:
                o = sample.odometry
                self._odom.put(
                    m.Odometry(
                        seq=self._odom_seq,
                        pose=m.Pose2D(x_m=o.x_m, y_m=o.y_m, yaw_rad=o.yaw_rad),
                        linear_mps=o.linear_mps,
                        angular_radps=o.angular_radps,
                    )
                )
                self._odom_seq += 1
            now = time.monotonic()
            if (
                out.base_state is not None
                and now - self._last_state_s >= self.cfg.base_state_period_s
            ):
                self._state.put(_state_message(out.base_state, self._state_seq))
                self._state_seq += 1
                # On the period's grid, not the packet's time: packets come every 20 ms, so
                # "now" made it one state every 6 packets (8.3-9 Hz measured) for 0.1 s.
                period_s = self.cfg.base_state_period_s
                late = now - self._last_state_s > 2 * period_s
                self._last_state_s = now if late else self._last_state_s + period_s
            for ev in out.events:
                self._publish_event(m.BaseEventKind(ev.kind.value), ev.stopped_base, ev.detail)

    def _publish_event(self, kind: m.BaseEventKind, stopped: bool, detail: str) -> None:
        if self._events is None or self.svc is None:
            log.warning("base event before the bus was up: %s %s", kind.value, detail)
            return
        self._events.put(
            m.BaseEvent(seq=self._event_seq, kind=kind, stopped_base=stopped, detail=detail)
        )
        self._event_seq += 1
        say = self.svc.log.warning if stopped else self.svc.log.info
        say(
            "base event: %s%s%s",
            kind.value,
            " (base stopped)" if stopped else "",
            f": {detail}" if detail else "",
        )

    def _on_owner_lost(self, detail: str) -> None:
        with self._lock:
            self._publish_event(m.BaseEventKind.LINK_DOWN, True, detail)

    def _on_link(self, ev: LinkEvent) -> None:
        log.info("link %s on %s %s", ev.state.value, ev.device_path, ev.detail)

    def _on_device_info(self, info: DeviceInfo) -> None:
        log.info(
            "Kobuki hardware %s, firmware %s, udid %s",
            info.hardware_version,
            info.firmware_version,
            info.udid,
        )


def run(cfg: KobukiConfig, bus_cfg: BusConfig, *, signals: bool = True) -> int:
    with contextlib.ExitStack() as stack:
        device_path = cfg.device
        if cfg.device == VIRTUAL:
            virtual = stack.enter_context(VirtualKobuki(VirtualKobukiConfig()))
            device_path = virtual.device_path
        if cfg.device == VIRTUAL:
            log.info("virtual Kobuki on %s", device_path)
        bridge = KobukiBridgeService(cfg, device_path)
        # The serial owner starts before the service declares itself alive, so that whoever
        # waits for `alive/kobuki` (demo, camera reset) finds odometry flowing. Closing the
        # owner stops the base before the port closes, on every way out.
        stack.enter_context(bridge.owner)
        if bridge.owner.wait_ready(OwnerConfig().start_timeout_s):
            # No odometry within this (no base on the port): come up anyway and report it.
            bridge.first_odometry.wait(ODOMETRY_WAIT_S)
        svc = stack.enter_context(Service("kobuki", bus_cfg, cfg))
        stack.callback(bridge.owner.stop)  # first on the way out, before the bus closes
        if signals:
            svc.install_signal_handlers()
        bridge.attach(svc)
        svc.spin()
    return 0


def main(argv: list[str] | None = None) -> int:
    return service_main("kobuki", KobukiConfig, argv=argv, run=run)
