"""Record every sample under a key expression into an MCAP file, as a service.

Consumes samples from the bus; produces an MCAP file (``lrognav.recording``) and the recorder's
counters. Used by ``services/recorder`` and ``lrognav record``. The samples waiting for the disk
are bounded in number and in bytes (a burst of large frames outruns the disk and the
compressor): beyond either bound the oldest are dropped, counted in ``dropped`` of the
recorder's stats and in the finished file's ``lrognav.recorder`` summary.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

from lrognav.config import BusConfig
from lrognav.messages import Direction
from lrognav.recording import ENCODINGS, MSGPACK, Recorder, RecordingError
from lrognav.topics import all_keys
from lrognav.transport.bus import RawSample
from lrognav.transport.service import Service


@dataclass(frozen=True)
class RecorderConfig:
    """Record bus traffic to MCAP."""

    path: Path = field(default=Path("runs/recording.mcap"), metadata={"help": "MCAP file to write"})
    key_expr: str = field(
        default="", metadata={"help": "key expression to record (default lrognav/<robot>/**)"}
    )
    duration_s: float = field(
        default=0.0, metadata={"help": "stop after this many seconds (0: until stopped)"}
    )
    queue_length: int = field(
        default=100_000, metadata={"help": "samples that may wait for the disk before drops"}
    )
    queue_bytes: int = field(
        default=256 * 1024 * 1024,
        metadata={"help": "payload bytes that may wait for the disk before drops"},
    )
    flush_every_s: float = field(
        default=1.0, metadata={"help": "write the chunk in progress this often (what a kill loses)"}
    )
    encoding: str = field(
        default=MSGPACK,
        metadata={"help": "message encoding: msgpack (exact bytes) or json (Foxglove decodes it)"},
    )

    def __post_init__(self) -> None:
        if self.encoding not in ENCODINGS:
            raise ValueError(f"encoding {self.encoding!r}: expected one of {', '.join(ENCODINGS)}")
        if self.queue_length < 1 or self.queue_bytes < 1:
            raise ValueError("queue_length and queue_bytes must be at least 1")
        if self.flush_every_s <= 0:
            raise ValueError("flush_every_s must be positive")


def run_recorder(
    cfg: RecorderConfig, bus_cfg: BusConfig, *, name: str = "recorder", signals: bool = True
) -> int:
    path = Path(cfg.path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RecordingError(f"cannot record to {path}: {exc.strerror or exc}") from None
    key_expr = cfg.key_expr or all_keys(bus_cfg.robot)
    with Recorder(path, encoding=cfg.encoding) as rec, Service(name, bus_cfg, cfg) as svc:
        if signals:
            svc.install_signal_handlers()

        deletes = 0

        def on_sample(sample: RawSample) -> None:
            nonlocal deletes
            if sample.deleted:
                deletes += 1
            else:
                rec.write(sample.key, sample.payload, sample.encoding, sample.arrival_ns)

        svc.subscribe_raw(
            key_expr, on_sample, queue_length=cfg.queue_length, queue_bytes=cfg.queue_bytes
        )
        svc.every(cfg.flush_every_s, rec.flush)
        svc.log.info("recording %s to %s (%s)", key_expr, path, cfg.encoding)
        started = time.monotonic()
        try:
            svc.spin(duration_s=cfg.duration_s or None)
        finally:
            # Into the file's summary as it closes (after the Service): every sample received
            # and not written, dropped from the queue or otherwise (waiting at the stop, a
            # write that failed).
            counters = [t for t in svc.stats().topics if t.direction == Direction.IN]
            dropped = sum(t.dropped for t in counters)
            received = sum(t.messages for t in counters)
            rec.counters["dropped"] = dropped
            rec.counters["unwritten"] = max(0, received - dropped - deletes - rec.messages)
        svc.log.info(
            "wrote %d messages (%.1f MB) in %.1f s to %s; %d dropped (queue full), %d unwritten",
            rec.messages,
            rec.bytes / 1e6,
            time.monotonic() - started,
            path,
            rec.counters["dropped"],
            rec.counters["unwritten"],
        )
    return 0
