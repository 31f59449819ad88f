"""MCAP recordings of bus traffic: write samples as they arrive, read them back in time order.

Consumes raw samples (key, payload bytes, Zenoh encoding, arrival time); produces an MCAP file
with one channel per key, message encoding ``msgpack``, and per schema (``RgbdFrame/v1``, ...) an
MCAP schema record holding the JSON Schema of the payload as it travels
(:func:`lrognav.codec.wire_json_schema`: the ``_schema`` field, arrays as ``__nd__`` maps), so
other MCAP tools can show what each channel carries. Payloads are stored byte for byte, valid or
not: a recording is evidence. :meth:`Recorder.flush` closes the chunk in progress; the recorder
calls it every second, so a recorder killed mid-run leaves a file that :func:`read_recording`
reads up to the last flush (MCAP without its summary is read as a stream).
No Zenoh here; the recorder service and ``lrognav replay`` do the bus side.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO

from lrognav import codec
from lrognav.codec import DecodeError
from lrognav.errors import LrognavError

MESSAGE_ENCODING = "msgpack"
SCHEMA_ENCODING = "jsonschema"
PROFILE = "lrognav"
ENCODING_METADATA = "zenoh_encoding"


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


class Recorder:
    """Writes samples to an MCAP file; ``close()`` (or ``with``) writes the index and summary."""

    def __init__(self, path: str | Path, *, chunk_size: int = 4 * 1024 * 1024) -> None:
        writer_cls, compression, _ = _mcap()
        self.path = Path(path)
        if self.path.parent and not self.path.parent.exists():
            raise RecordingError(f"cannot record to {self.path}: {self.path.parent} does not exist")
        try:
            self._file: IO[bytes] = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        except OSError as exc:
            raise RecordingError(f"cannot record to {self.path}: {exc.strerror or exc}") from None
        self._writer = writer_cls(self._file, chunk_size=chunk_size, compression=compression.ZSTD)
        self._writer.start(profile=PROFILE, library="lrognav")
        self._schemas: dict[str, int] = {}
        self._channels: dict[tuple[str, str], int] = {}
        self._seq: dict[int, int] = {}
        self.messages = 0
        self.bytes = 0
        self._closed = False

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _schema_id(self, schema: str | None) -> int:
        if schema is None:
            return 0  # MCAP: no schema
        if schema not in self._schemas:
            try:
                cls = codec.message_type(schema)
                data = json.dumps(codec.wire_json_schema(cls)).encode()
            except DecodeError:
                data = b""  # unknown to this build: record the name, say nothing about it
            self._schemas[schema] = self._writer.register_schema(
                name=schema, encoding=SCHEMA_ENCODING, data=data
            )
        return self._schemas[schema]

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
        ch_key = (key, encoding)
        channel = self._channels.get(ch_key)
        if channel is None:
            schema_id = self._schema_id(codec.schema_of_encoding(encoding))
            channel = self._writer.register_channel(
                topic=key,
                message_encoding=MESSAGE_ENCODING,
                schema_id=schema_id,
                metadata={ENCODING_METADATA: encoding},
            )
            self._channels[ch_key] = channel
        seq = self._seq.get(channel, 0)
        self._seq[channel] = seq + 1
        self._writer.add_message(
            channel_id=channel,
            log_time=log_time_ns,
            data=payload,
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
            self._writer.finish()
            self._file.close()


@dataclass(frozen=True)
class RecordedSample:
    key: str
    payload: bytes
    encoding: str
    log_time_ns: int
    schema: str | None


def read_recording(path: str | Path, key_filter: str | None = None) -> Iterator[RecordedSample]:
    """Samples of an MCAP recording in log-time order (``key_filter``: a prefix of the key).

    A file whose writer was killed has no summary: it is read as a stream of records, in write
    order, up to the last complete chunk."""
    _, _, make_reader = _mcap()
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"recording not found: {path}")
    yielded = 0
    with open(path, "rb") as f:
        try:
            for schema, channel, message in make_reader(f).iter_messages(log_time_order=True):
                if key_filter and not channel.topic.startswith(key_filter):
                    continue
                yielded += 1
                yield _sample(schema, channel, message)
            return
        except Exception as exc:
            if isinstance(exc, (FileNotFoundError, GeneratorExit)) or yielded:
                raise
            first_error = exc
    yield from _read_unfinished(path, key_filter, first_error)


def _sample(schema, channel, message) -> RecordedSample:
    return RecordedSample(
        key=channel.topic,
        payload=message.data,
        encoding=channel.metadata.get(ENCODING_METADATA, "application/msgpack"),
        log_time_ns=message.log_time,
        schema=schema.name if schema is not None else None,
    )


def _read_unfinished(
    path: Path, key_filter: str | None, first_error: Exception
) -> Iterator[RecordedSample]:
    from mcap.records import Channel, Message, Schema
    from mcap.stream_reader import StreamReader

    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    streamed = 0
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
                    streamed += 1
                    yield _sample(schemas.get(channel.schema_id), channel, record)
        except Exception as exc:
            if isinstance(exc, GeneratorExit):
                raise
            if streamed == 0 and not channels:
                raise ValueError(
                    f"{path} is not a readable MCAP recording: {first_error}"
                ) from first_error
            # else: the unfinished tail after the last complete chunk of a killed writer


def summarize(path: str | Path) -> dict[str, dict[str, int | str | None]]:
    """Per key: message count, bytes, schema (for ``lrognav replay --list``)."""
    out: dict[str, dict[str, int | str | None]] = {}
    for s in read_recording(path):
        row = out.setdefault(s.key, {"messages": 0, "bytes": 0, "schema": s.schema})
        row["messages"] = int(row["messages"] or 0) + 1
        row["bytes"] = int(row["bytes"] or 0) + len(s.payload)
    return out
