"""The goal predictor on a real bus: it answers every map, also when it (re)starts mid-episode."""

from __future__ import annotations

import threading

import numpy as np

from lrognav import messages as m
from lrognav.categories import ONLINE_EXPLORED, ONLINE_OBSTACLE
from lrognav.mapping.snapshot import MapSnapshot
from lrognav.topics import topic
from lrognav.transport.bus import Bus
from lrognav.transport.service import Service
from services.goal_predictor.service import GoalPredictorConfig, GoalPredictorService
from tests.bus.helpers import client_config, wait_for


def _map(seq: int, stamp_ns: int) -> m.SemanticMap:
    channels = np.zeros((20, 120, 120), np.uint8)
    channels[ONLINE_EXPLORED, 40:80, 40:80] = 255  # an explored square with frontiers round it
    channels[ONLINE_OBSTACLE, 40:80, 40] = 255
    snap = MapSnapshot(
        seq=seq,
        channels_u8=channels,
        resolution_m=0.05,
        origin_x_m=0.0,
        origin_y_m=0.0,
        pose=m.Pose2D(x_m=3.0, y_m=3.0, yaw_rad=0.0),
    )
    return snap.to_message(stamp_ns)


def test_a_goal_predictor_started_mid_episode_answers_every_map(router, port):
    """A restarted goal predictor never sees frame 0 of the running episode; it must reset its
    policy on the first map of that episode's task instead of failing on every map."""
    goals: list[m.LongTermGoal] = []
    cfg = GoalPredictorConfig(map_input="full")  # whole maps, as an external mapper sends them
    with (
        Service("goal_predictor", client_config(port), cfg) as svc,
        Bus(client_config(port)) as bus,
    ):
        GoalPredictorService(cfg, svc)
        spin = threading.Thread(target=svc.spin)
        spin.start()
        bus.subscribe(topic("goal/long_term"), lambda g, _raw: goals.append(g))
        task = bus.publisher(topic("task/goal"))
        maps = bus.publisher(topic("map/semantic"))
        assert maps.wait_for_subscribers(5.0) and task.wait_for_subscribers(5.0)
        task.put(m.TaskGoal(stamp_ns=1000, target="bed", episode_id="h/0"))
        for i, seq in enumerate((7, 8, 9)):  # frame 0 went by before this process started
            maps.put(_map(seq, 1000 + seq))  # one at a time: maps are latest-wins
            wait_for(lambda i=i: len(goals) == i + 1, what=f"the goal for map {seq}")
        # the next episode starts at frame 0 and resets the policy again
        task.put(m.TaskGoal(stamp_ns=5000, target="tv", episode_id="h/1"))
        maps.put(_map(0, 5000))
        wait_for(lambda: len(goals) == 4, what="the new episode's first goal")
        stats = svc.stats()
        svc.stop()
        spin.join(5)
    assert [g.seq for g in goals] == [7, 8, 9, 0]
    assert [g.target for g in goals] == ["bed"] * 3 + ["tv"]
    assert all(t.handler_errors == 0 for t in stats.topics if t.direction == m.Direction.IN)
