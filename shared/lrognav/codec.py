"""msgpack wire format of the messages: ``encode(message) -> bytes``, ``decode(bytes) -> message``.

A payload is one msgpack map: ``{"_schema": "RgbdFrame/v1", <field>: <value>, ...}``. Nested
records are maps, enums their values, tuples arrays. A numpy array is the map
``{"__nd__": 1, "dtype": "<f4", "shape": [...], "order": "C"|"F", "enc": ENC, "data": bin}``
where ENC is one of ``raw`` (the array's bytes), ``zlib`` (those bytes deflated), ``png`` /
``jpeg`` (an image through OpenCV, RGB order as in the array), ``bits`` (a bool array through
``np.packbits``). The map is plain msgpack, so any language can read it.

Decoding validates against the message type and raises :class:`DecodeError` (one type, with a
:class:`DecodeFailure` reason) for anything wrong: bytes that are not msgpack, a payload that is
not a message, an unknown schema or version, a schema other than the one expected, an encoding
that disagrees with the payload, invalid fields, and (reason ``refused``) anything beyond its
byte cap. A topic that expects version N of a schema also
reads an older version M when class N subclasses class M (N only adds fields with defaults):
the payload is validated as N. Raw arrays decode as read-only views of the
received bytes (no copy).

Bounded decoding: a payload, and what its arrays would decode to (all of them together), may hold
at most ``max_bytes`` (the topic table's cap per topic; :data:`DEFAULT_MAX_BYTES` without one).
Each claimed shape and dtype is checked against what is left of the cap before anything is
allocated; zlib inflates through a bounded ``decompressobj``, so data inflating beyond its claim
is refused after at most the claimed size; PNG and JPEG headers (width, height, channels, bit
depth) must match the claim before the image is decoded, and PNGs may carry no compressed
ancillary chunks (text, ICC profiles: bombs of their own). msgpack containers are bounded in
length and number, so a megabyte of empty maps cannot become 64 MB of Python objects.
"""

from __future__ import annotations

import enum
import math
import struct
import typing
import zlib
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

import msgpack
import numpy as np
from pydantic import BaseModel, ValidationError

from lrognav.errors import LrognavError
from lrognav.messages import MESSAGE_TYPES, Message

ENCODING_PREFIX = "application/msgpack"
SCHEMA_KEY = "_schema"
ARRAY_KEY = "__nd__"

ArrayEncoding = Literal["raw", "zlib", "png", "jpeg", "bits"]


class DecodeFailure(enum.StrEnum):
    MALFORMED = "malformed"  # not msgpack, or not a message map
    UNKNOWN_SCHEMA = "unknown_schema"
    UNKNOWN_VERSION = "unknown_version"
    WRONG_SCHEMA = "wrong_schema"  # a valid message, but not the type the topic carries
    ENCODING_MISMATCH = "encoding_mismatch"
    INVALID = "invalid"  # the right schema with fields that fail validation
    REFUSED = "refused"  # beyond the byte cap, or an image or zlib stream bigger than it claims


class DecodeError(LrognavError):
    """A payload that cannot become a message; ``reason`` says why, in one closed enum."""

    def __init__(self, reason: DecodeFailure, detail: str, schema: str | None = None) -> None:
        super().__init__(f"{reason.value}: {detail}")
        self.reason = reason
        self.detail = detail
        self.schema = schema


class _Refused(LrognavError, ValueError):
    """Raised inside msgpack's hooks for a payload that would grow past its bound (decode turns
    it into a DecodeError with reason REFUSED)."""


# The cap for a payload whose topic declares none (queries, tools that read any key): big enough
# for the largest map the stack sends, far below what a bomb would claim.
DEFAULT_MAX_BYTES = 64 * 1024 * 1024
# msgpack bounds: no message has a list or map longer than a few dozen entries, nor more than a
# few dozen of them; a megabyte of empty containers would otherwise be ~64 MB of Python objects.
MAX_CONTAINER_LEN = 1024
MAX_CONTAINERS = 1024
MAX_NDIM = 8


class _Budget:
    """What one payload may still allocate: bytes of arrays and msgpack containers."""

    def __init__(self, max_bytes: int) -> None:
        self.max_bytes = max_bytes
        self.left_bytes = max_bytes
        self.containers = 0

    def take(self, nbytes: int, what: str) -> None:
        if nbytes > self.left_bytes:
            raise _Refused(
                f"{what} needs {nbytes} B, beyond the {self.max_bytes} B this payload may hold"
            )
        self.left_bytes -= nbytes

    def container(self) -> None:
        self.containers += 1
        if self.containers > MAX_CONTAINERS:
            raise _Refused(f"more than {MAX_CONTAINERS} msgpack maps and lists")


class EncodeError(LrognavError, ValueError):
    """A message field that the wire format cannot carry (e.g. an object array)."""


@dataclass(frozen=True)
class ArrayCodec:
    """How one array field is put on the wire.

    ``level`` is the zlib / PNG compression level (1 is fast and already wins most of the size),
    ``quality`` the JPEG quality.
    """

    encoding: ArrayEncoding = "raw"
    level: int = 1
    quality: int = 90

    def __post_init__(self) -> None:
        if self.encoding not in ("raw", "zlib", "png", "jpeg", "bits"):
            raise ValueError(f"unknown array encoding {self.encoding!r}")
        if not 0 <= self.level <= 9:
            raise ValueError(f"compression level {self.level} outside 0..9")
        if not 1 <= self.quality <= 100:
            raise ValueError(f"JPEG quality {self.quality} outside 1..100")

    @classmethod
    def parse(cls, text: str) -> ArrayCodec:
        """``raw``, ``zlib[:LEVEL]``, ``png[:LEVEL]``, ``jpeg[:QUALITY]`` or ``bits``."""
        name, _, arg = text.strip().partition(":")
        if name not in ("raw", "zlib", "png", "jpeg", "bits"):
            raise ValueError(
                f"unknown array encoding {text!r}; expected raw, zlib, png, jpeg, bits"
            )
        if not arg:
            return cls(name)  # type: ignore[arg-type]
        value = int(arg)
        return cls(name, quality=value) if name == "jpeg" else cls(name, level=value)  # type: ignore[arg-type]


RAW = ArrayCodec("raw")

_REGISTRY: dict[str, dict[int, type[Message]]] = {}


def register(cls: type[Message]) -> type[Message]:
    """Make a message type decodable; the built-in types are registered at import."""
    if not cls.SCHEMA or cls.VERSION < 1:
        raise ValueError(f"{cls.__name__} needs SCHEMA and VERSION >= 1")
    versions = _REGISTRY.setdefault(cls.SCHEMA, {})
    if versions.get(cls.VERSION, cls) is not cls:
        raise ValueError(f"{cls.schema_id()} is already registered to another class")
    versions[cls.VERSION] = cls
    return cls


for _cls in MESSAGE_TYPES:
    register(_cls)


def encoding_of(cls: type[Message]) -> str:
    """The Zenoh encoding string of a message type: ``application/msgpack;Name/vN``."""
    return f"{ENCODING_PREFIX};{cls.schema_id()}"


def parse_schema_id(schema_id: str) -> tuple[str, int]:
    name, sep, version = schema_id.rpartition("/v")
    if not sep or not name or not version.isdigit():
        raise ValueError(f"schema id {schema_id!r} is not of the form Name/vN")
    return name, int(version)


def schema_of_encoding(encoding: str) -> str | None:
    """The schema id in a Zenoh encoding string, or None if it names none."""
    prefix, sep, schema = encoding.partition(";")
    if prefix != ENCODING_PREFIX or not sep:
        return None
    return schema or None


def message_type(schema_id: str) -> type[Message]:
    """The registered class of a schema id; raises DecodeError if there is none."""
    try:
        name, version = parse_schema_id(schema_id)
    except ValueError as exc:
        raise DecodeError(DecodeFailure.MALFORMED, str(exc)) from None
    versions = _REGISTRY.get(name)
    if versions is None:
        raise DecodeError(DecodeFailure.UNKNOWN_SCHEMA, f"no message type {name!r}", schema_id)
    cls = versions.get(version)
    if cls is None:
        known = ", ".join(f"v{v}" for v in sorted(versions))
        raise DecodeError(
            DecodeFailure.UNKNOWN_VERSION,
            f"{name} version {version} is not known here (known: {known})",
            schema_id,
        )
    return cls


# ---- arrays -------------------------------------------------------------------------------


def _encode_array(arr: np.ndarray, codec: ArrayCodec) -> dict[str, Any]:
    if arr.dtype.hasobject:
        raise EncodeError(f"cannot put an object array ({arr.dtype}) on the wire")
    if arr.flags.f_contiguous and not arr.flags.c_contiguous:
        order, flat = "F", arr.T  # the transpose of an F array is C-contiguous: same bytes
    else:
        order, flat = "C", np.ascontiguousarray(arr)
    enc = codec.encoding
    if enc == "raw":
        data: Any = flat.data if flat.size else b""
    elif enc == "zlib":
        data = zlib.compress(flat.data, codec.level)
    elif enc == "bits":
        if arr.dtype != np.bool_:
            raise EncodeError(f"bits encoding needs a bool array, got {arr.dtype}")
        data = np.packbits(flat, axis=None).tobytes()
    else:
        data = _encode_image(np.ascontiguousarray(arr), codec)
        order = "C"
    return {
        ARRAY_KEY: 1,
        "dtype": arr.dtype.str,
        "shape": list(arr.shape),
        "order": order,
        "enc": enc,
        "data": data,
    }


def _cv2() -> Any:
    try:
        import cv2
    except ImportError:  # pragma: no cover - depends on the install
        raise RuntimeError("PNG/JPEG payloads need OpenCV: pip install 'lrognav[images]'") from None
    return cv2


def _encode_image(arr: np.ndarray, codec: ArrayCodec) -> bytes:
    cv2 = _cv2()
    is_color = arr.ndim == 3 and arr.shape[2] == 3
    if not (arr.ndim == 2 or is_color):
        raise EncodeError(f"{codec.encoding} needs an HxW or HxWx3 array, got shape {arr.shape}")
    if codec.encoding == "jpeg" and arr.dtype != np.uint8:
        raise EncodeError(f"jpeg needs uint8, got {arr.dtype}")
    if codec.encoding == "png" and arr.dtype not in (np.uint8, np.uint16):
        raise EncodeError(f"png needs uint8 or uint16, got {arr.dtype}")
    img = arr[..., ::-1] if is_color else arr  # OpenCV files are BGR; keep viewers' colours right
    if codec.encoding == "png":
        params = [cv2.IMWRITE_PNG_COMPRESSION, codec.level]
        ok, buf = cv2.imencode(".png", img, params)
    else:
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, codec.quality])
    if not ok:
        raise EncodeError(
            f"OpenCV could not encode a {arr.dtype} {arr.shape} array as {codec.encoding}"
        )
    return buf.tobytes()


_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
# Chunks a PNG may carry here: the image and uncompressed ancillaries. zTXt, iTXt and iCCP are
# deflated too, so a small file could make the decoder inflate megabytes beside the pixels.
_PNG_CHUNKS = {
    *(b"IHDR", b"IDAT", b"IEND"),
    *(b"pHYs", b"sRGB", b"gAMA", b"cHRM", b"sBIT", b"tIME", b"tEXt", b"bKGD"),
}
_PNG_CHANNELS = {0: 1, 2: 3}  # colour type -> channels: grey and RGB, what the encoder writes
# JPEG frame headers: baseline, extended and progressive Huffman (what libjpeg writes).
_JPEG_SOF = {0xC0, 0xC1, 0xC2}
_JPEG_NO_LENGTH = {0x01, 0xD8, *range(0xD0, 0xD8)}  # TEM, SOI, RSTn: markers without a length


def _png_header(data: bytes) -> tuple[int, int, int, int]:
    """(height, width, channels, bits per sample) from the IHDR; every chunk is checked."""
    if not data.startswith(_PNG_SIGNATURE):
        raise ValueError("corrupt png image: no PNG signature")
    pos = len(_PNG_SIGNATURE)
    header: tuple[int, int, int, int] | None = None
    while pos < len(data):
        if pos + 8 > len(data):
            raise ValueError("corrupt png image: a chunk is cut short")
        length, kind = struct.unpack_from(">I4s", data, pos)
        end = pos + 12 + length
        if end > len(data):
            raise ValueError(f"corrupt png image: chunk {kind!r} runs past the data")
        if kind not in _PNG_CHUNKS:
            raise _Refused(f"png chunk {kind.decode('latin-1')!r} is not allowed")
        if header is None:
            if kind != b"IHDR" or length != 13:
                raise ValueError("corrupt png image: it does not start with its header")
            width, height, depth, colour = struct.unpack_from(">IIBB", data, pos + 8)
            if colour not in _PNG_CHANNELS:
                raise _Refused(f"png colour type {colour}: only grey (0) and RGB (2) are allowed")
            header = (height, width, _PNG_CHANNELS[colour], depth)
        if kind == b"IEND":
            break
        pos = end
    if header is None:
        raise ValueError("corrupt png image: no header")
    return header


def _jpeg_header(data: bytes) -> tuple[int, int, int, int]:
    """(height, width, channels, bits per sample) from the first frame header."""
    if not data.startswith(b"\xff\xd8"):
        raise ValueError("corrupt jpeg image: no start marker")
    pos = 2
    while pos + 4 <= len(data):
        if data[pos] != 0xFF:
            raise ValueError("corrupt jpeg image: expected a marker")
        marker = data[pos + 1]
        if marker == 0xFF:  # fill byte
            pos += 1
            continue
        if marker in _JPEG_NO_LENGTH:
            pos += 2
            continue
        (length,) = struct.unpack_from(">H", data, pos + 2)
        if marker in _JPEG_SOF:
            if pos + 10 > len(data):
                raise ValueError("corrupt jpeg image: frame header cut short")
            bits, height, width, channels = struct.unpack_from(">BHHB", data, pos + 4)
            return height, width, channels, bits
        if 0xC3 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            raise _Refused(
                f"jpeg frame type 0x{marker:02X}: only Huffman baseline, extended and "
                "progressive are allowed"
            )
        if marker in (0xD9, 0xDA):
            raise ValueError("corrupt jpeg image: no frame header before its data")
        pos += 2 + length
    raise ValueError("corrupt jpeg image: no frame header")


def _check_image_header(enc: str, data: bytes, dtype: np.dtype, shape: tuple[int, ...]) -> None:
    """Refuse an image whose header disagrees with the claimed array, before decoding it."""
    height, width, channels, bits = _png_header(data) if enc == "png" else _jpeg_header(data)
    found = (height, width) if channels == 1 else (height, width, channels)
    claimed_bits = 8 * dtype.itemsize if dtype in (np.dtype(np.uint8), np.dtype(np.uint16)) else 0
    if found != shape or bits != claimed_bits:
        raise _Refused(
            f"{enc} header says {width}x{height}, {channels} channel(s) of {bits} bit, "
            f"the array claims {dtype} {shape}"
        )


def _decode_array(d: dict[str, Any], budget: _Budget | None = None) -> np.ndarray:
    budget = budget or _Budget(DEFAULT_MAX_BYTES)
    try:
        dtype = np.dtype(d["dtype"])
        shape_field = d["shape"]
        if not isinstance(shape_field, list | tuple) or len(shape_field) > MAX_NDIM:
            raise ValueError(f"shape must be a list of at most {MAX_NDIM} sizes")
        shape = tuple(int(s) for s in shape_field)
        order = d.get("order", "C")
        enc = d["enc"]
        data = d["data"]
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"bad array header: {exc}") from None
    if dtype.hasobject:
        raise ValueError("object arrays are not allowed")
    if dtype.kind not in "biufc" or dtype.shape or dtype.names is not None:
        raise ValueError(f"array dtype {dtype.str} is not a plain number or bool")
    if any(s < 0 for s in shape) or order not in ("C", "F"):
        raise ValueError(f"bad array shape {shape} or order {order!r}")
    if not isinstance(data, bytes):
        raise ValueError("array data must be msgpack bin")
    count = math.prod(shape)  # Python ints: a claimed 2**40 x 2**40 must not wrap to 0
    expected = count * dtype.itemsize
    budget.take(expected, f"a {dtype} {list(shape)} array")
    if enc == "raw":
        flat = np.frombuffer(data, dtype=dtype)
    elif enc == "zlib":
        # Inflate at most one byte beyond the claim: more than that is refused unallocated.
        dec = zlib.decompressobj()
        try:
            raw = dec.decompress(data, expected + 1)
        except zlib.error as exc:
            raise ValueError(f"corrupt zlib array: {exc}") from None
        if len(raw) > expected or dec.unconsumed_tail:
            raise _Refused(f"zlib array inflates beyond the {expected} B its shape claims")
        if len(raw) != expected:
            raise ValueError(f"zlib array holds {len(raw)} bytes, expected {expected}")
        flat = np.frombuffer(raw, dtype=dtype)
    elif enc == "bits":
        if dtype != np.bool_:
            raise ValueError("bits arrays must be bool")
        packed = np.frombuffer(data, np.uint8)
        if packed.size != (count + 7) // 8:
            raise ValueError(f"bit array has {packed.size} bytes for {count} values")
        flat = np.unpackbits(packed, count=count).view(np.bool_)
    elif enc in ("png", "jpeg"):
        _check_image_header(enc, data, dtype, shape)
        cv2 = _cv2()
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise ValueError(f"corrupt {enc} image")
        if img.ndim == 3:
            img = img[..., ::-1]
        if img.shape != shape or img.dtype != dtype:
            raise ValueError(f"{enc} image is {img.dtype} {img.shape}, header says {dtype} {shape}")
        img = np.ascontiguousarray(img)
        img.setflags(write=False)
        return img
    else:
        raise ValueError(f"unknown array encoding {enc!r}")
    if flat.size != count:
        raise ValueError(f"array data holds {flat.size} values, shape {shape} needs {count}")
    if order == "F":
        return flat.reshape(shape[::-1]).T
    return flat.reshape(shape)


# ---- messages -----------------------------------------------------------------------------


def _default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return _encode_array(obj, RAW)
    if isinstance(obj, BaseModel):
        return dict(obj.__dict__)
    if isinstance(obj, enum.Enum):
        return obj.value
    if isinstance(obj, np.generic):
        return obj.item()
    raise EncodeError(f"cannot put a {type(obj).__name__} on the wire")


def encode(message: Message, codecs: Mapping[str, ArrayCodec] | None = None) -> bytes:
    """The payload bytes of a message; ``codecs`` picks an encoding per top-level array field."""
    cls = type(message)
    if not cls.SCHEMA:
        raise EncodeError(f"{cls.__name__} is not a concrete message type")
    body: dict[str, Any] = {SCHEMA_KEY: cls.schema_id()}
    for name, value in message.__dict__.items():
        if isinstance(value, np.ndarray):
            codec = codecs.get(name, RAW) if codecs else RAW
            body[name] = _encode_array(value, codec)
        else:
            body[name] = value
    return msgpack.packb(body, default=_default, use_bin_type=True)


def _upgrades(newer: type[Message], older: type[Message]) -> bool:
    return (
        newer.SCHEMA == older.SCHEMA and newer.VERSION > older.VERSION and issubclass(newer, older)
    )


def decode(
    payload: bytes | bytearray | memoryview,
    expected: type[Message] | None = None,
    encoding: str | None = None,
    max_bytes: int | None = None,
) -> Message:
    """Validate and decode a payload.

    Args:
        payload: the bytes as received.
        expected: the message type the topic carries; another schema raises WRONG_SCHEMA.
        encoding: the Zenoh encoding string it came with; its schema must match the payload's.
        max_bytes: the most the payload, and its arrays decoded, may hold (the topic's
            ``max_bytes``; :data:`DEFAULT_MAX_BYTES` if None); beyond it raises REFUSED.
    """
    cap = DEFAULT_MAX_BYTES if max_bytes is None else max_bytes
    if len(payload) > cap:
        raise DecodeError(
            DecodeFailure.REFUSED, f"payload of {len(payload)} B is beyond the {cap} B cap"
        )
    budget = _Budget(cap)

    def on_map(d: dict[str, Any]) -> Any:
        budget.container()
        return _decode_array(d, budget) if ARRAY_KEY in d else d

    def on_list(items: list[Any]) -> list[Any]:
        budget.container()
        return items

    try:
        body = msgpack.unpackb(
            payload,
            object_hook=on_map,
            list_hook=on_list,
            raw=False,
            strict_map_key=True,
            max_array_len=MAX_CONTAINER_LEN,
            max_map_len=MAX_CONTAINER_LEN,
        )
    except _Refused as exc:
        raise DecodeError(DecodeFailure.REFUSED, str(exc)) from None
    except (
        ValueError,
        TypeError,
        msgpack.ExtraData,
        msgpack.FormatError,
        msgpack.StackError,
    ) as exc:
        raise DecodeError(DecodeFailure.MALFORMED, f"not a valid payload: {exc}") from None
    except Exception as exc:  # msgpack raises assorted errors on hostile input
        raise DecodeError(DecodeFailure.MALFORMED, f"not a valid payload: {exc!r}") from None
    if not isinstance(body, dict) or not isinstance(body.get(SCHEMA_KEY), str):
        raise DecodeError(
            DecodeFailure.MALFORMED, f"payload is not a message map with {SCHEMA_KEY!r}"
        )
    schema_id = body.pop(SCHEMA_KEY)
    if encoding is not None:
        declared = schema_of_encoding(encoding)
        if declared is not None and declared != schema_id:
            raise DecodeError(
                DecodeFailure.ENCODING_MISMATCH,
                f"encoding says {declared}, payload says {schema_id}",
                schema_id,
            )
    cls = message_type(schema_id)
    if expected is not None and cls is not expected and _upgrades(expected, cls):
        # An older version of the expected schema that the newer one only extends (a subclass
        # adding fields with defaults): read it as the newer one, so old publishers still talk.
        cls = expected
    if expected is not None and cls is not expected:
        raise DecodeError(
            DecodeFailure.WRONG_SCHEMA,
            f"got {schema_id}, this topic carries {expected.schema_id()}",
            schema_id,
        )
    try:
        return cls.model_validate(body)
    except ValidationError as exc:
        errors = "; ".join(
            f"{'.'.join(str(p) for p in e['loc']) or '<root>'}: {e['msg']}"
            for e in exc.errors()[:5]
        )
        raise DecodeError(DecodeFailure.INVALID, f"{schema_id}: {errors}", schema_id) from None


# ---- the wire form as JSON Schema (for MCAP schema records and other tools) --------------------


def _array_map_schema(description: str) -> dict[str, Any]:
    return {
        "type": "object",
        "description": description,
        "properties": {
            ARRAY_KEY: {"const": 1},
            "dtype": {"type": "string", "description": "numpy dtype string, e.g. <f4, |u1"},
            "shape": {"type": "array", "items": {"type": "integer", "minimum": 0}},
            "order": {"enum": ["C", "F"]},
            "enc": {"enum": list(typing.get_args(ArrayEncoding))},
            "data": {
                "type": "string",
                "contentEncoding": "binary",
                "description": "msgpack bin: the array's bytes in the map's encoding",
            },
        },
        "required": [ARRAY_KEY, "dtype", "shape", "order", "enc", "data"],
        "additionalProperties": False,
    }


def _rewrite_arrays(node: Any) -> Any:
    """The model's JSON Schema has arrays where the wire has ``{__nd__, ...}`` maps."""
    if isinstance(node, dict):
        if node.get("type") == "array" and ARRAY_KEY in str(node.get("description", "")):
            return _array_map_schema(node["description"])
        return {k: _rewrite_arrays(v) for k, v in node.items()}
    if isinstance(node, list):
        return [_rewrite_arrays(v) for v in node]
    return node


def wire_json_schema(cls: type[Message]) -> dict[str, Any]:
    """JSON Schema of ``cls``'s payload as it travels: the msgpack map decoded as is, with its
    ``_schema`` field and arrays as ``{__nd__, dtype, shape, order, enc, data}`` maps (msgpack
    ``bin`` is a binary string). Enums are their values, tuples arrays."""
    schema = _rewrite_arrays(cls.model_json_schema())
    schema["properties"] = {SCHEMA_KEY: {"const": cls.schema_id()}, **schema["properties"]}
    schema["required"] = [SCHEMA_KEY, *schema.get("required", [])]
    schema["$comment"] = "lrognav wire form (msgpack); see lrognav.codec"
    return schema
