"""The agent's stages and their wire forms: exact map quantisation, frame pairing, goal masks."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from lrognav import codec
from lrognav import messages as m
from lrognav.agent import AgentConfig, ObjectNavAgent
from lrognav.categories import GIBSON_ROOMS, ONLINE_CATEGORY_OFFSET, goal_index
from lrognav.lockstep import JoinEvent, SeqJoiner
from lrognav.mapping.snapshot import MapSnapshot, dequantize_map, quantize_map
from lrognav.mapping.stage import mapper_config_for
from lrognav.planning.stage import goal_mask_for
from lrognav.stages import Frame


def test_semexp_map_values_survive_the_uint8_wire_exactly():
    # obstacle/explored counts / 1 clamp to {0, 1}; categories / 5 give k / 5.
    values = np.array([0.0, 0.2, 0.4, 0.6, 0.8, 1.0], np.float32)
    q = quantize_map(values)
    assert q.tolist() == [0, 51, 102, 153, 204, 255]
    back = dequantize_map(q)
    assert np.allclose(back, values, atol=1e-7)
    assert np.array_equal(dequantize_map(quantize_map(back)), back)  # idempotent
    with pytest.raises(ValueError):
        dequantize_map(values)


def test_map_snapshot_message_round_trip():
    channels = np.zeros((20, 30, 40), np.uint8)
    channels[0, 5, 6] = 255
    snap = MapSnapshot(
        seq=4,
        channels_u8=channels,
        resolution_m=0.05,
        origin_x_m=-1.0,
        origin_y_m=-0.5,
        pose=m.Pose2D(x_m=0.03, y_m=0.26, yaw_rad=0.3),
    )
    msg = snap.to_message(stamp_ns=123)
    again = MapSnapshot.from_message(codec.decode(codec.encode(msg)))
    assert np.array_equal(again.channels, snap.channels)
    assert (again.agent_row_f, again.agent_col_f) == pytest.approx((15.2, 20.6))
    assert (msg.agent_row, msg.agent_col) == (15, 20)
    bad = msg.model_copy(update={"channels": channels.astype(np.float32)})
    with pytest.raises(ValueError, match="uint8"):
        MapSnapshot.from_message(bad)


def test_goal_mask_is_the_target_cells_once_found_else_one_cell():
    channels = np.zeros((20, 10, 10), np.uint8)
    channels[ONLINE_CATEGORY_OFFSET + goal_index("bed"), 2:4, 5:7] = 255
    snap = MapSnapshot(
        seq=0,
        channels_u8=channels,
        resolution_m=0.05,
        origin_x_m=0,
        origin_y_m=0,
        pose=m.Pose2D(x_m=0.1, y_m=0.1, yaw_rad=0),
    )
    goal = m.LongTermGoal(
        row=2, col=5, x_m=0, y_m=0, source=m.GoalSource.TARGET, target="bed", target_found=True
    )
    assert goal_mask_for(goal, snap).sum() == 4
    frontier = goal.model_copy(update={"source": m.GoalSource.FRONTIER, "row": 7, "col": 1})
    mask = goal_mask_for(frontier, snap)
    assert mask.sum() == 1 and mask[7, 1]
    with pytest.raises(ValueError, match="outside"):
        goal_mask_for(frontier.model_copy(update={"row": 70}), snap)


def _msg(seq: int, stamp: int) -> SimpleNamespace:
    return SimpleNamespace(seq=seq, stamp_ns=stamp)


def test_seq_joiner_pairs_frames_and_tells_repeats_from_new_episodes():
    j = SeqJoiner(("a", "b"))
    assert j.add("a", _msg(0, 100)) is None
    event, parts = j.add("b", _msg(0, 100))
    assert event == JoinEvent.NEW_EPISODE and set(parts) == {"a", "b"}
    assert j.add("b", _msg(1, 200)) is None
    assert j.add("a", _msg(1, 200))[0] == JoinEvent.NEW
    j.add("a", _msg(1, 200))
    assert j.add("b", _msg(1, 200))[0] == JoinEvent.REPEAT  # a resent frame
    j.add("a", _msg(0, 300))
    assert j.add("b", _msg(0, 300))[0] == JoinEvent.NEW_EPISODE  # frame 0, new stamp
    j.add("a", _msg(5, 250))
    assert j.add("b", _msg(5, 250)) is None  # older than the episode that started at 300
    with pytest.raises(KeyError):
        j.add("c", _msg(0, 1))


def test_mapper_config_is_derived_identically_for_both_ways():
    a = mapper_config_for(math.radians(79.0), 0.88, 480)
    b = mapper_config_for(math.radians(79.0), 0.88, 480)
    assert a == b and a.hfov_deg == pytest.approx(79.0)


def test_agent_refuses_to_act_before_reset_and_unknown_targets():
    agent = ObjectNavAgent(AgentConfig())
    frame = Frame(
        seq=0,
        depth_m=np.zeros((120, 160), np.float32),
        pose=m.Pose2D(x_m=0, y_m=0, yaw_rad=0),
        hfov_rad=1.38,
        camera_height_m=0.88,
        truth_labels=np.zeros((120, 160), np.uint8),
    )
    with pytest.raises(RuntimeError):
        agent.act(frame)
    with pytest.raises(ValueError):
        agent.reset("unicorn")
    with pytest.raises(ValueError, match="known: fbe, random"):
        AgentConfig(method="teleport")
    with pytest.raises(ValueError, match="known: gt"):
        AgentConfig(segmenter="oracle")


def test_the_incremental_wire_map_equals_quantising_the_whole_map():
    import math as _math

    from lrognav.mapping.stage import MappingStage
    from lrognav.world.episodes import sample_episodes
    from lrognav.world.procedural import generate_house
    from lrognav.world.simulator import Simulator, SimulatorConfig

    house = generate_house(2)
    ep = sample_episodes(house, 1, seed=0)[0]
    stage = MappingStage(mapper_config_for(_math.radians(79.0), 0.88, 480))
    with Simulator(SimulatorConfig(width=160, height=120)) as sim:
        obs = sim.reset(house, ep)
        stage.reset(obs.odometry)
        for i in range(12):
            snap = stage.run(sim.frame(obs), obs.labels)
            assert np.array_equal(snap.channels_u8, quantize_map(stage.mapper.map))
            assert np.array_equal(snap.channels, dequantize_map(snap.channels_u8))
            assert not snap.channels.flags.writeable
            obs = sim.step((1, 2, 1, 3)[i % 4])


def test_a_method_that_reads_rooms_gets_the_gt_rooms_belief_of_each_frame(tmp_path):
    """In process, lrognav reads a room belief: the ``rooms`` backend's (gt: the simulator's true
    room through the confusion model) unless the caller gives one."""
    from lrognav.world.episodes import sample_episodes
    from lrognav.world.procedural import generate_house
    from lrognav.world.simulator import Simulator, SimulatorConfig
    from tests.onnx_models import write_model

    model = write_model(tmp_path / "l.onnx", "lrognav")
    agent = ObjectNavAgent(
        AgentConfig(
            method="lrognav",
            policy_settings={"model_path": str(model), "threads": 1},
            rooms_settings={"confusion_accuracy": 1.0},
        )
    )
    assert agent.config.reads_rooms and not AgentConfig().reads_rooms
    assert ObjectNavAgent(AgentConfig()).rooms is None
    seen: list[m.RoomBelief | None] = []
    select = agent.policy.select

    def spy(snapshot, target, belief):
        seen.append(belief)
        return select(snapshot, target, belief)

    agent.policy.select = spy
    house = generate_house(2)
    ep = sample_episodes(house, 1, seed=0)[0]
    with Simulator(SimulatorConfig(width=160, height=120)) as sim:
        obs = sim.reset(house, ep)
        agent.reset(ep.goal_category, 0)
        frames, truths = [], []
        for _ in range(3):
            frame = sim.frame(obs)
            frames.append(frame)
            truths.append(house.room_category_at(obs.pose.x_m, obs.pose.y_m))
            record = agent.act(frame)
            assert record.goal.method == "lrognav" and record.goal.fallback_reason is None
            obs = sim.step(record.action)
        given = m.RoomBelief(rooms=(m.RoomScore(room="kitchen", probability=1.0),))
        agent.act(sim.frame(obs), given)
    assert [f.truth_room for f in frames] == truths  # the room of the agent's true cell
    assert any(t >= 0 for t in truths)
    for frame, belief in zip(frames, seen, strict=False):
        if frame.truth_room >= 0:  # accuracy 1: the true room comes first
            assert belief.rooms[0].room == GIBSON_ROOMS[frame.truth_room]
        else:
            assert belief.rooms == ()
    assert seen[-1] is given


def test_services_do_not_import_the_in_process_agent():
    import ast
    from pathlib import Path

    root = Path(__file__).resolve().parents[1] / "services"
    offenders = []
    for path in sorted(root.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom):
                names = [node.module or ""] + [f"{node.module}.{a.name}" for a in node.names]
            elif isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            else:
                continue
            if any(n == "lrognav.agent" or n.startswith("lrognav.agent.") for n in names):
                offenders.append(str(path.relative_to(root)))
    assert offenders == []
