"""The bridge running against a real (or virtual) serial device: the threads around the core.

Consumes a :class:`KobukiDriverConfig` and, from any thread, velocity commands, discrete
actions and LED/sound requests; produces, through ``on_output`` (called on the serial reader or
the timer thread), every :class:`~lrognav.kobuki.bridge.BridgeOutput` that carries odometry, base
state, events or action results, plus link events and the device info.

Two threads: the serial link's reader (feedback -> bridge -> Base Control written back at once)
and a timer that calls ``bridge.tick`` exactly at ``bridge.next_deadline_s()``, so the watchdog
stop leaves ``cmd_timeout_ms`` after the last command instead of at the next feedback packet.
One re-entrant lock serialises the bridge; callbacks run under it, so they may call back into the
driver but must not block.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from lrognav.kobuki.bridge import (
    ActionResult,
    BridgeConfig,
    BridgeOutput,
    CommandOutcome,
    KobukiBridge,
    KobukiState,
    Led,
    LedColour,
)
from lrognav.kobuki.odometry import OdometryState
from lrognav.kobuki.protocol import BaseControl, Packet, SoundSequenceId
from lrognav.kobuki.serial_link import (
    DeviceInfo,
    LinkEvent,
    LinkState,
    LinkStats,
    SerialLink,
    SerialLinkConfig,
)
from lrognav.messages import DiscreteAction

log = logging.getLogger(__name__)

# The timer never sleeps longer than this, so feedback silence is noticed on time even when
# no deadline is pending.
_MAX_TIMER_SLEEP_S = 0.05


@dataclass(frozen=True, slots=True)
class KobukiDriverConfig:
    link: SerialLinkConfig = SerialLinkConfig()
    bridge: BridgeConfig = BridgeConfig()


class KobukiDriver:
    def __init__(
        self,
        config: KobukiDriverConfig | None = None,
        on_output: Callable[[BridgeOutput], None] | None = None,
        on_link_event: Callable[[LinkEvent], None] | None = None,
        on_device_info: Callable[[DeviceInfo], None] | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.config = config or KobukiDriverConfig()
        self._on_output = on_output
        self._on_link_event = on_link_event
        self._on_device_info = on_device_info
        self._clock = clock
        self._lock = threading.RLock()
        self._cond = threading.Condition(self._lock)
        self._bridge = KobukiBridge(self.config.bridge)
        self._results: dict[int, ActionResult] = {}
        self._stopping = False
        self._timer: threading.Thread | None = None
        self._link = SerialLink(
            self.config.link,
            on_packet=self._handle_packet,
            on_event=self._handle_link_event,
            on_device_info=self._handle_device_info,
            clock=clock,
        )

    # ---------------------------------------------------------------- lifecycle

    def start(self) -> None:
        if self._timer is not None:
            raise RuntimeError("KobukiDriver already started; create a new one after close()")
        self._timer = threading.Thread(target=self._run_timer, name="kobuki-timer", daemon=True)
        self._timer.start()
        self._link.start()

    def close(self) -> None:
        """Stop the base, then the threads."""
        with self._lock:
            self._bridge.stop(self._clock())
            self._flush()
            self._stopping = True
            self._cond.notify_all()
        # Not under the lock: the reader thread may be waiting for it.
        self._link.close()
        if self._timer is not None:
            self._timer.join(timeout=2.0)

    def __enter__(self) -> KobukiDriver:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---------------------------------------------------------------- commands

    def set_velocity(self, linear_mps: float, angular_radps: float) -> CommandOutcome:
        with self._lock:
            outcome = self._bridge.set_velocity(linear_mps, angular_radps, self._clock())
            self._flush()
            return outcome

    def start_action(self, action: DiscreteAction | int) -> int:
        with self._lock:
            try:
                return self._bridge.start_action(action, self._clock())
            finally:
                self._flush()

    def wait_action(self, action_id: int, timeout_s: float | None = None) -> ActionResult | None:
        """The action's result, or None if it has not finished within ``timeout_s``."""
        deadline = None if timeout_s is None else self._clock() + timeout_s
        with self._cond:
            while action_id not in self._results:
                if self._stopping:
                    return None
                remaining = None if deadline is None else deadline - self._clock()
                if remaining is not None and remaining <= 0:
                    return None
                self._cond.wait(remaining if remaining is not None else 0.1)
            return self._results.pop(action_id)

    def run_action(
        self, action: DiscreteAction | int, timeout_s: float | None = None
    ) -> ActionResult | None:
        """Start an action and block until it ends (what a discrete-move service call does)."""
        return self.wait_action(self.start_action(action), timeout_s)

    def cancel_action(self) -> None:
        with self._lock:
            self._bridge.cancel_action(self._clock())
            self._flush()

    def stop(self) -> None:
        with self._lock:
            self._bridge.stop(self._clock())
            self._flush()

    def reset_odometry(self) -> None:
        with self._lock:
            self._bridge.reset_odometry()

    def set_led(self, led: Led, colour: LedColour) -> None:
        with self._lock:
            self._bridge.set_led(led, colour)
            self._flush()

    def play_sound_sequence(self, sequence: SoundSequenceId) -> None:
        with self._lock:
            self._bridge.play_sound_sequence(sequence)
            self._flush()

    # ---------------------------------------------------------------- state

    @property
    def odometry(self) -> OdometryState:
        with self._lock:
            return self._bridge.odometry

    @property
    def base_state(self) -> KobukiState | None:
        with self._lock:
            return self._bridge.base_state

    @property
    def last_base_control(self) -> BaseControl:
        with self._lock:
            return self._bridge.last_base_control

    @property
    def link_state(self) -> LinkState:
        return self._link.state

    @property
    def device_info(self) -> DeviceInfo:
        return self._link.device_info

    def link_stats(self) -> LinkStats:
        return self._link.stats()

    # ---------------------------------------------------------------- internals

    def _flush(self) -> None:
        """Runs under the lock: write what the bridge wants written, then hand out the rest."""
        out = self._bridge.take_output()
        if out.writes:
            self._link.write(b"".join(out.writes))
        if out.action_results:
            for result in out.action_results:
                self._results[result.action_id] = result
            # Bounded: results nobody waits for must not pile up for ever.
            while len(self._results) > 256:
                self._results.pop(next(iter(self._results)))
            self._cond.notify_all()
        if self._on_output is not None and (
            out.odometry or out.base_state or out.events or out.action_results
        ):
            try:
                self._on_output(out)
            except Exception:
                # The timer thread runs the watchdog; a consumer's bug must not stop it.
                log.exception("KobukiDriver on_output callback failed")

    def _handle_packet(self, packet: Packet, now_s: float) -> None:
        with self._lock:
            self._bridge.on_packet(packet, now_s)
            self._flush()

    def _handle_link_event(self, event: LinkEvent) -> None:
        with self._lock:
            if event.state is LinkState.CONNECTED:
                self._bridge.on_link_up(event.stamp_s, event.detail)
            elif event.state is LinkState.DISCONNECTED:
                self._bridge.on_link_down(event.stamp_s, event.detail)
            self._flush()
            if self._on_link_event is not None:
                self._on_link_event(event)

    def _handle_device_info(self, info: DeviceInfo) -> None:
        if self._on_device_info is not None:
            with self._lock:
                self._on_device_info(info)

    def _run_timer(self) -> None:
        with self._cond:
            while not self._stopping:
                deadline = self._bridge.next_deadline_s()
                now = self._clock()
                sleep = _MAX_TIMER_SLEEP_S if deadline is None else deadline - now
                if sleep > 0:
                    self._cond.wait(min(sleep, _MAX_TIMER_SLEEP_S))
                if self._stopping:
                    break
                self._bridge.tick(self._clock())
                self._flush()
