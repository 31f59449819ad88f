"""Tours of small houses rendered by MuJoCo, mapped end to end, against the houses' truth.

Real components only: :class:`lrognav.world.render.Renderer` (MUJOCO_GL from conftest) gives
depth and ground-truth labels of a hand-made house and of procedural house 0; the mapper turns
them into a map that must match the house's obstacle grid (IoU >= 0.8) on the cells the tour
could see (a 2-D ray cast over the truth, :func:`visible_cells`), and whose category channels
must lie on the objects of that category.

The map is started at a corner of the house grid, so every map cell is centred on a house-grid
corner and straddles four house cells. A wall face, which runs along house-cell edges, then
passes through the middle of a row of map cells instead of along their edges, where floating
point would decide on which side each point falls. On the map grid the truth is therefore
"any of the four house cells is an obstacle".
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from lrognav.categories import (
    GIBSON_OBJECTS,
    ONLINE_CATEGORY_OFFSET,
    ONLINE_EXPLORED,
    ONLINE_OBSTACLE,
)
from lrognav.mapping import MapperConfig, SemanticMapper
from lrognav.world.house import NO_INSTANCE, House, ObjectInstance, Room
from lrognav.world.procedural import generate_house
from lrognav.world.render import Renderer

RES = 0.05
CFG = MapperConfig()


def small_house() -> House:
    """8 m x 6 m, two rooms joined by a door, a bed, a couch and a pillar.

    Rows 0-119 (y = -2 .. 4 m), columns 0-159 (x = -1 .. 7 m); outer walls 2 cells thick, an
    inner wall at columns 80-81 with a door at rows 50-69.
    """
    h, w = 120, 160
    obstacle = np.zeros((h, w), bool)
    obstacle[:2, :] = obstacle[-2:, :] = obstacle[:, :2] = obstacle[:, -2:] = True
    obstacle[:, 80:82] = True
    obstacle[50:70, 80:82] = False
    obstacle[30:36, 120:126] = True  # pillar
    room_map = np.full((h, w), NO_INSTANCE, np.int32)
    room_map[2:-2, 2:80] = 0
    room_map[2:-2, 82:-2] = 1
    room_map[50:70, 80:82] = 0
    object_map = np.full((h, w), NO_INSTANCE, np.int32)
    object_map[20:52, 20:50] = 0
    object_map[88:104, 100:140] = 1
    obstacle |= object_map != NO_INSTANCE
    objects = (ObjectInstance(0, "bed", 0.0, 0.55, 0), ObjectInstance(1, "couch", 0.0, 0.8, 1))
    return House(
        name="mapping-tour",
        resolution_m=RES,
        origin_x_m=-1.0,
        origin_y_m=-2.0,
        navigable=~obstacle,
        obstacle=obstacle,
        room_map=room_map,
        rooms=(Room(0, "bedroom"), Room(1, "living_room")),
        object_map=object_map,
        objects=objects,
    )


def tour_positions(house: House, clearance_m: float = 0.6) -> list[tuple[float, float]]:
    """A 1 m lattice of navigable positions at least ``clearance_m`` from every obstacle."""
    clear = ndimage.distance_transform_edt(~house.obstacle) * RES >= clearance_m
    size_x, size_y = house.size_m
    out = []
    for y in np.arange(house.origin_y_m + 0.75, house.origin_y_m + size_y, 1.0):
        for x in np.arange(house.origin_x_m + 0.75, house.origin_x_m + size_x, 1.0):
            r, c = house.world_to_cell(x, y)
            if house.in_bounds(r, c) and clear[r, c] and house.navigable[r, c]:
                out.append((float(x), float(y)))
    return out


def truth_on_map(house: House, m: SemanticMapper, mask: np.ndarray) -> np.ndarray:
    """``mask`` (house grid) on the map grid: a map cell is set if any house cell under it is."""
    h, w = house.shape
    corner = np.zeros((h + 1, w + 1), bool)
    for dr in (0, 1):
        for dc in (0, 1):
            corner[dr : dr + h, dc : dc + w] |= mask
    # Map cell (r, c) is centred on house corner (r + r0, c + c0).
    r0 = round((m.origin_y_m + RES / 2 - house.origin_y_m) / RES)
    c0 = round((m.origin_x_m + RES / 2 - house.origin_x_m) / RES)
    assert np.isclose(m.origin_y_m + RES / 2, house.origin_y_m + r0 * RES)
    out = np.zeros(m.map.shape[1:], bool)
    rows = np.arange(out.shape[0]) + r0
    cols = np.arange(out.shape[1]) + c0
    ri, ci = (rows >= 0) & (rows <= h), (cols >= 0) & (cols <= w)
    out[np.ix_(ri, ci)] = corner[np.ix_(rows[ri], cols[ci])]
    return out


def visible_cells(
    truth: np.ndarray, m: SemanticMapper, pose: tuple[float, float, float]
) -> np.ndarray:
    """Map cells a 2-D ray cast sees from a pose, up to and including the first obstacle.

    Rays fan over the horizontal field of view and stop at the vision window (5 m ahead, 2.5 m
    to either side), as the mapper's points do.
    """
    x, y, yaw = pose
    half = np.deg2rad(CFG.hfov_deg) / 2
    phi = np.linspace(-half, half, 401)[:, None]
    t = np.arange(0.0, 7.1, 0.01)[None, :]
    fwd, lat = t * np.cos(phi), t * np.sin(phi)
    inside = (fwd < CFG.vision_range_m) & (np.abs(lat) < CFG.vision_range_m / 2)
    wx = x + fwd * np.cos(yaw) - lat * np.sin(yaw)
    wy = y + fwd * np.sin(yaw) + lat * np.cos(yaw)
    rows = np.floor((wy - m.origin_y_m) / RES).astype(int)
    cols = np.floor((wx - m.origin_x_m) / RES).astype(int)
    size = truth.shape[0]
    on_map = (rows >= 0) & (rows < size) & (cols >= 0) & (cols < size)
    inside &= on_map
    rows, cols = np.where(on_map, rows, 0), np.where(on_map, cols, 0)
    hit = truth[rows, cols] | ~on_map
    first = np.where(hit.any(axis=1), hit.argmax(axis=1), t.shape[1])[:, None]
    seen = inside & (np.arange(t.shape[1])[None, :] <= first)
    out = np.zeros_like(truth)
    out[rows[seen], cols[seen]] = True
    return out


HOUSES = {"hand-made": small_house, "procedural-0": lambda: generate_house(0)}


@pytest.fixture(scope="module", params=sorted(HOUSES))
def tour(request) -> tuple[House, SemanticMapper, np.ndarray]:
    """The house, the map after 12 views (30 deg apart) from each tour position, and the cells
    the 2-D ray cast saw."""
    house = HOUSES[request.param]()
    positions = tour_positions(house)
    assert len(positions) >= 8
    h, w = house.shape
    m = SemanticMapper(CFG)
    m.reset(house.origin_x_m + (w // 2) * RES, house.origin_y_m + (h // 2) * RES)
    truth = truth_on_map(house, m, house.obstacle)
    seen = np.zeros_like(truth)
    with Renderer(house, width=160, height=120, hfov_deg=79.0, camera_height_m=0.88) as r:
        for x, y in positions:
            for k in range(12):
                yaw = k * np.pi / 6
                frame = r.render(x, y, yaw)
                m.update(frame.depth_m, frame.labels, x, y, yaw)
                seen |= visible_cells(truth, m, (x, y, yaw))
    return house, m, seen


def iou(pred: np.ndarray, truth: np.ndarray, within: np.ndarray) -> float:
    return float((pred & truth & within).sum() / ((pred | truth) & within).sum())


def test_tour_obstacle_map_matches_the_house(tour) -> None:
    house, m, seen = tour
    truth = truth_on_map(house, m, house.obstacle)
    pred = m.map[ONLINE_OBSTACLE] >= 0.5
    assert (truth & seen).sum() > 600
    assert iou(pred, truth, seen) >= 0.8
    # Nothing is invented in free space: every obstacle cell lies within one cell of the truth,
    # seen by the ray cast or not (the camera sees over low furniture, the ray cast does not).
    assert not (pred & ~ndimage.binary_dilation(truth)).any()
    # The floor the tour saw is largely explored (far floor rays land more than a cell apart).
    free = truth_on_map(house, m, house.navigable) & ~truth
    assert m.map[ONLINE_EXPLORED][free & seen].mean() > 0.7


def test_tour_puts_objects_in_their_channels(tour) -> None:
    house, m, seen = tour
    checked = 0
    for k, name in enumerate(GIBSON_OBJECTS):
        ids = [o.instance_id for o in house.objects if o.category == name]
        truth = truth_on_map(house, m, np.isin(house.object_map, ids))
        channel = m.map[ONLINE_CATEGORY_OFFSET + k] > 0
        if channel.any():
            assert (channel & truth).sum() / channel.sum() >= 0.98, name
        # Objects wholly above the obstacle band (a high shelf's bottle) are not mapped, by
        # SemExp's rule; those in it and seen over at least 10 cells are.
        if (truth & seen).sum() >= 10:
            assert (channel & truth & seen).sum() / (truth & seen).sum() >= 0.7, name
            checked += 1
    assert checked >= 2
