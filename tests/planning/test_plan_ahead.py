"""Planning ahead in process: a frame planned with the previous frame's goal before its own
comes gives, hit or miss, the step and planner state of planning after the goal (a reference
PlanningStage fed the same maps and goals)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lrognav import messages as m
from lrognav.categories import ONLINE_EXPLORED, ONLINE_OBSTACLE
from lrognav.mapping.snapshot import MapSnapshot
from lrognav.planning.stage import PlanAhead, PlanningStage, goal_channels

N = 100
RES = 0.05
MAP_STAMP = 777


def _snapshot(seq: int, x_m: float, yaw_rad: float = 0.0) -> MapSnapshot:
    u8 = np.zeros((20, N, N), np.uint8)
    u8[ONLINE_OBSTACLE, [0, -1], :] = 255
    u8[ONLINE_OBSTACLE, :, [0, -1]] = 255
    u8[ONLINE_EXPLORED] = 255
    return MapSnapshot(
        seq=seq,
        channels_u8=u8,
        resolution_m=RES,
        origin_x_m=0.0,
        origin_y_m=0.0,
        pose=m.Pose2D(x_m=x_m, y_m=2.5, yaw_rad=yaw_rad),
    )


def _goal(seq: int, row: int, col: int) -> m.LongTermGoal:
    return m.LongTermGoal(
        stamp_ns=1000 + seq,
        seq=seq,
        row=row,
        col=col,
        x_m=0.0,
        y_m=0.0,
        source=m.GoalSource.FRONTIER,
        target="chair",
    )


def _same_state(a: PlanningStage, b: PlanningStage) -> bool:
    return (
        (a.planner.collision_map == b.planner.collision_map).all()
        and (a.planner.visited_map == b.planner.visited_map).all()
        and a.checkpoint()[1:] == b.checkpoint()[1:]
    )


def _never() -> MapSnapshot:
    raise AssertionError("a hit plans nothing")


def test_a_hit_takes_the_guess_and_a_miss_plans_as_if_no_guess_ran():
    ahead, reference = PlanAhead(), PlanningStage()
    east, west = (50, 90), (50, 5)
    # Frame 3 is guessed as a forward step with the old goal and then told to turn back: undoing
    # the guess must also undo its motion (else the next run reads a forward step that did not
    # move as a bump).
    cells = [east, east, east, west, west, west]
    x_m, yaw, actions = 1.0, 0.0, []
    for seq, cell in enumerate(cells):
        frame, snap, goal = (seq, 1000 + seq), _snapshot(seq, x_m, yaw), _goal(seq, *cell)
        if seq > 0:
            guess_goal = ahead.goal_ahead(frame, MAP_STAMP)
            assert guess_goal is not None and guess_goal.col == cells[seq - 1][1]
            ahead.plan_ahead(frame, snap, guess_goal)
            assert ahead.guess is not None and ahead.guess.frame == frame
        hit = seq > 0 and cells[seq - 1] == cell
        planned = ahead.plan(
            frame,
            goal,
            _never if hit else lambda s=snap: s,
            new_episode=seq == 0,
            map_stamp_ns=MAP_STAMP,
        )
        assert planned is not None and ahead.guess is None
        expected = reference.run(snap, goal)
        assert planned[0] is snap and planned[1].action == expected.action, seq
        assert _same_state(ahead.stage, reference), seq
        actions.append(expected.action)
        # the agent moves as told: 0.25 m forward, 30 degree turns
        if expected.action == m.DiscreteAction.MOVE_FORWARD:
            x_m += 0.25 * math.cos(yaw)
        elif expected.action != m.DiscreteAction.STOP:
            yaw += math.radians(30.0 if expected.action == m.DiscreteAction.TURN_LEFT else -30.0)
    assert actions[:3] == [m.DiscreteAction.MOVE_FORWARD] * 3 and actions[3] != actions[2]
    assert ahead.guesses == {"hit": 4, "miss": 1}
    assert not reference.planner.collision_map.any()


def test_only_the_next_frame_of_the_same_map_is_planned_ahead():
    ahead = PlanAhead()
    assert ahead.goal_ahead((1, 1001), MAP_STAMP) is None  # nothing planned yet
    goal = _goal(0, 50, 90)
    ahead.plan((0, 1000), goal, lambda: _snapshot(0, 2.5), new_episode=True, map_stamp_ns=None)
    assert ahead.goal_ahead((1, 1001), MAP_STAMP) is None  # a whole map: no guesses
    ahead.plan((0, 1000), goal, lambda: _snapshot(0, 2.5), map_stamp_ns=MAP_STAMP)
    assert ahead.goal_ahead((1, 1001), MAP_STAMP) is goal
    assert ahead.goal_ahead((2, 1002), MAP_STAMP) is None  # not the next frame
    assert ahead.goal_ahead((1, 1000), MAP_STAMP) is None  # not a newer capture
    assert ahead.goal_ahead((1, 1001), MAP_STAMP + 1) is None  # another map (a new episode)
    ahead.plan_ahead((1, 1001), _snapshot(1, 2.5), goal)
    assert ahead.goal_ahead((1, 1001), MAP_STAMP) is None  # a guess is pending


def test_a_goal_that_does_not_fit_the_map_guesses_nothing_and_changes_nothing():
    ahead, reference = PlanAhead(), PlanningStage()
    goal = _goal(0, 50, 90)
    ahead.plan((0, 1000), goal, lambda: _snapshot(0, 2.5), new_episode=True, map_stamp_ns=1)
    reference.run(_snapshot(0, 2.5), goal)
    ahead.plan_ahead((1, 1001), _snapshot(1, 2.5), _goal(0, 500, 90))  # outside the map
    assert ahead.guess is None
    assert _same_state(ahead.stage, reference)


def test_a_map_that_moved_past_its_frame_plans_nothing():
    ahead = PlanAhead()
    goal = _goal(0, 50, 90)
    assert ahead.plan((0, 1000), goal, lambda: None, new_episode=True, map_stamp_ns=1) is None
    assert ahead.last is None and ahead.goal_ahead((1, 1001), 1) is None


def test_velocity_control_skips_the_collision_check_of_every_run():
    ahead = PlanAhead(reset_motion=True)
    goal = _goal(0, 50, 90)
    for seq in range(3):
        frame = (seq, 1000 + seq)
        if seq:
            ahead.plan_ahead(frame, _snapshot(seq, 2.5), ahead.goal_ahead(frame, 1))
        ahead.plan(
            frame, goal, lambda s=seq: _snapshot(s, 2.5), new_episode=not seq, map_stamp_ns=1
        )
    assert not ahead.stage.planner.collision_map.any()


def test_the_planner_reads_the_channels_the_map_policies_read():
    from lrognav.planning.goal_backends import build_frontier
    from lrognav.stages import FrontierSettings

    assert build_frontier(FrontierSettings()).map_channels("bed") == goal_channels("bed")
    with pytest.raises(ValueError, match="unknown goal category"):
        goal_channels("unicorn")
