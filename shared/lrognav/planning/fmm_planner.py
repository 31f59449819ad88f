"""SemExp/PONI local planner (lrog_spec 5.3): obstacle map + goal cells -> next discrete action.

Consumes, per step, the online map's obstacle channel ``(H, W)`` (values in [0, 1]), a goal mask
``(H, W) bool`` (a frontier cell, a predicted goal cell, or every cell of the target category),
the agent's position in map cells (float ``row, col``; cell ``k`` spans ``[k, k + 1)``, so
``row = (y_m - origin_y_m) / resolution_m``) and yaw, and whether the target has been seen.
Produces a :class:`PlanStep`: the discrete action, the short-term goal cell, the stop/replan
flags, the FMM distance to the goal region and a :class:`PlanStatus`. Between steps,
:meth:`LocalPlanner.observe_motion` turns a blocked forward step into collision-map cells.

Frame (ours, the mapper's and the sim's): x east = +col, y north = +row, yaw counter-clockwise
from +x, ``TURN_LEFT`` adds 30 deg, ``TURN_RIGHT`` subtracts it. The bearing of the short-term
goal is ``atan2(d_row, d_col)``; with ``relative = yaw - bearing`` wrapped to (-180, 180] deg,
``relative > 15`` (the goal is clockwise, to the right) gives ``TURN_RIGHT``, ``relative < -15``
gives ``TURN_LEFT``, otherwise ``MOVE_FORWARD``. That is SemExp's rule; its map uses the same
convention (rows from y, columns from x, heading counter-clockwise).

SemExp, step by step (``agents/sem_exp.py`` ``_plan``/``_get_stg``, ``envs/utils/fmm_planner.py``):
1. traversible = not dilate(rint(obstacle) != 0, disk(3)); collision-map cells -> blocked;
   visited cells -> free; the 3 x 3 block around the agent -> free; then a 1-cell **traversible**
   border around the map (SemExp's ``add_boundary`` pads with 1), and the goal padded with 0 and
   dilated by disk(10) (50 cm).
2. Multi-goal FMM distance (cells) from the dilated goal; goal cells are marched even inside
   obstacles.
3. Short-term goal: the cells of an 11 x 11 block whose centres lie in the ring
   ``(step - 1)^2 < d^2 <= step^2`` (step 5 cells) around the agent, plus the agent's cell;
   ``delta = dist(cell) - dist(agent)``; a cell with ``delta / max(5, euclid) < -1.5`` (an
   implausible shortcut, e.g. across a thin wall) is set to 1; the STG is the first ``argmin`` in
   raster order; ``replan`` when the minimum is not negative. SemExp passes the integer agent cell,
   so the ring is measured from the cell's corner, as here.
4. stop flag when ``dist(agent) < 0.25 m / 0.05 m = 5`` cells; the action is STOP only if the
   target has been seen too (``found_goal``), otherwise the turn/forward rule above.
5. Collision marking after a blocked forward step (:meth:`LocalPlanner.observe_motion`).

Goal unreachable (:attr:`PlanStatus.NO_PATH`): SemExp does not notice; its distance map then has
the same "unreachable" value at the agent and at every cell not connected to the goal, and cells
that are connected look like implausible shortcuts, so the STG is the first cell (raster order)
of the ring-or-centre that is not connected to the goal: the agent keeps moving, mostly towards
-row. Here the step still reports NO_PATH, so the goal policy can choose another goal; the
action is the first-cell rule above, which is *not* always SemExp's: running SemExp's own
``_plan`` / ``_get_stg`` on our frames (1,394 planner states, issue 14) gave identical actions
except at unreachable goals, where SemExp stops trying and we keep moving. A deliberate
deviation: the agent leaves a goal it cannot reach instead of standing still (FBE gives up on
such targets, :class:`lrognav.planning.policies.FrontierPolicyConfig`).

Loops (issue 25, :class:`PlannerConfig` ``detour`` and ``stuck_collisions``). The goal policy
plans on the map without the planner's collision cells, so it can keep choosing a goal that
they cut off; SemExp's fallback then drives into them for hundreds of steps. Given the map's
explored channel, an unreachable goal becomes a detour to the nearest frontier the agent can
reach (:attr:`PlanStatus.DETOUR`; never a stop), and with no such frontier the agent turns in
place. And after three collided forward steps in a row, the goal region keeps only its
traversible cells, so the short-term goal is no longer a blocked goal cell. On the 500
training-floor FBE episodes of issue 25 this took the episodes with >= 150 collisions from 23 to
0 (with the map sized to the house, :func:`lrognav.evaluation.map_cells_to_hold`). Neither rule
changes a step where the goal is reachable and the agent is not stuck.
SemExp's "unreachable" value is ``max(dist) + 1`` over the whole map; ours is a constant above any
reachable distance, which picks the same STG except when a ring cell lies within 7.5 cells of the
map's largest reachable distance (SemExp would then sometimes accept it); that case is ignored.

Speed (the exactness argument is in :mod:`lrognav.planning.geodesic`). Only the distances of the
agent's 11 x 11 block matter, and of those only cells closer than the agent can become the STG.
So the planner marches a narrow band ``N`` cells deep on a window around the dilated goal, and
accepts the result only if the agent's cell was reached (its distance is then exact, and so is
every block cell that could win); otherwise it checks 4-connectivity once (NO_PATH needs no
march), doubles ``N`` and tries again, ending with the whole map. ``N`` starts at 1.1 x the last
distance + 15 cells when the goal is unchanged (one forward step changes the distance by at most
5 cells unless the map changed), else 1.5 x the straight-line distance + 20; a new goal, or a goal
that had no path last step, is first checked for 4-connectivity. With the same dilated goal, the
last march's field is reused while it is still exact at the agent
(:func:`lrognav.planning.geodesic.exact_below`: no cell whose passability changed since that
march lies within the stencil's reach of a cell nearer the goal than the agent); on 20
training-floor episodes that reused 39 % of the steps' fields, against 32 % when only an
unchanged map counted. The cost is that of the goal's
geodesic ball of radius ``N``: a goal far across the map costs a whole-map march, a goal a few
metres away a fraction of it (``benchmarks/planner.py``). ``PlannerConfig(windowed=False)`` plans
like SemExp with one whole-map march per step; the tests check that both give identical steps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum

import cv2
import numpy as np

from lrognav.grid import disk as grid_disk
from lrognav.mapping.snapshot import GridPose
from lrognav.messages import DiscreteAction
from lrognav.planning.frontiers import frontier_mask
from lrognav.planning.geodesic import (
    DistanceField,
    connected_to_sources,
    exact_below,
    geodesic_field,
    window_for,
)

# SemExp pads out-of-map cells with shape[0] ** 2; our "unreachable" must sit below that (see the
# module doc), and above any distance a real map produces.
_UNREACHABLE_FRACTION = 0.5
_REPLAN_EPS = 1e-4  # SemExp: replan when min(delta) > -0.0001


def disk(radius_cells: int) -> np.ndarray:
    """The SemExp disc (:func:`lrognav.grid.disk`) as a uint8 kernel."""
    return grid_disk(radius_cells, np.uint8)


def dilate(mask: np.ndarray, radius_cells: int) -> np.ndarray:
    """Binary dilation by :func:`disk`; cells beyond the array count as empty (as in skimage)."""
    if radius_cells == 0:
        return np.asarray(mask, dtype=bool).copy()
    return cv2.dilate(np.asarray(mask, dtype=np.uint8), disk(radius_cells)).astype(bool)


def traversible_map(
    obstacle: np.ndarray,
    *,
    obstacle_dilation_cells: int = 3,
    collision: np.ndarray | None = None,
    visited: np.ndarray | None = None,
    agent_cell: tuple[int, int] | None = None,
) -> np.ndarray:
    """SemExp's traversible map ``(H, W) bool`` from an obstacle channel, before the border.

    not dilate(rint(obstacle) != 0, disk(r)), then collision cells blocked, visited cells freed,
    and the 3 x 3 block around ``agent_cell`` freed (clipped at the map edge).
    """
    obstacle = np.asarray(obstacle)
    if obstacle.ndim != 2:
        raise ValueError(f"obstacle must be a 2-D map, got shape {obstacle.shape}")
    trav = ~dilate(np.rint(obstacle) != 0, obstacle_dilation_cells)
    if collision is not None:
        trav[np.asarray(collision, dtype=bool)] = False
    if visited is not None:
        trav[np.asarray(visited, dtype=bool)] = True
    if agent_cell is not None:
        r, c = agent_cell
        trav[max(r - 1, 0) : r + 2, max(c - 1, 0) : c + 2] = True
    return trav


@dataclass(frozen=True)
class PlannerConfig:
    """SemExp's local-planner constants (lrog_spec 5.3) and the speed switches."""

    resolution_m: float = 0.05
    obstacle_dilation_cells: int = 3
    goal_dilation_cells: int = 10
    step_size_cells: int = 5
    stop_distance_m: float = 0.25
    shortcut_ratio: float = -1.5
    shortcut_min_norm_cells: float = 5.0
    turn_angle_deg: float = 30.0
    collision_threshold_m: float = 0.20
    stuck_threshold_m: float = 0.05
    collision_spacing_m: float = 0.05
    collision_length_steps: int = 2
    collision_buffer_steps: int = 4
    collision_max_width_steps: int = 5
    windowed: bool = True
    reuse_field: bool = True
    # Loops (issue 25): on the 500 training-floor FBE episodes, 21 of the 23 with >= 150
    # collisions pushed into blocked cells for hundreds of steps, in two ways. (1) The goal had no
    # path on the planner's map (its collision cells cut it off; the goal policy, which has no
    # collision map, kept choosing it) and SemExp's fallback short-term goal points into the
    # blocked cells. With ``detour``, the planner instead heads for the nearest frontier it can
    # reach (:attr:`PlanStatus.DETOUR`, never a stop) until the goal has a path again; with no
    # such frontier either, it turns in place (NO_PATH) rather than drive into what cuts it off.
    # (2) The short-term goal was a blocked cell of the dilated goal (SemExp marches goal cells
    # even inside obstacles). After ``stuck_collisions`` collided forward steps in a row (turns
    # between them do not count; a step that moves resets), the goal region keeps only its
    # traversible cells. 0 turns that off; ``detour=False`` and 0 plan exactly as SemExp.
    detour: bool = True
    stuck_collisions: int = 3

    def __post_init__(self) -> None:
        if not self.resolution_m > 0:
            raise ValueError(f"resolution_m must be > 0, got {self.resolution_m}")
        if self.step_size_cells < 1:
            raise ValueError(f"step_size_cells must be >= 1, got {self.step_size_cells}")
        if self.obstacle_dilation_cells < 0 or self.goal_dilation_cells < 0:
            raise ValueError("dilation radii must be >= 0")
        if self.stuck_collisions < 0:
            raise ValueError(f"stuck_collisions must be >= 0, got {self.stuck_collisions}")

    @property
    def stop_distance_cells(self) -> float:
        return self.stop_distance_m / self.resolution_m


class PlanStatus(StrEnum):
    """What the planner found this step."""

    FOLLOWING = "following"  # goal reachable, heading for the short-term goal
    AT_GOAL = "at_goal"  # within stop distance of the dilated goal; STOP iff the target was seen
    NO_PATH = "no_path"  # goal region not connected to the agent; SemExp's fallback STG is used
    DETOUR = "detour"  # goal region not connected; heading for the nearest reachable frontier


class FieldSource(StrEnum):
    """How the distance field of this step was obtained (for monitoring and benchmarks)."""

    REUSED = "reused"  # the last march's field, still exact at the agent (exact_below)
    MARCHED = "marched"  # one or more FMM runs (``PlanStep.fmm_runs``)
    CONNECTIVITY = "connectivity"  # NO_PATH proven by 4-connectivity; no FMM needed


class MotionOutcome(StrEnum):
    """What :meth:`LocalPlanner.observe_motion` concluded about the last action."""

    NOT_FORWARD = "not_forward"  # a turn or STOP: nothing to check
    MOVED = "moved"
    COLLIDED = "collided"  # displacement below the collision threshold: cells marked ahead


@dataclass(frozen=True)
class PlanStep:
    """One planner decision. ``stg_row/col`` are map cells and may be -1 or H/W (the border)."""

    action: DiscreteAction
    stg_row: int
    stg_col: int
    stop: bool  # action is STOP
    replan: bool  # no ring cell is closer to the goal than the agent (SemExp's replan flag)
    distance_m: float  # FMM distance from the agent's cell to the dilated goal; inf if NO_PATH
    status: PlanStatus
    field_source: FieldSource
    fmm_runs: int
    fmm_cells: int  # cells marched this step, summed over runs


def _ring_masks(step: int, min_norm: float) -> tuple[np.ndarray, np.ndarray]:
    """SemExp's ``get_mask``/``get_dist`` for an agent at the corner of its cell (sx = sy = 0)."""
    size = 2 * step + 1
    i, j = np.mgrid[0:size, 0:size]
    d2 = (i + 0.5 - step) ** 2 + (j + 0.5 - step) ** 2
    ring = (d2 <= step**2) & (d2 > (step - 1) ** 2)
    ring[step, step] = True
    norm = np.where(d2 <= step**2, np.maximum(min_norm, np.sqrt(d2)), 1e-10)
    return ring, norm


class LocalPlanner:
    """Stateful SemExp local planner for one episode; call :meth:`reset` between episodes."""

    def __init__(self, config: PlannerConfig | None = None) -> None:
        self.config = config or PlannerConfig()
        self._ring, self._norm = _ring_masks(
            self.config.step_size_cells, self.config.shortcut_min_norm_cells
        )
        self._goal_kernel = disk(self.config.goal_dilation_cells)
        self.reset()

    def reset(self) -> None:
        """Forget collisions, visited cells and the cached field (a new episode)."""
        self._shape: tuple[int, int] | None = None
        self._collision: np.ndarray | None = None
        self._visited: np.ndarray | None = None
        self._col_width = 1
        self._stuck_forwards = 0
        self._cache: tuple[np.ndarray, np.ndarray, DistanceField] | None = None
        self._last_goal: np.ndarray | None = None
        self._last_distance_cells = math.inf

    def checkpoint(self) -> tuple:
        """Everything :meth:`observe_motion` and :meth:`plan` change, for :meth:`restore`
        (a planner that plans ahead on a guess and must undo it when the guess was wrong)."""
        return (
            self._shape,
            None if self._collision is None else self._collision.copy(),
            None if self._visited is None else self._visited.copy(),
            self._col_width,
            self._cache,  # replaced, never changed in place
            self._last_goal,  # likewise
            self._last_distance_cells,
            self._stuck_forwards,
        )

    def restore(self, state: tuple) -> None:
        """Back to a :meth:`checkpoint` (which stays usable: the arrays are copied again)."""
        shape, collision, visited, self._col_width, self._cache, self._last_goal, dist, stuck = (
            state
        )
        self._stuck_forwards = stuck
        self._shape = shape
        self._collision = None if collision is None else collision.copy()
        self._visited = None if visited is None else visited.copy()
        self._last_distance_cells = dist

    @property
    def collision_map(self) -> np.ndarray | None:
        """Cells marked blocked by collisions this episode, ``(H, W) bool`` (read-only view)."""
        if self._collision is None:
            return None
        view = self._collision.view()
        view.flags.writeable = False
        return view

    @property
    def visited_map(self) -> np.ndarray | None:
        """Cells the agent has stood on this episode, ``(H, W) bool`` (read-only view)."""
        if self._visited is None:
            return None
        view = self._visited.view()
        view.flags.writeable = False
        return view

    def clear_collisions(self) -> None:
        """Drop the collision map (the robot node clears it on a new goal; SemExp never does)."""
        if self._collision is not None:
            self._collision[:] = False

    # ---- inputs ----------------------------------------------------------------------------

    def _ensure_shape(self, shape: tuple[int, int]) -> None:
        if self._shape is None:
            self._shape = shape
            self._collision = np.zeros(shape, dtype=bool)
            self._visited = np.zeros(shape, dtype=bool)
        elif shape != self._shape:
            raise ValueError(
                f"map shape changed from {self._shape} to {shape} within an episode; "
                "call reset() first"
            )

    def _agent_cell(self, row: float, col: float) -> tuple[int, int]:
        if not (math.isfinite(row) and math.isfinite(col)):
            raise ValueError(f"agent position must be finite, got ({row}, {col})")
        h, w = self._shape  # type: ignore[misc]
        # int() truncation then clamping, as SemExp's threshold_poses.
        return min(max(int(row), 0), h - 1), min(max(int(col), 0), w - 1)

    # ---- collisions ------------------------------------------------------------------------

    def observe_motion(
        self,
        prev_pose: GridPose | tuple[float, float, float],
        new_pose: GridPose | tuple[float, float, float],
        last_action: DiscreteAction,
    ) -> MotionOutcome:
        """SemExp's collision check after ``last_action`` took the agent from one pose to another.

        After a forward step that moved less than ``collision_threshold_m``, marks a patch ahead
        of ``prev_pose`` blocked: ``collision_length_steps`` rows starting
        ``collision_buffer_steps`` ahead, ``col_width`` wide, at ``collision_spacing_m`` spacing.
        ``col_width`` starts at 1 and grows by 2 on every stuck step (< 5 cm in both x and y; the
        first one already marks 3 wide), capped at 5; a step that takes it to 7 marks 4 long
        starting 3 ahead (SemExp's constants); any larger move resets it to 1, so a slide of
        5-20 cm marks a 1-wide patch.
        """
        if self._collision is None:
            raise RuntimeError("observe_motion needs a plan() first (the map shape comes from it)")
        if DiscreteAction(last_action) != DiscreteAction.MOVE_FORWARD:
            return MotionOutcome.NOT_FORWARD
        cfg = self.config
        r1, c1, yaw1 = (float(v) for v in prev_pose)
        r2, c2, _ = (float(v) for v in new_pose)
        stuck_cells = cfg.stuck_threshold_m / cfg.resolution_m
        length, buf = cfg.collision_length_steps, cfg.collision_buffer_steps
        if abs(c1 - c2) < stuck_cells and abs(r1 - r2) < stuck_cells:
            self._col_width += 2
            if self._col_width == 7:
                length, buf = 4, 3
            self._col_width = min(self._col_width, cfg.collision_max_width_steps)
        else:
            self._col_width = 1
        moved_m = math.hypot(c2 - c1, r2 - r1) * cfg.resolution_m
        if moved_m >= cfg.collision_threshold_m:
            self._stuck_forwards = 0
            return MotionOutcome.MOVED
        self._stuck_forwards += 1
        spacing = cfg.collision_spacing_m / cfg.resolution_m
        cos_t, sin_t = math.cos(yaw1), math.sin(yaw1)
        width = self._col_width
        h, w = self._collision.shape
        for i in range(length):
            for j in range(width):
                along, across = i + buf, j - width // 2
                col = c1 + spacing * (along * cos_t + across * sin_t)
                row = r1 + spacing * (along * sin_t - across * cos_t)
                r, c = min(max(int(row), 0), h - 1), min(max(int(col), 0), w - 1)
                self._collision[r, c] = True
        return MotionOutcome.COLLIDED

    # ---- planning --------------------------------------------------------------------------

    def plan(
        self,
        obstacle: np.ndarray,
        goal_mask: np.ndarray,
        agent_row: float,
        agent_col: float,
        agent_yaw_rad: float,
        found_goal: bool,
        explored: np.ndarray | None = None,
    ) -> PlanStep:
        """One SemExp planning step; see the module docstring for the rules.

        ``explored`` (the map's explored channel) lets an unreachable goal become a detour to
        the nearest reachable frontier (:attr:`PlannerConfig.detour`); without it, NO_PATH."""
        obstacle = np.asarray(obstacle)
        goal_mask = np.asarray(goal_mask, dtype=bool)
        if obstacle.ndim != 2:
            raise ValueError(f"obstacle must be (H, W), got shape {obstacle.shape}")
        if goal_mask.shape != obstacle.shape:
            raise ValueError(
                f"goal_mask shape {goal_mask.shape} differs from obstacle shape {obstacle.shape}"
            )
        if not goal_mask.any():
            raise ValueError("goal_mask has no cells; the planner needs at least one goal cell")
        if not math.isfinite(agent_yaw_rad):
            raise ValueError(f"agent_yaw_rad must be finite, got {agent_yaw_rad}")
        self._ensure_shape(obstacle.shape)
        cfg = self.config
        ar, ac = self._agent_cell(agent_row, agent_col)
        self._visited[ar, ac] = True  # type: ignore[index]

        trav = np.ones((obstacle.shape[0] + 2, obstacle.shape[1] + 2), dtype=bool)
        trav[1:-1, 1:-1] = traversible_map(
            obstacle,
            obstacle_dilation_cells=cfg.obstacle_dilation_cells,
            collision=self._collision,
            visited=self._visited,
            agent_cell=(ar, ac),
        )
        goal = self._dilated_goal(goal_mask)
        pr, pc = ar + 1, ac + 1  # padded coordinates
        if cfg.stuck_collisions and self._stuck_forwards >= cfg.stuck_collisions:
            free_goal = goal & trav
            if free_goal.any():
                goal = free_goal

        field, reach, source, runs, cells = self._distance(trav, goal, goal_mask, pr, pc)
        detour = boxed_in = False
        if field is None and cfg.detour and explored is not None:
            frontier = self._reachable_frontier(trav, obstacle, explored, pr, pc)
            if frontier is not None:
                field, reach, source, more_runs, more_cells = self._distance(
                    trav, frontier, frontier[1:-1, 1:-1], pr, pc
                )
                runs, cells = runs + more_runs, cells + more_cells
                detour = field is not None
            # Neither the goal nor any frontier can be reached: SemExp's fallback would drive
            # into the cells that cut the agent off (Shelbyville 6 of issue 25's 500 episodes:
            # 462 collisions); turning in place looks for a way out instead.
            boxed_in = not detour
        d_agent = field.at(pr, pc) if field is not None else math.inf
        values = self._block_values(field, reach, pr, pc, trav.shape)
        stg_r, stg_c, replan, at_goal = self._short_term_goal(
            values, pr, pc, off_map=float(trav.shape[0] ** 2)
        )
        stg_r, stg_c = stg_r - 1, stg_c - 1  # back to map coordinates

        if field is None:
            status = PlanStatus.NO_PATH
        elif detour:
            status = PlanStatus.DETOUR
            at_goal = False  # a frontier passed on the way is no reason to stop
        elif at_goal:
            status = PlanStatus.AT_GOAL
        else:
            status = PlanStatus.FOLLOWING
        if at_goal and found_goal:
            action = DiscreteAction.STOP
        elif boxed_in:
            action = DiscreteAction.TURN_LEFT
        else:
            action = self._turn_or_forward(stg_r - ar, stg_c - ac, agent_yaw_rad)
        self._last_distance_cells = d_agent
        return PlanStep(
            action=action,
            stg_row=int(stg_r),
            stg_col=int(stg_c),
            stop=action == DiscreteAction.STOP,
            replan=replan,
            distance_m=d_agent * cfg.resolution_m,
            status=status,
            field_source=source,
            fmm_runs=runs,
            fmm_cells=cells,
        )

    def _reachable_frontier(
        self, trav: np.ndarray, obstacle: np.ndarray, explored: np.ndarray, pr: int, pc: int
    ) -> np.ndarray | None:
        """The detour's goal (padded, dilated like a goal): frontier cells the agent can reach
        and that lie beyond the goal dilation plus the stop distance (nearer ones would count as
        reached at once), or None when there is none."""
        cfg = self.config
        frontier = np.zeros(trav.shape, dtype=bool)
        frontier[1:-1, 1:-1] = frontier_mask(obstacle, explored)
        near = cfg.goal_dilation_cells + cfg.stop_distance_cells
        rows, cols = np.ogrid[: trav.shape[0], : trav.shape[1]]
        frontier &= (rows - pr) ** 2 + (cols - pc) ** 2 > near**2
        if not frontier.any():
            return None
        agent = np.zeros(trav.shape, dtype=bool)
        agent[pr, pc] = True
        region = self._dilated_goal(frontier[1:-1, 1:-1]) & connected_to_sources(trav, agent)
        return region if region.any() else None

    def _dilated_goal(self, goal_mask: np.ndarray) -> np.ndarray:
        """Goal padded with 0 and dilated by disk(10), only around the goal's bounding box."""
        h, w = goal_mask.shape
        goal = np.zeros((h + 2, w + 2), dtype=bool)
        rows = np.flatnonzero(goal_mask.any(axis=1))
        cols = np.flatnonzero(goal_mask.any(axis=0))
        k = self.config.goal_dilation_cells
        # padded-coordinate box of the goal grown by the kernel radius, clipped to the array
        r0, r1 = max(rows[0] + 1 - k, 0), min(rows[-1] + 2 + k, h + 2)
        c0, c1 = max(cols[0] + 1 - k, 0), min(cols[-1] + 2 + k, w + 2)
        goal[rows[0] + 1 : rows[-1] + 2, cols[0] + 1 : cols[-1] + 2] = goal_mask[
            rows[0] : rows[-1] + 1, cols[0] : cols[-1] + 1
        ]
        crop = np.ascontiguousarray(goal[r0:r1, c0:c1], dtype=np.uint8)
        goal[r0:r1, c0:c1] = cv2.dilate(crop, self._goal_kernel).astype(bool)
        return goal

    def _distance(
        self,
        trav: np.ndarray,
        goal: np.ndarray,
        goal_mask: np.ndarray,
        pr: int,
        pc: int,
    ) -> tuple[DistanceField | None, np.ndarray | None, FieldSource, int, int]:
        """The field to plan on, or (None, cells connected to the goal) when there is no path."""
        cfg = self.config
        if not cfg.windowed:
            field = geodesic_field(trav, goal)
            if math.isfinite(field.at(pr, pc)):
                return field, None, FieldSource.MARCHED, 1, field.marched_cells
            return None, np.isfinite(field.to_grid()), FieldSource.MARCHED, 1, field.marched_cells

        same_goal = self._last_goal is not None and np.array_equal(goal_mask, self._last_goal)
        self._last_goal = goal_mask.copy()
        if cfg.reuse_field and self._cache is not None:
            c_trav, c_goal, c_field = self._cache
            if np.array_equal(goal, c_goal):
                d = c_field.at(pr, pc)
                if math.isfinite(d) and d < exact_below(c_field, c_trav, trav):
                    return c_field, None, FieldSource.REUSED, 0, 0

        reach: np.ndarray | None = None
        if not (same_goal and math.isfinite(self._last_distance_cells)):
            # A new goal, or no path to it last step: 4-connectivity (about 1 ms on 480 x 480)
            # settles NO_PATH far cheaper than a march that cannot reach the agent.
            reach = connected_to_sources(trav, goal)
            if not reach[pr, pc]:
                self._cache = None
                return None, reach, FieldSource.CONNECTIVITY, 0, 0
        gr, gc = np.nonzero(goal)
        box = (int(gr.min()), int(gr.max()) + 1, int(gc.min()), int(gc.max()) + 1)
        if same_goal and math.isfinite(self._last_distance_cells):
            limit = 1.1 * self._last_distance_cells + 15.0
        else:
            euclid = float(np.sqrt(np.min((gr - pr) ** 2 + (gc - pc) ** 2)))
            limit = 1.5 * euclid + 20.0
        full = (0, trav.shape[0], 0, trav.shape[1])
        runs = cells = 0
        while True:
            if window_for(box, trav.shape, limit) == full:
                limit = math.inf  # the window is the whole map anyway: march it all at once
            field = geodesic_field(trav, goal, limit)
            runs += 1
            cells += field.marched_cells
            if math.isfinite(field.at(pr, pc)):
                if cfg.reuse_field:
                    self._cache = (trav, goal, field)
                return field, None, FieldSource.MARCHED, runs, cells
            if reach is None:
                reach = connected_to_sources(trav, goal)
                if not reach[pr, pc]:
                    self._cache = None
                    return None, reach, FieldSource.CONNECTIVITY, runs, cells
            if not math.isfinite(limit):
                raise RuntimeError(
                    "FMM did not reach the agent although it is 4-connected to the goal; "
                    "this contradicts scikit-fmm's stencil and is a bug"
                )
            limit *= 2.0

    def _block_values(
        self,
        field: DistanceField | None,
        reach: np.ndarray | None,
        pr: int,
        pc: int,
        shape: tuple[int, int],
    ) -> np.ndarray:
        """SemExp's padded ``subset`` before masking: FMM distances around the agent."""
        du = self.config.step_size_cells
        size = 2 * du + 1
        off_map = float(shape[0] ** 2)
        unreachable = off_map * _UNREACHABLE_FRACTION
        values = np.full((size, size), off_map)
        h, w = shape
        top, left = pr - du, pc - du
        a0, a1 = max(top, 0), min(top + size, h)
        b0, b1 = max(left, 0), min(left + size, w)
        if field is not None:
            block = field.patch(pr, pc, du)[a0 - top : a1 - top, b0 - left : b1 - left]
            block = np.where(np.isfinite(block), block, unreachable)
        else:
            # No path: only "connected or not" matters (module doc); 0 for connected cells makes
            # them the implausible shortcuts they are in SemExp's map.
            connected = reach[a0:a1, b0:b1]  # type: ignore[index]
            block = np.where(connected, 0.0, unreachable)
        values[a0 - top : a1 - top, b0 - left : b1 - left] = block
        return values

    def _short_term_goal(
        self, values: np.ndarray, pr: int, pc: int, *, off_map: float
    ) -> tuple[int, int, bool, bool]:
        du = self.config.step_size_cells
        subset = np.where(self._ring, values, off_map)
        at_goal = bool(subset[du, du] < self.config.stop_distance_cells)
        subset = subset - subset[du, du]
        ratio = subset / self._norm
        subset[ratio < self.config.shortcut_ratio] = 1.0
        flat = int(np.argmin(subset))
        i, j = divmod(flat, subset.shape[1])
        replan = bool(subset[i, j] > -_REPLAN_EPS)
        return i + pr - du, j + pc - du, replan, at_goal

    def _turn_or_forward(self, d_row: int, d_col: int, yaw_rad: float) -> DiscreteAction:
        bearing_deg = math.degrees(math.atan2(d_row, d_col))
        yaw_deg = math.degrees(yaw_rad) % 360.0
        if yaw_deg > 180.0:
            yaw_deg -= 360.0
        relative = (yaw_deg - bearing_deg) % 360.0
        if relative > 180.0:
            relative -= 360.0
        half = self.config.turn_angle_deg / 2.0
        if relative > half:
            return DiscreteAction.TURN_RIGHT
        if relative < -half:
            return DiscreteAction.TURN_LEFT
        return DiscreteAction.MOVE_FORWARD
