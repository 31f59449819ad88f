"""The planner plans a frame ahead with the previous goal while the goal predictor decides, on a
real bus: a goal that asks for the same plan is answered with the guess, any other undoes it;
every action equals that of an in-process PlanningStage fed the same maps and goals."""

from __future__ import annotations

import threading

from lrognav import messages as m
from lrognav.mapping.snapshot import MapSnapshot
from lrognav.planning.stage import PlanningStage
from lrognav.topics import topic
from lrognav.transport.bus import Bus
from lrognav.transport.service import Service
from lrognav.world.episodes import sample_episodes
from lrognav.world.procedural import generate_house
from lrognav.world.simulator import Simulator, SimulatorConfig
from services.mapper.service import MapperService, MapperServiceConfig
from services.planner.service import PlannerService, PlannerServiceConfig
from tests.bus.helpers import client_config, wait_for


def _copy(s: MapSnapshot) -> MapSnapshot:
    return MapSnapshot(
        seq=s.seq,
        channels_u8=s.channels_u8.copy(),
        resolution_m=s.resolution_m,
        origin_x_m=s.origin_x_m,
        origin_y_m=s.origin_y_m,
        pose=s.pose,
        channels=s.channels.copy(),
    )


def test_planning_ahead_gives_the_actions_of_planning_after_the_goal(router, port):
    house = generate_house(3)
    ep = sample_episodes(house, 1, seed=0)[0]
    actions: dict[int, m.ActionCommand] = {}
    mapper_cfg = MapperServiceConfig(map_size_cells=240)
    with (
        Service("mapper", client_config(port), mapper_cfg) as mapper_svc,
        Service("planner", client_config(port)) as planner_svc,
        Bus(client_config(port)) as bus,
        Simulator(SimulatorConfig(width=160, height=120)) as sim,
    ):
        mapper = MapperService(mapper_cfg, mapper_svc)
        planner = PlannerService(PlannerServiceConfig(), planner_svc)
        threads = [threading.Thread(target=s.spin, daemon=True) for s in (mapper_svc, planner_svc)]
        for t in threads:
            t.start()
        bus.subscribe(topic("cmd/action"), lambda a, _raw: actions.setdefault(a.seq, a))
        rgbd = bus.publisher(topic("sensor/rgbd"))
        labels = bus.publisher(topic("perception/semantic"))
        goals_pub = bus.publisher(topic("goal/long_term"))
        assert rgbd.wait_for_subscribers(5.0) and goals_pub.wait_for_subscribers(5.0)

        obs = sim.reset(house, ep)
        reference = PlanningStage()
        expected: list[m.DiscreteAction] = []
        guessed: list[m.DiscreteAction] = []
        # One goal until the first frame guessed as a forward step (undoing that guess must also
        # undo its collision check), then another for the rest.
        cell, switched = (0, 0), None
        for i in range(10):
            stamp = 5_000_000 + i
            frame = sim.frame(obs, stamp)
            labels.put(m.SemanticFrame(seq=i, stamp_ns=stamp, labels=obs.labels, backend="gt"))
            rgbd.put(frame.to_message())
            wait_for(lambda i=i: mapper.last is not None and mapper.last[0].seq == i, what="map")
            if i > 0:  # its map came first: the planner has planned it with the last goal
                wait_for(lambda: planner.guess is not None, what=f"the guess for frame {i}")
                guessed.append(planner.guess.step.action)
                if switched is None and guessed[-1] == m.DiscreteAction.MOVE_FORWARD:
                    cell, switched = (1, 1), i
            snapshot = _copy(mapper.last[0])
            if i == 0:
                start = (int(snapshot.agent_row_f), int(snapshot.agent_col_f))
            row, col = start[0] + 30 * cell[0], start[1] + 30 * cell[1]
            goal = m.LongTermGoal(
                stamp_ns=stamp,
                seq=i,
                row=row,
                col=col,
                x_m=0.0,
                y_m=0.0,
                source=m.GoalSource.FRONTIER,
                target=ep.goal_category,
                method="test",
            )
            expected.append(reference.run(snapshot, goal).action)
            goals_pub.put(goal)
            wait_for(lambda i=i: i in actions, what=f"the action for frame {i}")
            # the state the next frame is planned from: collisions, visited cells, last motion
            ours, theirs = planner.stage, reference
            assert (ours.planner.collision_map == theirs.planner.collision_map).all(), i
            assert (ours.planner.visited_map == theirs.planner.visited_map).all(), i
            assert ours.checkpoint()[1:] == theirs.checkpoint()[1:], i
            obs = sim.step(actions[i].action)
        for svc in (mapper_svc, planner_svc):
            svc.stop()
        for t in threads:
            t.join(5)
    assert switched is not None, f"no frame was guessed as a forward step: {guessed}"
    assert [actions[i].action for i in range(10)] == expected
    assert planner.guesses == {"hit": 8, "miss": 1}
