"""MCAP recordings of bus traffic: write samples as they arrive, read them back in time order.

Consumes raw samples (key, payload bytes, Zenoh encoding, arrival time); produces an MCAP file
with one channel per key and per schema (``RgbdFrame/v1``, ...) an MCAP schema record holding the
JSON Schema of the payload, so other MCAP tools can show what each channel carries. Two message
encodings (``Recorder(encoding=...)``, ``lrognav record --encoding``):

- ``msgpack`` (the default): payloads byte for byte, valid or not (a recording is evidence); the
  schema is :func:`lrognav.codec.wire_json_schema` (arrays as ``__nd__`` maps, ``data`` msgpack
  bin). Foxglove lists these channels but cannot decode msgpack.
- ``json``: what Foxglove decodes. Each payload becomes its msgpack map as JSON, an array's
  ``data`` base64, under :func:`json_wire_schema` (the same schema with ``data`` a base64
  string). A payload is written so only when its JSON turns back into exactly the same bytes
  (:func:`json_to_payload`), which the recorder checks for each one; any other (not msgpack, NaN,
  a foreign layout) goes byte for byte, base64, on a ``RawPayload`` channel of its key, so
  replay still publishes exactly what the bus carried.

:meth:`Recorder.flush` closes the chunk in progress; the recorder calls it every second, so a
recorder killed mid-run (SIGKILL, power loss) leaves a file that :func:`read_recording` reads up
to the last flush, as a stream, and says so (:attr:`ReadReport.cut_short`). A recorder that
closes (SIGTERM, SIGINT, its duration) writes the index and summary, which standard indexed
readers need, and a ``lrognav.recorder`` metadata record with its counters (drops included).
No Zenoh here; the recorder service and ``lrognav replay`` do the bus side.
"""

from __future__ import annotations

import base64
import binascii
import json
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import msgpack

from lrognav import codec
from lrognav.codec import DecodeError
from lrognav.errors import LrognavError
from lrognav.messages import Message

MSGPACK = "msgpack"
JSON = "json"
ENCODINGS = (MSGPACK, JSON)
MESSAGE_ENCODING = MSGPACK  # the default
SCHEMA_ENCODING = "jsonschema"
PROFILE = "lrognav"
ENCODING_METADATA = "zenoh_encoding"
# On a json recording's channels: "message" (the payload's JSON form) or "raw" (RawPayload).
FORM_METADATA = "lrognav_form"
RAW_SCHEMA = "RawPayload"
RAW_FIELD = "msgpack_base64"
SUMMARY_METADATA = "lrognav.recorder"
_BASE64_PATTERN = "^[A-Za-z0-9+/]*={0,2}$"


def _mcap():
    try:
        from mcap.reader import make_reader
        from mcap.writer import CompressionType, Writer
    except ImportError:  # pragma: no cover - depends on the install
        raise RuntimeError(
            "recording needs the mcap package: pip install 'lrognav[record]'"
        ) from None
    return Writer, CompressionType, make_reader


class RecordingError(LrognavError, OSError):
    """A recording cannot be written where asked (missing folder, no permission, a directory)."""


class RecordedMessageError(LrognavError, ValueError):
    """A json recording's message that is not the JSON form of a payload (a damaged file)."""


# ---- the JSON form -------------------------------------------------------------------------


def _bin_to_base64(obj: Any) -> str:
    if isinstance(obj, bytes):
        return base64.b64encode(obj).decode("ascii")
    raise TypeError(f"no JSON form for {type(obj).__name__}")


def _base64_to_bin(d: dict[str, Any]) -> dict[str, Any]:
    if d.get(codec.ARRAY_KEY) == 1 and isinstance(d.get("data"), str):
        d["data"] = base64.b64decode(d["data"], validate=True)
    return d


def json_to_payload(data: bytes | str) -> bytes:
    """The msgpack payload of a message's JSON form (each array's ``data`` from base64)."""
    try:
        body = json.loads(data, object_hook=_base64_to_bin)
    except (ValueError, binascii.Error) as exc:
        raise ValueError(f"not a message's JSON form: {exc}") from None
    return msgpack.packb(body, use_bin_type=True)


def payload_to_json(payload: bytes, schema_id: str | None = None) -> bytes | None:
    """The JSON form of a msgpack payload (bin as base64), or None when it has none that
    :func:`json_to_payload` turns back into the same bytes (not msgpack, NaN or infinity,
    float32, bin outside an array's ``data``, ...) or, given ``schema_id``, when it is not a
    map of that schema."""
    try:
        body = msgpack.unpackb(payload, raw=False, strict_map_key=True)
        if schema_id is not None and (
            not isinstance(body, dict) or body.get(codec.SCHEMA_KEY) != schema_id
        ):
            return None
        text = json.dumps(body, default=_bin_to_base64, allow_nan=False, separators=(",", ":"))
    except Exception:  # msgpack raises assorted errors on arbitrary bytes; json on NaN, ext
        return None
    data = text.encode()
    try:
        if json_to_payload(data) != payload:
            return None
    except (ValueError, TypeError):
        return None
    return data


def _base64_data(node: Any) -> Any:
    if isinstance(node, dict):
        if node.get("contentEncoding") == "binary":
            return {
                "type": "string",
                "contentEncoding": "base64",
                "pattern": _BASE64_PATTERN,
                "description": "base64 of the array's bytes in the map's encoding",
            }
        return {k: _base64_data(v) for k, v in node.items()}
    if isinstance(node, list):
        return [_base64_data(v) for v in node]
    return node


def json_wire_schema(cls: type[Message]) -> dict[str, Any]:
    """JSON Schema of ``cls``'s payload in its JSON form: :func:`lrognav.codec.wire_json_schema`
    with each array's ``data`` a base64 string."""
    schema = _base64_data(codec.wire_json_schema(cls))
    schema["$comment"] = "lrognav wire form as JSON (arrays' data base64); see lrognav.recording"
    return schema


RAW_JSON_SCHEMA: dict[str, Any] = {
    "type": "object",
    "description": "a payload with no exact JSON form, byte for byte (lrognav.recording)",
    "properties": {RAW_FIELD: {"type": "string", "contentEncoding": "base64"}},
    "required": [RAW_FIELD],
    "additionalProperties": False,
}


# ---- writing -------------------------------------------------------------------------------


class Recorder:
    """Writes samples to an MCAP file; ``close()`` (or ``with``) writes the index and summary."""

    def __init__(
        self,
        path: str | Path,
        *,
        encoding: str = MSGPACK,
        chunk_size: int = 4 * 1024 * 1024,
    ) -> None:
        if encoding not in ENCODINGS:
            raise ValueError(f"recording encoding {encoding!r}: expected one of {ENCODINGS}")
        writer_cls, compression, _ = _mcap()
        self.path = Path(path)
        self.encoding = encoding
        if self.path.parent and not self.path.parent.exists():
            raise RecordingError(f"cannot record to {self.path}: {self.path.parent} does not exist")
        try:
            self._file: IO[bytes] = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        except OSError as exc:
            raise RecordingError(f"cannot record to {self.path}: {exc.strerror or exc}") from None
        self._writer = writer_cls(self._file, chunk_size=chunk_size, compression=compression.ZSTD)
        self._writer.start(profile=PROFILE, library="lrognav")
        self._schemas: dict[str, int] = {}
        self._channels: dict[tuple[str, str, bool], int] = {}
        self._seq: dict[int, int] = {}
        self.messages = 0
        self.bytes = 0
        self.raw = 0  # json recordings: payloads with no exact JSON form, kept as RawPayload
        self.counters: dict[str, int] = {}  # the recorder's own (drops): written on close
        self._closed = False

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _schema_doc(self, schema: str) -> bytes:
        try:
            cls = codec.message_type(schema)
        except DecodeError:
            # Unknown to this build: record the name; a json reader still gets an object.
            return b"" if self.encoding == MSGPACK else b'{"type": "object"}'
        doc = codec.wire_json_schema(cls) if self.encoding == MSGPACK else json_wire_schema(cls)
        return json.dumps(doc).encode()

    def _schema_id(self, schema: str | None) -> int:
        if schema is None:
            return 0  # MCAP: no schema
        if schema not in self._schemas:
            data = json.dumps(RAW_JSON_SCHEMA).encode() if schema == RAW_SCHEMA else None
            self._schemas[schema] = self._writer.register_schema(
                name=schema,
                encoding=SCHEMA_ENCODING,
                data=data if data is not None else self._schema_doc(schema),
            )
        return self._schemas[schema]

    def _channel(self, key: str, encoding: str, raw: bool) -> int:
        ch_key = (key, encoding, raw)
        channel = self._channels.get(ch_key)
        if channel is None:
            schema = RAW_SCHEMA if raw else codec.schema_of_encoding(encoding)
            metadata = {ENCODING_METADATA: encoding}
            if self.encoding == JSON:
                metadata[FORM_METADATA] = "raw" if raw else "message"
            channel = self._writer.register_channel(
                topic=key,
                message_encoding=self.encoding,
                schema_id=self._schema_id(schema),
                metadata=metadata,
            )
            self._channels[ch_key] = channel
        return channel

    def write(
        self,
        key: str,
        payload: bytes,
        encoding: str,
        log_time_ns: int,
        publish_time_ns: int | None = None,
    ) -> None:
        if self._closed:
            raise RuntimeError(f"recorder for {self.path} is closed")
        data, raw = payload, False
        if self.encoding == JSON:
            schema = codec.schema_of_encoding(encoding)
            as_json = payload_to_json(payload, schema) if schema is not None else None
            if as_json is None:
                raw = True
                self.raw += 1
                data = json.dumps({RAW_FIELD: base64.b64encode(payload).decode("ascii")}).encode()
            else:
                data = as_json
        channel = self._channel(key, encoding, raw)
        seq = self._seq.get(channel, 0)
        self._seq[channel] = seq + 1
        self._writer.add_message(
            channel_id=channel,
            log_time=log_time_ns,
            data=data,
            publish_time=publish_time_ns if publish_time_ns is not None else log_time_ns,
            sequence=seq,
        )
        self.messages += 1
        self.bytes += len(payload)

    def flush(self) -> None:
        """Write the chunk in progress to the file (what a crash after this cannot lose)."""
        if not self._closed:
            self._writer.flush()

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            summary = {
                "encoding": self.encoding,
                "messages": self.messages,
                "bytes": self.bytes,
                "raw": self.raw,
                **self.counters,
            }
            self._writer.add_metadata(SUMMARY_METADATA, {k: str(v) for k, v in summary.items()})
            self._writer.finish()
            self._file.close()


# ---- reading -------------------------------------------------------------------------------


@dataclass(frozen=True)
class RecordedSample:
    key: str
    payload: bytes
    encoding: str
    log_time_ns: int
    schema: str | None


@dataclass
class ReadReport:
    """What reading a recording found, filled in as :func:`read_recording` goes."""

    messages: int = 0
    # No summary or index (its recorder was killed): read as a stream of records up to the end
    # of its last complete chunk; what came after the recorder's last flush is lost.
    cut_short: bool = False
    recorder: dict[str, str] = field(default_factory=dict)  # its counters, in a finished file

    @property
    def lost(self) -> int:
        """Samples the recorder received and did not write: dropped from its full queue, or
        not written otherwise: still waiting when it stopped, or a write that failed (0 when the
        file does not say)."""
        return int(self.recorder.get("dropped", "0")) + int(self.recorder.get("unwritten", "0"))


def read_recording(
    path: str | Path, key_filter: str | None = None, report: ReadReport | None = None
) -> Iterator[RecordedSample]:
    """Samples of an MCAP recording in log-time order (``key_filter``: a prefix of the key), as
    the bus carried them (a json recording's messages turned back into their payloads).

    A file whose writer was killed has no summary: it is read as a stream of records, in write
    order, up to the last complete chunk, and ``report.cut_short`` says so."""
    _, _, make_reader = _mcap()
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"recording not found: {path}")
    report = report if report is not None else ReadReport()
    with open(path, "rb") as f:
        try:
            reader = make_reader(f)
            for schema, channel, message in reader.iter_messages(log_time_order=True):
                if key_filter and not channel.topic.startswith(key_filter):
                    continue
                sample = _sample(schema, channel, message.data, message.log_time)
                report.messages += 1
                yield sample
            for meta in reader.iter_metadata():
                if meta.name == SUMMARY_METADATA:
                    report.recorder = dict(meta.metadata)
            return
        except Exception as exc:
            if isinstance(exc, (FileNotFoundError, RecordedMessageError)) or report.messages:
                raise
            first_error = exc
    report.cut_short = True
    yield from _read_unfinished(path, key_filter, first_error, report)


def _payload(channel: Any, data: bytes) -> bytes:
    if channel.message_encoding != JSON:
        return data
    try:
        if channel.metadata.get(FORM_METADATA) == "raw":
            return base64.b64decode(json.loads(data)[RAW_FIELD], validate=True)
        return json_to_payload(data)
    except (ValueError, KeyError, TypeError, binascii.Error) as exc:
        raise RecordedMessageError(f"a message on {channel.topic} is damaged: {exc}") from None


def _sample(schema: Any, channel: Any, data: bytes, log_time_ns: int) -> RecordedSample:
    return RecordedSample(
        key=channel.topic,
        payload=_payload(channel, data),
        encoding=channel.metadata.get(ENCODING_METADATA, codec.ENCODING_PREFIX),
        log_time_ns=log_time_ns,
        schema=None if schema is None or schema.name == RAW_SCHEMA else schema.name,
    )


def _read_unfinished(
    path: Path, key_filter: str | None, first_error: Exception, report: ReadReport
) -> Iterator[RecordedSample]:
    from mcap.records import Channel, Message, Schema
    from mcap.stream_reader import StreamReader

    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    with open(path, "rb") as f:
        try:
            for record in StreamReader(f).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Message) and record.channel_id in channels:
                    channel = channels[record.channel_id]
                    if key_filter and not channel.topic.startswith(key_filter):
                        continue
                    sample = _sample(
                        schemas.get(channel.schema_id), channel, record.data, record.log_time
                    )
                    report.messages += 1
                    yield sample
        except Exception as exc:
            if isinstance(exc, RecordedMessageError):
                raise
            if report.messages == 0 and not channels:
                raise ValueError(
                    f"{path} is not a readable MCAP recording: {first_error}"
                ) from first_error
            # else: the unfinished tail after the last complete chunk of a killed writer


def summarize(
    path: str | Path, report: ReadReport | None = None
) -> dict[str, dict[str, int | str | None]]:
    """Per key: message count, bytes, schema (for ``lrognav replay --list``)."""
    out: dict[str, dict[str, int | str | None]] = {}
    for s in read_recording(path, report=report):
        row = out.setdefault(s.key, {"messages": 0, "bytes": 0, "schema": s.schema})
        row["messages"] = int(row["messages"] or 0) + 1
        row["bytes"] = int(row["bytes"] or 0) + len(s.payload)
    return out


def describe_report(report: ReadReport) -> list[str]:
    """Lines a user should read about a recording (cut short, drops), none when all is well."""
    lines = []
    if report.cut_short:
        lines.append(
            f"recovered {report.messages} messages of a file cut short (no index or summary: "
            "its recorder was killed; what came after its last flush is lost)"
        )
    if report.lost:
        dropped = int(report.recorder.get("dropped", "0"))
        left = report.lost - dropped
        lines.append(
            f"the recorder lost {report.lost} samples: {dropped} dropped from its full queue, "
            f"{left} not written otherwise (waiting when it stopped, or a failed write)"
        )
    return lines
