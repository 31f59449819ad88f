"""The serial owner: the Kobuki driver in a small process of its own, and its supervisor.

The Kobuki firmware has no command timeout: it drives its last Base Control for ever. So the
process that owns the serial port must be one that nothing else can hang. This module splits the
bridge in two:

- **the serial owner** (``python -m lrognav.kobuki.owner``, started by :class:`SerialOwner`): a
  :class:`~lrognav.kobuki.driver.KobukiDriver` (serial link, bridge core, watchdog timer) and a
  loop that reads commands from its stdin. It imports neither Zenoh nor the service; it stops the
  base when the commands stop (the driver's ``cmd_timeout_ms`` watchdog), when its parent goes
  silent for ``parent_timeout_s`` (a hung parent: SIGSTOP, a stuck interpreter) and when its stdin
  ends (a dead parent: the kernel closes the pipe, however the parent died), then exits.
- **the supervisor** (:class:`SerialOwner`, in the Zenoh-facing process): forwards commands,
  sends a heartbeat every ``heartbeat_period_s`` from a thread of its own, and hands the owner's
  outputs to callbacks. When the owner dies, or is silent for ``owner_timeout_s`` (hung: it is
  killed), the supervisor opens the port itself, writes a stop, and starts a new owner, which
  reopens the port.

Consumes a :class:`~lrognav.kobuki.driver.KobukiDriverConfig` and velocity, action and stop
commands from any thread; produces, on the supervisor's reader thread, the driver's
:class:`~lrognav.kobuki.bridge.BridgeOutput` s, :class:`~lrognav.kobuki.serial_link.LinkEvent` s
and :class:`~lrognav.kobuki.serial_link.DeviceInfo`, and an ``on_owner_lost`` notice per death.

The pipe carries length-prefixed pickles of this package's own dataclasses: a private channel
between a process and the child it started from the same code, never the bus or a file.
What no software here can cover is in ``services/kobuki/README.md``.
"""

from __future__ import annotations

import contextlib
import logging
import os
import pickle
import queue
import select
import signal
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

from lrognav.kobuki.bridge import BridgeOutput, CommandOutcome
from lrognav.kobuki.driver import KobukiDriver, KobukiDriverConfig
from lrognav.kobuki.protocol import BaseControl, encode_command
from lrognav.kobuki.serial_link import BAUDRATE, DeviceInfo, LinkEvent
from lrognav.messages import DiscreteAction

log = logging.getLogger(__name__)

_HEADER = struct.Struct(">I")
# Messages are small; a pipe write of at most PIPE_BUF bytes is atomic, so a non-blocking write
# either sends a whole frame or none of it (the framing never tears).
_PIPE_BUF = 4096
_MAX_FRAME = 1 << 20


@dataclass(frozen=True, slots=True)
class OwnerConfig:
    driver: KobukiDriverConfig = KobukiDriverConfig()
    # The parent heartbeats every heartbeat_period_s; this much silence means it is hung.
    parent_timeout_s: float = 0.25
    heartbeat_period_s: float = 0.05
    # The owner heartbeats too; this much silence from it means it is hung and gets killed.
    owner_timeout_s: float = 0.3
    # A fresh owner has this long (interpreter start, imports, port open) to say it is ready.
    start_timeout_s: float = 10.0
    respawn_initial_s: float = 0.2
    respawn_max_s: float = 5.0
    python: str = field(default=sys.executable)
    # The owner logs at this level (None: the supervisor's own root level at spawn).
    log_level: int | None = None

    def __post_init__(self) -> None:
        if not 0 < self.heartbeat_period_s < self.parent_timeout_s:
            raise ValueError(
                "need 0 < heartbeat_period_s < parent_timeout_s, got "
                f"{self.heartbeat_period_s} and {self.parent_timeout_s}"
            )
        if not self.heartbeat_period_s < self.owner_timeout_s:
            raise ValueError("owner_timeout_s must exceed heartbeat_period_s")


# ---------------------------------------------------------------------------- framing


def _frame(obj: object) -> bytes:
    body = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    return _HEADER.pack(len(body)) + body


class _Deframer:
    def __init__(self) -> None:
        self._buf = bytearray()

    def feed(self, data: bytes) -> list[object]:
        self._buf += data
        out = []
        while len(self._buf) >= _HEADER.size:
            (n,) = _HEADER.unpack_from(self._buf)
            if n > _MAX_FRAME:
                raise ValueError(f"frame of {n} B on the owner pipe; expected < {_MAX_FRAME}")
            if len(self._buf) < _HEADER.size + n:
                break
            body = bytes(self._buf[_HEADER.size : _HEADER.size + n])
            del self._buf[: _HEADER.size + n]
            out.append(pickle.loads(body))
        return out


def stop_packet() -> bytes:
    return encode_command(BaseControl(0, 0))


def write_stop(device_path: str) -> str:
    """Open the port on its own and write one stop; returns what happened, for the log.

    Used by the supervisor after the owner is gone (its flock went with it). Not exclusive:
    a stop must get through even if something else holds the port.
    """
    import serial  # pyserial: only where a port is touched

    try:
        with serial.Serial(
            port=device_path,
            baudrate=BAUDRATE,
            timeout=0,
            write_timeout=0.2,
            exclusive=False,
        ) as ser:
            ser.write(stop_packet())
            ser.flush()
    except (serial.SerialException, OSError, ValueError) as exc:
        return f"could not write a stop to {device_path}: {exc}"
    return f"stop written to {device_path}"


# ---------------------------------------------------------------------------- the owner process


class _OwnerOutbox:
    """Owner -> parent: a writer thread, so a parent that stops reading never blocks the driver.

    The driver calls back under its lock from the serial reader and the watchdog timer; a
    blocking pipe write there would freeze the watchdog exactly when the parent is hung.
    """

    def __init__(self, fd: int, heartbeat_period_s: float) -> None:
        self._fd = fd
        self._period_s = heartbeat_period_s
        self._q: queue.Queue[bytes | None] = queue.Queue(maxsize=512)
        self.dropped = 0
        self._thread = threading.Thread(target=self._run, name="owner-outbox", daemon=True)
        self._thread.start()

    def post(self, obj: object) -> None:
        try:
            self._q.put_nowait(_frame(obj))
        except queue.Full:
            self.dropped += 1

    def close(self) -> None:
        with contextlib.suppress(queue.Full):
            self._q.put_nowait(None)
        self._thread.join(timeout=1.0)

    def _run(self) -> None:
        hb = _frame(("hb",))
        while True:
            try:
                data = self._q.get(timeout=self._period_s)
            except queue.Empty:
                data = hb
            if data is None:
                return
            try:
                os.write(self._fd, data)
            except OSError:
                return  # the parent is gone; stdin's EOF ends the owner


def owner_main() -> int:
    """The serial owner's loop; its parent is :class:`SerialOwner`."""
    # The parent ends us by closing our stdin; Ctrl-C at a terminal reaches the whole group,
    # and the parent's stop must be the one that runs.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    stop_requested = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop_requested.set())
    rfd = sys.stdin.buffer.fileno()
    # The frames get a private copy of stdout; a stray print() anywhere goes to stderr instead
    # of tearing the framing.
    wfd = os.dup(sys.stdout.buffer.fileno())
    os.dup2(sys.stderr.fileno(), sys.stdout.buffer.fileno())
    deframer = _Deframer()
    cfg = _read_config(rfd, deframer)
    logging.basicConfig(
        level=cfg.log_level if cfg.log_level is not None else logging.INFO,
        format="%(asctime)s %(levelname)s kobuki-owner: %(message)s",
        stream=sys.stderr,
    )
    outbox = _OwnerOutbox(wfd, cfg.heartbeat_period_s)
    last_outcome: list[CommandOutcome | None] = [None]

    driver = KobukiDriver(
        cfg.driver,
        on_output=lambda out: outbox.post(("out", out)),
        on_link_event=lambda ev: outbox.post(("link", ev)),
        on_device_info=lambda info: outbox.post(("info", info)),
    )
    reason = "parent closed the pipe"
    with driver:
        outbox.post(("ready", os.getpid()))
        last_rx_s = time.monotonic()
        silent = False
        while not stop_requested.is_set():
            readable, _, _ = select.select([rfd], [], [], cfg.heartbeat_period_s / 2)
            now = time.monotonic()
            if not readable:
                if not silent and now - last_rx_s > cfg.parent_timeout_s:
                    silent = True
                    driver.stop()
                    log.warning(
                        "no word from the bridge for %.0f ms: base stopped",
                        (now - last_rx_s) * 1e3,
                    )
                continue
            try:
                data = os.read(rfd, 65536)
            except OSError as exc:
                reason = f"pipe from the parent failed: {exc}"
                break
            if not data:
                break
            last_rx_s = now
            if silent:
                silent = False
                log.info("the bridge is back")
            try:
                commands = deframer.feed(data)
            except (ValueError, pickle.UnpicklingError) as exc:
                reason = f"bad frame from the parent: {exc}"
                break
            if not _apply(driver, commands, last_outcome):
                reason = "parent asked to quit"
                break
        else:
            reason = "SIGTERM"
        driver.stop()  # close() stops too; this one goes out before anything else
    outbox.close()
    log.info("serial owner exits (%s); base stopped", reason)
    return 0


def _read_config(rfd: int, deframer: _Deframer) -> OwnerConfig:
    while True:
        data = os.read(rfd, 65536)
        if not data:
            raise SystemExit("kobuki owner: the parent closed the pipe before sending a config")
        for obj in deframer.feed(data):
            if isinstance(obj, OwnerConfig):
                return obj


def _apply(
    driver: KobukiDriver, commands: list[object], last_outcome: list[CommandOutcome | None]
) -> bool:
    for cmd in commands:
        if not isinstance(cmd, tuple) or not cmd:
            continue
        kind = cmd[0]
        if kind == "vel":
            _, linear_mps, angular_radps, seq = cmd
            outcome = driver.set_velocity(linear_mps, angular_radps)
            if outcome is not last_outcome[0] and outcome not in (
                CommandOutcome.ACCEPTED,
                CommandOutcome.CLAMPED,
            ):
                log.warning("cmd/vel seq %d: %s", seq, outcome.value)
            last_outcome[0] = outcome
        elif kind == "action":
            try:
                driver.start_action(DiscreteAction(cmd[1]))
            except ValueError as exc:
                log.warning("%s", exc)
        elif kind == "stop":
            driver.stop()
        elif kind == "quit":
            return False
    return True


# ---------------------------------------------------------------------------- the supervisor


class SerialOwner:
    """Start, feed, watch and restart the serial owner process. Use as a context manager."""

    def __init__(
        self,
        config: OwnerConfig,
        on_output: Callable[[BridgeOutput], None] | None = None,
        on_link_event: Callable[[LinkEvent], None] | None = None,
        on_device_info: Callable[[DeviceInfo], None] | None = None,
        on_owner_lost: Callable[[str], None] | None = None,
    ) -> None:
        self.config = config
        self._on_output = on_output
        self._on_link_event = on_link_event
        self._on_device_info = on_device_info
        self._on_owner_lost = on_owner_lost
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._proc: subprocess.Popen[bytes] | None = None
        self._wfd: int | None = None
        self._reader: threading.Thread | None = None
        self._monitor: threading.Thread | None = None
        self._started_s = 0.0
        self._ready = False
        self._last_rx_s = 0.0
        self._eof = threading.Event()
        self.deaths = 0
        self.dropped_commands = 0
        self.owner_pid: int | None = None
        self._ready_event = threading.Event()

    @property
    def device_path(self) -> str:
        return self.config.driver.link.device_path

    # ---------------------------------------------------------------- lifecycle

    def start(self) -> None:
        self._spawn()
        self._monitor = threading.Thread(
            target=self._run_monitor, name="owner-monitor", daemon=True
        )
        self._monitor.start()

    def wait_ready(self, timeout_s: float) -> bool:
        return self._ready_event.wait(timeout_s)

    def close(self) -> None:
        """Stop the base, then the owner (closing its stdin makes it stop and exit)."""
        self._stop.set()
        self._send(("stop",))
        with self._lock:
            proc, self._wfd = self._proc, None
        if proc is not None:
            _close_stdin(proc)
            try:
                proc.wait(timeout=3.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
                log.warning("serial owner did not exit; killed. %s", write_stop(self.device_path))
        if self._monitor is not None:
            self._monitor.join(timeout=2.0)
        if self._reader is not None:
            self._reader.join(timeout=2.0)

    def __enter__(self) -> SerialOwner:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---------------------------------------------------------------- commands (any thread)

    def set_velocity(self, linear_mps: float, angular_radps: float, seq: int = 0) -> None:
        self._send(("vel", linear_mps, angular_radps, seq))

    def start_action(self, action: DiscreteAction | int) -> None:
        self._send(("action", int(action)))

    def stop(self) -> None:
        self._send(("stop",))

    # ---------------------------------------------------------------- internals

    def _send(self, obj: object) -> bool:
        data = _frame(obj)
        with self._lock:
            wfd = self._wfd
            if wfd is None:
                self.dropped_commands += 1
                return False
            try:
                # Non-blocking: a hung owner must not hang the bus side; a full pipe drops
                # the command (the owner is then killed for its silence anyway).
                os.write(wfd, data)
            except (BlockingIOError, BrokenPipeError, OSError):
                self.dropped_commands += 1
                return False
        return True

    def _spawn(self) -> None:
        proc = subprocess.Popen(
            [self.config.python, "-m", "lrognav.kobuki.owner"],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=None,  # the owner's log joins ours
            bufsize=0,
            close_fds=True,
        )
        assert proc.stdin is not None and proc.stdout is not None
        wfd = proc.stdin.fileno()
        cfg = self.config
        if cfg.log_level is None:
            cfg = replace(cfg, log_level=logging.getLogger().getEffectiveLevel())
        config_frame = _frame(cfg)
        os.write(wfd, config_frame)  # blocking: an empty pipe takes it whole
        os.set_blocking(wfd, False)
        eof = threading.Event()
        with self._lock:
            self._proc, self._wfd = proc, wfd
            self._ready = False
            self._ready_event.clear()
            self._started_s = self._last_rx_s = time.monotonic()
            self._eof = eof
            self.owner_pid = proc.pid
        self._reader = threading.Thread(
            target=self._run_reader, args=(proc, eof), name="owner-reader", daemon=True
        )
        self._reader.start()
        log.info("serial owner started (pid %d) on %s", proc.pid, self.device_path)

    def _run_reader(self, proc: subprocess.Popen[bytes], eof: threading.Event) -> None:
        assert proc.stdout is not None
        fd = proc.stdout.fileno()
        deframer = _Deframer()
        try:
            while True:
                try:
                    data = os.read(fd, 65536)
                except OSError:
                    break
                if not data:
                    break
                self._last_rx_s = time.monotonic()
                try:
                    messages = deframer.feed(data)
                except (ValueError, pickle.UnpicklingError) as exc:
                    log.error("bad frame from the serial owner: %s", exc)
                    break
                for msg in messages:
                    self._dispatch(msg)
        finally:
            eof.set()

    def _dispatch(self, msg: object) -> None:
        if not isinstance(msg, tuple) or not msg:
            return
        kind = msg[0]
        try:
            if kind == "out" and self._on_output is not None:
                self._on_output(msg[1])
            elif kind == "link" and self._on_link_event is not None:
                self._on_link_event(msg[1])
            elif kind == "info" and self._on_device_info is not None:
                self._on_device_info(msg[1])
            elif kind == "ready":
                self._ready = True
                self._ready_event.set()
        except Exception:
            log.exception("serial owner callback for %r failed", kind)

    def _run_monitor(self) -> None:
        cfg = self.config
        backoff_s = cfg.respawn_initial_s
        next_hb_s = 0.0
        last_tick_s = time.monotonic()
        while not self._stop.wait(min(cfg.heartbeat_period_s, 0.02)):
            now = time.monotonic()
            if now - last_tick_s > cfg.owner_timeout_s / 2:
                # This process was the one frozen (SIGSTOP, swapped out): the owner's silence
                # is ours; give its reader a fresh timeout before calling it hung.
                self._last_rx_s = max(self._last_rx_s, now)
            last_tick_s = now
            if now >= next_hb_s:
                self._send(("hb",))
                next_hb_s = now + cfg.heartbeat_period_s
            proc = self._proc
            if proc is None:
                continue
            why = None
            if self._eof.is_set() or proc.poll() is not None:
                why = "died"
            elif self._ready and now - self._last_rx_s > cfg.owner_timeout_s:
                why = f"hung (silent for {(now - self._last_rx_s) * 1e3:.0f} ms); killed it"
            elif not self._ready and now - self._started_s > cfg.start_timeout_s:
                why = f"not ready after {cfg.start_timeout_s:.0f} s; killed it"
            if why is None:
                if self._ready and now - self._started_s > 10 * cfg.respawn_max_s:
                    backoff_s = cfg.respawn_initial_s  # it has run well for a while
                continue
            if self._stop.is_set():
                return
            self._lost(proc, why)
            if self._stop.wait(backoff_s):
                return
            backoff_s = min(backoff_s * 2.0, cfg.respawn_max_s)
            try:
                self._spawn()
            except OSError as exc:
                log.error("cannot start the serial owner: %s", exc)

    def _lost(self, proc: subprocess.Popen[bytes], why: str) -> None:
        with contextlib.suppress(ProcessLookupError):
            proc.kill()  # SIGKILL reaches a stopped process too
        try:
            proc.wait(timeout=1.0)
        except subprocess.TimeoutExpired:
            why += "; it does not die (uninterruptible?)"
        with self._lock:
            self._proc = None
            self._wfd = None
        _close_stdin(proc)
        rc = proc.returncode
        if rc is not None and rc < 0:
            why = f"{why} ({signal.Signals(-rc).name})"
        elif rc is not None:
            why = f"{why} (exit code {rc})"
        # The owner's flock went with it, so the port is ours to write the stop on.
        stopped = write_stop(self.device_path)
        self.deaths += 1
        detail = f"serial owner pid {proc.pid} {why}; {stopped}; restarting it"
        log.warning("%s", detail)
        if self._on_owner_lost is not None:
            try:
                self._on_owner_lost(detail)
            except Exception:
                log.exception("on_owner_lost callback failed")


def _close_stdin(proc: subprocess.Popen[bytes]) -> None:
    # Through the file object, never os.close on its number: the object would close that
    # number again when collected, and by then it may be the next owner's pipe.
    if proc.stdin is not None:
        with contextlib.suppress(OSError):
            proc.stdin.close()


if __name__ == "__main__":
    # Run the module's own copy (not __main__'s), so the config the parent pickled is an
    # instance of the class owner_main checks against.
    from lrognav.kobuki import owner as _owner

    sys.exit(_owner.owner_main())
