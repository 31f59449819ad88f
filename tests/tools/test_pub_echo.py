"""``lrognav pub`` validates JSON against the topic's type; ``lrognav echo`` prints what arrives."""

from __future__ import annotations

import json
import subprocess
import sys

from lrognav.topics import alive_pattern
from lrognav.transport.bus import Bus
from tests.bus.helpers import ROOT, LineReader, child_env, client_config, lrognav, wait_for


def _run(*args: str, port: int) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "lrognav.cli", *args],
        cwd=ROOT,
        env=child_env(port),
        capture_output=True,
        text=True,
        timeout=60,
    )


def test_pub_to_echo_with_rate_and_duration(router, port):
    echo = lrognav("echo", "cmd/vel", "--json", "--count", "5", port=port)
    out = LineReader(echo.stdout)
    with Bus(client_config(port)) as bus:
        wait_for(
            lambda: any("/alive/echo-" in k for k in bus.alive(alive_pattern())), what="echo alive"
        )
    res = _run(
        "pub",
        "cmd/vel",
        '{"linear_mps": 0.2, "angular_radps": 0.0}',
        "--rate",
        "20",
        "--count",
        "5",
        port=port,
    )
    assert res.returncode == 0, res.stderr
    assert "published 5 VelocityCommand/v1" in res.stderr
    assert echo.wait(timeout=15) == 0
    rows = [json.loads(line) for line in out.lines if line.startswith("{")]
    assert [r["seq"] for r in rows] == [0, 1, 2, 3, 4]
    assert all(r["linear_mps"] == 0.2 for r in rows)


def test_echo_summarises_arrays(router, port):
    echo = lrognav("echo", "perception/semantic", "--count", "1", port=port)
    out = LineReader(echo.stdout)
    with Bus(client_config(port)) as bus:
        wait_for(
            lambda: any("/alive/echo-" in k for k in bus.alive(alive_pattern())), what="echo alive"
        )
    res = _run(
        "pub",
        "perception/semantic",
        '{"labels": [[0, 1, 2], [3, 4, 5]], "backend": "gt"}',
        port=port,
    )
    assert res.returncode == 0, res.stderr
    assert echo.wait(timeout=15) == 0
    out.wait_for("labels: <uint8 2x3 min 0 max 5>")


def test_pub_rejects_invalid_messages_with_reasons(port):
    res = _run("pub", "cmd/vel", '{"linear_mps": "fast"}', port=port)
    assert res.returncode == 2
    assert (
        "invalid VelocityCommand/v1" in res.stderr
        and "linear_mps" in res.stderr
        and "angular_radps" in res.stderr
    )
    res = _run("pub", "cmd/teleport", "{}", port=port)
    assert res.returncode == 2 and "unknown topic 'cmd/teleport'" in res.stderr
    res = _run("pub", "cmd/vel", "{not json", port=port)
    assert res.returncode == 2 and "not valid JSON" in res.stderr


def test_pub_without_router_says_so(port):
    env = {**child_env(port)}
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "lrognav.cli",
            "pub",
            "cmd/vel",
            '{"linear_mps": 0, "angular_radps": 0}',
        ],
        cwd=ROOT,
        env={**env, "LROGNAV_ZENOH_CONNECT_TIMEOUT_S": "0.5"},
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 2
    assert "Is the router up" in res.stderr and "Traceback" not in res.stderr
