"""Object-to-room (O2R) knowledge matrices: the type, its JSON file format, and the shipped data.

Consumes an O2R JSON file (ours, format ``lrognav-o2r`` version 1) or, once, the authors' table as
mirrored in the research data (``lrog_o2r/gibson_o2r.json``); produces an :class:`O2RMatrix`:
``positive`` and ``negative`` LLM scores in [0, 1] per (object, room) and the score LROGNav uses,
``score = positive - negative`` in [-1, 1], with a provenance record saying where the numbers came
from. The authors' Gibson matrix ships as package data (``lrognav/data/gibson_o2r_authors.json``,
MIT licence) and loads with :func:`load_authors_gibson`.

File format (JSON object)::

    {"format": "lrognav-o2r", "version": 1, "vocabulary": "gibson" | "mp3d" | null,
     "objects": [...], "rooms": [...],
     "positive": [[...]], "negative": [[...]], "score": [[...]],   # rows objects, columns rooms
     "provenance": {...}}
"""

from __future__ import annotations

import datetime as _dt
import json
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Literal

import numpy as np

from lrognav.categories import vocabulary as _vocabulary
from lrognav.errors import LrognavError

FILE_FORMAT = "lrognav-o2r"
FILE_VERSION = 1
AUTHORS_GIBSON_RESOURCE = "data/gibson_o2r_authors.json"

# score is stored for readers that do not recompute it; it must agree with positive - negative.
_SCORE_TOLERANCE = 1e-6
# Values are written rounded: the LLM gives two decimals, and 0.95 - 0.1 should read 0.85.
_WRITE_DECIMALS = 9

Kind = Literal["positive", "negative", "score"]
KINDS: tuple[Kind, ...] = ("positive", "negative", "score")


class O2RFormatError(LrognavError, ValueError):
    """An O2R matrix or file that breaks the format: shapes, ranges, names or JSON structure."""


def normalize_name(name: str) -> str:
    """Name as compared across sources: lower case, no apostrophes, one space between words.

    ``"Living_Room"``, ``"living-room"`` and ``"living room"`` all become ``"living room"``;
    ``"child's room"`` and ``"childs_room"`` become ``"childs room"``.
    """
    text = name.lower().replace("'", "").replace("\u2019", "")
    return re.sub(r"[^0-9a-z]+", " ", text).strip()


def _lookup(name: str, names: Sequence[str], what: str) -> int:
    try:
        return names.index(name)
    except ValueError:
        pass
    wanted = normalize_name(name)
    for i, candidate in enumerate(names):
        if normalize_name(candidate) == wanted:
            return i
    raise KeyError(f"unknown {what} {name!r}; expected one of {', '.join(names)}")


def _as_matrix(value: Any, name: str, shape: tuple[int, int]) -> np.ndarray:
    try:
        array = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise O2RFormatError(f"{name}: not a numeric matrix ({exc})") from None
    if array.shape != shape:
        raise O2RFormatError(f"{name}: shape {array.shape}, expected {shape} (objects x rooms)")
    if not np.all(np.isfinite(array)):
        bad = np.argwhere(~np.isfinite(array))[0]
        raise O2RFormatError(f"{name}: non-finite value at row {bad[0]}, column {bad[1]}")
    array.setflags(write=False)
    return array


def _check_range(array: np.ndarray, name: str, low: float, high: float, objects, rooms) -> None:
    outside = (array < low - _SCORE_TOLERANCE) | (array > high + _SCORE_TOLERANCE)
    if outside.any():
        r, c = np.argwhere(outside)[0]
        raise O2RFormatError(
            f"{name}[{objects[r]!r}, {rooms[c]!r}] = {array[r, c]:g}, expected a value in "
            f"[{low:g}, {high:g}]"
        )


def _check_names(names: Sequence[str], what: str) -> tuple[str, ...]:
    names = tuple(names)
    if not names:
        raise O2RFormatError(f"no {what} given")
    if not all(isinstance(n, str) and n for n in names):
        raise O2RFormatError(f"{what} must be non-empty strings")
    seen: dict[str, str] = {}
    for n in names:
        key = normalize_name(n)
        if key in seen:
            raise O2RFormatError(f"{what} {seen[key]!r} and {n!r} are the same name")
        seen[key] = n
    return names


@dataclass(frozen=True, eq=False)
class O2RMatrix:
    """Object-to-room scores: rows ``objects``, columns ``rooms``; arrays are read-only.

    ``positive``: how likely the object is found in the room, in [0, 1];
    ``negative``: how unlikely the room is to be relevant for the object, in [0, 1];
    ``score``: ``positive - negative`` in [-1, 1], the value LROGNav's O2R labels use.
    ``vocabulary``: ``gibson`` or ``mp3d`` when the names are exactly that vocabulary
    (:mod:`lrognav.categories`), else ``None``. Construction validates everything.
    """

    objects: tuple[str, ...]
    rooms: tuple[str, ...]
    positive: np.ndarray
    negative: np.ndarray
    score: np.ndarray
    provenance: dict[str, Any] = field(default_factory=dict)
    vocabulary: str | None = None

    def __post_init__(self) -> None:
        objects = _check_names(self.objects, "objects")
        rooms = _check_names(self.rooms, "rooms")
        shape = (len(objects), len(rooms))
        positive = _as_matrix(self.positive, "positive", shape)
        negative = _as_matrix(self.negative, "negative", shape)
        score = _as_matrix(self.score, "score", shape)
        _check_range(positive, "positive", 0.0, 1.0, objects, rooms)
        _check_range(negative, "negative", 0.0, 1.0, objects, rooms)
        _check_range(score, "score", -1.0, 1.0, objects, rooms)
        mismatch = np.abs(score - (positive - negative)) > _SCORE_TOLERANCE
        if mismatch.any():
            r, c = np.argwhere(mismatch)[0]
            raise O2RFormatError(
                f"score[{objects[r]!r}, {rooms[c]!r}] = {score[r, c]:g} but positive - negative "
                f"= {positive[r, c] - negative[r, c]:g}"
            )
        if not isinstance(self.provenance, Mapping):
            raise O2RFormatError("provenance must be a JSON object")
        object.__setattr__(self, "objects", objects)
        object.__setattr__(self, "rooms", rooms)
        object.__setattr__(self, "positive", positive)
        object.__setattr__(self, "negative", negative)
        object.__setattr__(self, "score", score)
        object.__setattr__(self, "provenance", dict(self.provenance))
        if self.vocabulary is not None:
            self.check_vocabulary(self.vocabulary)

    @classmethod
    def from_positive_negative(
        cls,
        objects: Sequence[str],
        rooms: Sequence[str],
        positive: Any,
        negative: Any,
        provenance: Mapping[str, Any] | None = None,
        vocabulary: str | None = None,
    ) -> O2RMatrix:
        """Matrix with ``score = positive - negative``."""
        shape = (len(objects), len(rooms))
        pos = _as_matrix(positive, "positive", shape)
        neg = _as_matrix(negative, "negative", shape)
        return cls(
            objects=tuple(objects),
            rooms=tuple(rooms),
            positive=pos,
            negative=neg,
            score=pos - neg,
            provenance=dict(provenance or {}),
            vocabulary=vocabulary,
        )

    @property
    def shape(self) -> tuple[int, int]:
        return (len(self.objects), len(self.rooms))

    def check_vocabulary(self, name: str) -> None:
        """Raise :class:`O2RFormatError` unless objects and rooms are vocabulary ``name``, in order."""
        try:
            objects, rooms = _vocabulary(name)
        except ValueError as exc:
            raise O2RFormatError(str(exc)) from None
        for what, mine, expected in (
            ("objects", self.objects, objects),
            ("rooms", self.rooms, rooms),
        ):
            if tuple(mine) != tuple(expected):
                missing = [n for n in expected if n not in mine]
                extra = [n for n in mine if n not in expected]
                detail = (
                    f"missing {missing}, unexpected {extra}" if missing or extra else "wrong order"
                )
                raise O2RFormatError(
                    f"{what} are not the {name} vocabulary ({detail}); expected {list(expected)}"
                )

    def matrix(self, kind: Kind = "score") -> np.ndarray:
        """One of the three (objects x rooms) arrays by name."""
        if kind not in KINDS:
            raise ValueError(f"unknown matrix kind {kind!r}; expected one of {', '.join(KINDS)}")
        return getattr(self, kind)

    def object_index(self, name: str) -> int:
        """Row of an object; exact name first, then the same name up to case, spaces, ``_``/``-``."""
        return _lookup(name, self.objects, "object")

    def room_index(self, name: str) -> int:
        """Column of a room; exact name first, then the same name up to case, spaces, ``_``/``-``."""
        return _lookup(name, self.rooms, "room")

    def value(self, obj: str, room: str, kind: Kind = "score") -> float:
        """The ``kind`` score of one (object, room) pair, by names."""
        return float(self.matrix(kind)[self.object_index(obj), self.room_index(room)])

    def row(self, obj: str, kind: Kind = "score") -> dict[str, float]:
        """Room name -> ``kind`` score for one object, in room order."""
        values = self.matrix(kind)[self.object_index(obj)]
        return {room: float(v) for room, v in zip(self.rooms, values, strict=True)}

    def ranked_rooms(self, obj: str, kind: Kind = "score") -> list[tuple[str, float]]:
        """(room, score) for one object, best first; ties keep room order."""
        return sorted(self.row(obj, kind).items(), key=lambda item: -item[1])

    def to_json_dict(self) -> dict[str, Any]:
        def rounded(array: np.ndarray) -> list[list[float]]:
            # round() then float() keeps -0.0 out of the file.
            return [[float(round(float(v), _WRITE_DECIMALS)) + 0.0 for v in row] for row in array]

        return {
            "format": FILE_FORMAT,
            "version": FILE_VERSION,
            "vocabulary": self.vocabulary,
            "objects": list(self.objects),
            "rooms": list(self.rooms),
            "positive": rounded(self.positive),
            "negative": rounded(self.negative),
            "score": rounded(self.score),
            "provenance": self.provenance,
        }

    @classmethod
    def from_json_dict(cls, data: Any, source: str = "<dict>") -> O2RMatrix:
        """Parse and validate a decoded O2R file; errors name ``source``."""
        if not isinstance(data, Mapping):
            raise O2RFormatError(f"{source}: expected a JSON object, got {type(data).__name__}")
        if data.get("format") != FILE_FORMAT:
            raise O2RFormatError(
                f"{source}: format is {data.get('format')!r}, expected {FILE_FORMAT!r}"
            )
        if data.get("version") != FILE_VERSION:
            raise O2RFormatError(
                f"{source}: version {data.get('version')!r} is not supported (expected {FILE_VERSION})"
            )
        missing = [
            k for k in ("objects", "rooms", "positive", "negative", "score") if k not in data
        ]
        if missing:
            raise O2RFormatError(f"{source}: missing fields {', '.join(missing)}")
        try:
            return cls(
                objects=tuple(data["objects"]),
                rooms=tuple(data["rooms"]),
                positive=data["positive"],
                negative=data["negative"],
                score=data["score"],
                provenance=data.get("provenance") or {},
                vocabulary=data.get("vocabulary"),
            )
        except O2RFormatError as exc:
            raise O2RFormatError(f"{source}: {exc}") from None

    def save(self, path: str | Path) -> Path:
        """Write the matrix as an O2R JSON file (parent folders are created)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(_dumps(self.to_json_dict()), encoding="utf-8")
        return path

    @classmethod
    def load(cls, path: str | Path) -> O2RMatrix:
        """Read and validate an O2R JSON file."""
        path = Path(path)
        try:
            text = path.read_text(encoding="utf-8")
        except OSError as exc:
            raise O2RFormatError(f"cannot read O2R file {path}: {exc.strerror or exc}") from None
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise O2RFormatError(f"{path}: not valid JSON ({exc})") from None
        return cls.from_json_dict(data, source=str(path))


def _dumps(data: Mapping[str, Any]) -> str:
    """JSON with one matrix row per line, so a diff of two matrices reads row by row."""
    parts = []
    for key, value in data.items():
        if key in KINDS:
            rows = ",\n  ".join(json.dumps(row) for row in value)
            text = f"[\n  {rows}\n ]"
        elif key == "provenance":
            text = json.dumps(value, indent=1).replace("\n", "\n ")
        else:
            text = json.dumps(value)
        parts.append(f" {json.dumps(key)}: {text}")
    return "{\n" + ",\n".join(parts) + "\n}\n"


def load_authors_gibson() -> O2RMatrix:
    """The LROGNav authors' Gibson matrix (15 objects x 19 rooms), shipped as package data."""
    resource = resources.files("lrognav").joinpath(AUTHORS_GIBSON_RESOURCE)
    data = json.loads(resource.read_text(encoding="utf-8"))
    return O2RMatrix.from_json_dict(data, source=f"lrognav/{AUTHORS_GIBSON_RESOURCE}")


def convert_authors_file(path: str | Path) -> O2RMatrix:
    """The authors' table as mirrored in the research data (``lrog_o2r/gibson_o2r.json``).

    That file holds ``objects``, ``rooms``, ``positive``, ``negative``, ``score`` and a ``source``
    note; this adds our provenance record. Used once to produce the shipped package data.
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise O2RFormatError(f"cannot read the authors' O2R table {path}: {exc}") from None
    missing = [k for k in ("objects", "rooms", "positive", "negative", "score") if k not in data]
    if missing:
        raise O2RFormatError(f"{path}: missing fields {', '.join(missing)}")
    provenance = {
        "source": "sunleyuan/lrog, poni/dataset_lrognav.py: obj_room_sc_po (positive), "
        "obj_room_sc_ne (negative), obj_room_sc (score = positive - negative)",
        "repository": "https://github.com/sunleyuan/lrog",
        "commit": "a317b3c",
        "licence": "MIT",
        "method": "LLM answers to a positive and a negative prompt per object, as released by the "
        "LROGNav authors (Sun et al.); the prompt texts are not in their repository",
        "source_note": data.get("source", ""),
        "converted_from": "lrog_o2r/gibson_o2r.json in the project's research data directory",
        "converted_on": _dt.date.today().isoformat(),
    }
    matrix = O2RMatrix(
        objects=tuple(data["objects"]),
        rooms=tuple(data["rooms"]),
        positive=data["positive"],
        negative=data["negative"],
        score=data["score"],
        provenance=provenance,
        vocabulary="gibson",
    )
    return matrix
