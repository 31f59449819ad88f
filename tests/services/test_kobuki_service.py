"""The Kobuki bridge service end to end: Zenoh -> service process -> pty -> virtual Kobuki."""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import threading
import time

import pytest

from lrognav import codec
from lrognav import messages as m
from lrognav.kobuki.bridge import EventKind
from lrognav.kobuki.protocol import BumperFlag
from lrognav.kobuki.virtual import VirtualKobuki
from lrognav.topics import alive_key, alive_pattern, topic
from lrognav.transport.bus import Bus
from tests.bus.helpers import ROOT, LineReader, child_env, client_config, endpoint, wait_for


def test_event_kinds_match_the_contract():
    assert {e.value for e in EventKind} == {e.value for e in m.BaseEventKind}


class _Collector:
    def __init__(self, bus: Bus) -> None:
        self.odom: list[m.Odometry] = []
        self.events: list[m.BaseEvent] = []
        self.states: list[m.BaseState] = []
        bus.subscribe(topic("sensor/odom"), lambda msg, _: self.odom.append(msg))
        bus.subscribe(topic("sensor/base_event"), lambda msg, _: self.events.append(msg))
        bus.subscribe(topic("sensor/base"), lambda msg, _: self.states.append(msg))


def _stream(pub, linear: float, angular: float, duration_s: float, rate_hz: float = 10.0) -> float:
    """Publish a command stream; returns the wall-clock time (ns) of the last command."""
    end = time.monotonic() + duration_s
    last_ns = 0
    while time.monotonic() < end:
        pub.put(m.VelocityCommand(linear_mps=linear, angular_radps=angular))
        last_ns = time.time_ns()
        time.sleep(1.0 / rate_hz)
    return last_ns


def test_up_kobuki_virtual_moves_on_cmd_vel_and_the_watchdog_stops_it(port):
    env = {**os.environ, "LROGNAV_KOBUKI_DEVICE": "virtual", "PYTHONUNBUFFERED": "1"}
    up = subprocess.Popen(
        [sys.executable, "-m", "lrognav.cli", "up", "kobuki", "--listen", endpoint(port)],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    out = LineReader(up.stdout)
    try:
        with Bus(client_config(port)) as bus:
            wait_for(
                lambda: alive_key("robot0", "kobuki") in bus.alive(alive_pattern()),
                timeout_s=20,
                what="kobuki up",
            )
            seen = _Collector(bus)
            wait_for(lambda: len(seen.odom) > 5, what="odometry")
            assert seen.odom[-1].pose.x_m == pytest.approx(0.0, abs=1e-3)
            pub = bus.publisher(topic("cmd/vel"))
            assert pub.wait_for_subscribers(5.0)
            last_cmd_ns = _stream(pub, 0.2, 0.0, 1.5)
            wait_for(
                lambda: abs(seen.odom[-1].linear_mps) < 1e-3 and seen.odom[-1].pose.x_m > 0.1,
                timeout_s=3,
                what="stop",
            )
            first_still = next(
                o for o in seen.odom if o.stamp_ns > last_cmd_ns and abs(o.linear_mps) < 1e-3
            )
            stop_latency_s = (first_still.stamp_ns - last_cmd_ns) / 1e9
            print(
                f"stop latency seen on sensor/odom after the last cmd/vel: {stop_latency_s * 1e3:.0f} ms"
            )
            # The watchdog (500 ms) plus one feedback period and the odometry's speed estimate.
            assert 0.45 < stop_latency_s < 0.65
            # 1.5 s of commands plus the 0.5 s the watchdog lets the last one run.
            assert seen.odom[-1].pose.x_m == pytest.approx(0.2 * 2.0, abs=0.05)
            wait_for(
                lambda: any(e.kind == m.BaseEventKind.WATCHDOG_STOP for e in seen.events),
                what="watchdog event",
            )
            assert seen.states and seen.states[-1].battery_v is not None
    finally:
        up.send_signal(signal.SIGINT)
        assert up.wait(timeout=20) == 0
    out.wait_for("virtual Kobuki on")


@pytest.fixture
def kobuki_process(router, port):
    with VirtualKobuki() as vk:
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "services.kobuki",
                "--device",
                vk.device_path,
                "--cmd-timeout-ms",
                "300",
            ],
            cwd=ROOT,
            env=child_env(port),
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        out = LineReader(proc.stdout)
        try:
            with Bus(client_config(port)) as bus:
                wait_for(
                    lambda: alive_key("robot0", "kobuki") in bus.alive(alive_pattern()),
                    timeout_s=20,
                    what="kobuki up",
                )
                out.wait_for("Kobuki hardware")  # version and UDID reported at connect
                yield vk, bus, out
        finally:
            proc.send_signal(signal.SIGTERM)
            assert proc.wait(timeout=15) == 0
            assert not vk.moving  # it stopped the base on the way out


def test_garbage_on_cmd_vel_never_moves_the_base(kobuki_process):
    vk, bus, _ = kobuki_process
    rng = random.Random(3)
    raw = bus.raw_publisher(topic("cmd/vel").key("robot0"), codec.encoding_of(m.VelocityCommand))
    assert raw.wait_for_subscribers(5.0)
    good = codec.encode(m.VelocityCommand(linear_mps=0.3, angular_radps=0.0))
    for _ in range(200):
        junk = bytearray(good)
        i = rng.randrange(len(junk))
        junk[i : i + 3] = rng.randbytes(3)
        try:
            codec.decode(bytes(junk), m.VelocityCommand)
        except codec.DecodeError:
            raw.put_bytes(bytes(junk))
        raw.put_bytes(rng.randbytes(rng.randint(0, 40)))
    time.sleep(0.5)
    assert not vk.moving
    assert vk.pose.x_m == pytest.approx(0.0, abs=1e-4)


def test_bumper_stops_and_refuses_forward_until_released(kobuki_process):
    vk, bus, _ = kobuki_process
    seen = _Collector(bus)
    pub = bus.publisher(topic("cmd/vel"))
    assert pub.wait_for_subscribers(5.0)
    stop = threading.Event()

    def drive():
        while not stop.is_set():
            pub.put(m.VelocityCommand(linear_mps=0.2, angular_radps=0.0))
            time.sleep(0.05)

    t = threading.Thread(target=drive)
    t.start()
    try:
        wait_for(lambda: vk.moving, what="moving")
        vk.set_bumper(int(BumperFlag.CENTRE))
        wait_for(lambda: not vk.moving, timeout_s=1.0, what="bumper stop")
        wait_for(
            lambda: any(
                e.kind == m.BaseEventKind.BUMPER_PRESSED and e.stopped_base for e in seen.events
            ),
            what="event",
        )
        x_blocked = vk.pose.x_m
        time.sleep(0.5)  # commands keep coming; forward stays refused
        assert vk.pose.x_m == pytest.approx(x_blocked, abs=2e-3)
        wait_for(
            lambda: (
                seen.states and seen.states[-1].bumper_center and seen.states[-1].motion_inhibited
            ),
            what="state",
        )
        vk.set_bumper(0)
        wait_for(lambda: vk.pose.x_m > x_blocked + 0.02, timeout_s=3, what="moving again")
    finally:
        stop.set()
        t.join()


def test_discrete_forward_action_moves_a_quarter_metre(kobuki_process):
    vk, bus, _ = kobuki_process
    pub = bus.publisher(topic("cmd/action"))
    assert pub.wait_for_subscribers(5.0)
    pub.put(m.ActionCommand(action=m.DiscreteAction.MOVE_FORWARD))
    wait_for(lambda: vk.pose.x_m > 0.2 and _settled(vk), timeout_s=15, what="forward done")
    # The loop closes through a separate process: on a loaded 2-core machine the stop can come
    # a feedback period or two late (0.2 m/s x 40 ms = 8 mm), hence 2 cm rather than the
    # library test's 5 mm.
    assert vk.pose.x_m == pytest.approx(0.25, abs=0.02)
    pub.put(m.ActionCommand(action=m.DiscreteAction.TURN_LEFT))
    wait_for(lambda: vk.pose.yaw_rad > 0.4 and _settled(vk), timeout_s=15, what="turn done")
    assert vk.pose.yaw_rad == pytest.approx(0.5236, abs=0.05)


def _settled(vk: VirtualKobuki, still_s: float = 0.3) -> bool:
    """Not moving now and for ``still_s`` (a closed-loop move may pause before it finishes)."""
    end = time.monotonic() + still_s
    while time.monotonic() < end:
        if vk.moving:
            return False
        time.sleep(0.02)
    return True
