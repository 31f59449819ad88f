"""``lrognav up``: hosts the router, runs services, reports a crash, leaves nothing behind."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time

import zenoh

from tests.bus.helpers import ROOT, LineReader, endpoint, wait_for


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A zombie still answers kill(0); it is gone for our purposes once reaped or defunct.
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"
    except FileNotFoundError:
        return False


def _plain_client(port: int) -> zenoh.Session:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/endpoints", json.dumps([endpoint(port)]))
    return zenoh.open(conf)


def _tokens(session: zenoh.Session) -> set[str]:
    return {str(r.ok.key_expr) for r in session.liveliness().get("lrognav/**", timeout=1.0) if r.ok}


def _start_up(port: int, tmp_path, *extra: str) -> tuple[subprocess.Popen, LineReader]:
    env = {
        **os.environ,
        "PYTHONUNBUFFERED": "1",
        "LROGNAV_RECORDER_PATH": str(tmp_path / "rec.mcap"),
    }
    proc = subprocess.Popen(
        [sys.executable, "-m", "lrognav.cli", "up", "recorder", "--listen", endpoint(port), *extra],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    return proc, LineReader(proc.stdout)


def _child_pid(out: LineReader, name: str, after: int = 0) -> int:
    deadline = time.monotonic() + 15
    while time.monotonic() < deadline:
        pids = [
            int(m.group(1))
            for line in out.lines
            if (m := re.search(rf"started {name} \(pid (\d+)\)", line))
        ]
        if len(pids) > after:
            return pids[after]
        time.sleep(0.05)
    raise AssertionError(out.text())


def test_up_hosts_router_reports_a_crash_and_stops_everything(port, tmp_path):
    proc, out = _start_up(port, tmp_path)
    try:
        out.wait_for("router listening")
        pid = _child_pid(out, "recorder")
        with _plain_client(port) as plain:
            wait_for(
                lambda: "lrognav/robot0/alive/recorder" in _tokens(plain), what="recorder token"
            )
        out.wait_for("[recorder]")  # child logs come back prefixed
        os.kill(pid, signal.SIGKILL)
        out.wait_for("recorder killed by SIGKILL; not restarting")
        assert proc.poll() is None
    finally:
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=20) == 0
    assert not _pid_alive(pid)


def test_up_restarts_a_dead_service_and_ctrl_c_leaves_no_process(port, tmp_path):
    proc, out = _start_up(port, tmp_path, "--restart")
    pids = []
    try:
        pids.append(_child_pid(out, "recorder"))
        with _plain_client(port) as plain:
            wait_for(
                lambda: "lrognav/robot0/alive/recorder" in _tokens(plain), what="recorder token"
            )
            os.kill(pids[0], signal.SIGKILL)
            out.wait_for("restarting in")
            pids.append(_child_pid(out, "recorder", after=1))
            wait_for(lambda: _pid_alive(pids[1]), what="restarted child")
            wait_for(
                lambda: "lrognav/robot0/alive/recorder" in _tokens(plain),
                timeout_s=15,
                what="token back",
            )
    finally:
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=20) == 0
    out.wait_for("stopped 1 process")
    assert not any(_pid_alive(p) for p in pids)
    assert (tmp_path / "rec.mcap").stat().st_size > 0  # the recorder closed its file on SIGTERM


def test_up_rejects_unknown_services(port):
    res = subprocess.run(
        [sys.executable, "-m", "lrognav.cli", "up", "teleporter", "--listen", endpoint(port)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 2
    assert "unknown service 'teleporter'" in res.stderr and "recorder" in res.stderr


def test_up_with_a_bad_listen_endpoint_is_one_clear_line(port):
    import socket

    def up(listen: str) -> subprocess.CompletedProcess:
        return subprocess.run(
            [sys.executable, "-m", "lrognav.cli", "up", "--listen", listen, "--duration", "2"],
            cwd=ROOT, capture_output=True, text=True, timeout=60,
        )  # fmt: skip

    malformed = up("foo")
    assert malformed.returncode == 2 and "Traceback" not in malformed.stderr
    assert "endpoint 'foo' is not of the form tcp/HOST:PORT" in malformed.stderr
    with socket.socket() as busy:  # a port someone else already listens on
        busy.bind(("127.0.0.1", port))
        busy.listen()
        taken = up(endpoint(port))
    assert taken.returncode == 2 and "Traceback" not in taken.stderr
    assert "listening there" in taken.stderr and "router up" not in taken.stderr


def test_up_piped_into_head_keeps_its_services_running(port):
    """`lrognav up | head`: the reader leaves after one line; the launcher keeps its services
    up (draining their output unprinted) and ends cleanly, no broken-pipe traceback."""
    cmd = (
        f"{sys.executable} -m lrognav.cli up recorder monitor --listen {endpoint(port)}"
        " --duration 8 | head -n 1"
    )
    proc = subprocess.Popen(
        ["bash", "-c", f"set -o pipefail; {cmd}; echo rc=$? >&2"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    time.sleep(5)  # head has long gone; the monitor prints every 5 s into the broken pipe
    with _plain_client(port) as session:
        alive = _tokens(session)
    out, err = proc.communicate(timeout=60)
    assert "lrognav/robot0/alive/recorder" in alive, alive
    assert "Traceback" not in err and "BrokenPipe" not in err, err[-2000:]
    assert len(out.splitlines()) == 1 and "rc=0" in err
