"""One PONI-style training sample: a rotated 24 m crop of a partial map, labels and modalities.

Consumes :class:`~lrognav.learning.complete.HouseMaps`, an O2R score matrix (15 x 19) and a
``numpy.random.Generator`` (or an explicit path, centre and rotation); produces a :class:`Sample`
(lrog_spec 3.4 step 4, 3.5, 4.2). A sample keeps its maps bit-packed and its labels at the
support cells only; the properties give the dense arrays the trainer reads.

Crop frame. The crop is ``S x S`` cells (480, 24 m at 5 cm) with the agent - the chosen waypoint
- at cell ``(S/2, S/2)`` (PONI's ``crop_map`` centre). Crop cell ``(i, j)`` shows the house cell
nearest to ``centre + R(theta) (j - S/2, i - S/2)`` in (col, row) = (x, y) coordinates, i.e. the
crop's +col axis points along world yaw ``theta`` (counter-clockwise from +x) and rows keep the
house's "rows grow with +y" handedness. ``theta ~ U(-pi, pi)``. Cells beyond the house are empty.

Resampling. PONI crops 48 m bilinearly, rotates bilinearly and crops 24 m with nearest; its
binary maps are then no longer binary and its distances are resampled as 1/d. Here every array
(maps, visibility, distances, rooms) is sampled once, nearest-neighbour, straight from the house
grid with the combined transform: binary maps stay binary, labels and maps stay aligned cell for
cell, and distances are the distances of real house cells (PONI's clamp to max + 1 m only
matters outside the house, where every label is masked anyway).

Pose (lrog_spec 9.10 fixed). ``agent_world_xyz_m`` = (x, y, z) of the centre cell in the world
frame of :mod:`lrognav.world.house` (x = +col, y = +row, z = floor height), and ``crop_yaw_rad``
= ``theta``, the world yaw of the crop's +x axis; the released code swaps x and z and stores -theta.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from lrognav.categories import (
    FLOOR_CHANNEL,
    GIBSON_OBJECTS,
    GIBSON_ROOMS,
    OBJECT_MAP_CHANNELS,
    ROOM_MAP_CHANNELS,
)
from lrognav.inference.inputs import unpack_channels
from lrognav.inference.rooms import NO_ROOM
from lrognav.learning.complete import HouseMaps
from lrognav.learning.config import DatasetConfig
from lrognav.learning.labels import frontier_geometry, o2r_potential, object_potential
from lrognav.learning.modalities import Modalities, modalities_from_codes
from lrognav.learning.paths import choose_start_goal, fmm_path, visibility_mask

# Potentials are stored as integers, value = q / PF_SCALE (object, area: uint16; O2R: int16),
# PONI's x 1000: exact for the two-decimal O2R scores, 1 cm of distance at d_max = 10 m.
PF_SCALE = 1_000


@dataclass(frozen=True, eq=False)
class Sample:
    """A training sample (see the module doc). ``S`` = crop size, ``n`` = support cells.

    Maps: ``object_code`` / ``room_code`` ``(S, S) uint32`` complete crop, bit k = channel k;
    ``visible`` ``(S, S) bool``; the partial maps are the complete ones where visible.
    Labels: ``frontier`` and ``support`` (= frontier max-pooled 7 x 7) ``(S, S) bool``; at the
    support cells in raster order, ``object_pf_q`` ``(17, n) uint16``, ``area_pf_q`` ``(n,)
    uint16`` and ``o2r_q`` ``(15, n) int16``, all ``value * PF_SCALE``.
    """

    house: str
    house_index: int
    sample_index: int
    sample_id: int
    seed: int
    config_hash: str
    resolution_m: float
    start_cell: tuple[int, int]
    goal_cell: tuple[int, int]
    centre_cell: tuple[int, int]
    rotation_rad: float
    agent_world_xyz_m: tuple[float, float, float]
    path_cells: np.ndarray
    object_code: np.ndarray
    room_code: np.ndarray
    visible: np.ndarray
    frontier: np.ndarray
    support: np.ndarray
    object_pf_q: np.ndarray
    area_pf_q: np.ndarray
    o2r_q: np.ndarray
    modalities: Modalities

    # ---- geometry -------------------------------------------------------------------------
    @property
    def crop_size_cells(self) -> int:
        return int(self.object_code.shape[0])

    @property
    def agent_cell(self) -> tuple[int, int]:
        """(row, col) of the agent in the crop."""
        s = self.crop_size_cells // 2
        return s, s

    @property
    def crop_yaw_rad(self) -> float:
        return self.rotation_rad

    def house_to_crop(self, cells: np.ndarray) -> np.ndarray:
        """House-grid (row, col) cells ``(N, 2)`` -> crop (row, col) as float ``(N, 2)``."""
        return house_to_crop(
            np.asarray(cells, float), self.centre_cell, self.rotation_rad, self.crop_size_cells
        )

    # ---- dense maps -----------------------------------------------------------------------
    @property
    def objects(self) -> np.ndarray:
        """Complete object map crop ``(17, S, S) bool``."""
        return unpack_channels(self.object_code, len(OBJECT_MAP_CHANNELS))

    @property
    def rooms(self) -> np.ndarray:
        """Complete room map crop ``(21, S, S) bool``."""
        return unpack_channels(self.room_code, len(ROOM_MAP_CHANNELS))

    @property
    def input_objects(self) -> np.ndarray:
        """Partial object map ``(17, S, S) bool`` (the network input)."""
        return unpack_channels(self.object_code * self.visible, len(OBJECT_MAP_CHANNELS))

    @property
    def input_rooms(self) -> np.ndarray:
        """Partial room map ``(21, S, S) bool``."""
        return unpack_channels(self.room_code * self.visible, len(ROOM_MAP_CHANNELS))

    # ---- dense labels ---------------------------------------------------------------------
    def _scatter(self, values: np.ndarray) -> np.ndarray:
        values = np.asarray(values)
        out = np.zeros((values.shape[0], self.support.size), np.float32)
        out[:, self.support.reshape(-1)] = values.astype(np.float32) / PF_SCALE
        return out.reshape(values.shape[0], *self.support.shape)

    @property
    def object_pf(self) -> np.ndarray:
        """Object potential ``(17, S, S) float32`` in [0, 1], zero off the frontier mask."""
        return self._scatter(self.object_pf_q)

    @property
    def area_pf(self) -> np.ndarray:
        """Area potential ``(1, S, S) float32`` in [0, 1]."""
        return self._scatter(self.area_pf_q[None])

    @property
    def o2r_pf(self) -> np.ndarray:
        """LROG room label ``(17, S, S) float32``: object PF floor/wall, 15 O2R maps in [-1, 1]."""
        return self._scatter(
            np.concatenate([self.object_pf_q[:2].astype(np.int32), self.o2r_q], axis=0)
        )

    @property
    def loss_mask(self) -> np.ndarray:
        """PONI's ``loss_masks`` plane ``(S, S) bool``: any channel of the complete map."""
        return self.object_code != 0

    @property
    def pf_mask(self) -> np.ndarray:
        """PONI's ``masks`` plane: complete map & frontier mask (the object-PF support)."""
        return self.support & (self.object_code != 0)


def dataset_hash(config: DatasetConfig, o2r_score: np.ndarray) -> str:
    """12 hex digits naming the settings and the O2R scores a sample's labels depend on."""
    score = np.ascontiguousarray(o2r_score, dtype="<f4")
    h = hashlib.sha256(config.config_hash().encode())
    h.update(str(score.shape).encode())
    h.update(score.tobytes())
    return h.hexdigest()[:12]


def sample_rng(seed: int, house: str, sample_index: int) -> np.random.Generator:
    """The generator of one sample: depends on the dataset seed, house name and index only."""
    house_key = int.from_bytes(hashlib.sha256(house.encode()).digest()[:8], "little")
    return np.random.default_rng(np.random.SeedSequence([int(seed), house_key, int(sample_index)]))


@lru_cache(maxsize=4)
def _crop_offsets(size: int) -> tuple[np.ndarray, np.ndarray]:
    half = size // 2
    v, u = np.mgrid[0:size, 0:size].astype(np.float64) - half
    for arr in (u, v):
        arr.setflags(write=False)
    return u, v


def crop_to_house(
    crop_row: np.ndarray,
    crop_col: np.ndarray,
    centre: tuple[int, int],
    rotation_rad: float,
    size: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Crop (row, col) -> the nearest house (row, col), as int64 (the crop transform of the
    module doc; :func:`house_to_crop` is its inverse)."""
    half = size // 2
    u = np.asarray(crop_col, np.float64) - half
    v = np.asarray(crop_row, np.float64) - half
    cos_t, sin_t = math.cos(rotation_rad), math.sin(rotation_rad)
    row = np.rint(centre[0] + sin_t * u + cos_t * v).astype(np.int64)
    col = np.rint(centre[1] + cos_t * u - sin_t * v).astype(np.int64)
    return row, col


def crop_source_cells(
    shape: tuple[int, int], centre: tuple[int, int], rotation_rad: float, size: int
) -> tuple[np.ndarray, np.ndarray]:
    """For every crop cell, the flat index of its house cell and whether it is inside the house.

    Returns ``(flat (S*S,) int64, valid (S*S,) bool)``; invalid cells point at index 0.
    """
    u, v = _crop_offsets(size)
    half = size // 2
    row, col = crop_to_house(v + half, u + half, centre, rotation_rad, size)
    row, col = row.reshape(-1), col.reshape(-1)
    h, w = shape
    valid = (row >= 0) & (row < h) & (col >= 0) & (col < w)
    flat = np.where(valid, row * w + col, 0)
    return flat, valid


def house_to_crop(
    cells: np.ndarray, centre: tuple[int, int], rotation_rad: float, size: int
) -> np.ndarray:
    """House (row, col) -> crop (row, col), inverse of the crop transform (float ``(N, 2)``)."""
    cells = np.asarray(cells, float).reshape(-1, 2)
    d_row, d_col = cells[:, 0] - centre[0], cells[:, 1] - centre[1]
    cos_t, sin_t = math.cos(rotation_rad), math.sin(rotation_rad)
    u = cos_t * d_col + sin_t * d_row
    v = -sin_t * d_col + cos_t * d_row
    half = size // 2
    return np.stack([v + half, u + half], axis=1)


def _gather(arr: np.ndarray, flat: np.ndarray, valid: np.ndarray, size: int) -> np.ndarray:
    out = arr.reshape(-1)[flat]
    out[~valid] = 0
    return out.reshape(size, size)


def make_sample(
    maps: HouseMaps,
    path: np.ndarray,
    centre_cell: tuple[int, int],
    rotation_rad: float,
    o2r_score: np.ndarray,
    config: DatasetConfig,
    *,
    start_cell: tuple[int, int] | None = None,
    goal_cell: tuple[int, int] | None = None,
    house_index: int = 0,
    sample_index: int = 0,
    sample_id: int = -1,
    seed: int = 0,
) -> Sample:
    """The sample seen along ``path`` (house cells), cropped at ``centre_cell``, turned by
    ``rotation_rad``."""
    path = np.asarray(path, dtype=np.int32).reshape(-1, 2)
    score = np.asarray(o2r_score, dtype=np.float32)
    if score.shape != (len(GIBSON_OBJECTS), len(GIBSON_ROOMS)):
        raise ValueError(
            f"o2r_score must be ({len(GIBSON_OBJECTS)}, {len(GIBSON_ROOMS)}) (objects x rooms), "
            f"got {score.shape}"
        )
    size = config.crop_size_cells
    centre_cell = (int(centre_cell[0]), int(centre_cell[1]))
    vis_house = visibility_mask(maps.shape, path, config)
    flat, valid = crop_source_cells(maps.shape, centre_cell, rotation_rad, size)
    object_code = _gather(maps.object_code, flat, valid, size)
    room_code = _gather(maps.room_code, flat, valid, size)
    visible = _gather(vis_house, flat, valid, size)
    input_code = object_code * visible

    geometry = frontier_geometry(input_code, object_code, config)
    support_flat = np.flatnonzero(geometry.support.reshape(-1))
    src = flat[support_flat]
    inside = valid[support_flat]
    n_channels = maps.distances_cells.shape[0]
    d_m = maps.distances_cells.reshape(n_channels, -1)[:, src] * np.float32(config.resolution_m)
    d_m[:, ~inside] = np.inf
    object_pf = object_potential(d_m, config.d_max_m) * geometry.pf_mask.reshape(-1)[support_flat]
    room_index = maps.room_index.reshape(-1)[src].astype(np.int16)
    room_index[~inside] = NO_ROOM
    o2r = o2r_potential(room_index, object_pf[FLOOR_CHANNEL], score)
    area = geometry.area_pf.reshape(-1)[support_flat]

    modalities = modalities_from_codes(
        input_code,
        room_code * visible,
        score,
        config.top_k_rooms,
        config.resolution_m,
        config.component_connectivity,
    )
    x_m, y_m = maps.cell_to_world(*centre_cell)
    return Sample(
        house=maps.name,
        house_index=int(house_index),
        sample_index=int(sample_index),
        sample_id=int(sample_id),
        seed=int(seed),
        config_hash=dataset_hash(config, score),
        resolution_m=float(config.resolution_m),
        start_cell=tuple(int(v) for v in (start_cell if start_cell is not None else path[0])),
        goal_cell=tuple(int(v) for v in (goal_cell if goal_cell is not None else path[-1])),
        centre_cell=centre_cell,
        rotation_rad=float(rotation_rad),
        agent_world_xyz_m=(float(x_m), float(y_m), float(maps.floor_z_m)),
        path_cells=path,
        object_code=object_code,
        room_code=room_code,
        visible=visible,
        frontier=geometry.frontier,
        support=geometry.support,
        object_pf_q=np.rint(object_pf * PF_SCALE).astype(np.uint16),
        area_pf_q=np.rint(area * PF_SCALE).astype(np.uint16),
        o2r_q=np.rint(o2r * PF_SCALE).astype(np.int16),
        modalities=modalities,
    )


def generate_sample(
    maps: HouseMaps,
    o2r_score: np.ndarray,
    config: DatasetConfig,
    *,
    seed: int,
    sample_index: int,
    house_index: int = 0,
    sample_id: int = -1,
) -> Sample:
    """A random sample of ``maps``, fully determined by (seed, house name, sample_index)."""
    rng = sample_rng(seed, maps.name, sample_index)
    start, goal = choose_start_goal(maps, rng, config)
    path = fmm_path(maps, start, goal, config)
    centre = path[int(rng.integers(len(path)))]
    rotation = float(rng.uniform(-math.pi, math.pi))
    return make_sample(
        maps,
        path,
        (int(centre[0]), int(centre[1])),
        rotation,
        o2r_score,
        config,
        start_cell=start,
        goal_cell=goal,
        house_index=house_index,
        sample_index=sample_index,
        sample_id=sample_id,
        seed=seed,
    )
