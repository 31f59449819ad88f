"""The goal predictor in lock-step with a room-reading method: each map waits for the room
belief of its own frame and is decided with it (as the in-process agent decides), a belief of
another frame does not release it, and with no room service a map goes on after room_wait_s."""

from __future__ import annotations

import threading
import time

import numpy as np

from lrognav import messages as m
from lrognav import stages
from lrognav.inference.rooms import belief_message
from lrognav.mapping.snapshot import MapSnapshot
from lrognav.stages import StageKind
from lrognav.topics import topic
from lrognav.transport.bus import Bus
from lrognav.transport.service import Service
from services.goal_predictor.service import GoalPredictorConfig, GoalPredictorService
from tests.bus.helpers import client_config, wait_for
from tests.onnx_models import write_model
from tests.services.test_goal_predictor_learned import TARGET, _map


def _run(port, cfg, body) -> None:
    with (
        Service("goal_predictor", client_config(port), cfg) as svc,
        Bus(client_config(port)) as bus,
    ):
        GoalPredictorService(cfg, svc)
        spin = threading.Thread(target=svc.spin)
        spin.start()
        try:
            body(bus)
            stats = svc.stats()
        finally:
            svc.stop()
            spin.join(5)
    assert all(c.handler_errors == 0 for c in stats.topics if c.direction == m.Direction.IN)


def test_a_map_is_decided_with_the_belief_of_its_own_frame(router, port, tmp_path):
    path = write_model(tmp_path / "lrognav.onnx", "lrognav", room_sensitive=True)
    cfg = GoalPredictorConfig(
        method="lrognav", model_path=str(path), threads=1, room_wait_s=30.0, map_input="full"
    )
    own = belief_message([(4, 0.6), (2, 0.3), (7, 0.1)], seq=0, stamp_ns=1000, backend="gt")
    other = belief_message([(1, 0.9)], seq=1, stamp_ns=999, backend="gt")
    goals: list[m.LongTermGoal] = []

    def body(bus: Bus) -> None:
        bus.subscribe(topic("goal/long_term"), lambda g, _raw: goals.append(g))
        task, maps = bus.publisher(topic("task/goal")), bus.publisher(topic("map/semantic"))
        rooms = bus.publisher(topic("perception/room"))
        for p in (task, maps, rooms):
            assert p.wait_for_subscribers(5.0)
        task.put(m.TaskGoal(stamp_ns=1000, target=TARGET, episode_id="h/0"))
        maps.put(_map(0, 1000))
        rooms.put(other)  # another frame's belief: the map keeps waiting
        time.sleep(0.5)
        assert goals == []
        rooms.put(own)
        wait_for(lambda: len(goals) == 1, what="the goal of map 0")

    _run(port, cfg, body)
    # the same decision in process, with the same belief
    policy = stages.build(StageKind.GOAL, "lrognav", cfg)
    policy.reset(TARGET)
    snapshot = MapSnapshot.from_message(_map(0, 1000))
    decision = policy.select(snapshot, TARGET, own)
    assert (goals[0].row, goals[0].col) == (decision.goal_row, decision.goal_col)
    assert goals[0].fallback_reason is None
    # and the belief mattered: another one gives another goal
    policy.reset(TARGET)
    elsewhere = policy.select(snapshot, TARGET, other)
    assert (elsewhere.goal_row, elsewhere.goal_col) != (decision.goal_row, decision.goal_col)


def test_without_a_room_service_a_map_goes_on_after_room_wait_s(router, port, tmp_path):
    path = write_model(tmp_path / "lrognav.onnx", "lrognav", room_sensitive=True)
    cfg = GoalPredictorConfig(
        method="lrognav", model_path=str(path), threads=1, room_wait_s=0.3, map_input="full"
    )
    goals: list[tuple[float, m.LongTermGoal]] = []

    def body(bus: Bus) -> None:
        bus.subscribe(topic("goal/long_term"), lambda g, _raw: goals.append((time.monotonic(), g)))
        task, maps = bus.publisher(topic("task/goal")), bus.publisher(topic("map/semantic"))
        assert task.wait_for_subscribers(5.0) and maps.wait_for_subscribers(5.0)
        task.put(m.TaskGoal(stamp_ns=1000, target=TARGET, episode_id="h/0"))
        t0 = time.monotonic()
        maps.put(_map(0, 1000))
        wait_for(lambda: len(goals) == 1, what="the goal of map 0 without a belief")
        assert goals[0][0] - t0 >= 0.25

    _run(port, cfg, body)
    assert goals[0][1].seq == 0 and np.isfinite(goals[0][1].x_m)


def test_free_running_decides_at_once_with_the_latest_belief(router, port, tmp_path):
    path = write_model(tmp_path / "lrognav.onnx", "lrognav", room_sensitive=True)
    cfg = GoalPredictorConfig(
        method="lrognav",
        model_path=str(path),
        threads=1,
        lockstep=False,
        room_wait_s=30.0,
        map_input="full",
    )
    goals: list[m.LongTermGoal] = []

    def body(bus: Bus) -> None:
        bus.subscribe(topic("goal/long_term"), lambda g, _raw: goals.append(g))
        task, maps = bus.publisher(topic("task/goal")), bus.publisher(topic("map/semantic"))
        assert task.wait_for_subscribers(5.0) and maps.wait_for_subscribers(5.0)
        task.put(m.TaskGoal(stamp_ns=1000, target=TARGET, episode_id="h/0"))
        maps.put(_map(0, 1000))
        wait_for(lambda: len(goals) == 1, timeout_s=5.0, what="the goal, no wait")

    _run(port, cfg, body)
