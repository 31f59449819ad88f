"""Transport drops are counted: a burst on a droppable topic into subscribers that stall (the
processes stopped for a moment, so the router's queue to them overflows and Zenoh drops), and
every sample published is handled or counted at some hop: received = handled + dropped +
refused + bad at the service, and published = received + transport dropped, in ``lrognav
stats`` and in ``lrognav monitor``."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time

import numpy as np

from lrognav import codec
from lrognav import messages as m
from lrognav.topics import alive_key, alive_pattern, topic
from lrognav.transport.bus import Bus
from lrognav.transport.service import fetch_stats

from .helpers import ROOT, LineReader, child_env, client_config, lrognav, wait_for

_SUBSCRIBER = """
import sys
from lrognav.topics import topic
from lrognav.transport.service import Service, configure_logging
from tests.bus.helpers import client_config
configure_logging()
with Service("burst", client_config(int(sys.argv[1]))) as svc:
    svc.install_signal_handlers()
    svc.subscribe(topic("sensor/rgbd"), lambda msg: None)  # large: keeps the newest only
    svc.spin()
"""

STALL_S = 1.5


def _frame_payload() -> bytes:
    frame = m.RgbdFrame(
        rgb=np.zeros((24, 32, 3), np.uint8),
        depth_m=np.ones((24, 32), np.float32),
        hfov_rad=1.38,
        camera_height_m=0.88,
        pose=m.Pose2D(x_m=0, y_m=0, yaw_rad=0),
    )
    return codec.encode(frame)


def _monitor_row(text_lines: list[str], key: str) -> tuple[int, int] | None:
    """(msgs, transport dropped) of ``key`` in the last table the monitor printed."""
    for line in reversed(text_lines):
        if line.startswith(key + " "):
            cells = re.split(r"\s{2,}", line.strip())
            return int(cells[-4]), int(cells[-3])
    return None


def test_a_burst_into_stalled_subscribers_is_handled_or_counted_at_every_hop(router, port):
    key = topic("sensor/rgbd").key()
    sub = subprocess.Popen(
        [sys.executable, "-c", _SUBSCRIBER, str(port)],
        cwd=ROOT, env=child_env(port), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
        text=True,
    )  # fmt: skip
    sub_out = LineReader(sub.stdout)
    mon = lrognav("monitor", "--every", "0.3", port=port)
    mon_out = LineReader(mon.stdout)
    try:
        with Bus(client_config(port)) as bus:
            wait_for(
                lambda: alive_key("robot0", "burst") in bus.alive(alive_pattern()),
                timeout_s=30,
                what="subscriber up",
            )
            pub = bus.publisher(topic("sensor/rgbd"))
            payload = _frame_payload()

            def counters() -> m.TopicCounters:
                while True:  # a reply can time out while the subscriber drains its backlog
                    for stats in fetch_stats(bus, "robot0", "burst"):
                        return next(t for t in stats.topics if t.key == key)

            def all_counted() -> bool:
                c = counters()
                return c.handled + c.dropped + c.refused + c.decode_errors == c.messages

            # Paced until both receive: from here on the monitor sees every sample or its gap.
            warm_deadline = time.monotonic() + 30
            while counters().messages < 5 or _monitor_row(mon_out.lines, key) is None:
                assert time.monotonic() < warm_deadline, sub_out.text() + mon_out.text()
                pub.put_bytes(payload)
                time.sleep(0.02)
            time.sleep(0.3)  # the paced samples arrived: count the burst from here
            base, warm = counters(), pub.messages
            for proc in (sub, mon):
                os.kill(proc.pid, signal.SIGSTOP)
            try:
                t_end = time.monotonic() + STALL_S
                while time.monotonic() < t_end:
                    pub.put_bytes(payload)
            finally:
                for proc in (sub, mon):
                    os.kill(proc.pid, signal.SIGCONT)
            burst = pub.messages - warm

            def monitor_caught_up() -> bool:
                row = _monitor_row(mon_out.lines, key)
                return row is not None and row[0] + row[1] >= pub.messages - warm

            # Paced again until the monitor has caught up: a gap is counted when the sample
            # after it arrives, and the monitor drains its backlog slowly (it decodes each one).
            deadline = time.monotonic() + 30
            while not monitor_caught_up():
                assert time.monotonic() < deadline, (
                    f"{pub.messages} sent, {warm} before the burst; the monitor printed:\n"
                    + "\n".join(mon_out.lines[-4:])
                )
                pub.put_bytes(payload)
                time.sleep(0.02)
            sent = pub.messages

            def arrived_or_counted() -> int:
                c = counters()
                return c.messages - base.messages + c.transport_dropped - base.transport_dropped

            wait_for(
                lambda: arrived_or_counted() == sent - warm,
                timeout_s=30,
                what="every sample received or counted as a transport drop",
            )
            wait_for(all_counted, timeout_s=30, what="every received sample handled or counted")
            c = counters()
            shown = lrognav("stats", "burst", port=port)
            stats_out, err = shown.communicate(timeout=30)
            assert shown.returncode == 0, err
            wait_for(monitor_caught_up, timeout_s=15, what="the monitor to see the last ones")
            mon_msgs, mon_dropped = _monitor_row(mon_out.lines, key)
    finally:
        for proc in (sub, mon):
            os.kill(proc.pid, signal.SIGCONT)
            proc.send_signal(signal.SIGINT)
        for proc in (sub, mon):
            try:
                proc.wait(20)
            except subprocess.TimeoutExpired:
                # A monitor still draining a burst's backlog on a loaded machine: the counts
                # above are what this test checks, not how fast a Ctrl-C ends it.
                proc.kill()
                proc.wait(10)
    print(
        f"burst of {burst} in {STALL_S} s: service received {c.messages}, handled {c.handled}, "
        f"queue-dropped {c.dropped}, transport-dropped {c.transport_dropped}; "
        f"monitor {mon_msgs} + {mon_dropped} transport-dropped"
    )
    assert c.transport_dropped > 0, "the stall forced no transport drop: the test proves nothing"
    assert c.refused == 0 and c.decode_errors == 0 and c.handler_errors == 0
    assert f"transport dropped {c.transport_dropped}," in stats_out
    assert f"handled {c.handled}, dropped {c.dropped}," in stats_out
    assert mon_dropped > 0
    assert sent - warm <= mon_msgs + mon_dropped <= sent
    assert "Traceback" not in sub_out.text() + mon_out.text()
