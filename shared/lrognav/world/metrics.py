"""ObjectNav metrics exactly as SemExp computes them (lrog_spec 2.3 and 8).

Consumes a ground-truth traversible grid (for Gibson ``House.navigable``, which is already the
floor dilated by disk(2)), a goal mask (every cell of the goal category) and the agent's positions
step by step; produces a per-episode goal distance field, the episode's Success, SPL (and PONI's
variant), DTS and path length, and bootstrap confidence intervals over an episode set.

Definitions (SemExp ``objectgoal_env.py``):
- goal region = goal cells dilated by ``disk(round(goal_radius_m / resolution))`` (1.0 m, 20
  cells). The region's cells are added to the FMM domain even where they are not traversible
  (SemExp's ``set_multi_goal`` writes 0 into the masked array, which unmasks them), so the
  region is "within 1 m of the object, through walls".
- geodesic distance = scikit-fmm ``distance`` (order 2) of ``phi`` = 0 on the region, 1
  elsewhere on the domain, masked off it, ``dx = resolution_m``; bit-for-bit SemExp's
  ``FMMPlanner.set_multi_goal`` divided by 20. It measures to the region's edge (cell
  boundary): a cell n cells from the nearest region cell reads (n - 0.5) cells plus the
  second-order start's 0.025 m / 3**n, i.e. 0.033, 0.078, 0.126 m at n = 1, 2, 3, so "within
  0.1 m" means "at most two cells out". A position is read at the cell that contains it. Cells
  the front cannot reach are ``inf`` (SemExp fills them with max + 1).
- Success = the agent called STOP and the distance there is <= ``stop_tolerance_m`` (0.1 m).
- SPL = Success * S / max(P, S), S = geodesic start distance, P = accumulated path length
  (SemExp starts P at 1e-5; with S = 0 SPL is 0, as there). PONI's variant (``spl_poni``) adds
  ``object_boundary_m`` (1.0 m) to S, as PONI's evaluation does; reported as its own number.
- DTS = the distance at the final position (0 inside the region).
- The episode ends at STOP or after ``max_steps`` (500) actions, STOP included.
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import skfmm
from scipy import ndimage

from lrognav.errors import LrognavError
from lrognav.grid import disk as grid_disk
from lrognav.messages import EpisodeOutcome
from lrognav.world.house import House

# The goal region: every cell of the target's channel dilated by this (SemExp's
# ``success_dist``); also what SemExp's and PONI's SPL add to the start distance.
GOAL_RADIUS_M = 1.0
# A STOP counts as success within this geodesic distance of the goal region (SemExp's
# ``success_distance``).
STOP_TOLERANCE_M = 0.1
MAX_STEPS = 500
# SemExp's ``self.path_length = 1e-5`` at reset: keeps S / P finite.
PATH_LENGTH_START_M = 1e-5
# FMM distances of whole cells come back with round-off (2.9999999999999991 cells).
_DIST_TOL_M = 1e-6


class UnreachableGoalError(LrognavError, ValueError):
    """The goal region cannot be reached from a position (or does not exist)."""


def disk(radius_cells: int) -> np.ndarray:
    """The SemExp disc (:func:`lrognav.grid.disk`), bool."""
    return grid_disk(radius_cells)


@dataclass(frozen=True, eq=False)
class GoalDistanceField:
    """Geodesic distance (m) from every cell to the goal region; ``inf`` where unreachable."""

    distance_m: np.ndarray
    region: np.ndarray
    resolution_m: float
    origin_x_m: float
    origin_y_m: float

    @classmethod
    def compute(
        cls,
        traversible: np.ndarray,
        goal_mask: np.ndarray,
        resolution_m: float,
        origin_x_m: float = 0.0,
        origin_y_m: float = 0.0,
        goal_radius_m: float = GOAL_RADIUS_M,
    ) -> GoalDistanceField:
        traversible = np.asarray(traversible, bool)
        goal_mask = np.asarray(goal_mask, bool)
        if traversible.shape != goal_mask.shape or traversible.ndim != 2:
            raise ValueError(
                f"traversible {traversible.shape} and goal mask {goal_mask.shape} must be the "
                "same 2-D shape"
            )
        if not goal_mask.any():
            raise UnreachableGoalError("the goal mask is empty: no cell of the goal category")
        radius_cells = int(round(goal_radius_m / resolution_m))
        region = (
            ndimage.binary_dilation(goal_mask, disk(radius_cells)) if radius_cells else goal_mask
        )
        domain = traversible | region
        phi = np.ma.MaskedArray(np.where(region, 0.0, 1.0), mask=~domain)
        if region.all():
            dist = np.zeros(region.shape)
        else:
            d = skfmm.distance(phi, dx=resolution_m)
            dist = np.ma.filled(np.ma.asarray(d, dtype=float), np.inf)
        dist = np.where(region, 0.0, dist)
        dist.setflags(write=False)
        region.setflags(write=False)
        return cls(dist, region, float(resolution_m), float(origin_x_m), float(origin_y_m))

    @classmethod
    def for_house(
        cls,
        house: House,
        goal_mask: np.ndarray,
        goal_radius_m: float = GOAL_RADIUS_M,
        traversible: np.ndarray | None = None,
    ) -> GoalDistanceField:
        trav = house.navigable if traversible is None else traversible
        return cls.compute(
            trav, goal_mask, house.resolution_m, house.origin_x_m, house.origin_y_m, goal_radius_m
        )

    def cell(self, x_m: float, y_m: float) -> tuple[int, int]:
        return (
            int(math.floor((y_m - self.origin_y_m) / self.resolution_m)),
            int(math.floor((x_m - self.origin_x_m) / self.resolution_m)),
        )

    def at(self, x_m: float, y_m: float) -> float:
        """Geodesic distance (m) at a world point; ``inf`` off the grid or unreachable."""
        row, col = self.cell(x_m, y_m)
        h, w = self.distance_m.shape
        if not (0 <= row < h and 0 <= col < w):
            return math.inf
        return float(self.distance_m[row, col])

    @property
    def reachable(self) -> np.ndarray:
        return np.isfinite(self.distance_m)


_FIELD_CACHE: weakref.WeakKeyDictionary[House, dict[tuple, GoalDistanceField]] = (
    weakref.WeakKeyDictionary()
)


def goal_distance_field(
    house: House, category: str, goal_radius_m: float = GOAL_RADIUS_M
) -> GoalDistanceField:
    """The distance field to ``category``'s goal region on ``house.navigable``, cached per house.

    Raises :class:`UnreachableGoalError` when the house has no instance of the category.
    """
    per_house = _FIELD_CACHE.setdefault(house, {})
    key = (category, float(goal_radius_m))
    field = per_house.get(key)
    if field is None:
        mask = house.category_mask(category)
        if not mask.any():
            raise UnreachableGoalError(f"house {house.name} has no {category!r}")
        field = GoalDistanceField.for_house(house, mask, goal_radius_m)
        per_house[key] = field
    return field


# ---- measures (habitat-style reset / update / get) ------------------------------------------


@dataclass(frozen=True)
class StepRecord:
    """What the scorer needs from one action: where the agent is now, how far it went."""

    x_m: float
    y_m: float
    path_increment_m: float
    stopped: bool


class Measure(Protocol):
    def reset(self, field: GoalDistanceField, start_x_m: float, start_y_m: float) -> None: ...

    def update(self, step: StepRecord) -> None: ...

    def get(self) -> float: ...


class PathLength:
    """Accumulated path length P (m), starting at 0 (SemExp's 1e-5 lives in :class:`SPL`)."""

    def __init__(self) -> None:
        self._value = 0.0

    def reset(self, field: GoalDistanceField, start_x_m: float, start_y_m: float) -> None:
        self._value = 0.0

    def update(self, step: StepRecord) -> None:
        if step.path_increment_m < 0 or not math.isfinite(step.path_increment_m):
            raise ValueError(f"path increment must be finite and >= 0, got {step.path_increment_m}")
        self._value += step.path_increment_m

    def get(self) -> float:
        return self._value


class DistanceToSuccess:
    """DTS: geodesic distance (m) from the current position to the goal region."""

    def __init__(self) -> None:
        self._field: GoalDistanceField | None = None
        self._value = math.inf

    def reset(self, field: GoalDistanceField, start_x_m: float, start_y_m: float) -> None:
        self._field = field
        self._value = field.at(start_x_m, start_y_m)

    def update(self, step: StepRecord) -> None:
        if self._field is None:
            raise RuntimeError("DistanceToSuccess.update before reset")
        self._value = self._field.at(step.x_m, step.y_m)

    def get(self) -> float:
        return self._value


class Success:
    """1.0 once the agent has called STOP within ``stop_tolerance_m`` of the region."""

    def __init__(self, stop_tolerance_m: float = STOP_TOLERANCE_M) -> None:
        self.stop_tolerance_m = stop_tolerance_m
        self._dts = DistanceToSuccess()
        self._value = 0.0

    def reset(self, field: GoalDistanceField, start_x_m: float, start_y_m: float) -> None:
        self._dts.reset(field, start_x_m, start_y_m)
        self._value = 0.0

    def update(self, step: StepRecord) -> None:
        self._dts.update(step)
        if step.stopped:
            self._value = float(self._dts.get() <= self.stop_tolerance_m + _DIST_TOL_M)

    def get(self) -> float:
        return self._value


class SPL:
    """Success * S / max(P, S); ``boundary_m`` = 1.0 gives PONI's S + 1 m variant."""

    def __init__(self, stop_tolerance_m: float = STOP_TOLERANCE_M, boundary_m: float = 0.0) -> None:
        self.boundary_m = boundary_m
        self._success = Success(stop_tolerance_m)
        self._path = PathLength()
        self._start_m = math.inf

    @property
    def start_distance_m(self) -> float:
        """S, including ``boundary_m``."""
        return self._start_m

    def reset(self, field: GoalDistanceField, start_x_m: float, start_y_m: float) -> None:
        self._success.reset(field, start_x_m, start_y_m)
        self._path.reset(field, start_x_m, start_y_m)
        self._start_m = field.at(start_x_m, start_y_m) + self.boundary_m

    def update(self, step: StepRecord) -> None:
        self._success.update(step)
        self._path.update(step)

    def get(self) -> float:
        if not self._success.get():
            return 0.0
        path = PATH_LENGTH_START_M + self._path.get()
        return self._start_m / max(path, self._start_m)


@dataclass(frozen=True)
class EpisodeResult:
    """The SemExp metrics of one finished episode."""

    outcome: EpisodeOutcome
    success: bool
    spl: float
    spl_poni: float
    dts_m: float
    path_length_m: float
    start_distance_m: float
    steps: int


class EpisodeScorer:
    """Success, SPL (both variants), DTS and path length of one episode, plus its end rule."""

    def __init__(
        self,
        max_steps: int = MAX_STEPS,
        stop_tolerance_m: float = STOP_TOLERANCE_M,
        object_boundary_m: float = GOAL_RADIUS_M,
    ) -> None:
        if max_steps <= 0:
            raise ValueError(f"max_steps must be positive, got {max_steps}")
        self.max_steps = max_steps
        self.success = Success(stop_tolerance_m)
        self.spl = SPL(stop_tolerance_m)
        self.spl_poni = SPL(stop_tolerance_m, boundary_m=object_boundary_m)
        self.dts = DistanceToSuccess()
        self.path_length = PathLength()
        self._measures: tuple[Measure, ...] = (
            self.success,
            self.spl,
            self.spl_poni,
            self.dts,
            self.path_length,
        )
        self._steps = 0
        self._stopped = False
        self._started = False

    def reset(self, field: GoalDistanceField, start_x_m: float, start_y_m: float) -> None:
        """Start an episode; raises :class:`UnreachableGoalError` for an unreachable start."""
        start = field.at(start_x_m, start_y_m)
        if not math.isfinite(start):
            raise UnreachableGoalError(
                f"start ({start_x_m:.3f}, {start_y_m:.3f}) m cannot reach the goal region on the "
                "traversible map"
            )
        for m in self._measures:
            m.reset(field, start_x_m, start_y_m)
        self._steps = 0
        self._stopped = False
        self._started = True

    @property
    def steps(self) -> int:
        return self._steps

    @property
    def done(self) -> bool:
        return self._stopped or self._steps >= self.max_steps

    def update(self, step: StepRecord) -> None:
        """Record one action (STOP included) and where it left the agent."""
        if not self._started:
            raise RuntimeError("EpisodeScorer.update before reset")
        if self.done:
            raise RuntimeError("the episode is over; reset the scorer first")
        self._steps += 1
        self._stopped = step.stopped
        for m in self._measures:
            m.update(step)

    def result(self) -> EpisodeResult:
        if not self.done:
            raise RuntimeError(f"the episode is still running (step {self._steps})")
        success = bool(self.success.get())
        if success:
            outcome = EpisodeOutcome.SUCCESS
        elif self._stopped:
            outcome = EpisodeOutcome.STOPPED_OUTSIDE
        else:
            outcome = EpisodeOutcome.STEP_LIMIT
        return EpisodeResult(
            outcome=outcome,
            success=success,
            spl=self.spl.get(),
            spl_poni=self.spl_poni.get(),
            dts_m=self.dts.get(),
            path_length_m=self.path_length.get(),
            start_distance_m=self.spl.start_distance_m,
            steps=self._steps,
        )


# ---- confidence intervals ------------------------------------------------------------------


def bootstrap_ci(
    values: np.ndarray | list[float],
    n_resamples: int = 10000,
    seed: int = 0,
    confidence: float = 0.95,
) -> tuple[float, float, float]:
    """(mean, lo, hi): the mean and its percentile-bootstrap confidence interval."""
    x = np.asarray(values, dtype=float).ravel()
    if x.size == 0:
        raise ValueError("bootstrap_ci needs at least one value")
    if not np.all(np.isfinite(x)):
        raise ValueError("bootstrap_ci values must be finite")
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    if n_resamples <= 0:
        raise ValueError(f"n_resamples must be positive, got {n_resamples}")
    rng = np.random.default_rng(seed)
    means = np.empty(n_resamples)
    # Chunks bound the index matrix to ~8 MB whatever the episode count.
    chunk = max(1, 1_000_000 // x.size)
    for i in range(0, n_resamples, chunk):
        j = min(n_resamples, i + chunk)
        idx = rng.integers(0, x.size, size=(j - i, x.size))
        means[i:j] = x[idx].mean(axis=1)
    alpha = (1.0 - confidence) / 2.0
    lo, hi = np.quantile(means, [alpha, 1.0 - alpha])
    return float(x.mean()), float(lo), float(hi)
