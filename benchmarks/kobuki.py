"""Kobuki benchmarks: parser throughput and the stop latency after a lost command stream.

1. Parser: a realistic 50 Hz feedback stream (core, dock IR, inertia, cliff ADC, current,
   GP input, 2-3 raw gyro samples: 77-83 byte packets) with garbage before 2 % of the packets
   and a flipped bit in 1 %, fed in 64-byte and 4096-byte chunks. Prints MB/s and packets/s, and
   the bridge core's cost per feedback packet.
2. Stop latency: KobukiDriver against the virtual Kobuki over a real pty; stream commands at
   20 Hz, stop streaming, and time from the last command until the virtual base receives its
   stop. The bound is cmd_timeout_ms + one feedback period.

Run: .venv/bin/python benchmarks/kobuki.py [--packets N] [--trials N]
"""

from __future__ import annotations

import argparse
import random
import statistics
import tempfile
import time
from pathlib import Path

from lrognav.kobuki import (
    KobukiBridge,
    KobukiDriver,
    KobukiDriverConfig,
    SerialLinkConfig,
    VirtualKobuki,
    VirtualKobukiConfig,
)
from lrognav.kobuki.protocol import (
    CliffAdc,
    CoreSensors,
    Current,
    DockInfrared,
    FeedbackFrame,
    GeneralPurposeInput,
    Inertia,
    PacketDirection,
    PacketParser,
    RawGyro,
    encode_packet,
)


def feedback_stream(n_packets: int, seed: int = 1) -> tuple[bytes, int]:
    rng = random.Random(seed)
    out = bytearray()
    left = right = 0
    for i in range(n_packets):
        left = (left + rng.randint(20, 30)) & 0xFFFF
        right = (right + rng.randint(20, 30)) & 0xFFFF
        n_gyro = 2 if i % 3 else 3
        packet = bytearray(
            encode_packet(
                [
                    CoreSensors(
                        timestamp_ms=(20 * i) & 0xFFFF,
                        left_encoder=left,
                        right_encoder=right,
                        battery_dv=160,
                    ),
                    DockInfrared(0, 0, 0),
                    Inertia(rng.randint(-18000, 17999), rng.randint(-300, 300)),
                    CliffAdc(2200, 2210, 2190),
                    Current(10, 11),
                    GeneralPurposeInput(0, (0, 0, 0, 0)),
                    RawGyro(
                        i & 0xFF, tuple((1, -2, rng.randint(-500, 500)) for _ in range(n_gyro))
                    ),
                ]
            )
        )
        if rng.random() < 0.02:
            out += rng.randbytes(rng.randint(1, 24))
        if rng.random() < 0.01:
            packet[rng.randrange(len(packet))] ^= 1 << rng.randrange(8)
        out += packet
    return bytes(out), n_packets


def bench_parser(n_packets: int) -> None:
    stream, _ = feedback_stream(n_packets)
    print(f"parser: {len(stream) / 1e6:.2f} MB stream of {n_packets} feedback packets")
    for chunk in (64, 4096):
        best = float("inf")
        for _ in range(3):
            parser = PacketParser(PacketDirection.FEEDBACK)
            t0 = time.perf_counter()
            count = 0
            for i in range(0, len(stream), chunk):
                count += len(parser.feed(stream[i : i + chunk]))
            best = min(best, time.perf_counter() - t0)
        stats = parser.stats
        print(
            f"  chunk {chunk:5d} B: {len(stream) / best / 1e6:6.2f} MB/s, {count / best:9.0f} "
            f"packets/s ({count} valid, {stats.bad_checksums} bad checksums, {stats.resyncs} "
            f"resyncs, {stats.bytes_discarded} bytes discarded)"
        )
    rate_50hz = 83 * 50
    print(f"  a real Kobuki streams about {rate_50hz / 1000:.1f} kB/s (83 B x 50 Hz)")

    packets = PacketParser(PacketDirection.FEEDBACK).feed(stream)
    frames = [FeedbackFrame.from_packet(p) for p in packets]
    bridge = KobukiBridge()
    bridge.set_velocity(0.2, 0.1, 0.0)
    t0 = time.perf_counter()
    for i, frame in enumerate(frames):
        now = i * 0.02
        if i % 5 == 0:
            bridge.set_velocity(0.2, 0.1, now)
        bridge.on_feedback(frame, now)
        bridge.take_output()
    dt = time.perf_counter() - t0
    print(f"bridge core: {1e6 * dt / len(frames):.1f} us per feedback packet (budget 20000 us)")


def bench_stop_latency(trials: int) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = str(Path(tmp) / "ttyKOBUKI")
        with VirtualKobuki(VirtualKobukiConfig(symlink_path=path)) as vk:
            config = KobukiDriverConfig(link=SerialLinkConfig(device_path=path))
            with KobukiDriver(config) as driver:
                deadline = time.monotonic() + 3.0
                while driver.base_state is None and time.monotonic() < deadline:
                    time.sleep(0.01)
                timeout_ms = config.bridge.cmd_timeout_ms
                latencies = []
                for _ in range(trials):
                    end = time.monotonic() + 0.3
                    while True:
                        last = time.monotonic()
                        driver.set_velocity(0.2, 0.0)
                        if last >= end:
                            break
                        time.sleep(0.05)
                    if not vk.wait_for(lambda v: v.base_control.speed_mmps == 200, 1.0):
                        raise RuntimeError("the virtual Kobuki never received the command")
                    if not vk.wait_for(lambda v: not v.moving, 2.0):
                        raise RuntimeError("the virtual Kobuki never stopped")
                    latencies.append(1000.0 * (vk.last_stop_s - last))
                    time.sleep(0.05)
    print(
        f"stop latency over the pty, {trials} trials (cmd_timeout_ms={timeout_ms:.0f}, bound "
        f"{timeout_ms + 20:.0f} ms): min {min(latencies):.1f}, median "
        f"{statistics.median(latencies):.1f}, max {max(latencies):.1f} ms; "
        f"overshoot past the timeout max {max(latencies) - timeout_ms:.1f} ms"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--packets", type=int, default=20_000)
    parser.add_argument("--trials", type=int, default=10)
    args = parser.parse_args()
    bench_parser(args.packets)
    bench_stop_latency(args.trials)


if __name__ == "__main__":
    main()
