"""Hop benchmark: the transport floor under the distributed step.

A ring of relay processes, each a :class:`lrognav.transport.service.Service` that hands every raw
sample on ``bench/hop/<i>`` to its spin thread and puts a payload of its stage's size on
``bench/hop/<i + 1>``; this process puts on hop 0 and waits for the last, one message in flight
(lock-step, as the stack steps). Client -> router -> client on loopback, the router hosted here,
as ``lrognav up`` runs the stack. No decoding, no work: what is left of a pipeline step when every
stage is free. Compare it with ``benchmarks/pipeline.py``, whose distributed step has five such
hops (sim -> perception -> mapper -> goal_predictor -> planner -> sim).

The default sizes are the chain's messages at 160x120: labels 19 kB (twice: the sim's and
perception's), a map delta 12 kB, a goal 157 B, an action 100 B. Raw zenoh relays (a callback
that puts, no Service) with ``--raw``.

Measured here (2 cores, 08:28 UTC, the background jobs paused): 5 hops, Service relays, loop
median 1.10 ms (0.22 ms a hop); raw relays 1.01 ms. The same minutes' pipeline benchmark:
distributed step median 10.6 ms against 6.3 ms in process, so of its 4.3 ms the hops take
about 1.1 ms; the rest is each stage's decoding, its distributed-only work (delta encoding and
applying) and the stages' contention for the two cores.

    python benchmarks/hops.py [--sizes 19325,19325,12000,157,100] [--loops 400] [--raw]
"""

from __future__ import annotations

import argparse
import os
import socket
import statistics
import subprocess
import sys
import threading
import time


def _endpoint() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def _client(endpoint: str):
    from lrognav.config import BusConfig

    return BusConfig(mode="client", connect=(endpoint,), compression=False)


def relay(endpoint: str, index: int, size: int, raw: bool) -> None:
    """Forward every sample on hop ``index`` as ``size`` bytes on hop ``index + 1``."""
    payload = os.urandom(size)
    if raw:
        from lrognav.transport.bus import Bus

        with Bus(_client(endpoint)) as bus:
            pub = bus.raw_publisher(f"bench/hop/{index + 1}", "application/octet-stream")
            bus.subscribe_raw(f"bench/hop/{index}", lambda _s: pub.put_bytes(payload))
            threading.Event().wait()
    from lrognav.transport.service import Service

    with Service(f"relay{index}", _client(endpoint)) as svc:
        pub = svc.raw_publisher(f"bench/hop/{index + 1}", "application/octet-stream")
        svc.subscribe_raw(f"bench/hop/{index}", lambda _s: pub.put_bytes(payload))
        svc.spin()


def drive(sizes: list[int], loops: int, raw: bool) -> dict:
    from lrognav.transport.bus import Bus
    from lrognav.transport.router import host_router

    endpoint = _endpoint()
    n = len(sizes)
    with host_router(listen=(endpoint,)):
        procs = [
            subprocess.Popen(
                [sys.executable, __file__, "--relay", str(i), str(sizes[i]), endpoint]
                + (["--raw"] if raw else [])
            )
            for i in range(1, n)
        ]
        try:
            with Bus(_client(endpoint)) as bus:
                got = threading.Event()
                bus.subscribe_raw(f"bench/hop/{n}", lambda _s: got.set())
                pub = bus.raw_publisher("bench/hop/1", "application/octet-stream")
                payload = os.urandom(sizes[0])
                times, lost = [], 0
                deadline = time.monotonic() + 60
                while not times and time.monotonic() < deadline:  # until the ring is up
                    got.clear()
                    pub.put_bytes(payload)
                    if got.wait(0.5):
                        times.append(0.0)
                if not times:
                    raise RuntimeError("the relay ring did not come up within 60 s")
                times = []
                for k in range(loops + 20):
                    got.clear()
                    t0 = time.perf_counter()
                    pub.put_bytes(payload)
                    if not got.wait(2.0):
                        lost += 1
                        continue
                    if k >= 20:  # warm-up
                        times.append(time.perf_counter() - t0)
        finally:
            for p in procs:
                p.kill()
                p.wait()
    return {
        "hops": n,
        "mean_ms": 1e3 * statistics.mean(times),
        "median_ms": 1e3 * statistics.median(times),
        "p90_ms": 1e3 * sorted(times)[int(0.9 * len(times))],
        "lost": lost,
    }


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--sizes", default="19325,19325,12000,157,100", help="bytes put on each hop")
    ap.add_argument("--loops", type=int, default=400)
    ap.add_argument("--raw", action="store_true", help="zenoh callbacks, no Service")
    ap.add_argument(
        "--relay", nargs=3, metavar=("INDEX", "SIZE", "ENDPOINT"), help=argparse.SUPPRESS
    )
    args = ap.parse_args()
    if args.relay:
        relay(args.relay[2], int(args.relay[0]), int(args.relay[1]), args.raw)
        return
    sizes = [int(s) for s in args.sizes.split(",")]
    if len(sizes) < 2 or min(sizes) < 1:
        ap.error("--sizes wants at least two positive sizes")
    r = drive(sizes, args.loops, args.raw)
    kind = "raw zenoh relays" if args.raw else "Service relays"
    print(
        f"{r['hops']} hops ({kind}, {args.loops} loops, load {os.getloadavg()[0]:.1f}): loop mean "
        f"{r['mean_ms']:.2f} ms, median {r['median_ms']:.2f} ms, p90 {r['p90_ms']:.2f} ms; "
        f"{r['median_ms'] / r['hops']:.2f} ms a hop (median); lost {r['lost']}"
    )


if __name__ == "__main__":
    main()
