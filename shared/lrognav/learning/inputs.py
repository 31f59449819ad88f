"""What the goal-predictor network reads and predicts, built the same way in training and at run time.

Consumes a training :class:`~lrognav.learning.sample.Sample` (training) or an online
:class:`~lrognav.mapping.snapshot.MapSnapshot` (run time), the target category and a room belief;
produces :class:`ModelInputs` (the 17-channel partial map at the model's resolution plus the
multimodal-token inputs of the paper's eq. for X_t) and, in training, :class:`ModelLabels` (the
object, area and O2R potentials at the same resolution, with their masks). No torch: the runtime
policy and the trainer both call this module, so a network never sees inputs built two ways.

Geometry. Both paths see a ``crop_size_cells`` square (24 m at 5 cm) with the agent at cell
``(S/2, S/2)``, reduced to ``input_size_cells`` by a block maximum (binary maps stay binary and a
one-cell object survives). Training crops are turned by a random yaw; the runtime crop is the
online map's own axes around the agent, which training covers.

Online map -> 17 channels (PONI ``do_proc``, lrog_spec 2.2): free = obstacle < 0.5 and explored
>= 0.5, wall = obstacle >= 0.5, objects = SemExp category channels 0..14 > 0 ("other" dropped).

Tokens (names are the ONNX input names, in :data:`INPUT_NAMES`):

- ``room_index`` / ``room_weight`` ``(3,)``: the top-3 room belief (index into ``GIBSON_ROOMS``,
  :data:`UNKNOWN_ROOM` when there is none) and its probabilities;
- ``llm_room_index`` / ``llm_room_weight`` ``(k,)``: the target's k best rooms by O2R score;
- ``target_index`` ``()``: the target object (``GIBSON_OBJECTS`` order);
- ``distance`` ``(15,)``: metres to the nearest mapped instance of each category, divided by
  :data:`DISTANCE_NORM_M`, ``-1`` if none is mapped (from the partial map only);
- ``direction`` ``(15, 2)``: (cos, sin) of its direction in the crop frame, ``(0, 0)`` if none.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lrognav.categories import (
    GIBSON_OBJECTS,
    GIBSON_ROOMS,
    OBJECT_MAP_CHANNELS,
    ONLINE_CATEGORY_OFFSET,
    ONLINE_EXPLORED,
    ONLINE_OBSTACLE,
)
from lrognav.learning.complete import NO_ROOM, pack_channels, unpack_channels
from lrognav.learning.modalities import nearest_instances, top_k_rooms
from lrognav.learning.sample import PF_SCALE

N_OBJECTS = len(GIBSON_OBJECTS)
N_ROOMS = len(GIBSON_ROOMS)
N_MAP_CHANNELS = len(OBJECT_MAP_CHANNELS)  # 17: floor, wall, 15 objects
UNKNOWN_ROOM = N_ROOMS  # the embedding row of "no room belief"
N_BELIEF_ROOMS = 3  # the paper's top-3 (Algorithm PredictRoomTypes)
DISTANCE_NORM_M = 12.0  # half the crop side: distances of visible instances land in [0, ~1.5]

INPUT_NAMES: tuple[str, ...] = (
    "map",
    "room_index",
    "room_weight",
    "llm_room_index",
    "llm_room_weight",
    "target_index",
    "distance",
    "direction",
)
# The potentials the decoders predict, channel counts, and their output value range.
HEAD_CHANNELS: dict[str, int] = {"object": N_OBJECTS, "area": 1, "o2r": N_OBJECTS}


@dataclass(frozen=True)
class InputSpec:
    """The network's view: a ``crop_size_cells`` crop at ``resolution_m``, reduced to
    ``input_size_cells``; ``top_k_rooms`` LLM rooms per target."""

    input_size_cells: int = 96
    crop_size_cells: int = 480
    resolution_m: float = 0.05
    top_k_rooms: int = 3

    def __post_init__(self) -> None:
        if not 0 < self.input_size_cells <= self.crop_size_cells:
            raise ValueError(
                f"input_size_cells must be in 1..{self.crop_size_cells}, got {self.input_size_cells}"
            )
        if self.crop_size_cells % 2:
            raise ValueError(f"crop_size_cells must be even, got {self.crop_size_cells}")
        if not 0 < self.top_k_rooms <= N_ROOMS:
            raise ValueError(f"top_k_rooms must be in 1..{N_ROOMS}, got {self.top_k_rooms}")

    @property
    def cell_m(self) -> float:
        """Side of one model-input cell in metres (tiny: 24 m / 96 = 0.25 m)."""
        return self.crop_size_cells * self.resolution_m / self.input_size_cells

    def to_dict(self) -> dict:
        return {
            "input_size_cells": self.input_size_cells,
            "crop_size_cells": self.crop_size_cells,
            "resolution_m": self.resolution_m,
            "top_k_rooms": self.top_k_rooms,
        }

    @classmethod
    def from_dict(cls, data: dict) -> InputSpec:
        return cls(**{k: data[k] for k in cls().to_dict() if k in data})


@dataclass(frozen=True, eq=False)
class ModelInputs:
    """One example's network inputs (see the module doc); :meth:`feed` batches them."""

    map: np.ndarray  # (17, S, S) float32 in {0, 1}
    room_index: np.ndarray  # (3,) int64
    room_weight: np.ndarray  # (3,) float32
    llm_room_index: np.ndarray  # (k,) int64
    llm_room_weight: np.ndarray  # (k,) float32
    target_index: np.ndarray  # () int64
    distance: np.ndarray  # (15,) float32
    direction: np.ndarray  # (15, 2) float32

    def feed(self, names: tuple[str, ...] = INPUT_NAMES) -> dict[str, np.ndarray]:
        """A batch of one, keyed by input name (only ``names``: a model may not read them all)."""
        return {name: np.ascontiguousarray(getattr(self, name)[None]) for name in names}


def stack_inputs(items: list[ModelInputs]) -> dict[str, np.ndarray]:
    """A batch of several examples keyed by input name."""
    return {name: np.stack([getattr(i, name) for i in items]) for name in INPUT_NAMES}


@dataclass(frozen=True, eq=False)
class ModelLabels:
    """Training targets at the model's resolution.

    ``object`` ``(15, S, S)`` in [0, 1], ``area`` ``(1, S, S)`` in [0, 1], ``o2r`` ``(15, S, S)``
    in [-1, 1]: the mean label over the support cells of each block, 0 where a block has none
    (PONI learns zeros away from the frontiers). ``support`` ``(S, S)``: blocks holding frontier
    support; ``loss_mask`` ``(S, S)``: blocks holding any mapped cell of the complete map
    (PONI's ``loss_masks``).
    """

    object: np.ndarray
    area: np.ndarray
    o2r: np.ndarray
    support: np.ndarray
    loss_mask: np.ndarray


# ---- reductions -------------------------------------------------------------------------------
def block_edges(size: int, out: int) -> np.ndarray:
    """Start index of each of ``out`` blocks covering ``0..size`` (block sides differ by <= 1)."""
    return np.floor(np.arange(out) * (size / out)).astype(np.int64)


def block_max(planes: np.ndarray, out: int) -> np.ndarray:
    """``(C, H, W)`` -> ``(C, out, out)``: the maximum of each block."""
    planes = np.asarray(planes)
    if planes.dtype == bool:
        planes = planes.view(np.uint8)
    rows = block_edges(planes.shape[-2], out)
    cols = block_edges(planes.shape[-1], out)
    return np.maximum.reduceat(np.maximum.reduceat(planes, rows, axis=-2), cols, axis=-1)


def block_or(code: np.ndarray, out: int) -> np.ndarray:
    """Bit-packed ``(H, W)`` uint32 channel codes -> ``(out, out)``: the OR of each block (the
    block maximum of every channel at once)."""
    code = np.asarray(code, np.uint32)
    rows = block_edges(code.shape[0], out)
    cols = block_edges(code.shape[1], out)
    return np.bitwise_or.reduceat(np.bitwise_or.reduceat(code, rows, axis=0), cols, axis=1)


def block_sum(planes: np.ndarray, out: int) -> np.ndarray:
    """``(C, H, W)`` -> ``(C, out, out)`` float64 sums of each block."""
    planes = np.asarray(planes, dtype=np.float64)
    rows = block_edges(planes.shape[-2], out)
    cols = block_edges(planes.shape[-1], out)
    return np.add.reduceat(np.add.reduceat(planes, rows, axis=-2), cols, axis=-1)


# ---- token inputs -----------------------------------------------------------------------------
def belief_arrays(
    rooms: list[tuple[int, float]] | tuple[tuple[int, float], ...],
) -> tuple[np.ndarray, np.ndarray]:
    """Top-3 (room index, probability) pairs -> padded ``room_index`` / ``room_weight``.

    An empty belief is one :data:`UNKNOWN_ROOM` entry of weight 1; missing entries pad with
    :data:`UNKNOWN_ROOM` at weight 0."""
    index = np.full(N_BELIEF_ROOMS, UNKNOWN_ROOM, np.int64)
    weight = np.zeros(N_BELIEF_ROOMS, np.float32)
    items = list(rooms)[:N_BELIEF_ROOMS]
    if not items:
        weight[0] = 1.0
    for i, (room, probability) in enumerate(items):
        if not (0 <= int(room) < N_ROOMS or int(room) == UNKNOWN_ROOM):
            raise ValueError(f"room index {room} is not in 0..{N_ROOMS}")
        index[i] = int(room)
        weight[i] = float(probability)
    return index, weight


def llm_arrays(o2r_score: np.ndarray, target_index: int, k: int) -> tuple[np.ndarray, np.ndarray]:
    """The target's ``k`` best rooms by O2R score and the scores."""
    rooms, scores = top_k_rooms(o2r_score, k)
    return rooms[target_index].astype(np.int64), scores[target_index].astype(np.float32)


def geometry_arrays(
    present: np.ndarray, distance_m: np.ndarray, direction_rad: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Per-category nearest-instance distance (normalised, -1 absent) and (cos, sin)."""
    present = np.asarray(present, bool)
    distance = np.where(present, np.asarray(distance_m, np.float32) / DISTANCE_NORM_M, -1.0)
    angle = np.asarray(direction_rad, np.float64)
    direction = np.stack([np.cos(angle), np.sin(angle)], axis=-1) * present[:, None]
    return distance.astype(np.float32), direction.astype(np.float32)


def assemble_inputs(
    planes: np.ndarray,
    target_index: int,
    belief: list[tuple[int, float]],
    o2r_score: np.ndarray,
    spec: InputSpec,
    distance: np.ndarray,
    direction: np.ndarray,
) -> ModelInputs:
    """:class:`ModelInputs` from the reduced map and the geometry arrays: the token inputs are
    derived here, the one place for training samples, the cache and the online map."""
    room_index, room_weight = belief_arrays(belief)
    llm_index, llm_weight = llm_arrays(o2r_score, target_index, spec.top_k_rooms)
    return ModelInputs(
        map=planes,
        room_index=room_index,
        room_weight=room_weight,
        llm_room_index=llm_index,
        llm_room_weight=llm_weight,
        target_index=np.asarray(target_index, np.int64),
        distance=distance,
        direction=direction,
    )


def _check_target(target_index: int) -> int:
    target_index = int(target_index)
    if not 0 <= target_index < N_OBJECTS:
        raise ValueError(f"target index {target_index} is not in 0..{N_OBJECTS - 1}")
    return target_index


# ---- training -----------------------------------------------------------------------------------
def inputs_from_sample(
    sample,  # noqa: ANN001 - lrognav.learning.sample.Sample (imported lazily by its callers)
    target_index: int,
    belief: list[tuple[int, float]],
    o2r_score: np.ndarray,
    spec: InputSpec,
) -> ModelInputs:
    """The network inputs of a training sample for one target and one (simulated) room belief."""
    target_index = _check_target(target_index)
    if sample.crop_size_cells != spec.crop_size_cells:
        raise ValueError(
            f"sample crop is {sample.crop_size_cells} cells, the spec wants {spec.crop_size_cells}"
        )
    planes = unpack_channels(
        block_or(sample.object_code * sample.visible, spec.input_size_cells), N_MAP_CHANNELS
    ).astype(np.float32)
    mod = sample.modalities
    distance, direction = geometry_arrays(
        mod.nearest_present, mod.nearest_distance_m, mod.nearest_direction_rad
    )
    return assemble_inputs(planes, target_index, belief, o2r_score, spec, distance, direction)


def labels_from_sample(sample, spec: InputSpec) -> ModelLabels:  # noqa: ANN001
    """The object, area and O2R targets of a sample at the model's resolution."""
    out = spec.input_size_cells
    size = sample.crop_size_cells
    # Labels live at the support cells only (Sample keeps them so): reduce those, not dense maps.
    flat = np.flatnonzero(sample.support.reshape(-1))
    mapped = sample.object_code.reshape(-1)[flat] != 0
    cells = flat[mapped]
    block_of = np.searchsorted(block_edges(size, out), np.arange(size), side="right") - 1
    block = block_of[cells // size] * out + block_of[cells % size]
    counts = np.bincount(block, minlength=out * out).astype(np.float64)
    has = counts > 0
    denom = np.where(has, counts, 1.0)

    def reduce(values_q: np.ndarray) -> np.ndarray:
        values = np.asarray(values_q, np.float64)[:, mapped] / PF_SCALE
        sums = np.stack([np.bincount(block, v, minlength=out * out) for v in values])
        return (sums / denom).astype(np.float32).reshape(-1, out, out)

    obj = reduce(sample.object_pf_q[2:])
    area = reduce(sample.area_pf_q[None])
    o2r = reduce(sample.o2r_q)
    loss_mask = block_or(sample.object_code, out) != 0
    has = has.reshape(out, out)
    return ModelLabels(object=obj, area=area, o2r=o2r, support=has, loss_mask=loss_mask)


# ---- run time -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class CropWindow:
    """Where a runtime crop sits on the online map: ``top``/``left`` map cell of crop cell (0, 0);
    crop cell ``(i, j)`` is map cell ``(top + i, left + j)``."""

    top: int
    left: int
    crop_size_cells: int
    input_size_cells: int


def online_to_object_planes(channels: np.ndarray) -> np.ndarray:
    """SemExp online map ``(20, H, W)`` float -> ``(17, H, W)`` bool (PONI ``do_proc``)."""
    obstacle = channels[ONLINE_OBSTACLE] >= 0.5
    free = (~obstacle) & (channels[ONLINE_EXPLORED] >= 0.5)
    objects = channels[ONLINE_CATEGORY_OFFSET : ONLINE_CATEGORY_OFFSET + N_OBJECTS] > 0
    return np.concatenate([free[None], obstacle[None], objects], axis=0)


def crop_window(agent_row: float, agent_col: float, spec: InputSpec) -> CropWindow:
    half = spec.crop_size_cells // 2
    return CropWindow(
        top=int(math.floor(agent_row)) - half,
        left=int(math.floor(agent_col)) - half,
        crop_size_cells=spec.crop_size_cells,
        input_size_cells=spec.input_size_cells,
    )


def crop_planes(planes: np.ndarray, window: CropWindow) -> np.ndarray:
    """``(C, H, W)`` map planes -> ``(C, S, S)`` crop, zero beyond the map."""
    c, h, w = planes.shape
    s = window.crop_size_cells
    out = np.zeros((c, s, s), planes.dtype)
    r0, c0 = max(window.top, 0), max(window.left, 0)
    r1, c1 = min(window.top + s, h), min(window.left + s, w)
    if r1 > r0 and c1 > c0:
        out[:, r0 - window.top : r1 - window.top, c0 - window.left : c1 - window.left] = planes[
            :, r0:r1, c0:c1
        ]
    return out


def inputs_from_online_map(
    channels: np.ndarray,
    agent_row: float,
    agent_col: float,
    target_index: int,
    belief: list[tuple[int, float]],
    o2r_score: np.ndarray,
    spec: InputSpec,
) -> tuple[ModelInputs, CropWindow]:
    """The network inputs of an online SemExp map around the agent, and where the crop lies."""
    target_index = _check_target(target_index)
    window = crop_window(agent_row, agent_col, spec)
    crop = crop_planes(online_to_object_planes(channels), window)
    half = spec.crop_size_cells // 2
    code = pack_channels(crop)
    present, distance_m, direction_rad, _ = nearest_instances(code, (half, half), spec.resolution_m)
    distance, direction = geometry_arrays(present, distance_m, direction_rad)
    # the OR of packed codes is the block maximum of every channel at once (~1 ms, not ~30)
    planes = unpack_channels(block_or(code, spec.input_size_cells), N_MAP_CHANNELS)
    inputs = assemble_inputs(
        planes.astype(np.float32), target_index, belief, o2r_score, spec, distance, direction
    )
    return inputs, window


def potential_to_map(
    potential: np.ndarray, window: CropWindow, map_shape: tuple[int, int], fill: float = 0.0
) -> np.ndarray:
    """A model-resolution ``(S_in, S_in)`` potential -> the online map grid (each map cell takes
    the value of the block it lies in; ``fill`` beyond the crop)."""
    potential = np.asarray(potential, np.float32)
    h, w = map_shape
    s, n = window.crop_size_cells, window.input_size_cells
    edges = block_edges(s, n)
    # block of every crop cell: the last edge <= cell
    block = np.searchsorted(edges, np.arange(s), side="right") - 1
    rows = np.arange(h) - window.top
    cols = np.arange(w) - window.left
    row_ok = (rows >= 0) & (rows < s)
    col_ok = (cols >= 0) & (cols < s)
    out = np.full((h, w), fill, np.float32)
    rb = block[rows[row_ok]]
    cb = block[cols[col_ok]]
    out[np.ix_(row_ok, col_ok)] = potential[np.ix_(rb, cb)]
    return out


# ---- the room belief training sees ---------------------------------------------------------------
def default_confusion(accuracy: float = 0.7) -> np.ndarray:
    """A ``(19, 19)`` row-stochastic P(reported room | true room): ``accuracy`` on the diagonal,
    the rest spread evenly. Stands in until a room classifier's measured matrix replaces it."""
    if not 0.0 <= accuracy <= 1.0:
        raise ValueError(f"accuracy must be in [0, 1], got {accuracy}")
    off = (1.0 - accuracy) / (N_ROOMS - 1)
    matrix = np.full((N_ROOMS, N_ROOMS), off)
    np.fill_diagonal(matrix, accuracy)
    return matrix


def measured_confusion(counts: np.ndarray, fallback_accuracy: float = 0.7) -> np.ndarray:
    """P(reported top room | true room) from a room classifier's measured counts: ``counts[t, p]``
    frames of true room ``t`` whose top room was ``p`` (``(19, 19)``, or ``(19, 20)`` as
    ``lrognav eval-rooms`` writes it, whose last column, no room reported, is dropped: the
    belief model always reports rooms). A true room with no counted frame keeps the
    :func:`default_confusion` row at ``fallback_accuracy``."""
    counts = np.asarray(counts, np.float64)
    if (
        counts.ndim != 2
        or counts.shape[0] != N_ROOMS
        or counts.shape[1] not in (N_ROOMS, N_ROOMS + 1)
    ):
        raise ValueError(
            f"a room confusion matrix is {N_ROOMS} x {N_ROOMS} (or {N_ROOMS + 1} columns with "
            f"'none'), got shape {counts.shape}"
        )
    if (counts < 0).any() or not np.isfinite(counts).all():
        raise ValueError("room confusion counts must be finite and not negative")
    counts = counts[:, :N_ROOMS]
    matrix = default_confusion(fallback_accuracy)
    seen = counts.sum(axis=1) > 0
    matrix[seen] = counts[seen] / counts[seen].sum(axis=1, keepdims=True)
    return matrix


def load_confusion(path: str | Path, fallback_accuracy: float = 0.7) -> np.ndarray:
    """:func:`measured_confusion` of a JSON file: ``lrognav eval-rooms --json`` output (key
    ``confusion``) or a room model card (``evaluation.confusion``)."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except OSError as exc:
        raise ValueError(f"room confusion file {path}: {exc.strerror or exc}") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"room confusion file {path} is not JSON: {exc}") from None
    counts = data.get("confusion") if isinstance(data, dict) else None
    if counts is None and isinstance(data, dict):
        counts = (data.get("evaluation") or {}).get("confusion")
    if counts is None:
        raise ValueError(
            f"room confusion file {path} has no 'confusion' (write one with "
            "`lrognav eval-rooms --json FILE`)"
        )
    try:
        return measured_confusion(np.asarray(counts, np.float64), fallback_accuracy)
    except ValueError as exc:
        raise ValueError(f"room confusion file {path}: {exc}") from None


@dataclass(frozen=True)
class RoomConfusion:
    """Turns a true room into the top-3 belief a room classifier would report.

    The reported distribution is a Dirichlet draw around the confusion row of the true room
    (``concentration`` sets how peaked single reports are), so its mean is the row: a classifier
    right ``accuracy`` of the time, unsure in proportion. ``NO_ROOM`` gives an empty belief.
    """

    matrix: np.ndarray
    concentration: float = 4.0

    def __post_init__(self) -> None:
        matrix = np.asarray(self.matrix, np.float64)
        if matrix.shape != (N_ROOMS, N_ROOMS):
            raise ValueError(f"confusion matrix must be {N_ROOMS}x{N_ROOMS}, got {matrix.shape}")
        if (matrix < 0).any() or not np.allclose(matrix.sum(axis=1), 1.0, atol=1e-6):
            raise ValueError("confusion matrix rows must be probability distributions")
        if not self.concentration > 0:
            raise ValueError(f"concentration must be positive, got {self.concentration}")
        object.__setattr__(self, "matrix", matrix)

    def belief(self, true_room: int, rng: np.random.Generator) -> list[tuple[int, float]]:
        if int(true_room) == NO_ROOM:
            return []
        alpha = self.concentration * self.matrix[int(true_room)] + 1e-3
        probs = rng.dirichlet(alpha)
        top = np.argsort(-probs, kind="stable")[:N_BELIEF_ROOMS]
        return [(int(r), float(probs[r])) for r in top]
