"""Decompression bombs against a real service process: the mapper (``python -m services.mapper``)
on a loopback router gets zlib and PNG bombs of about 1 MB from a plain Zenoh session (msgpack
and zlib, no lrognav), claiming a huge shape or a normal one. Its peak resident set (VmHWM) may
not grow by 100 MB, every bomb is counted as refused, and it keeps running.

Before bounded decoding, the 1 GB zlib claim grew the mapper by about 1 GB and a 0.39 MB PNG
by 400 MB or more (the PNG was decoded before its size was checked)."""

from __future__ import annotations

import json
from pathlib import Path

import zenoh

from lrognav.topics import topic
from lrognav.transport.service import fetch_stats
from tests.contract.bombs import ENCODINGS, frame_bombs

from .helpers import endpoint, running_service, wait_for

GROWTH_LIMIT_MB = 100


def _status_mb(pid: int) -> dict[str, float]:
    out = {}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        name, _, value = line.partition(":")
        if name in ("VmRSS", "VmHWM"):
            out[name] = int(value.split()[0]) / 1024
    return out


def test_bombs_cannot_grow_the_mapper_and_are_counted_as_refused(router, port):
    bombs = frame_bombs()
    sizes = {what: len(payload) for _, what, payload in bombs}
    assert max(sizes.values()) < 1_100_000, sizes
    with running_service(port, "mapper") as (bus, out):
        (stats,) = fetch_stats(bus, "robot0", "mapper")
        pid = stats.pid

        def taken(name: str) -> int:
            """Samples of ``name`` the mapper received and is done with, whatever became of them."""
            for s in fetch_stats(bus, "robot0", "mapper"):
                t = next(t for t in s.topics if t.key == topic(name).key("robot0"))
                return t.handled + t.dropped + t.refused + t.decode_errors
            return -1

        conf = zenoh.Config()
        conf.insert_json5("mode", json.dumps("client"))
        conf.insert_json5("connect/endpoints", json.dumps([endpoint(port)]))
        conf.insert_json5("scouting/multicast/enabled", "false")
        with zenoh.open(conf) as session:
            pubs = {
                name: session.declare_publisher(
                    topic(name).key("robot0"),
                    encoding=zenoh.Encoding(encoding),
                    congestion_control=zenoh.CongestionControl.BLOCK,  # Zenoh may drop 1 MB
                )
                for name, encoding in ENCODINGS.items()
                if name != "sim/semantic"  # the mapper's topics only
            }
            for pub in pubs.values():  # its token comes before its subscriptions
                wait_for(lambda p=pub: bool(p.matching_status.matching), what="mapper subscribed")
            before = _status_mb(pid)
            for name, what, payload in bombs:
                # One at a time: each is decoded (or refused) before the next comes. A put can
                # be lost on a loaded machine (a sample is not a delivery): then send it again.
                done = taken(name) + 1
                for _attempt in range(3):
                    pubs[name].put(payload)
                    try:
                        wait_for(lambda n=name, k=done: taken(n) >= k, timeout_s=20, what=what)
                        break
                    except AssertionError:
                        continue
                else:
                    raise AssertionError(f"the mapper never took the {what} bomb:\n{out.text()}")
            for pub in pubs.values():
                pub.undeclare()
        after = _status_mb(pid)
        (stats,) = fetch_stats(bus, "robot0", "mapper")
    counters = {t.key: t for t in stats.topics}
    rgbd = counters[topic("sensor/rgbd").key("robot0")]
    labels = counters[topic("perception/semantic").key("robot0")]
    growth_mb = after["VmHWM"] - before["VmHWM"]
    print(
        f"mapper VmHWM {before['VmHWM']:.0f} -> {after['VmHWM']:.0f} MB, "
        f"VmRSS {before['VmRSS']:.0f} -> {after['VmRSS']:.0f} MB; refused: "
        f"sensor/rgbd {rgbd.refused}, perception/semantic {labels.refused}"
    )
    assert growth_mb < GROWTH_LIMIT_MB, f"the bombs grew the mapper by {growth_mb:.0f} MB"
    assert rgbd.refused == rgbd.messages >= 3 and labels.refused == labels.messages >= 2
    assert rgbd.decode_errors == labels.decode_errors == 0
    assert rgbd.handled == labels.handled == 0
    assert "refused a bad payload" in out.text()
