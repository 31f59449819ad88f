"""The agent's body (issue 14): its centre keeps the radius from everything the renderer draws,
Gibson walls stand where they stop it, and goal objects are never sealed. Real houses, real
motion and real MuJoCo renders (MUJOCO_GL=egl); clearances are checked against a brute-force
point-to-square distance computed here, not with the footprint's own code."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy import ndimage

from lrognav.messages import DiscreteAction, Pose2D
from lrognav.world.body import AGENT_RADIUS_M, BodyFootprint, rendered_geometry
from lrognav.world.house import House
from lrognav.world.motion import KinematicAgent
from lrognav.world.procedural import generate_house
from lrognav.world.visibility import goal_reachable_by_body, target_visibility


def _clearance_brute_m(house: House, x_m: float, y_m: float) -> float:
    """Distance from a point to the nearest rendered geometry cell square, or off the grid."""
    geo = rendered_geometry(house)
    res = house.resolution_m
    u, v = (x_m - house.origin_x_m) / res, (y_m - house.origin_y_m) / res
    k = int(math.ceil(AGENT_RADIUS_M / res)) + 2
    col, row = int(math.floor(u)), int(math.floor(v))
    h, w = house.shape
    best = math.inf
    for r in range(row - k, row + k + 1):
        for c in range(col - k, col + k + 1):
            if 0 <= r < h and 0 <= c < w and not geo[r, c]:
                continue
            dx = max(c - u, 0.0, u - (c + 1))
            dy = max(r - v, 0.0, v - (r + 1))
            best = min(best, math.hypot(dx, dy) * res)
    return best


def _check_every_valid_cell(house: House, stride: int = 1) -> BodyFootprint:
    fp = BodyFootprint.for_house(house)
    rows, cols = np.nonzero(fp.valid_cells)
    assert rows.size > 100
    # The brute-force check only needs the cells next to geometry; far ones pass trivially.
    near = ndimage.binary_dilation(rendered_geometry(house), iterations=6)[rows, cols]
    rows, cols = rows[near][::stride], cols[near][::stride]
    for r, c in zip(rows.tolist(), cols.tolist(), strict=True):
        x, y = house.cell_to_world(r, c)
        assert _clearance_brute_m(house, x, y) >= AGENT_RADIUS_M - 1e-9, (house.name, r, c)
        assert house.navigable[r, c]
    return fp


def _random_walk(house: House, fp: BodyFootprint, steps: int, seed: int) -> int:
    """Walk with random actions; every pose keeps the radius. Returns the collisions seen."""
    rng = np.random.default_rng(seed)
    agent = KinematicAgent(fp)
    rows, cols = np.nonzero(fp.valid_cells)
    i = int(rng.integers(rows.size))
    x, y = house.cell_to_world(int(rows[i]), int(cols[i]))
    agent.reset(Pose2D(x_m=x, y_m=y, yaw_rad=0.0))
    hits = 0
    actions = (DiscreteAction.MOVE_FORWARD,) * 3 + (DiscreteAction.TURN_LEFT,)
    for _ in range(steps):
        r = agent.step(actions[int(rng.integers(len(actions)))])
        hits += r.collided
        assert _clearance_brute_m(house, r.pose.x_m, r.pose.y_m) >= AGENT_RADIUS_M - 1e-6
    return hits


@pytest.mark.parametrize("seed", [0, 4])
def test_procedural_body_keeps_its_radius_from_rendered_geometry(seed: int) -> None:
    house = generate_house(seed)
    fp = _check_every_valid_cell(house, stride=3)
    assert _random_walk(house, fp, 300, seed) > 0  # the walk did reach the walls


@pytest.fixture(scope="module")
def gibson(data_dir: Path) -> dict[str, House]:
    from lrognav.world.sources import load_house

    return {n: load_house(f"gibson:{n}", data_dir=data_dir) for n in ("Mifflinburg", "Tolstoy")}


@pytest.mark.shared_data
def test_gibson_body_keeps_its_radius_and_walls_stand_where_they_stop_it(
    gibson: dict[str, House],
) -> None:
    for house in gibson.values():
        fp = _check_every_valid_cell(house, stride=7)
        assert _random_walk(house, fp, 200, 1) > 0
        # Walls and furniture stand off the navigable map (the camera is never against them).
        d_nav_m = ndimage.distance_transform_edt(~house.navigable) * house.resolution_m
        labelled = house.object_map >= 0
        assert (d_nav_m[house.obstacle & ~labelled] >= 0.08 - 1e-9).mean() > 0.99
        # Most of the navigable floor stays reachable for the body, in one piece.
        labels, _ = ndimage.label(fp.valid_cells)
        biggest = np.bincount(labels[labels > 0]).max()
        assert fp.valid_cells.sum() > 0.8 * house.navigable.sum()
        assert biggest > 0.95 * fp.valid_cells.sum()


@pytest.mark.shared_data
@pytest.mark.parametrize(("name", "category"), [("Tolstoy", "tv"), ("Mifflinburg", "toilet")])
def test_once_sealed_targets_show_pixels_from_a_pose_the_body_reaches(
    gibson: dict[str, House], name: str, category: str
) -> None:
    """Both rendered zero target pixels before issue 14 (walls were drawn around them)."""
    from lrognav.world.render import Renderer

    house = gibson[name]
    fp = BodyFootprint.for_house(house)
    with Renderer(house, 160, 120) as renderer:
        seen = target_visibility(house, category, renderer, fp.valid_cells, min_pixels=1)
    assert seen.visible and seen.best_pixels > 0
    x, y, _ = seen.best_pose
    assert fp.is_valid(x, y)
    assert goal_reachable_by_body(house, category, (x, y), fp.valid_cells)
