"""The goal predictor with a learned method on a real bus: potentials and predictor goals when the
model runs; FBE goals that say why (``fallback_reason``) when the model file is missing."""

from __future__ import annotations

import threading

import numpy as np

from lrognav import messages as m
from lrognav.categories import ONLINE_EXPLORED, ONLINE_MAP_CHANNELS, goal_index
from lrognav.topics import topic
from lrognav.transport.bus import Bus
from lrognav.transport.service import Service
from services.goal_predictor.service import GoalPredictorConfig, GoalPredictorService
from tests.bus.helpers import client_config, running_service, wait_for
from tests.onnx_models import peak, write_model

N = 240
TARGET = "bed"


def _map(seq: int, stamp_ns: int) -> m.SemanticMap:
    channels = np.zeros((len(ONLINE_MAP_CHANNELS), N, N), np.uint8)
    channels[ONLINE_EXPLORED, 100:140, 100:140] = 255
    return m.SemanticMap(
        stamp_ns=stamp_ns,
        seq=seq,
        channels=channels,
        channel_names=ONLINE_MAP_CHANNELS,
        resolution_m=0.05,
        origin_x_m=0.0,
        origin_y_m=0.0,
        agent_pose=m.Pose2D(x_m=6.025, y_m=6.025, yaw_rad=0.0),
        agent_row=120,
        agent_col=120,
    )


class _Listener:
    def __init__(self, bus: Bus) -> None:
        self.goals: list[m.LongTermGoal] = []
        self.potentials: list[m.Potentials] = []
        bus.subscribe(topic("goal/long_term"), lambda g, _raw: self.goals.append(g))
        bus.subscribe(topic("goal/potentials"), lambda p, _raw: self.potentials.append(p))


def _episode(bus: Bus, listener: _Listener, frames: int = 2) -> None:
    task, maps = bus.publisher(topic("task/goal")), bus.publisher(topic("map/semantic"))
    assert task.wait_for_subscribers(5.0) and maps.wait_for_subscribers(5.0)
    task.put(m.TaskGoal(stamp_ns=1000, target=TARGET, episode_id="h/0"))
    for seq in range(frames):
        maps.put(_map(seq, 1000 + seq))
        wait_for(lambda seq=seq: len(listener.goals) == seq + 1, what=f"the goal for map {seq}")


def test_lrognav_publishes_its_goal_and_four_potentials(router, port, tmp_path):
    t = goal_index(TARGET)
    values = {
        "object": peak("object", (2, 20), 0.9, channel=t),
        "o2r": peak("o2r", (20, 20), 1.0, channel=t),
    }
    path = write_model(tmp_path / "lrognav.onnx", "lrognav", values)
    cfg = GoalPredictorConfig(method="lrognav", model_path=str(path), threads=1, map_input="full")
    with (
        Service("goal_predictor", client_config(port), cfg) as svc,
        Bus(client_config(port)) as bus,
    ):
        GoalPredictorService(cfg, svc)
        spin = threading.Thread(target=svc.spin)
        spin.start()
        listener = _Listener(bus)
        _episode(bus, listener)
        wait_for(lambda: len(listener.potentials) == 2, what="two potential stacks")
        stats = svc.stats()
        svc.stop()
        spin.join(5)
    goal = listener.goals[0]
    assert goal.source == m.GoalSource.PREDICTOR and goal.method == "lrognav"
    assert goal.fallback_reason is None
    assert (goal.row, goal.col) == (200, 200)  # block (20, 20): o2r 1 / 3 beats object 0.9 / 3
    pot = listener.potentials[0]
    assert pot.names == ("fused", "object", "area", "o2r") and pot.values.shape == (4, N, N)
    assert pot.target == TARGET and pot.seq == 0
    assert all(c.handler_errors == 0 for c in stats.topics if c.direction == m.Direction.IN)


def test_a_missing_model_runs_fbe_and_every_goal_says_why(router, port, tmp_path):
    missing = tmp_path / "nothing.onnx"
    env = {
        "LROGNAV_GOAL_PREDICTOR_METHOD": "lrognav",
        "LROGNAV_GOAL_PREDICTOR_MODEL_PATH": str(missing),
        "LROGNAV_GOAL_PREDICTOR_MAP_INPUT": "full",
    }
    with running_service(port, "goal_predictor", env=env) as (bus, out):
        listener = _Listener(bus)
        _episode(bus, listener)
        wait_for(lambda: listener.potentials, what="the fallback's value map")
    for goal in listener.goals:
        assert goal.source == m.GoalSource.FRONTIER and goal.method == "lrognav"
        assert "no such file" in goal.fallback_reason and str(missing) in goal.fallback_reason
    assert listener.potentials[0].names == ("fallback_value",)
    assert out.text().count("falls back to fbe") == 1, out.text()
