"""Bus benchmark: latency and throughput from a publisher process to a subscriber process.

Payloads: a 160x120 and a 640x480 RGB-D frame (``RgbdFrame``) and a 20x480x480 float32 semantic
map (``SemanticMap``), each sent raw, compressed (RGB JPEG q90 + depth zlib; map zlib) and raw
through Zenoh shared memory, client -> router -> client on loopback as ``lrognav up`` runs them.
Latency is one-way, stamp at the publisher to decoded at the subscriber (both clocks are the same
host's), so it includes encoding and decoding. The baseline is the same encode + decode in one
process. Everything shares this machine's cores (publisher and router in this process, the
subscriber in another), so read the ratios, not the absolute times.

    python benchmarks/bus.py [--paced 60] [--burst 150]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, replace

import numpy as np

from lrognav import codec
from lrognav import messages as m
from lrognav.codec import ArrayCodec
from lrognav.config import BusConfig
from lrognav.topics import topic
from lrognav.transport.bus import Bus
from lrognav.transport.router import host_router


@dataclass(frozen=True)
class Case:
    name: str
    payload: str  # rgbd160 | rgbd640 | map480
    mode: str  # raw | compressed | shm

    @property
    def robot(self) -> str:
        return f"bench-{self.payload}-{self.mode}"

    @property
    def topic(self):
        return topic("map/semantic" if self.payload == "map480" else "sensor/rgbd")

    @property
    def codecs(self) -> dict[str, ArrayCodec]:
        raw = ArrayCodec("raw")
        if self.payload == "map480":
            return {"channels": ArrayCodec("zlib", level=1) if self.mode == "compressed" else raw}
        if self.mode == "compressed":
            return {"rgb": ArrayCodec("jpeg", quality=90), "depth_m": ArrayCodec("zlib", level=1)}
        return {"rgb": raw, "depth_m": raw}


CASES = [
    Case(f"{p} {mode}", p, mode)
    for p in ("rgbd160", "rgbd640", "map480")
    for mode in ("raw", "compressed", "shm")
]


def make_message(payload: str) -> m.Message:
    """Realistic content: smooth images and a sparse map, so compression numbers mean something."""
    rng = np.random.default_rng(0)
    pose = m.Pose2D(x_m=0.0, y_m=0.0, yaw_rad=0.0)
    if payload == "map480":
        channels = np.zeros((20, 480, 480), np.float32)
        yy, xx = np.mgrid[0:480, 0:480]
        explored = (xx - 240) ** 2 + (yy - 240) ** 2 < 150**2
        channels[1] = explored
        channels[0] = explored & (rng.uniform(size=(480, 480)) < 0.08)
        for c in range(4, 20):
            cy, cx = rng.integers(100, 380, 2)
            channels[c, cy : cy + 12, cx : cx + 20] = 1.0
        return m.SemanticMap(
            channels=channels,
            channel_names=tuple(f"c{i}" for i in range(20)),
            resolution_m=0.05,
            origin_x_m=-12.0,
            origin_y_m=-12.0,
            agent_pose=pose,
            agent_row=240,
            agent_col=240,
        )
    h, w = (120, 160) if payload == "rgbd160" else (480, 640)
    yy, xx = np.mgrid[0:h, 0:w]
    rgb = np.stack([xx * 255 // w, yy * 255 // h, (xx + yy) * 127 // (w + h)], -1).astype(np.uint8)
    rgb = np.clip(rgb.astype(int) + rng.integers(-6, 7, rgb.shape), 0, 255).astype(np.uint8)
    depth = (1.0 + 3.0 * yy / h + 0.01 * rng.standard_normal((h, w))).astype(np.float32)
    return m.RgbdFrame(
        rgb=rgb, depth_m=depth, hfov_rad=np.deg2rad(79.0), camera_height_m=0.88, pose=pose
    )


# ---- subscriber process -------------------------------------------------------------------


def run_subscriber(port: int, out_path: str) -> None:
    records: dict[str, list[tuple[int, int, int, bool]]] = {c.robot: [] for c in CASES}
    stop = False

    def on_term(*_):
        nonlocal stop
        stop = True

    signal.signal(signal.SIGTERM, on_term)
    cfg = BusConfig(connect=(f"tcp/127.0.0.1:{port}",))
    with Bus(cfg) as bus:
        for case in CASES:
            key = case.topic.key(case.robot)

            def on_raw(raw, robot=case.robot, msg_type=case.topic.message):
                msg = codec.decode(raw.payload, msg_type, raw.encoding)
                records[robot].append((msg.seq, msg.stamp_ns, time.time_ns(), raw.shm))

            bus.subscribe_raw(key, on_raw)
        print("ready", flush=True)
        while not stop:
            time.sleep(0.05)
    with open(out_path, "w") as f:
        json.dump(records, f)


# ---- publisher / driver -------------------------------------------------------------------


def baseline_ms(msg: m.Message, codecs: dict[str, ArrayCodec], n: int = 20) -> tuple[float, int]:
    times = []
    size = 0
    for _ in range(n):
        t0 = time.perf_counter()
        payload = codec.encode(msg, codecs)
        codec.decode(payload, type(msg))
        times.append(time.perf_counter() - t0)
        size = len(payload)
    return 1e3 * statistics.median(times), size


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--paced", type=int, default=60, help="messages per case at --rate for latency")
    ap.add_argument("--rate", type=float, default=30.0, help="paced rate, Hz")
    ap.add_argument("--burst", type=int, default=150, help="messages per case sent flat out")
    ap.add_argument("--role", default="driver", help=argparse.SUPPRESS)
    ap.add_argument("--port", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--out", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.role == "sub":
        run_subscriber(args.port, args.out)
        return

    port = free_port()
    out_path = tempfile.mktemp(suffix=".json")
    messages = {p: make_message(p) for p in ("rgbd160", "rgbd640", "map480")}
    with host_router((f"tcp/127.0.0.1:{port}",)):
        sub = subprocess.Popen(
            [sys.executable, __file__, "--role", "sub", "--port", str(port), "--out", out_path],
            stdout=subprocess.PIPE,
            text=True,
        )
        assert sub.stdout is not None and sub.stdout.readline().strip() == "ready"
        for case in CASES:
            cfg = BusConfig(
                connect=(f"tcp/127.0.0.1:{port}",),
                robot=case.robot,
                shared_memory=case.mode == "shm",
            )
            with Bus(cfg) as bus:
                topic_ = replace(case.topic, large=case.mode == "shm", droppable=False)
                pub = bus.publisher(topic_, case.codecs)
                pub.codecs = case.codecs  # exactly this case's encodings, not the topic defaults
                if not pub.wait_for_subscribers(5.0):
                    raise SystemExit(f"subscriber did not match {pub.key}")
                msg = messages[case.payload]
                period = 1.0 / args.rate
                t_next = time.monotonic()
                for seq in range(args.paced):
                    pub.put(msg.model_copy(update={"stamp_ns": time.time_ns(), "seq": seq}))
                    t_next += period
                    time.sleep(max(0.0, t_next - time.monotonic()))
                time.sleep(0.3)
                for seq in range(args.paced, args.paced + args.burst):
                    pub.put(msg.model_copy(update={"stamp_ns": time.time_ns(), "seq": seq}))
                time.sleep(1.0)
            print(f"  done: {case.name}", file=sys.stderr)
        sub.send_signal(signal.SIGTERM)
        sub.wait(30)
    with open(out_path) as f:
        records = json.load(f)
    os.unlink(out_path)

    print(
        f"\nbus benchmark: client -> Python router -> client on loopback, {os.cpu_count()} cores shared"
    )
    print(
        f"latency: {args.paced} msgs at {args.rate:g} Hz; throughput: {args.burst} msgs flat out\n"
    )
    header = f"{'payload':<20} {'bytes':>10} {'in-proc ms':>10} {'median ms':>10} {'p99 ms':>8} {'x in-proc':>9} {'msg/s':>8} {'MB/s':>8} {'shm':>4} {'lost':>5}"
    print(header)
    print("-" * len(header))
    medians: dict[str, float] = {}
    for case in CASES:
        msg = messages[case.payload]
        base, size = baseline_ms(msg, case.codecs)
        rec = records[case.robot]
        paced = [(a - s) / 1e6 for seq, s, a, _ in rec if seq < args.paced]
        burst = [r for r in rec if r[0] >= args.paced]
        if burst:
            # From the first burst message's stamp (when it was sent) to the last arrival.
            span_s = (max(a for _, _, a, _ in burst) - min(s for _, s, _, _ in burst)) / 1e9
            rate = len(burst) / max(span_s, 1e-6)
        else:
            rate = 0.0
        med = statistics.median(paced) if paced else float("nan")
        p99 = float(np.percentile(paced, 99)) if paced else float("nan")
        medians[case.name] = med
        lost = args.paced + args.burst - len(rec)
        shm = (
            "yes"
            if rec and all(r[3] for r in rec)
            else ("some" if any(r[3] for r in rec) else "no")
        )
        print(
            f"{case.name:<20} {size:>10} {base:>10.2f} {med:>10.2f} {p99:>8.2f} {med / base:>9.1f} "
            f"{rate:>8.0f} {rate * size / 1e6:>8.1f} {shm:>4} {lost:>5}"
        )
    print("\nratios (median latency):")
    for p in ("rgbd160", "rgbd640", "map480"):
        raw, comp, shm = (medians[f"{p} {x}"] for x in ("raw", "compressed", "shm"))
        print(f"  {p}: shm / raw = {shm / raw:.2f}   compressed / raw = {comp / raw:.2f}")


if __name__ == "__main__":
    main()
