"""Appearance and object shapes: colour must not give the category away; shapes stay in the box.

Real MuJoCo renders of procedural houses (MUJOCO_GL=egl from conftest), labels from the
renderer. The colour test fits a nearest-mean-colour classifier (one mean RGB per goal
category, over labelled segments) on frames from some houses and scores it on frames from
other houses: with the random appearance it must stay near chance, and with the category look
the same classifier must be near perfect, which shows the test can fail.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from lrognav.categories import GOAL_CATEGORIES, LABEL_OFFSET, object_index
from lrognav.world.appearance import APPEARANCES, DEFAULT_APPEARANCE, HouseLook
from lrognav.world.house import NO_INSTANCE
from lrognav.world.procedural import generate_house
from lrognav.world.render import Renderer
from lrognav.world.shapes import back_side, object_parts
from lrognav.world.simulator import SimulatorConfig
from tests.world.test_render import HOUSE, POSES

W, H = 160, 120
TRAIN_HOUSES = (0, 1, 2, 3)
TEST_HOUSES = (4, 5, 6, 7)
MIN_PIXELS = 30  # a segment smaller than this is mostly edge pixels
# Six goal categories: chance is 1/6. The random look must leave colour worth little more;
# the category look must make it near perfect.
RANDOM_ACCURACY_MAX = 0.40
CATEGORY_ACCURACY_MIN = 0.90


def goal_views(
    house,
    per_instance: int = 2,
    seed: int = 0,
):
    """Poses 1-2.5 m from each goal-category instance, turned to its centre."""
    rng = np.random.default_rng(seed)
    free_r, free_c = np.nonzero(house.navigable)
    free_x = house.origin_x_m + (free_c + 0.5) * house.resolution_m
    free_y = house.origin_y_m + (free_r + 0.5) * house.resolution_m
    poses = []
    for obj in house.objects:
        if obj.category not in GOAL_CATEGORIES:
            continue
        rows, cols = np.nonzero(house.object_map == obj.instance_id)
        if len(rows) == 0:
            continue
        cx, cy = house.cell_to_world(float(rows.mean()), float(cols.mean()))
        d = np.hypot(free_x - cx, free_y - cy)
        near = np.flatnonzero((d > 1.0) & (d < 2.5))
        for i in rng.choice(near, min(per_instance, len(near)), replace=False):
            poses.append((free_x[i], free_y[i], math.atan2(cy - free_y[i], cx - free_x[i])))
    return poses


def segment_colours(seeds: tuple[int, ...], appearance: str) -> tuple[np.ndarray, np.ndarray]:
    """(goal index, mean RGB) of every goal-category segment of at least MIN_PIXELS pixels."""
    goals, colours = [], []
    for seed in seeds:
        house = generate_house(seed)
        with Renderer(house, W, H, appearance=appearance) as r:
            for pose in goal_views(house):
                f = r.render(*pose)
                for k, _ in enumerate(GOAL_CATEGORIES):
                    mask = f.labels == LABEL_OFFSET + k
                    if mask.sum() >= MIN_PIXELS:
                        goals.append(k)
                        colours.append(f.rgb[mask].astype(float).mean(axis=0))
    return np.asarray(goals), np.asarray(colours)


def nearest_mean_accuracy(appearance: str) -> tuple[float, int]:
    train_y, train_x = segment_colours(TRAIN_HOUSES, appearance)
    test_y, test_x = segment_colours(TEST_HOUSES, appearance)
    classes = np.unique(train_y)
    means = np.stack([train_x[train_y == k].mean(axis=0) for k in classes])
    guess = classes[np.argmin(((test_x[:, None, :] - means[None]) ** 2).sum(-1), axis=1)]
    return float(np.mean(guess == test_y)), len(test_y)


@pytest.fixture(scope="module")
def accuracy() -> dict[str, tuple[float, int]]:
    return {a: nearest_mean_accuracy(a) for a in APPEARANCES}


def test_colour_alone_does_not_predict_the_category(accuracy) -> None:
    acc, n = accuracy["random"]
    assert n >= 100, f"only {n} test segments"
    assert acc < RANDOM_ACCURACY_MAX, f"random look: colour classifier {acc:.2f} on {n} segments"


def test_the_category_look_gives_colour_away(accuracy) -> None:
    acc, n = accuracy["category"]
    assert n >= 100
    assert acc > CATEGORY_ACCURACY_MIN, f"category look: colour classifier {acc:.2f}"


def test_random_is_the_default() -> None:
    assert DEFAULT_APPEARANCE == "random"
    assert SimulatorConfig().appearance == DEFAULT_APPEARANCE


def test_appearance_changes_rgb_only_and_is_seeded() -> None:
    pose = POSES[1]
    frames = {}
    for appearance, seed in (("random", 0), ("random", 0), ("random", 1), ("category", 0)):
        with Renderer(HOUSE, W, H, appearance=appearance, appearance_seed=seed) as r:
            frames.setdefault((appearance, seed), []).append(r.render(*pose))
    a, b = frames["random", 0]
    np.testing.assert_array_equal(a.rgb, b.rgb)
    other, category = frames["random", 1][0], frames["category", 0][0]
    assert np.abs(a.rgb.astype(int) - other.rgb).mean() > 5, "another seed, another look"
    for f in (other, category):
        # The same triangles, grouped into other geoms: depth agrees to float rounding.
        np.testing.assert_allclose(f.depth_m, a.depth_m, rtol=0, atol=1e-4)
        np.testing.assert_array_equal(f.labels, a.labels)


def test_houses_differ_and_lookups_do_not_depend_on_order() -> None:
    h1, h2 = generate_house(1), generate_house(2)
    obj = h1.objects[0]
    first = HouseLook(h1, "random", 0)
    first.wall()
    again = HouseLook(h1, "random", 0)
    assert first.object_part(obj, "body") == again.object_part(obj, "body")
    assert HouseLook(h1, "random", 0).wall() != HouseLook(h2, "random", 0).wall()
    assert HouseLook(h1, "random", 0).lighting != HouseLook(h1, "random", 1).lighting


def test_bad_names_are_one_clear_error() -> None:
    with pytest.raises(ValueError, match="appearance 'plain'.*random, category"):
        Renderer(HOUSE, W, H, appearance="plain")
    with pytest.raises(ValueError, match="object shapes 'meshes'"):
        Renderer(HOUSE, W, H, object_shapes="meshes")
    with pytest.raises(ValueError, match="appearance"):
        SimulatorConfig(appearance="")


# ---- shapes ---------------------------------------------------------------------------------
FOOTPRINTS_M = {  # (depth, width, height), typical procedural sizes
    "chair": (0.5, 0.5, 0.9),
    "couch": (0.9, 2.0, 0.85),
    "bed": (2.0, 1.6, 0.9),
    "toilet": (0.7, 0.45, 0.8),
    "tv": (0.15, 1.2, 0.7),
    "potted plant": (0.4, 0.4, 1.0),
}


@pytest.mark.parametrize("category", GOAL_CATEGORIES)
@pytest.mark.parametrize("back", ["S", "N", "W", "E"])
def test_parts_fill_part_of_the_box_and_nothing_outside(category: str, back: str) -> None:
    res = 0.05
    depth, width, height = FOOTPRINTS_M[category]
    nd, nw = round(depth / res), round(width / res)
    shape = (nd, nw) if back in ("S", "N") else (nw, nd)
    cells = np.ones(shape, bool)
    cells[0, -1] = False  # an irregular footprint: parts must respect it
    z_min = 0.5 if category == "tv" else 0.0
    parts = object_parts(category, cells, z_min, z_min + height, res, back, category == "tv")
    assert len(parts) >= 3, f"{category}: {[p.name for p in parts]}"
    volume = np.zeros(shape)
    for p in parts:
        assert p.cells.shape == shape
        assert not (p.cells & ~cells).any(), f"{category} part {p.name} leaves the footprint"
        assert z_min <= p.z0_m < p.z1_m <= z_min + height + 1e-9
        volume += p.cells * (p.z1_m - p.z0_m)
    # Overlaps aside, a shape of parts holds clearly less than its box: it is no prism.
    assert volume.sum() < 0.95 * cells.sum() * height


def test_backs_turn_to_the_wall_and_chairs_to_the_table() -> None:
    blocked = np.zeros((40, 40), bool)
    blocked[:, 30:] = True  # a wall east of the object
    for category in ("couch", "bed", "toilet", "chair"):
        # A couch's back is a long side, a bed's head board and a toilet's tank a short one.
        bounds = {"couch": (10, 26, 30, 30), "bed": (10, 20, 14, 30), "toilet": (10, 20, 14, 30)}
        b = bounds.get(category, (10, 20, 20, 30))
        assert back_side(category, b, blocked) == "E", category
    tables = np.zeros((40, 40), bool)
    tables[20:30, 20:30] = True  # a table north of the chair
    assert back_side("chair", (10, 20, 20, 30), blocked, tables) == "S"


def test_parts_are_drawn_inside_the_prisms() -> None:
    """Depth with parts is never nearer than with prisms, and is farther somewhere on every goal
    object in view: the shapes are drawn, inside their boxes."""
    farther = set()
    with (
        Renderer(HOUSE, W, H, object_shapes="prisms") as prisms,
        Renderer(HOUSE, W, H, object_shapes="parts") as parts,
    ):
        for x, y, _ in POSES:
            for yaw in np.linspace(-np.pi, np.pi, 8, endpoint=False):
                a, b = prisms.render(x, y, yaw), parts.render(x, y, yaw)
                both = (a.depth_m > 0) & (b.depth_m > 0)
                assert np.all(b.depth_m[both] >= a.depth_m[both] - 1e-3)
                deeper = both & (b.depth_m > a.depth_m + 0.05)
                farther |= set(np.unique(a.labels[deeper]).tolist())
    in_house = {o.category for o in HOUSE.objects} & set(GOAL_CATEGORIES)
    assert {LABEL_OFFSET + object_index(c) for c in in_house} <= farther
    assert (HOUSE.object_map != NO_INSTANCE).any()


def test_the_sim_service_and_eval_take_the_setting() -> None:
    from lrognav.config import load_config
    from lrognav.evaluation import EvalConfig
    from services.sim.service import SimConfig

    cfg, _ = load_config(SimConfig, "sim", env={"LROGNAV_SIM_APPEARANCE": "category"})
    assert cfg.appearance == "category"
    assert load_config(SimConfig, "sim", env={})[0].appearance == DEFAULT_APPEARANCE
    with pytest.raises(ValueError, match="appearance 'grey'"):
        load_config(SimConfig, "sim", env={"LROGNAV_SIM_APPEARANCE": "grey"})
    assert EvalConfig().appearance == DEFAULT_APPEARANCE
    with pytest.raises(ValueError, match="appearance"):
        EvalConfig(appearance="grey")
