"""``lrognav up --restart`` finds a service that is alive but hung (SIGSTOP), kills it and
restarts it; without ``--restart`` it reports it once."""

from __future__ import annotations

import contextlib
import os
import signal
import threading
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


def test_a_service_stopped_while_busy_is_found_hung_within_two_timeouts(port, tmp_path):
    """A service that used CPU up to the moment it was stopped is not "busy" for long: busy means
    its CPU time still grows. (Before, the CPU it used between its last answer and the stop
    counted as busy for the whole 120 s grace of a sim compiling a house.)"""
    proc, out = _start_up(port, tmp_path, "--restart", "--hang-timeout", "2")
    pid = _child_pid(out, "recorder")
    flooding = threading.Event()
    try:
        with _plain_client(port) as plain:
            wait_for(
                lambda: "lrognav/robot0/alive/recorder" in _tokens(plain), what="recorder token"
            )
            pub = plain.declare_publisher("lrognav/robot0/test/flood")
            payload = bytes(1024 * 1024)

            def flood() -> None:  # keeps the recorder writing, so its CPU time grows
                while not flooding.is_set():
                    pub.put(payload)
                    time.sleep(0.001)

            threading.Thread(target=flood, daemon=True).start()
            cpu0 = _cpu_s(pid)
            time.sleep(2.0)
            assert _cpu_s(pid) - cpu0 > 0.6, "the flood did not keep the recorder busy"
            t0 = time.monotonic()
            os.kill(pid, signal.SIGSTOP)
            line = out.wait_for("is hung", timeout_s=20)
            detected_s = time.monotonic() - t0
            print(f"busy-then-stopped recorder detected after {detected_s:.1f} s: {line}")
            assert f"pid {pid}" in line
            # one timeout to its first verdict (busy: it worked since its last answer), one more
            # to see its CPU time stand still, plus up to a probe period
            assert detected_s < 8.0
            flooding.set()
    finally:
        flooding.set()
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGCONT)
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=20) == 0


def _cpu_s(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
