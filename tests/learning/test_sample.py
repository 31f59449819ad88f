"""Samples end to end: distances, paths, rotation, no leak into the modalities, determinism."""

from __future__ import annotations

import math

import numpy as np
import pytest
import skfmm
from numpy import ma

from lrognav.categories import GIBSON_OBJECTS, OBJECT_CHANNEL_OFFSET, room_index
from lrognav.inference.inputs import (
    ABSENT_DIRECTION_BIN,
    ABSENT_DISTANCE_M,
    pack_channels,
    top_k_rooms,
    unpack_channels,
)
from lrognav.knowledge.o2r import load_authors_gibson
from lrognav.learning.complete import HouseMapsError, distance_cache_path, house_maps
from lrognav.learning.config import DatasetConfig
from lrognav.learning.modalities import extra_modalities
from lrognav.learning.paths import choose_start_goal, fmm_path, visibility_mask
from lrognav.learning.sample import generate_sample, make_sample
from lrognav.learning.storage import encode_sample
from lrognav.world.house import House, ObjectInstance, Room
from lrognav.world.procedural import generate_house

from .maps import SMALL, bedroom_bathroom_house, box, make_house, rotate_cells, rotate_house

SCORE = load_authors_gibson().score
CFG = DatasetConfig()


@pytest.fixture(scope="module")
def house0() -> House:
    return generate_house(0)


@pytest.fixture(scope="module")
def maps0(house0, tmp_path_factory):
    return house_maps(house0, CFG, tmp_path_factory.mktemp("cache"))


def test_pack_unpack_round_trip():
    rng = np.random.default_rng(1)
    planes = rng.random((21, 7, 9)) < 0.3
    assert np.array_equal(unpack_channels(pack_channels(planes), 21), planes)


def test_distances_are_ponis_fmm_and_cached(tmp_path):
    house = bedroom_bathroom_house()
    maps = house_maps(house, SMALL, tmp_path)
    objects = house.object_channels()
    d = maps.distances_cells
    bed = OBJECT_CHANNEL_OFFSET + GIBSON_OBJECTS.index("bed")
    assert d[bed][objects[bed]].max() == 0  # goal cells
    # A floor cell 10 cells east of the bed's east face is ~10 cells away (straight line).
    assert abs(d[bed][25, 59] - 10.0) < 0.6
    # Cells outside floor | dilate(bed, 1 m) are unreachable: the channel's max + 1.
    reachable = d[bed] < d[bed].max()
    assert d[bed][0, 199] == d[bed][reachable].max() + 1
    empty = OBJECT_CHANNEL_OFFSET + GIBSON_OBJECTS.index("tv")
    assert np.isinf(d[empty]).all()
    path = distance_cache_path(tmp_path, house.name, maps.content_hash, SMALL)
    assert path.is_file()
    mtime = path.stat().st_mtime_ns
    again = house_maps(house, SMALL, tmp_path)
    assert path.stat().st_mtime_ns == mtime and np.array_equal(again.distances_cells, d)
    # Another object boundary is another cache entry; distances differ.
    other = house_maps(house, DatasetConfig(crop_size_cells=240, object_boundary_m=0.5), tmp_path)
    assert len(list(tmp_path.glob("*.npz"))) == 2
    assert not np.array_equal(other.distances_cells, d)


def test_a_house_with_too_few_categories_is_refused():
    floor = box((60, 60), 5, 55, 5, 55)
    house = make_house(floor, objects=[("chair", box((60, 60), 10, 14, 10, 14))])
    with pytest.raises(HouseMapsError, match="1 object categories"):
        house_maps(house, CFG)


def test_reachable_cells_are_the_floor_component(maps0):
    # What PONI asks an FMM from the start (reached cells) is the start's 4-connected component.
    floor = maps0.floor
    rng = np.random.default_rng(3)
    rows, cols = np.nonzero(floor)
    for i in rng.integers(0, rows.size, 3):
        phi = ma.masked_values(floor.astype(float), 0)
        phi[rows[i], cols[i]] = 0
        reached = ~ma.getmaskarray(skfmm.distance(phi, dx=1))
        assert np.array_equal(reached, maps0.floor_labels == maps0.floor_labels[rows[i], cols[i]])


def test_paths_descend_to_the_goal_in_five_cell_steps(maps0):
    rng = np.random.default_rng(4)
    for _ in range(5):
        start, goal = choose_start_goal(maps0, rng, CFG)
        path = fmm_path(maps0, start, goal, CFG)
        assert tuple(path[0]) == start
        steps = np.hypot(*np.diff(path, axis=0).T)
        assert np.all((steps > 3.5) & (steps < 6.0))
        assert np.hypot(*(path[-1] - goal)) < 8.0  # stops within 0.25 m of FMM distance
        assert maps0.floor[path[:, 0], path[:, 1]].all()


def test_visibility_squares_are_centred(maps0):
    vis = visibility_mask(maps0.shape, np.array([[100, 100]]), CFG)
    rows, cols = np.nonzero(vis)
    assert (rows.min(), rows.max(), cols.min(), cols.max()) == (70, 130, 70, 130)


def test_pose_is_in_world_coordinates(house0, maps0):
    s = generate_sample(maps0, SCORE, CFG, seed=0, sample_index=0)
    x, y = house0.cell_to_world(*s.centre_cell)
    assert s.agent_world_xyz_m[:2] == pytest.approx((x, y))
    assert house0.world_to_cell(x, y) == s.centre_cell
    assert s.visible[s.agent_cell] and s.objects[0][s.agent_cell]  # the agent stands on seen floor
    path_crop = s.house_to_crop(s.path_cells)
    centre = s.house_to_crop(np.array([s.centre_cell]))[0]
    assert centre == pytest.approx(s.agent_cell)
    assert np.abs(path_crop).max() < 2 * CFG.crop_size_cells


@pytest.mark.parametrize("theta", [0.0, 0.9])
def test_labels_turn_with_the_house(house0, theta):
    """Rotating the house by 90 deg and the crop by theta + 90 deg gives the same sample."""
    maps = house_maps(house0, CFG)
    rotated = rotate_house(house0)
    maps_r = house_maps(rotated, CFG)
    rng = np.random.default_rng(5)
    start, goal = choose_start_goal(maps, rng, CFG)
    path = fmm_path(maps, start, goal, CFG)
    centre = tuple(path[len(path) // 2])
    a = make_sample(maps, path, centre, theta, SCORE, CFG)
    h = house0.shape[0]
    path_r = rotate_cells(path, h)
    centre_r = tuple(rotate_cells(np.array([centre]), h)[0])
    b = make_sample(maps_r, path_r, centre_r, theta + math.pi / 2, SCORE, CFG)
    for name in ("object_code", "room_code", "visible", "frontier", "support"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    # FMM on the turned grid agrees to float rounding; quantised values by at most one step.
    assert np.abs(a.object_pf_q.astype(int) - b.object_pf_q).max() <= 1
    assert np.array_equal(a.area_pf_q, b.area_pf_q)
    assert np.array_equal(a.o2r_q, b.o2r_q)
    assert a.modalities.equals(b.modalities)
    assert a.support.sum() > 100 and a.object_pf_q.any() and a.area_pf_q.any()


def test_modalities_see_only_the_partial_map(house0, maps0):
    """Changing the complete map outside the visible area changes labels, never the modalities."""
    s = generate_sample(maps0, SCORE, CFG, seed=7, sample_index=3)
    vis_house = visibility_mask(maps0.shape, s.path_cells, CFG)
    # Outside the visible area: every obstacle becomes a tv, every room a bathroom.
    hidden_obstacle = house0.obstacle & ~vis_house
    object_map = house0.object_map.copy()
    new_id = len(house0.objects)
    object_map[hidden_obstacle] = new_id
    room_map = house0.room_map.copy()
    bath_id = len(house0.rooms)
    room_map[(house0.room_map >= 0) & ~vis_house] = bath_id
    changed = House(
        name=house0.name,
        resolution_m=house0.resolution_m,
        origin_x_m=house0.origin_x_m,
        origin_y_m=house0.origin_y_m,
        navigable=house0.navigable,
        obstacle=house0.obstacle,
        room_map=room_map,
        rooms=(*house0.rooms, Room(bath_id, "bathroom")),
        object_map=object_map,
        objects=(*house0.objects, ObjectInstance(new_id, "tv", 0.0, 1.0)),
        source=house0.source,
    )
    t = generate_sample(house_maps(changed, CFG), SCORE, CFG, seed=7, sample_index=3)
    assert np.array_equal(s.path_cells, t.path_cells) and s.rotation_rad == t.rotation_rad
    assert np.array_equal(s.visible, t.visible)
    assert not np.array_equal(s.object_code, t.object_code)  # the crop does show the change
    assert not (np.array_equal(s.object_pf_q, t.object_pf_q) and np.array_equal(s.o2r_q, t.o2r_q))
    assert np.array_equal(s.object_code * s.visible, t.object_code * t.visible)
    assert s.modalities.equals(t.modalities)
    tv = GIBSON_OBJECTS.index("tv")
    assert t.objects[OBJECT_CHANNEL_OFFSET + tv].any() and not t.modalities.nearest_present[tv]


def test_modalities_on_a_hand_made_map():
    shape = (61, 61)
    objects = np.zeros((17, *shape), bool)
    rooms = np.zeros((21, *shape), bool)
    objects[0] = True
    chair = OBJECT_CHANNEL_OFFSET + GIBSON_OBJECTS.index("chair")
    objects[chair, 30, 40:43] = True  # centroid (30, 41): 11 cells east
    objects[chair, 5, 5] = True  # a farther instance
    bed = OBJECT_CHANNEL_OFFSET + GIBSON_OBJECTS.index("bed")
    objects[bed, 50:53, 29:32] = True  # centroid (51, 30): 21 cells north (+row)
    rooms[2 + room_index("kitchen"), 25:36, 25:36] = True
    m = extra_modalities(objects, rooms, SCORE, top_k=3, resolution_m=0.05)
    k_chair, k_bed = GIBSON_OBJECTS.index("chair"), GIBSON_OBJECTS.index("bed")
    assert m.nearest_distance_m[k_chair] == pytest.approx(0.55)
    assert m.nearest_direction_rad[k_chair] == pytest.approx(0.0)
    assert m.nearest_direction_bin[k_chair] == 0
    assert m.nearest_distance_m[k_bed] == pytest.approx(1.05)
    assert m.nearest_direction_rad[k_bed] == pytest.approx(math.pi / 2)
    assert m.nearest_direction_bin[k_bed] == 2
    absent = GIBSON_OBJECTS.index("toilet")
    assert not m.nearest_present[absent]
    assert m.nearest_distance_m[absent] == ABSENT_DISTANCE_M
    assert m.nearest_direction_bin[absent] == ABSENT_DIRECTION_BIN
    assert m.agent_room == room_index("kitchen")
    rooms_top, scores = top_k_rooms(SCORE, 3)
    assert np.array_equal(m.top_rooms, rooms_top)
    assert room_index("bathroom") == m.top_rooms[GIBSON_OBJECTS.index("toilet"), 0]
    assert np.all(np.diff(scores, axis=1) <= 0)
    # Directions just below 360 deg wrap to bin 0 (the released binning does not wrap).
    objects[chair] = False
    objects[chair, 29, 50] = True
    assert extra_modalities(objects, rooms, SCORE).nearest_direction_bin[k_chair] == 0


def test_samples_are_deterministic_per_seed(maps0):
    a = generate_sample(maps0, SCORE, CFG, seed=11, sample_index=4)
    b = generate_sample(maps0, SCORE, CFG, seed=11, sample_index=4)
    assert encode_sample(a) == encode_sample(b)
    assert encode_sample(a) != encode_sample(
        generate_sample(maps0, SCORE, CFG, seed=12, sample_index=4)
    )
    assert encode_sample(a) != encode_sample(
        generate_sample(maps0, SCORE, CFG, seed=11, sample_index=5)
    )
