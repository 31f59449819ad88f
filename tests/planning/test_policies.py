"""Goal policies on hand-made online maps: FBE, its switch to the target, the random baseline."""

from __future__ import annotations

import numpy as np
import pytest

from lrognav.categories import ONLINE_CATEGORY_OFFSET, object_index
from lrognav.messages import GoalSource
from lrognav.planning import (
    FrontierPolicy,
    FrontierPolicyConfig,
    MapPolicy,
    RandomPolicy,
    RandomPolicyConfig,
    target_cells,
    traversible_map,
)
from lrognav.stages import DecisionOutcome
from tests.planning.maps import box_walls, empty, semantic_map

BED = object_index("bed")


def two_frontier_house() -> np.ndarray:
    """A 100 x 100 map: explored left part, a wall hiding the nearer-looking frontier."""
    obstacle = empty(100)
    box_walls(obstacle, 0, 100, 0, 100, t=2)
    obstacle[0:80, 40:45] = 1  # wall, open at rows 80..97
    explored = np.zeros_like(obstacle)
    explored[:, :70] = 1  # frontier along column 69, behind the wall from the agent
    explored[2:40, 2:40] = 1
    explored[10:30, 2:4] = 0  # an unexplored pocket at the left edge: frontier at column 4
    explored[0:2, :] = explored[98:, :] = 1
    return semantic_map(obstacle, explored)


def test_protocol_is_satisfied() -> None:
    assert isinstance(FrontierPolicy(), MapPolicy)
    assert isinstance(RandomPolicy(), MapPolicy)


def test_fbe_goes_to_the_geodesically_nearest_frontier() -> None:
    m = two_frontier_house()
    policy = FrontierPolicy()
    policy.reset(BED)
    d = policy.select(m, 20.5, 30.5, 0.0, 0)
    assert d.source == GoalSource.FRONTIER and not d.target_found
    assert d.outcome == DecisionOutcome.NEW_GOAL
    assert d.goal_col == 4 and 10 <= d.goal_row < 30  # the pocket, not the column behind the wall
    assert d.goal_mask.sum() == 1 and d.goal_mask[d.goal_row, d.goal_col]
    assert d.value_map is not None and d.value_map.dtype == np.float32
    assert d.value_map[d.goal_row, d.goal_col] == d.value_map.max() > 0
    assert (d.value_map[~d.goal_mask] <= d.value_map.max()).all()
    assert not d.goal_mask.flags.writeable


def test_fbe_keeps_its_goal_until_due_then_replans() -> None:
    m = two_frontier_house()
    policy = FrontierPolicy(FrontierPolicyConfig(replan_every_steps=5))
    policy.reset(BED)
    first = policy.select(m, 20.5, 30.5, 0.0, 0)
    for step in range(1, 5):
        kept = policy.select(m, 20.5, 30.5, 0.0, step)
        assert kept.outcome == DecisionOutcome.KEPT
        assert kept.goal_mask is first.goal_mask
    assert policy.select(m, 20.5, 30.5, 0.0, 5).outcome == DecisionOutcome.NEW_GOAL


def test_fbe_replans_when_its_frontier_is_gone() -> None:
    m = two_frontier_house()
    policy = FrontierPolicy()
    policy.reset(BED)
    first = policy.select(m, 20.5, 30.5, 0.0, 0)
    m[1, 10:30, 2:4] = 1  # the pocket got explored
    d = policy.select(m, 20.5, 30.5, 0.0, 1)
    assert d.outcome == DecisionOutcome.NEW_GOAL
    assert (d.goal_row, d.goal_col) != (first.goal_row, first.goal_col)
    assert d.goal_col == 69  # the only frontier left, around the wall


def test_fbe_switches_to_the_target_when_it_appears() -> None:
    m = two_frontier_house()
    policy = FrontierPolicy()
    policy.reset(BED)
    assert policy.select(m, 20.5, 30.5, 0.0, 0).source == GoalSource.FRONTIER
    m[ONLINE_CATEGORY_OFFSET + object_index("chair"), 60:62, 60:62] = 1  # not the target
    assert policy.select(m, 20.5, 30.5, 0.0, 1).source == GoalSource.FRONTIER
    m[ONLINE_CATEGORY_OFFSET + BED, 85:88, 60:64] = 0.4
    d = policy.select(m, 20.5, 30.5, 0.0, 2)
    assert d.source == GoalSource.TARGET and d.target_found
    assert d.outcome == DecisionOutcome.TARGET
    assert np.array_equal(d.goal_mask, target_cells(m, BED))
    assert d.goal_mask.sum() == 12
    assert d.goal_mask[d.goal_row, d.goal_col] and (d.goal_row, d.goal_col) == (85, 60)


def test_fbe_without_frontiers_heads_for_a_reachable_cell() -> None:
    obstacle = empty(60)
    box_walls(obstacle, 10, 50, 10, 50)
    explored = np.zeros_like(obstacle)
    explored[10:50, 10:50] = 1
    m = semantic_map(obstacle, explored)
    policy = FrontierPolicy()
    policy.reset(BED, seed=3)
    d = policy.select(m, 30.5, 30.5, 0.0, 0)
    assert d.outcome == DecisionOutcome.NO_FRONTIER and d.source == GoalSource.FRONTIER
    assert 10 < d.goal_row < 50 and 10 < d.goal_col < 50  # inside the room it cannot leave
    assert traversible_map(m[0])[d.goal_row, d.goal_col]
    # the whole room is inside the 1 m square, so the square is not held against it
    assert (d.goal_row, d.goal_col) != (30, 30)


def test_random_policy_is_seeded_reachable_and_periodic() -> None:
    m = two_frontier_house()
    cfg = RandomPolicyConfig(resample_every_steps=3, seed=9)
    a, b = RandomPolicy(cfg), RandomPolicy(cfg)
    a.reset(BED)
    b.reset(BED)
    trav = traversible_map(m[0], agent_cell=(20, 30))
    goals = []
    for step in range(9):
        da = a.select(m, 20.5, 30.5, 0.0, step)
        db = b.select(m, 20.5, 30.5, 0.0, step)
        assert (da.goal_row, da.goal_col) == (db.goal_row, db.goal_col)
        assert trav[da.goal_row, da.goal_col]
        assert da.source == GoalSource.RANDOM
        assert da.outcome == (DecisionOutcome.NEW_GOAL if step % 3 == 0 else DecisionOutcome.KEPT)
        goals.append((da.goal_row, da.goal_col))
    assert len(set(goals)) == 3
    a.reset(BED, seed=9)  # re-seeding repeats the episode's goals
    again = a.select(m, 20.5, 30.5, 0.0, 0)
    assert (again.goal_row, again.goal_col) == goals[0]
    m[ONLINE_CATEGORY_OFFSET + BED, 50, 50] = 1
    assert b.select(m, 20.5, 30.5, 0.0, 10).source == GoalSource.TARGET


def test_errors_name_the_problem() -> None:
    policy = FrontierPolicy()
    with pytest.raises(RuntimeError, match="reset"):
        policy.select(two_frontier_house(), 1, 1, 0, 0)
    with pytest.raises(ValueError, match="target_index"):
        policy.reset(15)
    policy.reset(BED)
    with pytest.raises(ValueError, match=r"\(20, H, W\)"):
        policy.select(np.zeros((17, 50, 50), np.float32), 1, 1, 0, 0)


def test_fbe_blacklists_a_frontier_it_reached_without_clearing() -> None:
    """The pocket stays unexplored when the agent gets there (a blind spot): never again."""
    m = two_frontier_house()
    policy = FrontierPolicy()
    policy.reset(BED)
    first = policy.select(m, 20.5, 30.5, 0.0, 0)
    assert first.goal_col == 4
    # Standing next to it, the map unchanged: reached, still a frontier -> blacklisted.
    second = policy.select(m, first.goal_row + 0.5, 10.5, 0.0, 1)
    assert (first.goal_row, first.goal_col) in policy.blacklist
    assert second.outcome == DecisionOutcome.NEW_GOAL
    assert abs(second.goal_col - 4) > 5 or abs(second.goal_row - first.goal_row) > 10


def test_fbe_keeps_a_near_frontier_at_periodic_replans() -> None:
    """A periodic re-plan must not swap a frontier inside the 1 m exclusion for another one."""
    m = two_frontier_house()
    policy = FrontierPolicy(FrontierPolicyConfig(replan_every_steps=2))
    policy.reset(BED)
    first = policy.select(m, 20.5, 30.5, 0.0, 0)
    # 0.9 m from the goal: within the exclusion radius, not yet reached (0.75 m).
    row, col = first.goal_row + 0.5, first.goal_col + 18.5
    d = policy.select(m, row, col, 0.0, 2)
    assert (d.goal_row, d.goal_col) == (first.goal_row, first.goal_col)
    assert d.outcome == DecisionOutcome.KEPT


def test_fbe_gives_up_on_a_target_it_gets_no_nearer_to() -> None:
    """A bed mapped where the agent cannot get closer (issue 14: agents circled it until the
    step limit): after ``target_give_up_steps`` without progress FBE explores again, and those
    bed cells stay ignored; a bed seen elsewhere later is taken."""
    m = two_frontier_house()
    m[ONLINE_CATEGORY_OFFSET + BED, 85:88, 60:64] = 1
    policy = FrontierPolicy(FrontierPolicyConfig(target_give_up_steps=30))
    policy.reset(BED)
    for step in range(30):
        assert policy.select(m, 20.5, 30.5, 0.0, step).source == GoalSource.TARGET
    d = policy.select(m, 20.5, 30.5, 0.0, 30)
    assert d.source == GoalSource.FRONTIER and not d.target_found
    assert policy.ignored_target_cells >= 12
    assert policy.select(m, 20.5, 30.5, 0.0, 31).source == GoalSource.FRONTIER
    m[ONLINE_CATEGORY_OFFSET + BED, 20:22, 20:22] = 1
    assert policy.select(m, 20.5, 30.5, 0.0, 32).source == GoalSource.TARGET


def test_fbe_keeps_a_target_it_is_approaching() -> None:
    m = two_frontier_house()
    m[ONLINE_CATEGORY_OFFSET + BED, 85:88, 60:64] = 1
    policy = FrontierPolicy(FrontierPolicyConfig(target_give_up_steps=30))
    policy.reset(BED)
    for step in range(90):
        row = 20.5 + step * 0.7  # 3.5 cm a step: progress of 0.25 m every 8 steps
        assert policy.select(m, row, 30.5, 0.0, step).source == GoalSource.TARGET
