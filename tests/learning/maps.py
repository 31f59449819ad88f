"""Hand-made houses and maps with known answers for the learning tests.

Frame as everywhere: ``grid[row, col]``, rows grow with +y, columns with +x. Every house here is
small (a few metres) so that the FMM distances and the labels are quick to compute.
"""

from __future__ import annotations

import numpy as np

from lrognav.categories import FLOOR_CHANNEL, OBJECT_MAP_CHANNELS, WALL_CHANNEL
from lrognav.learning.config import DatasetConfig
from lrognav.world.house import NO_INSTANCE, House, ObjectInstance, Room

# Crops only need to hold the hand-made houses; small crops keep the tests fast.
SMALL = DatasetConfig(crop_size_cells=240)


def make_house(
    navigable: np.ndarray,
    rooms: list[tuple[str, np.ndarray]] = (),
    objects: list[tuple[str, np.ndarray]] = (),
    name: str = "handmade",
) -> House:
    """A house whose obstacles are every non-navigable cell of the grid's bounding box.

    ``rooms``: (category, cells) painted on navigable and object cells; ``objects``: (category,
    cells), non-navigable cells that belong to an object instance.
    """
    navigable = np.asarray(navigable, bool).copy()
    object_map = np.full(navigable.shape, NO_INSTANCE, np.int32)
    instances = []
    for i, (category, cells) in enumerate(objects):
        navigable &= ~cells
        object_map[cells] = i
        instances.append(ObjectInstance(i, category, 0.0, 0.8))
    room_map = np.full(navigable.shape, NO_INSTANCE, np.int32)
    paintable = navigable | (object_map != NO_INSTANCE)
    for i, (_category, cells) in enumerate(rooms):
        room_map[cells & paintable] = i
    return House(
        name=name,
        resolution_m=0.05,
        origin_x_m=0.0,
        origin_y_m=0.0,
        navigable=navigable,
        obstacle=~navigable,
        room_map=room_map,
        rooms=tuple(Room(i, c) for i, (c, _) in enumerate(rooms)),
        object_map=object_map,
        objects=tuple(instances),
        source="test",
    )


def rotate_grid(arr: np.ndarray) -> np.ndarray:
    """Turn a grid 90 deg counter-clockwise in the world frame: cell (r, c) -> (c, H - 1 - r)."""
    return np.ascontiguousarray(np.asarray(arr).T[:, ::-1])


def rotate_cells(cells: np.ndarray, n_rows: int) -> np.ndarray:
    cells = np.asarray(cells).reshape(-1, 2)
    return np.stack([cells[:, 1], n_rows - 1 - cells[:, 0]], axis=1)


def rotate_house(house: House) -> House:
    """The same house turned 90 deg counter-clockwise (see :func:`rotate_grid`)."""
    return House(
        name=f"{house.name}-rot90",
        resolution_m=house.resolution_m,
        origin_x_m=0.0,
        origin_y_m=0.0,
        navigable=rotate_grid(house.navigable),
        obstacle=rotate_grid(house.obstacle),
        room_map=rotate_grid(house.room_map),
        rooms=house.rooms,
        object_map=rotate_grid(house.object_map),
        objects=house.objects,
        source=house.source,
        category_masks={k: rotate_grid(v) for k, v in house.category_masks.items()},
    )


def box(shape: tuple[int, int], r0: int, r1: int, c0: int, c1: int) -> np.ndarray:
    out = np.zeros(shape, bool)
    out[r0:r1, c0:c1] = True
    return out


def bedroom_bathroom_house() -> House:
    """6 x 10 m: a bedroom (cols 3-99) and a bathroom (cols 104-196), a door at rows 55-65.

    A bed in the bedroom, a toilet and a sink in the bathroom, a chair in the bedroom.
    """
    shape = (120, 200)
    floor = box(shape, 3, 117, 3, 197)
    floor[:, 100:104] = False
    floor[55:65, 100:104] = True
    bedroom = box(shape, 0, 120, 0, 102)
    bathroom = box(shape, 0, 120, 102, 200)
    return make_house(
        floor,
        rooms=[("bedroom", bedroom), ("bathroom", bathroom)],
        objects=[
            ("bed", box(shape, 10, 40, 20, 50)),
            ("chair", box(shape, 90, 100, 80, 90)),
            ("toilet", box(shape, 80, 90, 170, 180)),
            ("sink", box(shape, 10, 20, 180, 190)),
        ],
        name="bedroom-bathroom",
    )


def planes(
    floor: np.ndarray, wall: np.ndarray, objects: dict[int, np.ndarray] | None = None
) -> np.ndarray:
    """A ``(17, H, W)`` complete map from floor and wall cells (plus channel -> cells)."""
    out = np.zeros((len(OBJECT_MAP_CHANNELS), *floor.shape), bool)
    out[FLOOR_CHANNEL] = floor
    out[WALL_CHANNEL] = wall
    for channel, cells in (objects or {}).items():
        out[channel] = cells
    return out
