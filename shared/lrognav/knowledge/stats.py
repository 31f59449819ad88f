"""Empirical object-room statistics from real houses, and their rank agreement with an O2R matrix.

Consumes the research-data directory (given by the caller; never copied):
- ``gibson_3dsg/{tiny_verified,tiny_automated,medium_automated}/*.scn``: 3D Scene Graph
  annotations of Gibson buildings (rooms with ``scene_category``; objects with COCO ``class_``
  and ``parent_room``). A building in several folders is read once, from the first folder in
  that order (hand-verified beats automated).
- ``mp3d_cooccurrence/mpcat40_gt/{room_object,building_room}.npy`` with axis labels in
  ``labels_decoded_mpcat40.json``: object-instance counts per Matterport3D room category and room
  counts per building type over 90 buildings.

Produces :class:`CooccurrenceStats` in one of our vocabularies (Gibson objects and rooms from the
3DSG; MP3D objects and rooms, or the part of them that maps onto Gibson, from Matterport3D):
instance counts per (object, room category), rooms per category and, for the 3DSG, how many rooms
of a category hold the object at least once. From them: instances per room, P(object present |
room) and P(room | object). :func:`compare` gives per-object Spearman and Kendall rank
correlations over rooms between an :class:`~lrognav.knowledge.o2r.O2RMatrix` and one statistic,
flagging (not correlating) objects seen too rarely and leaving out rooms seen too rarely.
"""

from __future__ import annotations

import difflib
import json
import math
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from lrognav.categories import (
    COCO_NAME_TO_GIBSON,
    GIBSON_OBJECTS,
    GIBSON_ROOMS,
    GOAL_CATEGORIES,
    MP3D_OBJECTS,
    MP3D_ROOM_TO_GIBSON,
    MP3D_ROOMS,
    VOCABULARIES,
    mp3d_objects_to_gibson,
)
from lrognav.errors import LrognavError
from lrognav.knowledge.o2r import Kind, O2RMatrix, normalize_name

GIBSON_3DSG_SPLITS: tuple[str, ...] = ("tiny_verified", "tiny_automated", "medium_automated")


# Matterport3D room labels (decoded region categories) -> our MP3D rooms. "None" (unlabelled
# regions) maps nowhere. Our 28 rooms have neither a television room nor a balcony: a balcony is
# counted as a porch (MP3D groups porch/terrace/deck), a television room is left out.
MP3D_DATA_ROOMS_TO_MP3D: dict[str, str] = {
    "balcony": "porch",
    "bar": "bar",
    "bathroom": "bathroom",
    "bedroom": "bedroom",
    "classroom": "classroom",
    "closet": "closet",
    "conference room": "meeting room",
    "dining room": "dining room",
    "family room": "family room",
    "game room": "recroom",
    "garage": "garage",
    "gym": "gym",
    "hallway": "hallway",
    "kitchen": "kitchen",
    "laundry room": "laundry room",
    "library": "library",
    "living room": "living room",
    "lobby": "entryway",
    "lounge": "lounge",
    "office": "office",
    "porch": "porch",
    "spa": "spa",
    "staircase": "stairs",
    "utility room": "utility room",
    "yard": "outdoor",
}


MP3D_DATA_OBJECTS_TO_MP3D: dict[str, str] = {name: name for name in MP3D_OBJECTS}

# mpcat40 -> Gibson objects: lrognav.categories.MP3D_OBJECT_TO_GIBSON without "table" (every
# table, not a dining table: the O2R statistics compare only objects that are the same thing).
MP3D_DATA_OBJECTS_TO_GIBSON: dict[str, str] = mp3d_objects_to_gibson(tables_as_dining_tables=False)

STATISTICS: dict[str, str] = {
    "instances_per_room": "object instances per room of the category",
    "presence": "P(object present | room): share of rooms of the category holding one or more",
    "p_room_given_object": "P(room | object): share of the object's instances in rooms of the category",
}

# The statistic closest to the question the LLM answers ("would you expect to find it there?")
# and the one the Matterport3D totals allow: top rooms in the tables use it.
PRIMARY_STATISTIC = "instances_per_room"

DEFAULT_MIN_OBJECT_COUNT = 20
DEFAULT_MIN_ROOM_COUNT = 10
# Fewer rooms than this and a rank correlation says nothing.
MIN_ROOMS_TO_CORRELATE = 4


class DataNotFoundError(LrognavError, FileNotFoundError):
    """A research-data file the statistics need is missing or unreadable."""


def canonical_3dsg_room(raw: str) -> str | None:
    """A 3DSG ``scene_category`` as a Gibson room, mending typos; ``None`` when it is no room of ours.

    The automated annotations spell some rooms differently ("storage", "pantry") or with typos
    ("staricase", "bathrrom"); categories outside the 19 (elevator, sauna, ...) give ``None``.
    """
    key = normalize_name(raw).replace(" ", "_")
    if key in GIBSON_ROOMS:
        return key
    if f"{key}_room" in GIBSON_ROOMS:
        return f"{key}_room"
    # 0.85 accepts one or two slipped letters and rejects different rooms (bathroom/bedroom: 0.67).
    close = difflib.get_close_matches(key, GIBSON_ROOMS, n=1, cutoff=0.85)
    return close[0] if close else None


@dataclass(frozen=True, eq=False)
class CooccurrenceStats:
    """Real object-room counts in one vocabulary: rows ``objects``, columns ``rooms``.

    ``instance_counts[o, r]``: instances of object o found in rooms of category r.
    ``room_counts[r]``: rooms of category r.
    ``presence_counts[o, r]``: rooms of category r holding at least one o (``None`` when the
    source has only totals, as the Matterport3D matrices do).
    ``vocabulary``: the vocabulary the names come from (``gibson`` or ``mp3d``); ``objects`` and
    ``rooms`` may be a subset of it, in its order.
    """

    name: str
    title: str
    vocabulary: str
    objects: tuple[str, ...]
    rooms: tuple[str, ...]
    instance_counts: np.ndarray
    room_counts: np.ndarray
    presence_counts: np.ndarray | None = None
    provenance: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        shape = (len(self.objects), len(self.rooms))
        if self.instance_counts.shape != shape:
            raise ValueError(
                f"instance_counts shape {self.instance_counts.shape}, expected {shape}"
            )
        if self.room_counts.shape != (len(self.rooms),):
            raise ValueError(f"room_counts shape {self.room_counts.shape}, expected ({shape[1]},)")
        if self.presence_counts is not None and self.presence_counts.shape != shape:
            raise ValueError(
                f"presence_counts shape {self.presence_counts.shape}, expected {shape}"
            )

    @property
    def statistics(self) -> tuple[str, ...]:
        """Names of the statistics this source supports (keys of :data:`STATISTICS`)."""
        if self.presence_counts is None:
            return ("instances_per_room", "p_room_given_object")
        return ("instances_per_room", "presence", "p_room_given_object")

    def statistic(self, name: str) -> np.ndarray:
        """(objects x rooms) array of one statistic; NaN for rooms that never occur."""
        with np.errstate(invalid="ignore", divide="ignore"):
            rooms = np.where(self.room_counts > 0, self.room_counts, np.nan)
            if name == "instances_per_room":
                return self.instance_counts / rooms[None, :]
            if name == "presence":
                if self.presence_counts is None:
                    raise ValueError(f"{self.name} has no per-room presence counts")
                return self.presence_counts / rooms[None, :]
            if name == "p_room_given_object":
                totals = self.instance_counts.sum(axis=1, keepdims=True)
                return self.instance_counts / np.where(totals > 0, totals, np.nan)
        raise ValueError(f"unknown statistic {name!r}; expected one of {', '.join(STATISTICS)}")

    def to_json_dict(self) -> dict[str, Any]:
        def clean(array: np.ndarray) -> list[list[float | None]]:
            return [[None if math.isnan(v) else round(float(v), 6) for v in row] for row in array]

        data: dict[str, Any] = {
            "name": self.name,
            "title": self.title,
            "vocabulary": self.vocabulary,
            "objects": list(self.objects),
            "rooms": list(self.rooms),
            "instance_counts": self.instance_counts.astype(int).tolist(),
            "room_counts": self.room_counts.astype(int).tolist(),
            "presence_counts": None
            if self.presence_counts is None
            else self.presence_counts.astype(int).tolist(),
            "statistics": {name: clean(self.statistic(name)) for name in self.statistics},
            "provenance": self.provenance,
        }
        return data


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise DataNotFoundError(f"cannot read {path}: {exc.strerror or exc}") from None
    except json.JSONDecodeError as exc:
        raise DataNotFoundError(f"{path} is not valid JSON: {exc}") from None


def load_gibson_3dsg(
    data_dir: str | Path, splits: Sequence[str] = GIBSON_3DSG_SPLITS
) -> CooccurrenceStats:
    """Gibson object-room counts from the 3D Scene Graph annotations under ``data_dir``."""
    root = Path(data_dir) / "gibson_3dsg"
    if not root.is_dir():
        raise DataNotFoundError(
            f"{root} not found; expected the research-data root holding gibson_3dsg/"
        )
    buildings: dict[str, Path] = {}
    for split in splits:
        for path in sorted((root / split).glob("*.scn")):
            buildings.setdefault(path.stem, path)
    if not buildings:
        raise DataNotFoundError(f"no .scn files in {root}/{{{','.join(splits)}}}")
    obj_index = {name: i for i, name in enumerate(GIBSON_OBJECTS)}
    room_index = {name: i for i, name in enumerate(GIBSON_ROOMS)}
    instances = np.zeros((len(GIBSON_OBJECTS), len(GIBSON_ROOMS)))
    presence = np.zeros_like(instances)
    rooms_per_category = np.zeros(len(GIBSON_ROOMS))
    unmapped_rooms: Counter[str] = Counter()
    mended_rooms: Counter[str] = Counter()
    objects_without_room = 0
    objects_in_unmapped_rooms = 0
    other_classes = 0
    per_split: Counter[str] = Counter()
    for _building, path in sorted(buildings.items()):
        per_split[path.parent.name] += 1
        scene = _read_json(path)
        try:
            raw_rooms = scene["rooms"]
            raw_objects = scene["objects"]
        except (KeyError, TypeError):
            raise DataNotFoundError(
                f"{path}: expected a JSON object with rooms and objects"
            ) from None
        category_of: dict[Any, int | None] = {}
        for room in raw_rooms:
            category = canonical_3dsg_room(str(room.get("scene_category", "")))
            if category is None:
                unmapped_rooms[str(room.get("scene_category"))] += 1
                category_of[room.get("id")] = None
                continue
            if category != room.get("scene_category"):
                mended_rooms[f"{room.get('scene_category')} -> {category}"] += 1
            category_of[room.get("id")] = room_index[category]
            rooms_per_category[room_index[category]] += 1
        present: set[tuple[Any, int]] = set()
        for obj in raw_objects:
            gibson = COCO_NAME_TO_GIBSON.get(str(obj.get("class_")))
            if gibson is None:
                other_classes += 1
                continue
            room_id = obj.get("parent_room")
            if room_id not in category_of:
                objects_without_room += 1
                continue
            column = category_of[room_id]
            if column is None:
                objects_in_unmapped_rooms += 1
                continue
            instances[obj_index[gibson], column] += 1
            present.add((room_id, obj_index[gibson]))
        for room_id, row in present:
            presence[row, category_of[room_id]] += 1
    provenance = {
        "source": f"3D Scene Graph (Armeni et al.) Gibson annotations, {root}",
        "terms": "non-commercial research (gibson_3dsg/LICENSE); derived counts only",
        "buildings": len(buildings),
        "buildings_per_folder": dict(per_split),
        "rooms": int(rooms_per_category.sum()),
        "object_instances": int(instances.sum()),
        "room_categories_left_out": dict(unmapped_rooms.most_common()),
        "room_categories_mended": dict(mended_rooms.most_common()),
        "objects_without_parent_room": objects_without_room,
        "objects_in_left_out_rooms": objects_in_unmapped_rooms,
        "objects_of_other_classes": other_classes,
        "object_mapping": "COCO class_ -> Gibson object: "
        + ", ".join(f"{k} -> {v}" for k, v in COCO_NAME_TO_GIBSON.items() if k != v)
        + "; the others by the same name",
    }
    return CooccurrenceStats(
        name="gibson_3dsg",
        title=f"Gibson 3D Scene Graph ({len(buildings)} buildings)",
        vocabulary="gibson",
        objects=GIBSON_OBJECTS,
        rooms=GIBSON_ROOMS,
        instance_counts=instances,
        room_counts=rooms_per_category,
        presence_counts=presence,
        provenance=provenance,
    )


def load_mp3d(data_dir: str | Path, vocabulary: str = "mp3d") -> CooccurrenceStats:
    """Matterport3D object-room counts in our ``mp3d`` vocabulary, or mapped onto ``gibson``.

    The Gibson view keeps only the objects and rooms that are the same thing in both vocabularies
    (7 objects, 13 rooms), in Gibson order.
    """
    root = Path(data_dir) / "mp3d_cooccurrence"
    labels_path = root / "labels_decoded_mpcat40.json"
    if not labels_path.is_file():
        raise DataNotFoundError(
            f"{labels_path} not found; expected the research-data root holding mp3d_cooccurrence/"
        )
    labels = _read_json(labels_path)
    try:
        data_rooms = list(labels["rooms"])
        data_objects = list(labels["objects_mpcat40"])
    except (KeyError, TypeError):
        raise DataNotFoundError(
            f"{labels_path}: expected rooms and objects_mpcat40 lists"
        ) from None
    room_object = _load_npy(
        root / "mpcat40_gt" / "room_object.npy", (len(data_rooms), len(data_objects))
    )
    building_room = _load_npy(root / "mpcat40_gt" / "building_room.npy", (None, len(data_rooms)))
    if vocabulary == "mp3d":
        objects, rooms = MP3D_OBJECTS, MP3D_ROOMS
        room_map, object_map = MP3D_DATA_ROOMS_TO_MP3D, MP3D_DATA_OBJECTS_TO_MP3D
        name, title = "mp3d", "Matterport3D (90 buildings)"
    elif vocabulary == "gibson":
        room_map, object_map = MP3D_ROOM_TO_GIBSON, MP3D_DATA_OBJECTS_TO_GIBSON
        objects = tuple(o for o in GIBSON_OBJECTS if o in object_map.values())
        rooms = tuple(r for r in GIBSON_ROOMS if r in room_map.values())
        name, title = "mp3d_gibson", "Matterport3D mapped to Gibson (90 buildings)"
    else:
        raise ValueError(f"unknown vocabulary {vocabulary!r}; expected mp3d or gibson")
    obj_index = {o: i for i, o in enumerate(objects)}
    room_index = {r: i for i, r in enumerate(rooms)}
    instances = np.zeros((len(objects), len(rooms)))
    room_counts = np.zeros(len(rooms))
    rooms_per_data_room = building_room.sum(axis=0)
    left_out_rooms = {}
    for r, data_room in enumerate(data_rooms):
        target = room_map.get(data_room)
        if target is None:
            left_out_rooms[data_room] = int(rooms_per_data_room[r])
            continue
        column = room_index[target]
        room_counts[column] += rooms_per_data_room[r]
        for o, data_object in enumerate(data_objects):
            if data_object in object_map:
                instances[obj_index[object_map[data_object]], column] += room_object[r, o]
    provenance = {
        "source": f"Matterport3D co-occurrence counts (MIT-SPARK llm_scene_understanding), {root}",
        "terms": "Matterport3D terms: non-commercial research; derived counts only",
        "rooms": int(room_counts.sum()),
        "object_instances": int(instances.sum()),
        "room_mapping": {k: v for k, v in room_map.items() if k != v},
        "object_mapping": {k: v for k, v in object_map.items() if k != v},
        "data_rooms_left_out": left_out_rooms,
        "data_objects_left_out": [o for o in data_objects if o not in object_map],
    }
    return CooccurrenceStats(
        name=name,
        title=title,
        vocabulary=vocabulary,
        objects=tuple(objects),
        rooms=tuple(rooms),
        instance_counts=instances,
        room_counts=room_counts,
        presence_counts=None,
        provenance=provenance,
    )


def _load_npy(path: Path, shape: tuple[int | None, int]) -> np.ndarray:
    try:
        array = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise DataNotFoundError(f"cannot read {path}: {exc}") from None
    if array.ndim != 2 or any(
        s is not None and s != a for s, a in zip(shape, array.shape, strict=True)
    ):
        raise DataNotFoundError(
            f"{path}: shape {array.shape}, expected {tuple('*' if s is None else s for s in shape)} "
            "(labels_decoded_mpcat40.json)"
        )
    return array.astype(np.float64)


def load_all(data_dir: str | Path) -> list[CooccurrenceStats]:
    """Every source: Gibson 3DSG, Matterport3D (MP3D vocabulary), Matterport3D mapped to Gibson."""
    return [load_gibson_3dsg(data_dir), load_mp3d(data_dir, "mp3d"), load_mp3d(data_dir, "gibson")]


# ---- comparison ----------------------------------------------------------------------------


@dataclass(frozen=True)
class ObjectCorrelation:
    """Rank agreement over rooms for one object; ``flag`` says why there is none."""

    obj: str
    instances: int
    spearman: float | None
    spearman_p: float | None
    kendall: float | None
    flag: str | None = None
    top_llm: str | None = None
    top_data: str | None = None


@dataclass(frozen=True)
class Comparison:
    """Per-object rank correlations between one O2R matrix and one real statistic."""

    llm: str
    dataset: str
    dataset_title: str
    statistic: str
    kind: str
    objects: tuple[str, ...]
    rooms_used: tuple[str, ...]
    rooms_left_out: dict[str, str]
    objects_not_in_data: tuple[str, ...]
    rows: tuple[ObjectCorrelation, ...]
    min_object_count: int
    min_room_count: int

    def correlated(self) -> list[ObjectCorrelation]:
        return [row for row in self.rows if row.spearman is not None]

    def mean(self, measure: str = "spearman", objects: Sequence[str] | None = None) -> float | None:
        """Mean of ``spearman`` or ``kendall`` over the correlated (unflagged) objects."""
        values = [
            getattr(row, measure)
            for row in self.correlated()
            if objects is None or row.obj in objects
        ]
        return float(np.mean(values)) if values else None

    def goal_objects(self) -> tuple[str, ...]:
        return tuple(o for o in self.objects if o in GOAL_CATEGORIES)

    def to_json_dict(self) -> dict[str, Any]:
        goals = self.goal_objects()
        return {
            "llm": self.llm,
            "dataset": self.dataset,
            "dataset_title": self.dataset_title,
            "statistic": self.statistic,
            "statistic_meaning": STATISTICS[self.statistic],
            "kind": self.kind,
            "rooms_used": list(self.rooms_used),
            "rooms_left_out": self.rooms_left_out,
            "objects_not_in_data": list(self.objects_not_in_data),
            "min_object_count": self.min_object_count,
            "min_room_count": self.min_room_count,
            "objects": [
                {
                    "object": row.obj,
                    "instances": row.instances,
                    "spearman": row.spearman,
                    "spearman_p": row.spearman_p,
                    "kendall": row.kendall,
                    "flag": row.flag,
                    "top_room_llm": row.top_llm,
                    "top_room_data": row.top_data,
                }
                for row in self.rows
            ],
            "n_correlated": len(self.correlated()),
            "mean_spearman": self.mean("spearman"),
            "mean_kendall": self.mean("kendall"),
            "goal_objects": list(goals),
            "mean_spearman_goals": self.mean("spearman", goals) if goals else None,
            "mean_kendall_goals": self.mean("kendall", goals) if goals else None,
        }


def _match(names: Sequence[str], available: Sequence[str]) -> dict[str, int]:
    index = {normalize_name(n): i for i, n in enumerate(available)}
    return {n: index[normalize_name(n)] for n in names if normalize_name(n) in index}


def compare(
    matrix: O2RMatrix,
    stats: CooccurrenceStats,
    statistic: str = "instances_per_room",
    kind: Kind = "score",
    min_object_count: int = DEFAULT_MIN_OBJECT_COUNT,
    min_room_count: int = DEFAULT_MIN_ROOM_COUNT,
    llm_name: str = "llm",
) -> Comparison:
    """Spearman and Kendall (tau-b) correlation per object over the rooms both sides know.

    Rooms with fewer than ``min_room_count`` rooms in the data are left out (their rates are
    noise); objects with fewer than ``min_object_count`` instances in the rooms used, or whose
    row is constant on either side, are flagged instead of correlated.
    """
    from scipy import stats as scipy_stats

    if statistic not in stats.statistics:
        raise ValueError(
            f"{stats.name} has no statistic {statistic!r}; it has {', '.join(stats.statistics)}"
        )
    object_rows = _match(matrix.objects, stats.objects)
    room_columns = _match(matrix.rooms, stats.rooms)
    if not object_rows:
        raise ValueError(f"no object of the matrix is in {stats.name} ({', '.join(stats.objects)})")
    left_out: dict[str, str] = {}
    used: list[str] = []
    for room in matrix.rooms:
        if room not in room_columns:
            left_out[room] = "not in the data"
            continue
        n = int(stats.room_counts[room_columns[room]])
        if n < min_room_count:
            left_out[room] = f"{n} rooms < {min_room_count}"
            continue
        used.append(room)
    empirical = stats.statistic(statistic)
    llm_values = matrix.matrix(kind)
    llm_cols = [matrix.room_index(r) for r in used]
    data_cols = [room_columns[r] for r in used]
    rows = []
    for obj in matrix.objects:
        if obj not in object_rows:
            continue
        data_row = object_rows[obj]
        n_instances = int(stats.instance_counts[data_row, data_cols].sum()) if used else 0
        llm_row = llm_values[matrix.object_index(obj), llm_cols]
        real_row = empirical[data_row, data_cols]
        top_llm = used[int(np.argmax(llm_row))] if used else None
        top_data = used[int(np.nanargmax(real_row))] if used and n_instances else None
        flag = None
        if len(used) < MIN_ROOMS_TO_CORRELATE:
            flag = f"only {len(used)} rooms to rank (< {MIN_ROOMS_TO_CORRELATE})"
        elif n_instances < min_object_count:
            flag = f"only {n_instances} instances (< {min_object_count})"
        elif np.ptp(real_row) == 0:
            flag = "real statistic is the same in every room"
        elif np.ptp(llm_row) == 0:
            flag = "LLM score is the same in every room"
        if flag is not None:
            rows.append(
                ObjectCorrelation(obj, n_instances, None, None, None, flag, top_llm, top_data)
            )
            continue
        rho, p_value = scipy_stats.spearmanr(llm_row, real_row)
        tau, _ = scipy_stats.kendalltau(llm_row, real_row)
        rows.append(
            ObjectCorrelation(
                obj, n_instances, float(rho), float(p_value), float(tau), None, top_llm, top_data
            )
        )
    return Comparison(
        llm=llm_name,
        dataset=stats.name,
        dataset_title=stats.title,
        statistic=statistic,
        kind=kind,
        objects=tuple(row.obj for row in rows),
        rooms_used=tuple(used),
        rooms_left_out=left_out,
        objects_not_in_data=tuple(o for o in matrix.objects if o not in object_rows),
        rows=tuple(rows),
        min_object_count=min_object_count,
        min_room_count=min_room_count,
    )


def matrix_vocabulary(matrix: O2RMatrix) -> str | None:
    """The vocabulary of a matrix: its own, or the one whose rooms it has (a build of some objects)."""
    if matrix.vocabulary is not None:
        return matrix.vocabulary
    for name, (objects, rooms) in VOCABULARIES.items():
        if tuple(matrix.rooms) == rooms and set(matrix.objects) <= set(objects):
            return name
    return None


def compare_all(
    matrix: O2RMatrix,
    sources: Sequence[CooccurrenceStats],
    kind: Kind = "score",
    min_object_count: int = DEFAULT_MIN_OBJECT_COUNT,
    min_room_count: int = DEFAULT_MIN_ROOM_COUNT,
    llm_name: str = "llm",
) -> list[Comparison]:
    """:func:`compare` for every source sharing objects and rooms with ``matrix``, every statistic."""
    vocabulary = matrix_vocabulary(matrix)
    comparisons = []
    for source in sources:
        # Same names in two vocabularies need not mean the same room ("toilet", "office").
        if source.vocabulary != vocabulary or not _match(matrix.objects, source.objects):
            continue
        for statistic in source.statistics:
            comparisons.append(
                compare(matrix, source, statistic, kind, min_object_count, min_room_count, llm_name)
            )
    return comparisons


# ---- reporting -----------------------------------------------------------------------------

_SHORT = {"instances_per_room": "per-room", "presence": "presence", "p_room_given_object": "P(r|o)"}


def _fmt(value: float | None) -> str:
    return "-" if value is None else f"{value:+.2f}"


def _grouped(comparisons: Sequence[Comparison]) -> dict[str, list[Comparison]]:
    groups: dict[str, list[Comparison]] = {}
    for comparison in comparisons:
        groups.setdefault(comparison.dataset, []).append(comparison)
    return groups


_TEXT_COLUMNS = ("object", "top LLM", "top data", "flag")


def _table_rows(group: Sequence[Comparison]) -> tuple[list[str], list[list[str]]]:
    """One dataset's table: per object n, rho/tau per statistic, top rooms, flag; then means.

    The top rooms are those of the first statistic (instances per room).
    """
    header = ["object", "n"]
    for c in group:
        header += [f"rho {_SHORT[c.statistic]}", f"tau {_SHORT[c.statistic]}"]
    header += ["top LLM", "top data", "flag"]
    rows = []
    first = group[0]
    for i, row in enumerate(first.rows):
        cells = [row.obj, str(row.instances)]
        for c in group:
            cells += [_fmt(c.rows[i].spearman), _fmt(c.rows[i].kendall)]
        flags = dict.fromkeys(c.rows[i].flag for c in group if c.rows[i].flag)
        cells += [row.top_llm or "-", row.top_data or "-", "; ".join(flags)]
        rows.append(cells)
    goals = first.goal_objects()
    means: list[tuple[str, Sequence[str] | None]] = [
        (f"mean ({len(first.correlated())} objects)", None)
    ]
    if goals:
        n_goals = len([r for r in first.correlated() if r.obj in goals])
        means.append((f"mean goals ({n_goals})", goals))
    for label, objects in means:
        cells = [label, ""]
        for c in group:
            cells += [_fmt(c.mean("spearman", objects)), _fmt(c.mean("kendall", objects))]
        matches = [
            r.top_llm == r.top_data
            for r in first.correlated()
            if objects is None or r.obj in objects
        ]
        cells += [f"same top: {sum(matches)}/{len(matches)}", "", ""]
        rows.append(cells)
    return header, rows


def _heading(group: Sequence[Comparison]) -> list[str]:
    first = group[0]
    lines = [
        f"{first.llm} ({first.kind}) vs {first.dataset_title}: {len(first.rooms_used)} rooms "
        f"ranked per object"
    ]
    if first.rooms_left_out:
        lines.append(
            "rooms left out: "
            + ", ".join(f"{r} ({why})" for r, why in first.rooms_left_out.items())
        )
    if first.objects_not_in_data:
        lines.append("objects not in the data: " + ", ".join(first.objects_not_in_data))
    lines.append(
        "statistics: "
        + "; ".join(f"{_SHORT[c.statistic]} = {STATISTICS[c.statistic]}" for c in group)
    )
    return lines


def format_table(comparisons: Sequence[Comparison]) -> str:
    """Plain-text tables, one per dataset, with Spearman rho and Kendall tau per statistic."""
    blocks = []
    for group in _grouped(comparisons).values():
        header, rows = _table_rows(group)
        widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(header))]
        lines = _heading(group)
        for row in [header, *rows]:
            cells = [
                c.ljust(w) if header[i] in _TEXT_COLUMNS else c.rjust(w)
                for i, (c, w) in enumerate(zip(row, widths, strict=True))
            ]
            lines.append("  ".join(cells).rstrip())
        blocks.append("\n".join(lines))
    return "\n\n".join(blocks)


def format_markdown(comparisons: Sequence[Comparison]) -> str:
    """The same tables as Markdown."""
    blocks = ["# O2R matrix vs real object-room statistics", ""]
    for group in _grouped(comparisons).values():
        header, rows = _table_rows(group)
        heading = _heading(group)
        blocks.append(f"## {heading[0]}")
        blocks.append("")
        blocks.extend(f"- {line}" for line in heading[1:])
        blocks.append("")
        # "P(r|o)" would split a Markdown cell.
        blocks.append("| " + " | ".join(h.replace("|", "\\|") for h in header) + " |")
        blocks.append("|" + "|".join("---" for _ in header) + "|")
        blocks.extend("| " + " | ".join(c.replace("|", "\\|") for c in row) + " |" for row in rows)
        blocks.append("")
    return "\n".join(blocks)


def summary_json(
    comparisons: Sequence[Comparison], extra: Mapping[str, Any] | None = None
) -> dict[str, Any]:
    return {**(extra or {}), "comparisons": [c.to_json_dict() for c in comparisons]}
