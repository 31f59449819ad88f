"""The one house model every source (procedural, Gibson floors) converts into.

A house is a 2.5-D grid description at ``resolution_m`` (5 cm) per cell:
navigable floor, obstacles, rooms (instance map + list), object instances (instance map + list,
each with a category and a height range) and the grid's placement in the world.

Frames (used by every world module, the mapper and the planner):
- World: x east, y north, z up, metres; yaw counter-clockwise from +x, radians.
- Grid: ``grid[row, col]``; cell centre at
  ``x = origin_x_m + (col + 0.5) * resolution_m``, ``y = origin_y_m + (row + 0.5) * resolution_m``,
  so rows grow with +y. A top-down picture therefore shows the grid flipped vertically (north up).
- Habitat (Gibson): ``(x_h, y_h, z_h)`` with y up maps to world ``(x, y, z) = (z_h, x_h, y_h)``,
  a proper rotation, so the SemExp cell rule ``row = (x_h - origin_cm[1]/100) * 20``,
  ``col = (z_h - origin_cm[0]/100) * 20`` is exactly the grid rule above.

Produces the complete 17-channel object map and 21-channel room map of the learning pipeline.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lrognav.categories import (
    FLOOR_CHANNEL,
    GIBSON_OBJECTS,
    GIBSON_ROOMS,
    OBJECT_CHANNEL_OFFSET,
    OBJECT_MAP_CHANNELS,
    ROOM_CHANNEL_OFFSET,
    ROOM_MAP_CHANNELS,
    WALL_CHANNEL,
)

NO_INSTANCE = -1


@dataclass(frozen=True)
class Room:
    """A room instance: ``category`` is a Gibson room name (``GIBSON_ROOMS``)."""

    instance_id: int
    category: str

    def __post_init__(self) -> None:
        if self.category not in GIBSON_ROOMS:
            raise ValueError(f"room {self.instance_id}: unknown category {self.category!r}")


@dataclass(frozen=True)
class ObjectInstance:
    """An object instance: ``category`` is a Gibson object name; heights above the floor."""

    instance_id: int
    category: str
    z_min_m: float
    z_max_m: float
    room_id: int = NO_INSTANCE

    def __post_init__(self) -> None:
        if self.category not in GIBSON_OBJECTS:
            raise ValueError(f"object {self.instance_id}: unknown category {self.category!r}")
        if not (0.0 <= self.z_min_m < self.z_max_m):
            raise ValueError(
                f"object {self.instance_id}: height range [{self.z_min_m}, {self.z_max_m}) m is empty"
            )

    @property
    def category_index(self) -> int:
        return GIBSON_OBJECTS.index(self.category)


@dataclass(frozen=True, eq=False)
class House:
    """A house floor on a grid. Arrays are (H, W) and must not be modified after construction.

    ``navigable``: cells the agent's centre may occupy (before any radius dilation).
    ``obstacle``: cells that block motion and sight up to ``wall_height_m`` (walls, furniture
    standing on the floor); disjoint from ``navigable``. Cells that are neither are outside.
    ``room_map`` / ``object_map``: instance ids (``NO_INSTANCE`` where none), indexing ``rooms`` /
    ``objects`` by their ``instance_id``.
    """

    name: str
    resolution_m: float
    origin_x_m: float
    origin_y_m: float
    navigable: np.ndarray
    obstacle: np.ndarray
    room_map: np.ndarray
    rooms: tuple[Room, ...]
    object_map: np.ndarray
    objects: tuple[ObjectInstance, ...]
    wall_height_m: float = 2.5
    source: str = "procedural"
    meta: dict = field(default_factory=dict)
    # Exact per-category cells where the source has them and instances overlap (Gibson maps
    # give a cell to several channels); ObjectNav goals and metrics must use these, as SemExp
    # does, not the one-object-per-cell instance map.
    category_masks: dict[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        shape = self.navigable.shape
        if len(shape) != 2:
            raise ValueError(f"navigable must be 2-D, got shape {shape}")
        for name in ("obstacle", "room_map", "object_map"):
            arr = getattr(self, name)
            if arr.shape != shape:
                raise ValueError(f"{name} has shape {arr.shape}, expected {shape}")
        if self.navigable.dtype != bool or self.obstacle.dtype != bool:
            raise ValueError("navigable and obstacle must be bool arrays")
        if np.any(self.navigable & self.obstacle):
            raise ValueError("navigable and obstacle cells overlap")
        if self.resolution_m <= 0:
            raise ValueError(f"resolution_m must be positive, got {self.resolution_m}")
        room_ids = {r.instance_id for r in self.rooms}
        object_ids = {o.instance_id for o in self.objects}
        for name, arr, ids in (
            ("room_map", self.room_map, room_ids),
            ("object_map", self.object_map, object_ids),
        ):
            used = set(np.unique(arr).tolist()) - {NO_INSTANCE}
            if not used <= ids:
                raise ValueError(
                    f"{name} uses instance ids {sorted(used - ids)} that are not listed"
                )
        for category, mask in self.category_masks.items():
            if category not in GIBSON_OBJECTS:
                raise ValueError(f"category_masks: unknown category {category!r}")
            if mask.shape != shape or mask.dtype != bool:
                raise ValueError(f"category_masks[{category!r}] must be a bool {shape} array")
        for arr in (
            self.navigable,
            self.obstacle,
            self.room_map,
            self.object_map,
            *self.category_masks.values(),
        ):
            arr.setflags(write=False)

    # ---- geometry -------------------------------------------------------------------------
    @property
    def shape(self) -> tuple[int, int]:
        return self.navigable.shape  # type: ignore[return-value]

    @property
    def size_m(self) -> tuple[float, float]:
        """(width along x, height along y) in metres."""
        h, w = self.shape
        return w * self.resolution_m, h * self.resolution_m

    def world_to_cell(self, x_m: float, y_m: float) -> tuple[int, int]:
        """(row, col) of the cell containing a world point (may be outside the grid)."""
        col = int(np.floor((x_m - self.origin_x_m) / self.resolution_m))
        row = int(np.floor((y_m - self.origin_y_m) / self.resolution_m))
        return row, col

    def cell_to_world(self, row: float, col: float) -> tuple[float, float]:
        """World (x, y) of a cell centre."""
        return (
            self.origin_x_m + (col + 0.5) * self.resolution_m,
            self.origin_y_m + (row + 0.5) * self.resolution_m,
        )

    def in_bounds(self, row: int, col: int) -> bool:
        h, w = self.shape
        return 0 <= row < h and 0 <= col < w

    @property
    def navigable_area_m2(self) -> float:
        return float(self.navigable.sum()) * self.resolution_m**2

    # ---- lookups ----------------------------------------------------------------------------
    def room(self, instance_id: int) -> Room:
        for r in self.rooms:
            if r.instance_id == instance_id:
                return r
        raise KeyError(f"house {self.name}: no room {instance_id}")

    def object(self, instance_id: int) -> ObjectInstance:
        for o in self.objects:
            if o.instance_id == instance_id:
                return o
        raise KeyError(f"house {self.name}: no object {instance_id}")

    def room_category_at(self, x_m: float, y_m: float) -> int:
        """Index into ``GIBSON_ROOMS`` of the room at a world point, -1 outside every room."""
        row, col = self.world_to_cell(x_m, y_m)
        if not self.in_bounds(row, col):
            return -1
        instance = int(self.room_map[row, col])
        if instance == NO_INSTANCE:
            return -1
        return GIBSON_ROOMS.index(self.room(instance).category)

    def category_mask(self, category: str) -> np.ndarray:
        """Cells of an object category: the source's exact mask if it has one, else the cells
        of its instances."""
        if category not in GIBSON_OBJECTS:
            raise ValueError(f"unknown object category {category!r}")
        if category in self.category_masks:
            return self.category_masks[category]
        ids = [o.instance_id for o in self.objects if o.category == category]
        return np.isin(self.object_map, ids) if ids else np.zeros(self.shape, bool)

    # ---- learning-pipeline maps -----------------------------------------------------------
    def object_channels(self) -> np.ndarray:
        """Complete (17, H, W) bool object map: floor, wall, then the 15 Gibson objects."""
        out = np.zeros((len(OBJECT_MAP_CHANNELS), *self.shape), bool)
        out[FLOOR_CHANNEL] = self.navigable
        out[WALL_CHANNEL] = self.obstacle & (self.object_map == NO_INSTANCE)
        lut = np.full(max((o.instance_id for o in self.objects), default=-1) + 2, -1, np.int64)
        for o in self.objects:
            lut[o.instance_id + 1] = o.category_index
        cat = lut[self.object_map + 1]
        for k in range(len(GIBSON_OBJECTS)):
            out[OBJECT_CHANNEL_OFFSET + k] = cat == k
        return out

    def room_channels(self) -> np.ndarray:
        """Complete (21, H, W) bool room map: floor, wall, then the 19 Gibson rooms."""
        out = np.zeros((len(ROOM_MAP_CHANNELS), *self.shape), bool)
        out[FLOOR_CHANNEL] = self.navigable
        out[WALL_CHANNEL] = self.obstacle & (self.room_map == NO_INSTANCE)
        lut = np.full(max((r.instance_id for r in self.rooms), default=-1) + 2, -1, np.int64)
        for r in self.rooms:
            lut[r.instance_id + 1] = GIBSON_ROOMS.index(r.category)
        cat = lut[self.room_map + 1]
        for k in range(len(GIBSON_ROOMS)):
            out[ROOM_CHANNEL_OFFSET + k] = cat == k
        return out

    # ---- persistence ------------------------------------------------------------------------
    def save(self, path: str | Path) -> None:
        """Write a compressed ``.npz`` (arrays) with a JSON header (everything else)."""
        header = {
            "format": "lrognav.house/1",
            "name": self.name,
            "resolution_m": self.resolution_m,
            "origin_x_m": self.origin_x_m,
            "origin_y_m": self.origin_y_m,
            "wall_height_m": self.wall_height_m,
            "source": self.source,
            "meta": self.meta,
            "rooms": [[r.instance_id, r.category] for r in self.rooms],
            "objects": [
                [o.instance_id, o.category, o.z_min_m, o.z_max_m, o.room_id] for o in self.objects
            ],
        }
        np.savez_compressed(
            path,
            header=np.frombuffer(json.dumps(header).encode(), np.uint8),
            navigable=self.navigable,
            obstacle=self.obstacle,
            room_map=self.room_map.astype(np.int16),
            object_map=self.object_map.astype(np.int16),
            **{
                f"category_mask_{GIBSON_OBJECTS.index(c)}": m
                for c, m in self.category_masks.items()
            },
        )

    @classmethod
    def load(cls, path: str | Path) -> House:
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"house file not found: {path}")
        with np.load(path) as z:
            header = json.loads(z["header"].tobytes())
            if header.get("format") != "lrognav.house/1":
                raise ValueError(
                    f"{path}: not an lrognav house file (format {header.get('format')!r})"
                )
            return cls(
                name=header["name"],
                resolution_m=header["resolution_m"],
                origin_x_m=header["origin_x_m"],
                origin_y_m=header["origin_y_m"],
                navigable=z["navigable"],
                obstacle=z["obstacle"],
                room_map=z["room_map"].astype(np.int32),
                rooms=tuple(Room(i, c) for i, c in header["rooms"]),
                object_map=z["object_map"].astype(np.int32),
                objects=tuple(
                    ObjectInstance(i, c, lo, hi, rid) for i, c, lo, hi, rid in header["objects"]
                ),
                wall_height_m=header["wall_height_m"],
                source=header["source"],
                meta=header["meta"],
                category_masks={
                    GIBSON_OBJECTS[int(k.rsplit("_", 1)[1])]: z[k]
                    for k in z.files
                    if k.startswith("category_mask_")
                },
            )


# Kept between the house's farthest navigable cell and the map edge: the walls beyond it are
# mapped too.
MAP_FIT_MARGIN_M = 1.0


def map_cells_to_hold(
    house: House, x_m: float, y_m: float, minimum: int, multiple: int = 32
) -> int:
    """The side of a square map centred on ``(x_m, y_m)`` that holds every navigable cell of
    ``house`` with ``MAP_FIT_MARGIN_M`` to spare: ``minimum`` when that suffices, else the next
    multiple of ``multiple`` above what is needed.

    The mapper puts the start at the map's centre and never moves the map. SemExp's 480 cells
    (24 m) leave 12 m each way, and on the 20 Gibson training floors 224 of 500 sampled
    episodes have navigable floor farther than that (up to 32 m, Lindenwood); an agent that
    walks off the map is clamped to its edge, plans on nothing and pushes against unmapped
    walls (issue 25: 4 of the 23 episodes with >= 150 collisions). A real deployment sets
    ``map_size_cells`` for its building; an evaluation knows the house, so
    :mod:`lrognav.evaluation` sizes each map with this. The map's size does not enter any
    decision while the agent stays on it.
    """
    rows, cols = np.nonzero(house.navigable)
    if rows.size == 0:
        return minimum
    r0, c0 = house.world_to_cell(x_m, y_m)
    reach = max(np.abs(rows - r0).max(), np.abs(cols - c0).max()) + 1
    reach_m = reach * house.resolution_m + MAP_FIT_MARGIN_M
    res_m = 0.05  # the agent map's cell (MapperConfig), not the house's
    need = 2 * math.ceil(reach_m / res_m)
    if need <= minimum:
        return minimum
    return int(math.ceil(need / multiple) * multiple)
