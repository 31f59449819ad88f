"""Perception killed in the free-running robot profile stops the base within 0.5 s (issue 26).

The robot profile as ``lrognav demo --base virtual-kobuki`` runs it (a virtual Kobuki under the
real bridge, the camera rendering the house at its odometry pose, perception gt, the mapper
free-running, FBE, the planner driving ``cmd/vel``), each its own process. Once the base drives,
perception is SIGKILLed. Before, the mapper went on painting the last labels onto every new
depth frame, however old, so maps kept coming and the base kept driving. Now the mapper skips
frames whose labels are older than ``max_label_age_s`` (counted as dropped ``sensor/rgbd``), the
planner commands zero once no map came for ``map_timeout_s``, and the wheels (by the base's own
odometry) stand still within 0.5 s of the kill.
"""

from __future__ import annotations

import os
import signal
import threading
import time

from lrognav import codec
from lrognav import messages as m
from lrognav.config import BusConfig
from lrognav.tools.demo import ROBOT_STACK, DemoConfig, _robot_env, _wait_alive
from lrognav.tools.launcher import Launcher, child_spec
from lrognav.topics import SIM_RESET, query_key, topic
from lrognav.transport.bus import Bus
from lrognav.transport.service import fetch_stats
from tests.bus.helpers import endpoint, wait_for
from tests.services.test_robot_profile import EASY_EPISODE, _Watch

STOP_WITHIN_S = 0.5
STILL = 1e-3  # m/s, rad/s: the wheels stand still


def _moving(o: m.Odometry) -> bool:
    return abs(o.linear_mps) > STILL or abs(o.angular_radps) > STILL


def test_perception_killed_stops_the_base_within_half_a_second(port):
    cfg = DemoConfig(max_steps=450, episode_index=EASY_EPISODE)
    env = {
        **_robot_env(cfg),
        "LROGNAV_PERCEPTION_BACKEND": "gt",
        "LROGNAV_GOAL_PREDICTOR_METHOD": "fbe",
        "LROGNAV_LOG_LEVEL": "WARNING",
    }
    specs = [child_spec(n) for n in ROBOT_STACK]
    for s in specs:
        s.env.update(env)
    launcher = Launcher(specs, listen=(endpoint(port),), robot="robot0")
    thread = threading.Thread(target=launcher.run, daemon=True)
    thread.start()
    try:
        with Bus(BusConfig(connect=(endpoint(port),), connect_timeout_s=30)) as bus:
            _wait_alive(bus, "robot0", ROBOT_STACK, 120)
            watch = _Watch(bus)
            request = m.SimReset(house=cfg.house, episode_index=EASY_EPISODE)
            deadline = time.monotonic() + 30
            while True:  # the camera anchors the episode at the first odometry
                replies = bus.get(
                    query_key("robot0", SIM_RESET), codec.encode(request), timeout_s=60
                )
                if replies and replies[0][3]:
                    break
                assert time.monotonic() < deadline, replies
                time.sleep(0.5)

            def driving() -> bool:
                with watch.lock:
                    return any(abs(o.linear_mps) > 0.1 for _, o in watch.odom[-3:])

            wait_for(driving, 60, "the base to drive")
            (perception,) = [c for c in launcher.children if c.spec.name == "perception"]
            assert perception.proc is not None
            os.killpg(perception.proc.pid, signal.SIGKILL)
            t_kill = time.monotonic()
            time.sleep(3.0)
            stats = {s.service: s for s in fetch_stats(bus, "robot0")}
            with watch.lock:
                odom = list(watch.odom)
                vel = list(watch.vel)
                stops = [t for t, a in watch.actions if a.action == m.DiscreteAction.STOP]
                ended = [s for s in watch.status if s.phase == m.EpisodePhase.ENDED]
    finally:
        launcher.stop()
        thread.join(30)
    before = [o for t, o in odom if t < t_kill]
    after = [(t, o) for t, o in odom if t >= t_kill]
    assert before and _moving(before[-1]), "the base was not moving when perception died"
    assert len(after) > 50  # the base reports all along (50 Hz)
    # The first odometry sample after which the wheels stand still for the rest of the 3 s.
    still_from = None
    for t, o in reversed(after):
        if _moving(o):
            break
        still_from = t
    trace = [
        (round(t - t_kill, 3), round(o.linear_mps, 3), round(o.angular_radps, 3))
        for t, o in after[::10]
    ]
    vel_after = [(v.seq, v.linear_mps, v.angular_radps) for v in vel[-5:]]
    assert still_from is not None, f"the base never stopped: {trace}; last cmd/vel {vel_after}"
    stop_s = still_from - t_kill
    print(
        f"perception killed: the base stood still {stop_s:.3f} s later; {len(vel)} cmd/vel, "
        f"last {vel[-1].linear_mps:.2f} m/s {vel[-1].angular_radps:.2f} rad/s"
    )
    assert not stops and not ended, "the episode ended on its own: nothing was measured"
    assert stop_s <= STOP_WITHIN_S
    assert vel[-1].linear_mps == 0.0 and vel[-1].angular_radps == 0.0  # the planner said stop
    rgbd = topic("sensor/rgbd").key("robot0")
    (frames,) = [t for t in stats["mapper"].topics if t.key == rgbd]
    assert frames.dropped > 10, frames  # frames with old labels were skipped, and counted
