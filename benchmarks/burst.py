"""A 640x480 camera burst through the free-running stack: every sample sent is handled or counted.

The robot profile's services after the camera (perception ``gt``, the mapper free-running, the
goal predictor FBE, the planner in velocity mode) and the recorder, each its own process under
``lrognav up``'s launcher. The camera is this script: a project publisher (the class every
service publishes with, so each sample carries its sequence number) that sends rendered 640x480
frames on ``sensor/rgbd`` and their ground-truth labels on ``sim/semantic``, as the camera
service does, at ``--rate`` Hz (default 88: the issue's burst was 84-91 Hz) for ``--duration``
s. A few frames at 2 Hz follow, so that a sample lost at the end of the burst shows as a gap
in the next one's sequence number, and then the stack drains.

For each hop (each subscription of each service; the recorder's is every key) between a counter
snapshot before the burst and one after it, with nothing in flight at either:

- sent: what the publishers of that key sent (for the recorder: every publisher of the robot);
- received, transport dropped (gaps in the publishers' sequence numbers);
- handled, dropped (shed by the service's queue, or discarded by its handler: a frame whose
  labels were too old), refused (beyond the topic's byte cap), bad (did not decode).

It checks ``received = handled + dropped + refused + bad`` and ``sent = received + transport
dropped`` at every hop, and prints every service's resident set (VmRSS, and its peak VmHWM)
before and after the burst.

Run (about 1 min):
    MUJOCO_GL=egl .venv/bin/python benchmarks/burst.py
    .venv/bin/python benchmarks/burst.py --rate 88 --duration 10 --frames 24
"""

from __future__ import annotations

import argparse
import math
import os
import socket
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from lrognav import messages as m
from lrognav.config import BusConfig
from lrognav.messages import Direction
from lrognav.tools.demo import _wait_alive
from lrognav.tools.launcher import Launcher, child_spec
from lrognav.topics import all_keys, topic
from lrognav.transport.bus import Bus
from lrognav.transport.service import fetch_stats

ROBOT = "robot0"
STACK = ("perception", "mapper", "goal_predictor", "planner", "recorder")
CAMERA = "camera (burst)"
TARGET = "bed"
TAIL_FRAMES = 6  # at 2 Hz after the burst


@dataclass
class Hop:
    """One subscription's counters over the burst (differences of two snapshots)."""

    service: str
    key: str
    sent: int
    received: int
    transport_dropped: int
    handled: int
    dropped: int
    refused: int
    bad: int
    senders: list[str] = field(default_factory=list)

    @property
    def counted(self) -> bool:
        return self.received == self.handled + self.dropped + self.refused + self.bad

    @property
    def delivered_or_counted(self) -> bool:
        return self.sent == self.received + self.transport_dropped


@dataclass
class BurstResult:
    rate_hz: float  # achieved
    duration_s: float
    frames: int
    hops: list[Hop]
    # service: its memory before the burst, at its end, and once the stack drained
    memory_mb: dict[str, tuple[dict[str, float], dict[str, float], dict[str, float]]]
    recording_bytes: int

    @property
    def holds(self) -> bool:
        return all(h.counted and h.delivered_or_counted for h in self.hops)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def memory_mb(pid: int) -> dict[str, float]:
    """VmRSS and VmHWM (the peak resident set) of a process, MB."""
    out = {}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        name, _, value = line.partition(":")
        if name in ("VmRSS", "VmHWM"):
            out[name] = int(value.split()[0]) / 1024
    return out


def rendered_frames(n: int, width: int, height: int, house_seed: int = 0) -> list:
    """``n`` frames of the first episode of a procedural house, turning on the spot."""
    from lrognav.evaluation import job_episodes, procedural_jobs
    from lrognav.world.simulator import Simulator, SimulatorConfig

    house, episodes = job_episodes(procedural_jobs(1, house_seed, 1)[0])
    frames = []
    with Simulator(SimulatorConfig(width=width, height=height, max_steps=n + 1)) as sim:
        obs = sim.reset(house, episodes[0])
        for _ in range(n):
            frames.append(sim.frame(obs))
            obs = sim.step(m.DiscreteAction.TURN_LEFT)
    return frames


class _Camera:
    """Publishes frames as the camera service does: labels on sim/semantic, then the frame."""

    def __init__(self, bus: Bus, frames: list) -> None:
        self.frames = frames
        self.rgbd = bus.publisher(topic("sensor/rgbd"))
        self.labels = bus.publisher(topic("sim/semantic"))
        self.goal = bus.publisher(topic("task/goal"))
        self.seq = 0
        self.episode_stamp_ns = time.time_ns()

    @property
    def publishers(self):
        return (self.rgbd, self.labels, self.goal)

    def task(self) -> None:
        self.goal.put(m.TaskGoal(stamp_ns=self.episode_stamp_ns, target=TARGET, episode_id="burst"))

    def put(self) -> None:
        f = self.frames[self.seq % len(self.frames)]
        stamp_ns = self.episode_stamp_ns if self.seq == 0 else time.time_ns()
        self.labels.put(
            m.SemanticFrame(stamp_ns=stamp_ns, seq=self.seq, labels=f.truth_labels, backend="sim")
        )
        self.rgbd.put(
            m.RgbdFrame(
                stamp_ns=stamp_ns,
                seq=self.seq,
                rgb=f.rgb,
                depth_m=f.depth_m,
                hfov_rad=f.hfov_rad,
                camera_height_m=f.camera_height_m,
                pose=f.pose,
                intrinsics=f.intrinsics,
            )
        )
        self.seq += 1

    def paced(self, rate_hz: float, duration_s: float) -> tuple[int, float]:
        """Frames at ``rate_hz`` for ``duration_s`` (as fast as it can where that is slower);
        returns (frames sent, seconds taken)."""
        period = 1.0 / rate_hz
        n = max(1, round(rate_hz * duration_s))
        t0 = time.monotonic()
        for i in range(n):
            wait = t0 + i * period - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            self.put()
        return n, time.monotonic() - t0


@dataclass
class Snapshot:
    stats: dict[str, m.ServiceStats]
    camera: dict[str, int]  # this process's publishers: samples sent per key


def _snapshot(bus: Bus, camera: _Camera) -> Snapshot:
    sent = {p.key: p.messages for p in camera.publishers}
    return Snapshot({s.service: s for s in fetch_stats(bus, ROBOT, timeout_s=5.0)}, sent)


def _in_counters(snap: Snapshot):
    for s in snap.stats.values():
        for t in s.topics:
            if t.direction == Direction.IN:
                yield s.service, t


def _drained(snap: Snapshot) -> bool:
    """Every received sample handled or counted (nothing still queued anywhere)."""
    return all(
        t.messages <= t.handled + t.dropped + t.refused + t.decode_errors
        for _, t in _in_counters(snap)
    )


def _settle(bus: Bus, camera: _Camera, timeout_s: float = 120.0) -> Snapshot:
    """A snapshot once every queue has drained and no counter moved for a second."""
    deadline = time.monotonic() + timeout_s
    last = None
    while time.monotonic() < deadline:
        snap = _snapshot(bus, camera)
        if set(STACK) <= set(snap.stats) and _drained(snap):
            flat = {(n, t.key, t.direction): t for n, s in snap.stats.items() for t in s.topics}
            if flat == last:
                return snap
            last = flat
        time.sleep(1.0)
    raise RuntimeError("the stack's queues did not drain, or its counters never settled")


def _sent(snap: Snapshot, key: str | None) -> tuple[int, set[str]]:
    """Samples sent on ``key`` (None: on every key) by every publisher, and who sent them."""
    total, names = 0, set()
    for s in snap.stats.values():
        for t in s.topics:
            if t.direction == Direction.OUT and (key is None or t.key == key):
                total += t.messages
                names.add(s.service)
    for k, n in snap.camera.items():
        if key is None or k == key:
            total += n
            names.add(CAMERA)
    return total, names


def _hops(before: Snapshot, after: Snapshot) -> list[Hop]:
    hops = []
    for service, t in _in_counters(after):
        b = next(
            (
                x
                for x in before.stats[service].topics
                if (x.key, x.direction) == (t.key, t.direction)
            ),
            m.TopicCounters(key=t.key, direction=t.direction),
        )
        key = None if t.key == all_keys(ROBOT) else t.key  # the recorder's: every key
        sent_after, names = _sent(after, key)
        sent_before, _ = _sent(before, key)
        hops.append(
            Hop(
                service=service,
                key=t.key,
                sent=sent_after - sent_before,
                received=t.messages - b.messages,
                transport_dropped=t.transport_dropped - b.transport_dropped,
                handled=t.handled - b.handled,
                dropped=t.dropped - b.dropped,
                refused=t.refused - b.refused,
                bad=t.decode_errors - b.decode_errors,
                senders=sorted(names - {service}),
            )
        )
    return hops


def run_burst(
    *,
    rate_hz: float = 88.0,
    duration_s: float = 10.0,
    width: int = 640,
    height: int = 480,
    n_frames: int = 24,
    verbose: bool = False,
) -> BurstResult:
    frames = rendered_frames(n_frames, width, height)
    tmp = Path(tempfile.mkdtemp(prefix="lrognav-burst-"))
    recording = tmp / "burst.mcap"
    env = {
        "LROGNAV_PERCEPTION_BACKEND": "gt",
        "LROGNAV_MAPPER_LOCKSTEP": "false",
        "LROGNAV_GOAL_PREDICTOR_LOCKSTEP": "false",
        "LROGNAV_GOAL_PREDICTOR_METHOD": "fbe",
        "LROGNAV_GOAL_PREDICTOR_PUBLISH_POTENTIALS": "false",
        "LROGNAV_PLANNER_COMMAND_MODE": "velocity",
        "LROGNAV_RECORDER_PATH": str(recording),
        "LROGNAV_LOG_LEVEL": "INFO" if verbose else "WARNING",
    }
    specs = []
    for name in STACK:
        spec = child_spec(name)
        spec.env.update(env)
        specs.append(spec)
    listen = f"tcp/127.0.0.1:{_free_port()}"
    out = sys.stderr if verbose else open(os.devnull, "w")  # noqa: SIM115 (closed below)
    launcher = Launcher(specs, listen=(listen,), robot=ROBOT, out=out)
    thread = threading.Thread(target=launcher.run, name="launcher", daemon=True)
    thread.start()
    try:
        with Bus(BusConfig(connect=(listen,), robot=ROBOT, connect_timeout_s=30)) as bus:
            _wait_alive(bus, ROBOT, STACK, 180)
            camera = _Camera(bus, frames)
            for p in camera.publishers:
                if not p.wait_for_subscribers(30):
                    raise RuntimeError(f"nobody subscribed {p.key}")
            # A slow start until every hop has seen every source (a source's first sample
            # starts its count) and the map is up: frame 0 opens the episode.
            camera.task()
            for _ in range(10):
                camera.put()
                time.sleep(0.5)
            camera.task()
            before = _settle(bus, camera)
            pids = {n: s.pid for n, s in before.stats.items()}
            mem_before = {n: memory_mb(pid) for n, pid in pids.items()}
            sent, took_s = camera.paced(rate_hz, duration_s)
            mem_burst = {n: memory_mb(pid) for n, pid in pids.items()}
            for _ in range(TAIL_FRAMES):  # a loss at the end of the burst shows as a gap here
                time.sleep(0.5)
                camera.put()
            after = _settle(bus, camera)
            mem_after = {n: memory_mb(pid) for n, pid in pids.items()}
            hops = _hops(before, after)
    finally:
        launcher.stop()
        thread.join(60)
        if out is not sys.stderr:
            out.close()
    memory = {n: (mem_before[n], mem_burst[n], mem_after[n]) for n in mem_before}
    return BurstResult(
        rate_hz=sent / took_s,
        duration_s=took_s,
        frames=sent,
        hops=sorted(hops, key=lambda h: (STACK.index(h.service), h.key)),
        memory_mb=memory,
        recording_bytes=recording.stat().st_size if recording.exists() else 0,
    )


def print_result(r: BurstResult, out=sys.stdout) -> None:
    prefix = f"lrognav/{ROBOT}/"
    print(
        f"burst: {r.frames} frames of 640x480 in {r.duration_s:.2f} s ({r.rate_hz:.1f} Hz), "
        f"then {TAIL_FRAMES} at 2 Hz; recording {r.recording_bytes / 1e6:.0f} MB",
        file=out,
    )
    head = (
        "hop",
        "key",
        "sent",
        "received",
        "transport dropped",
        "handled",
        "dropped",
        "refused",
        "bad",
        "received = handled + drops",
        "sent = received + transport dropped",
    )
    body = [
        (
            f"{', '.join(h.senders) or '-'} -> {h.service}",
            h.key.removeprefix(prefix) or "**",
            str(h.sent),
            str(h.received),
            str(h.transport_dropped),
            str(h.handled),
            str(h.dropped),
            str(h.refused),
            str(h.bad),
            "yes" if h.counted else "NO",
            "yes" if h.delivered_or_counted else "NO",
        )
        for h in r.hops
    ]
    _table(head, body, out)
    print(file=out)
    head = (
        "service",
        "VmRSS before",
        "at the burst's end",
        "drained",
        "VmHWM (peak) before",
        "after",
        "peak growth",
    )
    body = [
        (
            n,
            f"{b['VmRSS']:.0f} MB",
            f"{e['VmRSS']:.0f} MB",
            f"{a['VmRSS']:.0f} MB",
            f"{b['VmHWM']:.0f} MB",
            f"{a['VmHWM']:.0f} MB",
            f"{a['VmHWM'] - b['VmHWM']:+.0f} MB",
        )
        for n, (b, e, a) in r.memory_mb.items()
    ]
    _table(head, body, out)
    print(f"identity at every hop: {'holds' if r.holds else 'BROKEN'}", file=out)
    out.flush()


def _table(head, body, out) -> None:
    widths = [max(len(h), *(len(b[i]) for b in body)) for i, h in enumerate(head)]
    print("| " + " | ".join(h.ljust(w) for h, w in zip(head, widths, strict=True)) + " |", file=out)
    print("|" + "|".join("-" * (w + 2) for w in widths) + "|", file=out)
    for b in body:
        print(
            "| " + " | ".join(c.ljust(w) for c, w in zip(b, widths, strict=True)) + " |", file=out
        )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--rate", type=float, default=88.0, help="frames per second in the burst")
    ap.add_argument("--duration", type=float, default=10.0, help="burst length, s")
    ap.add_argument("--frames", type=int, default=24, help="distinct rendered frames, cycled")
    ap.add_argument("--verbose", action="store_true", help="the services' logs on stderr")
    args = ap.parse_args(argv)
    if not (args.rate > 0 and math.isfinite(args.rate) and args.duration > 0 and args.frames > 0):
        ap.error("--rate, --duration and --frames must be positive")
    os.environ.setdefault("MUJOCO_GL", "egl")
    result = run_burst(
        rate_hz=args.rate, duration_s=args.duration, n_frames=args.frames, verbose=args.verbose
    )
    print_result(result)
    return 0 if result.holds else 1


if __name__ == "__main__":
    sys.exit(main())
