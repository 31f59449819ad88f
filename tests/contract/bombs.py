"""Decompression bombs built from plain zlib, struct and msgpack (no lrognav), as an adversary
would: a small zlib stream or PNG file that inflates to hundreds of megabytes.

The inflated bytes are never held here: zeros are fed to the compressor a megabyte at a time.
"""

from __future__ import annotations

import functools
import struct
import zlib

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
