"""The learned-potential goal backends on real ONNX files: argmax of the fused potential off the
explored cells and the 1 m box, the target once mapped as FBE, FBE when the model is not there."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from lrognav import messages as m
from lrognav import stages
from lrognav.categories import (
    GIBSON_ROOMS,
    ONLINE_CATEGORY_OFFSET,
    ONLINE_EXPLORED,
    ONLINE_OBSTACLE,
    goal_index,
)
from lrognav.inference.rooms import belief_message, belief_pairs
from lrognav.mapping.snapshot import MapSnapshot, quantize_map
from lrognav.perception.rooms import build_ground_truth
from lrognav.planning.potential_policy import default_model_path
from lrognav.stages import DecisionOutcome, Frame, GroundTruthRoomSettings
from tests.onnx_models import SPEC, blank, peak, write_model

TARGET = "bed"
T = goal_index(TARGET)
N = 240  # the map is the crop: block (i, j) covers map rows 10i..10i+9, cols 10j..10j+9


def _channels(explored_box=(100, 140, 100, 140)) -> np.ndarray:
    channels = np.zeros((20, N, N), np.float32)
    r0, r1, c0, c1 = explored_box
    channels[ONLINE_EXPLORED, r0:r1, c0:c1] = 1.0
    channels[ONLINE_OBSTACLE, r0, c0:c1] = 1.0  # one wall: frontiers on the other three sides
    return channels


def _snapshot(channels: np.ndarray, seq: int = 0, row: float = 120.5, col: float = 120.5):
    return MapSnapshot(
        seq=seq,
        channels_u8=quantize_map(channels),
        resolution_m=SPEC.resolution_m,
        origin_x_m=0.0,
        origin_y_m=0.0,
        pose=m.Pose2D(x_m=col * 0.05, y_m=row * 0.05, yaw_rad=0.0),
    )


def _build(method: str, path, **settings):
    stage = stages.build("goal", method, {"model_path": str(path), **settings})
    stage.reset(TARGET, 0)
    return stage


def _cell_of_block(i: int, j: int) -> tuple[int, int]:
    return 10 * i, 10 * j  # the argmax of a block-constant map is its first cell


def test_poni_goes_to_the_argmax_of_half_object_half_area(tmp_path):
    values = {
        "object": peak("object", (2, 20), 0.9, channel=T),  # 0.45 fused
        "area": peak("area", (20, 3), 0.8),  # 0.40 fused
    }
    stage = _build("poni", write_model(tmp_path / "p.onnx", "poni", values))
    assert stage.fallback_reason is None
    decision = stage.select(_snapshot(_channels()), TARGET, None)
    assert (decision.goal_row, decision.goal_col) == _cell_of_block(2, 20)
    assert decision.source == m.GoalSource.PREDICTOR and not decision.target_found
    assert decision.goal_mask.sum() == 1 and decision.goal_mask[decision.goal_row, 200]
    assert decision.value_map.max() == pytest.approx(0.45)
    assert stage.potential_names == ("fused", "object", "area")
    assert stage.potentials.shape == (3, N, N)
    assert stage.potentials[1, 25, 205] == pytest.approx(0.9)
    assert stage.potentials[2, 205, 35] == pytest.approx(0.8)
    # another category's peak does not count
    values["object"] = peak("object", (2, 20), 0.9, channel=(T + 1) % 15)
    stage = _build("poni", write_model(tmp_path / "q.onnx", "poni", values))
    decision = stage.select(_snapshot(_channels()), TARGET, None)
    assert (decision.goal_row, decision.goal_col) == _cell_of_block(20, 3)


def test_explored_cells_and_the_one_metre_box_are_never_the_goal(tmp_path):
    obj = blank("object")
    obj[T, 12, 12] = 1.0  # the agent's own block (cells 120..129): inside the 1 m box
    obj[T, 11, 13] = 0.9  # explored
    obj[T, 3, 12] = 0.3  # unexplored, far: the goal
    stage = _build("poni", write_model(tmp_path / "p.onnx", "poni", {"object": obj}))
    channels = _channels(explored_box=(105, 140, 125, 140))  # covers block (11, 13)
    decision = stage.select(_snapshot(channels), TARGET, None)
    assert (decision.goal_row, decision.goal_col) == _cell_of_block(3, 12)
    fused = stage.potentials[0]
    assert fused[100:141, 100:141].max() == 0.0  # the (2 * 20 + 1)^2 box round cell (120, 120)
    assert fused[channels[ONLINE_EXPLORED] >= 0.5].max() == 0.0
    # The crop is centred on the agent: 40 cells further, the same blocks lie 40 cells further.
    stage.reset(TARGET)
    elsewhere = _snapshot(_channels((150, 170, 150, 170)), row=160.5, col=160.5)
    decision = stage.select(elsewhere, TARGET, None)
    assert (decision.goal_row, decision.goal_col) == (40 + 30, 40 + 120)


def test_lrognav_fuses_by_weight_and_maps_o2r_into_zero_one(tmp_path):
    values = {
        "object": peak("object", (2, 20), 0.9, channel=T),
        "area": peak("area", (20, 3), 0.6),
        "o2r": peak("o2r", (20, 20), 1.0, channel=T),  # (1 + 1) / 2 = 1 after mapping
    }
    path = write_model(tmp_path / "l.onnx", "lrognav", values)
    stage = _build("lrognav", path)
    decision = stage.select(_snapshot(_channels()), TARGET, None)
    assert (decision.goal_row, decision.goal_col) == _cell_of_block(20, 20)
    assert decision.value_map.max() == pytest.approx(1.0 / 3.0, abs=1e-6)
    assert stage.potential_names == ("fused", "object", "area", "o2r")
    o2r = stage.potentials[3]
    assert o2r.min() == 0.0 and o2r[205, 205] == pytest.approx(1.0)
    # weights pick the head
    stage = _build("lrognav", path, object_weight=1.0, area_weight=0.0, o2r_weight=0.0)
    decision = stage.select(_snapshot(_channels()), TARGET, None)
    assert (decision.goal_row, decision.goal_col) == _cell_of_block(2, 20)
    assert decision.value_map.max() == pytest.approx(0.9)


def test_uncertainty_fusion_trusts_the_confident_head(tmp_path):
    values = {
        "object": peak("object", (2, 20), 0.9, channel=T),
        "area": peak("area", (20, 3), 0.6),
        "o2r": blank("o2r", value=-1.0),
        "object_log_sigma": blank("object"),
        "area_log_sigma": blank("area"),
        "o2r_log_sigma": blank("area"),  # one channel: shared by every category
    }
    values["object_log_sigma"][T, 2, 20] = 8.0  # unsure of its peak
    path = write_model(tmp_path / "u.onnx", "lrognav", values)
    weighted = _build("lrognav", path)
    uncertain = _build("lrognav", path, fusion="uncertainty")
    snap = _snapshot(_channels())
    d = weighted.select(snap, TARGET, None)
    assert (d.goal_row, d.goal_col) == _cell_of_block(2, 20)  # 0.3 against 0.2
    d = uncertain.select(snap, TARGET, None)
    assert (d.goal_row, d.goal_col) == _cell_of_block(20, 3)
    assert uncertain.fusion.uncertainty


def test_uncertainty_without_log_sigma_outputs_fuses_by_weight(tmp_path, caplog):
    path = write_model(tmp_path / "l.onnx", "lrognav")
    with caplog.at_level(logging.WARNING):
        stage = _build("lrognav", path, fusion="uncertainty")
    assert not stage.fusion.uncertainty and stage.fallback_reason is None
    assert "no log_sigma output" in caplog.text


def test_once_the_target_is_mapped_it_goes_there_as_fbe_does(tmp_path):
    values = {"object": peak("object", (2, 20), 0.9, channel=T)}
    stage = _build("poni", write_model(tmp_path / "p.onnx", "poni", values))
    fbe = stages.build("goal", "fbe", {})
    fbe.reset(TARGET, 0)
    channels = _channels()
    channels[ONLINE_CATEGORY_OFFSET + T, 130:133, 110:113] = 1.0
    snap = _snapshot(channels)
    ours, theirs = stage.select(snap, TARGET, None), fbe.select(snap, TARGET, None)
    assert ours.target_found and ours.source == m.GoalSource.TARGET
    assert ours.outcome == DecisionOutcome.TARGET
    assert (ours.goal_row, ours.goal_col) == (theirs.goal_row, theirs.goal_col)
    assert np.array_equal(ours.goal_mask, theirs.goal_mask)
    assert stage.potentials is None  # the model did not run


def test_nothing_left_to_choose_takes_the_frontier_goal(tmp_path):
    stage = _build("poni", write_model(tmp_path / "z.onnx", "poni"))  # all-zero potentials
    fbe = stages.build("goal", "fbe", {})
    fbe.reset(TARGET, 0)
    snap = _snapshot(_channels())
    ours, theirs = stage.select(snap, TARGET, None), fbe.select(snap, TARGET, None)
    assert ours.source == m.GoalSource.FRONTIER and stage.fallback_reason is None
    assert (ours.goal_row, ours.goal_col) == (theirs.goal_row, theirs.goal_col)


def test_decide_every_steps_keeps_the_goal_between_decisions(tmp_path):
    values = {"object": peak("object", (2, 20), 0.9, channel=T)}
    stage = _build("poni", write_model(tmp_path / "p.onnx", "poni", values), decide_every_steps=3)
    outcomes = [stage.select(_snapshot(_channels(), seq=i), TARGET, None).outcome for i in range(4)]
    assert outcomes == [DecisionOutcome.NEW_GOAL, *[DecisionOutcome.KEPT] * 2, "new_goal"]


def test_a_missing_model_is_fbe_with_its_reason_said_once(tmp_path, caplog):
    path = tmp_path / "absent.onnx"
    with caplog.at_level(logging.WARNING):
        stage = _build("lrognav", path)
        fbe = stages.build("goal", "fbe", {})
        fbe.reset(TARGET, 0)
        for seq in range(3):
            snap = _snapshot(_channels(), seq=seq)
            ours, theirs = stage.select(snap, TARGET, None), fbe.select(snap, TARGET, None)
            assert (ours.goal_row, ours.goal_col, ours.source, ours.outcome) == (
                theirs.goal_row,
                theirs.goal_col,
                theirs.source,
                theirs.outcome,
            )
    assert "no such file" in stage.fallback_reason and str(path) in stage.fallback_reason
    warnings = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1 and "falls back to fbe" in warnings[0].getMessage()
    assert stage.map_channels(TARGET) == fbe.map_channels(TARGET)
    assert stage.potentials is None


def test_a_run_that_raises_falls_back_for_good(tmp_path, caplog):
    stage = _build("poni", write_model(tmp_path / "p.onnx", "poni"))

    def broken(_inputs):
        raise RuntimeError("device lost")

    stage.model.run = broken
    with caplog.at_level(logging.WARNING):
        first = stage.select(_snapshot(_channels(), seq=0), TARGET, None)
        stage.select(_snapshot(_channels(), seq=1), TARGET, None)
    assert first.source == m.GoalSource.FRONTIER
    assert stage.model is None and "device lost" in stage.fallback_reason
    assert caplog.text.count("falls back to fbe") == 1


def test_a_poni_model_cannot_serve_lrognav(tmp_path):
    stage = _build("lrognav", write_model(tmp_path / "p.onnx", "poni"))
    assert stage.model is None and "o2r" in stage.fallback_reason


def test_the_default_model_lives_in_models_dir():
    assert default_model_path("lrognav").name == "lrognav-tiny.onnx"
    assert default_model_path("poni").name == "poni.onnx"
    assert default_model_path("poni").parent.name == "models"


def test_the_room_belief_reaches_the_model_as_tokens(tmp_path):
    stage = _build("lrognav", write_model(tmp_path / "l.onnx", "lrognav"))
    seen = []
    run = stage.model.run

    def spy(inputs):
        seen.append((inputs.room_index.tolist(), inputs.room_weight.tolist()))
        return run(inputs)

    stage.model.run = spy
    belief = belief_message([(2, 0.7), (0, 0.2)])
    stage.select(_snapshot(_channels()), TARGET, belief)
    assert seen[0][0] == [2, 0, 19] and seen[0][1] == pytest.approx([0.7, 0.2, 0.0])
    assert belief_pairs(belief) == [(2, 0.7), (0, pytest.approx(0.2))]
    assert belief_pairs(None) == []


def test_a_model_reading_room_map_gets_each_cells_first_view_belief(tmp_path):
    inputs = ("map", "room_index", "room_weight", "target_index", "room_map")
    stage = _build("lrognav", write_model(tmp_path / "r.onnx", "lrognav", inputs=inputs))
    seen = []
    run = stage.model.run

    def spy(model_inputs):
        seen.append(model_inputs.room_map.copy())
        return run(model_inputs)

    stage.model.run = spy
    stage.select(_snapshot(_channels()), TARGET, belief_message([(2, 0.7), (0, 0.2)]))
    stage.select(_snapshot(_channels((100, 140, 100, 180)), 1), TARGET, belief_message([(5, 0.9)]))
    first, second = seen
    assert first.shape == (19, SPEC.input_size_cells, SPEC.input_size_cells)
    # blocks of 10 cells: the first box is blocks 10..13, the second view added 14..17
    assert first[2, 11, 11] == pytest.approx(0.7) and first[0, 11, 11] == pytest.approx(0.2)
    assert not first[:, :, 14:].any() and not first[:, :10].any()
    assert second[2, 11, 11] == pytest.approx(0.7) and second[5, 11, 11] == 0.0
    assert second[5, 11, 15] == pytest.approx(0.9) and second[2, 11, 15] == 0.0
    stage.reset(TARGET, 1)  # a new episode forgets the views
    seen.clear()
    stage.select(_snapshot(_channels()), TARGET, None)
    assert not seen[0].any()
    # a model without the input gets no room views kept
    plain = _build("lrognav", write_model(tmp_path / "p.onnx", "lrognav"))
    assert plain._room_views is None


def test_gt_rooms_report_the_true_room_through_the_confusion_model():
    rooms = build_ground_truth(GroundTruthRoomSettings(confusion_accuracy=1.0, seed=3))
    rooms.reset(0)
    belief = rooms.classify(Frame(seq=4, truth_room=5))
    assert belief.rooms[0].room == GIBSON_ROOMS[5] and belief.rooms[0].probability > 0.9
    assert belief.seq == 4 and belief.backend == "gt"
    assert rooms.classify(Frame(seq=5, truth_room=-1)).rooms == ()
    # seeded: the same episode draws the same beliefs
    a = build_ground_truth(GroundTruthRoomSettings(seed=1))
    b = build_ground_truth(GroundTruthRoomSettings(seed=1))
    a.reset(7), b.reset(7)
    assert a.classify(Frame(seq=0, truth_room=2)) == b.classify(Frame(seq=0, truth_room=2))


def _two_peaks(tmp_path):
    obj = blank("object")
    obj[T, 2, 20] = 0.9  # fused 0.45: the first goal, cell (20, 200)
    obj[T, 2, 21] = 0.85  # fused 0.425, just east of it
    return write_model(tmp_path / "two.onnx", "poni", {"object": obj})


def test_the_goal_stays_unless_a_new_one_beats_it_by_the_margin(tmp_path):
    path = _two_peaks(tmp_path)
    # 10 cells west the crop shifts with the agent: the 0.45 block now covers cols 190..199 and
    # the old goal (20, 200) lies in the 0.425 block, 6 % below the new argmax.
    moved = dict(row=120.5, col=110.5)
    stage = _build("poni", path)  # default margin 1: 0.45 <= 2 * 0.425, keep
    assert (stage.select(_snapshot(_channels()), TARGET, None).goal_col) == 200
    kept = stage.select(_snapshot(_channels(), seq=1, **moved), TARGET, None)
    assert (kept.goal_row, kept.goal_col) == (20, 200)
    assert kept.value_map[20, 200] == pytest.approx(0.425)
    plain = _build("poni", path, switch_margin=0.0)  # PONI's plain argmax follows the peak
    plain.select(_snapshot(_channels()), TARGET, None)
    switched = plain.select(_snapshot(_channels(), seq=1, **moved), TARGET, None)
    assert (switched.goal_row, switched.goal_col) == (20, 190)


def test_a_goal_reached_without_being_explored_is_never_chosen_again(tmp_path):
    stage = _build("poni", _two_peaks(tmp_path))
    assert stage.select(_snapshot(_channels()), TARGET, None).goal_col == 200
    # The agent stands 15 cells from the goal (inside the 1 m box), which is still unexplored.
    near = stage.select(_snapshot(_channels(), seq=1, row=35.5, col=200.5), TARGET, None)
    assert stage.blacklist == ((20, 200),)
    assert max(abs(near.goal_row - 35), abs(near.goal_col - 200)) > 20
    back = stage.select(_snapshot(_channels(), seq=2), TARGET, None)
    assert max(abs(back.goal_row - 20), abs(back.goal_col - 200)) > 10  # its 0.5 m are out
    assert back.value_map[10:31, 190:211].max() == 0.0
    stage.reset(TARGET)
    assert stage.blacklist == ()


def test_a_goal_the_agent_gets_no_nearer_to_is_given_up(tmp_path):
    stage = _build("poni", _two_peaks(tmp_path), give_up_steps=5)
    goals = [stage.select(_snapshot(_channels(), seq=i), TARGET, None) for i in range(7)]
    assert [(g.goal_row, g.goal_col) for g in goals[:5]] == [(20, 200)] * 5
    assert stage.blacklist == ((20, 200),)
    assert max(abs(goals[5].goal_row - 20), abs(goals[5].goal_col - 200)) > 10
    # progress resets the count: an agent walking towards the goal keeps it
    walker = _build("poni", _two_peaks(tmp_path), give_up_steps=5)
    rows = [120.5 - 8 * i for i in range(7)]  # 0.4 m nearer each step
    walked = [
        walker.select(_snapshot(_channels(), seq=i, row=r), TARGET, None)
        for i, r in enumerate(rows)
    ]
    assert walker.blacklist == ()
    assert all(g.value_map is not None for g in walked)


def test_commitment_settings_are_checked():
    with pytest.raises(ValueError, match="switch_margin"):
        stages.build("goal", "poni", {"switch_margin": -0.1})
    with pytest.raises(ValueError, match="give_up_steps"):
        stages.build("goal", "lrognav", {"give_up_steps": -1})


def test_goals_taking_turns_still_run_out(tmp_path):
    obj = blank("object")
    obj[T, 2, 20] = 0.9  # A: (20, 200)
    obj[T, 20, 2] = 0.85  # B: (200, 20)
    stage = _build(
        "poni", write_model(tmp_path / "ab.onnx", "poni", {"object": obj}), switch_margin=0.0,
        give_up_steps=3,
    )  # fmt: skip
    goals = []
    for i in range(10):
        channels = _channels()
        if i % 2:
            channels[ONLINE_EXPLORED, 20:30, 200:210] = 1.0  # A seen: B is the goal this step
        goals.append(stage.select(_snapshot(channels, seq=i), TARGET, None))
    cells = [(g.goal_row, g.goal_col) for g in goals]
    assert cells[:4] == [(20, 200), (200, 20), (20, 200), (200, 20)]
    # A was the goal on steps 0, 2, 4 (never nearer): it runs out although each turn was short
    assert (20, 200) in stage.blacklist
    assert (20, 200) not in cells[6:]


# ---- named policies (committed, paper) and the goal support --------------------------------
def test_policy_presets_and_explicit_knobs_override_them():
    committed = stages.PoniSettings()
    assert committed.policy == "committed"
    assert committed.commitment_values() == {
        "switch_margin": 1.0,
        "give_up_steps": 60,
        "blacklist_unexplored": True,
    }
    paper = stages.LrognavSettings(policy="paper")
    assert paper.commitment_values() == {
        "switch_margin": 0.0,
        "give_up_steps": 0,
        "blacklist_unexplored": False,
    }
    mixed = stages.PoniSettings(policy="paper", give_up_steps=30)
    assert mixed.commitment_values()["give_up_steps"] == 30
    assert mixed.commitment_values()["switch_margin"] == 0.0
    with pytest.raises(ValueError, match="policy must be one of"):
        stages.build("goal", "poni", {"policy": "greedy"})
    with pytest.raises(ValueError, match="goal_support"):
        stages.build("goal", "lrognav", {"goal_support": "everywhere"})


def test_the_paper_policy_takes_a_new_argmax_every_step(tmp_path):
    path = _two_peaks(tmp_path)
    moved = dict(row=120.5, col=110.5)  # see test_the_goal_stays_unless_...: 6 % better elsewhere
    paper = _build("poni", path, policy="paper")
    assert paper.select(_snapshot(_channels()), TARGET, None).goal_col == 200
    switched = paper.select(_snapshot(_channels(), seq=1, **moved), TARGET, None)
    assert (switched.goal_row, switched.goal_col) == (20, 190)
    # an explicit knob beats the preset: the paper policy with the committed margin keeps it
    held = _build("poni", path, policy="paper", switch_margin=1.0)
    held.select(_snapshot(_channels()), TARGET, None)
    kept = held.select(_snapshot(_channels(), seq=1, **moved), TARGET, None)
    assert (kept.goal_row, kept.goal_col) == (20, 200)


def test_the_paper_policy_blacklists_nothing(tmp_path):
    path = _two_peaks(tmp_path)
    for settings, blacklist in (
        ({"policy": "paper"}, ()),
        ({"policy": "paper", "blacklist_unexplored": True}, ((20, 200),)),
        ({"policy": "paper", "give_up_steps": 0}, ()),
    ):
        stage = _build("poni", path, **settings)
        assert stage.select(_snapshot(_channels()), TARGET, None).goal_col == 200
        # inside the 1 m box of the unexplored goal (committed: blacklisted, see above)
        stage.select(_snapshot(_channels(), seq=1, row=35.5, col=200.5), TARGET, None)
        assert stage.blacklist == blacklist, settings
    # never given up either: 70 steps without progress keep the same goal
    stage = _build("poni", path, policy="paper")
    goals = {stage.select(_snapshot(_channels(), seq=i), TARGET, None).goal_col for i in range(70)}
    assert goals == {200} and stage.blacklist == ()


def _near_frontier(cell: tuple[int, int], channels: np.ndarray, cells: int = 3) -> bool:
    """Whether ``cell`` lies within ``cells`` (Chebyshev) of a free explored cell with an
    unexplored 4-neighbour (computed here cell by cell, not by the policy's code)."""
    explored = channels[ONLINE_EXPLORED] >= 0.5
    free = explored & (channels[ONLINE_OBSTACLE] < 0.5)
    r, c = cell
    for i in range(max(r - cells, 0), min(r + cells + 1, N)):
        for j in range(max(c - cells, 0), min(c + cells + 1, N)):
            if not free[i, j]:
                continue
            for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1)):
                a, b = i + di, j + dj
                if 0 <= a < N and 0 <= b < N and not explored[a, b]:
                    return True
    return False


def test_frontier_support_never_picks_a_cell_away_from_a_frontier(tmp_path):
    # lrognav with a zero O2R everywhere: every unexplored cell gets (0 + 1) / 2 / 3 = 0.167.
    obj = blank("object")
    obj[T, 2, 20] = 0.6  # far from the explored box: fused 0.367, the plain argmax
    obj[T, 14, 12] = 0.3  # rows 140..149, just below the box's frontier row 139: fused 0.267
    values = {"object": obj, "o2r": blank("o2r")}
    path = write_model(tmp_path / "f.onnx", "lrognav", values)
    channels = _channels()
    plain = _build("lrognav", path).select(_snapshot(channels), TARGET, None)
    assert (plain.goal_row, plain.goal_col) == (20, 200)
    assert not _near_frontier((plain.goal_row, plain.goal_col), channels)
    stage = _build("lrognav", path, goal_support="frontier")
    decision = stage.select(_snapshot(channels), TARGET, None)
    assert decision.source == m.GoalSource.PREDICTOR
    # row 140 is the last of the agent's 1 m box (rows 100..140): the first cell left is below
    assert (decision.goal_row, decision.goal_col) == (141, 120)
    # every cell left above 0 for the argmax lies on the frontier support, unexplored
    rows, cols = np.nonzero(decision.value_map > 0)
    assert len(rows) > 0
    assert not (channels[ONLINE_EXPLORED][rows, cols] >= 0.5).any()
    for cell in list(zip(rows.tolist(), cols.tolist(), strict=True))[::7]:
        assert _near_frontier(cell, channels), cell
    # the background's 0.167 is gone wherever no frontier is near
    assert decision.value_map[:90].max() == 0.0
