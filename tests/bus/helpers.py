"""Test helpers: a router on a free loopback port, and ``lrognav`` / service subprocesses."""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

from lrognav.config import BusConfig
from lrognav.topics import topic

ROOT = Path(__file__).resolve().parents[2]


def endpoint(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


def client_config(port: int, robot: str = "robot0", **kw) -> BusConfig:
    return BusConfig(mode="client", connect=(endpoint(port),), robot=robot, **kw)


def child_env(port: int, robot: str = "robot0") -> dict[str, str]:
    env = {**os.environ, **client_config(port, robot).to_env(), "PYTHONUNBUFFERED": "1"}
    env.pop("LROGNAV_ZENOH_CONFIG", None)
    return env


def lrognav(*args: str, port: int, robot: str = "robot0", **popen) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "lrognav.cli", *args],
        env=child_env(port, robot),
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        **popen,
    )


def wait_for(cond: Callable[[], bool], timeout_s: float = 10.0, what: str = "condition") -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(0.02)


class LineReader:
    """Collects a pipe's lines on a thread, so tests can wait for output without blocking."""

    def __init__(self, stream) -> None:
        self.lines: list[str] = []
        self._t = threading.Thread(target=self._pump, args=(stream,), daemon=True)
        self._t.start()

    def _pump(self, stream) -> None:
        for line in stream:
            self.lines.append(line.rstrip("\n"))

    def wait_for(self, needle: str, timeout_s: float = 10.0) -> str:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for line in list(self.lines):
                if needle in line:
                    return line
            time.sleep(0.02)
        raise AssertionError(
            f"no line with {needle!r} within {timeout_s} s; got:\n" + "\n".join(self.lines[-30:])
        )

    def text(self) -> str:
        return "\n".join(self.lines)


@contextlib.contextmanager
def running_service(
    port: int, name: str, *args: str, env: dict[str, str] | None = None, up_timeout_s: float = 30
):
    """``python -m services.<name> ARGS`` on the test's router, up (its liveliness token seen);
    yields a client bus and the service's output, then stops it and checks it exited cleanly."""
    from lrognav.topics import alive_key, alive_pattern
    from lrognav.transport.bus import Bus

    proc = subprocess.Popen(
        [sys.executable, "-m", f"services.{name}", *args],
        cwd=ROOT, env={**child_env(port), **(env or {})},
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    out = LineReader(proc.stdout)
    try:
        with Bus(client_config(port)) as bus:
            wait_for(
                lambda: alive_key("robot0", name) in bus.alive(alive_pattern()),
                timeout_s=up_timeout_s,
                what=f"{name} up",
            )
            yield bus, out
    finally:
        proc.terminate()
        assert proc.wait(timeout=20) == 0, out.text()


class Received:
    """Collects every decoded message of one topic from a bus session, in arrival order."""

    def __init__(self, bus, name: str) -> None:
        self.lock = threading.Lock()
        self.got: list = []
        bus.subscribe(topic(name), self._on)

    def _on(self, msg, _raw) -> None:
        with self.lock:
            self.got.append(msg)

    def wait(self, n: int, timeout_s: float = 10.0) -> list:
        wait_for(lambda: len(self.got) >= n, timeout_s=timeout_s, what=f"{n} messages")
        with self.lock:
            return list(self.got)


class RoomBeliefs(Received):
    """The ``perception/room`` beliefs (the room_clip service tests)."""

    def __init__(self, bus) -> None:
        super().__init__(bus, "perception/room")
