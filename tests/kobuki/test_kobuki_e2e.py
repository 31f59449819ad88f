"""End to end over a real pty: KobukiDriver (serial link + bridge, real pyserial, real threads)
against the virtual Kobuki. Nothing of ours is mocked."""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from lrognav.geometry import wrap_angle
from lrognav.kobuki import (
    ActionOutcome,
    BridgeEvent,
    BridgeOutput,
    CommandOutcome,
    DeviceInfo,
    EventKind,
    FaultConfig,
    KobukiDriver,
    KobukiDriverConfig,
    LinkEvent,
    LinkState,
    SerialLink,
    SerialLinkConfig,
    VirtualKobuki,
    VirtualKobukiConfig,
)
from lrognav.kobuki.protocol import BumperFlag, Version
from lrognav.messages import DiscreteAction

pytestmark = pytest.mark.timeout(30)

CMD_TIMEOUT_MS = 500.0
FEEDBACK_PERIOD_MS = 20.0


def wait_until(predicate: Callable[[], bool], timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(0.005)


@dataclass
class Recorder:
    events: list[BridgeEvent] = field(default_factory=list)
    link_events: list[LinkEvent] = field(default_factory=list)
    infos: list[DeviceInfo] = field(default_factory=list)
    odometry_count: int = 0

    def output(self, out: BridgeOutput) -> None:
        self.events.extend(out.events)
        self.odometry_count += len(out.odometry)

    def kinds(self) -> list[EventKind]:
        return [e.kind for e in list(self.events)]

    def link_states(self) -> list[LinkState]:
        return [e.state for e in list(self.link_events)]


@pytest.fixture
def device_path(tmp_path: Path) -> str:
    return str(tmp_path / "ttyKOBUKI")


@pytest.fixture
def virtual(device_path: str) -> Iterator[VirtualKobuki]:
    with VirtualKobuki(VirtualKobukiConfig(symlink_path=device_path)) as vk:
        yield vk


def link_config(device_path: str) -> SerialLinkConfig:
    return SerialLinkConfig(device_path=device_path, reconnect_initial_s=0.05, reconnect_max_s=0.2)


@pytest.fixture
def rig(virtual: VirtualKobuki, device_path: str) -> Iterator[tuple[KobukiDriver, Recorder]]:
    rec = Recorder()
    config = KobukiDriverConfig(link=link_config(device_path))
    with KobukiDriver(
        config,
        on_output=rec.output,
        on_link_event=rec.link_events.append,
        on_device_info=rec.infos.append,
    ) as driver:
        wait_until(lambda: rec.odometry_count >= 3, 3.0, "the feedback stream")
        yield driver, rec


def stream(driver: KobukiDriver, linear_mps: float, angular_radps: float, seconds: float) -> float:
    """Send at 20 Hz for ``seconds``; returns time.monotonic() just before the last command."""
    end = time.monotonic() + seconds
    while True:
        last = time.monotonic()
        driver.set_velocity(linear_mps, angular_radps)
        if last >= end:
            return last
        time.sleep(0.05)


def test_device_info_is_requested_and_reported(rig, virtual: VirtualKobuki) -> None:
    driver, rec = rig
    wait_until(lambda: driver.device_info.complete, 2.0, "the device info")
    info = driver.device_info
    assert info.hardware_version == Version(1, 0, 4)
    assert info.firmware_version == Version(1, 2, 0)
    assert str(info.udid) == "97713968-842422349-1361330225"
    assert info.firmware_supported
    assert rec.infos and rec.infos[-1] == info
    assert virtual.request_extras_received >= 1


def test_velocity_command_moves_the_base_and_odometry_follows(rig, virtual) -> None:
    driver, _ = rig
    stream(driver, 0.25, 0.4, seconds=1.0)
    driver.stop()
    wait_until(lambda: not virtual.moving, 1.0, "the virtual base to stop")
    time.sleep(0.1)  # two more feedback packets carry the final ticks
    truth, odom = virtual.pose, driver.odometry
    assert math.hypot(truth.x_m, truth.y_m) > 0.2
    assert odom.x_m == pytest.approx(truth.x_m, abs=0.005)
    assert odom.y_m == pytest.approx(truth.y_m, abs=0.005)
    assert math.degrees(wrap_angle(odom.yaw_rad - truth.yaw_rad)) == pytest.approx(0, abs=0.5)
    assert odom.heading_from_gyro


def test_base_stops_within_cmd_timeout_after_the_command_stream_stops(rig, virtual) -> None:
    driver, rec = rig
    last_command_s = stream(driver, 0.2, 0.0, seconds=0.6)
    assert virtual.wait_for(lambda v: v.base_control.speed_mmps == 200, 1.0)
    wait_until(lambda: not virtual.moving, 2.0, "the watchdog stop")
    latency_ms = (virtual.last_stop_s - last_command_s) * 1000.0
    print(
        f"\nstop latency after the last command: {latency_ms:.1f} ms "
        f"(cmd_timeout_ms={CMD_TIMEOUT_MS:.0f}, bound {CMD_TIMEOUT_MS + FEEDBACK_PERIOD_MS:.0f})"
    )
    assert CMD_TIMEOUT_MS <= latency_ms <= CMD_TIMEOUT_MS + FEEDBACK_PERIOD_MS
    assert EventKind.WATCHDOG_STOP in rec.kinds()
    assert virtual.pose.linear_mps == 0.0


def test_pulled_device_is_reported_and_the_link_reconnects(rig, virtual) -> None:
    driver, rec = rig
    wait_until(lambda: driver.device_info.complete, 2.0, "the device info")
    infos_before = len(rec.infos)
    driver.set_velocity(0.2, 0.0)
    assert virtual.wait_for(lambda v: v.base_control.speed_mmps == 200, 1.0)

    virtual.disconnect()
    wait_until(lambda: driver.link_state is LinkState.DISCONNECTED, 2.0, "the link to drop")
    assert EventKind.LINK_DOWN in rec.kinds()
    down = [e for e in rec.link_events if e.state is LinkState.DISCONNECTED][-1]
    print(f"\nlink down: {down.detail}")
    # Like firmware without a command timeout, the unplugged base keeps its last command.
    assert virtual.moving

    time.sleep(0.3)
    reconnect_s = time.monotonic()
    virtual.reconnect()
    wait_until(lambda: driver.link_state is LinkState.CONNECTED, 3.0, "the link to come back")
    # The bridge zeroed its set-point on the drop, so the first feedback brings a stop.
    wait_until(lambda: not virtual.moving, 1.0, "the reconnected base to stop")
    print(
        f"reconnected and stopped {1000 * (virtual.last_stop_s - reconnect_s):.0f} ms after replug"
    )
    wait_until(lambda: len(rec.infos) > infos_before, 2.0, "the device info after reconnect")
    assert rec.link_states()[-2:] == [LinkState.DISCONNECTED, LinkState.CONNECTED]
    stats = driver.link_stats()
    assert stats.connects == 2 and stats.disconnects == 1

    driver.set_velocity(0.1, 0.0)
    assert virtual.wait_for(lambda v: v.base_control.speed_mmps == 100, 1.0)


def test_bumper_stops_the_base_and_refuses_forward_over_the_pty(rig, virtual) -> None:
    driver, rec = rig
    driver.set_velocity(0.2, 0.0)
    assert virtual.wait_for(lambda v: v.base_control.speed_mmps == 200, 1.0)
    pressed_s = time.monotonic()
    virtual.set_bumper(BumperFlag.CENTRE)
    wait_until(lambda: not virtual.moving, 0.5, "the bumper stop")
    print(f"\nbumper stop {1000 * (virtual.last_stop_s - pressed_s):.1f} ms after the press")
    assert EventKind.BUMPER_PRESSED in rec.kinds()
    assert driver.set_velocity(0.2, 0.0) is CommandOutcome.FORWARD_REFUSED
    assert driver.set_velocity(-0.1, 0.0) is CommandOutcome.ACCEPTED
    assert virtual.wait_for(lambda v: v.base_control.speed_mmps == -100, 1.0)
    virtual.set_bumper(0)
    wait_until(lambda: EventKind.BUMPER_RELEASED in rec.kinds(), 1.0, "the release event")
    assert driver.set_velocity(0.2, 0.0) is CommandOutcome.ACCEPTED


def test_discrete_actions_over_the_pty(rig, virtual) -> None:
    driver, _ = rig
    start = virtual.pose
    result = driver.run_action(DiscreteAction.MOVE_FORWARD, timeout_s=5.0)
    assert result is not None and result.outcome is ActionOutcome.SUCCEEDED
    moved = virtual.pose
    assert math.hypot(moved.x_m - start.x_m, moved.y_m - start.y_m) == pytest.approx(
        0.25, abs=0.005
    )
    result = driver.run_action(DiscreteAction.TURN_RIGHT, timeout_s=5.0)
    assert result is not None and result.outcome is ActionOutcome.SUCCEEDED
    turned = math.degrees(wrap_angle(virtual.pose.yaw_rad - moved.yaw_rad))
    assert turned == pytest.approx(-30.0, abs=1.0)


def test_line_faults_are_survived_and_counted(rig, virtual) -> None:
    driver, _ = rig
    virtual.set_faults(
        FaultConfig(
            garbage_probability=0.3, drop_byte_probability=0.1, flip_bit_probability=0.1, seed=5
        )
    )
    stream(driver, 0.2, -0.3, seconds=1.0)
    driver.stop()
    virtual.set_faults(FaultConfig())
    wait_until(lambda: not virtual.moving, 1.0, "the stop")
    time.sleep(0.1)
    truth, odom = virtual.pose, driver.odometry
    # Encoders and gyro angle are absolute counts, so lost packets cost no accuracy.
    assert odom.x_m == pytest.approx(truth.x_m, abs=0.005)
    assert odom.y_m == pytest.approx(truth.y_m, abs=0.005)
    parser = driver.link_stats().parser
    print(f"\nparser under faults: {parser}")
    assert parser.bad_checksums > 0 and parser.resyncs > 0 and parser.bytes_discarded > 0


def test_a_silent_device_is_stopped_and_resumes_stopped(rig, virtual) -> None:
    driver, rec = rig
    driver.set_velocity(0.0, 0.5)
    assert virtual.wait_for(lambda v: v.base_control.speed_mmps != 0, 1.0)
    virtual.set_streaming(False)
    wait_until(lambda: EventKind.FEEDBACK_LOST in rec.kinds(), 0.5, "feedback loss")
    # The port is still open, so the stop written on feedback loss reaches the base.
    wait_until(lambda: not virtual.moving, 0.5, "the stop")
    virtual.set_streaming(True)
    wait_until(lambda: EventKind.FEEDBACK_RESTORED in rec.kinds()[-3:], 1.0, "feedback")
    time.sleep(0.1)
    assert not virtual.moving


def test_link_waits_for_a_device_that_appears_later(device_path: str) -> None:
    events: list[LinkEvent] = []
    packets = threading.Event()
    link = SerialLink(
        link_config(device_path), on_packet=lambda p, t: packets.set(), on_event=events.append
    )
    with link:
        wait_until(lambda: link.state is LinkState.DISCONNECTED, 1.0, "the open failure")
        assert "cannot open" in events[0].detail
        with VirtualKobuki(VirtualKobukiConfig(symlink_path=device_path)):
            wait_until(lambda: link.connected, 2.0, "the late device")
            assert packets.wait(1.0)
            wait_until(lambda: link.device_info.complete, 2.0, "device info")
    assert [e.state for e in events][-1] is LinkState.CLOSED


def test_a_vanished_or_replaced_device_path_is_detected(device_path: str) -> None:
    events: list[LinkEvent] = []
    link = SerialLink(link_config(device_path), on_packet=lambda p, t: None, on_event=events.append)
    with VirtualKobuki(VirtualKobukiConfig(symlink_path=device_path)) as first, link:
        wait_until(lambda: link.connected, 2.0, "the first device")
        # A second device takes over the name while the first pty stays open and streaming.
        with VirtualKobuki(VirtualKobukiConfig(symlink_path=device_path)) as second:
            wait_until(
                lambda: any("another device" in e.detail for e in events), 1.0, "the replacement"
            )
            wait_until(lambda: link.connected, 2.0, "the second device")
            wait_until(lambda: second.request_extras_received > 0, 1.0, "the second device's query")
            assert first.connected
            # The name disappears altogether (the pty itself stays open).
            Path(device_path).unlink()
            wait_until(lambda: any("vanished" in e.detail for e in events), 1.0, "the vanishing")
            wait_until(lambda: link.state is LinkState.DISCONNECTED, 1.0, "the disconnected state")
