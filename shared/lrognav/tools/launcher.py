"""Single-machine launch: host the Zenoh router, run services as children, stop them all cleanly.

Consumes service names (``services/<name>`` packages, plus ``monitor``); produces child
processes that connect to the router this process hosts, their logs prefixed with their names,
a report when one dies (and a restart with ``restart=True``), and a shutdown that leaves no
process behind: SIGTERM to each child's process group, SIGKILL after a grace period, and
``PR_SET_PDEATHSIG`` so children die with the launcher even if it is killed outright.

A child that is alive but hung (stopped, deadlocked, stuck in a loop that never lets Zenoh's
threads run) is found through its stats queryable: every ``PROBE_PERIOD_S`` the launcher asks
``lrognav/<robot>/stats/*`` once and notes which child pids answered. A child that has answered
at least once (so a slow start never counts) and then answers nothing for ``hang_timeout_s``
(default 5 s, ``LROGNAV_UP_HANG_TIMEOUT_S``, ``lrognav up --hang-timeout``) is reported as hung;
with ``restart=True`` its process group is SIGKILLed (a stopped process takes no SIGTERM) and it
is restarted as a dead one would be; one whose CPU time keeps growing meanwhile is busy, not
hung (a sim compiling a large house on a loaded machine), and counts as hung only after
``BUSY_HANG_TIMEOUT_S``. Stats rather than liveliness: a token outlives a stopped
session by the router's lease (10 s), while a stats answer needs the process to run. Children
that never answer stats (``monitor``) are only watched for their exit. With ``restart=True``
the sim and the camera (the two that run episodes) also get a state file in a folder that lives
as long as the launcher (``LROGNAV_SIM_STATE_FILE``, ``LROGNAV_CAMERA_STATE_FILE``), so a
restarted one resumes its episode instead of forgetting it.

A stack can also stall with every service answering (a frame nobody acts on): the same probe's
counters show it, as frames published on ``sensor/rgbd`` while no ``cmd/*`` is published for
``stall_timeout_s`` (default 10 s, ``LROGNAV_UP_STALL_TIMEOUT_S``, 0 turns it off; the sim
resends an unanswered frame every 2 s, so frames flow through a lock-step stall too). That is
reported once, with the keys, and again when commands come back; nothing is restarted for it.
"""

from __future__ import annotations

import ctypes
import importlib.util
import itertools
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TextIO

from lrognav import codec
from lrognav.config import BusConfig
from lrognav.messages import Direction, ServiceStats
from lrognav.topics import stats_pattern, topic
from lrognav.transport.bus import Bus
from lrognav.transport.router import host_router

GRACE_S = 5.0
# The certificate the launcher's probe and a monitor connect with (`lrognav certs` makes it).
TLS_READER = "operator"
# A child that ran this long before dying restarts after 1 s again, not after the grown backoff.
BACKOFF_RESET_S = 10.0
PROBE_PERIOD_S = 1.0
DEFAULT_HANG_TIMEOUT_S = 5.0
# A child that stops answering while it keeps using CPU is busy, not hung (the sim compiling a
# house holds the interpreter's lock: on a loaded machine that is tens of seconds without a
# stats answer), up to this long; a stopped or deadlocked one uses next to none.
BUSY_HANG_TIMEOUT_S = 120.0
BUSY_CPU_S = 0.1  # CPU seconds since its last answer that make a silent child busy
DEFAULT_STALL_TIMEOUT_S = 10.0
FRAME_TOPICS = ("sensor/rgbd",)
COMMAND_TOPICS = ("cmd/action", "cmd/vel")
_COLORS = ("36", "33", "35", "32", "34", "31", "96", "93")
# The services that run episodes and resume them from a state file after a restart.
RESUMING = ("sim", "camera")


@dataclass
class ChildSpec:
    name: str
    argv: list[str]
    env: dict[str, str] = field(default_factory=dict)


def available_services() -> list[str]:
    """Service packages found in ``services/`` (those with a ``__main__``)."""
    spec = importlib.util.find_spec("services")
    if spec is None or not spec.submodule_search_locations:
        return []
    names = []
    for root in spec.submodule_search_locations:
        for path in sorted(Path(root).iterdir()):
            if (path / "__main__.py").is_file():
                names.append(path.name)
    return sorted(set(names))


def child_spec(name: str) -> ChildSpec:
    if name == "monitor":
        return ChildSpec(name, [sys.executable, "-m", "lrognav.tools.monitor", "--every", "5"])
    if name not in available_services():
        known = ", ".join([*available_services(), "monitor"])
        raise ValueError(f"unknown service {name!r}; available: {known}")
    return ChildSpec(name, [sys.executable, "-m", f"services.{name}"])


def _die_with_parent() -> None:
    # Linux: deliver SIGTERM to the child when the launcher dies, however it dies.
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except OSError:
        pass


class FlowWatch:
    """Frames flow and no command comes: a stall that hang detection cannot see.

    Fed every probe's :class:`ServiceStats`; compares the published-message counters of the
    frame and command topics with the last probe's, per process (a restarted one starts again
    from 0). :meth:`update` returns a line when a stall begins (frames published within the last
    ``timeout_s``, none of ``cmd/*`` for ``timeout_s`` since the first frame after the last
    command) and when a command comes again; None otherwise.
    """

    def __init__(self, robot: str, timeout_s: float) -> None:
        self.timeout_s = timeout_s
        self.frame_keys = {topic(t).key(robot) for t in FRAME_TOPICS}
        self.command_keys = {topic(t).key(robot) for t in COMMAND_TOPICS}
        self._seen: dict[tuple[int, str], int] = {}  # (pid, key) -> messages at the last probe
        self.frame_key: str | None = None  # the frame topic last seen flowing
        self.last_frame_s: float | None = None
        self.waiting_since_s: float | None = None  # first frame after the last command
        self.last_command: tuple[float, str] | None = None  # when, on which key
        self.stalled = False
        self.stalls = 0

    def update(self, stats: list[ServiceStats], now: float) -> str | None:
        command_key = None
        for s in stats:
            for t in s.topics:
                if t.direction != Direction.OUT or (
                    t.key not in self.frame_keys and t.key not in self.command_keys
                ):
                    continue
                grown = t.messages - self._seen.get((s.pid, t.key), 0)
                self._seen[(s.pid, t.key)] = t.messages
                if grown <= 0:
                    continue
                if t.key in self.command_keys:
                    command_key = t.key
                else:
                    self.frame_key, self.last_frame_s = t.key, now
        if command_key is not None:
            self.last_command = (now, command_key)
            self.waiting_since_s = None
            if self.stalled:
                self.stalled = False
                return f"commands flow again on {command_key}"
            return None
        if self.last_frame_s == now and self.waiting_since_s is None:
            self.waiting_since_s = now
        if (
            self.stalled
            or self.timeout_s <= 0
            or self.waiting_since_s is None
            or self.last_frame_s is None
            or now - self.last_frame_s > self.timeout_s  # frames stopped too (episode over)
            or now - self.waiting_since_s < self.timeout_s
        ):
            return None
        self.stalled = True
        self.stalls += 1
        if self.last_command is None:
            last = "none yet"
        else:
            last = f"last on {self.last_command[1]} {now - self.last_command[0]:.0f} s ago"
        return (
            f"stall: frames flow on {self.frame_key}, no cmd/* for "
            f"{now - self.waiting_since_s:.0f} s ({last}); see the services' handler errors "
            "and drops in `lrognav stats`"
        )


class _Child:
    def __init__(self, spec: ChildSpec, color: str) -> None:
        self.spec = spec
        self.color = color
        self.proc: subprocess.Popen[str] | None = None
        self.reader: threading.Thread | None = None
        self.restarts = 0
        self.quick_deaths = 0  # deaths in a row, each within BACKOFF_RESET_S of its start
        self.started_s = 0.0
        self.next_start_s = 0.0
        self.reported = False
        self.last_answer_s: float | None = None  # last stats answer from this process
        self.cpu_at_answer_s: float | None = None  # its CPU time then
        self.hung_reported = False
        # While silent: (when, CPU time) the last busy verdict was taken from, and the verdict.
        self.silent_cpu: tuple[float, float] | None = None
        self.silent_busy = False


class Launcher:
    """Run ``lrognav up``: ``Launcher(specs, router_listen).run()`` until SIGINT/SIGTERM."""

    def __init__(
        self,
        specs: list[ChildSpec],
        *,
        listen: tuple[str, ...],
        robot: str,
        restart: bool = False,
        host_router_here: bool = True,
        connect: tuple[str, ...] | None = None,
        out: TextIO | None = None,
        hang_timeout_s: float | None = None,
        tls_dir: Path | None = None,
        stall_timeout_s: float | None = None,
        restart_hint: str | None = "use --restart",
    ) -> None:
        self.listen = listen
        self.robot = robot
        self.restart = restart
        self.host_router_here = host_router_here
        self.out = out or sys.stdout
        # Said when a child dies or hangs without restart=True: how the caller's user asks for one
        # (None for a caller that has no such option, `lrognav demo`).
        self._not_restarting = "not restarting" + (f" ({restart_hint})" if restart_hint else "")
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._probe_stop = threading.Event()
        colors = itertools.cycle(_COLORS)
        self.children = [_Child(s, next(colors)) for s in specs]
        # Children connect where the router listens (0.0.0.0 is not a connectable address).
        connect = connect or tuple(ep.replace("0.0.0.0", "127.0.0.1") for ep in listen)
        # All children share this host: shared memory, not compression (benchmarks/bus.py).
        # LROGNAV_UP_CHILD_MODE=peer lets children talk to each other directly (found through
        # the router's gossip) instead of every sample taking two hops through the router.
        mode = os.environ.get("LROGNAV_UP_CHILD_MODE", "client")
        if mode not in ("client", "peer"):
            raise ValueError(f"LROGNAV_UP_CHILD_MODE={mode!r}: expected client or peer")
        self.child_bus = BusConfig(mode=mode, connect=connect, robot=robot, compression=False)
        # Behind a TLS + ACL router each child connects with its own certificate, so the
        # router's access list knows it by name (lrognav.access); the launcher's own probe and a
        # monitor only read, as the operator. Checked now: a missing file is one error up front.
        self.tls_dir = tls_dir
        self._child_buses = {
            c.spec.name: self._bus_for(TLS_READER if c.spec.name == "monitor" else c.spec.name)
            for c in self.children
        }
        self._probe_bus = replace(self._bus_for(TLS_READER), mode="client", connect_timeout_s=30)
        if hang_timeout_s is None:
            hang_timeout_s = float(
                os.environ.get("LROGNAV_UP_HANG_TIMEOUT_S", DEFAULT_HANG_TIMEOUT_S)
            )
        # 0 turns hang detection off.
        if hang_timeout_s < 0:
            raise ValueError(f"hang timeout must be >= 0 s, got {hang_timeout_s}")
        self.hang_timeout_s = hang_timeout_s
        if stall_timeout_s is None:
            stall_timeout_s = float(
                os.environ.get("LROGNAV_UP_STALL_TIMEOUT_S", DEFAULT_STALL_TIMEOUT_S)
            )
        if stall_timeout_s < 0:
            raise ValueError(f"stall timeout must be >= 0 s, got {stall_timeout_s}")
        self.flow = FlowWatch(robot, stall_timeout_s)
        self._state_dir: str | None = None  # with restart: what a restarted child resumes from

    def _bus_for(self, identity: str) -> BusConfig:
        if self.tls_dir is None:
            return self.child_bus
        return replace(self.child_bus, tls_dir=Path(self.tls_dir), tls_identity=identity)

    def say(self, name: str, color: str, line: str) -> None:
        with self._lock:
            try:
                prefix = f"\x1b[{color}m[{name}]\x1b[0m " if self.out.isatty() else f"[{name}] "
                self.out.write(prefix + line.rstrip("\n") + "\n")
                self.out.flush()
            except (BrokenPipeError, ValueError):
                # The reader left (`lrognav up | head`): the services keep running, and their
                # output keeps being drained (a full pipe would block them), unprinted.
                self._silence()

    def _silence(self) -> None:
        devnull = open(os.devnull, "w")  # noqa: SIM115 - lives as long as the launcher
        if self.out is sys.stdout:
            # so the interpreter's last flush of stdout at exit does not fail either
            os.dup2(devnull.fileno(), sys.stdout.fileno())
        self.out = devnull

    def _note(self, line: str) -> None:
        self.say("up", "1", line)

    def _start(self, child: _Child) -> None:
        bus = self._child_buses.get(child.spec.name, self.child_bus)
        env = {**os.environ, **bus.to_env(), **child.spec.env, "PYTHONUNBUFFERED": "1"}
        if self._state_dir is not None and child.spec.name in RESUMING:
            # A restarted sim or camera resumes its episode from here (services/*/service.py).
            name = child.spec.name
            env.setdefault(
                f"LROGNAV_{name.upper()}_STATE_FILE", str(Path(self._state_dir) / f"{name}.json")
            )
        child.proc = subprocess.Popen(
            child.spec.argv,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            env=env,
            text=True,
            bufsize=1,
            start_new_session=True,
            preexec_fn=_die_with_parent,
        )
        child.reported = False
        child.started_s = time.monotonic()
        child.last_answer_s = None
        child.hung_reported = False
        child.silent_cpu = None
        child.silent_busy = False
        proc = child.proc

        def pump() -> None:
            assert proc.stdout is not None
            for line in proc.stdout:
                self.say(child.spec.name, child.color, line)

        child.reader = threading.Thread(target=pump, daemon=True, name=f"log-{child.spec.name}")
        child.reader.start()
        self._note(f"started {child.spec.name} (pid {proc.pid})")

    def stop(self) -> None:
        self._stop.set()

    def run(
        self, duration_s: float | None = None, on_ready: Callable[[], None] | None = None
    ) -> int:
        previous = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
        if threading.current_thread() is threading.main_thread():
            for s in previous:
                signal.signal(s, lambda *_: self.stop())
        router = None
        probe: threading.Thread | None = None
        self._probe_stop.clear()
        if self.restart:
            self._state_dir = tempfile.mkdtemp(prefix="lrognav-up-")
        try:
            if self.host_router_here:
                router = host_router(self.listen, robot=self.robot)
                admin = "; admin space @/** readable" if router.config.admin_space else ""
                self._note(
                    f"router listening on {', '.join(self.listen)} (robot {self.robot}{admin})"
                )
            for child in self.children:
                self._start(child)
            if self.hang_timeout_s > 0 or self.flow.timeout_s > 0:
                probe = threading.Thread(target=self._probe_stats, name="up-probe", daemon=True)
                probe.start()
            if on_ready:
                on_ready()
            end = None if duration_s is None else time.monotonic() + duration_s
            while not self._stop.wait(0.1):
                if end is not None and time.monotonic() >= end:
                    break
                self._watch()
            return 0
        finally:
            # The probe's session closes before the router does (an open Zenoh session at
            # interpreter exit aborts the process).
            self._probe_stop.set()
            if probe is not None:
                probe.join(timeout=GRACE_S)
            self._shutdown()
            if router is not None:
                router.close()
                self._note("router closed")
            if self._state_dir is not None:
                shutil.rmtree(self._state_dir, ignore_errors=True)
                self._state_dir = None
            if threading.current_thread() is threading.main_thread():
                for s, h in previous.items():
                    signal.signal(s, h)

    def _probe_stats(self) -> None:
        """Ask every service for its stats each PROBE_PERIOD_S; note which pids answered, and
        whether frames flow with no command."""
        timeout_s = min(PROBE_PERIOD_S, max(0.2, self.hang_timeout_s / 2))
        try:
            bus = Bus(self._probe_bus)
        except Exception as exc:  # no router to ask: hang detection is off, exits still count
            self._note(f"cannot probe services for hangs: {exc}")
            return
        with bus:
            pattern = stats_pattern(self.robot)
            while not self._probe_stop.is_set():
                t0 = time.monotonic()
                try:
                    replies = bus.get(pattern, timeout_s=timeout_s)
                except Exception:
                    replies = []
                answered = set()
                answers = []
                for _key, payload, encoding, ok in replies:
                    if not ok:
                        continue
                    try:
                        stats = codec.decode(payload, ServiceStats, encoding)
                    except codec.DecodeError:
                        continue
                    assert isinstance(stats, ServiceStats)
                    answered.add(stats.pid)
                    answers.append(stats)
                now = time.monotonic()
                stall = self.flow.update(answers, now)
                if stall is not None:
                    self._note(stall)
                with self._lock:
                    for child in self.children:
                        if child.proc is not None and child.proc.pid in answered:
                            child.last_answer_s = now
                            child.cpu_at_answer_s = _cpu_s(child.proc.pid)
                self._probe_stop.wait(max(0.0, PROBE_PERIOD_S - (now - t0)))

    def _check_hung(self, child: _Child, now: float) -> None:
        proc = child.proc
        assert proc is not None
        with self._lock:
            last = child.last_answer_s
        if self.hang_timeout_s <= 0 or last is None or now - last <= self.hang_timeout_s:
            return
        if child.hung_reported:
            return
        cpu_now = _cpu_s(proc.pid)
        with self._lock:
            ref = child.silent_cpu
            if ref is None or ref[0] < last:  # silent since its last answer: start from there
                cpu_then = child.cpu_at_answer_s
                ref = None if cpu_then is None else (last, cpu_then)
        # Busy means its CPU time grows now, over the last hang_timeout_s: a process stopped
        # right after a busy stretch has used CPU since its last answer but uses none any more.
        if ref is not None and cpu_now is not None and now - ref[0] >= self.hang_timeout_s:
            child.silent_busy = cpu_now - ref[1] >= BUSY_CPU_S
            ref = (now, cpu_now)
        child.silent_cpu = ref
        if child.silent_busy and now - last <= max(BUSY_HANG_TIMEOUT_S, self.hang_timeout_s):
            return  # working (its CPU time grows), just not answering yet
        child.hung_reported = True
        state = _proc_state(proc.pid)
        what = (
            f"{child.spec.name} (pid {proc.pid}{', ' + state if state else ''}) is hung: "
            f"no stats answer for {now - last:.1f} s"
        )
        if not self.restart:
            self._note(f"{what}; {self._not_restarting}")
            return
        self._note(f"{what}; killing it")
        try:
            # SIGKILL: a stopped process never handles SIGTERM, and a hung one may not either.
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass

    def _watch(self) -> None:
        now = time.monotonic()
        for child in self.children:
            proc = child.proc
            if proc is None:
                if self.restart and now >= child.next_start_s:
                    self._start(child)
                continue
            rc = proc.poll()
            if rc is None:
                self._check_hung(child, now)
                continue
            if child.reader is not None:
                child.reader.join(timeout=1.0)
            how = f"killed by {signal.Signals(-rc).name}" if rc < 0 else f"exited with code {rc}"
            if self.restart:
                if now - child.started_s >= BACKOFF_RESET_S:
                    child.quick_deaths = 0
                delay = min(2.0**child.quick_deaths, 30.0)
                child.quick_deaths += 1
                child.restarts += 1
                self._note(
                    f"{child.spec.name} {how}; restarting in {delay:.0f} s (restart {child.restarts})"
                )
                child.proc = None
                child.next_start_s = now + delay
            elif not child.reported:
                self._note(f"{child.spec.name} {how}; {self._not_restarting}")
                child.reported = True

    def _shutdown(self) -> None:
        running = [c for c in self.children if c.proc is not None and c.proc.poll() is None]
        for child in running:
            assert child.proc is not None
            try:
                os.killpg(child.proc.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + GRACE_S
        for child in running:
            assert child.proc is not None
            try:
                child.proc.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                self._note(f"{child.spec.name} ignored SIGTERM for {GRACE_S:.0f} s; killing it")
                try:
                    os.killpg(child.proc.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                child.proc.wait()
        for child in self.children:
            if child.reader is not None:
                child.reader.join(timeout=1.0)
        if running:
            self._note(f"stopped {len(running)} process(es)")


def _cpu_s(pid: int) -> float | None:
    """User + system CPU seconds of a process, or None when it is gone."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _proc_state(pid: int) -> str:
    """The kernel's word for the process state ("stopped", "sleeping", ...), or ""."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("State:"):
                    return line.split("(", 1)[-1].rstrip(")\n")
    except OSError:
        pass
    return ""
