"""The SemExp local planner on hand-made maps, with real scikit-fmm."""

from __future__ import annotations

import math

import numpy as np
import pytest
import skimage.morphology

from lrognav.mapping.snapshot import GridPose
from lrognav.messages import DiscreteAction
from lrognav.planning import (
    FieldSource,
    LocalPlanner,
    MotionOutcome,
    PlannerConfig,
    PlanStatus,
    dilate,
    disk,
    traversible_map,
)
from tests.planning.maps import box_walls, empty, random_rectangles, run_episode, step_agent

FORWARD = DiscreteAction.MOVE_FORWARD


def single(shape: tuple[int, int], row: int, col: int) -> np.ndarray:
    goal = np.zeros(shape, dtype=bool)
    goal[row, col] = True
    return goal


def decision(step) -> tuple:
    """The fields that must not depend on how the distance field was computed."""
    return (step.action, step.stg_row, step.stg_col, step.replan, step.status, step.distance_m)


# ---- building blocks ----------------------------------------------------------------------


@pytest.mark.parametrize("radius", [0, 1, 3, 10])
def test_disk_and_dilation_match_skimage(radius: int) -> None:
    assert np.array_equal(disk(radius), skimage.morphology.disk(radius))
    mask = np.random.default_rng(radius).random((50, 60)) > 0.97
    mask[0, 0] = mask[-1, -1] = True  # the edges count as empty, as in skimage
    expected = skimage.morphology.dilation(mask, skimage.morphology.disk(radius))
    assert np.array_equal(dilate(mask, radius), expected)


def test_traversible_rules() -> None:
    obstacle = empty(30)
    obstacle[10, 10] = 0.6  # rint -> 1: an obstacle
    obstacle[20, 20] = 0.5  # rint -> 0 (round half to even), as SemExp's np.rint
    collision = np.zeros((30, 30), dtype=bool)
    collision[25, 5] = True
    visited = np.zeros((30, 30), dtype=bool)
    visited[10, 13] = True  # inside the dilated obstacle, but the agent stood there
    trav = traversible_map(obstacle, collision=collision, visited=visited, agent_cell=(12, 10))
    assert not trav[10, 7] and not trav[7, 10] and trav[10, 6]  # disk(3) dilation
    assert trav[20, 20]
    assert not trav[25, 5]
    assert trav[10, 13]
    assert trav[11:14, 9:12].all()  # the 3 x 3 block around the agent is freed
    assert not trav[10, 10]  # just outside that block


# ---- decisions ----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("yaw_deg", "goal_rc", "expected"),
    [
        (0.0, (50, 90), DiscreteAction.MOVE_FORWARD),  # facing +x (east), goal east
        (90.0, (50, 90), DiscreteAction.TURN_RIGHT),  # facing +y (north), goal east: clockwise
        (0.0, (90, 50), DiscreteAction.TURN_LEFT),  # facing east, goal +y (north): CCW
        (0.0, (10, 50), DiscreteAction.TURN_RIGHT),  # facing east, goal -y (south)
        (180.0, (50, 10), DiscreteAction.MOVE_FORWARD),  # facing -x, goal west
        (-170.0, (50, 10), DiscreteAction.MOVE_FORWARD),  # 10 deg off: within +-15 deg
        (20.0, (50, 90), DiscreteAction.TURN_RIGHT),  # 20 deg left of the goal: turn right
        (-20.0, (50, 90), DiscreteAction.TURN_LEFT),
    ],
)
def test_turn_direction_in_our_frame(
    yaw_deg: float, goal_rc: tuple[int, int], expected: DiscreteAction
) -> None:
    obstacle = empty(100)
    step = LocalPlanner().plan(
        obstacle, single(obstacle.shape, *goal_rc), 50.5, 50.5, math.radians(yaw_deg), False
    )
    assert step.action == expected
    assert step.status == PlanStatus.FOLLOWING


def test_turning_right_in_the_sim_convention_reduces_the_error() -> None:
    # TURN_RIGHT subtracts 30 deg from yaw (the sim's motion model); the goal must get closer to
    # straight ahead after following the planner's turns.
    obstacle = empty(100)
    goal = single(obstacle.shape, 50, 95)
    planner = LocalPlanner()
    pose = GridPose(50.5, 50.5, math.radians(150.0))
    for _ in range(6):
        step = planner.plan(obstacle, goal, *pose, False)
        if step.action == FORWARD:
            break
        pose = step_agent(obstacle, pose, step.action)
    assert step.action == FORWARD
    assert abs(math.remainder(pose.yaw_rad, 2 * math.pi)) <= math.radians(15.0)


@pytest.mark.parametrize("goal_rc", [(50, 95), (95, 95), (5, 20), (95, 50)])
def test_short_term_goal_on_the_ring(goal_rc: tuple[int, int]) -> None:
    obstacle = empty(100)
    step = LocalPlanner().plan(obstacle, single(obstacle.shape, *goal_rc), 50.3, 50.8, 0.0, False)
    # SemExp's ring is measured from the agent cell's corner: cell centres at (i + 0.5).
    d2 = (step.stg_row + 0.5 - 50) ** 2 + (step.stg_col + 0.5 - 50) ** 2
    assert 16 < d2 <= 25
    assert not step.replan
    bearing = math.atan2(goal_rc[0] - 50, goal_rc[1] - 50)
    stg_bearing = math.atan2(step.stg_row + 0.5 - 50, step.stg_col + 0.5 - 50)
    assert abs(math.remainder(bearing - stg_bearing, 2 * math.pi)) < math.radians(25)


def test_stop_needs_found_goal_and_25_cm() -> None:
    obstacle = empty(100)
    goal = single(obstacle.shape, 50, 70)
    planner = LocalPlanner()
    # 14 cells from the goal cell: 4 cells (20 cm) from the 10-cell dilated goal.
    near = planner.plan(obstacle, goal, 50.5, 56.5, 0.0, True)
    assert near.action == DiscreteAction.STOP and near.stop
    assert near.status == PlanStatus.AT_GOAL and near.distance_m < 0.25
    not_seen = planner.plan(obstacle, goal, 50.5, 56.5, 0.0, False)
    assert not_seen.action != DiscreteAction.STOP and not not_seen.stop
    assert not_seen.status == PlanStatus.AT_GOAL
    # 17 cells away: 7 cells (35 cm) from the dilated goal, no stop even with the target seen.
    far = planner.plan(obstacle, goal, 50.5, 53.5, 0.0, True)
    assert far.action == FORWARD and far.status == PlanStatus.FOLLOWING
    assert far.distance_m > 0.25


def test_no_path_when_the_goal_is_enclosed() -> None:
    obstacle = empty(120)
    box_walls(obstacle, 70, 110, 70, 110, t=3)
    goal = single(obstacle.shape, 90, 90)
    windowed = LocalPlanner()
    reference = LocalPlanner(PlannerConfig(windowed=False))
    for yaw in (0.0, 2.0):
        step = windowed.plan(obstacle, goal, 30.5, 30.5, yaw, True)
        assert step.status == PlanStatus.NO_PATH
        assert math.isinf(step.distance_m)
        assert step.action != DiscreteAction.STOP and step.replan
        assert step.field_source == FieldSource.CONNECTIVITY and step.fmm_runs == 0
        assert decision(step) == decision(reference.plan(obstacle, goal, 30.5, 30.5, yaw, True))
    # SemExp's fallback short-term goal: the first ring cell in raster order (towards -row).
    assert (step.stg_row, step.stg_col) == (30 - 5, 30 - 2)


def test_windowed_planner_equals_full_fmm_on_random_maps() -> None:
    rng = np.random.default_rng(11)
    n = 240
    compared = no_path = marched_less = 0
    for _ in range(6):
        obstacle = random_rectangles(rng, n, 40, 40)
        windowed, reference = LocalPlanner(), LocalPlanner(PlannerConfig(windowed=False))
        goal = np.zeros((n, n), dtype=bool)
        goal[tuple(rng.integers(0, n, 2))] = True
        if rng.random() < 0.5:  # a target made of several instances
            goal[tuple(rng.integers(0, n, 2))] = True
        row, col = rng.uniform(0, n, 2)
        yaw = rng.uniform(-math.pi, math.pi)
        for t in range(12):
            if t == 6:  # the map changes under the agent's feet
                obstacle = obstacle.copy()
                r, c = rng.integers(0, n, 2)
                obstacle[r : r + 30, c : c + 5] = 1
            a = windowed.plan(obstacle, goal, row, col, yaw, True)
            b = reference.plan(obstacle, goal, row, col, yaw, True)
            assert decision(a) == decision(b), (t, a, b)
            compared += 1
            no_path += a.status == PlanStatus.NO_PATH
            marched_less += a.fmm_cells < b.fmm_cells
            if a.stop:
                break
            pose = step_agent(obstacle, GridPose(row, col, yaw), a.action)
            windowed.observe_motion(GridPose(row, col, yaw), pose, a.action)
            reference.observe_motion(GridPose(row, col, yaw), pose, a.action)
            row, col, yaw = pose
    assert compared > 40
    assert marched_less > compared // 2  # the window is not the whole map most of the time


def test_field_is_reused_while_the_map_changes_only_beyond_the_agent() -> None:
    obstacle = empty(200)
    obstacle[50:150, 100:104] = 1
    goal = single(obstacle.shape, 100, 180)
    planner = LocalPlanner()
    reference = LocalPlanner(PlannerConfig(windowed=False))
    first = planner.plan(obstacle, goal, 100.5, 20.5, 0.0, False)
    again = planner.plan(obstacle, goal, 100.5, 20.5, math.radians(30), False)  # turned in place
    assert first.field_source == FieldSource.MARCHED and first.fmm_runs >= 1
    assert again.field_source == FieldSource.REUSED and again.fmm_runs == 0
    assert again.distance_m == first.distance_m
    # a cell seen behind the agent (farther from the goal than the agent): no march needed
    behind = obstacle.copy()
    behind[100, 3] = 1
    step = planner.plan(behind, goal, 100.5, 20.5, 0.0, False)
    assert step.field_source == FieldSource.REUSED
    assert decision(step) == decision(reference.plan(behind, goal, 100.5, 20.5, 0.0, False))
    # a wall seen between the agent and the goal: the field is marched again
    ahead = behind.copy()
    ahead[90:110, 150:152] = 1
    step = planner.plan(ahead, goal, 100.5, 20.5, 0.0, False)
    assert step.field_source == FieldSource.MARCHED
    assert decision(step) == decision(reference.plan(ahead, goal, 100.5, 20.5, 0.0, False))


def test_reused_fields_on_maps_that_change_every_step_equal_full_fmm() -> None:
    """Mapping-like changes each step (cells opened and closed anywhere, the agent moving):
    the planner that reuses its field where it is still exact decides as SemExp's full march."""
    rng = np.random.default_rng(23)
    n = 160
    compared = reused_after_change = 0
    for _ in range(4):
        obstacle = random_rectangles(rng, n, 30, 30)
        reusing, reference = LocalPlanner(), LocalPlanner(PlannerConfig(windowed=False))
        goal = single((n, n), *rng.integers(20, n - 20, 2))
        row, col = rng.uniform(20, n - 20, 2)
        yaw = rng.uniform(-math.pi, math.pi)
        for _ in range(30):
            changed = rng.random() < 0.7
            if changed:
                obstacle = obstacle.copy()
                r, c = rng.integers(0, n - 4, 2)
                obstacle[r : r + 4, c : c + 4] = float(rng.random() < 0.6)
            a = reusing.plan(obstacle, goal, row, col, yaw, True)
            b = reference.plan(obstacle, goal, row, col, yaw, True)
            assert decision(a) == decision(b), (a, b)
            compared += 1
            reused_after_change += changed and a.field_source == FieldSource.REUSED
            if a.stop:
                break
            pose = step_agent(obstacle, GridPose(row, col, yaw), a.action)
            reusing.observe_motion(GridPose(row, col, yaw), pose, a.action)
            reference.observe_motion(GridPose(row, col, yaw), pose, a.action)
            row, col, yaw = pose
    assert compared > 60
    assert reused_after_change > 10  # the changed-map reuse did happen


# ---- collisions ---------------------------------------------------------------------------


def test_blocked_forward_marks_the_cells_ahead() -> None:
    obstacle = empty(200)
    goal = single(obstacle.shape, 100, 180)
    planner = LocalPlanner()
    pose = GridPose(100.5, 100.5, 0.0)
    before = planner.plan(obstacle, goal, *pose, False)
    # SemExp's ring is centred on the cell's corner: straight east is 4 cells ahead
    assert (before.stg_row, before.stg_col) == (100, 104)
    assert planner.observe_motion(pose, pose, FORWARD) == MotionOutcome.COLLIDED
    marked = {tuple(rc) for rc in np.argwhere(planner.collision_map)}
    # 2 long from 4 cells ahead; no motion at all counts as stuck, so the width is 1 + 2
    assert marked == {(r, c) for r in (99, 100, 101) for c in (104, 105)}
    after = planner.plan(obstacle, goal, *pose, False)
    assert not planner.collision_map[after.stg_row, after.stg_col]
    assert (after.stg_row, after.stg_col) != (100, 104)


def test_collision_patch_grows_while_stuck() -> None:
    obstacle = empty(200)
    planner = LocalPlanner()
    planner.plan(obstacle, single(obstacle.shape, 100, 180), 100.5, 100.5, 0.0, False)
    pose = GridPose(100.5, 100.5, 0.0)
    planner.observe_motion(pose, pose, FORWARD)  # width 1 -> 3
    assert planner.collision_map[99:102, 104:106].sum() == 2 + 4
    planner.observe_motion(pose, pose, FORWARD)  # width 5
    assert planner.collision_map[98:103, 104:106].all()
    planner.clear_collisions()
    planner.observe_motion(pose, pose, FORWARD)  # width would be 7: 4 long from 3 ahead, 5 wide
    assert {tuple(rc) for rc in np.argwhere(planner.collision_map)} == {
        (r, c) for r in range(98, 103) for c in range(103, 107)
    }
    # a real move resets the width; turns are not collisions
    moved = GridPose(100.5, 105.5, 0.0)
    assert planner.observe_motion(pose, moved, FORWARD) == MotionOutcome.MOVED
    assert planner.observe_motion(pose, pose, DiscreteAction.TURN_LEFT) == (
        MotionOutcome.NOT_FORWARD
    )
    planner.clear_collisions()
    planner.observe_motion(pose, pose, FORWARD)  # width back to 1 + 2 = 3
    assert planner.collision_map.sum() == 3 * 2


def test_partial_move_is_a_collision_without_growing() -> None:
    obstacle = empty(200)
    planner = LocalPlanner()
    planner.plan(obstacle, single(obstacle.shape, 100, 180), 100.5, 100.5, 0.0, False)
    slid = GridPose(100.5, 102.5, 0.0)  # 10 cm < 20 cm: collided, but moved > 5 cm
    assert planner.observe_motion(GridPose(100.5, 100.5, 0.0), slid, FORWARD) == (
        MotionOutcome.COLLIDED
    )
    assert planner.collision_map.sum() == 2  # width stayed 1


# ---- closed loop --------------------------------------------------------------------------


def wall_map() -> tuple[np.ndarray, np.ndarray, GridPose]:
    obstacle = empty(100)
    box_walls(obstacle, 0, 100, 0, 100, t=2)
    obstacle[48:53, 0:75] = 1  # a wall between start and goal, open on the east side
    return obstacle, single(obstacle.shape, 80, 50), GridPose(20.5, 50.5, 0.0)


def test_reaches_a_goal_behind_a_wall_and_stops() -> None:
    obstacle, goal, start = wall_map()
    poses, steps = run_episode(
        LocalPlanner(), obstacle, goal, start, found_goal=True, max_steps=120
    )
    assert steps[-1].stop, f"no STOP within {len(steps)} steps"
    assert steps[-1].distance_m < 0.25
    end = poses[-1]
    assert math.hypot(end.row - 80, end.col - 50) * 0.05 <= 0.5 + 0.25 + 0.05
    assert all(not s.stop for s in steps[:-1])
    assert all(s.status != PlanStatus.NO_PATH for s in steps)
    assert min(p.row for p in poses) >= 2  # never left the room
    assert any(p.col >= 75 for p in poses)  # went around the wall's open end


def test_never_stops_without_found_goal() -> None:
    obstacle, goal, start = wall_map()
    poses, steps = run_episode(
        LocalPlanner(), obstacle, goal, start, found_goal=False, max_steps=150
    )
    assert len(steps) == 150
    assert not any(s.stop or s.action == DiscreteAction.STOP for s in steps)
    assert any(s.status == PlanStatus.AT_GOAL for s in steps)  # it got there all the same


# ---- errors -------------------------------------------------------------------------------


def test_errors_name_the_problem() -> None:
    planner = LocalPlanner()
    obstacle = empty(50)
    with pytest.raises(RuntimeError, match="plan"):
        planner.observe_motion((1, 1, 0), (1, 1, 0), FORWARD)
    with pytest.raises(ValueError, match="no cells"):
        planner.plan(obstacle, np.zeros((50, 50), bool), 10, 10, 0, False)
    with pytest.raises(ValueError, match="differs"):
        planner.plan(obstacle, np.ones((40, 50), bool), 10, 10, 0, False)
    with pytest.raises(ValueError, match="finite"):
        planner.plan(obstacle, single((50, 50), 5, 5), math.nan, 10, 0, False)
    planner.plan(obstacle, single((50, 50), 5, 5), 10, 10, 0, False)
    with pytest.raises(ValueError, match="reset"):
        planner.plan(empty(60), single((60, 60), 5, 5), 10, 10, 0, False)
    planner.reset()
    planner.plan(empty(60), single((60, 60), 5, 5), 10, 10, 0, False)


# ---- loops (issue 25) -----------------------------------------------------------------------


def test_unreachable_goal_detours_to_the_nearest_reachable_frontier() -> None:
    obstacle = empty(120)
    box_walls(obstacle, 70, 110, 70, 110, t=3)
    goal = single(obstacle.shape, 90, 90)  # sealed in: no path
    explored = np.zeros_like(obstacle)
    explored[10:60, 10:60] = 1.0  # the agent's room is known; its east edge is a frontier
    planner = LocalPlanner()
    step = planner.plan(obstacle, goal, 30.5, 30.5, 0.0, True, explored=explored)
    assert step.status == PlanStatus.DETOUR
    assert math.isfinite(step.distance_m)
    # towards the frontier, never a stop on the way although the target was seen
    assert step.action != DiscreteAction.STOP
    assert step.distance_m > 0
    # without the explored channel, or with detour off: SemExp's NO_PATH fallback, unchanged
    for other, kwargs in ((LocalPlanner(), {}), (LocalPlanner(PlannerConfig(detour=False)), {})):
        kwargs["explored"] = explored if other.config.detour is False else None
        plain = other.plan(obstacle, goal, 30.5, 30.5, 0.0, True, **kwargs)
        assert plain.status == PlanStatus.NO_PATH
        assert (plain.stg_row, plain.stg_col) == (30 - 5, 30 - 2)


def test_a_frontier_within_reach_of_the_agent_is_no_detour() -> None:
    obstacle = empty(120)
    box_walls(obstacle, 70, 110, 70, 110, t=3)
    goal = single(obstacle.shape, 90, 90)
    explored = np.zeros_like(obstacle)
    explored[25:37, 25:37] = 1.0  # every frontier cell within 0.75 m of the agent
    step = LocalPlanner().plan(obstacle, goal, 30.5, 30.5, 0.0, False, explored=explored)
    assert step.status == PlanStatus.NO_PATH
    # boxed in: it turns in place instead of driving into what cuts it off
    assert step.action == DiscreteAction.TURN_LEFT


def test_stuck_forwards_keep_the_goal_region_to_traversible_cells() -> None:
    # The goal region (the goal dilated by 50 cm) starts 4 cells ahead of the agent, where its
    # blocked forward steps mark collision cells. SemExp marches goal cells even when blocked, so
    # its short-term goal stays on them and the agent pushes into the same cells again.
    obstacle = empty(200)
    goal = single(obstacle.shape, 100, 114)
    pose = GridPose(100.5, 100.5, 0.0)
    semexp = LocalPlanner(PlannerConfig(stuck_collisions=0))
    planner = LocalPlanner()
    for p in (semexp, planner):
        # within 25 cm of the region, but the target is not seen: no stop, straight on
        assert p.plan(obstacle, goal, *pose, False).action == FORWARD
    for _ in range(3):  # three blocked forward steps; turns between them do not count
        for p in (semexp, planner):
            p.observe_motion(pose, pose, FORWARD)
            p.observe_motion(pose, pose, DiscreteAction.TURN_LEFT)
    stuck = semexp.plan(obstacle, goal, *pose, False)
    repaired = planner.plan(obstacle, goal, *pose, False)
    trav = traversible_map(obstacle, collision=planner.collision_map, agent_cell=(100, 100))
    assert stuck.status == repaired.status == PlanStatus.FOLLOWING
    assert not trav[stuck.stg_row, stuck.stg_col]
    assert trav[repaired.stg_row, repaired.stg_col]
    # two stuck steps are not enough
    early = LocalPlanner()
    early.plan(obstacle, goal, *pose, False)
    for _ in range(2):
        early.observe_motion(pose, pose, FORWARD)
    assert early.plan(obstacle, goal, *pose, False).stg_col == stuck.stg_col
    # a forward step that moves ends it
    planner.observe_motion(pose, GridPose(100.5, 95.5, 0.0), FORWARD)
    assert planner._stuck_forwards == 0


def test_checkpoint_restores_the_stuck_count() -> None:
    obstacle = empty(100)
    planner = LocalPlanner()
    planner.plan(obstacle, single(obstacle.shape, 50, 90), 50.5, 50.5, 0.0, False)
    state = planner.checkpoint()
    pose = GridPose(50.5, 50.5, 0.0)
    planner.observe_motion(pose, pose, FORWARD)
    assert planner._stuck_forwards == 1
    planner.restore(state)
    assert planner._stuck_forwards == 0
