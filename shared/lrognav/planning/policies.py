"""Long-term goal policies: the online semantic map -> where the local planner should head.

Consumes the online map ``(20, H, W) float32`` in ``ONLINE_MAP_CHANNELS`` order (0 obstacle,
1 explored, 2 current location, 3 past locations, 4 + k object k), the agent's cell position
(float row, col), yaw and the step index; produces a :class:`~lrognav.stages.GoalDecision`
(the goal stage's result type): a goal mask ``(H, W) bool`` for
:meth:`lrognav.planning.fmm_planner.LocalPlanner.plan`, a representative goal cell, its
:class:`~lrognav.messages.GoalSource`, whether the target is on the map, an optional value map
for monitoring pictures, and a :class:`~lrognav.stages.DecisionOutcome`.

Every policy does what PONI's does once the target is mapped (lrog_spec 5.2 step 5): if any cell
of channel ``4 + target_index`` is > 0, the goal is all those cells, source TARGET, and
``target_found`` is True (the planner may then STOP). Otherwise:

- :class:`FrontierPolicy` (frontier-based exploration): the nearest reachable frontier by
  geodesic distance (:func:`lrognav.planning.frontiers.nearest_reachable_frontier`), ignoring
  frontiers in the 1 m square around the agent (PONI's ``mask_nearest_locations``) and clusters
  smaller than ``min_cluster_cells`` (single-cell holes in the online map); re-chosen every
  ``replan_every_steps`` steps, or as soon as the agent is within ``reached_distance_m`` of it or
  no frontier is left near it. Value map: PONI's distance potential ``clip((d_max - d) / d_max,
  0, 1)`` of the geodesic reach distance on frontier cells (d_max = ``value_cutoff_m``, PONI's
  10 m), 0 elsewhere. With no reachable frontier left it heads for a random reachable cell
  (outcome NO_FRONTIER).
- :class:`RandomPolicy` (random baseline): a uniformly random cell 4-connected to the agent
  through the traversible map, resampled every ``resample_every_steps`` steps or when reached.
  Its source is PREDICTOR: it stands where the goal predictor would (``GoalSource`` has no
  RANDOM member).

Returned arrays are read-only: a decision that is kept is returned again without a copy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from lrognav.categories import (
    GIBSON_OBJECTS,
    ONLINE_CATEGORY_OFFSET,
    ONLINE_EXPLORED,
    ONLINE_MAP_CHANNELS,
    ONLINE_OBSTACLE,
    ONLINE_PAST_LOCATIONS,
)
from lrognav.messages import GoalSource
from lrognav.planning.fmm_planner import dilate, traversible_map
from lrognav.planning.frontiers import frontier_clusters, frontier_mask, nearest_reachable_frontier
from lrognav.planning.geodesic import connected_to_sources
from lrognav.stages import DecisionOutcome, GoalDecision


@runtime_checkable
class MapPolicy(Protocol):
    """A goal policy that reads only the map and the agent's pose, once per step (the goal
    stages of :mod:`lrognav.planning.goal_backends` wrap these)."""

    def reset(self, target_index: int, seed: int | None = None) -> None:
        """Start an episode looking for object ``target_index`` (``GIBSON_OBJECTS`` order)."""
        ...

    def select(
        self,
        semantic_map: np.ndarray,
        agent_row: float,
        agent_col: float,
        agent_yaw_rad: float,
        step: int,
    ) -> GoalDecision:
        """The goal for this step."""
        ...


def _read_only(array: np.ndarray) -> np.ndarray:
    array.flags.writeable = False
    return array


def check_target_index(target_index: int) -> int:
    """``target_index`` as an int, or ValueError if it is not an object index."""
    if isinstance(target_index, bool) or not isinstance(target_index, (int, np.integer)):
        raise ValueError(f"target_index must be an int, got {target_index!r}")
    if not 0 <= int(target_index) < len(GIBSON_OBJECTS):
        raise ValueError(
            f"target_index must be in 0..{len(GIBSON_OBJECTS) - 1} (GIBSON_OBJECTS), "
            f"got {target_index}"
        )
    return int(target_index)


def check_semantic_map(semantic_map: np.ndarray) -> np.ndarray:
    """The map as an array, or ValueError unless it is ``(20, H, W)``."""
    semantic_map = np.asarray(semantic_map)
    if semantic_map.ndim != 3 or semantic_map.shape[0] != len(ONLINE_MAP_CHANNELS):
        raise ValueError(
            f"semantic_map must be ({len(ONLINE_MAP_CHANNELS)}, H, W) in ONLINE_MAP_CHANNELS "
            f"order, got shape {semantic_map.shape}"
        )
    return semantic_map


def target_cells(semantic_map: np.ndarray, target_index: int) -> np.ndarray:
    """Cells where the target category is mapped (channel ``4 + target_index`` > 0)."""
    semantic_map = check_semantic_map(semantic_map)
    return semantic_map[ONLINE_CATEGORY_OFFSET + check_target_index(target_index)] > 0


def _agent_cell(shape: tuple[int, int], row: float, col: float) -> tuple[int, int]:
    if not (math.isfinite(row) and math.isfinite(col)):
        raise ValueError(f"agent position must be finite, got ({row}, {col})")
    h, w = shape
    return min(max(int(row), 0), h - 1), min(max(int(col), 0), w - 1)


def _target_decision(target: np.ndarray, ar: int, ac: int) -> GoalDecision:
    rows, cols = np.nonzero(target)
    # The nearest target cell in a straight line: the planner marches to all of them anyway.
    k = int(np.argmin((rows - ar) ** 2 + (cols - ac) ** 2))
    return GoalDecision(
        goal_mask=_read_only(target),
        goal_row=int(rows[k]),
        goal_col=int(cols[k]),
        source=GoalSource.TARGET,
        target_found=True,
        value_map=None,
        outcome=DecisionOutcome.TARGET,
    )


def _single_cell(shape: tuple[int, int], row: int, col: int) -> np.ndarray:
    mask = np.zeros(shape, dtype=bool)
    mask[row, col] = True
    return _read_only(mask)


def random_reachable_cell(
    traversible: np.ndarray,
    agent_row: int,
    agent_col: int,
    rng: np.random.Generator,
    *,
    exclude_radius_cells: int = 0,
) -> tuple[int, int]:
    """A uniform random cell 4-connected to the agent, outside the exclusion square if possible."""
    traversible = np.asarray(traversible, dtype=bool)
    source = np.zeros(traversible.shape, dtype=bool)
    source[agent_row, agent_col] = True
    reachable = connected_to_sources(traversible, source)
    far = reachable.copy()
    r = exclude_radius_cells
    far[max(agent_row - r, 0) : agent_row + r + 1, max(agent_col - r, 0) : agent_col + r + 1] = (
        False
    )
    pool = far if far.any() else reachable
    flat = np.flatnonzero(pool)
    pick = int(flat[rng.integers(flat.size)])
    return divmod(pick, traversible.shape[1])


@dataclass(frozen=True)
class FrontierPolicyConfig:
    """Frontier-based exploration settings; distances in metres at ``resolution_m`` per cell."""

    resolution_m: float = 0.05
    replan_every_steps: int = 10
    exclude_radius_m: float = 1.0
    reached_distance_m: float = 0.75  # 50 cm goal dilation + the planner's 25 cm stop distance
    gone_radius_cells: int = 2
    min_cluster_cells: int = 5
    reach_cells: int = 10  # the planner's goal dilation: a frontier is reached within it
    obstacle_dilation_cells: int = 3
    dilate_free_cells: int = 0
    value_cutoff_m: float = 10.0
    # A frontier the agent reached without clearing it (under furniture, behind a rail, a sensor
    # blind spot) would pull it back forever; its surroundings are never chosen again.
    blacklist_radius_m: float = 0.5
    # A mapped target the agent gets no nearer to (on unreachable furniture, behind a rail) made
    # it circle until the step limit, as SemExp's does; L3MVN gives up after repeated failed
    # replans. Here: no 0.25 m of progress towards the target in this many steps, and the
    # target cells seen so far (grown by ``target_ignore_radius_m``) are ignored from then on.
    # 0 turns the rule off.
    target_give_up_steps: int = 100
    target_progress_m: float = 0.25
    target_ignore_radius_m: float = 0.5
    # Frontier reachability on the planner's own traversible map: cells the agent has stood on
    # (the map's past-locations channel) are free, as the planner frees its visited cells.
    # Without them FBE saw "no frontier" for hundreds of steps where the planner found a path.
    free_visited: bool = True
    seed: int = 0

    def __post_init__(self) -> None:
        if not self.resolution_m > 0:
            raise ValueError(f"resolution_m must be > 0, got {self.resolution_m}")
        if self.replan_every_steps < 1:
            raise ValueError(f"replan_every_steps must be >= 1, got {self.replan_every_steps}")
        if not self.value_cutoff_m > 0:
            raise ValueError(f"value_cutoff_m must be > 0, got {self.value_cutoff_m}")


class FrontierPolicy:
    """Frontier-based exploration (FBE), then the target once it is mapped."""

    def __init__(self, config: FrontierPolicyConfig | None = None) -> None:
        self.config = config or FrontierPolicyConfig()
        self._rng = np.random.default_rng(self.config.seed)
        self._target: int | None = None
        self._decision: GoalDecision | None = None
        self._planned_step = 0
        self._blacklist: list[tuple[int, int]] = []

    def reset(self, target_index: int, seed: int | None = None) -> None:
        self._target = check_target_index(target_index)
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self._decision = None
        self._planned_step = 0
        self._blacklist = []
        self._ignored: np.ndarray | None = None
        self._target_since = -1
        self._target_best_cells = math.inf

    @property
    def ignored_target_cells(self) -> int:
        return 0 if self._ignored is None else int(self._ignored.sum())

    def _give_up_on(self, target: np.ndarray, ar: int, ac: int, step: int) -> bool:
        """Track progress towards the mapped target; True when it is time to give up on it."""
        cfg = self.config
        if cfg.target_give_up_steps <= 0:
            return False
        rows, cols = np.nonzero(target)
        d = float(np.sqrt(np.min((rows - ar) ** 2 + (cols - ac) ** 2)))
        progress = cfg.target_progress_m / cfg.resolution_m
        if self._target_since < 0 or d < self._target_best_cells - progress:
            self._target_since, self._target_best_cells = step, d
            return False
        if step - self._target_since < cfg.target_give_up_steps:
            return False
        r = max(1, round(cfg.target_ignore_radius_m / cfg.resolution_m))
        grown = dilate(target, r)
        self._ignored = grown if self._ignored is None else self._ignored | grown
        self._target_since, self._target_best_cells = -1, math.inf
        return True

    @property
    def blacklist(self) -> tuple[tuple[int, int], ...]:
        return tuple(self._blacklist)

    def _goal_still_frontier(self, frontier: np.ndarray) -> bool:
        d = self._decision
        assert d is not None
        g = self.config.gone_radius_cells
        near = frontier[
            max(d.goal_row - g, 0) : d.goal_row + g + 1, max(d.goal_col - g, 0) : d.goal_col + g + 1
        ]
        return bool(near.any())

    def _due(self, frontier: np.ndarray, ar: int, ac: int, step: int) -> bool:
        cfg = self.config
        d = self._decision
        if d is None or d.outcome == DecisionOutcome.TARGET:
            return True
        distance_m = math.hypot(d.goal_row - ar, d.goal_col - ac) * cfg.resolution_m
        if distance_m <= cfg.reached_distance_m:
            if d.outcome != DecisionOutcome.NO_FRONTIER and self._goal_still_frontier(frontier):
                self._blacklist.append((d.goal_row, d.goal_col))
            return True
        if step - self._planned_step >= cfg.replan_every_steps:
            # Near a frontier that is still there, a periodic re-plan would drop it (it lies
            # inside the exclusion radius) for one on the other side, and the agent would swing
            # between the two for ever: keep it until it is reached or gone.
            still = d.outcome != DecisionOutcome.NO_FRONTIER and self._goal_still_frontier(frontier)
            if still and distance_m <= cfg.exclude_radius_m:
                self._planned_step = step
                return False
            return True
        if d.outcome == DecisionOutcome.NO_FRONTIER:
            return False
        return not self._goal_still_frontier(frontier)

    def _without_blacklisted(self, frontier: np.ndarray) -> np.ndarray:
        if not self._blacklist:
            return frontier
        r = max(1, round(self.config.blacklist_radius_m / self.config.resolution_m))
        out = frontier.copy()
        h, w = out.shape
        for row, col in self._blacklist:
            out[max(row - r, 0) : min(row + r + 1, h), max(col - r, 0) : min(col + r + 1, w)] = (
                False
            )
        return out

    def select(
        self,
        semantic_map: np.ndarray,
        agent_row: float,
        agent_col: float,
        agent_yaw_rad: float,
        step: int,
    ) -> GoalDecision:
        found = self.target_goal(semantic_map, agent_row, agent_col, step)
        if found is not None:
            return found
        return self.explore(semantic_map, agent_row, agent_col, step)

    def target_goal(
        self, semantic_map: np.ndarray, agent_row: float, agent_col: float, step: int
    ) -> GoalDecision | None:
        """The TARGET decision when the target is mapped (and not given up on), else None.

        The first half of :meth:`select`; other policies call it to go to the target exactly as
        FBE does (its give-up rule included), then choose their own goal when it is None."""
        if self._target is None:
            raise RuntimeError("FrontierPolicy.select before reset(target_index)")
        semantic_map = check_semantic_map(semantic_map)
        ar, ac = _agent_cell(semantic_map.shape[1:], agent_row, agent_col)
        target = semantic_map[ONLINE_CATEGORY_OFFSET + self._target] > 0
        if self._ignored is not None:
            target &= ~self._ignored
        if target.any() and not self._give_up_on(target, ar, ac, step):
            self._decision = _target_decision(target, ar, ac)
            return self._decision
        return None

    def explore(
        self, semantic_map: np.ndarray, agent_row: float, agent_col: float, step: int
    ) -> GoalDecision:
        """The frontier goal, ignoring the target: the second half of :meth:`select` (other
        policies call it as their fallback)."""
        if self._target is None:
            raise RuntimeError("FrontierPolicy.select before reset(target_index)")
        semantic_map = check_semantic_map(semantic_map)
        cfg = self.config
        shape = semantic_map.shape[1:]
        ar, ac = _agent_cell(shape, agent_row, agent_col)
        obstacle = semantic_map[ONLINE_OBSTACLE]
        explored = semantic_map[ONLINE_EXPLORED]
        frontier = frontier_mask(obstacle, explored, dilate_free_cells=cfg.dilate_free_cells)
        frontier = frontier_clusters(frontier).mask(cfg.min_cluster_cells)
        if not self._due(frontier, ar, ac, step):
            kept = self._decision
            assert kept is not None
            self._decision = kept.kept()
            return self._decision

        frontier = self._without_blacklisted(frontier)
        trav = traversible_map(
            obstacle,
            obstacle_dilation_cells=cfg.obstacle_dilation_cells,
            visited=semantic_map[ONLINE_PAST_LOCATIONS] > 0 if cfg.free_visited else None,
            agent_cell=(ar, ac),
        )
        cutoff_cells = cfg.value_cutoff_m / cfg.resolution_m
        choice = nearest_reachable_frontier(
            trav,
            frontier,
            ar,
            ac,
            reach_cells=cfg.reach_cells,
            exclude_radius_cells=round(cfg.exclude_radius_m / cfg.resolution_m),
            initial_limit_cells=cutoff_cells,
        )
        self._planned_step = step
        if choice is None:
            row, col = random_reachable_cell(
                trav,
                ar,
                ac,
                self._rng,
                exclude_radius_cells=round(cfg.exclude_radius_m / cfg.resolution_m),
            )
            self._decision = GoalDecision(
                goal_mask=_single_cell(shape, row, col),
                goal_row=row,
                goal_col=col,
                source=GoalSource.FRONTIER,
                target_found=False,
                value_map=None,
                outcome=DecisionOutcome.NO_FRONTIER,
            )
            return self._decision

        reach = choice.reach.to_grid()
        value = np.clip((cutoff_cells - reach) / cutoff_cells, 0.0, 1.0)
        value = np.where(frontier & np.isfinite(reach), value, 0.0).astype(np.float32)
        self._decision = GoalDecision(
            goal_mask=_single_cell(shape, choice.row, choice.col),
            goal_row=choice.row,
            goal_col=choice.col,
            source=GoalSource.FRONTIER,
            target_found=False,
            value_map=_read_only(value),
            outcome=DecisionOutcome.NEW_GOAL,
        )
        return self._decision


@dataclass(frozen=True)
class RandomPolicyConfig:
    """Random-goal baseline settings."""

    resolution_m: float = 0.05
    resample_every_steps: int = 25  # SemExp's global-goal period
    exclude_radius_m: float = 1.0
    reached_distance_m: float = 0.75
    obstacle_dilation_cells: int = 3
    go_to_target: bool = True
    seed: int = 0

    def __post_init__(self) -> None:
        if not self.resolution_m > 0:
            raise ValueError(f"resolution_m must be > 0, got {self.resolution_m}")
        if self.resample_every_steps < 1:
            raise ValueError(f"resample_every_steps must be >= 1, got {self.resample_every_steps}")


class RandomPolicy:
    """A random reachable goal cell, resampled periodically; the target once it is mapped."""

    def __init__(self, config: RandomPolicyConfig | None = None) -> None:
        self.config = config or RandomPolicyConfig()
        self._rng = np.random.default_rng(self.config.seed)
        self._target: int | None = None
        self._decision: GoalDecision | None = None
        self._sampled_step = 0

    def reset(self, target_index: int, seed: int | None = None) -> None:
        self._target = check_target_index(target_index)
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self._decision = None
        self._sampled_step = 0

    def select(
        self,
        semantic_map: np.ndarray,
        agent_row: float,
        agent_col: float,
        agent_yaw_rad: float,
        step: int,
    ) -> GoalDecision:
        if self._target is None:
            raise RuntimeError("RandomPolicy.select before reset(target_index)")
        semantic_map = check_semantic_map(semantic_map)
        cfg = self.config
        shape = semantic_map.shape[1:]
        ar, ac = _agent_cell(shape, agent_row, agent_col)
        if cfg.go_to_target:
            target = semantic_map[ONLINE_CATEGORY_OFFSET + self._target] > 0
            if target.any():
                self._decision = _target_decision(target, ar, ac)
                return self._decision
        d = self._decision
        due = (
            d is None
            or d.outcome == DecisionOutcome.TARGET
            or step - self._sampled_step >= cfg.resample_every_steps
            or math.hypot(d.goal_row - ar, d.goal_col - ac) * cfg.resolution_m
            <= cfg.reached_distance_m
        )
        if not due:
            assert d is not None
            self._decision = GoalDecision(
                goal_mask=d.goal_mask,
                goal_row=d.goal_row,
                goal_col=d.goal_col,
                source=d.source,
                target_found=False,
                value_map=None,
                outcome=DecisionOutcome.KEPT,
            )
            return self._decision
        trav = traversible_map(
            semantic_map[ONLINE_OBSTACLE],
            obstacle_dilation_cells=cfg.obstacle_dilation_cells,
            agent_cell=(ar, ac),
        )
        row, col = random_reachable_cell(
            trav,
            ar,
            ac,
            self._rng,
            exclude_radius_cells=round(cfg.exclude_radius_m / cfg.resolution_m),
        )
        self._sampled_step = step
        self._decision = GoalDecision(
            goal_mask=_single_cell(shape, row, col),
            goal_row=row,
            goal_col=col,
            source=GoalSource.RANDOM,
            target_found=False,
            value_map=None,
            outcome=DecisionOutcome.NEW_GOAL,
        )
        return self._decision
