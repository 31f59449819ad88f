"""Hostile payloads built from plain zlib, struct and msgpack (no lrognav), as an adversary
would: decompression bombs (a small zlib stream or PNG file that inflates to hundreds of
megabytes) and poisoned map deltas (schema-valid, but of another map). Used by the tests and
by ``benchmarks/faults.py``.

The inflated bytes are never held here: zeros are fed to the compressor a megabyte at a time.
"""

from __future__ import annotations

import functools
import struct
import zlib
from pathlib import Path

import msgpack

# The repo's own golden SemanticMapDelta: schema-valid, another map's layout.
GOLDEN_DELTA = (
    Path(__file__).resolve().parents[1] / "data" / "golden" / "SemanticMapDelta_v1.msgpack"
)

_CHUNK = bytes(1 << 20)


def _deflate_zeros(n: int, level: int = 9) -> bytes:
    comp = zlib.compressobj(level)
    parts = []
    while n > 0:
        take = min(n, len(_CHUNK))
        parts.append(comp.compress(_CHUNK[:take]))
        n -= take
    parts.append(comp.flush())
    return b"".join(parts)


@functools.lru_cache(maxsize=4)
def zlib_zeros(inflated_bytes: int) -> bytes:
    """A zlib stream of ``inflated_bytes`` zeros (1 GB deflates to about 1 MB)."""
    return _deflate_zeros(inflated_bytes)


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


@functools.lru_cache(maxsize=4)
def png_zeros(width: int, height: int, channels: int = 1, extra: tuple[bytes, ...] = ()) -> bytes:
    """A valid black PNG, 8 bits per sample, grey (1 channel) or RGB (3); ``extra`` are
    ready-made chunks put before the image data. 20000 x 20000 grey is about 0.39 MB."""
    colour = {1: 0, 3: 2}[channels]
    ihdr = struct.pack(">IIBBBBB", width, height, 8, colour, 0, 0, 0)
    raw = height * (1 + width * channels)  # each row: filter byte 0, then zeros
    return b"".join(
        (
            b"\x89PNG\r\n\x1a\n",
            _chunk(b"IHDR", ihdr),
            *extra,
            _chunk(b"IDAT", _deflate_zeros(raw)),
            _chunk(b"IEND", b""),
        )
    )


def ztxt_chunk(inflated_bytes: int) -> bytes:
    """A compressed text chunk that inflates to ``inflated_bytes``: a bomb beside the pixels."""
    return _chunk(b"zTXt", b"Comment\x00\x00" + _deflate_zeros(inflated_bytes))


def array_map(dtype: str, shape: list[int], enc: str, data: bytes) -> dict:
    """The wire form of an array (see the README's payload section)."""
    return {"__nd__": 1, "dtype": dtype, "shape": shape, "order": "C", "enc": enc, "data": data}


def rgbd_frame(rgb: dict, depth: dict, bomb_first: str) -> bytes:
    """An ``RgbdFrame`` as a plain client would pack it; the bomb field first, so it is
    decoded before anything that could fail."""
    fields = {"rgb": rgb, "depth_m": depth}
    order = [bomb_first, *(k for k in fields if k != bomb_first)]
    body = {"_schema": "RgbdFrame/v1", "stamp_ns": 1, "seq": 1}
    body.update({k: fields[k] for k in order})
    body.update(
        hfov_rad=1.38,
        camera_height_m=0.88,
        pose={"x_m": 0.0, "y_m": 0.0, "yaw_rad": 0.0},
    )
    return msgpack.packb(body, use_bin_type=True)


def semantic_frame(labels: dict) -> bytes:
    body = {"_schema": "SemanticFrame/v2", "stamp_ns": 1, "seq": 1, "labels": labels}
    return msgpack.packb(body, use_bin_type=True)


ENCODINGS = {
    "sensor/rgbd": "application/msgpack;RgbdFrame/v1",
    "perception/semantic": "application/msgpack;SemanticFrame/v2",
    "sim/semantic": "application/msgpack;SemanticFrame/v2",
}


def frame_bombs(labels_topic: str = "perception/semantic") -> list[tuple[str, str, bytes]]:
    """(topic, what, payload): each about 1 MB or less, each inflating to 0.36-1 GB; the label
    bombs go on ``labels_topic`` (``sim/semantic`` reaches perception ``gt``)."""
    zeros_1gb = zlib_zeros(1_000_000_000)
    png_grey = png_zeros(20000, 20000)  # 400 MB of pixels
    png_rgb = png_zeros(11000, 11000, channels=3)  # 363 MB of pixels
    small_rgb = array_map("|u1", [480, 640, 3], "zlib", zlib_zeros(480 * 640 * 3))
    small_depth = array_map("<f4", [480, 640], "zlib", zlib_zeros(480 * 640 * 4))
    return [
        (
            "sensor/rgbd",
            "zlib, huge claim",
            rgbd_frame(small_rgb, array_map("<f4", [16000, 16000], "zlib", zeros_1gb), "depth_m"),
        ),
        (
            "sensor/rgbd",
            "zlib, normal claim",
            rgbd_frame(small_rgb, array_map("<f4", [480, 640], "zlib", zeros_1gb), "depth_m"),
        ),
        (
            "sensor/rgbd",
            "png, normal claim",
            rgbd_frame(array_map("|u1", [480, 640, 3], "png", png_rgb), small_depth, "rgb"),
        ),
        (
            labels_topic,
            "png, huge claim",
            semantic_frame(array_map("|u1", [20000, 20000], "png", png_grey)),
        ),
        (
            labels_topic,
            "png, normal claim",
            semantic_frame(array_map("|u1", [480, 640], "png", png_grey)),
        ),
    ]


def future_keyframe() -> bytes:
    """The golden delta made a whole-map keyframe of the online layout, 20 x 16 x 16, stamped
    ``2**63``: plain msgpack, as an operator would write it (about 5 KB)."""
    from lrognav.categories import ONLINE_MAP_CHANNELS  # the names only

    body = msgpack.unpackb(GOLDEN_DELTA.read_bytes(), raw=False)
    n = len(ONLINE_MAP_CHANNELS)
    body.update(
        map_stamp_ns=2**63,
        keyframe=True,
        update=0,
        map_shape=[n, 16, 16],
        row0=0,
        col0=0,
        channel_names=list(ONLINE_MAP_CHANNELS),
        changed=list(range(n)),
    )
    body["values"].update(shape=[n, 16, 16], data=bytes(n * 16 * 16))
    return msgpack.packb(body, use_bin_type=True)
