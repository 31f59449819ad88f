"""Shared fixtures: the research-data directory and a free loopback port per test.

Tests marked ``shared_data`` read ``../shared/data`` through ``LROGNAV_DATA_DIR`` (CI sets it).
Without it they are deselected, and the run says so in its summary instead of skipping silently.
"""

from __future__ import annotations

import os
import socket
from pathlib import Path

import pytest

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("MUJOCO_GL", "egl")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    # Tests marked slow run only when asked for by a -m expression (``pytest -m slow``).
    if not config.getoption("markexpr", ""):
        slow = [item for item in items if item.get_closest_marker("slow")]
        if slow:
            config.hook.pytest_deselected(items=slow)
            items[:] = [item for item in items if not item.get_closest_marker("slow")]
            config._lrognav_slow = len(slow)  # type: ignore[attr-defined]
    if os.environ.get("LROGNAV_DATA_DIR"):
        return
    keep, dropped = [], []
    for item in items:
        (dropped if item.get_closest_marker("shared_data") else keep).append(item)
    if dropped:
        config.hook.pytest_deselected(items=dropped)
        items[:] = keep
        config._lrognav_deselected = len(dropped)  # type: ignore[attr-defined]


def pytest_terminal_summary(terminalreporter, exitstatus, config) -> None:
    slow = getattr(config, "_lrognav_slow", 0)
    if slow:
        terminalreporter.write_line(
            f"lrognav: {slow} slow tests were deselected; run them with -m slow"
        )
    n = getattr(config, "_lrognav_deselected", 0)
    if n:
        terminalreporter.write_line(
            f"lrognav: {n} tests need the research data and were deselected; "
            "set LROGNAV_DATA_DIR=../shared/data to run them"
        )


@pytest.fixture(scope="session")
def data_dir() -> Path:
    """The research-data root (``$LROGNAV_DATA_DIR``); only for tests marked ``shared_data``."""
    root = os.environ.get("LROGNAV_DATA_DIR")
    if not root:
        pytest.fail("tests using data_dir must be marked shared_data")
    path = Path(root)
    if not path.is_dir():
        pytest.fail(f"LROGNAV_DATA_DIR={root} is not a directory")
    return path


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def port() -> int:
    """A free TCP port on 127.0.0.1 for this test's Zenoh endpoints."""
    return free_port()


@pytest.fixture
def router(port: int):
    """A Zenoh router on 127.0.0.1:<port> in this process (multicast off)."""
    from lrognav.transport.router import host_router

    with host_router((f"tcp/127.0.0.1:{port}",)) as bus:
        yield bus
