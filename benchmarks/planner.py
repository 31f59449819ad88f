"""Planner benchmarks: a local-planner step with the windowed FMM against SemExp's whole-map FMM,
and frontier extraction / frontier goal selection, on 480 x 480 and 960 x 960 maps.

Scene: a synthetic house (a grid of 4 m rooms, 10 cm walls, 1 m doors, some furniture) filling
half the map's side, the rest unknown (traversible, as in SemExp). A point agent drives with the
windowed planner's own actions (0.25 m forward, 30 deg turns, blocked forward = no motion) toward
random goal cells in the house, a new goal after STOP or 60 steps; the obstacle map it plans on
is revealed progressively through a 3 m, 80 deg view cone (SemExp's 79 deg camera) at every
pose, so the traversible map changes on most steps, turns included, as with a real mapper. The reference planner
(``PlannerConfig(windowed=False)``: one scikit-fmm call over the whole padded map per step, as
SemExp) receives exactly the same inputs; the script checks every decision is identical.

Prints per map size: one bare scikit-fmm distance call on the whole map (context), planner step
median and p90 for both modes and their ratio, the windowed mode without field reuse (the
window alone), how often the field was reused, frontier mask + clusters, and one FrontierPolicy re-plan (nearest reachable frontier + value map).
Run: .venv/bin/python benchmarks/planner.py [--steps N] [--sizes 480 960] [--seed S]
"""

from __future__ import annotations

import argparse
import math
import statistics
import time

import numpy as np
import skfmm

from lrognav.categories import ONLINE_MAP_CHANNELS
from lrognav.mapping.snapshot import GridPose
from lrognav.messages import DiscreteAction
from lrognav.planning import (
    FieldSource,
    FrontierPolicy,
    LocalPlanner,
    PlannerConfig,
    PlanStatus,
    frontier_clusters,
    frontier_mask,
)

RESOLUTION_M = 0.05
ROOM_CELLS = 80  # 4 m
WALL_CELLS = 2
DOOR_CELLS = 20
REVEAL_CELLS = 60  # 3 m
HALF_FOV_RAD = math.radians(40.0)


def synthetic_house(n: int, rng: np.random.Generator) -> np.ndarray:
    """Obstacle map (n, n) float32 of a room grid in the middle of the map."""
    obstacle = np.zeros((n, n), dtype=np.float32)
    side = (n // 2) // ROOM_CELLS * ROOM_CELLS
    o = (n - side) // 2
    k = side // ROOM_CELLS
    for i in range(k + 1):
        a = o + i * ROOM_CELLS
        obstacle[a : a + WALL_CELLS, o : o + side + WALL_CELLS] = 1
        obstacle[o : o + side + WALL_CELLS, a : a + WALL_CELLS] = 1
    for i in range(k):
        for j in range(k):
            r, c = o + i * ROOM_CELLS, o + j * ROOM_CELLS
            if j + 1 < k or rng.random() < 0.2:  # door in the east wall
                d = r + int(rng.integers(10, ROOM_CELLS - DOOR_CELLS - 10))
                obstacle[d : d + DOOR_CELLS, c + ROOM_CELLS : c + ROOM_CELLS + WALL_CELLS] = 0
            if i + 1 < k or rng.random() < 0.2:  # door in the north wall
                d = c + int(rng.integers(10, ROOM_CELLS - DOOR_CELLS - 10))
                obstacle[r + ROOM_CELLS : r + ROOM_CELLS + WALL_CELLS, d : d + DOOR_CELLS] = 0
            for _ in range(2):  # furniture away from the doors' middle band
                h, w = rng.integers(8, 24, 2)
                fr = r + int(rng.integers(WALL_CELLS, ROOM_CELLS - h))
                fc = c + int(rng.integers(WALL_CELLS, ROOM_CELLS - w))
                if abs(fr - (r + ROOM_CELLS // 2)) > 15 and abs(fc - (c + ROOM_CELLS // 2)) > 15:
                    obstacle[fr : fr + h, fc : fc + w] = 1
    return obstacle


def free_house_cell(obstacle: np.ndarray, rng: np.random.Generator) -> tuple[int, int]:
    n = obstacle.shape[0]
    side = (n // 2) // ROOM_CELLS * ROOM_CELLS
    o = (n - side) // 2
    while True:
        r, c = (int(v) for v in rng.integers(o + 8, o + side - 8, 2))
        if not obstacle[r - 6 : r + 7, c - 6 : c + 7].any():
            return r, c


def step_agent(obstacle: np.ndarray, pose: GridPose, action: DiscreteAction) -> GridPose:
    if action == DiscreteAction.TURN_LEFT:
        return GridPose(pose.row, pose.col, pose.yaw_rad + math.radians(30))
    if action == DiscreteAction.TURN_RIGHT:
        return GridPose(pose.row, pose.col, pose.yaw_rad - math.radians(30))
    if action == DiscreteAction.STOP:
        return pose
    for k in range(1, 11):
        t = 5.0 * k / 10
        r, c = pose.row + t * math.sin(pose.yaw_rad), pose.col + t * math.cos(pose.yaw_rad)
        if obstacle[int(r), int(c)] > 0.5:
            return pose
    return GridPose(
        pose.row + 5.0 * math.sin(pose.yaw_rad),
        pose.col + 5.0 * math.cos(pose.yaw_rad),
        pose.yaw_rad,
    )


def quantiles_ms(samples_s: list[float]) -> tuple[float, float]:
    ordered = sorted(samples_s)
    p90 = ordered[min(len(ordered) - 1, int(math.ceil(0.9 * len(ordered))) - 1)]
    return statistics.median(ordered) * 1e3, p90 * 1e3


def view_cone(yaw_rad: float) -> np.ndarray:
    """Cells within REVEAL_CELLS and HALF_FOV_RAD of the heading, centred on the agent."""
    yy, xx = np.mgrid[-REVEAL_CELLS : REVEAL_CELLS + 1, -REVEAL_CELLS : REVEAL_CELLS + 1]
    off = np.abs(np.remainder(np.arctan2(yy, xx) - yaw_rad + math.pi, 2 * math.pi) - math.pi)
    cone = (yy * yy + xx * xx <= REVEAL_CELLS * REVEAL_CELLS) & (off <= HALF_FOV_RAD)
    cone[REVEAL_CELLS - 3 : REVEAL_CELLS + 4, REVEAL_CELLS - 3 : REVEAL_CELLS + 4] = True
    return cone


def bench_planner(n: int, steps: int, seed: int) -> dict[str, float]:
    rng = np.random.default_rng(seed)
    truth = synthetic_house(n, rng)
    planners = {
        "win": LocalPlanner(),
        "win_noreuse": LocalPlanner(PlannerConfig(reuse_field=False)),
        "full": LocalPlanner(PlannerConfig(windowed=False)),
    }
    r, c = free_house_cell(truth, rng)
    pose = GridPose(r + 0.5, c + 0.5, 0.0)
    goal = np.zeros((n, n), dtype=bool)
    goal[free_house_cell(truth, rng)] = True
    goal_age = 0
    revealed = np.zeros((n, n), dtype=bool)
    times: dict[str, list[float]] = {k: [] for k in planners}
    reused = mismatches = no_path = 0
    runs: list[int] = []
    for _ in range(steps):
        ar, ac = int(pose.row), int(pose.col)
        revealed[
            ar - REVEAL_CELLS : ar + REVEAL_CELLS + 1, ac - REVEAL_CELLS : ac + REVEAL_CELLS + 1
        ] |= view_cone(pose.yaw_rad)
        seen = np.where(revealed, truth, 0.0).astype(np.float32)
        out = {}
        for name, planner in planners.items():
            t0 = time.perf_counter()
            out[name] = planner.plan(seen, goal, pose.row, pose.col, pose.yaw_rad, True)
            times[name].append(time.perf_counter() - t0)
        a = out["win"]
        if out["win_noreuse"].field_source == FieldSource.MARCHED:
            runs.append(out["win_noreuse"].fmm_runs)
        reused += a.field_source == FieldSource.REUSED
        no_path += a.status == PlanStatus.NO_PATH
        decisions = {
            (s.action, s.stg_row, s.stg_col, s.replan, s.status, s.distance_m) for s in out.values()
        }
        mismatches += len(decisions) != 1
        goal_age += 1
        if a.stop or goal_age >= 60:
            goal = np.zeros((n, n), dtype=bool)
            goal[free_house_cell(truth, rng)] = True
            goal_age = 0
            continue
        new_pose = step_agent(truth, pose, a.action)
        for planner in planners.values():
            planner.observe_motion(pose, new_pose, a.action)
        pose = new_pose
    result: dict[str, float] = {
        "reused": reused / steps,
        "mismatches": mismatches,
        "no_path": no_path,
        "runs": statistics.mean(runs) if runs else 0.0,
    }
    for name, samples in times.items():
        result[f"{name}_med"], result[f"{name}_p90"] = quantiles_ms(samples)
    return result


def bench_bare_fmm(n: int, seed: int, repeats: int = 5) -> float:
    rng = np.random.default_rng(seed)
    obstacle = synthetic_house(n, rng) > 0.5
    phi = np.ones((n, n))
    r, c = free_house_cell(obstacle.astype(np.float32), rng)
    phi[r, c] = 0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        skfmm.distance(np.ma.MaskedArray(phi, obstacle), dx=1)
        times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1e3


def bench_frontiers(n: int, seed: int, repeats: int = 7) -> tuple[float, float]:
    rng = np.random.default_rng(seed)
    truth = synthetic_house(n, rng)
    r, c = free_house_cell(truth, rng)
    explored = np.zeros((n, n), dtype=np.float32)
    explored[r - 100 : r + 100, c - 100 : c + 100] = 1  # a 10 m x 10 m explored square
    m = np.zeros((len(ONLINE_MAP_CHANNELS), n, n), dtype=np.float32)
    m[0] = truth * explored
    m[1] = explored
    t_mask = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        frontier_clusters(frontier_mask(m[0], m[1])).mask(5)
        t_mask.append(time.perf_counter() - t0)
    t_select = []
    for i in range(max(3, repeats // 2)):
        policy = FrontierPolicy()
        policy.reset(3)
        t0 = time.perf_counter()
        policy.select(m, r + 0.5, c + 0.5, 0.0, i)
        t_select.append(time.perf_counter() - t0)
    return statistics.median(t_mask) * 1e3, statistics.median(t_select) * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=120, help="planner steps per map size")
    parser.add_argument("--sizes", type=int, nargs="+", default=[480, 960])
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    for n in args.sizes:
        steps = args.steps if n <= 480 else max(args.steps // 2, 10)
        bare = bench_bare_fmm(n, args.seed)
        p = bench_planner(n, steps, args.seed)
        f_mask, f_select = bench_frontiers(n, args.seed)
        print(f"== {n} x {n} ({n * RESOLUTION_M:.0f} m), {steps} planner steps ==")
        print(f"  bare scikit-fmm distance, whole map   {bare:8.1f} ms")
        print(
            f"  planner step, windowed          median {p['win_med']:7.1f} ms  "
            f"p90 {p['win_p90']:7.1f} ms  (field reused on {100 * p['reused']:.0f} % of steps)"
        )
        print(
            f"  planner step, windowed no reuse median {p['win_noreuse_med']:7.1f} ms  "
            f"p90 {p['win_noreuse_p90']:7.1f} ms  ({p['runs']:.2f} FMM runs per step)"
        )
        print(
            f"  planner step, full-map FMM      median {p['full_med']:7.1f} ms  "
            f"p90 {p['full_p90']:7.1f} ms"
        )
        print(
            f"  full / windowed                 median {p['full_med'] / p['win_med']:7.2f} x   "
            f"p90 {p['full_p90'] / p['win_p90']:7.2f} x"
        )
        print(
            f"  full / windowed no reuse        median "
            f"{p['full_med'] / p['win_noreuse_med']:7.2f} x   "
            f"p90 {p['full_p90'] / p['win_noreuse_p90']:7.2f} x"
        )
        print(
            f"  decisions differing between the three: {p['mismatches']} of {steps}  "
            f"(NO_PATH steps: {p['no_path']})"
        )
        print(f"  frontier mask + clusters               {f_mask:8.1f} ms")
        print(f"  FrontierPolicy re-plan (FMM + value)   {f_select:8.1f} ms")


if __name__ == "__main__":
    main()
