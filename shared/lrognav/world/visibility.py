"""Can a goal category be seen, and reached, at all? Per-house checks of an episode set's fairness.

Consumes a :class:`~lrognav.world.house.House`, a goal category and a
:class:`~lrognav.world.render.Renderer`; produces, per category, whether some instance shows at
least ``min_pixels`` labelled pixels with valid depth whose 3-D point lies inside the mapper's
height band, seen from some pose where the body fits (:class:`TargetVisibility`). This is the
condition under which a ground-truth-label mapper can put the target on its map: the mapper
counts only category points inside its height band, at depth 0.5-5 m.

Poses: valid body cells 0.6 to ``max_range_m`` from an instance, nearest first then spread by
a seeded shuffle, the camera turned to the instance's centre; one render (labels and depth) each.

Reachability (:func:`goal_reachable_by_body`): the goal region (SemExp: the goal cells dilated
by 1 m on the navigable map) meets the body's connected component that holds the start.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from lrognav.categories import LABEL_OFFSET, object_index
from lrognav.world.body import AGENT_RADIUS_M
from lrognav.world.house import House
from lrognav.world.metrics import GOAL_RADIUS_M, goal_distance_field

# The part of the height band that both mapper profiles map (lrognav.mapping.mapper: ours
# [0.25, 0.89) m, SemExp's in effect [0.225, 0.825) m): a target seen here is mappable by both.
DEFAULT_BAND_M = (0.25, 0.825)


@dataclass(frozen=True)
class TargetVisibility:
    category: str
    visible: bool
    best_pixels: int
    n_poses: int
    best_pose: tuple[float, float, float] | None


def _band_pixels(depth_m: np.ndarray, mask: np.ndarray, renderer, band_m) -> int:
    intr = renderer.intrinsics
    rows = np.nonzero(mask)[0]
    d = depth_m[mask]
    z = renderer.camera_height_m - (rows - intr.cy_px) / intr.fy_px * d
    return int(((d > 0) & (z >= band_m[0]) & (z < band_m[1])).sum())


def target_visibility(
    house: House,
    category: str,
    renderer,
    valid_cells: np.ndarray,
    band_m: tuple[float, float] = DEFAULT_BAND_M,
    n_poses: int = 24,
    max_range_m: float = 4.0,
    min_pixels: int = 5,
    seed: int = 0,
) -> TargetVisibility:
    """Whether some instance of ``category`` shows ``min_pixels`` band pixels from a valid pose."""
    label = LABEL_OFFSET + object_index(category)
    res = house.resolution_m
    best, best_pose, tried = 0, None, 0
    rng = np.random.default_rng(seed)
    ids = [o.instance_id for o in house.objects if o.category == category]
    for oid in ids:
        cells = house.object_map == oid
        if not cells.any():
            continue
        rows, cols = np.nonzero(cells)
        cx, cy = house.cell_to_world(float(rows.mean()), float(cols.mean()))
        d_m = ndimage.distance_transform_edt(~cells) * res
        near = valid_cells & (d_m >= 0.6) & (d_m <= max_range_m)
        pr, pc = np.nonzero(near)
        if pr.size == 0:
            continue
        order = np.argsort(d_m[pr, pc], kind="stable")
        k = min(n_poses, pr.size)
        # Half the poses nearest the object, half anywhere in range.
        pick = np.unique(np.r_[order[: k // 2], rng.choice(pr.size, k - k // 2, replace=False)])
        for i in pick:
            x, y = house.cell_to_world(int(pr[i]), int(pc[i]))
            yaw = math.atan2(cy - y, cx - x)
            frame = renderer.render(x, y, yaw, labels=True)
            tried += 1
            n = _band_pixels(frame.depth_m, frame.labels == label, renderer, band_m)
            if n > best:
                best, best_pose = n, (x, y, yaw)
            if best >= min_pixels:
                return TargetVisibility(category, True, best, tried, best_pose)
    return TargetVisibility(category, best >= min_pixels, best, tried, best_pose)


def visible_categories(
    house: House,
    categories: tuple[str, ...],
    band_m: tuple[float, float] = DEFAULT_BAND_M,
    radius_m: float = AGENT_RADIUS_M,
    width: int = 160,
    height: int = 120,
) -> dict[str, TargetVisibility]:
    """:func:`target_visibility` of each category present in ``house`` (one renderer)."""
    from lrognav.world.body import BodyFootprint
    from lrognav.world.render import Renderer

    valid = BodyFootprint.for_house(house, radius_m).valid_cells
    present = [c for c in categories if house.category_mask(c).any()]
    out: dict[str, TargetVisibility] = {}
    if not present:
        return out
    # Prisms: the question is whether the goal's box can be seen, as episodes were sampled
    # before objects had shapes; part shapes would change which episodes exist. Labels and
    # depth do not depend on the appearance; the category look has the fewest geoms.
    with Renderer(house, width, height, appearance="category", object_shapes="prisms") as renderer:
        for c in present:
            out[c] = target_visibility(house, c, renderer, valid, band_m)
    return out


def with_visible_goals(house: House, config):
    """``config`` with only the goal categories that :func:`visible_categories` finds visible:
    Habitat's ObjectNav goals carry view points, so a goal no pose can see is no episode."""
    import dataclasses

    seen = visible_categories(house, config.categories)
    return dataclasses.replace(
        config, categories=tuple(c for c in config.categories if c in seen and seen[c].visible)
    )


def goal_reachable_by_body(
    house: House,
    category: str,
    start_xy_m: tuple[float, float],
    valid_cells: np.ndarray,
    goal_radius_m: float = GOAL_RADIUS_M,
) -> bool:
    """Whether the body can reach the goal region from the start (perfect map, 4-connected)."""
    row, col = house.world_to_cell(*start_xy_m)
    if not house.in_bounds(row, col) or not valid_cells[row, col]:
        return False
    labels, _ = ndimage.label(valid_cells)
    region = goal_distance_field(house, category, goal_radius_m).distance_m <= 1e-6
    return bool(region[labels == labels[row, col]].any())


__all__ = [
    "DEFAULT_BAND_M",
    "TargetVisibility",
    "goal_reachable_by_body",
    "target_visibility",
    "visible_categories",
]


def sample_visible_episodes(house: House, n: int, seed: int = 0) -> list:  # list[Episode]
    """The default episodes of a house, the same everywhere they are drawn (``lrognav eval``,
    the sim, the virtual camera): SemExp-like start distances, goals some pose can see."""
    from lrognav.world.episodes import SamplerConfig, sample_episodes

    return sample_episodes(house, n, seed=seed, config=with_visible_goals(house, SamplerConfig()))
