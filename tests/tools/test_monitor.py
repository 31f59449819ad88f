"""``lrognav monitor``: rates, latency, staleness and presence from real traffic."""

from __future__ import annotations

import dataclasses
import re
import time

from lrognav import codec
from lrognav import messages as m
from lrognav.tools.monitor import Health, MonitorState
from lrognav.topics import topic
from lrognav.transport.bus import Bus, RawSample
from lrognav.transport.sequence import SequenceStamper
from lrognav.transport.service import Service
from tests.bus.helpers import LineReader, client_config, lrognav, wait_for


def _raw(msg: m.Message, key: str, delay_ns: int = 0) -> RawSample:
    return RawSample(
        key=key,
        payload=codec.encode(msg),
        encoding=codec.encoding_of(type(msg)),
        arrival_ns=msg.stamp_ns + delay_ns,
    )


def test_monitor_state_rates_latency_and_staleness():
    state = MonitorState()
    state.started_s -= 10  # pretend it has watched for a while
    key = topic("sensor/odom").key("r1")
    now = time.monotonic()
    for i in range(100):  # 20 Hz over the 5 s window, 3 ms latency
        state.on_sample(
            _raw(m.Odometry(seq=i, pose=m.Pose2D(x_m=0, y_m=0, yaw_rad=0)), key, 3_000_000)
        )
    ks = state.keys[key]
    for i, (_, size, _) in enumerate(ks.window):
        ks.window[i] = (now - 5 + 0.05 * i, size, 3.0)
    ks.last_arrival_s = now
    assert ks.health(now, state.started_s) == Health.OK
    stale_after_s = topic("sensor/odom").stale_after_s  # 10 periods of the table's rate
    assert stale_after_s is not None
    assert ks.health(now + 0.9 * stale_after_s, state.started_s) == Health.OK
    assert ks.health(now + stale_after_s + 0.1, state.started_s) == Health.STALE
    text = state.render(now)
    assert key in text and "Odometry/v1" in text and "3.0" in text
    state.on_sample(
        RawSample(key=key, payload=b"\xc1", encoding="application/msgpack", arrival_ns=0)
    )
    assert state.keys[key].decode_errors == 1
    state.on_liveliness("lrognav/r1/alive/mapper", True)
    assert "r1/mapper" in state.render()
    state.on_liveliness("lrognav/r1/alive/mapper", False)
    assert "r1/mapper" not in state.render()


def test_monitor_process_shows_keys_and_alive_services(router, port):
    with Service("mapper", client_config(port)), Bus(client_config(port)) as bus:
        mon = lrognav("monitor", "--once", "2.5", port=port)
        out = LineReader(mon.stdout)
        pub = bus.publisher(topic("sensor/odom"))
        wait_for(pub.has_subscribers, what="monitor subscribed")
        i = 0
        t_end = time.monotonic() + 20
        while mon.poll() is None and time.monotonic() < t_end:  # 20 Hz until it prints
            pub.put(m.Odometry(seq=i, pose=m.Pose2D(x_m=0, y_m=0, yaw_rad=0)))
            i += 1
            time.sleep(0.05)
        assert mon.wait(timeout=5) == 0
    line = out.wait_for("lrognav/robot0/sensor/odom")
    assert "Odometry/v1" in line and " ok" in line
    out.wait_for("robot0/mapper")


def test_lock_step_traffic_is_paced_and_reused_stamps_are_not_latencies():
    """Lock-step at 2 steps/s: frames are 'paced', not 'slow'; a resent frame (same seq and
    capture stamp) and the task goal (its episode's first stamp) give no latency."""
    state = MonitorState()
    state.started_s -= 10
    frames, actions = topic("sensor/odom").key("r1"), topic("cmd/action").key("r1")
    task = topic("task/goal").key("r1")
    pose = m.Pose2D(x_m=0, y_m=0, yaw_rad=0)
    episode_stamp = time.time_ns() - 20_000_000_000
    state.on_sample(_raw(m.TaskGoal(stamp_ns=episode_stamp, target="bed"), task, 20_000_000_000))
    for i in range(10):
        odom = m.Odometry(seq=i, pose=pose)
        state.on_sample(_raw(odom, frames, 4_000_000))
        state.on_sample(_raw(odom, frames, 2_500_000_000))  # the same frame resent 2.5 s later
        state.on_sample(_raw(m.ActionCommand(seq=i, action=m.DiscreteAction.MOVE_FORWARD), actions))
    ks = state.keys[frames]
    for i, (_, size, lat) in enumerate(ks.window):  # spread them over the window: 4 Hz < 10
        ks.window[i] = (time.monotonic() - 5 + 0.25 * i, size, lat)
    lats = [w[2] for w in ks.window if w[2] is not None]
    assert len(lats) == 10 and max(lats) < 10  # only first arrivals, 4 ms each
    assert state.keys[task].window[0][2] is None
    text = state.render()
    row = next(line for line in text.splitlines() if line.startswith(frames))
    assert "paced" in row and "slow" not in row
    # without discrete control the same rate is slow
    state.last_action_s.clear()
    row = next(line for line in state.render().splitlines() if line.startswith(frames))
    assert "slow" in row


def test_monitor_counts_transport_drops_from_sequence_gaps():
    state = MonitorState()
    key = topic("sensor/odom").key("r1")
    stamper = SequenceStamper()
    for i in range(10):
        attachment = stamper.next()
        if i in (3, 4, 7):  # sent, never arrived
            continue
        raw = _raw(m.Odometry(seq=i, pose=m.Pose2D(x_m=0, y_m=0, yaw_rad=0)), key)
        state.on_sample(dataclasses.replace(raw, attachment=attachment))
    assert state.keys[key].total == 7 and state.keys[key].gaps.dropped == 3
    header, _, row = state.render().splitlines()[:3]
    assert "transport dropped" in header
    cells = re.split(r"\s{2,}", row.strip())
    assert cells[-4:-2] == ["7", "3"]  # msgs, transport dropped
