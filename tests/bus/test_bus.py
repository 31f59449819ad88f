"""The bus on real Zenoh over loopback: typed pub/sub across processes, presence, queues, SHM."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from lrognav import codec
from lrognav import messages as m
from lrognav.config import BusConfig
from lrognav.topics import alive_key, alive_pattern, topic
from lrognav.transport.bus import Bus, BusError
from lrognav.transport.service import Service, fetch_stats

from .helpers import ROOT, LineReader, child_env, client_config, endpoint, lrognav, wait_for


def test_typed_messages_cross_processes(router, port):
    echo = lrognav("echo", "cmd/vel", "--json", "--count", "3", port=port)
    out = LineReader(echo.stdout)
    with Bus(client_config(port)) as bus:
        wait_for(
            lambda: any("/alive/echo-" in k for k in bus.alive(alive_pattern())), what="echo alive"
        )
        pub = bus.publisher(topic("cmd/vel"))
        assert pub.wait_for_subscribers(5.0)
        for i in range(3):
            pub.put(m.VelocityCommand(seq=i, linear_mps=0.1 * i, angular_radps=-0.2))
        assert echo.wait(timeout=10) == 0
    rows = [json.loads(line) for line in out.lines if line.startswith("{")]
    assert [r["seq"] for r in rows] == [0, 1, 2]
    assert rows[2]["linear_mps"] == pytest.approx(0.2)


def test_liveliness_token_appears_and_leaves(router, port):
    events: list[tuple[str, bool]] = []
    with Bus(client_config(port)) as watcher:
        watcher.watch_liveliness(alive_pattern(), lambda k, alive: events.append((k, alive)))
        with Service("probe", client_config(port)):
            wait_for(lambda: (alive_key("robot0", "probe"), True) in events, what="token PUT")
        wait_for(lambda: (alive_key("robot0", "probe"), False) in events, what="token DELETE")


def test_service_dispatch_counts_handler_errors_and_keeps_going(router, port):
    seen = []

    def handler(msg: m.VelocityCommand) -> None:
        if msg.seq == 1:
            raise RuntimeError("boom")
        seen.append(msg.seq)

    with Service("worker", client_config(port)) as svc, Bus(client_config(port)) as bus:
        svc.subscribe(topic("cmd/vel"), handler)
        spin = threading.Thread(target=svc.spin)
        spin.start()
        pub = bus.publisher(topic("cmd/vel"))
        assert pub.wait_for_subscribers(5.0)
        for i in range(4):
            pub.put(m.VelocityCommand(seq=i, linear_mps=0.0, angular_radps=0.0))
        wait_for(lambda: len(seen) == 3, what="three handled")
        (stats,) = fetch_stats(bus, "robot0", "worker")
        svc.stop()
        spin.join(5)
    counters = next(t for t in stats.topics if t.direction == m.Direction.IN)
    assert seen == [0, 2, 3]
    assert (counters.messages, counters.handler_errors, counters.decode_errors) == (4, 1, 0)


def test_keep_latest_subscription_drops_and_counts(router, port):
    handled = []

    def slow(msg: m.VelocityCommand) -> None:
        time.sleep(0.05)
        handled.append(msg.seq)

    with Service("slow", client_config(port)) as svc, Bus(client_config(port)) as bus:
        svc.subscribe(topic("cmd/vel"), slow, latest=True)
        spin = threading.Thread(target=svc.spin)
        spin.start()
        pub = bus.publisher(topic("cmd/vel"))
        assert pub.wait_for_subscribers(5.0)
        for i in range(40):
            pub.put(m.VelocityCommand(seq=i, linear_mps=0.0, angular_radps=0.0))
        wait_for(lambda: handled and handled[-1] == 39, what="the newest message handled")
        svc.stop()
        spin.join(5)
        counters = svc.stats().topics[0]
    assert counters.messages == 40
    assert len(handled) < 40
    assert counters.dropped == 40 - len(handled)


def test_large_frames_travel_through_shared_memory(router, port):
    got = []
    rgb = np.random.default_rng(0).integers(0, 256, (480, 640, 3), dtype=np.uint8)
    frame = m.RgbdFrame(
        rgb=rgb,
        depth_m=np.ones((480, 640), np.float32),
        hfov_rad=1.38,
        camera_height_m=0.88,
        pose=m.Pose2D(x_m=0, y_m=0, yaw_rad=0),
    )
    with Bus(client_config(port)) as rx, Bus(client_config(port)) as tx:
        rx.subscribe(topic("sensor/rgbd"), lambda msg, raw: got.append((msg, raw.shm)))
        pub = tx.publisher(topic("sensor/rgbd"))
        assert pub.wait_for_subscribers(5.0)
        pub.put(frame)
        wait_for(lambda: got, what="the frame")
    msg, via_shm = got[0]
    assert via_shm
    assert np.array_equal(msg.rgb, rgb)


def test_unreachable_router_is_a_clear_error(port):
    cfg = BusConfig(connect=(endpoint(port),), connect_timeout_s=0.3)
    t0 = time.monotonic()
    with pytest.raises(BusError, match="Is the router up"):
        Bus(cfg)
    assert time.monotonic() - t0 < 5


def test_plain_zenoh_client_sees_our_keys(router, port):
    """Nothing but zenoh: the keys and payloads are usable without our code."""
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/endpoints", json.dumps([endpoint(port)]))
    got = []
    with zenoh.open(conf) as plain, Bus(client_config(port)) as bus:
        plain.declare_subscriber(
            "lrognav/**", lambda s: got.append((str(s.key_expr), str(s.encoding)))
        )
        pub = bus.publisher(topic("task/goal"))
        assert pub.wait_for_subscribers(5.0)
        pub.put(m.TaskGoal(target="bed"))
        wait_for(lambda: got, what="a sample")
    assert got[0] == ("lrognav/robot0/task/goal", codec.encoding_of(m.TaskGoal))


def test_service_process_stops_cleanly_on_sigterm(router, port, tmp_path):
    import subprocess

    proc = subprocess.Popen(
        [sys.executable, "-m", "services.recorder", "--path", str(tmp_path / "r.mcap")],
        env=child_env(port),
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    out = LineReader(proc.stdout)
    with Bus(client_config(port)) as bus:
        wait_for(
            lambda: alive_key("robot0", "recorder") in bus.alive(alive_pattern()),
            what="recorder up",
        )
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10) == 0
        wait_for(
            lambda: alive_key("robot0", "recorder") not in bus.alive(alive_pattern()),
            what="token gone",
        )
    out.wait_for("config:")  # the config is printed at start
    out.wait_for("recorder stopped")


def test_a_zenoh_json5_file_configures_the_session(router, port, tmp_path):
    conf = tmp_path / "client.json5"
    conf.write_text(
        "// a laptop-style client config\n"
        f'{{ mode: "client", connect: {{ endpoints: ["{endpoint(port)}"] }}, '
        "scouting: { multicast: { enabled: false } } }\n"
    )
    cfg = BusConfig.from_env(
        {"LROGNAV_ZENOH_CONFIG": str(conf), "LROGNAV_ZENOH_CONNECT": endpoint(port)}
    )
    assert cfg.zenoh_config_file == conf
    got = []
    with Bus(cfg) as a, Bus(client_config(port)) as b:
        b.subscribe(topic("task/goal"), lambda msg, _: got.append(msg))
        pub = a.publisher(topic("task/goal"))
        assert pub.wait_for_subscribers(5.0)
        pub.put(m.TaskGoal(target="tv"))
        wait_for(lambda: got, what="a message through the file-configured session")
    bad = tmp_path / "bad.json5"
    bad.write_text("{ mode: ")
    with pytest.raises(BusError, match="cannot read zenoh config"):
        Bus(BusConfig(zenoh_config_file=bad, connect=(endpoint(port),)))


_FLOOD_PUBLISHER = """
import sys, numpy as np
from lrognav import messages as m
from lrognav.topics import topic
from lrognav.transport.bus import Bus
from tests.bus.helpers import client_config
n = int(sys.argv[2])
rgb = np.random.default_rng(1).integers(0, 256, (480, 640, 3), dtype=np.uint8)
depth = np.ones((480, 640), np.float32)
with Bus(client_config(int(sys.argv[1]))) as bus:
    pub = bus.publisher(topic("sensor/rgbd"))
    assert pub.wait_for_subscribers(10.0)
    for i in range(n):
        pub.put(m.RgbdFrame(seq=i, rgb=rgb, depth_m=depth, hfov_rad=1.38, camera_height_m=0.88,
                            pose=m.Pose2D(x_m=0, y_m=0, yaw_rad=0)))
print("published", n, flush=True)
"""


def _anon_rss_mb() -> float:
    # Anonymous memory only: the publisher's shared-memory pool mapped here is not ours.
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("RssAnon:"):
            return int(line.split()[1]) / 1024
    raise RuntimeError("no RssAnon in /proc/self/status")


def _flood(port: int, n: int, **subscribe) -> tuple[float, list[int], m.TopicCounters, str]:
    """``n`` 640x480 frames from another process, as fast as it can put them, into a consumer
    needing 0.2 s per frame; the consumer's memory growth, the frames it handled, its counters
    and what ``lrognav stats`` printed."""
    handled: list[int] = []

    def slow(msg: m.RgbdFrame) -> None:
        time.sleep(0.2)
        handled.append(msg.seq)

    with Service("slowmodel", client_config(port)) as svc:
        svc.subscribe(topic("sensor/rgbd"), slow, **subscribe)
        spin = threading.Thread(target=svc.spin)
        spin.start()
        before = _anon_rss_mb()
        publisher = subprocess.run(
            [sys.executable, "-c", _FLOOD_PUBLISHER, str(port), str(n)],
            cwd=ROOT, env=child_env(port), capture_output=True, text=True, timeout=120,
        )  # fmt: skip
        assert publisher.returncode == 0, publisher.stderr
        wait_for(lambda: svc.stats().topics[0].messages == n, timeout_s=30, what="all frames")
        growth_mb = _anon_rss_mb() - before
        shown = lrognav("stats", "slowmodel", port=port)
        out, err = shown.communicate(timeout=30)
        assert shown.returncode == 0, err
        svc.stop()
        spin.join(30)
        return growth_mb, handled, svc.stats().topics[0], out


def test_a_flooded_slow_subscriber_of_a_large_topic_stays_bounded_and_counts_drops(router, port):
    n = 200  # 430 MB of frames
    growth_mb, handled, counters, out = _flood(port, n)
    assert counters.messages == n
    assert len(handled) < n / 5  # it could not keep up, and did not try to
    assert counters.dropped == n - len(handled) > 0
    assert f"dropped {counters.dropped}," in out
    assert growth_mb < 50, f"the consumer grew {growth_mb:.0f} MB"
    # The same flood into a deep queue: the backlog is what the bound prevents.
    growth_deep_mb, handled_deep, deep, _ = _flood(port, 60, queue_length=1024)
    print(
        f"latest-wins: {n} frames, {len(handled)} handled, {counters.dropped} dropped, "
        f"+{growth_mb:.0f} MB; deep queue: 60 frames, +{growth_deep_mb:.0f} MB"
    )
    assert deep.dropped == 0 and growth_deep_mb > 60
