"""``lrognav up --restart`` finds a service that is alive but hung (SIGSTOP), kills it and
restarts it; without ``--restart`` it reports it once."""

from __future__ import annotations

import os
import signal
import time

from tests.bus.helpers import wait_for
from tests.tools.test_up import _child_pid, _pid_alive, _plain_client, _start_up, _tokens


def test_up_restart_kills_and_restarts_a_hung_service(port, tmp_path):
    proc, out = _start_up(port, tmp_path, "--restart", "--hang-timeout", "2")
    pids = []
    try:
        pids.append(_child_pid(out, "recorder"))
        with _plain_client(port) as plain:
            wait_for(
                lambda: "lrognav/robot0/alive/recorder" in _tokens(plain), what="recorder token"
            )
            time.sleep(1.5)  # the launcher's probe has had an answer from it
            t0 = time.monotonic()
            os.kill(pids[0], signal.SIGSTOP)
            line = out.wait_for("is hung", timeout_s=15)
            detected_s = time.monotonic() - t0
            print(f"hung recorder detected after {detected_s:.1f} s: {line}")
            assert f"pid {pids[0]}" in line and "stopped" in line
            out.wait_for("recorder killed by SIGKILL; restarting in")
            pids.append(_child_pid(out, "recorder", after=1))
            wait_for(lambda: not _pid_alive(pids[0]), what="hung child gone")
            wait_for(
                lambda: "lrognav/robot0/alive/recorder" in _tokens(plain),
                timeout_s=20,
                what="token back",
            )
            # 2 s since the last answer, which came up to one probe period (1 s) before the stop.
            assert 1.0 <= detected_s < 6.0
    finally:
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=20) == 0
    assert not any(_pid_alive(p) for p in pids)


def test_up_without_restart_reports_a_hung_service_once(port, tmp_path):
    proc, out = _start_up(port, tmp_path, "--hang-timeout", "1")
    pid = _child_pid(out, "recorder")
    try:
        with _plain_client(port) as plain:
            wait_for(
                lambda: "lrognav/robot0/alive/recorder" in _tokens(plain), what="recorder token"
            )
        time.sleep(1.5)
        os.kill(pid, signal.SIGSTOP)
        out.wait_for("is hung", timeout_s=10)
        out.wait_for("not restarting (use --restart)")
        time.sleep(2.0)
        assert sum("is hung" in line for line in out.lines) == 1
        assert _pid_alive(pid)  # reported, left alone
    finally:
        os.kill(pid, signal.SIGCONT)
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=20) == 0
