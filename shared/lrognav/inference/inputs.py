"""What the goal-predictor network reads, built the same way in training and at run time.

Consumes an online :class:`~lrognav.mapping.snapshot.MapSnapshot`'s channels (run time) or the
planes and modalities of a training sample (:mod:`lrognav.learning.examples`), the target
category and a room belief; produces :class:`ModelInputs` (the 17-channel partial map at the
model's resolution plus the multimodal-token inputs of the paper's eq. for X_t), and maps the
network's potentials back onto the online map (:func:`potential_to_map`). No torch and nothing
from :mod:`lrognav.learning`: the runtime policy and the trainer both call this module, so a
network never sees inputs built two ways.

Geometry. Both paths see a ``crop_size_cells`` square (24 m at 5 cm) with the agent at cell
``(S/2, S/2)``, reduced to ``input_size_cells`` by a block maximum (binary maps stay binary and a
one-cell object survives). Training crops are turned by a random yaw; the runtime crop is the
online map's own axes around the agent, which training covers.

Online map -> 17 channels (PONI ``do_proc``, lrog_spec 2.2): free = obstacle < 0.5 and explored
>= 0.5, wall = obstacle >= 0.5, objects = SemExp category channels 0..14 > 0 ("other" dropped).
Maps are carried bit-packed, one ``uint32`` code per cell, bit k = channel k
(:func:`pack_channels`).

Tokens (names are the ONNX input names, in :data:`INPUT_NAMES`):

- ``room_index`` / ``room_weight`` ``(3,)``: the top-3 room belief (index into ``GIBSON_ROOMS``,
  :data:`UNKNOWN_ROOM` when there is none) and its probabilities;
- ``llm_room_index`` / ``llm_room_weight`` ``(k,)``: the target's k best rooms by O2R score
  (:func:`top_k_rooms`);
- ``target_index`` ``()``: the target object (``GIBSON_OBJECTS`` order);
- ``distance`` ``(15,)``: metres to the nearest mapped instance of each category
  (:func:`nearest_instances`), divided by :data:`DISTANCE_NORM_M`, ``-1`` if none is mapped
  (from the partial map only);
- ``direction`` ``(15, 2)``: (cos, sin) of its direction in the crop frame, ``(0, 0)`` if none;
- ``room_map`` ``(19, S, S)``: per model cell, the room belief of the view that first saw it
  (zero where nothing saw it, or its view had no belief). At run time :class:`RoomViewMap`
  records the belief of the step at which each online-map cell was first explored; training
  draws, through the room classifier's confusion, a belief for the true room of the path
  waypoint whose view first covered the cell (:mod:`lrognav.learning.cache`). A block of the
  crop takes its centre cell's view, or the latest view of any of its cells when the centre was
  not seen. Only networks whose config says ``room_map`` read it (item 1 of issue 24: the O2R
  head sees which room each frontier lies in, not only the agent's).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from lrognav.categories import (
    GIBSON_OBJECTS,
    GIBSON_ROOMS,
    OBJECT_CHANNEL_OFFSET,
    OBJECT_MAP_CHANNELS,
    ONLINE_CATEGORY_OFFSET,
    ONLINE_EXPLORED,
    ONLINE_OBSTACLE,
)

N_OBJECTS = len(GIBSON_OBJECTS)
N_ROOMS = len(GIBSON_ROOMS)
N_MAP_CHANNELS = len(OBJECT_MAP_CHANNELS)  # 17: floor, wall, 15 objects
UNKNOWN_ROOM = N_ROOMS  # the embedding row of "no room belief"
N_BELIEF_ROOMS = 3  # the paper's top-3 (Algorithm PredictRoomTypes)
DISTANCE_NORM_M = 12.0  # half the crop side: distances of visible instances land in [0, ~1.5]
ABSENT_DISTANCE_M = -1.0
ABSENT_DIRECTION_BIN = 8
N_DIRECTION_BINS = 8

INPUT_NAMES: tuple[str, ...] = (
    "map",
    "room_index",
    "room_weight",
    "llm_room_index",
    "llm_room_weight",
    "target_index",
    "distance",
    "direction",
    "room_map",
)
# The map planes, and the multimodal tokens' inputs (what TokenEmbedding reads, in order).
MAP_INPUT_NAMES: tuple[str, ...] = ("map", "room_map")
TOKEN_INPUT_NAMES: tuple[str, ...] = tuple(n for n in INPUT_NAMES if n not in MAP_INPUT_NAMES)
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
    room_map: np.ndarray  # (19, S, S) float32, each cell a top-3 belief or 0

    def feed(self, names: tuple[str, ...] = INPUT_NAMES) -> dict[str, np.ndarray]:
        """A batch of one, keyed by input name (only ``names``: a model may not read them all)."""
        return {name: np.ascontiguousarray(getattr(self, name)[None]) for name in names}


def stack_inputs(items: list[ModelInputs]) -> dict[str, np.ndarray]:
    """A batch of several examples keyed by input name."""
    return {name: np.stack([getattr(i, name) for i in items]) for name in INPUT_NAMES}


# ---- map codes ---------------------------------------------------------------------------------
def pack_channels(channels: np.ndarray) -> np.ndarray:
    """``(C, H, W) bool`` with C <= 32 -> ``(H, W) uint32``, bit k = channel k."""
    channels = np.asarray(channels, dtype=bool)
    if channels.ndim != 3 or channels.shape[0] > 32:
        raise ValueError(f"expected (C <= 32, H, W) channels, got shape {channels.shape}")
    code = np.zeros(channels.shape[1:], np.uint32)
    for k in range(channels.shape[0]):
        code |= channels[k].astype(np.uint32) << np.uint32(k)
    return code


def unpack_channels(code: np.ndarray, n_channels: int) -> np.ndarray:
    """Inverse of :func:`pack_channels`: ``(H, W) uint32`` -> ``(n_channels, H, W) bool``."""
    code = np.ascontiguousarray(code, dtype="<u4")
    # Little-endian bytes, least significant bit first: column k of ``bits`` is bit k.
    bits = np.unpackbits(code.reshape(-1).view(np.uint8).reshape(-1, 4), axis=1, bitorder="little")
    return bits[:, :n_channels].T.reshape(n_channels, *code.shape).astype(bool)


# ---- reductions -------------------------------------------------------------------------------
def block_edges(size: int, out: int) -> np.ndarray:
    """Start index of each of ``out`` blocks covering ``0..size`` (block sides differ by <= 1)."""
    return np.floor(np.arange(out) * (size / out)).astype(np.int64)


def block_centres(size: int, out: int) -> np.ndarray:
    """The middle index of each of the ``out`` blocks of :func:`block_edges`."""
    edges = block_edges(size, out)
    return edges + np.diff(np.append(edges, size)) // 2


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
def top_k_rooms(o2r_score: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Indices ``(M, k) int16`` and scores ``(M, k) float32`` of each object's best rooms."""
    score = np.asarray(o2r_score, dtype=np.float64)
    if not 0 < k <= score.shape[1]:
        raise ValueError(f"top_k_rooms: k must be in 1..{score.shape[1]}, got {k}")
    # Stable sort on -score keeps the lower room index first among equal scores.
    order = np.argsort(-score, axis=1, kind="stable")[:, :k]
    return order.astype(np.int16), np.take_along_axis(score, order, axis=1).astype(np.float32)


def nearest_instances(
    input_object_code: np.ndarray,
    centre: tuple[int, int],
    resolution_m: float,
    connectivity: int = 8,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(present, distance_m, direction_rad, bin) per object from a partial object-map code.

    Instances are the connected components of the category's channel (``connectivity``, 8 as
    PONI's ``dirs``/``locs`` really compute) and "nearest" is by centroid from ``centre``;
    direction = ``atan2(d_row, d_col)`` in the crop frame, in (-pi, pi], and its 8-way bin
    ``round(direction / 45 deg) mod 8``. Absent: distance :data:`ABSENT_DISTANCE_M`, direction
    0, bin :data:`ABSENT_DIRECTION_BIN`."""
    n = len(GIBSON_OBJECTS)
    present = np.zeros(n, bool)
    distance = np.full(n, ABSENT_DISTANCE_M, np.float32)
    direction = np.zeros(n, np.float32)
    bins = np.full(n, ABSENT_DIRECTION_BIN, np.int8)
    code = np.asarray(input_object_code, dtype=np.uint32)
    bits = int(np.bitwise_or.reduce(code, axis=None))
    cr, cc = centre
    for m in range(n):
        bit = OBJECT_CHANNEL_OFFSET + m
        if not (bits >> bit) & 1:
            continue
        plane = ((code >> np.uint32(bit)) & np.uint32(1)).astype(np.uint8)
        rows = np.flatnonzero(plane.any(axis=1))
        cols = np.flatnonzero(plane.any(axis=0))
        r0, c0 = int(rows[0]), int(cols[0])
        sub = plane[r0 : rows[-1] + 1, c0 : cols[-1] + 1]
        k, _, _, centroids = cv2.connectedComponentsWithStats(
            sub, connectivity=connectivity, ltype=cv2.CV_32S
        )
        # OpenCV centroids are (x, y) = (col, row); label 0 is the background.
        d_row = centroids[1:k, 1] + r0 - cr
        d_col = centroids[1:k, 0] + c0 - cc
        dist = np.hypot(d_row, d_col)
        i = int(np.argmin(dist))
        angle = float(np.arctan2(d_row[i], d_col[i]))
        present[m] = True
        distance[m] = dist[i] * resolution_m
        direction[m] = angle
        bins[m] = int(np.round(angle / (2 * np.pi / N_DIRECTION_BINS))) % N_DIRECTION_BINS
    return present, distance, direction, bins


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
    room_map: np.ndarray | None = None,
) -> ModelInputs:
    """:class:`ModelInputs` from the reduced map and the geometry arrays: the token inputs are
    derived here, the one place for training samples, the cache and the online map.
    ``room_map`` None: no view had a belief (zeros)."""
    room_index, room_weight = belief_arrays(belief)
    s = planes.shape[-1]
    if room_map is None:
        room_map = np.zeros((N_ROOMS, s, s), np.float32)
    elif room_map.shape != (N_ROOMS, s, s):
        raise ValueError(f"room_map must be ({N_ROOMS}, {s}, {s}), got {room_map.shape}")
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
        room_map=np.asarray(room_map, np.float32),
    )


def belief_vector(belief: list[tuple[int, float]] | tuple[tuple[int, float], ...]) -> np.ndarray:
    """``(19,) float32``: a belief's probabilities at their rooms, 0 elsewhere (the unknown room
    and an empty belief give zeros)."""
    vec = np.zeros(N_ROOMS, np.float32)
    for room, probability in list(belief)[:N_BELIEF_ROOMS]:
        room = int(room)
        if room == UNKNOWN_ROOM:
            continue
        if not 0 <= room < N_ROOMS:
            raise ValueError(f"room index {room} is not in 0..{N_ROOMS}")
        vec[room] = float(probability)
    return vec


def block_view_ids(ids: np.ndarray, out: int) -> np.ndarray:
    """``(S, S)`` per-cell view ids (0 = not seen) -> ``(out, out)``: each block's centre cell's
    id, or the block's largest (latest) id where its centre has none."""
    ids = np.asarray(ids)
    size = ids.shape[0]
    edges = block_edges(size, out)
    centres = block_centres(size, out)
    centre = ids[np.ix_(centres, centres)]
    latest = np.maximum.reduceat(np.maximum.reduceat(ids, edges, axis=0), edges, axis=1)
    return np.where(centre > 0, centre, latest)


def room_map_planes(view_ids: np.ndarray, beliefs: np.ndarray) -> np.ndarray:
    """``(S, S)`` block view ids and ``(K, 19)`` beliefs (row 0 = no view: zeros) ->
    ``(19, S, S) float32``."""
    return np.ascontiguousarray(np.asarray(beliefs, np.float32)[view_ids].transpose(2, 0, 1))


class RoomViewMap:
    """Per online-map cell, the room belief of the step that first explored it (run time).

    :meth:`update` with each step's explored plane and room belief; :meth:`planes` gives the
    ``room_map`` input of a crop. The map is forgotten when its shape changes (a new map)."""

    MAX_VIEWS = 2**16 - 1

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self._ids: np.ndarray | None = None
        self._beliefs: list[np.ndarray] = [np.zeros(N_ROOMS, np.float32)]
        self._table: np.ndarray | None = None  # _beliefs stacked, until the next new view

    @property
    def views(self) -> int:
        """Steps that explored a new cell since the reset."""
        return len(self._beliefs) - 1

    def update(self, explored: np.ndarray, belief: list[tuple[int, float]]) -> None:
        explored = np.asarray(explored, bool)
        if self._ids is None or self._ids.shape != explored.shape:
            self.reset()
            self._ids = np.zeros(explored.shape, np.uint16)
        new = explored & (self._ids == 0)
        if not new.any():
            return
        if len(self._beliefs) <= self.MAX_VIEWS:
            self._beliefs.append(belief_vector(belief))
        else:  # a very long episode: later views share the last id's slot, overwritten
            self._beliefs[-1] = belief_vector(belief)
        self._ids[new] = len(self._beliefs) - 1
        self._table = None

    def planes(self, window: CropWindow) -> np.ndarray:
        """``(19, S_in, S_in)``: the ``room_map`` input of ``window``'s crop."""
        s_in = window.input_size_cells
        if self._ids is None:
            return np.zeros((N_ROOMS, s_in, s_in), np.float32)
        if self._table is None:
            self._table = np.stack(self._beliefs)
        crop = crop_planes(self._ids[None], window)[0]
        return room_map_planes(block_view_ids(crop, s_in), self._table)


def check_target(target_index: int) -> int:
    target_index = int(target_index)
    if not 0 <= target_index < N_OBJECTS:
        raise ValueError(f"target index {target_index} is not in 0..{N_OBJECTS - 1}")
    return target_index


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


def block_period_cells(spec: InputSpec) -> int:
    """The smallest crop shift that moves every block edge onto another block edge."""
    return spec.crop_size_cells // math.gcd(spec.crop_size_cells, spec.input_size_cells)


def crop_window(
    agent_row: float, agent_col: float, spec: InputSpec, anchor: str = "agent"
) -> CropWindow:
    """The crop around the agent: centred on its cell (``anchor="agent"``), or with its corner
    on the multiple of :func:`block_period_cells` nearest that (``"map"``: the agent then stands
    within half a period of the centre)."""
    from lrognav.stages import WINDOW_ANCHORS

    if anchor not in WINDOW_ANCHORS:
        raise ValueError(f"window anchor must be one of {WINDOW_ANCHORS}, got {anchor!r}")
    half = spec.crop_size_cells // 2
    top = int(math.floor(agent_row)) - half
    left = int(math.floor(agent_col)) - half
    if anchor == "map":
        period = block_period_cells(spec)
        top = int(round(top / period)) * period
        left = int(round(left / period)) * period
    return CropWindow(
        top=top,
        left=left,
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
    anchor: str = "agent",
    room_views: RoomViewMap | None = None,
) -> tuple[ModelInputs, CropWindow]:
    """The network inputs of an online SemExp map around the agent, and where the crop lies
    (``anchor``: :data:`WINDOW_ANCHORS`; ``room_views``: the ``room_map`` input's source,
    zeros without one)."""
    target_index = check_target(target_index)
    window = crop_window(agent_row, agent_col, spec, anchor)
    crop = crop_planes(online_to_object_planes(channels), window)
    agent = (int(math.floor(agent_row)) - window.top, int(math.floor(agent_col)) - window.left)
    code = pack_channels(crop)
    present, distance_m, direction_rad, _ = nearest_instances(code, agent, spec.resolution_m)
    distance, direction = geometry_arrays(present, distance_m, direction_rad)
    # the OR of packed codes is the block maximum of every channel at once (~1 ms, not ~30)
    planes = unpack_channels(block_or(code, spec.input_size_cells), N_MAP_CHANNELS)
    room_map = None if room_views is None else room_views.planes(window)
    inputs = assemble_inputs(
        planes.astype(np.float32),
        target_index,
        belief,
        o2r_score,
        spec,
        distance,
        direction,
        room_map,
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
    sizes = np.diff(np.append(block_edges(s, n), s))
    out = np.full((h, w), fill, np.float32)
    r0, c0 = max(window.top, 0), max(window.left, 0)
    r1, c1 = min(window.top + s, h), min(window.left + s, w)
    if r1 > r0 and c1 > c0:
        # every block repeated by its side: the crop at map resolution (a copy, as a gather
        # would be, several times faster than indexing with np.ix_), then the part on the map
        crop = np.repeat(np.repeat(potential, sizes, axis=0), sizes, axis=1)
        out[r0:r1, c0:c1] = crop[
            r0 - window.top : r1 - window.top, c0 - window.left : c1 - window.left
        ]
    return out
