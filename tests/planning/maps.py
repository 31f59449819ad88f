"""Hand-made maps and a point-agent kinematic loop for the planning tests.

Frame: rows grow with +y, columns with +x, yaw counter-clockwise from +x (the planner's frame).
The agent moves like Habitat's discrete agent without sliding: FORWARD 0.25 m (5 cells at 5 cm),
TURN_LEFT +30 deg, TURN_RIGHT -30 deg; a forward step that would cross an obstacle cell leaves
the agent where it was (so the planner's collision marking is exercised).
"""

from __future__ import annotations

import math

import numpy as np

from lrognav.categories import ONLINE_MAP_CHANNELS
from lrognav.mapping.snapshot import GridPose
from lrognav.messages import DiscreteAction
from lrognav.planning import LocalPlanner, PlanStep

RESOLUTION_M = 0.05
FORWARD_CELLS = 0.25 / RESOLUTION_M
TURN_RAD = math.radians(30.0)


def empty(n_rows: int, n_cols: int | None = None) -> np.ndarray:
    return np.zeros((n_rows, n_rows if n_cols is None else n_cols), dtype=np.float32)


def box_walls(obstacle: np.ndarray, r0: int, r1: int, c0: int, c1: int, t: int = 1) -> None:
    """Walls ``t`` cells thick on the border of rows r0..r1-1, cols c0..c1-1 (in place)."""
    obstacle[r0 : r0 + t, c0:c1] = 1
    obstacle[r1 - t : r1, c0:c1] = 1
    obstacle[r0:r1, c0 : c0 + t] = 1
    obstacle[r0:r1, c1 - t : c1] = 1


def random_rectangles(rng: np.random.Generator, n: int, count: int, max_side: int) -> np.ndarray:
    obstacle = empty(n)
    for _ in range(count):
        r, c = rng.integers(0, n, 2)
        h, w = rng.integers(2, max_side, 2)
        obstacle[r : r + h, c : c + w] = 1
    return obstacle


def semantic_map(obstacle: np.ndarray, explored: np.ndarray) -> np.ndarray:
    """A (20, H, W) online map with only the obstacle and explored channels set."""
    m = np.zeros((len(ONLINE_MAP_CHANNELS), *obstacle.shape), dtype=np.float32)
    m[0] = obstacle
    m[1] = explored
    return m


def step_agent(obstacle: np.ndarray, pose: GridPose, action: DiscreteAction) -> GridPose:
    """Apply one discrete action to a point agent on the grid."""
    if action == DiscreteAction.TURN_LEFT:
        return GridPose(pose.row, pose.col, pose.yaw_rad + TURN_RAD)
    if action == DiscreteAction.TURN_RIGHT:
        return GridPose(pose.row, pose.col, pose.yaw_rad - TURN_RAD)
    if action == DiscreteAction.STOP:
        return pose
    h, w = obstacle.shape
    for k in range(1, 11):
        t = FORWARD_CELLS * k / 10
        r = pose.row + t * math.sin(pose.yaw_rad)
        c = pose.col + t * math.cos(pose.yaw_rad)
        if not (0 <= r < h and 0 <= c < w) or obstacle[int(r), int(c)] > 0.5:
            return pose
    return GridPose(
        pose.row + FORWARD_CELLS * math.sin(pose.yaw_rad),
        pose.col + FORWARD_CELLS * math.cos(pose.yaw_rad),
        pose.yaw_rad,
    )


def run_episode(
    planner: LocalPlanner,
    obstacle: np.ndarray,
    goal: np.ndarray,
    start: GridPose,
    *,
    found_goal: bool,
    max_steps: int,
) -> tuple[list[GridPose], list[PlanStep]]:
    """Plan and move until STOP or ``max_steps``; returns the poses (start first) and steps."""
    planner.reset()
    poses, steps = [start], []
    pose = start
    for _ in range(max_steps):
        step = planner.plan(obstacle, goal, pose.row, pose.col, pose.yaw_rad, found_goal)
        steps.append(step)
        if step.stop:
            break
        new_pose = step_agent(obstacle, pose, step.action)
        planner.observe_motion(pose, new_pose, step.action)
        pose = new_pose
        poses.append(pose)
    return poses, steps
