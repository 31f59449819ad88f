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
that disagrees with the payload, invalid fields. A topic that expects version N of a schema also
reads an older version M when class N subclasses class M (N only adds fields with defaults):
the payload is validated as N. Raw arrays decode as read-only views of the
received bytes (no copy).
"""

from __future__ import annotations

import enum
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


class DecodeError(LrognavError):
    """A payload that cannot become a message; ``reason`` says why, in one closed enum."""

    def __init__(self, reason: DecodeFailure, detail: str, schema: str | None = None) -> None:
        super().__init__(f"{reason.value}: {detail}")
        self.reason = reason
        self.detail = detail
        self.schema = schema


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


def _decode_array(d: dict[str, Any]) -> np.ndarray:
    try:
        dtype = np.dtype(d["dtype"])
        shape = tuple(int(s) for s in d["shape"])
        order = d.get("order", "C")
        enc = d["enc"]
        data = d["data"]
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"bad array header: {exc}") from None
    if dtype.hasobject:
        raise ValueError("object arrays are not allowed")
    if any(s < 0 for s in shape) or order not in ("C", "F"):
        raise ValueError(f"bad array shape {shape} or order {order!r}")
    if not isinstance(data, bytes):
        raise ValueError("array data must be msgpack bin")
    count = int(np.prod(shape, dtype=np.int64))
    if enc == "raw":
        flat = np.frombuffer(data, dtype=dtype)
    elif enc == "zlib":
        expected = count * dtype.itemsize
        # A bound on the output, so a hostile payload cannot inflate without limit.
        dec = zlib.decompressobj()
        raw = dec.decompress(data, expected + 1)
        if len(raw) != expected or dec.unconsumed_tail:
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


def _object_hook(d: dict[str, Any]) -> Any:
    if ARRAY_KEY in d:
        return _decode_array(d)
    return d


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
) -> Message:
    """Validate and decode a payload.

    Args:
        payload: the bytes as received.
        expected: the message type the topic carries; another schema raises WRONG_SCHEMA.
        encoding: the Zenoh encoding string it came with; its schema must match the payload's.
    """
    try:
        body = msgpack.unpackb(payload, object_hook=_object_hook, raw=False, strict_map_key=True)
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
