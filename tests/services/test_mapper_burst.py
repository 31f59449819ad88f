"""The mapper under a burst of frames: bounded memory, and every frame it did not map counted."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from lrognav import messages as m
from lrognav.lockstep import JoinEvent, SeqJoiner
from lrognav.topics import alive_key, alive_pattern, topic
from lrognav.transport.bus import Bus
from lrognav.transport.service import fetch_stats
from tests.bus.helpers import ROOT, child_env, client_config, wait_for


def _peak_rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    raise RuntimeError("no VmHWM")


def test_joiner_counts_what_it_drops():
    dropped: list[str] = []
    j = SeqJoiner(("a", "b"), window=2, on_drop=dropped.append)

    def msg(seq: int, stamp: int):
        return m.ActionCommand(seq=seq, stamp_ns=stamp, action=m.DiscreteAction.STOP)

    for seq in range(1, 6):  # five frames whose "b" never comes
        assert j.add("a", msg(seq, 100 + seq)) is None
    assert dropped == ["a"] * 3 and j.dropped == {"a": 3}
    j.add("a", msg(9, 200))
    assert j.add("b", msg(9, 200))[0] == JoinEvent.NEW
    j.add("a", msg(8, 150))
    assert j.add("b", msg(8, 150)) is None  # a late copy of an older frame
    assert j.dropped == {"a": 5, "b": 1}


def test_a_burst_of_frames_keeps_the_mapper_bounded_and_every_drop_counted(router, port):
    """640x480 frames with their labels at about 150 Hz for 3 s (1 GB of frames, faster than
    the mapper maps): its peak memory stays bounded, and for each input topic every message
    received was either mapped or counted as dropped."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "services.mapper"],
        env=child_env(port), cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    rgb = np.zeros((480, 640, 3), np.uint8)
    depth = np.full((480, 640), 2.0, np.float32)
    labels = np.zeros((480, 640), np.uint8)
    labels[200:280, 300:340] = 4
    n = 450
    try:
        with Bus(client_config(port)) as bus:
            wait_for(
                lambda: alive_key("robot0", "mapper") in bus.alive(alive_pattern()), what="mapper"
            )
            frames, sem = (
                bus.publisher(topic("sensor/rgbd")),
                bus.publisher(topic("perception/semantic")),
            )
            maps_seen: list[int] = []
            bus.subscribe(topic("map/semantic"), lambda msg, _raw: maps_seen.append(msg.seq))
            assert frames.wait_for_subscribers(5.0) and sem.wait_for_subscribers(5.0)
            t0 = time.monotonic()
            for i in range(n):
                stamp = time.time_ns()
                pose = m.Pose2D(x_m=0.01 * i, y_m=0.0, yaw_rad=0.0)
                sem.put(m.SemanticFrame(seq=i, stamp_ns=stamp, labels=labels, backend="gt"))
                frames.put(m.RgbdFrame(seq=i, stamp_ns=stamp, rgb=rgb, depth_m=depth, hfov_rad=1.38, camera_height_m=0.88, pose=pose))  # fmt: skip
                time.sleep(max(0.0, t0 + (i + 1) / 150 - time.monotonic()))
            burst_s = time.monotonic() - t0

            def settled() -> bool:
                (s,) = fetch_stats(bus, "robot0", "mapper")
                ins = {t.key: t for t in s.topics if t.direction == m.Direction.IN}
                return all(t.messages == n for t in ins.values())

            wait_for(settled, timeout_s=60, what="the mapper to receive every message")
            time.sleep(2.0)  # let the last frame be mapped
            (stats,) = fetch_stats(bus, "robot0", "mapper")
            peak_mb = _peak_rss_mb(proc.pid)
    finally:
        proc.terminate()
        proc.wait(timeout=30)
    ins = {t.key.rsplit("/", 2)[-2] + "/" + t.key.rsplit("/", 1)[-1]: t for t in stats.topics if t.direction == m.Direction.IN}  # fmt: skip
    outs = {t.key.rsplit("/", 1)[-1]: t for t in stats.topics if t.direction == m.Direction.OUT}
    mapped = outs["delta"].messages  # every mapped frame sends its delta
    assert outs["semantic"].messages <= mapped  # and its whole map, while this test subscribes
    assert 0 < mapped < n  # a real burst: it could not map them all
    for name in ("sensor/rgbd", "perception/semantic"):
        t = ins[name]
        # up to a window of frames may still wait in the joiner, neither mapped nor dropped
        assert n - SeqJoiner(("a",)).window <= mapped + t.dropped <= n, (name, mapped, t.dropped)
    print(
        f"burst {burst_s:.1f} s: mapped {mapped}/{n}, peak {peak_mb:.0f} MB",
        {k: t.dropped for k, t in ins.items()},
    )
    assert peak_mb < 700, f"mapper peak resident set {peak_mb:.0f} MB"
