"""Protocol: golden bytes from the spec (A.6), round trips of every sub-payload, and the
streaming parser under chunking, garbage, truncation, bad checksums and pure noise."""

from __future__ import annotations

import random

import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from lrognav.kobuki.kinematics import velocity_to_base_control
from lrognav.kobuki.protocol import (
    COMMAND_TYPES,
    FEEDBACK_TYPES,
    BaseControl,
    ChangeFrame,
    CliffAdc,
    ControllerInfo,
    CoreSensors,
    Current,
    DockInfrared,
    Eeprom,
    FeedbackFrame,
    FirmwareVersion,
    GeneralPurposeInput,
    GeneralPurposeOutput,
    GetControllerGain,
    HardwareVersion,
    Inertia,
    PacketDirection,
    PacketParser,
    RawGyro,
    RequestEeprom,
    RequestExtra,
    SetControllerGain,
    Sound,
    SoundSequence,
    SoundSequenceId,
    UniqueDeviceId,
    checksum,
    decode_payload,
    encode_command,
    encode_packet,
    frame_payload,
    split_payload,
)

SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])

# ---------------------------------------------------------------------------- golden bytes (A.6)

GOLDEN_VELOCITY = [
    (0.2, 0.0, "AA 55 06 01 04 C8 00 00 00 CB"),
    (0.0, 1.0, "AA 55 06 01 04 73 00 01 00 71"),
    (0.0, -1.0, "AA 55 06 01 04 8D FF 01 00 70"),
    (0.2, 0.5, "AA 55 06 01 04 01 01 90 01 92"),
    (0.2, -0.5, "AA 55 06 01 04 01 01 70 FE 8D"),
    (-0.2, 0.5, "AA 55 06 01 04 FF FE 70 FE 8C"),
    (-0.15, 0.0, "AA 55 06 01 04 6A FF 00 00 96"),
    (0.0, 0.0, "AA 55 06 01 04 00 00 00 00 03"),
]

GOLDEN_COMMANDS = [
    (SoundSequence(SoundSequenceId.ON), "AA 55 03 04 01 00 06"),
    (RequestExtra(0x000B), "AA 55 04 09 02 0B 00 04"),
    (GeneralPurposeOutput(0x00F0), "AA 55 04 0C 02 F0 00 FA"),
    (GetControllerGain(), "AA 55 03 0E 01 00 0C"),
    (
        SetControllerGain(1, 100000, 100, 2000),
        "AA 55 0F 0D 0D 01 A0 86 01 00 64 00 00 00 D0 07 00 00 9A",
    ),
    (Sound.from_frequency(440.0, 100), "AA 55 05 03 03 3A 03 64 58"),
]

GOLDEN_FEEDBACK = bytes.fromhex(
    "AA 55 1A 01 0F 34 12 00 00 00 E8 03 D0 07 00 00 00 00 A0 00 04 07 28 23 6A FF 00 00 00 33"
)


@pytest.mark.parametrize(("linear_mps", "angular_radps", "hex_bytes"), GOLDEN_VELOCITY)
def test_base_control_golden(linear_mps: float, angular_radps: float, hex_bytes: str) -> None:
    packet = encode_command(velocity_to_base_control(linear_mps, angular_radps))
    assert packet == bytes.fromhex(hex_bytes)
    (decoded,) = PacketParser(PacketDirection.COMMAND).feed(packet)
    assert decoded.sub_payloads == (velocity_to_base_control(linear_mps, angular_radps),)


@pytest.mark.parametrize(("command", "hex_bytes"), GOLDEN_COMMANDS)
def test_command_golden(command, hex_bytes: str) -> None:
    assert encode_command(command) == bytes.fromhex(hex_bytes)
    (decoded,) = PacketParser(PacketDirection.COMMAND).feed(bytes.fromhex(hex_bytes))
    assert decoded.sub_payloads == (command,)


def test_two_sub_payloads_golden() -> None:
    packet = encode_packet([BaseControl(0, 0), SoundSequence(SoundSequenceId.BUTTON)])
    assert packet == bytes.fromhex("AA 55 09 01 04 00 00 00 00 04 01 03 0A")
    (decoded,) = PacketParser(PacketDirection.COMMAND).feed(packet)
    assert decoded.sub_payloads == (BaseControl(0, 0), SoundSequence(SoundSequenceId.BUTTON))


def test_feedback_golden() -> None:
    assert checksum(GOLDEN_FEEDBACK[2:]) == 0
    (packet,) = PacketParser(PacketDirection.FEEDBACK).feed(GOLDEN_FEEDBACK)
    frame = FeedbackFrame.from_packet(packet)
    assert frame.core == CoreSensors(
        timestamp_ms=0x1234, left_encoder=1000, right_encoder=2000, battery_dv=160
    )
    assert frame.core.battery_v == pytest.approx(16.0)
    assert frame.inertia == Inertia(9000, -150)
    assert frame.inertia.angle_rad == pytest.approx(1.5707963, abs=1e-6)
    assert frame.inertia.angle_rate_radps == pytest.approx(-0.0261799, abs=1e-6)
    assert frame.encode() == GOLDEN_FEEDBACK


def test_sound_note_matches_driver() -> None:
    assert Sound.from_frequency(440.0, 100).note == 826
    assert Sound(826, 100).frequency_hz == pytest.approx(440.0, rel=1e-3)


def test_legacy_two_byte_versions() -> None:
    parts = decode_payload(bytes([10, 2]) + (104).to_bytes(2, "little"), PacketDirection.FEEDBACK)
    assert parts is not None
    assert parts[0] == [HardwareVersion(1, 0, 4)]
    for raw, expected in ((123, (1, 0, 0)), (10100, (1, 1, 0)), (111, (1, 1, 1))):
        parts = decode_payload(bytes([11, 2]) + raw.to_bytes(2, "little"), PacketDirection.FEEDBACK)
        assert parts is not None
        assert parts[0] == [FirmwareVersion(*expected)]


def test_encode_errors_name_the_problem() -> None:
    with pytest.raises(ValueError, match="BaseControl"):
        BaseControl(40000, 0).encode()
    with pytest.raises(ValueError, match="payload length 0"):
        frame_payload(b"")
    with pytest.raises(ValueError, match="not a command"):
        encode_command(CoreSensors())
    with pytest.raises(ValueError, match="16 data bytes"):
        Eeprom(0, b"short").encode()


# ---------------------------------------------------------------------------- strategies

u8 = st.integers(0, 0xFF)
i8 = st.integers(-128, 127)
u16 = st.integers(0, 0xFFFF)
i16 = st.integers(-32768, 32767)
u32 = st.integers(0, 0xFFFFFFFF)

COMMAND_STRATEGIES = {
    BaseControl: st.builds(BaseControl, i16, i16),
    Sound: st.builds(Sound, u16, u8),
    SoundSequence: st.builds(SoundSequence, u8),
    RequestExtra: st.builds(RequestExtra, u16),
    ChangeFrame: st.builds(ChangeFrame, u8),
    RequestEeprom: st.builds(RequestEeprom, u8),
    GeneralPurposeOutput: st.builds(GeneralPurposeOutput, u16),
    SetControllerGain: st.builds(SetControllerGain, u8, u32, u32, u32),
    GetControllerGain: st.builds(GetControllerGain, u8),
}

FEEDBACK_STRATEGIES = {
    CoreSensors: st.builds(CoreSensors, u16, u8, u8, u8, u16, u16, i8, i8, u8, u8, u8, u8),
    DockInfrared: st.builds(DockInfrared, u8, u8, u8),
    Inertia: st.builds(Inertia, i16, i16),
    CliffAdc: st.builds(CliffAdc, u16, u16, u16),
    Current: st.builds(Current, u8, u8),
    HardwareVersion: st.builds(HardwareVersion, u8, u8, u8),
    FirmwareVersion: st.builds(FirmwareVersion, u8, u8, u8),
    RawGyro: st.builds(RawGyro, u8, st.lists(st.tuples(i16, i16, i16), max_size=41).map(tuple)),
    Eeprom: st.builds(Eeprom, u8, st.binary(min_size=16, max_size=16)),
    GeneralPurposeInput: st.builds(GeneralPurposeInput, u16, st.tuples(u16, u16, u16, u16)),
    UniqueDeviceId: st.builds(UniqueDeviceId, u32, u32, u32),
    ControllerInfo: st.builds(ControllerInfo, u8, u32, u32, u32),
}


def test_strategies_cover_every_sub_payload() -> None:
    assert set(COMMAND_STRATEGIES) == set(COMMAND_TYPES.values())
    assert set(FEEDBACK_STRATEGIES) == set(FEEDBACK_TYPES.values())


any_command = st.one_of(*COMMAND_STRATEGIES.values())
any_feedback = st.one_of(*FEEDBACK_STRATEGIES.values())


def _fits(subs) -> bool:
    return 3 <= sum(len(sp.encode()) for sp in subs) <= 255


command_packets = st.lists(any_command, min_size=1, max_size=8).filter(_fits)
feedback_packets = st.lists(any_feedback, min_size=1, max_size=6).filter(_fits)


@SETTINGS
@given(st.one_of(*(s.map(lambda x: [x]) for s in COMMAND_STRATEGIES.values())))
def test_every_command_type_round_trips(subs) -> None:
    (packet,) = PacketParser(PacketDirection.COMMAND).feed(encode_packet(subs))
    assert list(packet.sub_payloads) == subs
    assert packet.skipped_sub_payloads == 0


@SETTINGS
@given(st.one_of(*(s.map(lambda x: [x]) for s in FEEDBACK_STRATEGIES.values())).filter(_fits))
def test_every_feedback_type_round_trips(subs) -> None:
    (packet,) = PacketParser(PacketDirection.FEEDBACK).feed(encode_packet(subs))
    assert list(packet.sub_payloads) == subs


@SETTINGS
@given(command_packets)
def test_multi_sub_payload_command_packets_round_trip(subs) -> None:
    (packet,) = PacketParser(PacketDirection.COMMAND).feed(encode_packet(subs))
    assert list(packet.sub_payloads) == subs


@SETTINGS
@given(feedback_packets)
def test_multi_sub_payload_feedback_packets_round_trip(subs) -> None:
    (packet,) = PacketParser(PacketDirection.FEEDBACK).feed(encode_packet(subs))
    assert list(packet.sub_payloads) == subs


@SETTINGS
@given(st.binary(min_size=3, max_size=255))
def test_checksum_makes_any_framed_payload_xor_to_zero(payload: bytes) -> None:
    assert checksum(frame_payload(payload)[2:]) == 0
    expected = 0
    for b in payload:
        expected ^= b
    assert checksum(payload) == expected


# ---------------------------------------------------------------------------- skipping


def test_unknown_and_wrong_size_sub_payloads_are_skipped() -> None:
    core = CoreSensors(timestamp_ms=7, left_encoder=5)
    payload = (
        bytes([2, 3, 9, 9, 9])  # reserved ID
        + bytes([4, 2, 1, 2])  # inertia with the wrong SIZE
        + core.encode()
        + bytes([13, 4, 0, 3, 0, 0])  # raw gyro whose n_values disagrees with SIZE
    )
    (packet,) = PacketParser(PacketDirection.FEEDBACK).feed(frame_payload(payload))
    assert packet.sub_payloads == (core,)
    assert packet.skipped_sub_payloads == 3


def test_a_false_header_cannot_swallow_a_packet_and_zero_padding() -> None:
    # "AA 55 FF" + a real packet + zeros passes the XOR (FF ^ AA ^ 55 = 0) and would tile as
    # 00 00 pairs if SIZE 0 were allowed.
    real = encode_command(SoundSequence(SoundSequenceId.ON))
    parser = PacketParser(PacketDirection.COMMAND)
    out = parser.feed(b"\xaa\x55\xff" + real + bytes(260))
    assert [p.payload for p in out] == [real[3:-1]]
    assert parser.stats.malformed == 1
    assert split_payload(bytes([1, 0, 4, 1, 0])) is None


def test_a_chain_that_overruns_the_payload_is_rejected_as_malformed() -> None:
    good = encode_command(BaseControl(100, 0))
    bad = frame_payload(bytes([1, 9, 0, 0]))  # SIZE 9 runs past a 4-byte payload
    parser = PacketParser(PacketDirection.COMMAND)
    out = parser.feed(bad + good)
    assert [p.sub_payloads for p in out] == [(BaseControl(100, 0),)]
    assert parser.stats.malformed == 1
    assert split_payload(bytes([1, 9, 0, 0])) is None


def test_bad_checksum_truncation_and_short_length_are_counted() -> None:
    good = encode_command(BaseControl(1, 0))
    corrupt = bytearray(good)
    corrupt[5] ^= 0x40
    truncated = good[:6]
    parser = PacketParser(PacketDirection.COMMAND)
    out = parser.feed(bytes(corrupt) + truncated + b"\xaa\x55\x01\x00" + good)
    assert [p.sub_payloads for p in out] == [(BaseControl(1, 0),)]
    assert parser.stats.bad_checksums >= 1
    assert parser.stats.bad_lengths == 1
    assert parser.stats.resyncs == 1
    assert parser.stats.bytes_discarded == len(corrupt) + len(truncated) + 4
    assert parser.pending_bytes == 0


def test_never_yields_half_a_packet() -> None:
    packet = GOLDEN_FEEDBACK
    parser = PacketParser(PacketDirection.FEEDBACK)
    for i in range(len(packet) - 1):
        assert parser.feed(packet[i : i + 1]) == []
    (done,) = parser.feed(packet[-1:])
    assert done.payload == packet[3:-1]


# ---------------------------------------------------------------------------- resynchronisation


def reference_parse(stream: bytes, direction: PacketDirection) -> list[bytes]:
    """Obviously-correct whole-stream version of the rule, stopping at the first candidate that
    runs past the end (a streaming parser must wait there for more bytes)."""
    out = []
    i, n = 0, len(stream)
    while i + 3 <= n:
        if stream[i] != 0xAA or stream[i + 1] != 0x55:
            i += 1
            continue
        length = stream[i + 2]
        if length < 3:
            i += 1
            continue
        end = i + 4 + length
        if end > n:
            break
        x = 0
        for b in stream[i + 2 : end]:
            x ^= b
        payload = stream[i + 3 : end - 1]
        if x != 0 or decode_payload(payload, direction) is None:
            i += 1
            continue
        out.append(payload)
        i = end
    return out


def chunked(data: bytes, cuts: list[int]) -> list[bytes]:
    points = sorted({c % (len(data) + 1) for c in cuts})
    pieces, last = [], 0
    for p in points:
        pieces.append(data[last:p])
        last = p
    pieces.append(data[last:])
    return pieces


# Garbage that looks like the start of packets is what stresses a parser; plain random bytes
# rarely contain 0xAA 0x55 at all.
header_noise = st.lists(
    st.one_of(
        st.binary(max_size=12),
        st.tuples(u8, st.binary(max_size=8)).map(lambda t: b"\xaa\x55" + bytes([t[0]]) + t[1]),
        st.just(b"\xaa"),
        st.just(b"\xaa\x55"),
    ),
    max_size=4,
).map(b"".join)


@SETTINGS
@given(
    st.lists(st.tuples(header_noise, command_packets), min_size=1, max_size=8),
    st.lists(st.integers(0, 10_000), max_size=12),
)
def test_every_valid_packet_survives_garbage_between_packets(segments, cuts) -> None:
    packets = [encode_packet(subs) for _, subs in segments]
    # Trailing zeros resolve any false header whose LENGTH reaches past the last packet.
    stream = b"".join(g + p for (g, _), p in zip(segments, packets, strict=True)) + bytes(260)
    parser = PacketParser(PacketDirection.COMMAND)
    out = []
    for piece in chunked(stream, cuts):
        out.extend(parser.feed(piece))
    payloads = [p.payload for p in out]
    expected = [p[3:-1] for p in packets]
    # Garbage may by chance form a checksum-valid packet of its own (1 in 256 of the candidates
    # whose chain tiles); such streams prove nothing about recovery.
    assume(all(p in expected for p in payloads))
    assert payloads == expected
    assert [list(p.sub_payloads) for p in out] == [subs for _, subs in segments]
    assert parser.pending_bytes <= 3 + 255 + 1


@SETTINGS
@given(st.binary(max_size=600), st.lists(st.integers(0, 10_000), max_size=20))
def test_streaming_matches_whole_stream_reference_for_any_chunking(noise: bytes, cuts) -> None:
    rng = random.Random(len(noise))
    parts = []
    for i in range(0, len(noise), 40):
        parts.append(noise[i : i + 40])
        if rng.random() < 0.5:
            parts.append(encode_command(BaseControl(rng.randint(-500, 500), 0)))
    stream = b"".join(parts)
    parser = PacketParser(PacketDirection.COMMAND)
    out = []
    for piece in chunked(stream, cuts):
        out.extend(parser.feed(piece))
    assert [p.payload for p in out] == reference_parse(stream, PacketDirection.COMMAND)
    assert parser.stats.bytes_in == len(stream)
    consumed = sum(len(p.payload) + 4 for p in out)
    assert consumed + parser.stats.bytes_discarded + parser.pending_bytes == len(stream)


def _header_heavy_noise(rng: random.Random, n_bytes: int) -> bytes:
    out = bytearray()
    while len(out) < n_bytes:
        r = rng.random()
        if r < 0.4:
            out += b"\xaa\x55" + bytes([rng.randrange(256)])
        elif r < 0.5:
            out += b"\xaa\x55\x06"  # a Base Control packet's LENGTH
        out += rng.randbytes(rng.randrange(1, 16))
    return bytes(out)


@pytest.mark.parametrize("kind", ["uniform", "header_heavy"])
def test_no_command_is_decoded_from_noise(kind: str) -> None:
    rng = random.Random(20261213)
    n = 1_000_000 if kind == "uniform" else 400_000
    noise = rng.randbytes(n) if kind == "uniform" else _header_heavy_noise(rng, n)
    parser = PacketParser(PacketDirection.COMMAND)
    decoded = []
    for i in range(0, len(noise), 4096):
        for packet in parser.feed(noise[i : i + 4096]):
            decoded.extend(packet.sub_payloads)
    base_controls = [sp for sp in decoded if isinstance(sp, BaseControl)]
    print(
        f"{kind} noise {len(noise)} B: {parser.stats.bad_checksums} bad checksums, "
        f"{parser.stats.malformed} malformed, {parser.stats.packets} checksum-valid packets, "
        f"{len(base_controls)} Base Control"
    )
    assert base_controls == []
    if kind == "header_heavy":
        assert parser.stats.bad_checksums > 10_000


def test_checksum_is_the_only_guard_against_a_well_formed_random_frame() -> None:
    """A frame with a Base Control header and a random body passes the 8-bit XOR 1 time in 256;
    nothing on the wire can tell it from a real one, which is why feedback parsing can never
    create motion in the bridge and why the host, not line noise, is the only command source."""
    rng = random.Random(7)
    trials = 20_000
    stream = b"".join(b"\xaa\x55\x06\x01\x04" + rng.randbytes(5) for _ in range(trials))
    parser = PacketParser(PacketDirection.COMMAND)
    passed = len(parser.feed(stream + bytes(16)))
    assert passed < 2 * trials / 256


@SETTINGS
@given(st.binary(min_size=1, max_size=2000))
def test_random_bytes_never_crash_and_yield_only_valid_packets(data: bytes) -> None:
    for direction in PacketDirection:
        parser = PacketParser(direction)
        for packet in parser.feed(data):
            assert 3 <= len(packet.payload) <= 255
            assert split_payload(packet.payload) is not None


def test_feedback_frame_rejects_command_sub_payloads() -> None:
    with pytest.raises(ValueError, match="not a feedback sub-payload"):
        FeedbackFrame.from_sub_payloads([BaseControl(0, 0)])
