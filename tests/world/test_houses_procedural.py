"""Procedural houses: determinism, sizes, connectivity, furniture, maps, persistence."""

from __future__ import annotations

import hashlib
import json
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from lrognav.categories import (
    GIBSON_OBJECTS,
    GOAL_CATEGORIES,
    OBJECT_CHANNEL_OFFSET,
    OBJECT_MAP_CHANNELS,
    ROOM_CHANNEL_OFFSET,
    ROOM_MAP_CHANNELS,
    WALL_CHANNEL,
)
from lrognav.world.body import AGENT_RADIUS_M
from lrognav.world.furniture_stats import FurnitureStats
from lrognav.world.house import NO_INSTANCE, House
from lrognav.world.procedural import (
    ProceduralConfig,
    agent_components,
    agent_free_space,
    generate_house,
    is_connected_for_agent,
)

SEEDS = range(30)
SMALL_OBJECTS = {"book", "cup", "bottle", "clock"}


@pytest.fixture(scope="module")
def houses() -> list[House]:
    return [generate_house(s) for s in SEEDS]


def _same(a: House, b: House) -> bool:
    return (
        all(
            np.array_equal(getattr(a, f), getattr(b, f))
            for f in ("navigable", "obstacle", "room_map", "object_map")
        )
        and a.rooms == b.rooms
        and a.objects == b.objects
        and a.meta == b.meta
        and (a.origin_x_m, a.origin_y_m) == (b.origin_x_m, b.origin_y_m)
    )


def test_same_seed_same_house() -> None:
    for seed in (0, 7, 123456):
        assert _same(generate_house(seed), generate_house(seed))


# sha256 of the procedural houses of seeds 0-9 (and seed 3 at 110 m2), as commit 439fa2a
# generated them, before procedural.py became a package. Episodes, datasets and shipped results
# name procedural houses by seed alone, so the same seed must keep giving the same house (rooms,
# walls, doors, furniture, objects, in the same order, same floats): a refactor must leave this
# value as it is; a deliberate change to the generator changes it together with GENERATOR.
HOUSES_439FA2A_SHA256 = "843c12efd474f9813393a73f90e4d726aa538b1fe09bd5f5c212efdc6fcd8be0"


def _house_bytes(h: House) -> bytes:
    header = {
        "name": h.name,
        "resolution_m": h.resolution_m,
        "origin": [h.origin_x_m, h.origin_y_m],
        "wall_height_m": h.wall_height_m,
        "source": h.source,
        "meta": h.meta,
        "rooms": [[r.instance_id, r.category] for r in h.rooms],
        "objects": [
            [o.instance_id, o.category, float(o.z_min_m), float(o.z_max_m), o.room_id]
            for o in h.objects
        ],
        "category_masks": sorted(h.category_masks),
    }
    parts = [json.dumps(header, sort_keys=True).encode()]
    for grid in (h.navigable, h.obstacle, h.room_map, h.object_map):
        parts += [f"{grid.dtype.str}{grid.shape}".encode(), np.ascontiguousarray(grid).tobytes()]
    for name in sorted(h.category_masks):
        parts.append(np.ascontiguousarray(h.category_masks[name]).tobytes())
    return b"".join(parts)


def test_seeds_give_the_houses_of_439fa2a() -> None:
    digest = hashlib.sha256()
    for seed in range(10):
        digest.update(_house_bytes(generate_house(seed)))
    digest.update(_house_bytes(generate_house(3, target_navigable_m2=110.0)))
    assert digest.hexdigest() == HOUSES_439FA2A_SHA256


def test_different_seeds_differ(houses: list[House]) -> None:
    shapes = {h.shape for h in houses}
    assert len(shapes) > len(houses) // 2


def test_generation_is_fast() -> None:
    t0 = time.perf_counter()
    for seed in range(100, 110):
        generate_house(seed)
    assert (time.perf_counter() - t0) / 10 < 0.3


def test_sizes_and_room_counts_in_range(houses: list[House]) -> None:
    areas = [h.navigable_area_m2 for h in houses]
    assert all(20.0 <= a <= 150.0 for a in areas)
    # Centred on the Gibson training floors (~46 m2), with small and large houses both present.
    assert 30.0 <= float(np.median(areas)) <= 65.0
    assert min(areas) < 35.0 and max(areas) > 70.0
    counts = [len(h.rooms) for h in houses]
    assert all(3 <= n <= 12 for n in counts)
    assert len(set(counts)) >= 4
    for h in houses:
        assert h.resolution_m == 0.05
        assert h.source == "procedural"
        assert h.name.startswith("procedural-")


def test_programmes_are_plausible(houses: list[House]) -> None:
    for h in houses:
        cats = Counter(r.category for r in h.rooms)
        assert cats["kitchen"] == 1
        assert cats["bathroom"] >= 1
        assert cats["bedroom"] + cats["living_room"] >= 1
        assert cats["staircase"] == 0
    with_corridor = sum(any(r.category == "corridor" for r in h.rooms) for h in houses)
    assert 0 < with_corridor < len(houses)


def test_every_house_is_connected_for_the_agent(houses: list[House]) -> None:
    for h in houses:
        labels, n = agent_components(h, AGENT_RADIUS_M)
        assert n == 1, f"{h.name}: {n} pieces of free space"
        # Every room has room for the agent, and all of it is in the one piece.
        for r in h.rooms:
            assert (labels[h.room_map == r.instance_id] > 0).any(), f"{h.name}: room {r}"


def test_agent_free_space_is_an_erosion_by_the_radius() -> None:
    nav = np.zeros((30, 30), bool)
    nav[5:25, 5:25] = True
    free = agent_free_space(nav, 0.05, 0.18)  # 4-cell disc
    rows, cols = np.nonzero(free)
    assert (rows.min(), rows.max(), cols.min(), cols.max()) == (9, 20, 9, 20)
    # A 0.8 m gap (16 cells) in a wall still lets the agent through.
    nav = np.ones((40, 40), bool)
    nav[19:21, :] = False
    nav[19:21, 12:28] = True
    house_like = agent_free_space(nav, 0.05, 0.18)
    from scipy import ndimage

    assert ndimage.label(house_like)[1] == 1


def test_walls_doors_and_outside(houses: list[House]) -> None:
    for h in houses:
        walls = h.obstacle & (h.room_map == NO_INSTANCE)
        assert walls.any()
        outside = ~h.navigable & ~h.obstacle
        # A margin of outside cells surrounds the house; the grid border is outside.
        assert outside[0].all() and outside[-1].all() and outside[:, 0].all()
        assert not (h.navigable & outside).any()
        for a, b, r0, r1, c0, c1, _ in h.meta["doors"]:
            width = max(r1 - r0, c1 - c0) * h.resolution_m
            assert width >= 0.8 - 1e-9
            assert h.navigable[r0:r1, c0:c1].all(), f"{h.name}: door {a}-{b} blocked"


def test_goal_categories_usually_present(houses: list[House]) -> None:
    present = Counter()
    for h in houses:
        for c in {o.category for o in h.objects} & set(GOAL_CATEGORIES):
            present[c] += 1
    for c in GOAL_CATEGORIES:
        assert present[c] >= 0.8 * len(houses), f"{c} in only {present[c]} houses"
    all_six = sum(set(GOAL_CATEGORIES) <= {o.category for o in h.objects} for h in houses)
    assert all_six >= 0.7 * len(houses)


def test_objects_sit_in_their_rooms_with_sane_heights(houses: list[House]) -> None:
    seen = Counter()
    for h in houses:
        ids = np.unique(h.object_map)
        assert set(ids.tolist()) - {NO_INSTANCE} == {o.instance_id for o in h.objects}
        for o in h.objects:
            cells = h.object_map == o.instance_id
            assert cells.any()
            assert o.room_id != NO_INSTANCE
            assert (h.room_map[cells] == o.room_id).all(), f"{h.name}: {o} outside its room"
            assert 0.0 <= o.z_min_m < o.z_max_m <= h.wall_height_m
            seen[o.category] += 1
            if o.category in SMALL_OBJECTS:
                assert o.z_min_m > 0.2, f"{h.name}: {o} on the floor"
            if o.category in ("bed", "couch", "toilet", "chair", "refrigerator"):
                assert o.z_min_m == 0.0
                assert h.obstacle[cells].all()
            if o.category == "tv":
                assert o.z_min_m >= 0.3
    # The statistics populate most of the 15 categories across 30 houses.
    assert len(seen) >= 12


def test_wall_hugging_furniture_touches_a_wall(houses: list[House]) -> None:
    from scipy import ndimage

    n = touching = 0
    for h in houses:
        walls = h.obstacle & (h.room_map == NO_INSTANCE)
        near_wall = ndimage.binary_dilation(walls, iterations=2)
        for o in h.objects:
            if o.category in ("bed", "couch", "toilet"):
                n += 1
                touching += bool(near_wall[h.object_map == o.instance_id].any())
    assert n > 30 and touching == n


def test_fixtures_are_listed_obstacles(houses: list[House]) -> None:
    for h in houses:
        for kind, r0, r1, c0, c1, top in h.meta["fixtures"]:
            assert isinstance(kind, str) and top > 0
            assert 0 <= r0 < r1 <= h.shape[0] and 0 <= c0 < c1 <= h.shape[1]
            assert h.obstacle[r0:r1, c0:c1].all()


def test_channels_are_consistent(houses: list[House]) -> None:
    for h in houses[:8]:
        obj = h.object_channels()
        rooms = h.room_channels()
        assert obj.shape == (len(OBJECT_MAP_CHANNELS), *h.shape) and obj.dtype == bool
        assert rooms.shape == (len(ROOM_MAP_CHANNELS), *h.shape)
        assert np.array_equal(obj[0], h.navigable) and np.array_equal(rooms[0], h.navigable)
        cats = obj[OBJECT_CHANNEL_OFFSET:]
        assert (cats.sum(axis=0) <= 1).all()
        assert np.array_equal(cats.any(axis=0), h.object_map != NO_INSTANCE)
        assert not (obj[WALL_CHANNEL] & cats.any(axis=0)).any()
        for o in h.objects:
            k = GIBSON_OBJECTS.index(o.category)
            assert cats[k][h.object_map == o.instance_id].all()
        room_cats = rooms[ROOM_CHANNEL_OFFSET:]
        assert (room_cats.sum(axis=0) <= 1).all()
        # Every navigable cell of a procedural house belongs to a room.
        assert room_cats.any(axis=0)[h.navigable].all()
        assert np.array_equal(rooms[WALL_CHANNEL], h.obstacle & (h.room_map == NO_INSTANCE))


def test_save_load_round_trip(tmp_path: Path) -> None:
    h = generate_house(5)
    path = tmp_path / "house.npz"
    h.save(path)
    back = House.load(path)
    assert _same(h, back)
    assert back.name == h.name and back.resolution_m == h.resolution_m


def test_config_and_seed_errors() -> None:
    with pytest.raises(ValueError, match="non-negative"):
        generate_house(-1)
    with pytest.raises(ValueError, match="non-negative"):
        generate_house("3")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="too narrow"):
        ProceduralConfig(door_width_m=(0.5, 0.6))
    with pytest.raises(ValueError, match="min_navigable_m2"):
        ProceduralConfig(min_navigable_m2=50.0, median_navigable_m2=40.0)


def test_target_size_and_bare_houses() -> None:
    big = generate_house(3, target_navigable_m2=110.0)
    small = generate_house(3, target_navigable_m2=25.0)
    assert big.navigable_area_m2 > 2 * small.navigable_area_m2
    bare = generate_house(4, ProceduralConfig(furniture=False))
    assert not bare.objects and bare.meta["fixtures"] == []
    assert is_connected_for_agent(bare)


def test_furniture_comes_from_the_statistics_table() -> None:
    """A table with no objects anywhere gives only each room's essentials and the goals."""
    table = FurnitureStats.load().table
    empty = {
        **table,
        "room_objects": {
            room: {
                "n_rooms": entry["n_rooms"],
                "objects": {
                    o: {"pmf": [1.0], "mean": 0.0, "presence": 0.0} for o in entry["objects"]
                },
            }
            for room, entry in table["room_objects"].items()
        },
    }
    stats = FurnitureStats(empty)
    essentials = {"sink", "oven", "refrigerator", "toilet", "bed"}
    h = generate_house(1, ProceduralConfig(ensure_goal_categories=False), stats)
    assert {o.category for o in h.objects} == essentials
    h = generate_house(1, stats=stats)
    assert {o.category for o in h.objects} <= set(GOAL_CATEGORIES) | essentials
    assert len({o.category for o in h.objects} & set(GOAL_CATEGORIES)) >= 5


def test_room_category_at_a_world_point():
    from lrognav.categories import GIBSON_ROOMS

    house = generate_house(2)
    room = house.rooms[0]
    rows, cols = np.nonzero(house.room_map == room.instance_id)
    x, y = house.cell_to_world(rows[0], cols[0])
    assert house.room_category_at(x, y) == GIBSON_ROOMS.index(room.category)
    rows, cols = np.nonzero(house.room_map == NO_INSTANCE)
    x, y = house.cell_to_world(rows[0], cols[0])
    assert house.room_category_at(x, y) == -1
    assert house.room_category_at(house.origin_x_m - 1.0, house.origin_y_m) == -1
