"""A virtual Kobuki on a pseudo-terminal, for tests, benchmarks and running without a robot.

Consumes command packets written to its pty by any host (our serial link, or the official driver:
the wire format is the real one) and test-side injections (bumper, cliff, wheel drop, buttons,
battery, line faults, unplugging). Produces, on the same pty, the firmware's behaviour as the
protocol documents it: a 50 Hz feedback stream (core sensors, dock IR, inertia, cliff ADC, motor
current, general-purpose input, raw gyro), Request Extra answers (versions, unique id) and
Controller Info answers.

Physics: Base Control (speed, radius) is turned into body velocities with the inverse of the
driver's conversion and integrated every ``period_s`` into the true pose, the wheel encoders
(ticks, uint16, wrapping) and the gyro heading (hundredths of a degree). The firmware has no
documented command timeout, so neither does this one: while unplugged it keeps its last command.

One thread owns the pty and does all of its I/O; public methods only post requests to it, so
``disconnect()`` (closing the pty, as when the USB cable is pulled) and ``reconnect()`` (a new pty
behind the same symlink) are race-free. Use it as a context manager.
"""

from __future__ import annotations

import contextlib
import math
import os
import queue
import random
import select
import threading
import time
import tty
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, replace

from lrognav.geometry import wrap_angle
from lrognav.kobuki.kinematics import (
    METRES_PER_TICK,
    WHEELBASE_M,
    base_control_to_velocity,
    wheel_speeds_mps,
)
from lrognav.kobuki.protocol import (
    GP_OUTPUT_DEFAULT,
    GYRO_DEGPS_PER_DIGIT,
    BaseControl,
    CliffAdc,
    ControllerInfo,
    CoreSensors,
    Current,
    DockInfrared,
    FirmwareVersion,
    GeneralPurposeInput,
    GeneralPurposeOutput,
    GetControllerGain,
    HardwareVersion,
    Inertia,
    PacketDirection,
    PacketParser,
    ParserStats,
    RawGyro,
    RequestExtra,
    RequestExtraFlag,
    SetControllerGain,
    Sound,
    SoundSequence,
    SubPayload,
    UniqueDeviceId,
    Version,
    encode_packet,
)

_INT16_MIN, _INT16_MAX = -32768, 32767
# A floor under the cliff sensors reads high on the PSD; a cliff reads low (A.4, inferred values).
_CLIFF_ADC_FLOOR = 2200
_CLIFF_ADC_CLIFF = 150


def _int16(value: float) -> int:
    return max(_INT16_MIN, min(_INT16_MAX, int(round(value))))


@dataclass(frozen=True, slots=True)
class FaultConfig:
    """Line faults applied to each outgoing packet, drawn from a seeded generator."""

    garbage_probability: float = 0.0  # random bytes before the packet
    garbage_max_bytes: int = 24
    drop_byte_probability: float = 0.0  # one byte of the packet goes missing
    flip_bit_probability: float = 0.0  # one bit of the packet flips
    seed: int = 0


@dataclass(frozen=True, slots=True)
class VirtualKobukiConfig:
    symlink_path: str | None = None  # stable device name across reconnects
    period_s: float = 0.02
    hardware_version: Version = Version(1, 0, 4)
    firmware_version: Version = Version(1, 2, 0)
    udid: tuple[int, int, int] = (97713968, 842422349, 1361330225)
    battery_dv: int = 160
    charger: int = 0
    gyro_samples_per_packet: int = 2
    # 0 = wheels follow commands at once; > 0 = first-order lag, like real motors under load.
    motor_time_constant_s: float = 0.0
    wheelbase_m: float = WHEELBASE_M
    initial_heading_rad: float = 0.0  # the gyro's absolute angle at power-on
    initial_left_ticks: int = 0
    initial_right_ticks: int = 0

    def __post_init__(self) -> None:
        if self.period_s <= 0:
            raise ValueError(f"period_s must be > 0, got {self.period_s}")
        if not 0 <= self.gyro_samples_per_packet <= 41:
            raise ValueError(
                f"gyro_samples_per_packet must be 0..41, got {self.gyro_samples_per_packet}"
            )


@dataclass(frozen=True, slots=True)
class VirtualPose:
    """Ground truth, in the frame where the virtual robot was switched on."""

    x_m: float
    y_m: float
    yaw_rad: float
    linear_mps: float
    angular_radps: float


class VirtualKobuki:
    def __init__(self, config: VirtualKobukiConfig | None = None) -> None:
        self.config = config or VirtualKobukiConfig()
        cfg = self.config
        self._lock = threading.Lock()
        self._changed = threading.Condition(self._lock)
        self._requests: queue.SimpleQueue[tuple[str, object, threading.Event | None]] = (
            queue.SimpleQueue()
        )
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_w, False)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._master: int | None = None
        self._slave: int | None = None
        self._slave_name: str | None = None
        self._parser = PacketParser(PacketDirection.COMMAND)
        self._faults = FaultConfig()
        self._rng = random.Random(0)
        self._streaming = True
        # physics
        self._x = self._y = 0.0
        self._yaw = 0.0
        self._heading = cfg.initial_heading_rad
        self._v = self._w = 0.0
        self._left_ticks = float(cfg.initial_left_ticks)
        self._right_ticks = float(cfg.initial_right_ticks)
        self._timestamp_ms = 0
        self._gyro_frame = 0
        # sensors
        self._bumper = self._cliff = self._wheel_drop = self._buttons = 0
        self._battery_dv = cfg.battery_dv
        self._charger = cfg.charger
        # commands
        self._base_control = BaseControl(0, 0)
        self._gp_output = GP_OUTPUT_DEFAULT
        self._gains = ControllerInfo(0, 100000, 100, 2000)
        self._sounds: list[SubPayload] = []
        self._commands_received = 0
        self._command_log: deque[tuple[float, BaseControl]] = deque(maxlen=4096)
        self._last_stop_s: float | None = None
        self._last_motion_command_s: float | None = None
        self._request_extras = 0
        self._packets_sent = 0
        self._write_drops = 0

    # ---------------------------------------------------------------- lifecycle

    def start(self) -> None:
        if self._thread is not None:
            raise RuntimeError("VirtualKobuki already started")
        self._open_pty()
        self._thread = threading.Thread(target=self._run, name="virtual-kobuki", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        self._wake()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self._close_pty()
        for fd in (self._wake_r, self._wake_w):
            with contextlib.suppress(OSError):
                os.close(fd)

    def __enter__(self) -> VirtualKobuki:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def device_path(self) -> str:
        """The symlink if configured (stable across reconnects), else the current pty."""
        if self.config.symlink_path:
            return self.config.symlink_path
        if self._slave_name is None:
            raise RuntimeError("VirtualKobuki has no pty: start() it or reconnect() it first")
        return self._slave_name

    @property
    def connected(self) -> bool:
        return self._master is not None

    # ---------------------------------------------------------------- test-side controls

    def disconnect(self, timeout_s: float = 1.0) -> None:
        """Close the pty (and remove the symlink), as pulling the USB cable does."""
        self._request("disconnect", None, wait_s=timeout_s)

    def reconnect(self, timeout_s: float = 1.0) -> None:
        """A new pty behind the same symlink, as plugging the cable back in does."""
        self._request("reconnect", None, wait_s=timeout_s)

    def inject_bytes(self, data: bytes) -> None:
        """Write raw bytes to the host now, between two packets."""
        self._request("write", bytes(data))

    def set_faults(self, faults: FaultConfig) -> None:
        with self._lock:
            self._faults = faults
            self._rng = random.Random(faults.seed)

    def set_streaming(self, enabled: bool) -> None:
        """Stop or resume the 50 Hz feedback while the pty stays open (a hung firmware)."""
        with self._lock:
            self._streaming = enabled

    def set_bumper(self, mask: int) -> None:
        with self._lock:
            self._bumper = mask & 0x07

    def set_cliff(self, mask: int) -> None:
        with self._lock:
            self._cliff = mask & 0x07

    def set_wheel_drop(self, mask: int) -> None:
        with self._lock:
            self._wheel_drop = mask & 0x03

    def set_buttons(self, mask: int) -> None:
        with self._lock:
            self._buttons = mask & 0x07

    def set_battery(self, battery_dv: int, charger: int | None = None) -> None:
        with self._lock:
            self._battery_dv = max(0, min(255, battery_dv))
            if charger is not None:
                self._charger = charger & 0xFF

    # ---------------------------------------------------------------- observation

    @property
    def pose(self) -> VirtualPose:
        with self._lock:
            return VirtualPose(self._x, self._y, self._yaw, self._v, self._w)

    @property
    def base_control(self) -> BaseControl:
        with self._lock:
            return self._base_control

    @property
    def moving(self) -> bool:
        with self._lock:
            return self._base_control.speed_mmps != 0 or self._v != 0.0 or self._w != 0.0

    @property
    def last_stop_s(self) -> float | None:
        """time.monotonic() when a stopping Base Control last followed a moving one."""
        with self._lock:
            return self._last_stop_s

    @property
    def last_motion_command_s(self) -> float | None:
        with self._lock:
            return self._last_motion_command_s

    @property
    def commands_received(self) -> int:
        with self._lock:
            return self._commands_received

    @property
    def command_log(self) -> list[tuple[float, BaseControl]]:
        with self._lock:
            return list(self._command_log)

    @property
    def request_extras_received(self) -> int:
        with self._lock:
            return self._request_extras

    @property
    def gp_output(self) -> int:
        with self._lock:
            return self._gp_output

    @property
    def controller_gains(self) -> ControllerInfo:
        with self._lock:
            return self._gains

    @property
    def sounds(self) -> list[SubPayload]:
        with self._lock:
            return list(self._sounds)

    @property
    def packets_sent(self) -> int:
        with self._lock:
            return self._packets_sent

    @property
    def command_parser_stats(self) -> ParserStats:
        with self._lock:
            return replace(self._parser.stats)

    def wait_for(self, predicate: Callable[[VirtualKobuki], bool], timeout_s: float) -> bool:
        """Block until ``predicate(self)`` holds (checked after every command and step)."""
        deadline = time.monotonic() + timeout_s
        while True:
            if predicate(self):
                return True
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return False
            with self._changed:
                self._changed.wait(min(remaining, 0.05))

    # ---------------------------------------------------------------- the device thread

    def _wake(self) -> None:
        with contextlib.suppress(OSError):
            os.write(self._wake_w, b"\0")

    def _request(self, kind: str, arg: object, wait_s: float | None = None) -> None:
        done = threading.Event() if wait_s is not None else None
        self._requests.put((kind, arg, done))
        self._wake()
        if done is not None and not done.wait(wait_s):
            raise TimeoutError(f"virtual Kobuki did not {kind} within {wait_s} s")

    def _open_pty(self) -> None:
        master, slave = os.openpty()
        # Raw, so the line discipline neither echoes the feedback back into the command stream
        # nor rewrites 0x0D/0x0A bytes.
        tty.setraw(slave)
        os.set_blocking(master, False)
        name = os.ttyname(slave)
        link = self.config.symlink_path
        if link:
            tmp = f"{link}.{os.getpid()}.tmp"
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
            os.symlink(name, tmp)
            os.replace(tmp, link)  # atomic: a host never sees a half-made link
        # Our own slave fd stays open so the master does not read EIO while the host reopens.
        self._master, self._slave, self._slave_name = master, slave, name
        self._parser.reset()

    def _close_pty(self) -> None:
        link = self.config.symlink_path
        if link and self._slave_name:
            with contextlib.suppress(OSError):
                if os.readlink(link) == self._slave_name:
                    os.unlink(link)
        for fd in (self._master, self._slave):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._master = self._slave = None
        self._slave_name = None

    def _serve_requests(self) -> None:
        while True:
            try:
                kind, arg, done = self._requests.get_nowait()
            except queue.Empty:
                return
            if kind == "disconnect":
                self._close_pty()
            elif kind == "reconnect":
                if self._master is None:
                    self._open_pty()
            elif kind == "write" and isinstance(arg, bytes):
                self._write_raw(arg)
            if done is not None:
                done.set()

    def _run(self) -> None:
        period = self.config.period_s
        next_tick = time.monotonic() + period
        while not self._stop.is_set():
            self._serve_requests()
            timeout = max(0.0, next_tick - time.monotonic())
            fds = [self._wake_r] if self._master is None else [self._wake_r, self._master]
            try:
                readable, _, _ = select.select(fds, [], [], timeout)
            except (OSError, ValueError):
                readable = []
            if self._wake_r in readable:
                with contextlib.suppress(OSError):
                    os.read(self._wake_r, 4096)
            if self._master is not None and self._master in readable:
                self._read_commands()
            now = time.monotonic()
            if now >= next_tick:
                self._step(period)
                self._stream_feedback()
                next_tick += period
                # Behind by more than a period (an overloaded host): skip, never burst.
                if next_tick < now:
                    next_tick = now + period

    def _read_commands(self) -> None:
        assert self._master is not None
        try:
            data = os.read(self._master, 4096)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            # EIO: no slave end open at all right now; nothing to read.
            return
        replies: list[list[SubPayload]] = []
        now = time.monotonic()
        with self._changed:
            for packet in self._parser.feed(data):
                for command in packet.sub_payloads:
                    reply = self._apply_command(command, now)
                    if reply:
                        replies.append(reply)
            self._changed.notify_all()
        for reply in replies:
            self._send(encode_packet(reply))

    def _apply_command(self, command: SubPayload, now_s: float) -> list[SubPayload] | None:
        """Runs under the lock; returns sub-payloads to answer with, if any."""
        self._commands_received += 1
        if isinstance(command, BaseControl):
            previous = self._base_control
            self._base_control = command
            self._command_log.append((now_s, command))
            if command.speed_mmps != 0:
                self._last_motion_command_s = now_s
            elif previous.speed_mmps != 0:
                self._last_stop_s = now_s
            if self.config.motor_time_constant_s <= 0:
                self._v, self._w = base_control_to_velocity(
                    command.speed_mmps, command.radius_mm, self.config.wheelbase_m
                )
            return None
        if isinstance(command, RequestExtra):
            self._request_extras += 1
            cfg = self.config
            reply: list[SubPayload] = []
            if command.flags & RequestExtraFlag.HARDWARE_VERSION:
                hw = cfg.hardware_version
                reply.append(HardwareVersion(hw.major, hw.minor, hw.patch))
            if command.flags & RequestExtraFlag.FIRMWARE_VERSION:
                fw = cfg.firmware_version
                reply.append(FirmwareVersion(fw.major, fw.minor, fw.patch))
            if command.flags & RequestExtraFlag.UNIQUE_DEVICE_ID:
                reply.append(UniqueDeviceId(*cfg.udid))
            return reply or None
        if isinstance(command, GeneralPurposeOutput):
            self._gp_output = command.bits
        elif isinstance(command, SetControllerGain):
            self._gains = ControllerInfo(
                command.gain_type, command.p_milli, command.i_milli, command.d_milli
            )
        elif isinstance(command, GetControllerGain):
            return [self._gains]
        elif isinstance(command, Sound | SoundSequence):
            self._sounds.append(command)
        return None

    def _step(self, dt: float) -> None:
        cfg = self.config
        with self._changed:
            target_v, target_w = base_control_to_velocity(
                self._base_control.speed_mmps, self._base_control.radius_mm, cfg.wheelbase_m
            )
            if cfg.motor_time_constant_s > 0:
                alpha = 1.0 - math.exp(-dt / cfg.motor_time_constant_s)
                self._v += (target_v - self._v) * alpha
                self._w += (target_w - self._w) * alpha
            else:
                self._v, self._w = target_v, target_w
            v, w = self._v, self._w
            mid = self._yaw + 0.5 * w * dt
            self._x += v * math.cos(mid) * dt
            self._y += v * math.sin(mid) * dt
            self._yaw = wrap_angle(self._yaw + w * dt)
            self._heading = wrap_angle(self._heading + w * dt)
            left, right = wheel_speeds_mps(v, w, cfg.wheelbase_m)
            self._left_ticks += left * dt / METRES_PER_TICK
            self._right_ticks += right * dt / METRES_PER_TICK
            self._timestamp_ms = (self._timestamp_ms + int(round(dt * 1000))) & 0xFFFF
            self._changed.notify_all()

    def _feedback_packet(self) -> bytes:
        cfg = self.config
        with self._lock:
            v, w = self._v, self._w
            left, right = wheel_speeds_mps(v, w, cfg.wheelbase_m)
            pwm_left = max(-127, min(127, int(round(left / 0.7 * 100))))
            pwm_right = max(-127, min(127, int(round(right / 0.7 * 100))))
            core = CoreSensors(
                timestamp_ms=self._timestamp_ms,
                bumper=self._bumper,
                wheel_drop=self._wheel_drop,
                cliff=self._cliff,
                left_encoder=int(round(self._left_ticks)) & 0xFFFF,
                right_encoder=int(round(self._right_ticks)) & 0xFFFF,
                left_pwm=pwm_left,
                right_pwm=pwm_right,
                buttons=self._buttons,
                charger=self._charger,
                battery_dv=self._battery_dv,
                over_current=0,
            )
            inertia = Inertia(
                _int16(math.degrees(self._heading) * 100.0), _int16(math.degrees(w) * 100.0)
            )
            cliff_adc = CliffAdc(
                *(
                    _CLIFF_ADC_CLIFF if self._cliff & bit else _CLIFF_ADC_FLOOR
                    for bit in (0x01, 0x02, 0x04)
                )
            )
            # Idle motors draw little; moving ones about 0.3 A, in 10 mA units.
            current = Current(5 + min(200, int(abs(left) * 40)), 5 + min(200, int(abs(right) * 40)))
            gz = _int16(math.degrees(w) / GYRO_DEGPS_PER_DIGIT)
            gyro = RawGyro(
                self._gyro_frame, tuple((0, 0, gz) for _ in range(cfg.gyro_samples_per_packet))
            )
            self._gyro_frame = (self._gyro_frame + 1) & 0xFF
        subs: list[SubPayload] = [
            core,
            DockInfrared(0, 0, 0),
            inertia,
            cliff_adc,
            current,
            GeneralPurposeInput(0, (0, 0, 0, 0)),
        ]
        if cfg.gyro_samples_per_packet:
            subs.append(gyro)
        return encode_packet(subs)

    def _stream_feedback(self) -> None:
        with self._lock:
            streaming = self._streaming
        if streaming and self._master is not None:
            self._send(self._feedback_packet())

    def _send(self, packet: bytes) -> None:
        with self._lock:
            faults, rng = self._faults, self._rng
            data = bytearray(packet)
            prefix = b""
            if faults.garbage_probability and rng.random() < faults.garbage_probability:
                prefix = rng.randbytes(rng.randint(1, max(1, faults.garbage_max_bytes)))
            if faults.drop_byte_probability and rng.random() < faults.drop_byte_probability:
                del data[rng.randrange(len(data))]
            if faults.flip_bit_probability and rng.random() < faults.flip_bit_probability:
                data[rng.randrange(len(data))] ^= 1 << rng.randrange(8)
            self._packets_sent += 1
        self._write_raw(prefix + bytes(data))

    def _write_raw(self, data: bytes) -> None:
        fd = self._master
        if fd is None:
            return
        try:
            written = os.write(fd, data)
        except (BlockingIOError, InterruptedError):
            written = 0
        except OSError:
            written = 0
        if written < len(data):
            # A full tty buffer means nobody is reading; a real UART just loses the bytes.
            with self._lock:
                self._write_drops += 1
