"""Test helpers: a router on a free loopback port, and ``lrognav`` / service subprocesses."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

from lrognav.config import BusConfig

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
