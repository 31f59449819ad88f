"""Furniture statistics derived from real annotations, and the sampler the house generator uses.

Consumes (only in :func:`derive_furniture_stats`, from a data directory the caller passes):
- ``gibson_3dsg/tiny_verified/*.scn`` and ``gibson_3dsg/medium_automated/*.scn`` (3D Scene Graph:
  rooms with ``scene_category`` / ``floor_area`` / box, objects with COCO ``class_`` / box /
  ``parent_room``). ``tiny_automated`` holds the same 30 buildings as ``tiny_verified`` with
  automatic labels, so it is left out to avoid counting those buildings twice.
- ``mp3d_cooccurrence/mpcat40_gt/room_object.npy`` with ``labels_decoded_mpcat40.json``
  (Matterport3D room x object counts), kept as a second opinion mapped onto our vocabularies.

Produces a small JSON table (``lrognav/data/furniture_stats.json`` in the package) with, per
Gibson room category, the distribution of the number of instances of each of the 15 Gibson
objects, per object the quantiles of its footprint (long and short side), height and elevation
above the room floor with their rank correlations, per room category the quantiles of its floor
area, the room programme of real floors that hold a kitchen, and provenance. The LLM
object-to-room matrix is deliberately not an input: houses built from these statistics must not
encode the scores the navigation method is later asked to exploit.

:class:`FurnitureStats` reads the table and samples counts and sizes from it.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import math
import re
from collections import Counter, defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lrognav.categories import (
    COCO_NAME_TO_GIBSON,
    GIBSON_OBJECTS,
    GIBSON_ROOMS,
    MP3D_OBJECT_TO_GIBSON,
    MP3D_ROOM_TO_GIBSON,
)
from lrognav.errors import LrognavError

FORMAT = "lrognav.furniture_stats/1"
DEFAULT_STATS_PATH = Path(__file__).resolve().parent.parent / "data" / "furniture_stats.json"

SCN_SUBSETS: tuple[str, ...] = ("tiny_verified", "medium_automated")
QUANTILE_LEVELS: tuple[float, ...] = (0.05, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95)
# Count histograms stop here; the last bin holds "this many or more".
COUNT_CAP = 12
SIZE_FIELDS: tuple[str, ...] = ("long_m", "short_m", "height_m", "z_min_m")


# medium_automated spells some rooms differently or misspells them; unknown ones are dropped.
ROOM_ALIASES: dict[str, str] = {
    "storage": "storage_room",
    "pantry": "pantry_room",
    "liviing_room": "living_room",
    "living_rooom": "living_room",
    "living-room": "living_room",
    "lving_room": "living_room",
    "staricase": "staircase",
    "coriidor": "corridor",
    "televisiion_room": "television_room",
    "garagge": "garage",
    "bathrrom": "bathroom",
    "shower": "bathroom",
    "toolshed": "storage_room",
    "reception": "lobby",
}


class StatsError(LrognavError):
    """The data directory or a statistics table is missing or malformed."""


# ---- derivation ---------------------------------------------------------------------------------
def normalise_room_category(name: str) -> str | None:
    """A 3D Scene Graph ``scene_category`` as a Gibson room name, or None when it has none."""
    name = ROOM_ALIASES.get(name, name)
    return name if name in GIBSON_ROOMS else None


def _digest(files: list[Path]) -> str:
    h = hashlib.sha256()
    for f in sorted(files):
        h.update(f.name.encode())
        h.update(f.read_bytes())
    return h.hexdigest()


def _quantiles(values: list[float]) -> list[float]:
    return [round(float(v), 4) for v in np.quantile(np.asarray(values), QUANTILE_LEVELS)]


def _rank_correlation(columns: np.ndarray) -> list[list[float]]:
    """Spearman correlation of the columns of an (n, k) array (identity when n is too small)."""
    n, k = columns.shape
    if n < 5:
        return np.eye(k).round(4).tolist()
    ranks = np.argsort(np.argsort(columns, axis=0), axis=0).astype(float)
    corr = np.corrcoef(ranks, rowvar=False)
    corr = np.nan_to_num(corr, nan=0.0)
    np.fill_diagonal(corr, 1.0)
    return corr.round(4).tolist()


def _pmf(counts: list[int], n_rooms: int) -> list[float]:
    hist = np.zeros(COUNT_CAP + 1)
    for c in counts:
        hist[min(c, COUNT_CAP)] += 1
    hist[0] += n_rooms - len(counts)
    pmf = (hist / max(n_rooms, 1)).round(5).tolist()
    while len(pmf) > 1 and pmf[-1] == 0:
        pmf.pop()
    return pmf


def _scn_files(data_dir: Path) -> dict[str, list[Path]]:
    root = data_dir / "gibson_3dsg"
    out: dict[str, list[Path]] = {}
    for subset in SCN_SUBSETS:
        folder = root / subset
        files = sorted(folder.glob("*.scn"))
        if not files:
            raise StatsError(
                f"no .scn files in {folder}; expected the 3D Scene Graph export under "
                f"DATA/gibson_3dsg/{{{','.join(SCN_SUBSETS)}}}"
            )
        out[subset] = files
    return out


def derive_furniture_stats(data_dir: Path) -> dict:
    """Build the statistics table from the research data under ``data_dir``.

    Raises :class:`StatsError` when an expected source is missing. Deterministic for a given
    data directory (apart from the date in the provenance).
    """
    data_dir = Path(data_dir)
    if not data_dir.is_dir():
        raise StatsError(f"data directory {data_dir} does not exist")
    subsets = _scn_files(data_dir)

    # per room instance: Counter of object categories
    rooms_by_category: dict[str, list[Counter]] = defaultdict(list)
    room_areas: dict[str, list[float]] = defaultdict(list)
    sizes: dict[str, list[tuple[float, float, float, float]]] = defaultdict(list)
    floor_programmes: list[Counter] = []
    skipped_rooms: Counter = Counter()
    n_objects_kept = 0
    n_objects_no_room = 0
    n_objects_unmapped_room = 0
    n_rooms_kept = 0
    n_buildings = 0
    for files in subsets.values():
        for path in files:
            try:
                scene = json.loads(path.read_text())
                rooms = {r["id"]: r for r in scene["rooms"]}
                objects = scene["objects"]
            except (ValueError, KeyError, TypeError) as exc:
                raise StatsError(f"{path}: not a 3D Scene Graph .scn file ({exc})") from exc
            n_buildings += 1
            per_room: dict[int, Counter] = {}
            per_floor: dict[str, Counter] = defaultdict(Counter)
            for rid, room in rooms.items():
                category = normalise_room_category(room["scene_category"])
                if category is None:
                    skipped_rooms[room["scene_category"]] += 1
                    continue
                per_room[rid] = Counter()
                per_floor[str(room["floor_number"])][category] += 1
                if room.get("floor_area"):
                    room_areas[category].append(float(room["floor_area"]))
            floor_programmes.extend(per_floor.values())
            for obj in objects:
                category = COCO_NAME_TO_GIBSON.get(obj["class_"])
                if category is None:
                    continue
                long_m, short_m = sorted(float(s) for s in obj["size"][:2])[::-1]
                height_m = float(obj["size"][2])
                room = rooms.get(obj.get("parent_room"))
                if room is None:
                    n_objects_no_room += 1
                    continue
                # Elevation above the parent room's box bottom, which sits on the room's floor.
                floor_z = room["location"][2] - room["size"][2] / 2
                z_min = max(0.0, obj["location"][2] - height_m / 2 - floor_z)
                if min(long_m, short_m, height_m) > 0:
                    sizes[category].append((long_m, short_m, height_m, z_min))
                if room["id"] in per_room:
                    per_room[room["id"]][category] += 1
                    n_objects_kept += 1
                else:
                    n_objects_unmapped_room += 1
            for rid, counter in per_room.items():
                category = normalise_room_category(rooms[rid]["scene_category"])
                rooms_by_category[category].append(counter)  # type: ignore[index]
                n_rooms_kept += 1

    room_objects: dict[str, dict] = {}
    for room in GIBSON_ROOMS:
        counters = rooms_by_category.get(room, [])
        n = len(counters)
        per_object = {}
        for obj in GIBSON_OBJECTS:
            counts = [c[obj] for c in counters if c[obj] > 0]
            total = sum(c[obj] for c in counters)
            per_object[obj] = {
                "pmf": _pmf(counts, n),
                "mean": round(total / n, 5) if n else 0.0,
                "presence": round(len(counts) / n, 5) if n else 0.0,
            }
        room_objects[room] = {"n_rooms": n, "objects": per_object}

    object_sizes: dict[str, dict] = {}
    for obj in GIBSON_OBJECTS:
        rows = np.asarray(sizes.get(obj, []), float).reshape(-1, 4)
        if len(rows) == 0:
            raise StatsError(f"no sized instances of {obj!r} in the 3D Scene Graph data")
        entry: dict = {"n": len(rows)}
        for j, name in enumerate(SIZE_FIELDS):
            entry[name] = _quantiles(rows[:, j].tolist())
        entry["rank_correlation"] = _rank_correlation(rows)
        object_sizes[obj] = entry

    areas = {
        room: {"n": len(v), "floor_area_m2": _quantiles(v)}
        for room, v in sorted(room_areas.items())
        if len(v) > 0
    }

    kitchen_floors = [p for p in floor_programmes if p["kitchen"] > 0]
    programmes = {
        "n_floors": len(floor_programmes),
        "n_floors_with_kitchen": len(kitchen_floors),
        "rooms_on_floors_with_kitchen": {
            room: {
                "presence": round(
                    sum(1 for p in kitchen_floors if p[room] > 0) / len(kitchen_floors), 5
                ),
                "mean_count": round(sum(p[room] for p in kitchen_floors) / len(kitchen_floors), 5),
            }
            for room in GIBSON_ROOMS
        }
        if kitchen_floors
        else {},
        "rooms_per_floor_with_kitchen": _quantiles([sum(p.values()) for p in kitchen_floors])
        if kitchen_floors
        else [],
    }

    mp3d = _mp3d_second_opinion(data_dir, room_objects)

    source_entries = [
        {
            "path": f"gibson_3dsg/{subset}/*.scn",
            "files": len(files),
            "sha256": _digest(files),
        }
        for subset, files in subsets.items()
    ]
    source_entries.extend(mp3d.pop("_sources"))
    return {
        "format": FORMAT,
        "provenance": {
            "script": "lrognav house derive-stats (lrognav.world.furniture_stats.derive_furniture_stats)",
            "date": _dt.date.today().isoformat(),
            "sources": source_entries,
            "counts": {
                "buildings": n_buildings,
                "rooms": n_rooms_kept,
                "objects_in_rooms": n_objects_kept,
                "objects_without_parent_room": n_objects_no_room,
                "objects_in_rooms_without_category": n_objects_unmapped_room,
                "rooms_without_category": dict(sorted(skipped_rooms.items())),
            },
            "notes": [
                "tiny_automated is left out: same buildings as tiny_verified, automatic labels.",
                "room categories normalised with ROOM_ALIASES (medium_automated misspellings).",
                "sizes are the axis-aligned 3D Scene Graph boxes: long/short footprint side, height; "
                "z_min is the box bottom above the parent room's box bottom, clamped at 0.",
                "the LLM object-to-room scores (lrog_o2r) are not an input.",
                "terms of the sources: non-commercial research (3D Scene Graph, Matterport3D).",
            ],
        },
        "objects": list(GIBSON_OBJECTS),
        "rooms": list(GIBSON_ROOMS),
        "quantile_levels": list(QUANTILE_LEVELS),
        "count_cap": COUNT_CAP,
        "room_objects": room_objects,
        "object_sizes": object_sizes,
        "room_areas": areas,
        "floor_programmes": programmes,
        "mp3d_cooccurrence": mp3d,
    }


def _mp3d_second_opinion(data_dir: Path, room_objects: dict[str, dict]) -> dict:
    """MP3D room x object counts on our labels, and how P(room | object) compares with 3DSG."""
    folder = data_dir / "mp3d_cooccurrence"
    labels_path = folder / "labels_decoded_mpcat40.json"
    matrix_path = folder / "mpcat40_gt" / "room_object.npy"
    for p in (labels_path, matrix_path):
        if not p.is_file():
            raise StatsError(f"missing Matterport co-occurrence file {p}")
    labels = json.loads(labels_path.read_text())
    mp_rooms, mp_objects = labels["rooms"], labels["objects_mpcat40"]
    matrix = np.load(matrix_path)
    if matrix.shape != (len(mp_rooms), len(mp_objects)):
        raise StatsError(
            f"{matrix_path}: shape {matrix.shape} does not match the labels "
            f"({len(mp_rooms)} rooms x {len(mp_objects)} objects)"
        )
    counts: dict[str, dict[str, float]] = defaultdict(lambda: defaultdict(float))
    for i, mp_room in enumerate(mp_rooms):
        room = MP3D_ROOM_TO_GIBSON.get(mp_room)
        if room is None:
            continue
        for j, mp_obj in enumerate(mp_objects):
            obj = MP3D_OBJECT_TO_GIBSON.get(mp_obj)
            if obj is not None:
                counts[room][obj] += float(matrix[i, j])
    mapped_objects = sorted(set(MP3D_OBJECT_TO_GIBSON.values()), key=GIBSON_OBJECTS.index)
    mapped_rooms = sorted(counts, key=GIBSON_ROOMS.index)
    agreement = {}
    for obj in mapped_objects:
        mp = np.array([counts[r][obj] for r in mapped_rooms])
        sg = np.array(
            [
                room_objects[r]["objects"][obj]["mean"] * room_objects[r]["n_rooms"]
                for r in mapped_rooms
            ]
        )
        if mp.sum() > 0 and sg.sum() > 0:
            p_mp, p_sg = mp / mp.sum(), sg / sg.sum()
            agreement[obj] = {
                "total_variation": round(0.5 * float(np.abs(p_mp - p_sg).sum()), 4),
                "top_room_mp3d": mapped_rooms[int(p_mp.argmax())],
                "top_room_3dsg": mapped_rooms[int(p_sg.argmax())],
            }
    return {
        "room_map": MP3D_ROOM_TO_GIBSON,
        "object_map": MP3D_OBJECT_TO_GIBSON,
        "counts": {r: {o: counts[r][o] for o in mapped_objects} for r in mapped_rooms},
        "p_room_given_object_agreement": agreement,
        "_sources": [
            {
                "path": "mp3d_cooccurrence/mpcat40_gt/room_object.npy",
                "sha256": _digest([matrix_path]),
            },
            {
                "path": "mp3d_cooccurrence/labels_decoded_mpcat40.json",
                "sha256": _digest([labels_path]),
            },
        ],
    }


def write_furniture_stats(stats: dict, path: Path) -> None:
    """Write the table as indented JSON with every list of numbers kept on one line."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps(stats, indent=1)
    text = _NUMBER_LIST.sub(lambda m: "[" + " ".join(m.group(0)[1:-1].split()) + "]", text)
    path.write_text(text + "\n")


_NUMBER_LIST = re.compile(r"\[[-0-9.eE,\s]*\]")


# ---- sampling -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class ObjectSize:
    """One sampled object box: footprint sides, height and elevation of its bottom."""

    long_m: float
    short_m: float
    height_m: float
    z_min_m: float


class FurnitureStats:
    """The derived table, with samplers for counts, sizes and room areas."""

    def __init__(self, table: dict) -> None:
        if table.get("format") != FORMAT:
            raise StatsError(f"not a furniture statistics table (format {table.get('format')!r})")
        self.table = table
        self._levels = np.asarray(table["quantile_levels"], float)
        self._pmf = {
            (room, obj): np.asarray(entry["pmf"], float)
            for room, r in table["room_objects"].items()
            for obj, entry in r["objects"].items()
        }
        self._sizes = {}
        for obj, entry in table["object_sizes"].items():
            quantiles = np.asarray([entry[f] for f in SIZE_FIELDS], float)
            corr = np.asarray(entry["rank_correlation"], float)
            # Spearman -> Pearson correlation of the Gaussian copula.
            gauss = 2.0 * np.sin(np.pi * corr / 6.0)
            w, v = np.linalg.eigh(gauss)
            chol = v @ np.diag(np.sqrt(np.clip(w, 1e-6, None)))
            self._sizes[obj] = (quantiles, chol)

    @classmethod
    def load(cls, path: Path | None = None) -> FurnitureStats:
        """The table at ``path``, by default the one shipped in the package."""
        path = Path(path) if path is not None else DEFAULT_STATS_PATH
        if not path.is_file():
            raise StatsError(
                f"furniture statistics not found at {path}; "
                "derive them with `lrognav house derive-stats --data-dir DATA --out FILE`"
            )
        return cls(json.loads(path.read_text()))

    @property
    def provenance(self) -> dict:
        return self.table["provenance"]

    def count_pmf(self, room: str, obj: str) -> np.ndarray:
        """P(k instances of ``obj`` in a room of category ``room``), k = 0..count_cap."""
        try:
            return self._pmf[(room, obj)]
        except KeyError:
            raise KeyError(f"no count statistics for {obj!r} in {room!r}") from None

    def presence(self, room: str, obj: str) -> float:
        return float(self.table["room_objects"][room]["objects"][obj]["presence"])

    def mean_count(self, room: str, obj: str) -> float:
        return float(self.table["room_objects"][room]["objects"][obj]["mean"])

    def n_rooms(self, room: str) -> int:
        return int(self.table["room_objects"][room]["n_rooms"])

    def sample_count(self, rng: np.random.Generator, room: str, obj: str) -> int:
        pmf = self.count_pmf(room, obj)
        total = pmf.sum()
        if total <= 0:
            return 0
        return int(rng.choice(len(pmf), p=pmf / total))

    def sample_size(self, rng: np.random.Generator, obj: str) -> ObjectSize:
        """A box drawn from the per-field quantiles, joined by a Gaussian copula."""
        quantiles, chol = self._sizes[obj]
        z = chol @ rng.standard_normal(chol.shape[0])
        u = np.array([0.5 * (1.0 + math.erf(v / math.sqrt(2.0))) for v in z])
        values = [float(np.interp(u[j], self._levels, quantiles[j])) for j in range(len(u))]
        return ObjectSize(*values)

    def size_quantile(self, obj: str, field: str, level: float) -> float:
        quantiles, _ = self._sizes[obj]
        return float(np.interp(level, self._levels, quantiles[SIZE_FIELDS.index(field)]))

    def sample_room_area_m2(self, rng: np.random.Generator, room: str) -> float:
        entry = self.table["room_areas"].get(room)
        if entry is None:
            raise KeyError(f"no floor-area statistics for room {room!r}")
        return float(np.interp(rng.uniform(0.1, 0.9), self._levels, entry["floor_area_m2"]))

    def room_area_quantile_m2(self, room: str, level: float) -> float:
        entry = self.table["room_areas"].get(room)
        if entry is None:
            raise KeyError(f"no floor-area statistics for room {room!r}")
        return float(np.interp(level, self._levels, entry["floor_area_m2"]))

    def room_presence_with_kitchen(self, room: str) -> float:
        """Share of real floors holding a kitchen that also hold this room."""
        return float(
            self.table["floor_programmes"]["rooms_on_floors_with_kitchen"][room]["presence"]
        )
