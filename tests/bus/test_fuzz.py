"""Payload fuzzing against a running subscriber process: no crash, every bad message counted."""

from __future__ import annotations

import random

import msgpack

from lrognav import codec
from lrognav import messages as m
from lrognav.topics import alive_pattern, topic
from lrognav.transport.bus import Bus
from lrognav.transport.service import fetch_stats

from .helpers import LineReader, client_config, lrognav, wait_for


def _bad_payloads(rng: random.Random) -> list[tuple[bytes, str]]:
    """(payload, encoding) pairs that must each count as one decode error on cmd/vel."""
    good = codec.encode(m.VelocityCommand(linear_mps=0.1, angular_radps=0.0))
    enc = codec.encoding_of(m.VelocityCommand)
    body = msgpack.unpackb(good, raw=False)
    bad: list[tuple[bytes, str]] = []
    bad += [(rng.randbytes(rng.randint(0, 300)), enc) for _ in range(60)]  # random bytes
    bad += [(good[: rng.randint(0, len(good) - 1)], enc) for _ in range(20)]  # truncated
    bad.append(
        (
            codec.encode(m.Odometry(pose=m.Pose2D(x_m=0, y_m=0, yaw_rad=0))),
            codec.encoding_of(m.Odometry),
        )
    )
    bad.append(
        (
            msgpack.packb({**body, "_schema": "VelocityCommand/v2"}),
            "application/msgpack;VelocityCommand/v2",
        )
    )
    bad.append((msgpack.packb({**body, "_schema": "Warp/v1"}), enc))
    bad.append((msgpack.packb({**body, "linear_mps": "fast"}), enc))
    bad.append((msgpack.packb({**body, "linear_mps": float("inf")}), enc))
    bad.append((good, codec.encoding_of(m.ActionCommand)))  # encoding disagrees with payload
    bad.append((msgpack.packb([1, 2, 3]), enc))
    frame = bytearray(good)
    for _ in range(20):  # bit flips in the schema string itself
        f = bytearray(frame)
        i = rng.randrange(2, 20)
        f[i] ^= 0x20 if chr(f[i]).isalpha() else 0x01
        if bytes(f) != good:
            try:
                codec.decode(bytes(f), m.VelocityCommand, enc)
            except codec.DecodeError:
                bad.append((bytes(f), enc))
    return bad


def test_fuzzed_payloads_are_counted_and_never_crash_the_subscriber(router, port):
    rng = random.Random(1234)
    bad = _bad_payloads(rng)
    valid = [m.VelocityCommand(seq=i, linear_mps=0.0, angular_radps=0.1) for i in range(10)]
    proc = lrognav("echo", "cmd/vel", "--json", port=port)
    out = LineReader(proc.stdout)
    try:
        with Bus(client_config(port)) as bus:
            wait_for(
                lambda: any("/alive/echo-" in k for k in bus.alive(alive_pattern())),
                what="echo alive",
            )
            service = next(k for k in bus.alive(alive_pattern()) if "/alive/echo-" in k).rsplit(
                "/", 1
            )[1]
            key = topic("cmd/vel").key("robot0")
            pubs: dict[str, object] = {}
            sent = 0
            schedule = [(p, e) for p, e in bad] + [
                (codec.encode(v), codec.encoding_of(m.VelocityCommand)) for v in valid
            ]
            rng.shuffle(schedule)
            for payload, encoding in schedule:
                pub = pubs.get(encoding)
                if pub is None:
                    pub = pubs[encoding] = bus.raw_publisher(key, encoding)
                    assert pub.wait_for_subscribers(5.0)
                pub.put_bytes(payload)
                sent += 1

            def counters():
                (stats,) = fetch_stats(bus, "robot0", service)
                return stats.topics[0]

            wait_for(lambda: counters().messages == sent, what="all payloads received")
            # Received is counted on arrival, decode errors when the spin thread gets to them.
            wait_for(lambda: counters().decode_errors >= len(bad), what="every bad payload counted")
            wait_for(
                lambda: len([ln for ln in out.lines if ln.startswith("{")]) >= len(valid),
                what="valid ones printed",
            )
            final = counters()
            assert proc.poll() is None, "the subscriber died"
    finally:
        proc.terminate()
        proc.wait(10)
    assert final.decode_errors == len(bad)
    assert final.handler_errors == 0 and final.dropped == 0
    printed = [line for line in out.lines if line.startswith("{")]
    assert len(printed) == len(valid)
    stderr = proc.stderr.read()
    assert "Traceback" not in stderr
    assert "dropped a bad payload" in stderr
