"""The wire format: exact round trips, golden bytes per version, one typed error for bad input."""

from __future__ import annotations

from pathlib import Path

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lrognav import codec
from lrognav import messages as m
from lrognav.codec import ArrayCodec, DecodeError, DecodeFailure

from .samples import STAMP_NS, assert_messages_equal, sample_messages

GOLDEN = Path(__file__).parent.parent / "data" / "golden"
SAMPLES = sample_messages()


def test_every_message_type_has_a_sample_and_a_golden_file():
    assert {cls.schema_id() for cls in m.MESSAGE_TYPES} == set(SAMPLES)
    for schema_id in SAMPLES:
        assert (GOLDEN / (schema_id.replace("/", "_") + ".msgpack")).is_file(), schema_id


@pytest.mark.parametrize("schema_id", sorted(SAMPLES))
def test_golden_bytes_decode_to_the_sample_and_encoding_reproduces_them(schema_id):
    golden = (GOLDEN / (schema_id.replace("/", "_") + ".msgpack")).read_bytes()
    msg = SAMPLES[schema_id]
    decoded = codec.decode(golden, type(msg), codec.encoding_of(type(msg)))
    assert_messages_equal(decoded, msg)
    assert codec.encode(msg) == golden


@pytest.mark.parametrize("schema_id", sorted(SAMPLES))
def test_payload_is_plain_msgpack_naming_its_schema(schema_id):
    body = msgpack.unpackb(codec.encode(SAMPLES[schema_id]), raw=False)
    assert body["_schema"] == schema_id
    assert body["stamp_ns"] == STAMP_NS


@pytest.mark.parametrize(
    "dtype",
    ["uint8", "int16", "uint16", "int32", "int64", "float16", "float32", "float64", "bool", ">f4"],
)
@pytest.mark.parametrize("order", ["C", "F"])
def test_arrays_round_trip_dtype_shape_and_order(dtype, order):
    rng = np.random.default_rng(0)
    arr = np.asarray(rng.uniform(0, 100, (3, 4, 5)), dtype=dtype, order=order)
    body = codec._encode_array(arr, codec.RAW)
    out = codec._decode_array(msgpack.unpackb(msgpack.packb(body), raw=False))
    assert out.dtype == arr.dtype and out.shape == arr.shape
    assert out.flags.f_contiguous == (order == "F")
    assert np.array_equal(out, arr)


def test_raw_arrays_decode_as_read_only_views_without_copying():
    frame = SAMPLES["RgbdFrame/v1"]
    decoded = codec.decode(codec.encode(frame))
    assert not decoded.rgb.flags.writeable
    assert not decoded.rgb.flags.owndata
    # A view of the bytes msgpack read out of the payload, not a numpy copy of them: the base
    # chain ends at a bytes-like buffer, not at an array that owns its data.
    root = decoded.rgb
    while isinstance(root, np.ndarray) and root.base is not None:
        root = root.base
    assert isinstance(root, bytes | bytearray | memoryview), type(root)


@pytest.mark.parametrize(
    ("field", "arr_codec", "lossless"),
    [
        ("rgb", ArrayCodec("png"), True),
        ("rgb", ArrayCodec("zlib", level=6), True),
        ("rgb", ArrayCodec("jpeg", quality=95), False),
        ("depth_m", ArrayCodec("zlib"), True),
    ],
)
def test_compressed_fields_round_trip(field, arr_codec, lossless):
    # A smooth image, as camera frames are: JPEG's error bound below only holds for those.
    yy, xx = np.mgrid[0:48, 0:64]
    rgb = np.stack([xx * 4, yy * 5, (xx + yy) * 2], axis=-1).astype(np.uint8)
    frame = m.RgbdFrame(
        rgb=rgb,
        depth_m=np.full(rgb.shape[:2], 2.5, np.float32),
        hfov_rad=1.38,
        camera_height_m=0.88,
        pose=m.Pose2D(x_m=0, y_m=0, yaw_rad=0),
    )
    out = codec.decode(codec.encode(frame, {field: arr_codec}))
    got, want = getattr(out, field), getattr(frame, field)
    assert got.dtype == want.dtype and got.shape == want.shape
    if lossless:
        assert np.array_equal(got, want)
    else:
        assert np.abs(got.astype(int) - want.astype(int)).mean() < 4


def test_png_keeps_rgb_channel_order_for_other_viewers():
    import cv2

    rgb = np.zeros((4, 4, 3), np.uint8)
    rgb[..., 0] = 255  # pure red
    body = codec._encode_array(rgb, ArrayCodec("png"))
    bgr = cv2.imdecode(np.frombuffer(body["data"], np.uint8), cv2.IMREAD_UNCHANGED)
    assert bgr[0, 0].tolist() == [0, 0, 255]


def test_bits_encoding_packs_bool_maps():
    mask = np.random.default_rng(2).uniform(size=(20, 48, 48)) > 0.5
    msg = SAMPLES["SemanticMap/v1"].model_copy(
        update={"channels": mask, "channel_names": tuple(f"c{i}" for i in range(20))}
    )
    payload = codec.encode(msg, {"channels": ArrayCodec("bits")})
    assert len(payload) < mask.size // 8 + 400
    assert np.array_equal(codec.decode(payload).channels, mask)


def test_bits_encoding_rejects_non_bool():
    with pytest.raises(codec.EncodeError):
        codec.encode(SAMPLES["SemanticMap/v1"], {"channels": ArrayCodec("bits")})


def test_array_codec_parse():
    assert ArrayCodec.parse("jpeg:80") == ArrayCodec("jpeg", quality=80)
    assert ArrayCodec.parse("zlib:6") == ArrayCodec("zlib", level=6)
    with pytest.raises(ValueError, match="unknown array encoding"):
        ArrayCodec.parse("gzip")


# ---- bad input ----------------------------------------------------------------------------


def _body(msg: m.Message) -> dict:
    return msgpack.unpackb(codec.encode(msg), raw=False)


def _fails(payload: bytes, reason: DecodeFailure, **kwargs) -> DecodeError:
    with pytest.raises(DecodeError) as info:
        codec.decode(payload, **kwargs)
    assert info.value.reason is reason, info.value
    return info.value


def test_not_msgpack_is_malformed():
    _fails(b"\xc1\xc1\xc1", DecodeFailure.MALFORMED)
    _fails(b"", DecodeFailure.MALFORMED)


def test_truncated_payload_is_malformed():
    payload = codec.encode(SAMPLES["RgbdFrame/v1"])
    for cut in (1, 10, len(payload) // 2, len(payload) - 1):
        _fails(payload[:cut], DecodeFailure.MALFORMED)


def test_a_map_without_schema_is_malformed():
    _fails(msgpack.packb({"x": 1}), DecodeFailure.MALFORMED)
    _fails(msgpack.packb([1, 2, 3]), DecodeFailure.MALFORMED)


def test_unknown_schema_and_future_version():
    body = _body(SAMPLES["VelocityCommand/v1"])
    body["_schema"] = "Teleport/v1"
    _fails(msgpack.packb(body), DecodeFailure.UNKNOWN_SCHEMA)
    body["_schema"] = "VelocityCommand/v2"
    err = _fails(msgpack.packb(body), DecodeFailure.UNKNOWN_VERSION)
    assert "known: v1" in str(err)


def test_wrong_schema_for_the_topic():
    payload = codec.encode(SAMPLES["Odometry/v1"])
    _fails(payload, DecodeFailure.WRONG_SCHEMA, expected=m.VelocityCommand)


def test_an_older_version_that_the_newer_extends_reads_as_the_newer():
    """LongTermGoal/v2 adds defaulted fields to v1: a v1 publisher (examples/, a recording)
    still reaches a topic that carries v2; the newer payload never passes as the older."""
    old = SAMPLES["LongTermGoal/v1"]
    payload = codec.encode(old)
    got = codec.decode(payload, m.LongTermGoal, codec.encoding_of(m.LongTermGoalV1))
    assert type(got) is m.LongTermGoal
    assert got.method == "" and got.fallback_reason is None
    assert got.model_dump(include=set(m.LongTermGoalV1.model_fields)) == old.model_dump()
    assert type(codec.decode(payload)) is m.LongTermGoalV1  # no topic: what it says it is
    newer = codec.encode(SAMPLES["LongTermGoal/v2"])
    _fails(newer, DecodeFailure.WRONG_SCHEMA, expected=m.LongTermGoalV1)


def test_encoding_must_agree_with_payload():
    payload = codec.encode(SAMPLES["Odometry/v1"])
    _fails(payload, DecodeFailure.ENCODING_MISMATCH, encoding=codec.encoding_of(m.VelocityCommand))


@pytest.mark.parametrize(
    ("schema_id", "change"),
    [
        ("VelocityCommand/v1", {"linear_mps": "fast"}),
        ("VelocityCommand/v1", {"linear_mps": float("nan")}),
        ("VelocityCommand/v1", {"extra_field": 1}),
        ("ActionCommand/v1", {"action": 9}),
        ("TaskGoal/v1", {"target": "unicorn"}),
        ("RoomBelief/v1", {"rooms": [{"room": "dungeon", "probability": 0.5}]}),
        ("Odometry/v1", {"seq": -1}),
        ("SemanticFrame/v1", {"labels": [[99]]}),
    ],
)
def test_invalid_fields(schema_id, change):
    body = _body(SAMPLES[schema_id])
    body.update(change)
    _fails(msgpack.packb(body, use_bin_type=True), DecodeFailure.INVALID)


@pytest.mark.parametrize(
    "mutate",
    [
        lambda a: a.update(dtype="<f4"),  # wrong size for the data
        lambda a: a.update(shape=[1000, 1000, 3]),
        lambda a: a.update(enc="lz77"),
        lambda a: a.update(dtype="|O"),
        lambda a: a.update(data="not bytes"),
        lambda a: a.update(enc="zlib"),  # raw bytes are not a zlib stream
        lambda a: a.update(enc="png"),
    ],
)
def test_corrupt_array_headers(mutate):
    body = _body(SAMPLES["RgbdFrame/v1"])
    mutate(body["rgb"])
    with pytest.raises(DecodeError):
        codec.decode(msgpack.packb(body, use_bin_type=True))


def test_zlib_bomb_is_bounded():
    import zlib

    body = _body(SAMPLES["RgbdFrame/v1"])
    body["depth_m"]["enc"] = "zlib"
    body["depth_m"]["data"] = zlib.compress(bytes(50_000_000))
    _fails(msgpack.packb(body, use_bin_type=True), DecodeFailure.REFUSED)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=512))
def test_random_bytes_only_ever_raise_decode_error(data):
    try:
        codec.decode(data, m.VelocityCommand)
    except DecodeError:
        pass


@settings(max_examples=200, deadline=None)
@given(st.integers(min_value=0, max_value=10_000), st.binary(min_size=1, max_size=8))
def test_corrupted_valid_payloads_only_ever_raise_decode_error(pos, junk):
    payload = bytearray(codec.encode(SAMPLES["RgbdFrame/v1"]))
    pos %= len(payload)
    payload[pos : pos + len(junk)] = junk
    try:
        codec.decode(bytes(payload), m.RgbdFrame)
    except DecodeError:
        pass


def test_json_fields_validate_into_arrays():
    frame = m.SemanticFrame.model_validate({"labels": [[0, 1], [2, 3]], "seq": 1})
    assert frame.labels.dtype == np.uint8 and frame.labels.shape == (2, 2)
    with pytest.raises(ValueError):
        m.SemanticFrame.model_validate({"labels": [0, 1]})  # 1-D


def test_messages_are_frozen():
    cmd = SAMPLES["VelocityCommand/v1"]
    with pytest.raises(ValueError):
        cmd.linear_mps = 1.0  # type: ignore[misc]
