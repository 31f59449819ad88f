"""Serial I/O to a Kobuki: one reader thread, a thread-safe write, reconnect with backoff.

Consumes a device path (``/dev/kobuki``, a ``/dev/ttyUSB*`` or a pty symlink) and bytes to write;
produces parsed feedback :class:`~lrognav.kobuki.protocol.Packet` s (through ``on_packet``, called
from the reader thread with the monotonic receive time), :class:`LinkEvent` s when the device
comes and goes, and the :class:`DeviceInfo` (hardware and firmware version, unique id) that it
requests with Request Extra 0x000B at every connect, re-asking like the driver until answered.

The link settings are 115200 baud 8N1 with no flow control (A.1). The device counts as gone on a
read or write error, when the path disappears or starts naming another device (a re-plugged
adapter or a new pty behind the same symlink), or after ``silence_timeout_s`` without a byte.
pyserial itself sets DTR/RTS at open and ignores the ENOTTY a pty answers; this module never
touches modem lines, so it runs unchanged on a pty.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from enum import Enum

import serial

from lrognav.kobuki.protocol import (
    REQUEST_EXTRA_ALL,
    FirmwareVersion,
    HardwareVersion,
    Packet,
    PacketDirection,
    PacketParser,
    ParserStats,
    RequestExtra,
    UniqueDeviceId,
    Version,
    encode_command,
)

log = logging.getLogger(__name__)

BAUDRATE = 115200
# The driver accepts firmware major 1 only (A.8).
SUPPORTED_FIRMWARE_MAJOR = 1


class LinkState(Enum):
    IDLE = "idle"  # not started
    CONNECTED = "connected"
    DISCONNECTED = "disconnected"  # gone or never opened; retrying with backoff
    CLOSED = "closed"


@dataclass(frozen=True, slots=True)
class LinkEvent:
    state: LinkState
    stamp_s: float
    device_path: str
    detail: str = ""


@dataclass(frozen=True, slots=True)
class DeviceInfo:
    hardware_version: Version | None = None
    firmware_version: Version | None = None
    udid: UniqueDeviceId | None = None

    @property
    def complete(self) -> bool:
        return None not in (self.hardware_version, self.firmware_version, self.udid)

    @property
    def firmware_supported(self) -> bool | None:
        """None until the firmware version is known."""
        if self.firmware_version is None:
            return None
        return self.firmware_version.major == SUPPORTED_FIRMWARE_MAJOR


@dataclass(frozen=True, slots=True)
class SerialLinkConfig:
    device_path: str = "/dev/kobuki"
    baudrate: int = BAUDRATE
    # Short reads keep close(), path checks and the silence timeout responsive.
    read_timeout_s: float = 0.05
    write_timeout_s: float = 0.5
    reconnect_initial_s: float = 0.1
    reconnect_max_s: float = 2.0
    silence_timeout_s: float | None = 5.0
    path_check_interval_s: float = 0.25
    request_extra_interval_s: float = 0.1
    # flock the port so a second driver fails loudly instead of stealing half the bytes.
    exclusive: bool = True

    def __post_init__(self) -> None:
        if not 0 < self.reconnect_initial_s <= self.reconnect_max_s:
            raise ValueError(
                "need 0 < reconnect_initial_s <= reconnect_max_s, got "
                f"{self.reconnect_initial_s} and {self.reconnect_max_s}"
            )
        if self.read_timeout_s <= 0:
            raise ValueError(f"read_timeout_s must be > 0, got {self.read_timeout_s}")


@dataclass(frozen=True, slots=True)
class LinkStats:
    connects: int
    disconnects: int
    open_failures: int
    bytes_read: int
    bytes_written: int
    write_failures: int
    parser: ParserStats


def _device_id(st: os.stat_result) -> tuple[int, int, int]:
    return st.st_dev, st.st_ino, st.st_rdev


class SerialLink:
    """Owns the port. Callbacks run on the reader thread and must not block for long."""

    def __init__(
        self,
        config: SerialLinkConfig,
        on_packet: Callable[[Packet, float], None],
        on_event: Callable[[LinkEvent], None] | None = None,
        on_device_info: Callable[[DeviceInfo], None] | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.config = config
        self._on_packet = on_packet
        self._on_event = on_event
        self._on_device_info = on_device_info
        self._clock = clock
        self._parser = PacketParser(PacketDirection.FEEDBACK)
        self._ser: serial.Serial | None = None
        self._ser_id: tuple[int, int, int] | None = None
        self._write_lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._broken: str | None = None
        self._state = LinkState.IDLE
        self._device_info = DeviceInfo()
        self._last_open_error: str | None = None
        self._last_rx_s = 0.0
        self._last_path_check_s = 0.0
        self._last_request_s = -float("inf")
        self._connects = self._disconnects = self._open_failures = 0
        self._bytes_read = self._bytes_written = self._write_failures = 0

    # ---------------------------------------------------------------- lifecycle

    def start(self) -> None:
        if self._thread is not None:
            raise RuntimeError("SerialLink already started; create a new one after close()")
        self._thread = threading.Thread(
            target=self._run, name=f"kobuki-serial:{self.config.device_path}", daemon=True
        )
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        ser = self._ser
        if ser is not None:
            try:
                ser.cancel_read()
            except (OSError, serial.SerialException, AttributeError):
                pass
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)
        self._close_port()
        if self._state is not LinkState.CLOSED:
            self._set_state(LinkState.CLOSED, "closed by the host")

    def __enter__(self) -> SerialLink:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---------------------------------------------------------------- API

    @property
    def state(self) -> LinkState:
        return self._state

    @property
    def connected(self) -> bool:
        return self._state is LinkState.CONNECTED

    @property
    def device_info(self) -> DeviceInfo:
        return self._device_info

    def stats(self) -> LinkStats:
        return LinkStats(
            self._connects,
            self._disconnects,
            self._open_failures,
            self._bytes_read,
            self._bytes_written,
            self._write_failures,
            replace(self._parser.stats),
        )

    def write(self, data: bytes) -> bool:
        """Write one or more packets; False when there is no port or the write failed."""
        with self._write_lock:
            ser = self._ser
            if ser is None or self._broken is not None:
                return False
            try:
                ser.write(data)
            except (serial.SerialException, OSError) as exc:
                self._write_failures += 1
                self._broken = f"write to {self.config.device_path} failed: {exc}"
                try:
                    ser.cancel_read()  # wake the reader so it reconnects now
                except (OSError, serial.SerialException):
                    pass
                return False
            self._bytes_written += len(data)
            return True

    # ---------------------------------------------------------------- reader thread

    def _run(self) -> None:
        cfg = self.config
        backoff = cfg.reconnect_initial_s
        while not self._stop.is_set():
            if self._ser is None:
                if not self._open():
                    self._stop.wait(backoff)
                    backoff = min(backoff * 2.0, cfg.reconnect_max_s)
                    continue
                backoff = cfg.reconnect_initial_s
            self._read_once()
        self._close_port()

    def _open(self) -> bool:
        cfg = self.config
        path = cfg.device_path
        try:
            ser = serial.Serial(
                port=path,
                baudrate=cfg.baudrate,
                bytesize=serial.EIGHTBITS,
                parity=serial.PARITY_NONE,
                stopbits=serial.STOPBITS_ONE,
                timeout=cfg.read_timeout_s,
                write_timeout=cfg.write_timeout_s,
                xonxoff=False,
                rtscts=False,
                dsrdtr=False,
                exclusive=cfg.exclusive,
            )
            ser_id = _device_id(os.fstat(ser.fileno()))
        except (serial.SerialException, OSError, ValueError) as exc:
            self._open_failures += 1
            detail = f"cannot open {path}: {exc}"
            # Log a new reason once, not every retry; the state event fires on a change only.
            if detail != self._last_open_error:
                self._last_open_error = detail
                log.info("%s; retrying with backoff", detail)
            self._set_state(LinkState.DISCONNECTED, detail)
            return False
        try:
            ser.reset_input_buffer()
        except (serial.SerialException, OSError):
            pass
        self._last_open_error = None
        now = self._clock()
        with self._write_lock:
            self._ser, self._ser_id, self._broken = ser, ser_id, None
        self._parser.reset()
        self._device_info = DeviceInfo()
        self._last_rx_s = self._last_path_check_s = now
        self._connects += 1
        self._set_state(LinkState.CONNECTED, f"opened {path} at {cfg.baudrate} 8N1")
        self._request_extra(now)
        return True

    def _close_port(self) -> None:
        with self._write_lock:
            ser, self._ser, self._ser_id = self._ser, None, None
        if ser is not None:
            try:
                ser.close()
            except (serial.SerialException, OSError):
                pass

    def _drop(self, reason: str) -> None:
        if self._ser is None:
            return
        self._close_port()
        self._disconnects += 1
        self._parser.reset()
        if not self._stop.is_set():
            self._set_state(LinkState.DISCONNECTED, reason)

    def _read_once(self) -> None:
        ser = self._ser
        if ser is None:
            return
        cfg = self.config
        try:
            waiting = ser.in_waiting
            data = ser.read(waiting if waiting > 0 else 1)
        except (serial.SerialException, OSError) as exc:
            self._drop(self._broken or f"read from {cfg.device_path} failed: {exc}")
            return
        if self._stop.is_set():
            return
        if self._broken is not None:
            self._drop(self._broken)
            return
        now = self._clock()
        if data:
            self._bytes_read += len(data)
            self._last_rx_s = now
            for packet in self._parser.feed(data):
                self._handle_packet(packet, now)
        elif cfg.silence_timeout_s is not None and now - self._last_rx_s > cfg.silence_timeout_s:
            self._drop(f"no bytes from {cfg.device_path} for {cfg.silence_timeout_s:.1f} s")
            return
        if now - self._last_path_check_s >= cfg.path_check_interval_s:
            self._last_path_check_s = now
            self._check_path()

    def _check_path(self) -> None:
        path = self.config.device_path
        try:
            current = _device_id(os.stat(path))
        except OSError:
            self._drop(f"device path {path} vanished")
            return
        if current != self._ser_id:
            self._drop(f"device path {path} now names another device")

    def _handle_packet(self, packet: Packet, now_s: float) -> None:
        info = self._device_info
        if not info.complete:
            updated = info
            for sp in packet.sub_payloads:
                if isinstance(sp, HardwareVersion):
                    updated = replace(updated, hardware_version=sp.version)
                elif isinstance(sp, FirmwareVersion):
                    updated = replace(updated, firmware_version=sp.version)
                elif isinstance(sp, UniqueDeviceId):
                    updated = replace(updated, udid=sp)
            if updated != info:
                self._device_info = updated
                if updated.complete:
                    if updated.firmware_supported is False:
                        log.warning(
                            "Kobuki firmware %s is not major %d; the official driver refuses it",
                            updated.firmware_version,
                            SUPPORTED_FIRMWARE_MAJOR,
                        )
                    self._call(self._on_device_info, updated)
            if not updated.complete and now_s - self._last_request_s >= (
                self.config.request_extra_interval_s
            ):
                self._request_extra(now_s)
        self._call(self._on_packet, packet, now_s)

    def _request_extra(self, now_s: float) -> None:
        self._last_request_s = now_s
        self.write(encode_command(RequestExtra(REQUEST_EXTRA_ALL)))

    def _set_state(self, state: LinkState, detail: str) -> None:
        if state is self._state:
            return
        self._state = state
        self._call(self._on_event, LinkEvent(state, self._clock(), self.config.device_path, detail))

    @staticmethod
    def _call(callback: Callable[..., None] | None, *args: object) -> None:
        if callback is None:
            return
        try:
            callback(*args)
        except Exception:
            # A failing consumer must not kill the only thread that reads the robot.
            log.exception("Kobuki serial link callback %r failed", callback)
