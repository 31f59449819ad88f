"""Bounded decoding: a payload may not decode to more than its topic's byte cap, and a claim is
checked before anything is allocated (zlib bounded by the claim, image headers read first)."""

from __future__ import annotations

import tracemalloc

import msgpack
import numpy as np
import pytest

from lrognav import codec
from lrognav import messages as m
from lrognav.codec import ArrayCodec, DecodeError, DecodeFailure
from lrognav.topics import TOPICS, topic

from .bombs import array_map, png_zeros, zlib_zeros, ztxt_chunk
from .samples import sample_messages

SAMPLES = sample_messages()


def _body(msg: m.Message) -> dict:
    return msgpack.unpackb(codec.encode(msg), raw=False)


def _pack(body: dict) -> bytes:
    return msgpack.packb(body, use_bin_type=True)


def _refused(payload: bytes, max_bytes: int | None = None, expected=None) -> DecodeError:
    with pytest.raises(DecodeError) as info:
        codec.decode(payload, expected, max_bytes=max_bytes)
    assert info.value.reason is DecodeFailure.REFUSED, info.value
    return info.value


def _peak_mb(fn) -> float:
    """Peak Python and numpy allocation while ``fn`` runs (numpy reports to tracemalloc)."""
    tracemalloc.start()
    try:
        fn()
    finally:
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
    return peak / 1e6


def _labels(shape: list[int], data: bytes, enc: str = "png") -> bytes:
    body = _body(SAMPLES["SemanticFrame/v2"])
    body["labels"] = array_map("|u1", shape, enc, data)
    return _pack(body)


def test_every_topic_declares_a_cap_that_holds_its_normal_messages():
    frame = m.RgbdFrame(
        rgb=np.zeros((720, 1280, 3), np.uint8),
        depth_m=np.zeros((720, 1280), np.float32),
        hfov_rad=1.38,
        camera_height_m=0.88,
        pose=m.Pose2D(x_m=0, y_m=0, yaw_rad=0),
    )
    payload = codec.encode(frame)
    assert len(payload) <= topic("sensor/rgbd").max_bytes
    codec.decode(payload, m.RgbdFrame, max_bytes=topic("sensor/rgbd").max_bytes)
    whole_map = SAMPLES["SemanticMap/v1"].model_copy(
        update={
            "channels": np.zeros((20, 480, 480), np.float32),
            "channel_names": tuple(f"c{i}" for i in range(20)),
        }
    )
    cap = topic("map/semantic").max_bytes
    codec.decode(codec.encode(whole_map, {"channels": ArrayCodec("zlib")}), max_bytes=cap)
    for t in TOPICS:
        assert 0 < t.max_bytes <= codec.DEFAULT_MAX_BYTES, t.name


def test_a_payload_beyond_the_cap_is_refused_before_unpacking():
    payload = codec.encode(SAMPLES["RgbdFrame/v1"])
    err = _refused(payload, max_bytes=len(payload) - 1)
    assert f"{len(payload)} B" in str(err)
    codec.decode(payload, max_bytes=len(payload))


def test_all_arrays_of_a_message_together_count_against_the_cap():
    frame = SAMPLES["RgbdFrame/v1"].model_copy(
        update={"rgb": np.zeros((120, 160, 3), np.uint8), "depth_m": np.zeros((120, 160), "f4")}
    )
    payload = codec.encode(frame, {"rgb": ArrayCodec("zlib"), "depth_m": ArrayCodec("zlib")})
    both = frame.rgb.nbytes + frame.depth_m.nbytes
    assert len(payload) < max(frame.rgb.nbytes, frame.depth_m.nbytes)
    _refused(payload, max_bytes=both - 1)  # each fits alone, together they do not
    codec.decode(payload, max_bytes=both + 4096)


def test_zlib_claiming_a_huge_shape_is_refused_before_inflating():
    """The issue's 0.91 MB frame: a shape claim of 1.6 GB used to be the only bound."""
    body = _body(SAMPLES["RgbdFrame/v1"])
    body["depth_m"] = array_map("<f4", [20000, 20000], "zlib", zlib_zeros(100_000_000))
    payload = _pack(body)
    peak = _peak_mb(lambda: _refused(payload, max_bytes=topic("sensor/rgbd").max_bytes))
    assert peak < 10, f"refusing it allocated {peak:.0f} MB"
    # Without a topic, the codec's default cap still stands.
    _refused(payload)


def test_zlib_inflating_beyond_its_claim_is_refused_after_the_claim():
    body = _body(SAMPLES["RgbdFrame/v1"])
    shape = list(body["depth_m"]["shape"])
    body["depth_m"] = array_map("<f4", shape, "zlib", zlib_zeros(100_000_000))
    payload = _pack(body)
    claim_mb = 4 * int(np.prod(shape)) / 1e6
    peak = _peak_mb(lambda: _refused(payload))
    assert peak < claim_mb + 5, f"refusing it allocated {peak:.0f} MB"


def test_a_shape_whose_size_overflows_int64_is_refused():
    body = _body(SAMPLES["RgbdFrame/v1"])
    body["depth_m"] = array_map("<f4", [2**40, 2**40], "raw", b"")  # 2**82 B; int64 wraps to 0
    _refused(_pack(body))


@pytest.mark.parametrize(
    "claim",
    [[20000, 20000], [120, 160]],
    ids=["claims-the-huge-shape", "claims-a-normal-shape"],
)
def test_png_bomb_is_refused_before_decoding(claim):
    bomb = png_zeros(20000, 20000)  # 400 MB of pixels in 0.39 MB
    assert len(bomb) < 500_000
    cap = topic("perception/semantic").max_bytes
    err = _refused(_labels(claim, bomb), max_bytes=cap, expected=m.SemanticFrame)
    if claim == [120, 160]:
        assert "20000x20000" in str(err)


def test_png_header_must_match_channels_and_bit_depth():
    labels = np.zeros((12, 16), np.uint8)
    good = codec._encode_array(labels, ArrayCodec("png"))["data"]
    codec.decode(_labels([12, 16], good), m.SemanticFrame)
    _refused(_labels([12, 16, 3], good))  # grey file, RGB claim
    body = _body(SAMPLES["SemanticFrame/v2"])
    body["labels"] = array_map("<u2", [12, 16], "png", good)  # 8-bit file, 16-bit claim
    _refused(_pack(body))
    _refused(_labels([12, 16], png_zeros(16, 12, channels=3)))


def test_png_with_a_compressed_ancillary_chunk_is_refused():
    bomb = png_zeros(16, 12, extra=(ztxt_chunk(50_000_000),))
    err = _refused(_labels([12, 16], bomb))
    assert "zTXt" in str(err)


def test_jpeg_header_must_match_the_claim():
    rgb = np.zeros((24, 32, 3), np.uint8)
    data = codec._encode_array(rgb, ArrayCodec("jpeg"))["data"]
    body = _body(SAMPLES["RgbdFrame/v1"])
    body["rgb"] = array_map("|u1", [24, 32, 3], "jpeg", data)
    body["depth_m"] = array_map("<f4", [24, 32], "raw", bytes(24 * 32 * 4))
    assert codec.decode(_pack(body), m.RgbdFrame).rgb.shape == (24, 32, 3)
    body["rgb"] = array_map("|u1", [240, 320, 3], "jpeg", data)
    body["depth_m"] = array_map("<f4", [240, 320], "raw", bytes(240 * 320 * 4))
    err = _refused(_pack(body))
    assert "32x24" in str(err)


def test_corrupt_images_are_malformed_not_refused():
    for enc, data in (("png", b"\x89PNG\r\n\x1a\nxx"), ("jpeg", b"\xff\xd8\xff"), ("png", b"GIF")):
        with pytest.raises(DecodeError) as info:
            codec.decode(_labels([12, 16], data, enc))
        assert info.value.reason is DecodeFailure.MALFORMED, (enc, data)


def test_msgpack_container_bombs_are_bounded():
    """A megabyte of empty maps would be ~64 MB of Python dicts."""
    body = _body(SAMPLES["VelocityCommand/v1"])
    body["junk"] = [[{} for _ in range(1000)] for _ in range(1000)]
    payload = _pack(body)
    peak = _peak_mb(lambda: _refused(payload))
    assert peak < 2 * len(payload) / 1e6 + 5, f"refusing it allocated {peak:.0f} MB"
    body["junk"] = [0] * (codec.MAX_CONTAINER_LEN + 1)  # one list too long: msgpack refuses it
    with pytest.raises(DecodeError):
        codec.decode(_pack(body))


def test_service_stats_v1_answers_read_as_v2():
    v1 = SAMPLES["ServiceStats/v1"]
    got = codec.decode(codec.encode(v1), m.ServiceStats)
    assert type(got) is m.ServiceStats
    (counters,) = got.topics
    assert counters.messages == 10 and counters.refused == 0 and counters.transport_dropped == 0
