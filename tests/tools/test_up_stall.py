"""``lrognav up`` reports a stall that every service survives: frames published on
``sensor/rgbd`` and no ``cmd/*`` for ``--stall-timeout`` seconds, with the keys (issue 26; one
poisoned delta stalled a lock-step episode while every service still answered its stats, so
hang detection said nothing)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys

from lrognav import messages as m
from lrognav.tools.launcher import FlowWatch
from tests.bus.helpers import ROOT, LineReader, endpoint

RGBD = "lrognav/robot0/sensor/rgbd"
ACTION = "lrognav/robot0/cmd/action"


def _stats(pid: int, **published: int) -> m.ServiceStats:
    topics = tuple(
        m.TopicCounters(key=key, direction=m.Direction.OUT, messages=n)
        for key, n in published.items()
    )
    return m.ServiceStats(service=f"s{pid}", pid=pid, uptime_s=1.0, topics=topics)


def test_flow_watch_says_a_stall_once_and_when_commands_come_back():
    w = FlowWatch("robot0", timeout_s=5.0)
    sim, planner = 10, 20
    assert w.update([_stats(sim, **{RGBD: 1}), _stats(planner, **{ACTION: 1})], 0.0) is None
    # A lock-step stall: the sim resends its frame every 2 s, the planner answers nothing.
    lines = [
        w.update([_stats(sim, **{RGBD: 1 + i}), _stats(planner, **{ACTION: 1})], float(i))
        for i in range(1, 10)
    ]
    said = [(t, line) for t, line in enumerate(lines, 1) if line is not None]
    assert len(said) == 1 and said[0][0] == 6  # 5 s after the first unanswered frame (at 1 s)
    assert f"stall: frames flow on {RGBD}, no cmd/* for 5 s" in said[0][1]
    assert f"last on {ACTION} 6 s ago" in said[0][1]
    back = w.update([_stats(sim, **{RGBD: 11}), _stats(planner, **{ACTION: 2})], 10.0)
    assert back == f"commands flow again on {ACTION}" and w.stalls == 1
    # The last frame answered, then no frames (the episode ended): no stall.
    assert w.update([_stats(sim, **{RGBD: 12}), _stats(planner, **{ACTION: 3})], 11.0) is None
    for t in range(12, 30):
        assert w.update([_stats(sim, **{RGBD: 12}), _stats(planner, **{ACTION: 3})], t) is None
    # A restarted planner counts again from 0: its first commands are commands.
    assert w.update([_stats(sim, **{RGBD: 13}), _stats(21, **{ACTION: 1})], 30.0) is None
    assert w.last_command == (30.0, ACTION)


def test_up_reports_frames_without_commands_as_a_stall_with_the_key(port):
    env = {
        **os.environ,
        "PYTHONUNBUFFERED": "1",
        "LROGNAV_SIM_HOUSE": "procedural:0",
        "LROGNAV_SIM_WIDTH": "160",
        "LROGNAV_SIM_HEIGHT": "120",
        "LROGNAV_SIM_RESEND_AFTER_S": "0.5",
    }
    env.pop("LROGNAV_ZENOH_CONFIG", None)
    # The sim starts an episode and resends its first frame; nobody answers it.
    proc = subprocess.Popen(
        [sys.executable, "-m", "lrognav.cli", "up", "sim", "--listen", endpoint(port),
         "--stall-timeout", "2"],
        cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    out = LineReader(proc.stdout)
    try:
        line = out.wait_for("stall: frames flow on", timeout_s=180)
        print(line)
        assert f"frames flow on {RGBD}, no cmd/* for" in line and "none yet" in line
    finally:
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=30) == 0, out.text()
