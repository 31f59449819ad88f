"""The goal-predictor service with free-running maps: an episode whose frame 0 was never mapped
(its labels came late, or the frame was dropped) still gets goals, and a new task restarts it."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from lrognav import messages as m
from lrognav.categories import ONLINE_EXPLORED, ONLINE_MAP_CHANNELS
from lrognav.topics import topic
from tests.bus.helpers import running_service, wait_for

N = 120  # cells of 5 cm


def _map(seq: int, stamp_ns: int) -> m.SemanticMap:
    channels = np.zeros((len(ONLINE_MAP_CHANNELS), N, N), np.uint8)
    channels[ONLINE_EXPLORED, 40:80, 40:80] = 255  # a 2 m explored square around the agent
    return m.SemanticMap(
        stamp_ns=stamp_ns,
        seq=seq,
        channels=channels,
        channel_names=ONLINE_MAP_CHANNELS,
        resolution_m=0.05,
        origin_x_m=-3.0,
        origin_y_m=-3.0,
        agent_pose=m.Pose2D(x_m=0.0, y_m=0.0, yaw_rad=0.0),
        agent_row=60,
        agent_col=60,
    )


@pytest.fixture
def predictor(router, port):
    # INFO: the test reads its task lines
    with running_service(
        port,
        "goal_predictor",
        env={"LROGNAV_LOG_LEVEL": "INFO", "LROGNAV_GOAL_PREDICTOR_MAP_INPUT": "full"},
    ) as running:
        yield running


def test_goals_for_an_episode_whose_frame_0_never_came(predictor):
    bus, out = predictor
    goals: list[m.LongTermGoal] = []
    cond = threading.Condition()

    def on_goal(g: m.LongTermGoal, _raw) -> None:
        with cond:
            goals.append(g)
            cond.notify_all()

    bus.subscribe(topic("goal/long_term"), on_goal)
    task, maps = bus.publisher(topic("task/goal")), bus.publisher(topic("map/semantic"))
    assert task.wait_for_subscribers(5.0) and maps.wait_for_subscribers(5.0)

    def wait_goal(seq: int, stamp_ns: int) -> m.LongTermGoal:
        def find():
            return next((g for g in goals if (g.seq, g.stamp_ns) == (seq, stamp_ns)), None)

        with cond:
            assert cond.wait_for(lambda: find() is not None, 10.0), (
                f"no goal for map {seq}; log:\n" + out.text()[-2000:]
            )
            return find()

    t = 1_000_000_000
    task.put(m.TaskGoal(stamp_ns=t, target="chair", episode_id="a"))
    for seq in (3, 4, 5):  # the mapper's first map of this episode is frame 3
        maps.put(_map(seq, t + seq))
        g = wait_goal(seq, t + seq)
        assert g.target == "chair" and g.source == m.GoalSource.FRONTIER
    # A new task: the next maps answer for its target.
    task.put(m.TaskGoal(stamp_ns=t + 100, target="bed", episode_id="b"))
    wait_for(lambda: "find a bed" in out.text(), what="the new task logged")
    maps.put(_map(2, t + 102))
    assert wait_goal(2, t + 102).target == "bed"
    assert "failed" not in out.text()
