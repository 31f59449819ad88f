"""SemExp metrics on hand-made maps with known answers: geodesic distance, Success, SPL, DTS."""

from __future__ import annotations

import math

import numpy as np
import pytest
from skimage.morphology import disk as skimage_disk

from lrognav.messages import EpisodeOutcome
from lrognav.world.house import House, ObjectInstance
from lrognav.world.metrics import (
    SPL,
    DistanceToSuccess,
    EpisodeScorer,
    GoalDistanceField,
    PathLength,
    StepRecord,
    Success,
    UnreachableGoalError,
    bootstrap_ci,
    disk,
    goal_distance_field,
)

RES = 0.05


def make_house(navigable: np.ndarray, objects: dict[str, np.ndarray]) -> House:
    """A house whose object cells are obstacles; no rooms."""
    object_map = np.full(navigable.shape, -1, np.int32)
    instances = []
    for i, (category, mask) in enumerate(objects.items()):
        object_map[mask] = i
        instances.append(ObjectInstance(i, category, 0.0, 0.8))
    nav = navigable & (object_map < 0)
    return House(
        name="metrics-test",
        resolution_m=RES,
        origin_x_m=0.0,
        origin_y_m=0.0,
        navigable=nav,
        obstacle=~nav,
        room_map=np.full(navigable.shape, -1, np.int32),
        rooms=(),
        object_map=object_map,
        objects=tuple(instances),
    )


def x_of_col(col: int) -> float:
    return (col + 0.5) * RES


@pytest.fixture
def corridor() -> House:
    """1 m x 10 m corridor; a full-width chair fills columns 195-199 (x >= 9.75 m).

    The 1 m goal region is every cell within 20 cells of the chair: columns >= 175. Its edge is
    the cell boundary at x = 8.75 m, so a cell in column c < 175 is (174.5 - c) cells from it
    (scikit-fmm with phi = 0 on the region, as SemExp calls it).
    """
    nav = np.ones((20, 200), bool)
    chair = np.zeros_like(nav)
    chair[:, 195:] = True
    return make_house(nav, {"chair": chair})


def test_disk_matches_skimage() -> None:
    for r in (0, 1, 2, 3, 10, 20):
        np.testing.assert_array_equal(disk(r), skimage_disk(r).astype(bool))


def test_straight_corridor_distance_is_exact(corridor: House) -> None:
    field = goal_distance_field(corridor, "chair")
    assert field.region[:, 175:].all() and not field.region[:, :175].any()
    for col in (0, 15, 100, 170):
        for row in (0, 9, 19):
            # The second-order start adds 0.025 m / 3**n at n cells from the edge.
            assert field.distance_m[row, col] == pytest.approx((174.5 - col) * RES, abs=2e-4)
    assert field.distance_m[9, 100] == pytest.approx(74.5 * RES, abs=1e-12)
    # Next to the edge: the values SemExp's FMMPlanner.set_multi_goal gives 1, 2, 3 cells away.
    near = [field.distance_m[9, c] for c in (174, 173, 172)]
    assert near == pytest.approx([0.0333, 0.0778, 0.1259], abs=1e-4)
    assert field.at(x_of_col(180), 0.5) == 0.0
    assert field.at(-1.0, 0.5) == math.inf


def test_field_is_cached_per_house_and_category(corridor: House) -> None:
    assert goal_distance_field(corridor, "chair") is goal_distance_field(corridor, "chair")
    assert goal_distance_field(corridor, "chair", 0.5) is not goal_distance_field(corridor, "chair")
    with pytest.raises(UnreachableGoalError, match="no 'bed'"):
        goal_distance_field(corridor, "bed")


def test_l_shaped_corridor_distance_wraps_the_inner_corner() -> None:
    nav = np.zeros((200, 200), bool)
    nav[0:20, 0:200] = True  # east-west arm, y in [0, 1) m
    nav[0:200, 180:200] = True  # north-south arm, x in [9, 10) m
    bed = np.zeros_like(nav)
    bed[195:, 180:] = True  # across the top of the north arm
    field = GoalDistanceField.compute(nav & ~bed, bed, RES)
    # The region's edge is row 174.5 (cell-centre units). From cell (10, 20) the geodesic runs
    # straight to the inner corner, the corner point of blocked cell (20, 179), then north.
    start = np.array([10.0, 20.0])
    corner = np.array([19.5, 179.5])
    analytic_cells = np.linalg.norm(corner - start) + (174.5 - corner[0])
    assert field.distance_m[10, 20] == pytest.approx(analytic_cells * RES, abs=0.05)
    # In the north arm the front is planar: exact.
    assert field.distance_m[100, 190] == pytest.approx(74.5 * RES, abs=1e-9)


def test_region_reaches_through_walls_as_semexp_dilates_it() -> None:
    nav = np.ones((40, 80), bool)
    nav[:, 40] = False  # a 5 cm wall with no door
    tv = np.zeros_like(nav)
    tv[18:22, 36:39] = True  # a tv just west of the wall
    field = GoalDistanceField.compute(nav & ~tv, tv, RES)
    # East of the wall, within 1 m of the tv: inside the region, distance 0.
    assert field.distance_m[20, 45] == 0.0
    # Farther east: distance to the region's edge through free space only (straight row).
    edge = max(c for c in range(41, 80) if field.region[20, c])
    assert field.distance_m[20, edge + 6] == pytest.approx(5.5 * RES, abs=1e-4)


def test_unreachable_goal_is_inf_and_refused_by_the_scorer() -> None:
    nav = np.zeros((40, 100), bool)
    nav[:, :40] = True  # west room
    nav[:, 60:] = True  # east room, no connection
    couch = np.zeros_like(nav)
    couch[10:15, 90:95] = True
    field = GoalDistanceField.compute(nav & ~couch, couch, RES)
    assert math.isinf(field.at(0.5, 0.5))
    assert np.isfinite(field.at(3.5, 1.0))
    scorer = EpisodeScorer()
    with pytest.raises(UnreachableGoalError, match="cannot reach"):
        scorer.reset(field, 0.5, 0.5)
    with pytest.raises(UnreachableGoalError, match="empty"):
        GoalDistanceField.compute(nav, np.zeros_like(nav), RES)


# ---- Success / SPL / DTS --------------------------------------------------------------------


def walk(scorer: EpisodeScorer, xs: list[float], stop: bool = True) -> None:
    """Move along the corridor's centre line through ``xs``, then STOP where the walk ends."""
    prev = xs[0]
    for x in xs[1:]:
        scorer.update(StepRecord(x, 0.5, abs(x - prev), stopped=False))
        prev = x
    if stop:
        scorer.update(StepRecord(prev, 0.5, 0.0, stopped=True))


def test_stop_just_inside_the_tolerance_succeeds(corridor: House) -> None:
    field = goal_distance_field(corridor, "chair")
    scorer = EpisodeScorer()
    start = x_of_col(15)
    scorer.reset(field, start, 0.5)
    end = x_of_col(173)  # 2 cells from the region: 0.078 m <= 0.1 m
    walk(scorer, list(np.linspace(start, end, 33)))
    r = scorer.result()
    assert r.outcome == EpisodeOutcome.SUCCESS and r.success
    assert r.start_distance_m == pytest.approx(7.975)
    assert r.path_length_m == pytest.approx(7.9)
    assert r.dts_m == pytest.approx(0.0778, abs=1e-4)
    assert r.spl == pytest.approx(1.0)  # P < S: the path stops 0.1 m short of the region
    assert r.spl_poni == pytest.approx(1.0)
    assert r.steps == 33


def test_stop_just_outside_the_tolerance_fails(corridor: House) -> None:
    field = goal_distance_field(corridor, "chair")
    scorer = EpisodeScorer()
    start = x_of_col(15)
    scorer.reset(field, start, 0.5)
    walk(scorer, [start, x_of_col(172)])  # 3 cells: 0.126 m > 0.1 m
    r = scorer.result()
    assert r.outcome == EpisodeOutcome.STOPPED_OUTSIDE and not r.success
    assert r.dts_m == pytest.approx(0.1259, abs=1e-4)
    assert r.spl == 0.0 and r.spl_poni == 0.0


def test_spl_with_a_detour_and_the_poni_variant(corridor: House) -> None:
    field = goal_distance_field(corridor, "chair")
    scorer = EpisodeScorer()
    start = x_of_col(15)  # S = 159.5 cells = 7.975 m
    scorer.reset(field, start, 0.5)
    back = start - 1.0
    goal_x = x_of_col(178)  # inside the region
    walk(scorer, [start, back, start, start + 3.0, start + 3.0 - 1.0, goal_x])
    r = scorer.result()
    p = 1.0 + 1.0 + 3.0 + 1.0 + (goal_x - (start + 2.0))
    assert r.path_length_m == pytest.approx(p)
    assert r.success and r.dts_m == 0.0
    assert r.spl == pytest.approx(7.975 / p)
    assert r.spl_poni == pytest.approx(8.975 / p)  # PONI: S + 1 m


def test_step_limit_ends_the_episode(corridor: House) -> None:
    field = goal_distance_field(corridor, "chair")
    scorer = EpisodeScorer(max_steps=500)
    scorer.reset(field, x_of_col(15), 0.5)
    for i in range(499):
        scorer.update(StepRecord(x_of_col(15), 0.5, 0.0, stopped=False))
        assert not scorer.done, i
    scorer.update(StepRecord(x_of_col(180), 0.5, 8.0, stopped=False))
    assert scorer.done
    r = scorer.result()
    # Inside the region at the limit but never called STOP: no success.
    assert r.outcome == EpisodeOutcome.STEP_LIMIT and not r.success
    assert r.dts_m == 0.0 and r.steps == 500
    with pytest.raises(RuntimeError, match="over"):
        scorer.update(StepRecord(0.5, 0.5, 0.0, stopped=True))


def test_stop_on_the_last_allowed_step_counts(corridor: House) -> None:
    field = goal_distance_field(corridor, "chair")
    scorer = EpisodeScorer(max_steps=3)
    scorer.reset(field, x_of_col(150), 0.5)
    scorer.update(StepRecord(x_of_col(155), 0.5, 0.25, stopped=False))
    scorer.update(StepRecord(x_of_col(160), 0.5, 0.25, stopped=False))
    with pytest.raises(RuntimeError, match="still running"):
        scorer.result()
    scorer.update(StepRecord(x_of_col(160), 0.5, 0.0, stopped=True))
    assert scorer.result().outcome == EpisodeOutcome.STOPPED_OUTSIDE


def test_measures_are_usable_alone(corridor: House) -> None:
    field = goal_distance_field(corridor, "chair")
    measures = Success(), SPL(), DistanceToSuccess(), PathLength()
    for m in measures:
        m.reset(field, x_of_col(170), 0.5)
    assert measures[2].get() == pytest.approx(0.225, abs=2e-4)
    for m in measures:
        m.update(StepRecord(x_of_col(175), 0.5, 0.25, stopped=True))
    # S = 0.225 m, P = 0.25 m.
    assert [m.get() for m in measures] == pytest.approx([1.0, 0.9, 0.0, 0.25], abs=1e-3)
    with pytest.raises(ValueError, match="path increment"):
        measures[3].update(StepRecord(0.0, 0.0, -1.0, stopped=False))


def test_spl_is_zero_when_the_start_is_in_the_region(corridor: House) -> None:
    # SemExp: S = 0 and P starts at 1e-5, so S / max(P, S) = 0; PONI's S + 1 m gives 1.
    field = goal_distance_field(corridor, "chair")
    scorer = EpisodeScorer()
    scorer.reset(field, x_of_col(180), 0.5)
    scorer.update(StepRecord(x_of_col(180), 0.5, 0.0, stopped=True))
    r = scorer.result()
    assert r.success and r.spl == 0.0 and r.spl_poni == pytest.approx(1.0)


# ---- confidence intervals -------------------------------------------------------------------


def test_bootstrap_ci() -> None:
    rng = np.random.default_rng(0)
    values = rng.integers(0, 2, 400).astype(float)
    mean, lo, hi = bootstrap_ci(values, seed=1)
    assert mean == pytest.approx(values.mean())
    assert lo < mean < hi
    se = math.sqrt(mean * (1 - mean) / values.size)
    assert hi - lo == pytest.approx(2 * 1.96 * se, rel=0.1)
    assert bootstrap_ci(values, seed=1) == (mean, lo, hi)
    assert bootstrap_ci([0.5] * 10, n_resamples=100) == (0.5, 0.5, 0.5)
    with pytest.raises(ValueError, match="at least one"):
        bootstrap_ci([])
    with pytest.raises(ValueError, match="finite"):
        bootstrap_ci([1.0, math.inf])
