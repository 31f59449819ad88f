"""Record every sample under a key expression into an MCAP file, as a service.

Consumes samples from the bus; produces an MCAP file (``lrognav.recording``) and the recorder's
counters. Used by ``services/recorder`` and ``lrognav record``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

from lrognav.config import BusConfig
from lrognav.recording import Recorder, RecordingError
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
    flush_every_s: float = field(
        default=1.0, metadata={"help": "write the chunk in progress this often (what a kill loses)"}
    )


def run_recorder(
    cfg: RecorderConfig, bus_cfg: BusConfig, *, name: str = "recorder", signals: bool = True
) -> int:
    path = Path(cfg.path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RecordingError(f"cannot record to {path}: {exc.strerror or exc}") from None
    key_expr = cfg.key_expr or all_keys(bus_cfg.robot)
    with Recorder(path) as rec, Service(name, bus_cfg, cfg) as svc:
        if signals:
            svc.install_signal_handlers()

        def on_sample(sample: RawSample) -> None:
            if not sample.deleted:
                rec.write(sample.key, sample.payload, sample.encoding, sample.arrival_ns)

        svc.subscribe_raw(key_expr, on_sample, queue_length=cfg.queue_length)
        svc.every(cfg.flush_every_s, rec.flush)
        svc.log.info("recording %s to %s", key_expr, path)
        started = time.monotonic()
        svc.spin(duration_s=cfg.duration_s or None)
        svc.log.info(
            "wrote %d messages (%.1f MB) in %.1f s to %s",
            rec.messages,
            rec.bytes / 1e6,
            time.monotonic() - started,
            path,
        )
    return 0
