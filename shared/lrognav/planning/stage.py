"""The planning stage: what the planner service runs per frame, and what the in-process agent runs.

Consumes a :class:`~lrognav.mapping.snapshot.MapSnapshot` and the long-term goal of the same
frame (:func:`goal_message` turns a goal backend's decision into one); produces the planner's
:class:`~lrognav.planning.fmm_planner.PlanStep` (the discrete action). :class:`PlanAhead` plans
a frame before its goal comes, with the previous frame's goal, and undoes that guess when the
goal asks for another plan. No Zenoh here.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from lrognav import messages as m
from lrognav.categories import ONLINE_CATEGORY_OFFSET, ONLINE_EXPLORED, ONLINE_OBSTACLE, goal_index
from lrognav.mapping.snapshot import GridPose, MapSnapshot
from lrognav.planning.fmm_planner import LocalPlanner, PlannerConfig, PlanStep
from lrognav.planning.policies import target_cells
from lrognav.stages import GoalDecision


def goal_channels(target: str) -> tuple[int, ...]:
    """The map channels the map-reading goal policies and the planner read: obstacle, explored
    and the target's channel."""
    return (ONLINE_OBSTACLE, ONLINE_EXPLORED, ONLINE_CATEGORY_OFFSET + goal_index(target))


def goal_message(
    decision: GoalDecision,
    snapshot: MapSnapshot,
    target: str,
    stamp_ns: int,
    method: str = "",
    fallback_reason: str | None = None,
) -> m.LongTermGoal:
    """The long-term goal of ``decision``; ``method`` and ``fallback_reason`` say which goal
    backend decided and why it explores with FBE instead of its model, if it does."""
    res = snapshot.resolution_m
    return m.LongTermGoal(
        stamp_ns=stamp_ns,
        seq=snapshot.seq,
        row=decision.goal_row,
        col=decision.goal_col,
        x_m=snapshot.origin_x_m + (decision.goal_col + 0.5) * res,
        y_m=snapshot.origin_y_m + (decision.goal_row + 0.5) * res,
        source=decision.source,
        target=target,
        target_found=decision.target_found,
        method=method,
        fallback_reason=fallback_reason,
    )


def plan_key(goal: m.LongTermGoal) -> tuple:
    """What of a goal the planner reads (with the map, :func:`goal_mask_for`): two goals with the
    same key give the same step on the same map and planner state."""
    if goal.source == m.GoalSource.TARGET:
        return (True, goal.target, goal.target_found)
    return (False, goal.row, goal.col, goal.target_found)


def goal_mask_for(goal: m.LongTermGoal, snapshot: MapSnapshot) -> np.ndarray:
    """The planner's goal cells from a long-term goal: every mapped target cell once the target
    is found (as the policy chose from the same map), else the one goal cell."""
    if goal.source == m.GoalSource.TARGET:
        return target_cells(snapshot.channels, goal_index(goal.target))
    shape = snapshot.channels.shape[1:]
    mask = np.zeros(shape, bool)
    if not (0 <= goal.row < shape[0] and 0 <= goal.col < shape[1]):
        raise ValueError(f"goal cell ({goal.row}, {goal.col}) is outside the {shape} map")
    mask[goal.row, goal.col] = True
    return mask


class PlanningStage:
    def __init__(self, config: PlannerConfig | None = None) -> None:
        self.planner = LocalPlanner(config)
        self._prev: GridPose | None = None
        self._last_action: m.DiscreteAction | None = None

    def reset(self) -> None:
        self.planner.reset()
        self._prev = None
        self._last_action = None

    def reset_motion(self) -> None:
        """Skip the collision check on the next run (velocity control: no discrete step)."""
        self._prev = None
        self._last_action = None

    def checkpoint(self) -> tuple:
        """The stage's state before a :meth:`run`, for :meth:`restore`."""
        return (self.planner.checkpoint(), self._prev, self._last_action)

    def restore(self, state: tuple) -> None:
        planner, self._prev, self._last_action = state
        self.planner.restore(planner)

    def run(self, snapshot: MapSnapshot, goal: m.LongTermGoal) -> PlanStep:
        pose = snapshot.grid_pose()
        if self._prev is not None and self._last_action is not None:
            self.planner.observe_motion(self._prev, pose, self._last_action)
        step = self.planner.plan(
            snapshot.channels[ONLINE_OBSTACLE],
            goal_mask_for(goal, snapshot),
            pose.row,
            pose.col,
            pose.yaw_rad,
            goal.target_found,
            explored=snapshot.channels[ONLINE_EXPLORED],
        )
        self._prev = pose
        self._last_action = step.action
        return step


FrameId = tuple[int, int]  # (seq, stamp_ns): which frame a map and a goal belong to


@dataclass
class Guess:
    """A frame planned ahead with the previous frame's goal, and the state to undo it."""

    frame: FrameId
    key: tuple
    step: PlanStep
    before: tuple  # PlanningStage.checkpoint() before the guess
    snapshot: MapSnapshot


class PlanAhead:
    """A :class:`PlanningStage` that may plan a frame before its goal comes, with the goal of
    the frame planned before it; a goal with the same :func:`plan_key` takes that step, any other
    undoes the guess (the stage's state restored) and plans from scratch, so every step is the
    one planning after the goal would give.

    ``reset_motion``: every run skips the collision check (velocity control,
    :meth:`PlanningStage.reset_motion`). Only frames of a map built from deltas are planned
    ahead (``map_stamp_ns``: the map they belong to; a new map is a new episode or a resync).
    """

    def __init__(self, stage: PlanningStage | None = None, *, reset_motion: bool = False) -> None:
        self.stage = stage or PlanningStage()
        self.reset_motion = reset_motion
        # The last frame planned, its map and goal: the guess for the next frame.
        self.last: tuple[FrameId, int, m.LongTermGoal] | None = None
        self.guess: Guess | None = None
        self.guesses = {"hit": 0, "miss": 0}

    def goal_ahead(self, frame: FrameId, map_stamp_ns: int) -> m.LongTermGoal | None:
        """The goal to plan ``frame`` with before its own comes: the last frame's, when ``frame``
        is the next frame of the same map and no guess is pending; else None."""
        last = self.last
        if (
            last is None
            or self.guess is not None
            or frame[0] != last[0][0] + 1  # only the next frame of the same map (episode)
            or frame[1] <= last[0][1]
            or map_stamp_ns != last[1]
        ):
            return None
        return last[2]

    def plan_ahead(self, frame: FrameId, snapshot: MapSnapshot, goal: m.LongTermGoal) -> None:
        """Plan ``frame`` with ``goal`` (:meth:`goal_ahead`) and keep the step as the guess."""
        before = self.stage.checkpoint()
        if self.reset_motion:
            self.stage.reset_motion()
        try:
            step = self.stage.run(snapshot, goal)
        except ValueError:
            # The old goal does not fit this map (the real goal is planned when it comes).
            self.stage.restore(before)
            return
        self.guess = Guess(frame, plan_key(goal), step, before, snapshot)

    def plan(
        self,
        frame: FrameId,
        goal: m.LongTermGoal,
        snapshot: Callable[[], MapSnapshot | None],
        *,
        new_episode: bool = False,
        map_stamp_ns: int | None = None,
    ) -> tuple[MapSnapshot, PlanStep] | None:
        """The map and step of ``frame`` with its own ``goal``: the guess if it asked for the same
        plan, else planned on ``snapshot()`` (None: the map has moved past this frame, nothing
        planned). ``new_episode`` resets the stage first; ``map_stamp_ns`` (a map built from
        deltas) lets the next frame be planned ahead."""
        guess, self.guess = self.guess, None
        if guess is not None and (guess.frame != frame or plan_key(goal) != guess.key):
            self.stage.restore(guess.before)  # a wrong guess: as if it never ran
            self.guesses["miss"] += 1
            guess = None
        if new_episode:
            self.stage.reset()
        if guess is not None:
            self.guesses["hit"] += 1
            snap, step = guess.snapshot, guess.step
        else:
            snap = snapshot()
            if snap is None:
                return None
            if self.reset_motion:
                # SemExp's collision rule reads a forward step that moved under 0.2 m as a bump;
                # a base under velocity control moves a few cm per frame, which that rule would
                # take for a wall ahead on every frame. A real base has bumpers.
                self.stage.reset_motion()
            step = self.stage.run(snap, goal)
        if map_stamp_ns is not None:
            self.last = (frame, map_stamp_ns, goal)
        return snap, step
