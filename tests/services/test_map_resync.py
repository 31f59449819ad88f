"""The map as deltas on a real bus: a goal predictor and a planner that start mid-episode (their
first delta is update 6, five are missed) ask the mapper for the whole map, then hold exactly
the mapper's map, and answer that frame and the next without another resync."""

from __future__ import annotations

import threading

import numpy as np

from lrognav import messages as m
from lrognav.topics import topic
from lrognav.transport.bus import Bus
from lrognav.transport.service import Service
from lrognav.world.episodes import sample_episodes
from lrognav.world.procedural import generate_house
from lrognav.world.simulator import Simulator, SimulatorConfig
from services.goal_predictor.service import GoalPredictorConfig, GoalPredictorService
from services.mapper.service import MapperService, MapperServiceConfig
from services.planner.service import PlannerService, PlannerServiceConfig
from tests.bus.helpers import client_config, wait_for


def _spin(svc: Service) -> threading.Thread:
    t = threading.Thread(target=svc.spin, daemon=True)
    t.start()
    return t


def test_late_consumers_resync_from_the_mappers_keyframe_and_then_follow_its_deltas(router, port):
    house = generate_house(2)
    ep = sample_episodes(house, 1, seed=0)[0]
    deltas: list[m.SemanticMapDelta] = []
    goals: list[m.LongTermGoal] = []
    actions: list[m.ActionCommand] = []
    threads = []
    mapper_cfg = MapperServiceConfig(map_size_cells=240)
    with (
        Service("mapper", client_config(port), mapper_cfg) as mapper_svc,
        Service("goal_predictor", client_config(port)) as gp_svc,
        Service("planner", client_config(port)) as planner_svc,
        Bus(client_config(port)) as bus,
        Simulator(SimulatorConfig(width=160, height=120)) as sim,
    ):
        mapper = MapperService(mapper_cfg, mapper_svc)
        threads.append(_spin(mapper_svc))
        bus.subscribe(topic("map/delta"), lambda d, _raw: deltas.append(d))
        bus.subscribe(topic("goal/long_term"), lambda g, _raw: goals.append(g))
        bus.subscribe(topic("cmd/action"), lambda a, _raw: actions.append(a))
        rgbd, labels = (
            bus.publisher(topic("sensor/rgbd")),
            bus.publisher(topic("perception/semantic")),
        )
        task = bus.publisher(topic("task/goal"))
        assert rgbd.wait_for_subscribers(5.0) and labels.wait_for_subscribers(5.0)
        obs = sim.reset(house, ep)
        stamps = []

        def send(i: int) -> None:
            nonlocal obs
            stamp = 1_000_000 + i
            stamps.append(stamp)
            frame = sim.frame(obs, stamp)
            labels.put(m.SemanticFrame(seq=i, stamp_ns=stamp, labels=obs.labels, backend="gt"))
            rgbd.put(frame.to_message())
            wait_for(lambda: len(deltas) == i + 1, what=f"the delta of frame {i}")
            obs = sim.step(1 if i % 3 else 2)

        for i in range(6):  # nobody consumes these maps but the test
            send(i)
        assert [d.update for d in deltas] == list(range(6)) and deltas[0].keyframe
        assert not any(d.keyframe for d in deltas[1:])

        gp = GoalPredictorService(GoalPredictorConfig(map_input="delta"), gp_svc)
        planner = PlannerService(PlannerServiceConfig(), planner_svc)
        threads += [_spin(gp_svc), _spin(planner_svc)]
        assert task.wait_for_subscribers(5.0)
        task.put(m.TaskGoal(stamp_ns=stamps[0], target=ep.goal_category, episode_id="h/0"))
        send(6)
        wait_for(lambda: any(a.seq == 6 for a in actions), what="the action for frame 6")
        assert [g.seq for g in goals] == [6]
        whole = mapper.last[0].channels_u8
        for consumer in (gp, planner):
            assert consumer.maps.resyncs == 1  # one keyframe fetched, over map/keyframe
            assert consumer.maps.position == (stamps[0], 6)
            assert np.array_equal(consumer.maps.snapshot().channels_u8, whole)
        send(7)
        wait_for(lambda: any(a.seq == 7 for a in actions), what="the action for frame 7")
        whole = mapper.last[0].channels_u8
        for consumer in (gp, planner):
            assert consumer.maps.resyncs == 1  # delta 7 applied on top of the keyframe
            assert np.array_equal(consumer.maps.snapshot().channels_u8, whole)
            assert np.array_equal(consumer.maps.snapshot().channels, mapper.last[0].channels)
        stats = {s.name: s.stats() for s in (gp_svc, planner_svc)}
        for svc in (mapper_svc, gp_svc, planner_svc):
            svc.stop()
        for t in threads:
            t.join(5)
    for s in stats.values():
        assert all(t.handler_errors == 0 for t in s.topics if t.direction == m.Direction.IN)
