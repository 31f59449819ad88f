"""Complete (ground-truth) maps of a house and their per-category geodesic distances, cached.

Consumes a :class:`~lrognav.world.house.House` and a :class:`~lrognav.learning.config.
DatasetConfig`; produces :class:`HouseMaps`: the complete 17-channel object map and 21-channel
room map (``House.object_channels`` / ``room_channels``, one category per cell as PONI's
"highest point wins" maps), both bit-packed into one ``uint32`` code per cell (bit k = channel
k), the room category per cell, the 4-connected floor components, and the FMM distance to every
object channel (``(17, H, W) float32``, cells).

Distances are PONI's ``compute_fmm_dists`` (lrog_spec 3.3): for a non-empty channel c,
traversible = floor | dilate(c, disk(1 m)); multi-goal scikit-fmm (``dx`` = 1 cell, order 2) from
the channel's cells; cells the march cannot reach (masked or cut off) get that channel's largest
distance + 1; an empty channel is ``+inf``. They are cached on disk in ``cache_dir`` as
``NAME-CONTENTHASH-DISTHASH.npz``: the house's content hash (every array and list of the house)
and the hash of the settings the distances depend on, so an edited house or another object
boundary never reads a stale file. A cache file is written to a temporary name and renamed, so
parallel workers never read a half-written one.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import tempfile
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import skfmm
from numpy import ma

from lrognav.categories import (
    FLOOR_CHANNEL,
    GIBSON_ROOMS,
    OBJECT_CHANNEL_OFFSET,
    OBJECT_MAP_CHANNELS,
    ROOM_CHANNEL_OFFSET,
    ROOM_MAP_CHANNELS,
)
from lrognav.errors import LrognavError
from lrognav.grid import disk as grid_disk
from lrognav.inference.inputs import pack_channels, unpack_channels
from lrognav.inference.rooms import NO_ROOM
from lrognav.learning.config import DatasetConfig
from lrognav.world.house import House

_CACHE_FORMAT = "lrognav.learning.distances/1"


class HouseMapsError(LrognavError, ValueError):
    """A house that cannot give training samples (too few objects, no floor)."""


def publish_file(tmp: str | Path, path: str | Path) -> None:
    """Rename a finished temporary file into place, readable as a normal new file would be.

    ``mkstemp`` creates files 0600; datasets are meant to be read by other users and jobs.
    """
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    os.replace(tmp, path)


def disk(radius: int) -> np.ndarray:
    """The PONI disc (:func:`lrognav.grid.disk`) as a uint8 kernel."""
    return grid_disk(radius, np.uint8)


def house_content_hash(house: House) -> str:
    """16 hex digits over every array and list of the house (what the distances depend on)."""
    h = hashlib.sha256()
    header = {
        "name": house.name,
        "resolution_m": house.resolution_m,
        "origin": [house.origin_x_m, house.origin_y_m],
        "rooms": [[r.instance_id, r.category] for r in house.rooms],
        "objects": [[o.instance_id, o.category] for o in house.objects],
        "masks": sorted(house.category_masks),
    }
    h.update(json.dumps(header, sort_keys=True).encode())
    for arr in (house.navigable, house.obstacle, house.room_map, house.object_map):
        h.update(str(arr.shape).encode())
        h.update(
            np.ascontiguousarray(arr).astype(np.int32 if arr.dtype != bool else bool).tobytes()
        )
    for name in sorted(house.category_masks):
        h.update(np.ascontiguousarray(house.category_masks[name]).tobytes())
    return h.hexdigest()[:16]


def multi_goal_fmm(traversible: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """PONI's ``FMMPlanner.set_multi_goal``: FMM distance (cells) from ``goal``.

    Goal cells are sources even where not traversible; unreached cells get max + 1.
    """
    phi = ma.masked_values(traversible.astype(np.float64), 0)
    phi[goal] = 0
    dd = skfmm.distance(phi, dx=1)
    if not isinstance(dd, ma.MaskedArray):  # nothing was masked: every cell was reached
        dd = ma.masked_array(dd)
    top = float(dd.max()) if dd.count() else 0.0
    return ma.filled(dd, top + 1).astype(np.float32)


def fmm_distances(objects: np.ndarray, config: DatasetConfig) -> np.ndarray:
    """Per-channel geodesic distance ``(C, H, W) float32`` in cells (lrog_spec 3.3)."""
    objects = np.asarray(objects, dtype=bool)
    floor = objects[FLOOR_CHANNEL]
    selem = disk(config.object_boundary_cells)
    out = np.full(objects.shape, np.inf, np.float32)
    for c in range(objects.shape[0]):
        channel = objects[c]
        if not channel.any():
            continue
        dilated = cv2.dilate(channel.astype(np.uint8), selem).astype(bool)
        out[c] = multi_goal_fmm(dilated | floor, channel)
    return out


@dataclass(frozen=True, eq=False)
class HouseMaps:
    """A house's complete maps in the form the sampler gathers from; arrays are read-only.

    ``object_code`` / ``room_code``: ``(H, W) uint32`` bit-packed 17-channel object and 21-channel
    room maps. ``room_index``: room category (0..18) per cell, ``NO_ROOM`` where none.
    ``distances_cells``: ``(17, H, W) float32`` FMM distances. ``floor_labels``: 4-connected
    components of the floor (0 = not floor), ``component_sizes[k]`` cells in component k.
    """

    name: str
    content_hash: str
    resolution_m: float
    origin_x_m: float
    origin_y_m: float
    floor_z_m: float
    object_code: np.ndarray
    room_code: np.ndarray
    room_index: np.ndarray
    distances_cells: np.ndarray
    floor_labels: np.ndarray
    component_sizes: np.ndarray
    n_object_categories: int
    has_rooms: bool

    def __post_init__(self) -> None:
        for arr in (
            self.object_code,
            self.room_code,
            self.room_index,
            self.distances_cells,
            self.floor_labels,
            self.component_sizes,
        ):
            arr.setflags(write=False)

    @property
    def shape(self) -> tuple[int, int]:
        return self.object_code.shape  # type: ignore[return-value]

    @property
    def floor(self) -> np.ndarray:
        return (self.object_code & np.uint32(1 << FLOOR_CHANNEL)) != 0

    def objects(self) -> np.ndarray:
        """Complete ``(17, H, W) bool`` object map."""
        return unpack_channels(self.object_code, len(OBJECT_MAP_CHANNELS))

    def rooms(self) -> np.ndarray:
        """Complete ``(21, H, W) bool`` room map."""
        return unpack_channels(self.room_code, len(ROOM_MAP_CHANNELS))

    def cell_to_world(self, row: float, col: float) -> tuple[float, float]:
        """World (x, y) of a cell centre (the House frame: x = +col, y = +row)."""
        return (
            self.origin_x_m + (col + 0.5) * self.resolution_m,
            self.origin_y_m + (row + 0.5) * self.resolution_m,
        )


def room_index_map(rooms: np.ndarray) -> np.ndarray:
    """Room category per cell ``(H, W) int8`` from a ``(21, H, W)`` room map; ``NO_ROOM`` if none.

    Rooms are exclusive per cell in a House; where a map has several, the lowest index wins.
    """
    room_planes = np.asarray(rooms, dtype=bool)[ROOM_CHANNEL_OFFSET:]
    has = room_planes.any(axis=0)
    return np.where(has, room_planes.argmax(axis=0), NO_ROOM).astype(np.int8)


def room_index_from_code(room_code: np.ndarray) -> np.ndarray:
    """:func:`room_index_map` of a bit-packed room map (``(H, W) uint32``, bit k = channel k)
    without unpacking it: the lowest set room bit of each cell, ``NO_ROOM`` if none."""
    n_rooms = len(GIBSON_ROOMS)
    bits = (np.asarray(room_code, np.uint32) >> np.uint32(ROOM_CHANNEL_OFFSET)) & np.uint32(
        (1 << n_rooms) - 1
    )
    lowest = bits & (~bits + np.uint32(1))  # two's complement: only the lowest set bit stays
    index = np.full(bits.shape, NO_ROOM, np.int8)
    has = lowest != 0
    # lowest is a power of two below 2^19: exact in float64
    index[has] = np.log2(lowest[has].astype(np.float64)).astype(np.int8)
    return index


def house_maps(
    house: House, config: DatasetConfig, cache_dir: str | Path | None = None
) -> HouseMaps:
    """Complete maps and distances of ``house``; distances read from / written to ``cache_dir``."""
    if abs(house.resolution_m - config.resolution_m) > 1e-9:
        raise HouseMapsError(
            f"house {house.name}: resolution {house.resolution_m} m, but the dataset config "
            f"expects {config.resolution_m} m"
        )
    objects = house.object_channels()
    rooms = house.room_channels()
    if len(GIBSON_ROOMS) + ROOM_CHANNEL_OFFSET != rooms.shape[0]:
        raise HouseMapsError(f"house {house.name}: unexpected room map shape {rooms.shape}")
    n_categories = int(
        objects[OBJECT_CHANNEL_OFFSET:].reshape(objects.shape[0] - 2, -1).any(1).sum()
    )
    if n_categories < config.min_object_categories:
        raise HouseMapsError(
            f"house {house.name}: {n_categories} object categories, fewer than the "
            f"{config.min_object_categories} a training map needs (PONI's MIN_OBJECTS_THRESH)"
        )
    floor = objects[FLOOR_CHANNEL]
    n_labels, labels, stats, _ = cv2.connectedComponentsWithStats(
        floor.astype(np.uint8), connectivity=4, ltype=cv2.CV_32S
    )
    sizes = stats[:, cv2.CC_STAT_AREA].astype(np.int64)
    sizes[0] = 0
    if n_labels <= 1 or sizes.max() < max(config.min_reachable_cells, 1):
        raise HouseMapsError(
            f"house {house.name}: no floor component of {config.min_reachable_cells} cells"
        )
    content_hash = house_content_hash(house)
    distances = _cached_distances(house.name, content_hash, objects, config, cache_dir)
    return HouseMaps(
        name=house.name,
        content_hash=content_hash,
        resolution_m=house.resolution_m,
        origin_x_m=house.origin_x_m,
        origin_y_m=house.origin_y_m,
        floor_z_m=float(house.meta.get("floor_height_m", 0.0)) if house.meta else 0.0,
        object_code=pack_channels(objects),
        room_code=pack_channels(rooms),
        room_index=room_index_map(rooms),
        distances_cells=distances,
        floor_labels=labels,
        component_sizes=sizes,
        n_object_categories=n_categories,
        has_rooms=bool(rooms[ROOM_CHANNEL_OFFSET:].any()),
    )


def distance_cache_path(
    cache_dir: str | Path, name: str, content_hash: str, config: DatasetConfig
) -> Path:
    safe = re.sub(r"[^A-Za-z0-9_.-]+", "_", name)
    return Path(cache_dir) / f"{safe}-{content_hash}-{config.distance_hash()}.npz"


def _cached_distances(
    name: str,
    content_hash: str,
    objects: np.ndarray,
    config: DatasetConfig,
    cache_dir: str | Path | None,
) -> np.ndarray:
    if cache_dir is None:
        return fmm_distances(objects, config)
    path = distance_cache_path(cache_dir, name, content_hash, config)
    if path.is_file():
        try:
            with np.load(path) as z:
                header = json.loads(z["header"].tobytes())
                distances = z["distances_cells"]
            if (
                header.get("format") == _CACHE_FORMAT
                and header.get("content_hash") == content_hash
                and distances.shape == objects.shape
            ):
                return distances
        except (OSError, ValueError, KeyError):
            pass  # a damaged cache file is recomputed and replaced
    distances = fmm_distances(objects, config)
    path.parent.mkdir(parents=True, exist_ok=True)
    header = {
        "format": _CACHE_FORMAT,
        "name": name,
        "content_hash": content_hash,
        "distance_hash": config.distance_hash(),
        "object_boundary_m": config.object_boundary_m,
        "units": "cells",
    }
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.stem, suffix=".tmp.npz")
    os.close(fd)
    try:
        np.savez_compressed(
            tmp,
            header=np.frombuffer(json.dumps(header).encode(), np.uint8),
            distances_cells=distances,
        )
        publish_file(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return distances
