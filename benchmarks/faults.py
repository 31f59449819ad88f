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
3. Hostile messages on the episode stack (issue 26), each from a plain Zenoh session: a
   schema-valid ``SemanticMapDelta`` of another layout and a keyframe stamped ``2**63``, once
   each mid-episode on ``map/delta`` (that episode and the next must end; the refusal counted),
   and decompression bombs of 0.35-0.97 MB on the mapper's and perception's inputs (refused and
   counted; every service's peak resident set, VmHWM, before and after).
4. The robot profile (``lrognav demo --base virtual-kobuki``'s services under ``lrognav up
   --restart``): the camera and perception SIGKILLed and SIGSTOPped mid-episode. Base stop is
   from the signal until the base's odometry stands still; recovery until it drives again with
   a new process; the mapper's frames skipped for old labels are noted.
5. ``benchmarks/burst.py``: a 640x480 burst at 88 Hz for 10 s through the free-running stack and
   the recorder; every hop's counters (its own table).

Run (the full matrix, about 15 min on the 2-core machine):
    MUJOCO_GL=egl .venv/bin/python benchmarks/faults.py
    .venv/bin/python benchmarks/faults.py --services planner --faults SIGKILL --kobuki-trials 5
    .venv/bin/python benchmarks/faults.py --services '' --kobuki-trials 0 --no-burst  # 3 and 4
    .venv/bin/python benchmarks/faults.py --kobuki-only --kobuki-trials 5  # 2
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

import zenoh

from lrognav import codec
from lrognav import messages as m
from lrognav.config import BusConfig
from lrognav.kobuki.virtual import VirtualKobuki, VirtualKobukiConfig
from lrognav.tools.demo import ROBOT_STACK, STACK, DemoConfig, _robot_env, _wait_alive
from lrognav.tools.launcher import BACKOFF_RESET_S, Launcher, child_spec
from lrognav.topics import SIM_RESET, query_key, topic
from lrognav.transport.bus import Bus
from lrognav.transport.service import fetch_stats

# The hostile payloads are the tests' (tests/contract/bombs.py), the burst is benchmarks/burst.py:
# the repository root on the path when this runs as a script.
ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
from benchmarks.burst import memory_mb, print_result, run_burst  # noqa: E402
from tests.contract.bombs import ENCODINGS, GOLDEN_DELTA, frame_bombs, future_keyframe  # noqa: E402

FAULTS = {"SIGKILL": signal.SIGKILL, "SIGSTOP": signal.SIGSTOP}
ROBOT = "robot0"
# The robot profile's faults: the episode of tests/services/test_robot_profile.py, faulted once the
# base drives past this step.
ROBOT_CASES = (
    ("camera", "SIGKILL"),
    ("camera", "SIGSTOP"),
    ("perception", "SIGKILL"),
    ("perception", "SIGSTOP"),
)
ROBOT_EPISODE = 6
ROBOT_FAULT_STEP = 15
STILL = 1e-3  # m/s, rad/s: the wheels stand still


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
    hostile: bool = False,
) -> list[FaultRow]:
    """The baseline and each (service, fault) case; with ``hostile``, then the poisoned deltas
    and the decompression bombs."""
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
            if hostile:
                with _plain_session(listen) as plain:
                    for what, payload in (
                        ("delta of another layout", GOLDEN_DELTA.read_bytes()),
                        ("keyframe stamped 2**63", future_keyframe()),
                    ):
                        rows.append(
                            _poisoned_delta(
                                bus, ep, plain, what, payload, house, episode_index, fault_step,
                                episode_timeout_s,
                            )
                        )  # fmt: skip
                    rows += _bombs(bus, ep, plain, house, episode_index, episode_timeout_s)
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


# ---------------------------------------------------------------------------- hostile messages


def _plain_session(endpoint: str) -> zenoh.Session:
    """A plain Zenoh client, as an operator's script would open one (no lrognav)."""
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/endpoints", f'["{endpoint}"]')
    return zenoh.open(conf)


def _in_counters(bus: Bus, key: str) -> dict[str, m.TopicCounters]:
    """Each service's counters of its subscription to ``key``."""
    out = {}
    for s in fetch_stats(bus, ROBOT, timeout_s=5.0):
        for t in s.topics:
            if t.key == key and t.direction == m.Direction.IN:
                out[s.service] = t
    return out


def _skipped_frames(bus: Bus) -> int:
    """The mapper's dropped sensor/rgbd (queue and old labels), asked until it answers."""
    key = topic("sensor/rgbd").key(ROBOT)
    for _ in range(5):  # a reply can time out on a loaded machine
        counters = _in_counters(bus, key).get("mapper")
        if counters is not None:
            return counters.dropped
    raise RuntimeError("the mapper does not answer its stats")


def _run_to_end(bus: Bus, ep: _Episode, house: str, index: int, timeout_s: float) -> str:
    ep.start(_reset(bus, house, index))
    ep.ended.wait(timeout_s)
    return _outcome(ep.status)


def _poisoned_delta(
    bus: Bus,
    ep: _Episode,
    plain: zenoh.Session,
    what: str,
    payload: bytes,
    house: str,
    episode_index: int,
    fault_step: int,
    timeout_s: float,
) -> FaultRow:
    """``payload`` once on map/delta at ``fault_step``; recovery is until the episode steps on
    (two steps past the step at the put), then that episode and the next must end."""
    key = topic("map/delta").key(ROBOT)
    before = _in_counters(bus, key)
    ep.start(_reset(bus, house, episode_index))
    deadline = time.monotonic() + timeout_s
    while ep.step < fault_step and not ep.ended.is_set() and time.monotonic() < deadline:
        time.sleep(0.01)
    with ep.lock:
        step_at = ep.step
    t_put = time.monotonic()
    plain.put(key, payload, encoding=zenoh.Encoding(codec.encoding_of(m.SemanticMapDelta)))
    recovery_s = None
    while time.monotonic() < deadline:
        with ep.lock:
            progressed = [t for t, s in ep.step_times if t > t_put and s >= step_at + 2]
        if progressed:
            recovery_s = progressed[0] - t_put
            break
        if ep.ended.is_set():
            break
        time.sleep(0.01)
    ep.ended.wait(max(0.0, deadline - time.monotonic()))
    outcome = _outcome(ep.status)
    after_first = _in_counters(bus, key)
    nxt = _run_to_end(bus, ep, house, episode_index, timeout_s)
    counted = [
        f"{s} +{c.handler_errors - before[s].handler_errors} handler errors, "
        f"+{c.dropped - before[s].dropped} dropped"
        for s, c in sorted(after_first.items())
        if s in before
    ]
    # A keyframe of another map stamp is a map of its own, not an error: the mapper's next
    # delta is then a gap, and the receivers take the mapper's keyframe (a resync).
    return FaultRow(
        "map/delta",
        f"{what} ({len(payload) / 1e3:.1f} kB), once",
        None,
        recovery_s,
        f"{outcome}; next episode {nxt}",
        "counted: " + "; ".join(counted),
    )


def _bombs(
    bus: Bus, ep: _Episode, plain: zenoh.Session, house: str, index: int, timeout_s: float
) -> list[FaultRow]:
    """Decompression bombs on sensor/rgbd and perception/semantic (the mapper's inputs) and on
    sim/semantic (perception gt's), one at a time; a row per service that received them, with
    its refusals and its peak resident set (VmHWM) before and after, then one episode."""
    bombs = frame_bombs() + [b for b in frame_bombs("sim/semantic") if b[0] == "sim/semantic"]
    keys = {name: topic(name).key(ROBOT) for name in ENCODINGS}
    pids = {s.service: s.pid for s in fetch_stats(bus, ROBOT, timeout_s=5.0)}
    mem_before = {n: memory_mb(pid) for n, pid in pids.items()}
    counters_before = {name: _in_counters(bus, key) for name, key in keys.items()}
    pubs = {
        name: plain.declare_publisher(
            key,
            encoding=zenoh.Encoding(ENCODINGS[name]),
            congestion_control=zenoh.CongestionControl.BLOCK,  # Zenoh may drop 1 MB
        )
        for name, key in keys.items()
    }

    def taken(name: str) -> int:
        """Samples of ``name`` received and done with (handled, dropped, refused or bad)."""
        return sum(
            c.handled + c.dropped + c.refused + c.decode_errors
            for c in _in_counters(bus, keys[name]).values()
        )

    sent: dict[str, int] = {}
    for name, _what, payload in bombs:
        done = taken(name) + len(counters_before[name])  # each subscriber takes it
        for _attempt in range(3):  # a put can be lost on a loaded machine: send it again
            pubs[name].put(payload)
            sent[name] = sent.get(name, 0) + 1
            end = time.monotonic() + 20
            while taken(name) < done and time.monotonic() < end:
                time.sleep(0.1)
            if taken(name) >= done:
                break
    for pub in pubs.values():
        pub.undeclare()
    mem_after = {n: memory_mb(pid) for n, pid in pids.items() if Path(f"/proc/{pid}").exists()}
    counters_after = {name: _in_counters(bus, key) for name, key in keys.items()}
    nxt = _run_to_end(bus, ep, house, index, timeout_s)
    rows = []
    for service in sorted(pids):
        got = refused = 0
        sizes = []
        for name in keys:
            a, b = counters_after[name].get(service), counters_before[name].get(service)
            if a is not None and b is not None and a.messages > b.messages:
                got += a.messages - b.messages
                refused += a.refused - b.refused
                sizes += [len(p) for n, _, p in bombs if n == name]
        if not got:
            continue
        b_mb, a_mb = mem_before[service], mem_after.get(service)
        growth = (
            f"VmHWM {b_mb['VmHWM']:.0f} -> {a_mb['VmHWM']:.0f} MB "
            f"({a_mb['VmHWM'] - b_mb['VmHWM']:+.0f}), VmRSS {b_mb['VmRSS']:.0f} -> "
            f"{a_mb['VmRSS']:.0f} MB"
            if a_mb is not None
            else "the process is gone"
        )
        rows.append(
            FaultRow(
                service,
                f"{got} bombs of {min(sizes) / 1e6:.2f}-{max(sizes) / 1e6:.2f} MB (zlib, PNG)",
                None,
                None,
                f"refused {refused} of {got}; next episode {nxt}",
                growth,
            )
        )
    return rows


# ---------------------------------------------------------------------------- robot profile


class _RobotWatch:
    def __init__(self, bus: Bus) -> None:
        self.lock = threading.Lock()
        self.odom: list[tuple[float, bool]] = []  # (arrival, moving)
        self.status: m.EpisodeStatus | None = None
        self.episode_id: str | None = None
        self.ended = threading.Event()
        bus.subscribe(topic("sensor/odom"), self._on_odom)
        bus.subscribe(topic("episode/status"), self._on_status)

    def start(self, episode_id: str) -> None:
        with self.lock:
            self.episode_id = episode_id
            self.status = None
            self.ended.clear()

    def _on_odom(self, o: m.Odometry, _raw) -> None:
        moving = abs(o.linear_mps) > STILL or abs(o.angular_radps) > STILL
        with self.lock:
            self.odom.append((time.monotonic(), moving))

    def _on_status(self, s: m.EpisodeStatus, _raw) -> None:
        with self.lock:
            if s.episode_id != self.episode_id:
                return
            self.status = s
        if s.phase == m.EpisodePhase.ENDED:
            self.ended.set()

    def step(self) -> int:
        with self.lock:
            return self.status.step if self.status is not None else -1

    def moving_after(self, t0: float) -> float | None:
        """The first odometry after ``t0`` that moves."""
        with self.lock:
            return next((t for t, moving in self.odom if t > t0 and moving), None)

    def stopped_at(self, t0: float, t1: float, hold_s: float = 0.3) -> float | None:
        """Start of the first run of standing-still odometry after ``t0`` that lasts
        ``hold_s`` (or reaches ``t1``, when the base drives again)."""
        with self.lock:
            after = [(t, mv) for t, mv in self.odom if t0 < t <= t1]
        run = None
        for t, moving in after:
            if moving:
                run = None
                continue
            run = t if run is None else run
            if t - run >= hold_s:
                return run
        return run


def _reset_robot(bus: Bus, index: int) -> str:
    request = m.SimReset(house="procedural:0", episode_index=index)
    deadline = time.monotonic() + 60
    while True:  # the camera anchors the episode at the first odometry: ask until it has
        replies = bus.get(query_key(ROBOT, SIM_RESET), codec.encode(request), timeout_s=60)
        if (replies and replies[0][3]) or time.monotonic() > deadline:
            break
        time.sleep(0.5)
    if not replies or not replies[0][3]:
        reason = replies[0][1].decode(errors="replace") if replies else "no reply"
        raise RuntimeError(f"the camera refused the reset: {reason}")
    reply = codec.decode(replies[0][1], m.SimResetReply)
    assert isinstance(reply, m.SimResetReply)
    return reply.episode_id


def run_robot_faults(
    cases: tuple[tuple[str, str], ...] = ROBOT_CASES,
    *,
    hang_timeout_s: float = 5.0,
    episode_timeout_s: float = 180.0,
    verbose: bool = False,
) -> list[FaultRow]:
    env = {
        **_robot_env(DemoConfig(house="procedural:0", max_steps=450)),
        "LROGNAV_PERCEPTION_BACKEND": "gt",
        "LROGNAV_GOAL_PREDICTOR_METHOD": "fbe",
        "LROGNAV_LOG_LEVEL": "WARNING",
    }
    specs = []
    for name in ROBOT_STACK:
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
            _wait_alive(bus, ROBOT, ROBOT_STACK, 180)
            watch = _RobotWatch(bus)
            watch.start(_reset_robot(bus, ROBOT_EPISODE))
            watch.ended.wait(episode_timeout_s)
            baseline = _outcome(watch.status)
            rows.append(FaultRow("(robot profile)", "-", None, None, baseline, "baseline"))
            for service, fault in cases:
                rows.append(
                    _robot_case(bus, watch, launcher, lines, service, fault, episode_timeout_s)
                )
                _wait_alive(bus, ROBOT, ROBOT_STACK, 120)
    finally:
        launcher.stop()
        thread.join(60)
    return rows


def _robot_case(
    bus: Bus,
    watch: _RobotWatch,
    launcher: Launcher,
    lines: _Lines,
    service: str,
    fault: str,
    timeout_s: float,
) -> FaultRow:
    child = next(c for c in launcher.children if c.spec.name == service)
    early = []  # episodes that ended before the fault step, with nothing faulted
    for _attempt in range(3):
        watch.start(_reset_robot(bus, ROBOT_EPISODE))
        deadline = time.monotonic() + timeout_s
        while watch.step() < ROBOT_FAULT_STEP and not watch.ended.is_set():
            if time.monotonic() > deadline:
                return FaultRow(service, fault, None, None, "did not reach the fault step")
            time.sleep(0.05)
        if not watch.ended.is_set():
            break
        early.append(_outcome(watch.status))
    else:
        return FaultRow(
            service, fault, None, None, "ended before the fault step: " + "; ".join(early)
        )
    skipped_before = _skipped_frames(bus)
    proc = child.proc
    assert proc is not None
    old_pid, step_at = proc.pid, watch.step()
    mark = len(lines.lines)
    t_fault = time.monotonic()
    os.kill(old_pid, FAULTS[fault])
    # Recovered: the base drives again after it stopped and after the new process started.
    recovery_s = t_stop = replaced_at = None
    while time.monotonic() < deadline and not watch.ended.is_set():
        now = time.monotonic()
        if replaced_at is None and child.proc is not None and child.proc.pid != old_pid:
            replaced_at = now
        if t_stop is None:
            t_stop = watch.stopped_at(t_fault, now)
            if t_stop is not None and now - t_stop < 0.3:
                t_stop = None  # a still run not yet long enough to call a stop
        if t_stop is not None and replaced_at is not None:
            t_drive = watch.moving_after(max(t_stop, replaced_at))
            if t_drive is not None:
                recovery_s = t_drive - t_fault
                break
        time.sleep(0.02)
    if t_stop is None:
        t_stop = watch.stopped_at(t_fault, time.monotonic())
    stop_s = t_stop - t_fault if t_stop is not None else float("inf")
    # Frames the mapper skipped since the fault (old labels, or none), before the episode ends.
    skipped = _skipped_frames(bus) - skipped_before
    watch.ended.wait(max(0.0, deadline - time.monotonic()))
    note = [f"at step {step_at}"]
    if early:
        # Seen here: an episode of the robot profile started right after one ended can end
        # at step 2 with a STOP (stopped_outside); counted, then the episode is run again.
        note.append(f"{len(early)} episode(s) before it ended unfaulted ({'; '.join(early)})")
    if lines.has(f"{service} (pid {old_pid}", mark) and lines.has("is hung", mark):
        note.append("hang detected")
    resumed = [ln for ln in lines.lines[mark:] if "resumed episode" in ln]
    if resumed:
        note.append("camera resumed the episode")
    if skipped:
        note.append(f"mapper dropped {skipped} frames (old labels, queue)")
    others = [
        ln
        for ln in lines.lines[mark:]
        if "restarting in" in ln and not ln.startswith(f"[up] {service} ")
    ]
    if others:
        note.append("also restarted: " + ", ".join(sorted({ln.split()[1] for ln in others})))
    return FaultRow(
        f"{service} (robot)", fault, stop_s, recovery_s, _outcome(watch.status), "; ".join(note)
    )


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
    ap.add_argument(
        "--no-hostile", action="store_true", help="skip the poisoned deltas and the bombs"
    )
    ap.add_argument(
        "--robot-services", default="camera,perception", help="robot-profile services to fault"
    )
    ap.add_argument("--no-burst", action="store_true", help="skip benchmarks/burst.py")
    ap.add_argument(
        "--kobuki-only", action="store_true", help="the Kobuki part alone (its stop times)"
    )
    ap.add_argument("--verbose", action="store_true", help="echo the launcher's output")
    args = ap.parse_args(argv)
    os.environ.setdefault("MUJOCO_GL", "egl")
    if args.kobuki_only:
        args.services, args.robot_services = "", ""
        args.no_hostile = args.no_burst = True
    rows: list[FaultRow] = []
    services = [s for s in args.services.split(",") if s]
    faults = [f for f in args.faults.split(",") if f]
    if services or not args.no_hostile:
        rows += run_episode_faults(
            [(s, f) for s in services for f in faults],
            hang_timeout_s=args.hang_timeout,
            fault_step=args.fault_step,
            verbose=args.verbose,
            hostile=not args.no_hostile,
        )
    robot = [s for s in args.robot_services.split(",") if s]
    if robot:
        rows += run_robot_faults(
            tuple((s, f) for s in robot for f in faults),
            hang_timeout_s=args.hang_timeout,
            verbose=args.verbose,
        )
    samples: dict[str, list[float]] = {}
    if args.kobuki_trials > 0:
        krows, samples = run_kobuki_faults(
            args.kobuki_trials, hang_timeout_s=args.hang_timeout, verbose=args.verbose
        )
        rows += krows
    burst = None if args.no_burst else run_burst(verbose=args.verbose)
    if burst is not None:
        transport = ", ".join(
            f"{h.service} {h.key.split('/', 2)[-1] if h.service != 'recorder' else 'all'} "
            f"{h.transport_dropped}"
            for h in burst.hops
            if h.transport_dropped
        )
        rows.append(
            FaultRow(
                "sensor/rgbd",
                f"640x480 burst, {burst.rate_hz:.0f} Hz for {burst.duration_s:.0f} s",
                None,
                None,
                "received = handled + drops and sent = received + transport dropped at "
                f"{sum(h.counted and h.delivered_or_counted for h in burst.hops)} of "
                f"{len(burst.hops)} hops",
                f"transport dropped: {transport or 'none'}",
            )
        )
    print_table(rows)
    for key, stops in samples.items():
        print(f"{key.replace('|', ' ')}: stop times {', '.join(_fmt_s(s) for s in stops)}")
    if burst is not None:
        print()
        print_result(burst)
    return 0


if __name__ == "__main__":
    sys.exit(main())
