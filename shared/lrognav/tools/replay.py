"""Publish an MCAP recording back onto the bus, with its original timing or as fast as possible.

Consumes a recording (``lrognav.recording``, msgpack or json); produces the same payloads with
the same encodings on the same keys (optionally for another robot name), and what reading the file
found (:class:`~lrognav.recording.ReadReport`: a file cut short, the recorder's drops). This is how
one service is regression-tested against recorded inputs.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

from lrognav.config import BusConfig
from lrognav.recording import ReadReport, read_recording
from lrognav.topics import ROOT, check_name, parse_key
from lrognav.transport.bus import Bus, Publisher

log = logging.getLogger("lrognav.replay")


@dataclass(frozen=True)
class ReplayResult:
    messages: int
    bytes: int
    duration_s: float
    recorded_span_s: float
    report: ReadReport = field(default_factory=ReadReport)


def remap_robot(key: str, robot: str | None) -> str:
    if robot is None:
        return key
    parsed = parse_key(key)
    if parsed is None:
        return key
    return f"{ROOT}/{check_name(robot, 'robot')}/{parsed.name}"


def replay(
    path: str,
    bus_cfg: BusConfig,
    *,
    fast: bool = False,
    speed: float = 1.0,
    robot: str | None = None,
    key_filter: str | None = None,
    wait_for_subscribers_s: float = 2.0,
    bus: Bus | None = None,
) -> ReplayResult:
    """Replay a recording; ``speed`` scales the original timing (ignored with ``fast``)."""
    if speed <= 0:
        raise ValueError("speed must be positive")
    channels = {(s.key, s.encoding): len(s.payload) for s in read_recording(path, key_filter)}
    own_bus = bus is None
    bus = bus or Bus(bus_cfg)
    try:
        # Declare every publisher first and give subscribers time to match: Zenoh drops puts
        # that nobody has asked for, and the first messages of a recording matter.
        pubs: dict[tuple[str, str], Publisher] = {}
        for (key, encoding), size in channels.items():
            pubs[(key, encoding)] = bus.raw_publisher(
                remap_robot(key, robot), encoding, large=size > 65536
            )
        deadline = time.monotonic() + wait_for_subscribers_s
        for (key, _), pub in pubs.items():
            if not pub.wait_for_subscribers(max(0.0, deadline - time.monotonic())):
                log.warning("no subscriber for %s; replaying it anyway", remap_robot(key, robot))
        n = nbytes = 0
        first_log = last_log = None
        start = time.monotonic()
        report = ReadReport()
        for sample in read_recording(path, key_filter, report):
            if first_log is None:
                first_log = sample.log_time_ns
                start = time.monotonic()
            if not fast:
                due = start + (sample.log_time_ns - first_log) / 1e9 / speed
                delay = due - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
            pubs[(sample.key, sample.encoding)].put_bytes(sample.payload)
            n += 1
            nbytes += len(sample.payload)
            last_log = sample.log_time_ns
        span = (
            (last_log - first_log) / 1e9 if first_log is not None and last_log is not None else 0.0
        )
        log.info("replayed %d messages on %d keys", n, len(pubs))
        return ReplayResult(n, nbytes, time.monotonic() - start, span, report)
    finally:
        if own_bus:
            bus.close()
