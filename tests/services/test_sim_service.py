"""The sim service over Zenoh: lock-step episodes equal the in-process simulator, resets, free running."""

from __future__ import annotations

import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from lrognav import codec
from lrognav import messages as m
from lrognav.topics import SIM_RESET, alive_key, alive_pattern, query_key, topic
from lrognav.transport.bus import Bus
from lrognav.world.episodes import sample_episodes
from lrognav.world.procedural import generate_house
from lrognav.world.simulator import Simulator, SimulatorConfig
from tests.bus.helpers import ROOT, LineReader, child_env, client_config, wait_for

A = m.DiscreteAction


def _start_sim(port: int, *args: str) -> tuple[subprocess.Popen, LineReader]:
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "services.sim",
            "--house",
            "procedural:1",
            "--width",
            "160",
            "--height",
            "120",
            "--n-episodes",
            "4",
            *args,
        ],
        cwd=ROOT,
        env=child_env(port),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    return proc, LineReader(proc.stdout)


class _Agent:
    """A scripted agent on the bus: answers each frame with the next scripted action."""

    def __init__(self, bus: Bus) -> None:
        self.frames: list[m.RgbdFrame] = []
        self.status: list[m.EpisodeStatus] = []
        self.goals: list[m.TaskGoal] = []
        self.cond = threading.Condition()
        bus.subscribe(topic("sensor/rgbd"), self._on_frame)
        bus.subscribe(topic("episode/status"), lambda msg, _: self.status.append(msg))
        bus.subscribe(topic("task/goal"), lambda msg, _: self.goals.append(msg))
        self.pub = bus.publisher(topic("cmd/action"))

    def _on_frame(self, msg, _raw) -> None:
        with self.cond:
            self.frames.append(msg)
            self.cond.notify_all()

    def frame(self, seq: int, timeout_s: float = 30.0, after_ns: int = 0) -> m.RgbdFrame:
        def match(f: m.RgbdFrame) -> bool:
            return f.seq == seq and f.stamp_ns >= after_ns

        with self.cond:
            ok = self.cond.wait_for(lambda: any(match(f) for f in self.frames), timeout_s)
            assert ok, f"no frame {seq}; got {[f.seq for f in self.frames][-5:]}"
            return next(f for f in reversed(self.frames) if match(f))


@pytest.fixture
def sim_proc(router, port):
    proc, out = _start_sim(port)
    try:
        with Bus(client_config(port)) as bus:
            wait_for(
                lambda: alive_key("robot0", "sim") in bus.alive(alive_pattern()),
                timeout_s=30,
                what="sim up",
            )
            yield bus, out
    finally:
        proc.terminate()
        assert proc.wait(timeout=15) == 0


def test_lockstep_episode_matches_the_in_process_simulator(sim_proc):
    bus, out = sim_proc
    agent = _Agent(bus)
    assert agent.pub.wait_for_subscribers(5.0)
    # Frame 0 may have gone out before we subscribed; the sim resends unanswered frames.
    script = [
        A.MOVE_FORWARD,
        A.TURN_LEFT,
        A.MOVE_FORWARD,
        A.MOVE_FORWARD,
        A.TURN_RIGHT,
        A.MOVE_FORWARD,
        A.STOP,
    ]
    poses = []
    for seq, action in enumerate(script):
        frame = agent.frame(seq)
        poses.append((frame.pose.x_m, frame.pose.y_m, frame.pose.yaw_rad))
        agent.pub.put(m.ActionCommand(seq=seq, action=action))
    wait_for(
        lambda: agent.status and agent.status[-1].phase == m.EpisodePhase.ENDED, what="episode end"
    )
    final = agent.status[-1]

    house = generate_house(1)
    episode = sample_episodes(house, 4, seed=0)[0]
    with Simulator(SimulatorConfig(width=160, height=120)) as sim:
        obs = sim.reset(house, episode)
        expected = []
        for action in script:
            expected.append((obs.odometry.x_m, obs.odometry.y_m, obs.odometry.yaw_rad))
            first = obs
            obs = sim.step(action)
        assert first.rgb is not None
    assert np.allclose(poses, expected)  # the same motion, frame for frame
    assert final.step == len(script) and final.outcome is not None
    assert final.spl == pytest.approx(obs.result.spl) and final.dts_m == pytest.approx(
        obs.result.dts_m
    )
    assert agent.goals[-1].target == episode.goal_category
    out.wait_for("ended after 7 steps")


def test_actions_for_other_frames_and_garbage_are_ignored(sim_proc):
    bus, _ = sim_proc
    agent = _Agent(bus)
    assert agent.pub.wait_for_subscribers(5.0)
    f0 = agent.frame(0)
    agent.pub.put(m.ActionCommand(seq=5, action=A.MOVE_FORWARD))  # not the current frame
    raw = bus.raw_publisher(topic("cmd/action").key("robot0"), codec.encoding_of(m.ActionCommand))
    raw.put_bytes(b"\x81\xa7_schema\xb0ActionCommand/v1")  # no action field
    raw.put_bytes(b"\xff\x00garbage")
    time.sleep(0.5)
    assert not any(f.seq == 1 for f in agent.frames)
    agent.pub.put(m.ActionCommand(seq=0, action=A.TURN_LEFT))
    f1 = agent.frame(1)
    turned = (f1.pose.yaw_rad - f0.pose.yaw_rad + np.pi) % (2 * np.pi) - np.pi
    assert turned == pytest.approx(np.radians(30), abs=1e-6)


def test_reset_query_starts_the_requested_episode(sim_proc):
    bus, _ = sim_proc
    agent = _Agent(bus)
    request = m.SimReset(target="toilet", episode_index=0)
    # The sim's token can be up a moment before its reset queryable (CI saw no reply once);
    # ask again as the distributed eval does, rather than fail on the first empty answer.
    deadline = time.monotonic() + 20
    while (
        not (
            replies := bus.get(query_key("robot0", SIM_RESET), codec.encode(request), timeout_s=20)
        )
        and time.monotonic() < deadline
    ):
        time.sleep(0.5)
    assert len(replies) == 1 and replies[0][3], replies
    reply = codec.decode(replies[0][1], m.SimResetReply)
    assert reply.target == "toilet" and reply.geodesic_distance_m > 0
    wait_for(lambda: agent.goals and agent.goals[-1].target == "toilet", what="task goal")
    frame = agent.frame(0, after_ns=reply.stamp_ns)  # not the autostarted episode's frame 0
    assert frame.pose.x_m == pytest.approx(reply.start_pose.x_m)
    bad = bus.get(
        query_key("robot0", SIM_RESET),
        codec.encode(m.SimReset(house="procedural:1", target="oven")),
        timeout_s=20,
    )
    assert bad and not bad[0][3] and b"no episode for target" in bad[0][1]


def test_free_running_velocity_mode(router, port):
    proc, _ = _start_sim(port, "--lockstep", "false", "--rate-hz", "20")
    try:
        with Bus(client_config(port)) as bus:
            wait_for(
                lambda: alive_key("robot0", "sim") in bus.alive(alive_pattern()),
                timeout_s=30,
                what="sim up",
            )
            odom: list[m.Odometry] = []
            bus.subscribe(topic("sensor/odom"), lambda msg, _: odom.append(msg))
            wait_for(lambda: len(odom) > 3, what="free-running frames")
            start = odom[-1].pose
            pub = bus.publisher(topic("cmd/vel"))
            assert pub.wait_for_subscribers(5.0)
            for _ in range(10):
                pub.put(m.VelocityCommand(linear_mps=0.0, angular_radps=0.5))
                time.sleep(0.1)
            time.sleep(1.0)  # the sim's watchdog zeroes the command after 0.5 s
            turned = odom[-1].pose.yaw_rad - start.yaw_rad
            assert 0.3 < abs(turned) < 0.9
            yaw = odom[-1].pose.yaw_rad
            time.sleep(0.5)
            assert odom[-1].pose.yaw_rad == pytest.approx(yaw, abs=1e-6)
    finally:
        proc.terminate()
        proc.wait(timeout=15)


def test_headless_sim_defaults_to_egl_and_a_gl_failure_is_one_line(router, port):
    base = [sys.executable, "-m", "services.sim", "--width", "64", "--height", "48"]
    env = child_env(port)
    env.pop("MUJOCO_GL", None)  # a fresh headless shell: the service picks EGL itself
    proc = subprocess.Popen(base, env=env, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)  # fmt: skip
    try:
        with Bus(client_config(port)) as bus:
            wait_for(
                lambda: alive_key("robot0", "sim") in bus.alive(alive_pattern()),
                timeout_s=60,
                what="the sim up without MUJOCO_GL",
            )
    finally:
        proc.terminate()
        proc.communicate(timeout=30)
    bad = subprocess.run(
        base, env={**env, "MUJOCO_GL": "glx", "DISPLAY": ""}, cwd=ROOT,
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert bad.returncode == 1
    assert "Traceback" not in bad.stderr, bad.stderr[-2000:]
    assert bad.stderr.strip().splitlines()[-1].startswith("sim: ") and "MUJOCO_GL" in bad.stderr
