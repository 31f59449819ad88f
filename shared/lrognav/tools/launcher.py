"""Single-machine launch: host the Zenoh router, run services as children, stop them all cleanly.

Consumes service names (``services/<name>`` packages, plus ``monitor``); produces child
processes that connect to the router this process hosts, their logs prefixed with their names,
a report when one dies (and a restart with ``restart=True``), and a shutdown that leaves no
process behind: SIGTERM to each child's process group, SIGKILL after a grace period, and
``PR_SET_PDEATHSIG`` so children die with the launcher even if it is killed outright.
"""

from __future__ import annotations

import ctypes
import importlib.util
import itertools
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TextIO

from lrognav.config import BusConfig
from lrognav.transport.router import host_router

GRACE_S = 5.0
_COLORS = ("36", "33", "35", "32", "34", "31", "96", "93")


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


class _Child:
    def __init__(self, spec: ChildSpec, color: str) -> None:
        self.spec = spec
        self.color = color
        self.proc: subprocess.Popen[str] | None = None
        self.reader: threading.Thread | None = None
        self.restarts = 0
        self.next_start_s = 0.0
        self.reported = False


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
    ) -> None:
        self.listen = listen
        self.robot = robot
        self.restart = restart
        self.host_router_here = host_router_here
        self.out = out or sys.stdout
        self._lock = threading.Lock()
        self._stop = threading.Event()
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

    def say(self, name: str, color: str, line: str) -> None:
        prefix = f"\x1b[{color}m[{name}]\x1b[0m " if self.out.isatty() else f"[{name}] "
        with self._lock:
            self.out.write(prefix + line.rstrip("\n") + "\n")
            self.out.flush()

    def _note(self, line: str) -> None:
        self.say("up", "1", line)

    def _start(self, child: _Child) -> None:
        env = {**os.environ, **self.child_bus.to_env(), **child.spec.env, "PYTHONUNBUFFERED": "1"}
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
        try:
            if self.host_router_here:
                router = host_router(self.listen, robot=self.robot)
                self._note(f"router listening on {', '.join(self.listen)} (robot {self.robot})")
            for child in self.children:
                self._start(child)
            if on_ready:
                on_ready()
            end = None if duration_s is None else time.monotonic() + duration_s
            while not self._stop.wait(0.1):
                if end is not None and time.monotonic() >= end:
                    break
                self._watch()
            return 0
        finally:
            self._shutdown()
            if router is not None:
                router.close()
                self._note("router closed")
            if threading.current_thread() is threading.main_thread():
                for s, h in previous.items():
                    signal.signal(s, h)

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
                continue
            if child.reader is not None:
                child.reader.join(timeout=1.0)
            how = f"killed by {signal.Signals(-rc).name}" if rc < 0 else f"exited with code {rc}"
            if self.restart:
                delay = min(2.0**child.restarts, 30.0)
                child.restarts += 1
                self._note(
                    f"{child.spec.name} {how}; restarting in {delay:.0f} s (restart {child.restarts})"
                )
                child.proc = None
                child.next_start_s = now + delay
            elif not child.reported:
                self._note(f"{child.spec.name} {how}; not restarting (use --restart)")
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
