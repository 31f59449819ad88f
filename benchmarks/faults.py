"""Fault matrix: SIGKILL and SIGSTOP each service mid-episode under ``lrognav up --restart``.

1. Episode stack (sim, perception, mapper, goal_predictor, planner, one launcher with
   ``restart=True``): first an episode with no fault (the baseline), then for each service and
   fault the same episode again with the fault injected at step ``--fault-step``. Recovery is
   the time from the signal until the episode steps on (two steps past the step at the fault)
   with a new process in place; the outcome is the episode's, next to the baseline's.
2. Kobuki (``lrognav up kobuki --restart`` on a virtual Kobuki this process owns, driven with
   ``cmd/vel`` at 20 Hz): SIGKILL / SIGSTOP of the bus side and of the serial owner, and the
   command stream itself stopping. Stop time is measured on the virtual Kobuki's wheels from the
   signal (from the last command for the stream stopping); recovery is the time until the base
   drives again under the same stream.

Run (the full matrix, about 10 min on the 2-core machine):
    MUJOCO_GL=egl .venv/bin/python benchmarks/faults.py
    .venv/bin/python benchmarks/faults.py --services planner --faults SIGKILL --kobuki-trials 5
The slow test ``tests/test_faults.py::test_full_fault_matrix`` runs the same matrix
(``pytest -m slow tests/test_faults.py``).
"""

from __future__ import annotations

import argparse
import io
import os
import signal
import socket
import statistics
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from lrognav import codec
from lrognav import messages as m
from lrognav.config import BusConfig
from lrognav.kobuki.virtual import VirtualKobuki, VirtualKobukiConfig
from lrognav.tools.demo import STACK, _wait_alive
from lrognav.tools.launcher import BACKOFF_RESET_S, Launcher, child_spec
from lrognav.topics import SIM_RESET, query_key, topic
from lrognav.transport.bus import Bus

FAULTS = {"SIGKILL": signal.SIGKILL, "SIGSTOP": signal.SIGSTOP}
ROBOT = "robot0"


@dataclass
class FaultRow:
    service: str
    fault: str
    stop_s: float | None  # base stop time after the fault; None where no base is involved
    recovery_s: float | None  # None: it never recovered
    outcome: str
    note: str = ""


class _Lines(io.TextIOBase):
    """The launcher's output, kept (and echoed with --verbose)."""

    def __init__(self, echo: bool) -> None:
        self.lines: list[str] = []
        self.echo = echo

    def write(self, s: str) -> int:
        for line in s.splitlines():
            self.lines.append(line)
            if self.echo:
                print(line, file=sys.stderr)
        return len(s)

    def has(self, needle: str, after: int = 0) -> bool:
        return any(needle in line for line in self.lines[after:])


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _fmt_s(value: float | None) -> str:
    if value is None:
        return "-"
    if value == float("inf"):
        return "never"
    return f"{value:.2f} s" if value >= 1 else f"{value * 1e3:.0f} ms"


def print_table(rows: list[FaultRow], out=sys.stdout) -> None:
    head = ("service", "fault", "base stop", "recovery", "episode outcome")
    body = [
        (
            r.service,
            r.fault,
            _fmt_s(r.stop_s),
            _fmt_s(r.recovery_s),
            r.outcome + (f" ({r.note})" if r.note else ""),
        )
        for r in rows
    ]
    widths = [max(len(h), *(len(b[i]) for b in body)) for i, h in enumerate(head)]
    line = "| " + " | ".join(h.ljust(w) for h, w in zip(head, widths, strict=True)) + " |"
    print(line, file=out)
    print("|" + "|".join("-" * (w + 2) for w in widths) + "|", file=out)
    for b in body:
        print(
            "| " + " | ".join(c.ljust(w) for c, w in zip(b, widths, strict=True)) + " |", file=out
        )
    out.flush()


# ---------------------------------------------------------------------------- episode stack


class _Episode:
    def __init__(self, bus: Bus) -> None:
        self.lock = threading.Lock()
        self.episode_id: str | None = None
        self.step = -1
        self.step_times: list[tuple[float, int]] = []
        self.status: m.EpisodeStatus | None = None
        self.ended = threading.Event()
        bus.subscribe(topic("episode/status"), self._on_status)

    def start(self, episode_id: str) -> None:
        with self.lock:
            self.episode_id = episode_id
            self.step = -1
            self.step_times = []
            self.status = None
            self.ended.clear()

    def _on_status(self, s: m.EpisodeStatus, _raw) -> None:
        with self.lock:
            if s.episode_id != self.episode_id:
                return
            self.status = s
            if s.step > self.step:
                self.step = s.step
                self.step_times.append((time.monotonic(), s.step))
        if s.phase == m.EpisodePhase.ENDED:
            self.ended.set()


def _outcome(s: m.EpisodeStatus | None) -> str:
    if s is None or s.outcome is None:
        return "did not end"
    return f"{s.outcome.value}, {s.step} steps, SPL {s.spl or 0.0:.2f}"


def _reset(bus: Bus, house: str, index: int) -> str:
    request = m.SimReset(house=house, episode_index=index)
    deadline = time.monotonic() + 30
    while True:
        replies = bus.get(query_key(ROBOT, SIM_RESET), codec.encode(request), timeout_s=120)
        if replies or time.monotonic() > deadline:
            break
        time.sleep(0.5)  # a sim just restarted may not answer yet
    if not replies or not replies[0][3]:
        reason = replies[0][1].decode(errors="replace") if replies else "no reply"
        raise RuntimeError(f"sim refused the reset: {reason}")
    reply = codec.decode(replies[0][1], m.SimResetReply)
    assert isinstance(reply, m.SimResetReply)
    return reply.episode_id


def run_episode_faults(
    cases: list[tuple[str, str]],
    *,
    house: str = "procedural:0",
    episode_index: int = 0,
    fault_step: int = 8,
    hang_timeout_s: float = 5.0,
    episode_timeout_s: float = 300.0,
    verbose: bool = False,
) -> list[FaultRow]:
    env = {
        "LROGNAV_SIM_HOUSE": house,
        "LROGNAV_SIM_AUTOSTART": "false",
        "LROGNAV_SIM_WIDTH": "160",
        "LROGNAV_SIM_HEIGHT": "120",
        "LROGNAV_SIM_MAX_STEPS": "300",
        "LROGNAV_GOAL_PREDICTOR_METHOD": "fbe",
        "LROGNAV_PERCEPTION_BACKEND": "gt",
        "LROGNAV_LOG_LEVEL": "WARNING",
    }
    specs = []
    for name in STACK:
        spec = child_spec(name)
        spec.env.update(env)
        specs.append(spec)
    listen = f"tcp/127.0.0.1:{_free_port()}"
    lines = _Lines(verbose)
    launcher = Launcher(
        specs, listen=(listen,), robot=ROBOT, restart=True, out=lines, hang_timeout_s=hang_timeout_s
    )
    thread = threading.Thread(target=launcher.run, name="launcher", daemon=True)
    thread.start()
    rows: list[FaultRow] = []
    try:
        with Bus(BusConfig(connect=(listen,), robot=ROBOT, connect_timeout_s=30)) as bus:
            _wait_alive(bus, ROBOT, STACK, 180)
            ep = _Episode(bus)
            ep.start(_reset(bus, house, episode_index))
            ep.ended.wait(episode_timeout_s)
            baseline = _outcome(ep.status)
            rows.append(FaultRow("(none)", "-", None, None, baseline, "baseline"))
            for service, fault in cases:
                row = _one_fault(
                    bus,
                    ep,
                    launcher,
                    lines,
                    service,
                    fault,
                    house,
                    episode_index,
                    fault_step,
                    episode_timeout_s,
                    baseline,
                )
                rows.append(row)
                # Every service back before the next case.
                _wait_alive(bus, ROBOT, STACK, 120)
    finally:
        launcher.stop()
        thread.join(60)
    return rows


def _one_fault(
    bus: Bus,
    ep: _Episode,
    launcher: Launcher,
    lines: _Lines,
    service: str,
    fault: str,
    house: str,
    episode_index: int,
    fault_step: int,
    timeout_s: float,
    baseline: str,
) -> FaultRow:
    child = next(c for c in launcher.children if c.spec.name == service)
    ep.start(_reset(bus, house, episode_index))
    deadline = time.monotonic() + timeout_s
    while ep.step < fault_step and not ep.ended.is_set():
        if time.monotonic() > deadline:
            return FaultRow(service, fault, None, None, "did not reach the fault step")
        time.sleep(0.01)
    proc = child.proc
    assert proc is not None
    old_pid = proc.pid
    with ep.lock:
        step_at_fault = ep.step
    mark = len(lines.lines)
    t_fault = time.monotonic()
    os.kill(old_pid, FAULTS[fault])
    recovery_s = None
    note = []
    # A restarted sim resumes the episode at the step it was killed in (its state file, which
    # `lrognav up --restart` gives it), so every service's row reads the same way.
    while time.monotonic() < deadline:
        with ep.lock:
            progressed = [t for t, s in ep.step_times if t > t_fault and s >= step_at_fault + 2]
        replaced = child.proc is not None and child.proc.pid != old_pid
        if progressed and replaced:
            recovery_s = progressed[0] - t_fault
            break
        if ep.ended.is_set() and not replaced:
            break  # ended before the service came back (it was not needed any more)
        time.sleep(0.01)
    ep.ended.wait(max(0.0, deadline - time.monotonic()))
    if lines.has(f"{service} (pid {old_pid}", mark) and lines.has("is hung", mark):
        note.append("hang detected")
    others = [
        ln
        for ln in lines.lines[mark:]
        if "restarting in" in ln and not ln.startswith(f"[up] {service} ")
    ]
    if others:
        note.append("also restarted: " + ", ".join(sorted({ln.split()[1] for ln in others})))
    outcome = _outcome(ep.status)
    if outcome != baseline:
        note.append("differs from the baseline")
    return FaultRow(service, fault, None, recovery_s, outcome, "; ".join(note))


# ---------------------------------------------------------------------------- kobuki


def _owner_pid(pid: int) -> int | None:
    """The serial owner: the bus-side process's child (any of its threads may have forked it)."""
    try:
        tasks = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return None
    for tid in tasks:
        try:
            children = Path(f"/proc/{pid}/task/{tid}/children").read_text().split()
        except OSError:
            continue
        if children:
            return int(children[-1])
    return None


class _Commander:
    def __init__(self, bus: Bus) -> None:
        self.pub = bus.publisher(topic("cmd/vel"))
        self.on = threading.Event()
        self.last_put_s = 0.0
        self._quit = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self) -> None:
        while not self._quit.is_set():
            if self.on.is_set():
                self.pub.put(m.VelocityCommand(linear_mps=0.2, angular_radps=0.0))
                self.last_put_s = time.monotonic()
            time.sleep(0.05)

    def close(self) -> None:
        self._quit.set()
        self._t.join()


def run_kobuki_faults(
    trials: int = 3, *, hang_timeout_s: float = 5.0, verbose: bool = False
) -> tuple[list[FaultRow], dict[str, list[float]]]:
    """Rows with the median stop time, and every stop time per case."""
    tmp = tempfile.mkdtemp(prefix="lrognav-faults-")
    link = os.path.join(tmp, "ttyKOBUKI")
    listen = f"tcp/127.0.0.1:{_free_port()}"
    lines = _Lines(verbose)
    spec = child_spec("kobuki")
    spec.env.update({"LROGNAV_KOBUKI_DEVICE": link})
    samples: dict[str, list[float]] = {}
    recoveries: dict[str, list[float]] = {}
    cases = [
        ("kobuki", "SIGKILL"),
        ("kobuki", "SIGSTOP"),
        ("kobuki serial owner", "SIGKILL"),
        ("kobuki serial owner", "SIGSTOP"),
        ("cmd/vel source", "stops"),
    ]
    with VirtualKobuki(VirtualKobukiConfig(symlink_path=link)) as vk:
        launcher = Launcher(
            [spec],
            listen=(listen,),
            robot=ROBOT,
            restart=True,
            out=lines,
            hang_timeout_s=hang_timeout_s,
        )
        thread = threading.Thread(target=launcher.run, name="launcher", daemon=True)
        thread.start()
        try:
            with Bus(BusConfig(connect=(listen,), robot=ROBOT, connect_timeout_s=30)) as bus:
                cmd = _Commander(bus)
                child = launcher.children[0]
                try:
                    for _ in range(trials):
                        for case in cases:
                            stop_s, rec_s = _kobuki_case(vk, cmd, child, bus, *case)
                            key = f"{case[0]}|{case[1]}"
                            samples.setdefault(key, []).append(stop_s)
                            recoveries.setdefault(key, []).append(rec_s)
                finally:
                    cmd.on.clear()
                    cmd.close()
        finally:
            launcher.stop()
            thread.join(60)
    rows = []
    for key, stops in samples.items():
        service, fault = key.split("|")
        rec = [r for r in recoveries[key] if r is not None]
        finite = [r for r in rec if r != float("inf")]
        rows.append(
            FaultRow(
                service,
                fault,
                statistics.median(stops),
                (statistics.median(finite) if finite else None)
                if len(finite) == len(rec)
                else float("inf"),
                "drives again" if len(finite) == len(rec) else "did not drive again",
                f"stop max {_fmt_s(max(stops))} over {len(stops)}",
            )
        )
    return rows, samples


def _kobuki_case(vk, cmd: _Commander, child, bus: Bus, service: str, fault: str):
    # Steady driving under a running bridge first.
    cmd.on.set()
    end = time.monotonic() + 60
    while not (vk.moving and child.proc is not None and _owner_pid(child.proc.pid)):
        if time.monotonic() > end:
            raise RuntimeError("the base never moved under the bridge")
        time.sleep(0.02)
    time.sleep(1.0)
    if service == "kobuki":
        # Past the launcher's backoff reset, so each case measures a first restart (1 s), not
        # the backoff grown by the previous cases.
        time.sleep(max(0.0, child.started_s + BACKOFF_RESET_S + 0.5 - time.monotonic()))
    pid = child.proc.pid
    if fault == "stops":
        cmd.on.clear()
        time.sleep(0.06)
        t_fault = cmd.last_put_s
    else:
        target = pid if service == "kobuki" else _owner_pid(pid)
        assert target is not None
        t_fault = time.monotonic()
        os.kill(target, FAULTS[fault])
    if not vk.wait_for(lambda v: not v.moving, 5.0):
        stop_s = float("inf")
    else:
        stop_s = (vk.last_stop_s or t_fault) - t_fault
    if fault == "SIGSTOP" and service == "kobuki":
        pass  # left stopped: the launcher must find it hung, kill and restart it
    cmd.on.set()
    # Recovered: moving again (for a hung bus side only once the launcher replaced it).
    end = time.monotonic() + 60
    rec_s = float("inf")
    while time.monotonic() < end:
        replaced = child.proc is not None and child.proc.pid != pid
        if vk.moving and (replaced or service != "kobuki"):
            rec_s = time.monotonic() - t_fault
            break
        time.sleep(0.01)
    if fault == "stops":
        rec_s = None  # nothing failed: the stream simply resumes
    return stop_s, rec_s


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--services", default=",".join(STACK), help="episode-stack services to fault")
    ap.add_argument("--faults", default="SIGKILL,SIGSTOP")
    ap.add_argument("--kobuki-trials", type=int, default=3, help="0 skips the Kobuki part")
    ap.add_argument("--hang-timeout", type=float, default=5.0, help="lrognav up --hang-timeout, s")
    ap.add_argument("--fault-step", type=int, default=8)
    ap.add_argument("--verbose", action="store_true", help="echo the launcher's output")
    args = ap.parse_args(argv)
    os.environ.setdefault("MUJOCO_GL", "egl")
    rows: list[FaultRow] = []
    services = [s for s in args.services.split(",") if s]
    faults = [f for f in args.faults.split(",") if f]
    if services:
        rows += run_episode_faults(
            [(s, f) for s in services for f in faults],
            hang_timeout_s=args.hang_timeout,
            fault_step=args.fault_step,
            verbose=args.verbose,
        )
    samples: dict[str, list[float]] = {}
    if args.kobuki_trials > 0:
        krows, samples = run_kobuki_faults(
            args.kobuki_trials, hang_timeout_s=args.hang_timeout, verbose=args.verbose
        )
        rows += krows
    print_table(rows)
    for key, stops in samples.items():
        print(f"{key.replace('|', ' ')}: stop times {', '.join(_fmt_s(s) for s in stops)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
