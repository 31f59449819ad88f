"""The free-running robot profile end to end, and free-running + velocity mode against the sim.

``lrognav demo --base virtual-kobuki``: a virtual Kobuki on a pty under the real bridge, the
camera service rendering the house at its odometry pose, perception gt, the mapper free-running,
FBE and the planner in velocity mode, all separate processes on loopback Zenoh. The test watches
the bus from outside: the base must move, the episode must end at the goal, and the base must
stand still afterwards.
"""

from __future__ import annotations

import math
import subprocess
import sys
import threading
import time

import pytest

from lrognav import codec
from lrognav import messages as m
from lrognav.config import BusConfig
from lrognav.tools.demo import BASES, _wait_alive
from lrognav.tools.launcher import Launcher, child_spec
from lrognav.topics import SIM_RESET, query_key, topic
from lrognav.transport.bus import Bus
from tests.bus.helpers import ROOT, LineReader, child_env, endpoint

EPISODE_LIMIT_S = 60.0
# procedural:0's episode 6 (sampler seed 0): a couch 1.64 m away, an episode a 10 Hz velocity
# controller finishes well inside the time limit on a loaded 2-core machine.
EASY_EPISODE = 6


class _Watch:
    def __init__(self, bus: Bus) -> None:
        self.lock = threading.Lock()
        self.odom: list[tuple[float, m.Odometry]] = []  # (monotonic arrival, message)
        self.vel: list[m.VelocityCommand] = []
        self.actions: list[tuple[float, m.ActionCommand]] = []
        self.status: list[m.EpisodeStatus] = []
        bus.subscribe(topic("sensor/odom"), self._add(self.odom, stamped=True))
        bus.subscribe(topic("cmd/vel"), self._add(self.vel))
        bus.subscribe(topic("cmd/action"), self._add(self.actions, stamped=True))
        bus.subscribe(topic("episode/status"), self._add(self.status))

    def _add(self, store: list, stamped: bool = False):
        def on(msg, _raw) -> None:
            with self.lock:
                store.append((time.monotonic(), msg) if stamped else msg)

        return on


def _travelled_m(odom: list[m.Odometry]) -> float:
    return sum(
        math.hypot(b.pose.x_m - a.pose.x_m, b.pose.y_m - a.pose.y_m)
        for a, b in zip(odom, odom[1:], strict=False)
    )


def test_the_cli_offers_every_base():
    out = subprocess.run(
        [sys.executable, "-m", "lrognav.cli", "demo", "--help"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=60,
    ).stdout
    assert all(base in out for base in BASES)


def test_demo_on_a_virtual_kobuki_drives_to_the_goal_and_stops_the_base(port, tmp_path):
    out_dir = tmp_path / "run"
    t0 = time.monotonic()
    demo = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "lrognav.cli",
            "demo",
            "--base",
            "virtual-kobuki",
            "--listen",
            endpoint(port),
            "--out",
            str(out_dir),
            "--max-steps",
            "450",
            "--episode-index",
            str(EASY_EPISODE),
        ],
        cwd=ROOT,
        env=child_env(port),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    lines = LineReader(demo.stdout)
    try:
        # The demo hosts the router; this client retries until it is up.
        with Bus(BusConfig(connect=(endpoint(port),), connect_timeout_s=30)) as bus:
            watch = _Watch(bus)
            result = lines.wait_for("[demo] result:", timeout_s=120 + EPISODE_LIMIT_S)
            assert demo.wait(timeout=60) == 0, lines.text()
    finally:
        if demo.poll() is None:
            demo.kill()
            demo.wait()
    wall_s = time.monotonic() - t0
    print(result, f"(whole demo {wall_s:.1f} s)")
    assert "result: success" in result, lines.text()
    assert "stopped 6 process(es)" in lines.text()  # bridge, camera and the four stages
    for name in ("episode.mp4", "map.png", "trajectory.png"):
        assert (out_dir / name).stat().st_size > 1000, name

    with watch.lock:
        odom = [o for _, o in watch.odom]
        stops = [t for t, a in watch.actions if a.action == m.DiscreteAction.STOP]
        after_stop = [o for t, o in watch.odom if stops and t > stops[0] + 0.5]
        vel = list(watch.vel)
        ended = [s for s in watch.status if s.phase == m.EpisodePhase.ENDED]
    travelled = _travelled_m(odom)
    print(
        f"odometry travelled {travelled:.2f} m; {len(vel)} cmd/vel; STOP at {len(stops)} frame(s)"
    )
    assert travelled > 1.0  # the base moved, by its own wheel odometry
    assert any(abs(v.linear_mps) > 0.1 for v in vel)
    assert (
        ended
        and ended[-1].success
        and ended[-1].path_length_m == pytest.approx(travelled, rel=0.25)
    )
    # ... and stopped: the last command is zero and the wheels stand still after the STOP.
    assert stops, "the planner never said STOP"
    assert vel[-1].linear_mps == 0.0 and vel[-1].angular_radps == 0.0
    assert len(after_stop) >= 5
    assert all(abs(o.linear_mps) < 1e-3 and abs(o.angular_radps) < 1e-3 for o in after_stop)
    assert _travelled_m(after_stop) < 0.01


def test_sim_free_running_with_the_planner_in_velocity_mode_finds_the_goal(port):
    """Free-running sim (the world advances at 10 Hz with the latest cmd/vel), mapper
    free-running, planner in velocity mode: the episode ends with STOP at the goal."""
    env = {
        "LROGNAV_SIM_HOUSE": "procedural:0",
        "LROGNAV_SIM_AUTOSTART": "false",
        "LROGNAV_SIM_LOCKSTEP": "false",
        "LROGNAV_SIM_WIDTH": "160",
        "LROGNAV_SIM_HEIGHT": "120",
        "LROGNAV_SIM_MAX_STEPS": "450",
        "LROGNAV_MAPPER_LOCKSTEP": "false",
        "LROGNAV_PLANNER_COMMAND_MODE": "velocity",
        "LROGNAV_LOG_LEVEL": "WARNING",
    }
    names = ("sim", "perception", "mapper", "goal_predictor", "planner")
    specs = [child_spec(n) for n in names]
    for s in specs:
        s.env.update(env)
    launcher = Launcher(specs, listen=(endpoint(port),), robot="robot0")
    thread = threading.Thread(target=launcher.run, daemon=True)
    thread.start()
    try:
        with Bus(BusConfig(connect=(endpoint(port),), connect_timeout_s=30)) as bus:
            _wait_alive(bus, "robot0", names, 120)
            watch = _Watch(bus)
            request = m.SimReset(house="procedural:0", episode_index=EASY_EPISODE)
            replies = bus.get(query_key("robot0", SIM_RESET), codec.encode(request), timeout_s=60)
            assert replies and replies[0][3], replies
            deadline = time.monotonic() + EPISODE_LIMIT_S
            while time.monotonic() < deadline:
                with watch.lock:
                    if any(s.phase == m.EpisodePhase.ENDED for s in watch.status):
                        break
                time.sleep(0.2)
            with watch.lock:
                ended = [s for s in watch.status if s.phase == m.EpisodePhase.ENDED]
                vel = list(watch.vel)
                stops = [a for _, a in watch.actions if a.action == m.DiscreteAction.STOP]
    finally:
        launcher.stop()
        thread.join(30)
    assert ended, f"no end within {EPISODE_LIMIT_S:.0f} s"
    s = ended[-1]
    print(f"free-running sim: {s.outcome}, {s.step} steps, path {s.path_length_m:.2f} m")
    assert s.success and s.outcome == m.EpisodeOutcome.SUCCESS
    assert s.path_length_m > 1.0
    assert any(abs(v.linear_mps) > 0.1 for v in vel)  # it drove on velocities, not actions
    assert stops and all(a.action == m.DiscreteAction.STOP for _, a in watch.actions)
