"""The base stops whatever happens to the bridge: SIGKILL / SIGSTOP of the Zenoh-facing process
and of the serial owner, while driving, with the real virtual Kobuki on a pty.

The virtual Kobuki lives in this test process (as the real base lives outside the bridge), so its
wheels keep the last Base Control whatever happens to the bridge: the stop time is measured on
them (``VirtualKobuki.last_stop_s``, this process's monotonic clock) from the signal.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass

import pytest

from lrognav import messages as m
from lrognav.kobuki.virtual import VirtualKobuki, VirtualKobukiConfig
from lrognav.topics import alive_key, alive_pattern, topic
from lrognav.transport.bus import Bus
from tests.bus.helpers import ROOT, LineReader, child_env, client_config, wait_for

pytestmark = pytest.mark.timeout(120)

STOP_BOUND_S = 0.5


@dataclass
class Rig:
    vk: VirtualKobuki
    bus: Bus
    proc: subprocess.Popen
    out: LineReader
    events: list[m.BaseEvent]

    def owner_pid(self, index: int = 0, timeout_s: float = 15.0) -> int:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            pids = [
                int(g.group(1))
                for line in list(self.out.lines)
                if (g := re.search(r"serial owner started \(pid (\d+)\)", line))
            ]
            if len(pids) > index:
                return pids[index]
            time.sleep(0.02)
        raise AssertionError(f"no serial owner #{index}:\n{self.out.text()}")


class Driver:
    """A cmd/vel stream at 20 Hz from this process (the planner's part)."""

    def __init__(self, bus: Bus, linear_mps: float = 0.2) -> None:
        self.pub = bus.publisher(topic("cmd/vel"))
        self.linear_mps = linear_mps
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> Driver:
        assert self.pub.wait_for_subscribers(10.0)
        self._t.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._t.join()

    def _run(self) -> None:
        while not self._stop.is_set():
            self.pub.put(m.VelocityCommand(linear_mps=self.linear_mps, angular_radps=0.0))
            time.sleep(0.05)


@pytest.fixture
def rig(router, port, tmp_path) -> Iterator[Rig]:
    link = str(tmp_path / "ttyKOBUKI")
    with VirtualKobuki(VirtualKobukiConfig(symlink_path=link)) as vk:
        proc = subprocess.Popen(
            [sys.executable, "-m", "services.kobuki", "--device", link],
            cwd=ROOT,
            env=child_env(port),
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            start_new_session=True,
        )
        out = LineReader(proc.stdout)
        try:
            with Bus(client_config(port)) as bus:
                events: list[m.BaseEvent] = []
                bus.subscribe(topic("sensor/base_event"), lambda e, _: events.append(e))
                wait_for(
                    lambda: alive_key("robot0", "kobuki") in bus.alive(alive_pattern()),
                    timeout_s=20,
                    what="kobuki up",
                )
                out.wait_for("Kobuki hardware", timeout_s=15)
                yield Rig(vk, bus, proc, out, events)
        finally:
            for sig in (signal.SIGCONT, signal.SIGKILL):
                try:
                    os.killpg(proc.pid, sig)
                except ProcessLookupError:
                    pass
            proc.wait(timeout=15)


def _stop_time_s(vk: VirtualKobuki, fault_s: float, within_s: float = 3.0) -> float:
    """Seconds from the fault to the stop the base received (inf if it never stopped)."""
    if not vk.wait_for(lambda v: not v.moving, within_s):
        return float("inf")
    stop_s = vk.last_stop_s
    assert stop_s is not None
    return stop_s - fault_s


def _drive_until_moving(rig: Rig) -> None:
    wait_for(lambda: rig.vk.moving, timeout_s=5, what="moving")
    time.sleep(0.3)  # a steady stream, not the first command


def test_sigkill_of_the_bus_side_stops_the_base(rig):
    with Driver(rig.bus):
        _drive_until_moving(rig)
        fault_s = time.monotonic()
        os.kill(rig.proc.pid, signal.SIGKILL)
        stop_s = _stop_time_s(rig.vk, fault_s)
    print(f"SIGKILL of the bus side: base stopped {stop_s * 1e3:.0f} ms later")
    assert stop_s < STOP_BOUND_S
    time.sleep(0.5)
    assert not rig.vk.moving
    # The owner saw its pipe close, stopped the base and left (the port is free for a restart).
    pid = rig.owner_pid()
    wait_for(lambda: not _alive(pid), timeout_s=5, what="owner exits")


def test_sigstop_of_the_bus_side_stops_the_base_and_it_drives_again_after(rig):
    with Driver(rig.bus):
        _drive_until_moving(rig)
        fault_s = time.monotonic()
        os.kill(rig.proc.pid, signal.SIGSTOP)
        try:
            stop_s = _stop_time_s(rig.vk, fault_s)
            print(f"SIGSTOP of the bus side: base stopped {stop_s * 1e3:.0f} ms later")
            assert stop_s < STOP_BOUND_S
            time.sleep(1.0)
            assert not rig.vk.moving  # stays stopped while the bridge is hung
        finally:
            os.kill(rig.proc.pid, signal.SIGCONT)
        # Commands flow again: the owner takes them again.
        wait_for(lambda: rig.vk.moving, timeout_s=5, what="moving again")


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGSTOP], ids=["SIGKILL", "SIGSTOP"])
def test_a_dead_or_hung_serial_owner_is_met_with_a_stop_and_a_new_owner(rig, sig):
    first = rig.owner_pid(0)
    with Driver(rig.bus):
        _drive_until_moving(rig)
        fault_s = time.monotonic()
        os.kill(first, sig)
        stop_s = _stop_time_s(rig.vk, fault_s)
        print(f"{sig.name} of the serial owner: base stopped {stop_s * 1e3:.0f} ms later")
        assert stop_s < STOP_BOUND_S
        second = rig.owner_pid(1)
        assert second != first
        # The new owner reopened the port: the stream drives the base again.
        wait_for(lambda: rig.vk.moving, timeout_s=10, what="moving under the new owner")
    wait_for(
        lambda: any(
            e.kind == m.BaseEventKind.LINK_DOWN and e.stopped_base and "serial owner" in e.detail
            for e in rig.events
        ),
        what="link-down event naming the owner",
    )
    wait_for(lambda: not _alive(first), what="old owner gone")


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"
    except FileNotFoundError:
        return False
