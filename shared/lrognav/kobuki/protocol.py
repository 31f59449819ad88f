"""Kobuki serial protocol: sub-payload codecs, packet framing and a streaming packet parser.

Consumes raw bytes from the serial line (or a byte stream to write to it); produces typed
sub-payload dataclasses and framed packets. Every multi-byte field is little-endian.
Fields keep the wire's raw units (the unit is in the name: ``speed_mmps``, ``angle_cdeg`` for
hundredths of a degree, ``battery_dv`` for tenths of a volt); properties give SI values.

Packet: ``0xAA 0x55 LENGTH PAYLOAD CHECKSUM`` where PAYLOAD is LENGTH bytes of sub-payloads
``[ID][SIZE][DATA]`` and CHECKSUM is the XOR of LENGTH and every payload byte.
Source: the reference specs/kobuki_ros.md part A (A.2-A.6).

Command IDs (host -> robot) and feedback IDs (robot -> host) overlap (ID 1 is Base Control one
way and Basic Sensor Data the other), so every decoder takes a :class:`PacketDirection`.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Iterable, Sequence
from dataclasses import astuple, dataclass, field
from enum import Enum, IntEnum, IntFlag
from typing import ClassVar, Self

HEADER = b"\xaa\x55"
HEADER_0 = 0xAA
HEADER_1 = 0x55
# The docs give 3 as the smallest LENGTH (ID + SIZE + at least one data byte); refusing shorter
# ones also stops "AA 55 00 00" in line noise from counting as an empty packet.
MIN_PAYLOAD_LENGTH = 3
MAX_PAYLOAD_LENGTH = 255
# header (2) + length (1) + checksum (1)
FRAME_OVERHEAD = 4

SOUND_NOTE_FACTOR = 0.00000275  # note = 1 / (frequency_hz * factor), A.3


class PacketDirection(Enum):
    """Which way a packet travels; it decides which ID table decodes its sub-payloads."""

    COMMAND = "command"  # host -> robot
    FEEDBACK = "feedback"  # robot -> host


def checksum(data: bytes | bytearray | memoryview) -> int:
    """XOR of every byte of ``data`` (LENGTH plus payload when framing)."""
    # Folding a big integer halves the work per step; much faster than a per-byte Python loop.
    n = len(data)
    if n == 0:
        return 0
    x = int.from_bytes(data, "little")
    while n > 1:
        half = (n + 1) // 2
        shift = 8 * half
        x = (x >> shift) ^ (x & ((1 << shift) - 1))
        n = half
    return x


def frame_payload(payload: bytes) -> bytes:
    """Wrap a payload (concatenated sub-payloads) into a complete packet."""
    n = len(payload)
    if not MIN_PAYLOAD_LENGTH <= n <= MAX_PAYLOAD_LENGTH:
        raise ValueError(
            f"payload length {n} is out of range; expected {MIN_PAYLOAD_LENGTH}.."
            f"{MAX_PAYLOAD_LENGTH} bytes"
        )
    body = bytes((n,)) + payload
    return HEADER + body + bytes((checksum(body),))


# --------------------------------------------------------------------------------------------
# Sub-payload base
# --------------------------------------------------------------------------------------------


class SubPayload:
    """Base of every sub-payload dataclass.

    ``SUB_ID`` is the wire ID, ``SIZE`` the fixed DATA size (``None`` for variable-size ones,
    which override :meth:`size_ok`). Simple ones declare ``_FORMAT`` (a struct format whose
    fields are the dataclass fields in order) and inherit encode/decode.
    """

    __slots__ = ()
    SUB_ID: ClassVar[int]
    SIZE: ClassVar[int | None]
    _FORMAT: ClassVar[str] = ""

    @classmethod
    def size_ok(cls, size: int) -> bool:
        return size == cls.SIZE

    def encode_data(self) -> bytes:
        try:
            return struct.pack(self._FORMAT, *astuple(self))
        except struct.error as exc:
            raise ValueError(
                f"{type(self).__name__}{astuple(self)} does not fit the wire format "
                f"{self._FORMAT!r}: {exc}"
            ) from exc

    @classmethod
    def decode_data(cls, data: bytes | memoryview) -> Self:
        return cls(*struct.unpack(cls._FORMAT, data))

    def encode(self) -> bytes:
        """ID, SIZE and DATA: the sub-payload as it sits inside a packet payload."""
        data = self.encode_data()
        return bytes((self.SUB_ID, len(data))) + data


# --------------------------------------------------------------------------------------------
# Command sub-payloads (host -> robot), A.3
# --------------------------------------------------------------------------------------------


class CommandId(IntEnum):
    BASE_CONTROL = 1
    SOUND = 3
    SOUND_SEQUENCE = 4
    REQUEST_EXTRA = 9
    CHANGE_FRAME = 10
    REQUEST_EEPROM = 11
    GENERAL_PURPOSE_OUTPUT = 12
    SET_CONTROLLER_GAIN = 13
    GET_CONTROLLER_GAIN = 14


class SoundSequenceId(IntEnum):
    ON = 0
    OFF = 1
    RECHARGE = 2
    BUTTON = 3
    ERROR = 4
    CLEANING_START = 5
    CLEANING_END = 6


class RequestExtraFlag(IntFlag):
    HARDWARE_VERSION = 0x01
    FIRMWARE_VERSION = 0x02
    # 0x04 ("time") is commented out in the official driver.
    UNIQUE_DEVICE_ID = 0x08


# What the official driver asks for at start-up.
REQUEST_EXTRA_ALL = (
    RequestExtraFlag.HARDWARE_VERSION
    | RequestExtraFlag.FIRMWARE_VERSION
    | RequestExtraFlag.UNIQUE_DEVICE_ID
)


class GpOutputBit(IntFlag):
    DIGITAL_OUT_0 = 0x0001
    DIGITAL_OUT_1 = 0x0002
    DIGITAL_OUT_2 = 0x0004
    DIGITAL_OUT_3 = 0x0008
    POWER_3V3 = 0x0010
    POWER_5V = 0x0020
    POWER_12V_5A = 0x0040
    POWER_12V_1A5 = 0x0080
    LED1_RED = 0x0100
    LED1_GREEN = 0x0200
    LED2_RED = 0x0400
    LED2_GREEN = 0x0800


# The driver's start value: the four power rails on, LEDs and digital outputs off.
GP_OUTPUT_DEFAULT = 0x00F0


@dataclass(frozen=True, slots=True)
class BaseControl(SubPayload):
    """Drive along an arc: ``radius_mm`` 0 = straight, 1 = spin on the spot, else arc radius.

    On an arc ``speed_mmps`` is the outer wheel's speed, not the centre's (A.5).
    """

    SUB_ID: ClassVar[int] = CommandId.BASE_CONTROL
    SIZE: ClassVar[int | None] = 4
    _FORMAT: ClassVar[str] = "<hh"

    speed_mmps: int
    radius_mm: int


@dataclass(frozen=True, slots=True)
class Sound(SubPayload):
    """A tone: ``note`` = 1 / (frequency_hz * 0.00000275), truncated."""

    SUB_ID: ClassVar[int] = CommandId.SOUND
    SIZE: ClassVar[int | None] = 3
    _FORMAT: ClassVar[str] = "<HB"

    note: int
    duration_ms: int

    @classmethod
    def from_frequency(cls, frequency_hz: float, duration_ms: int) -> Sound:
        if not (math.isfinite(frequency_hz) and frequency_hz > 0):
            raise ValueError(f"frequency_hz must be a positive finite number, got {frequency_hz}")
        return cls(int(1.0 / (frequency_hz * SOUND_NOTE_FACTOR)), duration_ms)

    @property
    def frequency_hz(self) -> float:
        return 1.0 / (self.note * SOUND_NOTE_FACTOR) if self.note else 0.0


@dataclass(frozen=True, slots=True)
class SoundSequence(SubPayload):
    SUB_ID: ClassVar[int] = CommandId.SOUND_SEQUENCE
    SIZE: ClassVar[int | None] = 1
    _FORMAT: ClassVar[str] = "<B"

    sequence: int  # a SoundSequenceId value

    @classmethod
    def decode_data(cls, data: bytes | memoryview) -> SoundSequence:
        (value,) = struct.unpack(cls._FORMAT, data)
        # Unknown values stay plain ints: the parser must not raise on what the wire carries.
        return cls(SoundSequenceId(value) if value in SoundSequenceId._value2member_map_ else value)


@dataclass(frozen=True, slots=True)
class RequestExtra(SubPayload):
    SUB_ID: ClassVar[int] = CommandId.REQUEST_EXTRA
    SIZE: ClassVar[int | None] = 2
    _FORMAT: ClassVar[str] = "<H"

    flags: int  # RequestExtraFlag bits


@dataclass(frozen=True, slots=True)
class ChangeFrame(SubPayload):
    """Driver enum only ("reserved" in the docs); never sent by the driver."""

    SUB_ID: ClassVar[int] = CommandId.CHANGE_FRAME
    SIZE: ClassVar[int | None] = 1
    _FORMAT: ClassVar[str] = "<B"

    frame_id: int


@dataclass(frozen=True, slots=True)
class RequestEeprom(SubPayload):
    """Driver enum only ("reserved" in the docs); the answer is feedback ID 15."""

    SUB_ID: ClassVar[int] = CommandId.REQUEST_EEPROM
    SIZE: ClassVar[int | None] = 1
    _FORMAT: ClassVar[str] = "<B"

    frame_id: int


@dataclass(frozen=True, slots=True)
class GeneralPurposeOutput(SubPayload):
    """All digital outputs, power rails and LEDs in one word: send the whole state each time."""

    SUB_ID: ClassVar[int] = CommandId.GENERAL_PURPOSE_OUTPUT
    SIZE: ClassVar[int | None] = 2
    _FORMAT: ClassVar[str] = "<H"

    bits: int  # GpOutputBit bits


@dataclass(frozen=True, slots=True)
class SetControllerGain(SubPayload):
    """Wheel PID gains, each sent as gain x 1000; ``gain_type`` 0 = factory, 1 = user."""

    SUB_ID: ClassVar[int] = CommandId.SET_CONTROLLER_GAIN
    SIZE: ClassVar[int | None] = 13
    _FORMAT: ClassVar[str] = "<BIII"

    gain_type: int
    p_milli: int
    i_milli: int
    d_milli: int


@dataclass(frozen=True, slots=True)
class GetControllerGain(SubPayload):
    """Asks for feedback ID 21 (Controller Info); the single data byte is unused (0)."""

    SUB_ID: ClassVar[int] = CommandId.GET_CONTROLLER_GAIN
    SIZE: ClassVar[int | None] = 1
    _FORMAT: ClassVar[str] = "<B"

    unused: int = 0


# --------------------------------------------------------------------------------------------
# Feedback sub-payloads (robot -> host), A.4
# --------------------------------------------------------------------------------------------


class FeedbackId(IntEnum):
    CORE_SENSORS = 1
    DOCK_INFRARED = 3
    INERTIA = 4
    CLIFF_ADC = 5
    CURRENT = 6
    HARDWARE_VERSION = 10
    FIRMWARE_VERSION = 11
    RAW_GYRO = 13
    EEPROM = 15
    GENERAL_PURPOSE_INPUT = 16
    UNIQUE_DEVICE_ID = 19
    CONTROLLER_INFO = 21


class BumperFlag(IntFlag):
    RIGHT = 0x01
    CENTRE = 0x02
    LEFT = 0x04


class WheelDropFlag(IntFlag):
    RIGHT = 0x01
    LEFT = 0x02


class CliffFlag(IntFlag):
    RIGHT = 0x01
    CENTRE = 0x02
    LEFT = 0x04


class ButtonFlag(IntFlag):
    B0 = 0x01
    B1 = 0x02
    B2 = 0x04


class OverCurrentFlag(IntFlag):
    LEFT = 0x01
    RIGHT = 0x02


class DockIrFlag(IntFlag):
    NEAR_LEFT = 0x01
    NEAR_CENTER = 0x02
    NEAR_RIGHT = 0x04
    FAR_CENTER = 0x08
    FAR_LEFT = 0x10
    FAR_RIGHT = 0x20


CHARGER_STATE_MASK = 0x0F
CHARGER_ADAPTER_BIT = 0x10


class ChargerState(IntEnum):
    """Low nibble of the core ``charger`` byte."""

    DISCHARGING = 0
    CHARGED = 2
    CHARGING = 6


class PowerSource(Enum):
    NONE = "none"  # discharging: on battery
    DOCK = "dock"
    ADAPTER = "adapter"


@dataclass(frozen=True, slots=True)
class CoreSensors(SubPayload):
    """Basic Sensor Data (ID 1), streamed at 50 Hz."""

    SUB_ID: ClassVar[int] = FeedbackId.CORE_SENSORS
    SIZE: ClassVar[int | None] = 15
    _FORMAT: ClassVar[str] = "<HBBBHHbbBBBB"

    timestamp_ms: int = 0  # firmware clock, wraps at 65536
    bumper: int = 0  # BumperFlag bits
    wheel_drop: int = 0  # WheelDropFlag bits
    cliff: int = 0  # CliffFlag bits
    left_encoder: int = 0  # uint16 ticks, wraps
    right_encoder: int = 0
    left_pwm: int = 0  # int8, negative = backwards
    right_pwm: int = 0
    buttons: int = 0  # ButtonFlag bits
    charger: int = 0  # low nibble ChargerState, bit 0x10 = on the adapter
    battery_dv: int = 0  # tenths of a volt
    over_current: int = 0  # OverCurrentFlag bits

    @property
    def battery_v(self) -> float:
        return self.battery_dv / 10.0

    @property
    def charger_state(self) -> ChargerState | None:
        """None for a nibble the docs do not define."""
        nibble = self.charger & CHARGER_STATE_MASK
        return ChargerState(nibble) if nibble in ChargerState._value2member_map_ else None

    @property
    def power_source(self) -> PowerSource:
        if (self.charger & CHARGER_STATE_MASK) == ChargerState.DISCHARGING:
            return PowerSource.NONE
        return PowerSource.ADAPTER if self.charger & CHARGER_ADAPTER_BIT else PowerSource.DOCK


@dataclass(frozen=True, slots=True)
class DockInfrared(SubPayload):
    SUB_ID: ClassVar[int] = FeedbackId.DOCK_INFRARED
    SIZE: ClassVar[int | None] = 3
    _FORMAT: ClassVar[str] = "<BBB"

    right: int = 0  # DockIrFlag bits per receiver
    central: int = 0
    left: int = 0


@dataclass(frozen=True, slots=True)
class Inertia(SubPayload):
    """Factory-calibrated yaw from the gyro, hundredths of a degree (and per second)."""

    SUB_ID: ClassVar[int] = FeedbackId.INERTIA
    SIZE: ClassVar[int | None] = 7
    _FORMAT: ClassVar[str] = "<hhBBB"

    angle_cdeg: int = 0
    angle_rate_cdegps: int = 0

    def encode_data(self) -> bytes:
        try:
            # The three trailing bytes are unused by the firmware and the driver.
            return struct.pack(self._FORMAT, self.angle_cdeg, self.angle_rate_cdegps, 0, 0, 0)
        except struct.error as exc:
            raise ValueError(
                f"Inertia angle_cdeg={self.angle_cdeg} angle_rate_cdegps="
                f"{self.angle_rate_cdegps} must each fit int16: {exc}"
            ) from exc

    @classmethod
    def decode_data(cls, data: bytes | memoryview) -> Inertia:
        angle, rate, _, _, _ = struct.unpack(cls._FORMAT, data)
        return cls(angle, rate)

    @property
    def angle_rad(self) -> float:
        return math.radians(self.angle_cdeg / 100.0)

    @property
    def angle_rate_radps(self) -> float:
        return math.radians(self.angle_rate_cdegps / 100.0)


@dataclass(frozen=True, slots=True)
class CliffAdc(SubPayload):
    """Raw 12-bit cliff PSD readings (0-4095 for 0-3.3 V), not linear in distance."""

    SUB_ID: ClassVar[int] = FeedbackId.CLIFF_ADC
    SIZE: ClassVar[int | None] = 6
    _FORMAT: ClassVar[str] = "<HHH"

    right: int = 0
    central: int = 0
    left: int = 0


@dataclass(frozen=True, slots=True)
class Current(SubPayload):
    """Motor currents in units of 10 mA (one byte each, whatever the docs' table says)."""

    SUB_ID: ClassVar[int] = FeedbackId.CURRENT
    SIZE: ClassVar[int | None] = 2
    _FORMAT: ClassVar[str] = "<BB"

    left_10ma: int = 0
    right_10ma: int = 0

    @property
    def left_a(self) -> float:
        return self.left_10ma * 0.01

    @property
    def right_a(self) -> float:
        return self.right_10ma * 0.01


@dataclass(frozen=True, slots=True)
class Version:
    major: int
    minor: int
    patch: int

    def __str__(self) -> str:
        return f"{self.major}.{self.minor}.{self.patch}"


class _VersionSubPayload(SubPayload):
    """SIZE 4: patch, minor, major, 0. Old firmware sends SIZE 2 with a decimal-coded uint16."""

    __slots__ = ()
    SIZE: ClassVar[int | None] = 4
    _FORMAT: ClassVar[str] = "<BBBB"
    major: int
    minor: int
    patch: int

    @classmethod
    def size_ok(cls, size: int) -> bool:
        return size in (2, 4)

    def encode_data(self) -> bytes:
        try:
            return struct.pack(self._FORMAT, self.patch, self.minor, self.major, 0)
        except struct.error as exc:
            raise ValueError(
                f"{type(self).__name__} {self.major}.{self.minor}.{self.patch}: each part must "
                f"fit 0..255: {exc}"
            ) from exc

    @classmethod
    def decode_data(cls, data: bytes | memoryview) -> Self:
        if len(data) == 2:
            return cls(*cls._legacy(struct.unpack("<H", data)[0]))
        patch, minor, major, _ = struct.unpack(cls._FORMAT, data)
        return cls(major, minor, patch)

    @classmethod
    def _legacy(cls, value: int) -> tuple[int, int, int]:
        return value // 100, (value // 10) % 10, value % 10

    @property
    def version(self) -> Version:
        return Version(self.major, self.minor, self.patch)


@dataclass(frozen=True, slots=True)
class HardwareVersion(_VersionSubPayload):
    SUB_ID: ClassVar[int] = FeedbackId.HARDWARE_VERSION

    major: int
    minor: int
    patch: int


# Old SIZE-2 firmware values the docs list (A.4); anything else is read as decimal digits.
_LEGACY_FIRMWARE = {
    123: (1, 0, 0),
    10100: (1, 1, 0),
    110: (1, 1, 0),
    10101: (1, 1, 1),
    111: (1, 1, 1),
}


@dataclass(frozen=True, slots=True)
class FirmwareVersion(_VersionSubPayload):
    SUB_ID: ClassVar[int] = FeedbackId.FIRMWARE_VERSION

    major: int
    minor: int
    patch: int

    @classmethod
    def _legacy(cls, value: int) -> tuple[int, int, int]:
        if value in _LEGACY_FIRMWARE:
            return _LEGACY_FIRMWARE[value]
        if value >= 10000:
            return value // 10000, (value // 100) % 100, value % 100
        return value // 100, (value // 10) % 10, value % 10


GYRO_DEGPS_PER_DIGIT = 0.00875


@dataclass(frozen=True, slots=True)
class RawGyro(SubPayload):
    """Raw 3-axis gyro samples (2-3 per packet); each axis reads as int16 digits.

    The sensor is turned 90 deg CCW about z, so robot wx = -k*y, wy = +k*x, wz = +k*z with
    k = 0.00875 deg/s per digit (A.4).
    """

    SUB_ID: ClassVar[int] = FeedbackId.RAW_GYRO
    SIZE: ClassVar[int | None] = None

    frame_id: int = 0
    samples: tuple[tuple[int, int, int], ...] = ()

    @classmethod
    def size_ok(cls, size: int) -> bool:
        return size >= 2 and (size - 2) % 6 == 0

    def encode_data(self) -> bytes:
        n_values = 3 * len(self.samples)
        if not 0 <= self.frame_id <= 255 or n_values > 249:
            raise ValueError(
                f"RawGyro frame_id={self.frame_id} must be 0..255 and it may hold at most 41 "
                f"samples, got {len(self.samples)}"
            )
        try:
            flat = [v for sample in self.samples for v in sample]
            return struct.pack(f"<BB{n_values}h", self.frame_id, n_values, *flat)
        except struct.error as exc:
            raise ValueError(f"RawGyro samples must be int16 triples: {exc}") from exc

    @classmethod
    def decode_data(cls, data: bytes | memoryview) -> RawGyro:
        frame_id, n_values = data[0], data[1]
        count = (len(data) - 2) // 2
        # n_values must agree with SIZE; a disagreeing one is a corrupt sub-payload.
        if n_values != count:
            raise ValueError(f"RawGyro n_values={n_values} disagrees with SIZE {len(data)}")
        flat = struct.unpack_from(f"<{count}h", data, 2)
        return cls(frame_id, tuple(tuple(flat[i : i + 3]) for i in range(0, count, 3)))

    def robot_rates_radps(self) -> list[tuple[float, float, float]]:
        """Each sample as robot-frame (wx, wy, wz) in rad/s."""
        k = math.radians(GYRO_DEGPS_PER_DIGIT)
        return [(-k * y, k * x, k * z) for x, y, z in self.samples]


@dataclass(frozen=True, slots=True)
class Eeprom(SubPayload):
    SUB_ID: ClassVar[int] = FeedbackId.EEPROM
    SIZE: ClassVar[int | None] = 17

    frame_id: int = 0
    data: bytes = bytes(16)

    def encode_data(self) -> bytes:
        if not 0 <= self.frame_id <= 255 or len(self.data) != 16:
            raise ValueError(
                f"Eeprom needs frame_id 0..255 and exactly 16 data bytes, got frame_id="
                f"{self.frame_id} and {len(self.data)} bytes"
            )
        return bytes((self.frame_id,)) + bytes(self.data)

    @classmethod
    def decode_data(cls, data: bytes | memoryview) -> Eeprom:
        return cls(data[0], bytes(data[1:]))


@dataclass(frozen=True, slots=True)
class GeneralPurposeInput(SubPayload):
    """Digital inputs (bits 0x01-0x08) and four 12-bit analog inputs (0-3.3 V)."""

    SUB_ID: ClassVar[int] = FeedbackId.GENERAL_PURPOSE_INPUT
    SIZE: ClassVar[int | None] = 16
    _FORMAT: ClassVar[str] = "<H4H3H"

    digital_in: int = 0
    analog_in: tuple[int, int, int, int] = (0, 0, 0, 0)

    def encode_data(self) -> bytes:
        try:
            return struct.pack(self._FORMAT, self.digital_in, *self.analog_in, 0, 0, 0)
        except struct.error as exc:
            raise ValueError(
                f"GeneralPurposeInput digital_in={self.digital_in} analog_in={self.analog_in} "
                f"must be uint16 values, four analog: {exc}"
            ) from exc

    @classmethod
    def decode_data(cls, data: bytes | memoryview) -> GeneralPurposeInput:
        values = struct.unpack(cls._FORMAT, data)
        return cls(values[0], tuple(values[1:5]))


@dataclass(frozen=True, slots=True)
class UniqueDeviceId(SubPayload):
    SUB_ID: ClassVar[int] = FeedbackId.UNIQUE_DEVICE_ID
    SIZE: ClassVar[int | None] = 12
    _FORMAT: ClassVar[str] = "<III"

    udid0: int
    udid1: int
    udid2: int

    def __str__(self) -> str:
        return f"{self.udid0}-{self.udid1}-{self.udid2}"


@dataclass(frozen=True, slots=True)
class ControllerInfo(SubPayload):
    """Wheel PID gains x 1000; defaults P=100000, I=100, D=2000."""

    SUB_ID: ClassVar[int] = FeedbackId.CONTROLLER_INFO
    SIZE: ClassVar[int | None] = 13
    _FORMAT: ClassVar[str] = "<BIII"

    gain_type: int
    p_milli: int
    i_milli: int
    d_milli: int


COMMAND_TYPES: dict[int, type[SubPayload]] = {
    cls.SUB_ID: cls
    for cls in (
        BaseControl,
        Sound,
        SoundSequence,
        RequestExtra,
        ChangeFrame,
        RequestEeprom,
        GeneralPurposeOutput,
        SetControllerGain,
        GetControllerGain,
    )
}

FEEDBACK_TYPES: dict[int, type[SubPayload]] = {
    cls.SUB_ID: cls
    for cls in (
        CoreSensors,
        DockInfrared,
        Inertia,
        CliffAdc,
        Current,
        HardwareVersion,
        FirmwareVersion,
        RawGyro,
        Eeprom,
        GeneralPurposeInput,
        UniqueDeviceId,
        ControllerInfo,
    )
}

_TYPES = {PacketDirection.COMMAND: COMMAND_TYPES, PacketDirection.FEEDBACK: FEEDBACK_TYPES}


def encode_packet(sub_payloads: Iterable[SubPayload]) -> bytes:
    """One framed packet holding ``sub_payloads`` back to back."""
    return frame_payload(b"".join(sp.encode() for sp in sub_payloads))


def encode_command(command: SubPayload) -> bytes:
    """One framed packet with a single command sub-payload, as the official driver sends."""
    if type(command).SUB_ID not in COMMAND_TYPES or COMMAND_TYPES[command.SUB_ID] is not type(
        command
    ):
        raise ValueError(f"{type(command).__name__} is not a command sub-payload")
    return frame_payload(command.encode())


# --------------------------------------------------------------------------------------------
# Payload walking and the streaming parser
# --------------------------------------------------------------------------------------------


def split_payload(payload: bytes | memoryview) -> list[tuple[int, memoryview]] | None:
    """``(id, data)`` for each sub-payload, or None when the chain does not tile the payload.

    Real firmware always tiles its payload exactly, and no sub-payload in either direction has
    SIZE 0. A chain that runs past the end, or holds a SIZE 0 entry, is line noise that passed
    the checksum: runs of zero bytes (unused feedback words, padding) would otherwise tile as
    ``00 00`` pairs and let a false header swallow real packets.
    """
    view = memoryview(payload)
    n = len(view)
    out = []
    offset = 0
    while offset < n:
        if offset + 2 > n:
            return None
        size = view[offset + 1]
        if size == 0:
            return None
        end = offset + 2 + size
        if end > n:
            return None
        out.append((view[offset], view[offset + 2 : end]))
        offset = end
    return out


def decode_payload(
    payload: bytes | memoryview, direction: PacketDirection
) -> tuple[list[SubPayload], int] | None:
    """Decoded sub-payloads and how many were skipped (unknown ID, wrong SIZE, bad content).

    None when the sub-payload chain does not tile the payload.
    """
    parts = split_payload(payload)
    if parts is None:
        return None
    types = _TYPES[direction]
    decoded: list[SubPayload] = []
    skipped = 0
    for sub_id, data in parts:
        cls = types.get(sub_id)
        # The official driver skips a known ID with the wrong SIZE exactly like an unknown one.
        if cls is None or not cls.size_ok(len(data)):
            skipped += 1
            continue
        try:
            decoded.append(cls.decode_data(data))
        except (ValueError, struct.error):
            skipped += 1
    return decoded, skipped


@dataclass(frozen=True, slots=True)
class Packet:
    """One complete, checksum-valid packet."""

    payload: bytes
    sub_payloads: tuple[SubPayload, ...]
    skipped_sub_payloads: int = 0

    def find(self, cls: type[SubPayload]) -> SubPayload | None:
        for sp in self.sub_payloads:
            if type(sp) is cls:
                return sp
        return None


@dataclass(slots=True)
class ParserStats:
    packets: int = 0
    bytes_in: int = 0
    bytes_discarded: int = 0  # bytes that ended up in no valid packet
    bad_checksums: int = 0
    bad_lengths: int = 0  # LENGTH below the protocol minimum
    malformed: int = 0  # checksum passed but the sub-payload chain did not tile
    resyncs: int = 0  # times a valid packet came after discarded bytes
    skipped_sub_payloads: int = 0


@dataclass
class PacketParser:
    """Streaming parser: feed byte chunks of any size, get back complete valid packets.

    Works like the official driver (search 0xAA 0x55, read LENGTH, read LENGTH+1 bytes, check
    XOR) with one difference that matters on a noisy line: when a candidate fails, only its first
    byte is dropped and the search restarts right after it, so a real packet that a false header's
    LENGTH swallowed is still found. Bytes stay buffered until they are either part of a valid
    packet or known to be garbage, so no half packet is ever returned.
    """

    direction: PacketDirection = PacketDirection.FEEDBACK
    stats: ParserStats = field(default_factory=ParserStats)
    _buf: bytearray = field(default_factory=bytearray, repr=False)
    _pos: int = field(default=0, repr=False)
    _lost_sync: bool = field(default=False, repr=False)

    def reset(self) -> None:
        """Drop buffered bytes (after a reconnect they belong to a stream that no longer exists)."""
        pending = len(self._buf) - self._pos
        if pending:
            self.stats.bytes_discarded += pending
        self._buf.clear()
        self._pos = 0
        self._lost_sync = False

    @property
    def pending_bytes(self) -> int:
        return len(self._buf) - self._pos

    def _discard(self, n: int) -> None:
        self._pos += n
        self.stats.bytes_discarded += n
        self._lost_sync = True

    def feed(self, chunk: bytes | bytearray | memoryview) -> list[Packet]:
        """Append ``chunk`` to the stream and return every packet it completed, in order."""
        buf = self._buf
        buf += chunk
        self.stats.bytes_in += len(chunk)
        out: list[Packet] = []
        stats = self.stats
        while True:
            start = buf.find(HEADER, self._pos)
            if start < 0:
                # A trailing 0xAA may be the first half of the next header.
                keep = 1 if len(buf) > self._pos and buf[-1] == HEADER_0 else 0
                drop = len(buf) - self._pos - keep
                if drop:
                    self._discard(drop)
                break
            if start > self._pos:
                self._discard(start - self._pos)
            if len(buf) - start < 3:
                break
            length = buf[start + 2]
            if length < MIN_PAYLOAD_LENGTH:
                stats.bad_lengths += 1
                self._discard(1)
                continue
            end = start + 3 + length + 1
            if len(buf) < end:
                break
            if checksum(memoryview(buf)[start + 2 : end]) != 0:
                stats.bad_checksums += 1
                self._discard(1)
                continue
            payload = bytes(buf[start + 3 : end - 1])
            decoded = decode_payload(payload, self.direction)
            if decoded is None:
                stats.malformed += 1
                self._discard(1)
                continue
            subs, skipped = decoded
            stats.packets += 1
            stats.skipped_sub_payloads += skipped
            if self._lost_sync:
                stats.resyncs += 1
                self._lost_sync = False
            out.append(Packet(payload, tuple(subs), skipped))
            self._pos = end
        # Compact only now and then: deleting the consumed prefix on every feed is quadratic.
        if self._pos > 4096 or self._pos == len(buf):
            del buf[: self._pos]
            self._pos = 0
        return out


# --------------------------------------------------------------------------------------------
# The aggregate view of one feedback packet
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class FeedbackFrame:
    """Everything one feedback packet carried, one optional field per sub-payload kind."""

    core: CoreSensors | None = None
    dock_ir: DockInfrared | None = None
    inertia: Inertia | None = None
    cliff_adc: CliffAdc | None = None
    current: Current | None = None
    hardware_version: HardwareVersion | None = None
    firmware_version: FirmwareVersion | None = None
    raw_gyro: RawGyro | None = None
    eeprom: Eeprom | None = None
    gp_input: GeneralPurposeInput | None = None
    udid: UniqueDeviceId | None = None
    controller_info: ControllerInfo | None = None

    @classmethod
    def from_sub_payloads(cls, sub_payloads: Sequence[SubPayload]) -> FeedbackFrame:
        values: dict[str, SubPayload] = {}
        for sp in sub_payloads:
            name = _FRAME_FIELD.get(type(sp))
            if name is None:
                raise ValueError(
                    f"{type(sp).__name__} is not a feedback sub-payload; expected one of "
                    f"{sorted(c.__name__ for c in _FRAME_FIELD)}"
                )
            values[name] = sp  # the last one wins if a packet repeats an ID
        return cls(**values)

    @classmethod
    def from_packet(cls, packet: Packet) -> FeedbackFrame:
        return cls.from_sub_payloads(packet.sub_payloads)

    def sub_payloads(self) -> list[SubPayload]:
        return [
            getattr(self, name) for name in _FRAME_FIELD.values() if getattr(self, name) is not None
        ]

    def encode(self) -> bytes:
        return encode_packet(self.sub_payloads())


_FRAME_FIELD: dict[type[SubPayload], str] = {
    CoreSensors: "core",
    DockInfrared: "dock_ir",
    Inertia: "inertia",
    CliffAdc: "cliff_adc",
    Current: "current",
    HardwareVersion: "hardware_version",
    FirmwareVersion: "firmware_version",
    RawGyro: "raw_gyro",
    Eeprom: "eeprom",
    GeneralPurposeInput: "gp_input",
    UniqueDeviceId: "udid",
    ControllerInfo: "controller_info",
}
