"""Gibson training floors in the SemExp map format, as houses.

Consumes ``train_info.pbz2`` (bz2 pickle ``{scene: {floor: {"floor_height", "sem_map" (16, H, W)
in {0, 1}, "origin" (2,) cm}}}``, 5 cm cells; channel 0 navigable, 1..15 the Gibson objects) and,
optionally, the building's 3D Scene Graph ``.scn`` (rooms and objects with boxes, mesh frame).
Produces a :class:`~lrognav.world.house.House`:

- ``navigable`` = ``binary_dilation(sem_map[0], disk(2))``, exactly the traversible map SemExp
  builds from the speckled channel 0 (``objectgoal_env``), so episode distances and success match
  SemExp's. The dilation reaches up to 10 cm into object footprints; those cells stay navigable.
- ``obstacle``: the map has no wall channel, only "not navigable" (:func:`_walls_and_furniture`,
  issue 14). Walls stand the body radius (0.18 m) beyond the navigable map, where Habitat's
  geometry stands beyond its navmesh, with thin walls drawn whole where rooms meet; unlabelled
  obstacles inside 3D Scene Graph room boxes are furniture of furniture height, cell by cell
  (``meta["fixtures"]``, rendered as fixtures); labelled cells are never walled in; navigable
  edges left with nothing drawn near them get a low edge in front (:func:`_undrawn_edges`,
  issue 25), so the body is never stopped by something it cannot see. The body
  (:mod:`lrognav.world.body`) keeps its radius from all of it. Before: every non-navigable cell
  inside a 15 cm band around all labelled cells was a 2.5 m wall, right at the navigable edge.
- objects: 8-connected components of channels 1..15. Where two channels overlap (a vase on a
  table) the smaller component wins the cell, as the higher object would in a top-down view;
  ``meta["overlap_cells"]`` counts those cells. Heights come from the matching 3D Scene Graph
  object (same class, nearest to the component) when a ``.scn`` is given, else from the median
  box of the category in the furniture statistics.
- rooms: the boxes of one floor of the ``.scn``, converted to the map frame (habitat
  ``(x, y, z) = (mesh x, mesh z, -mesh y)``, world ``(x, y) = (habitat z, habitat x)``), painted
  on navigable and object cells; where boxes overlap, the smallest box wins (boxes of small rooms
  such as closets sit inside their neighbours' boxes). Walls and unlabelled obstacles keep no
  room, so the room map's wall channel stays meaningful.

The floor of a multi-floor building is the one whose room boxes cover most of the navigable map
and whose objects land on their map channels (nearest to z = 0 breaks ties): the plain "boxes
start near z = 0" rule picks the wrong floor where the map's floor is not at mesh z = 0
(Pinesdale's floors sit at -1.3 m and +1.3 m).
"""

from __future__ import annotations

import bz2
import json
import pickle
from functools import lru_cache
from pathlib import Path

import numpy as np
from scipy import ndimage

from lrognav.categories import COCO_NAME_TO_GIBSON, GIBSON_OBJECTS
from lrognav.errors import LrognavError
from lrognav.grid import disk as grid_disk
from lrognav.world.body import AGENT_RADIUS_M
from lrognav.world.furniture_stats import FurnitureStats, normalise_room_category
from lrognav.world.house import NO_INSTANCE, House, ObjectInstance, Room

RESOLUTION_M = 0.05
SEMEXP_DILATION_RADIUS_CELLS = 2
# Wall thickness drawn beyond the body radius around navigable floor.
WALL_BAND_M = 0.15
# Non-navigable cells this far inside a 3D Scene Graph room box are furniture, not wall: room
# boxes end at the walls' inner faces give or take the 5-10 cm the boxes are off by.
ROOM_WALL_MARGIN_M = 0.15
# Furniture is drawn from this far beyond navigable cells: Habitat's navmesh keeps the centre
# 0.18 m off geometry and SemExp's disk(2) dilation takes 0.10 m of that back, so real furniture
# starts about 0.08 m beyond the navigable map; the body keeps its radius from what is drawn.
FURNITURE_OFFSET_M = 0.08
# Objects that stand on the floor: their 3D Scene Graph boxes fix the floor's height offset, and
# one of them starting higher than MAX_STANDING_Z_MIN_M is a mismatched box (median used instead).
FLOOR_STANDING = frozenset({"chair", "couch", "bed", "toilet"})
FLOOR_SHIFT_MIN_M = 0.3
MAX_STANDING_Z_MIN_M = 0.5
# Walls closer to navigable floor than a labelled object this near are left out (never sealed).
OBJECT_RELIEF_M = 0.5
# A gap between navigable areas must be this long (cells) to be a thin wall, not map speckle.
MIN_THIN_WALL_CELLS = 10
# Components smaller than this are map speckle, not furniture.
MIN_FURNITURE_CELLS = 6
# Furniture larger than this is a room without navmesh (a closet, a shaft): drawn as wall.
MAX_FURNITURE_M2 = 4.0
# A 3D Scene Graph object further than this from a map component is not that component.
OBJECT_MATCH_M = 1.0
# Undrawn edges (issue 25): a non-navigable cell at the navigable edge with no drawn geometry this
# near stops the body at an invisible line (the shell is 0.15-0.20 m beyond such a cell; the
# rest is diagonal slack).
UNDRAWN_EDGE_M = 0.30
# What is drawn in front of an undrawn edge: a low edge, inside the mapper's obstacle band
# ([0.25, 0.89) m) so it is mapped, and far under the 0.88 m camera so it hides no object behind
# it (the labelled-object relief left those edges open on purpose).
LOW_EDGE_TOP_M = 0.4
# Gaps whose middle lies less than this beyond the navigable map get no ridge (see _undrawn_edges).
MIN_RIDGE_DEPTH_M = 0.15

# The 25 SemExp Gibson training floors, and the five of them that no model ever trains on: every
# learned model (goal predictor, segmenter, room classifier) trains on TRAINING_FLOORS only and
# reports on DEVELOPMENT_FLOORS. Chosen once (2026-12-18) so that the development set holds every
# goal category (bed in four floors, tv in three), mixes small and large floors (9,000-22,000
# navigable cells), and leaves three of the five floors that have all six goals for training.
# The Gibson validation houses are withheld from the project entirely; these are not them.
GIBSON_TRAIN_SCENES = (
    "Allensville", "Beechwood", "Benevolence", "Coffeen", "Cosmos", "Forkland", "Hanson",
    "Hiteman", "Klickitat", "Lakeville", "Leonardo", "Lindenwood", "Marstons", "Merom",
    "Mifflinburg", "Newfields", "Onaga", "Pinesdale", "Pomaria", "Ranchester", "Shelbyville",
    "Stockman", "Tolstoy", "Wainscott", "Woodbine",
)  # fmt: skip
DEVELOPMENT_FLOORS = ("Cosmos", "Merom", "Mifflinburg", "Pinesdale", "Tolstoy")
TRAINING_FLOORS = tuple(s for s in GIBSON_TRAIN_SCENES if s not in DEVELOPMENT_FLOORS)


class GibsonError(LrognavError):
    """A maps file, scene, floor or ``.scn`` file is missing or malformed."""


def disk(radius: int) -> np.ndarray:
    """The SemExp disc (:func:`lrognav.grid.disk`), bool."""
    return grid_disk(radius)


@lru_cache(maxsize=4)
def _load_maps_cached(path: str, mtime_ns: int) -> dict:
    with bz2.open(path, "rb") as f:
        data = pickle.load(f)
    if not isinstance(data, dict):
        raise GibsonError(f"{path}: expected a dict of scenes, got {type(data).__name__}")
    # The file holds float64 0/1 maps (about 340 MB decoded for the 25 training floors); kept as
    # bool they take an eighth of that.
    compact: dict = {}
    for scene, floors in data.items():
        compact[scene] = {}
        for floor, info in dict(floors).items():
            entry = dict(info)
            if "sem_map" in entry:
                entry["sem_map"] = np.asarray(entry["sem_map"]) > 0
            compact[scene][floor] = entry
    return compact


def load_semexp_maps(maps_file: Path) -> dict:
    """The decoded ``train_info.pbz2``, maps as bool (cached per file and modification time).

    The result is shared between callers: do not modify it.
    """
    maps_file = Path(maps_file)
    if not maps_file.is_file():
        raise GibsonError(f"SemExp maps file not found: {maps_file}")
    try:
        return _load_maps_cached(str(maps_file.resolve()), maps_file.stat().st_mtime_ns)
    except (
        OSError,
        EOFError,
        pickle.UnpicklingError,
        TypeError,
        ValueError,
        AttributeError,
    ) as exc:
        raise GibsonError(
            f"{maps_file}: not a bz2-compressed pickle of SemExp maps ({exc})"
        ) from exc


def gibson_scene_names(maps_file: Path) -> list[str]:
    """Scene names in a maps file, sorted."""
    return sorted(load_semexp_maps(maps_file))


def load_scn(path: Path) -> dict:
    path = Path(path)
    if not path.is_file():
        raise GibsonError(f"3D Scene Graph file not found: {path}")
    try:
        scn = json.loads(path.read_text())
        scn["rooms"], scn["objects"]
    except (ValueError, KeyError, TypeError) as exc:
        raise GibsonError(f"{path}: not a 3D Scene Graph .scn file ({exc})") from exc
    return scn


def load_gibson_house(
    name: str, maps_file: Path, rooms_dir: Path | None = None, floor: int | None = None
) -> House:
    """The Gibson floor ``name`` from ``maps_file``, with rooms from ``rooms_dir/NAME.scn``.

    ``floor`` picks the map floor index when a scene has several (default: the lowest).
    """
    maps = load_semexp_maps(maps_file)
    if name not in maps:
        raise GibsonError(
            f"scene {name!r} is not in {maps_file}; available: {', '.join(sorted(maps))}"
        )
    floors = maps[name]
    if not floors:
        raise GibsonError(f"scene {name!r} in {maps_file} has no floors")
    if floor is None:
        floor = min(floors)
    if floor not in floors:
        raise GibsonError(f"scene {name!r} has floors {sorted(floors)}, not {floor}")
    scn = None
    if rooms_dir is not None:
        scn = load_scn(Path(rooms_dir) / f"{name}.scn")
    return house_from_semexp_floor(name, floors[floor], scn, floor_index=floor)


def load_gibson_houses(maps_file: Path, rooms_dir: Path | None = None) -> list[House]:
    """Every scene of a maps file (lowest floor each), sorted by name.

    With ``rooms_dir``, scenes that have a ``NAME.scn`` there get its rooms.
    """
    houses = []
    for name in gibson_scene_names(maps_file):
        has_rooms = rooms_dir is not None and (Path(rooms_dir) / f"{name}.scn").is_file()
        houses.append(load_gibson_house(name, maps_file, rooms_dir if has_rooms else None))
    return houses


def _world_box(item: dict) -> tuple[float, float, float, float, float, float]:
    """(x0, x1, y0, y1, z0, z1) in the world frame of a 3D Scene Graph box (mesh frame)."""
    mx, my, mz = (float(v) for v in item["location"])
    sx, sy, sz = (float(v) for v in item["size"])
    # world x = habitat z = -mesh y; world y = habitat x = mesh x; world z = mesh z.
    return (-my - sy / 2, -my + sy / 2, mx - sx / 2, mx + sx / 2, mz - sz / 2, mz + sz / 2)


def _cells(
    box: tuple[float, ...], ox: float, oy: float, shape: tuple[int, int]
) -> tuple[slice, slice]:
    x0, x1, y0, y1 = box[:4]
    c0 = int(np.clip(np.floor((x0 - ox) / RESOLUTION_M), 0, shape[1]))
    c1 = int(np.clip(np.ceil((x1 - ox) / RESOLUTION_M), 0, shape[1]))
    r0 = int(np.clip(np.floor((y0 - oy) / RESOLUTION_M), 0, shape[0]))
    r1 = int(np.clip(np.ceil((y1 - oy) / RESOLUTION_M), 0, shape[0]))
    return slice(r0, r1), slice(c0, c1)


def _choose_floor(
    scn: dict, navigable: np.ndarray, channels: np.ndarray, ox: float, oy: float
) -> tuple[str | None, dict[str, float], dict[str, float]]:
    """(floor label, score per floor, floor bottom z per floor) of the floor the map shows."""
    rooms_by_floor: dict[str, list[dict]] = {}
    for room in scn["rooms"]:
        rooms_by_floor.setdefault(str(room["floor_number"]), []).append(room)
    room_floor = {room["id"]: str(room["floor_number"]) for room in scn["rooms"]}
    near = [ndimage.binary_dilation(channels[k], iterations=3) for k in range(len(channels))]
    n_nav = max(1, int(navigable.sum()))
    scores: dict[str, float] = {}
    bottoms: dict[str, float] = {}
    shape = navigable.shape
    for label, rooms in rooms_by_floor.items():
        cover = np.zeros(shape, bool)
        for room in rooms:
            cover[_cells(_world_box(room), ox, oy, shape)] = True
        hits = total = 0
        for obj in scn["objects"]:
            category = COCO_NAME_TO_GIBSON.get(obj.get("class_"))
            if category is None or room_floor.get(obj.get("parent_room")) != label:
                continue
            total += 1
            x0, x1, y0, y1, _, _ = _world_box(obj)
            row = int(np.floor(((y0 + y1) / 2 - oy) / RESOLUTION_M))
            col = int(np.floor(((x0 + x1) / 2 - ox) / RESOLUTION_M))
            if 0 <= row < shape[0] and 0 <= col < shape[1]:
                hits += bool(near[GIBSON_OBJECTS.index(category)][row, col])
        bottoms[label] = float(np.median([_world_box(r)[4] for r in rooms]))
        scores[label] = float((cover & navigable).sum() / n_nav + hits / max(total, 1))
    if not scores:
        return None, scores, bottoms
    best = max(scores, key=lambda k: (round(scores[k], 3), -abs(bottoms[k])))
    return best, scores, bottoms


def house_from_semexp_floor(
    name: str,
    floor_info: dict,
    scn: dict | None = None,
    floor_index: int = 0,
    stats: FurnitureStats | None = None,
    body_radius_m: float = AGENT_RADIUS_M,
) -> House:
    """Convert one decoded SemExp floor (and optionally its ``.scn``) into a House."""
    try:
        sem = np.asarray(floor_info["sem_map"]) > 0
        origin_cm = np.asarray(floor_info["origin"], float).reshape(2)
    except (KeyError, TypeError, ValueError) as exc:
        raise GibsonError(f"scene {name!r}: floor entry lacks sem_map/origin ({exc})") from exc
    n_channels = 1 + len(GIBSON_OBJECTS)
    if sem.ndim != 3 or sem.shape[0] != n_channels:
        raise GibsonError(
            f"scene {name!r}: sem_map has shape {sem.shape}, expected ({n_channels}, H, W)"
        )
    shape = sem.shape[1:]
    ox, oy = origin_cm[0] / 100.0, origin_cm[1] / 100.0
    channels = sem[1:]

    navigable = ndimage.binary_dilation(sem[0], disk(SEMEXP_DILATION_RADIUS_CELLS))

    scn_floor = None
    floor_scores: dict[str, float] = {}
    bottoms: dict[str, float] = {}
    if scn is not None:
        scn_floor, floor_scores, bottoms = _choose_floor(scn, navigable, channels, ox, oy)

    # Objects: components per channel, smaller ones painted last so they win overlaps.
    components = []
    structure = np.ones((3, 3), bool)
    for k in range(len(GIBSON_OBJECTS)):
        labels, n = ndimage.label(channels[k], structure)
        for sl_index, sl in enumerate(ndimage.find_objects(labels)):
            if sl is None:
                continue
            mask = labels[sl] == sl_index + 1
            components.append((int(mask.sum()), k, sl, mask))
    components.sort(key=lambda c: -c[0])
    object_map = np.full(shape, NO_INSTANCE, np.int32)
    for i, (_, _, sl, mask) in enumerate(components):
        object_map[sl][mask] = i
    overlap_cells = int((channels.sum(axis=0) > 1).sum())

    # Rooms: smallest box wins; painted on navigable and object cells only.
    room_map = np.full(shape, NO_INSTANCE, np.int32)
    rooms: list[Room] = []
    scn_room_ids: list[int] = []
    floor_z = 0.0
    if scn_floor is not None:
        assert scn is not None
        floor_z = bottoms[scn_floor]
        paintable = navigable | (object_map != NO_INSTANCE)
        boxes = []
        for room in scn["rooms"]:
            if str(room["floor_number"]) != scn_floor:
                continue
            category = normalise_room_category(str(room["scene_category"]))
            if category is None:
                continue
            box = _world_box(room)
            boxes.append(((box[1] - box[0]) * (box[3] - box[2]), room, category, box))
        boxes.sort(key=lambda b: -b[0])
        for _, room, category, box in boxes:
            sl = _cells(box, ox, oy, shape)
            region = paintable[sl]
            if not region.any():
                continue
            rid = len(rooms)
            room_map[sl][region] = rid
            rooms.append(Room(rid, category))
            scn_room_ids.append(int(room["id"]))
        # Drop rooms whose every cell went to smaller boxes; renumber densely.
        present = set(np.unique(room_map).tolist()) - {NO_INSTANCE}
        remap = np.full(len(rooms) + 1, NO_INSTANCE, np.int32)
        kept_rooms, kept_ids = [], []
        for r in rooms:
            if r.instance_id in present:
                remap[r.instance_id + 1] = len(kept_rooms)
                kept_rooms.append(Room(len(kept_rooms), r.category))
                kept_ids.append(scn_room_ids[r.instance_id])
        room_map = remap[room_map + 1]
        rooms, scn_room_ids = kept_rooms, kept_ids

    interiors = np.zeros(shape, bool)
    if scn_floor is not None:
        margin = int(round(ROOM_WALL_MARGIN_M / RESOLUTION_M))
        for _, _, _, box in boxes:
            sl = _cells(box, ox, oy, shape)
            r0, r1 = sl[0].start + margin, sl[0].stop - margin
            c0, c1 = sl[1].start + margin, sl[1].stop - margin
            if r1 > r0 and c1 > c0:
                interiors[r0:r1, c0:c1] = True
    labelled = channels.any(axis=0)
    walls, furniture = _walls_and_furniture(navigable, labelled, interiors, body_radius_m)
    low_edges = _undrawn_edges(navigable, labelled, walls | furniture, body_radius_m)
    obstacle = (walls | furniture | low_edges | labelled) & ~navigable
    heights, floor_shift_m = _object_heights(components, scn, scn_floor, floor_z, ox, oy, stats)
    fixtures = _furniture_fixtures(
        furniture, scn, scn_floor, floor_z + floor_shift_m, ox, oy, stats
    ) + _low_edge_fixtures(low_edges)
    objects = []
    for i, (_, k, sl, _mask) in enumerate(components):
        cells = object_map[sl] == i
        if not cells.any():
            continue
        room_ids = room_map[sl][cells]
        room_ids = room_ids[room_ids != NO_INSTANCE]
        room_id = int(np.bincount(room_ids).argmax()) if room_ids.size else NO_INSTANCE
        z0, z1 = heights[i]
        objects.append(ObjectInstance(i, GIBSON_OBJECTS[k], z0, z1, room_id))
    # Renumber objects densely (components hidden by smaller ones own no cell).
    remap = np.full(len(components) + 1, NO_INSTANCE, np.int32)
    dense = []
    for o in objects:
        remap[o.instance_id + 1] = len(dense)
        dense.append(ObjectInstance(len(dense), o.category, o.z_min_m, o.z_max_m, o.room_id))
    object_map = remap[object_map + 1]

    return House(
        name=name,
        resolution_m=RESOLUTION_M,
        origin_x_m=float(ox),
        origin_y_m=float(oy),
        navigable=navigable,
        obstacle=obstacle,
        room_map=room_map,
        rooms=tuple(rooms),
        object_map=object_map,
        objects=tuple(dense),
        source="gibson",
        # SemExp's goal is the raw channel, overlaps included (data README); keep it exact.
        category_masks={
            GIBSON_OBJECTS[k]: np.ascontiguousarray(channels[k])
            for k in range(len(GIBSON_OBJECTS))
            if channels[k].any()
        },
        meta={
            "scene": name,
            "floor": int(floor_index),
            "floor_height_m": float(floor_info.get("floor_height", 0.0)),
            "origin_cm": [int(v) for v in origin_cm],
            "navigable_rule": "binary_dilation(sem_map[0], disk(2))",
            "obstacle_rule": "walls from the body radius beyond navigable, furniture in rooms, "
            "low edges in front of undrawn navigable edges, labelled cells "
            "(lrognav.world.gibson._walls_and_furniture, _undrawn_edges)",
            "body_radius_m": float(body_radius_m),
            "fixtures": fixtures,
            "n_wall_cells": int(walls.sum()),
            "n_furniture_cells": int(furniture.sum()),
            "n_low_edge_cells": int(low_edges.sum()),
            "overlap_cells": overlap_cells,
            "scn_floor": scn_floor,
            "scn_floor_scores": {k: round(v, 4) for k, v in floor_scores.items()},
            "scn_room_ids": scn_room_ids,
            "scn_floor_shift_m": round(floor_shift_m, 3),
        },
    )


def _object_heights(
    components: list,
    scn: dict | None,
    scn_floor: str | None,
    floor_z: float,
    ox: float,
    oy: float,
    stats: FurnitureStats | None,
) -> tuple[list[tuple[float, float]], float]:
    """((z_min, z_max) per component: its 3D Scene Graph box if one matches, else the median;
    the floor height shift applied to the boxes)."""
    defaults = {}
    table = stats if stats is not None else FurnitureStats.load()
    for category in GIBSON_OBJECTS:
        z0 = table.size_quantile(category, "z_min_m", 0.5)
        z0 = 0.0 if z0 < 0.1 else round(z0, 3)
        defaults[category] = (z0, round(z0 + table.size_quantile(category, "height_m", 0.5), 3))
    candidates: dict[int, list[tuple[float, float, float, float]]] = {}
    if scn is not None and scn_floor is not None:
        room_floor = {r["id"]: str(r["floor_number"]) for r in scn["rooms"]}
        for obj in scn["objects"]:
            category = COCO_NAME_TO_GIBSON.get(obj.get("class_"))
            if category is None or room_floor.get(obj.get("parent_room")) != scn_floor:
                continue
            x0, x1, y0, y1, z0, z1 = _world_box(obj)
            candidates.setdefault(GIBSON_OBJECTS.index(category), []).append(
                ((x0 + x1) / 2, (y0 + y1) / 2, z0 - floor_z, z1 - floor_z)
            )
    matches = []
    for _, k, sl, mask in components:
        rows, cols = np.nonzero(mask)
        cx = ox + (sl[1].start + cols.mean() + 0.5) * RESOLUTION_M
        cy = oy + (sl[0].start + rows.mean() + 0.5) * RESOLUTION_M
        best = None
        for x, y, z0, z1 in candidates.get(k, ()):
            d = float(np.hypot(x - cx, y - cy))
            if d <= OBJECT_MATCH_M and (best is None or d < best[0]):
                best = (d, z0, z1)
        matches.append(best)
    # Room boxes do not always start at the floor the objects stand on (Pinesdale's chairs came
    # out at 1.2-2.4 m, Pomaria's at 2.8 m): shift by what floor-standing objects say.
    standing = [
        m[1]
        for m, (_, k, _, _) in zip(matches, components, strict=True)
        if m is not None and GIBSON_OBJECTS[k] in FLOOR_STANDING
    ]
    shift = float(np.median(standing)) if len(standing) >= 2 else 0.0
    shift = shift if abs(shift) > FLOOR_SHIFT_MIN_M else 0.0
    out = []
    for best, (_, k, _, _) in zip(matches, components, strict=True):
        if best is not None:
            best = (best[0], best[1] - shift, best[2] - shift)
        if (
            best is None
            or best[2] <= 0.05
            or (GIBSON_OBJECTS[k] in FLOOR_STANDING and best[1] > MAX_STANDING_Z_MIN_M)
        ):
            out.append(defaults[GIBSON_OBJECTS[k]])
            continue
        z0 = float(np.clip(best[1], 0.0, 2.8))
        z0 = 0.0 if z0 < 0.05 else z0
        z1 = float(np.clip(best[2], z0 + 0.02, 3.0))
        out.append((round(z0, 3), round(z1, 3)))
    return out, shift


def _walls_and_furniture(
    navigable: np.ndarray, labelled: np.ndarray, interiors: np.ndarray, body_radius_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """(walls, furniture): the unlabelled non-navigable cells the renderer draws.

    The map has no wall channel. Habitat's navmesh (channel 0) holds centre positions, so the
    geometry it avoided stands the body radius beyond it; drawing walls at the navigable edge
    (as before) put the camera against them, under the 0.5 m depth minimum, and SemExp's
    collision marks 0.1-0.3 m ahead behind them (issue 14: 33 % of steps were collisions).

    - walls: cells between ``body_radius_m`` and ``body_radius_m + WALL_BAND_M`` beyond the
      navigable map, everything enclosed by that shell (rooms without navmesh stay solid), and
      the ridge of every gap narrower than the body between two navigable areas (thin walls,
      which the distance rule alone would leave out: the agent would be stopped by nothing).
    - furniture: unlabelled obstacles wholly inside a room box (by ``ROOM_WALL_MARGIN_M``),
      drawn from ``FURNITURE_OFFSET_M`` beyond navigable cells, at furniture height
      (:func:`_furniture_fixtures`) instead of as 2.5 m walls that hid the objects on them.
    - labelled cells are never wall: the old 15 cm wall band around every labelled cell sealed
      objects that stand next to non-navigable floor (14.4 % of sampled episodes had no visible
      target; issue 14).
    """
    res = RESOLUTION_M
    free = ~navigable & ~labelled
    d_nav_m = ndimage.distance_transform_edt(~navigable) * res
    shell = (d_nav_m >= body_radius_m + res) & (d_nav_m <= body_radius_m + res + WALL_BAND_M)
    enclosed = ndimage.binary_fill_holes(navigable | shell | labelled)
    walls = free & enclosed & (d_nav_m >= body_radius_m + res)
    # Thin walls where rooms meet: gaps between navigable areas too narrow for the shell rule,
    # far from any deep wall that would stop the body already; drawn whole.
    reach = int(np.ceil((body_radius_m + res) / res)) + 1
    near_deep = ndimage.binary_dilation(walls, disk(reach))
    thin = free & enclosed & ~interiors & ~walls & ~near_deep
    comp, n = ndimage.label(thin, np.ones((3, 3), bool))
    if n:
        sizes = ndimage.sum(np.ones_like(comp), comp, index=np.arange(1, n + 1))
        keep = np.r_[False, sizes >= MIN_THIN_WALL_CELLS]
        walls |= keep[comp]

    inner = free & enclosed & interiors & (d_nav_m >= FURNITURE_OFFSET_M)
    comp, n = ndimage.label(inner, np.ones((3, 3), bool))
    furniture = np.zeros_like(inner)
    if n:
        outside = free & ~interiors
        touches = ndimage.binary_dilation(outside, iterations=2)
        sizes = ndimage.sum(np.ones_like(comp), comp, index=np.arange(1, n + 1))
        touching = ndimage.maximum(touches, comp, index=np.arange(1, n + 1))
        keep = np.zeros(n + 1, bool)
        keep[1:] = (
            (sizes >= MIN_FURNITURE_CELLS)
            & (sizes * res * res <= MAX_FURNITURE_M2)
            & ~np.asarray(touching, bool)
        )
        furniture = keep[comp]
    walls &= ~furniture
    if labelled.any():
        # A labelled object beyond the shell (a tv on the wall, a toilet in a bathroom the
        # navmesh missed) would stand behind it: no wall between it and the navigable floor.
        d_lab, (ri, ci) = ndimage.distance_transform_edt(~labelled, return_indices=True)
        behind = d_nav_m[ri, ci]
        in_front = (
            (d_lab * res <= OBJECT_RELIEF_M) & (behind >= body_radius_m + res) & (d_nav_m < behind)
        )
        walls &= ~in_front
    return walls, furniture


def _undrawn_edges(
    navigable: np.ndarray, labelled: np.ndarray, drawn: np.ndarray, body_radius_m: float
) -> np.ndarray:
    """Low edges: what is drawn in front of navigable edges that have nothing drawn near them.

    Where :func:`_walls_and_furniture` draws nothing within ``UNDRAWN_EDGE_M`` of the
    non-navigable cells at a navigable edge (gaps too narrow for the shell inside room boxes or beside deep walls, shell cut away
    in front of a labelled object, furniture pieces too small to keep), the body is stopped by
    the navigable edge with nothing in view: on the 500 training-floor episodes of issue 25, FBE
    pushed against such edges up to 478 times in 500 steps. In front of each such edge this
    draws, at ``LOW_EDGE_TOP_M``: the ridge of a narrow gap (cells at a local maximum of the
    distance to navigable floor, the middle of the gap) and the shell's inner face (one cell at
    the body radius beyond the navigable map) of a deeper one. The ridge keeps the body's loss
    small (a gap ``w`` wide costs it only where ``w / 2`` is under the body radius), and the low
    top keeps every object behind visible.
    """
    res = RESOLUTION_M
    free = ~navigable & ~labelled & ~drawn
    # The non-navigable cells at the edge, not the navigable ones: a navigable cell beside a
    # one-cell notch of the speckled map is an edge too, and its shell is drawn past the notch.
    edge = free & ndimage.binary_dilation(navigable, np.ones((3, 3), bool))
    d_drawn_m = ndimage.distance_transform_edt(~(drawn | labelled)) * res
    undrawn = edge & (d_drawn_m > UNDRAWN_EDGE_M)
    if not undrawn.any():
        return np.zeros_like(navigable)
    reach = int(np.ceil(UNDRAWN_EDGE_M / res))
    front = free & ndimage.binary_dilation(undrawn, disk(reach))
    d_nav_m = ndimage.distance_transform_edt(~navigable) * res
    face_m = body_radius_m + res
    # One- and two-cell cracks of the speckled map (the middle under 0.1 m deep) are left alone:
    # a ridge there would keep the body its radius back from every notch of the edge.
    ridge = (
        (d_nav_m >= MIN_RIDGE_DEPTH_M - 1e-9)
        & (d_nav_m < face_m)
        & _ridge(np.where(navigable, 0.0, d_nav_m))
    )
    face = (d_nav_m >= face_m) & (d_nav_m < face_m + res)
    return front & (ridge | face)


def _ridge(depth: np.ndarray) -> np.ndarray:
    """Cells at a maximum of ``depth`` along a row, a column or a diagonal: the middle line of a
    gap, also where it widens along its length (a 3x3 maximum misses those). Deeper than one
    neighbour on that line and no shallower than the other, so an even-width gap has a two-cell
    ridge and a plateau none; drawn cells count, so the cells in front of a wall are no ridge."""
    pad = np.pad(depth, 1, constant_values=0.0)
    h, w = depth.shape
    out = np.zeros(depth.shape, bool)
    for dr, dc in ((0, 1), (1, 0), (1, 1), (1, -1)):
        ahead = pad[1 + dr : 1 + dr + h, 1 + dc : 1 + dc + w]
        behind = pad[1 - dr : 1 - dr + h, 1 - dc : 1 - dc + w]
        up, down = depth - ahead, depth - behind
        out |= ((up > 1e-9) & (down > -1e-9)) | ((up > -1e-9) & (down > 1e-9))
    return out & (depth > 0)


def _low_edge_fixtures(low_edges: np.ndarray) -> list[list]:
    """Fixture rows ``["low_edge", row0, row1, col0, col1, LOW_EDGE_TOP_M]`` of the low edges."""
    from lrognav.world.scene import merge_rectangles

    return [
        ["low_edge", int(r0), int(r1), int(c0), int(c1), LOW_EDGE_TOP_M]
        for r0, c0, r1, c1 in merge_rectangles(low_edges)
    ]


def _furniture_fixtures(
    furniture: np.ndarray,
    scn: dict | None,
    scn_floor: str | None,
    floor_z: float,
    ox: float,
    oy: float,
    stats: FurnitureStats | None,
) -> list[list]:
    """Fixture rows ``[kind, row0, row1, col0, col1, top_m]`` covering the furniture cells.

    Height, cell by cell: the tallest 3D Scene Graph object of the floor whose box covers the cell
    (any class: tables, sinks, ovens carry the furniture they stand in), else the median height
    of a dining table in the derived furniture statistics (0.67 m), the commonest unlabelled
    piece, so a piece rises above the camera (0.88 m) only where a box says it does.
    Before, the tallest box touching a piece set the whole piece: a potted plant's box over 4 of
    Ranchester's 1,384-cell piece made all of it 1.15 m, taller than the camera (issue 25).
    """
    from lrognav.world.scene import merge_rectangles

    table = stats if stats is not None else FurnitureStats.load()
    default_m = round(float(table.size_quantile("dining-table", "height_m", 0.5)), 3)
    top = np.full(furniture.shape, -np.inf)
    if scn is not None and scn_floor is not None:
        room_floor = {r["id"]: str(r["floor_number"]) for r in scn["rooms"]}
        for obj in scn["objects"]:
            if room_floor.get(obj.get("parent_room")) != scn_floor:
                continue
            x0, x1, y0, y1, z0, z1 = _world_box(obj)
            if z0 - floor_z > 0.3:
                continue
            sl = _cells((x0, x1, y0, y1), ox, oy, furniture.shape)
            top[sl] = np.maximum(top[sl], z1 - floor_z)
    top = np.where(np.isfinite(top), np.clip(top, 0.3, 2.0), default_m)
    top = np.round(np.where(furniture, top, 0.0), 3)
    rows: list[list] = []
    for value in np.unique(top[furniture]).tolist():
        for r0, c0, r1, c1 in merge_rectangles(furniture & (top == value)):
            rows.append(["sideboard", int(r0), int(r1), int(c0), int(c1), float(value)])
    return rows
