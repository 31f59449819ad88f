"""A training cache: built datasets reduced once to the network's resolution, read at memory speed.

Consumes dataset folders of :mod:`lrognav.learning.dataset` (480 x 480 samples, bit-packed) and an
:class:`~lrognav.inference.inputs.InputSpec`; produces a cache folder of flat arrays and
:class:`TrainingCache`, which serves ``(ModelInputs, ModelLabels)`` per example. Decoding a
sample and reducing it costs about 15 ms; a training step reads 16 of them, so the trainer would
spend more time here than in the network without the cache. Everything that does not depend on
the target or the room belief is stored; those two are drawn per example (:meth:`example`), so
every epoch sees other targets and other room-classifier mistakes.

Folder layout (``N`` examples, side ``S``, ``M`` label cells in all):

- ``meta.json``: spec, sources (folder, config hash, dataset hash, houses, sample count), O2R
  scores, which prompt's O2R labels (``o2r_labels``, absent: ``score``), counts;
- ``maps.npy`` ``(N, 17*S*S/8) uint8``: the partial map, ``np.packbits`` of ``(17, S, S)``;
- ``loss_mask.npy`` ``(N, S*S/8) uint8``; ``agent_room.npy`` ``(N,) int16``;
- ``view_room.npy`` ``(N, S*S) uint8``: per block, 1 + the true room of the waypoint that first
  saw it (:func:`~lrognav.learning.examples.view_rooms`), 0 for none; an example turns each room
  into a belief through the confusion model, which is its ``room_map`` input;
- ``distance.npy`` ``(N, 15) float32``, ``direction.npy`` ``(N, 15, 2) float32``;
- ``label_offsets.npy`` ``(N+1,) int64``, ``label_cells.npy`` ``(M,) int32`` (flat cell) and
  ``label_values.npy`` ``(M, 32) float16`` (15 object, 1 area, 15 O2R, 1 = the block has an O2R
  label) at the support blocks.

O2R labels (``o2r_outside``, in ``meta.json``): ``nearest`` (default) gives a frontier cell
outside every room box its nearest room within ``o2r_fill_m`` and leaves the rest unlabelled
(:func:`~lrognav.learning.o2r_labels.room_labelled_o2r`); ``zero`` keeps the release's 0 there.
"""

from __future__ import annotations

import dataclasses
import json
import multiprocessing as mp
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lrognav.categories import GOAL_CATEGORIES
from lrognav.errors import LrognavError
from lrognav.inference.inputs import (
    N_MAP_CHANNELS,
    N_OBJECTS,
    N_ROOMS,
    InputSpec,
    ModelInputs,
    assemble_inputs,
    belief_vector,
    geometry_arrays,
    room_map_planes,
)
from lrognav.inference.rooms import RoomConfusion, default_confusion
from lrognav.learning.config import DatasetConfig
from lrognav.learning.examples import ModelLabels, labels_from_sample
from lrognav.learning.storage import DatasetReader, read_manifest

CACHE_VERSION = 2
N_LABEL_CHANNELS = 2 * N_OBJECTS + 2  # + the block's O2R-label flag
O2R_OUTSIDE = ("nearest", "zero")
DEFAULT_O2R_FILL_M = 2.0
_CHUNK = 64


class CacheError(LrognavError, ValueError):
    """A cache folder that is missing, incomplete or of another version."""


@dataclass(frozen=True)
class _Chunk:
    directory: str
    start: int
    stop: int
    spec: dict
    o2r_table: list | None = None  # relabel O2R with this (15, 19) table (o2r_labels)
    o2r_outside: str = "nearest"
    fill_cells: float = 0.0
    visibility_half_cells: int = 30


_READERS: dict[str, DatasetReader] = {}


def _reduce_chunk(task: _Chunk) -> dict:
    reader = _READERS.get(task.directory)
    if reader is None:
        reader = _READERS[task.directory] = DatasetReader(task.directory)
    spec = InputSpec.from_dict(task.spec)
    s = spec.input_size_cells
    from lrognav.inference.inputs import block_or, unpack_channels
    from lrognav.learning.examples import view_rooms
    from lrognav.learning.o2r_labels import relabel_o2r, room_labelled_o2r

    maps, masks, rooms, views, dists, dirs, counts, cells, values = ([] for _ in range(9))
    table = None if task.o2r_table is None else np.asarray(task.o2r_table, np.float32)
    for position in range(task.start, task.stop):
        sample = reader[position]
        o2r = None
        if task.o2r_outside == "nearest":
            o2r = room_labelled_o2r(sample, table, task.fill_cells)
        elif table is not None:
            sample = dataclasses.replace(sample, o2r_q=relabel_o2r(sample, table))
        planes = unpack_channels(block_or(sample.object_code * sample.visible, s), N_MAP_CHANNELS)
        labels = labels_from_sample(sample, spec, o2r)
        mod = sample.modalities
        distance, direction = geometry_arrays(
            mod.nearest_present, mod.nearest_distance_m, mod.nearest_direction_rad
        )
        flat = np.flatnonzero(labels.support.reshape(-1))
        stacked = np.concatenate(
            [labels.object, labels.area, labels.o2r, labels.o2r_support[None]]
        ).reshape(N_LABEL_CHANNELS, -1)
        maps.append(np.packbits(planes.reshape(-1)))
        masks.append(np.packbits(labels.loss_mask.reshape(-1)))
        rooms.append(mod.agent_room)
        views.append((view_rooms(sample, spec, task.visibility_half_cells) + 1).reshape(-1))
        dists.append(distance)
        dirs.append(direction)
        counts.append(len(flat))
        cells.append(flat.astype(np.int32))
        values.append(stacked[:, flat].T.astype(np.float16))
    return {
        "maps": np.stack(maps),
        "masks": np.stack(masks),
        "rooms": np.asarray(rooms, np.int16),
        "views": np.stack(views).astype(np.uint8),
        "distance": np.stack(dists),
        "direction": np.stack(dirs),
        "counts": np.asarray(counts, np.int64),
        "cells": np.concatenate(cells),
        "values": np.concatenate(values),
    }


def build_cache(
    dataset_dirs: list[Path] | list[str],
    out: Path | str,
    spec: InputSpec,
    workers: int = 2,
    o2r_score: np.ndarray | None = None,
    progress: bool = True,
    o2r_labels: str = "score",
    o2r_matrix=None,
    o2r_outside: str = "nearest",
    o2r_fill_m: float = DEFAULT_O2R_FILL_M,
) -> Path:
    """Reduce every sample of ``dataset_dirs`` into a cache at ``out`` (replaced if present).

    ``o2r_score``: the matrix the LLM-room tokens read; by default the one the datasets were
    labelled with (they must agree). ``o2r_labels`` other than ``score`` (the prompt
    ablations, :mod:`lrognav.learning.o2r_labels`): the O2R labels and the tokens' matrix are
    remade from that prompt of ``o2r_matrix`` (default: the authors' Gibson matrix), whose
    score must be the one the datasets were labelled with. ``o2r_outside`` / ``o2r_fill_m``:
    the labels of frontier cells outside every room (module doc)."""
    out = Path(out)
    if o2r_outside not in O2R_OUTSIDE:
        raise CacheError(f"o2r_outside must be one of {O2R_OUTSIDE}, got {o2r_outside!r}")
    if not o2r_fill_m >= 0:
        raise CacheError(f"o2r_fill_m must be >= 0, got {o2r_fill_m}")
    table = None
    if o2r_labels != "score":
        from lrognav.learning.o2r_labels import label_table

        if o2r_score is not None:
            raise CacheError("o2r_labels other than 'score' choose the tokens' matrix too")
        if o2r_matrix is None:
            from lrognav.knowledge.o2r import load_authors_gibson

            o2r_matrix = load_authors_gibson()
        try:
            table = label_table(o2r_matrix, o2r_labels)
        except ValueError as exc:
            raise CacheError(str(exc)) from None
        o2r_score = np.asarray(o2r_matrix.score, np.float32)
    if o2r_score is not None:
        o2r_score = np.asarray(o2r_score, np.float32)
    sources, tasks = [], []
    for directory in dataset_dirs:
        directory = Path(directory)
        try:
            manifest = read_manifest(directory)
            reader = DatasetReader(directory)
        except Exception as exc:
            raise CacheError(f"cannot read dataset {directory}: {exc}") from None
        n = len(reader)
        labels_o2r = np.asarray(manifest["o2r"]["score"], np.float32)
        if o2r_score is None:
            o2r_score = labels_o2r
        elif not np.allclose(labels_o2r, o2r_score, atol=1e-6):
            raise CacheError(
                f"dataset {directory} was labelled with another O2R matrix than the others"
            )
        if n == 0:
            raise CacheError(f"dataset {directory} holds no samples")
        first = reader[0]
        if first.crop_size_cells != spec.crop_size_cells or first.resolution_m != spec.resolution_m:
            raise CacheError(
                f"dataset {directory}: {first.crop_size_cells} cells at {first.resolution_m} m, "
                f"the spec wants {spec.crop_size_cells} at {spec.resolution_m}"
            )
        sources.append(
            {
                "directory": str(directory.resolve()),
                "samples": n,
                "config_hash": manifest.get("config_hash"),
                "dataset_hash": first.config_hash,
                "houses": [h["spec"] for h in manifest.get("houses", [])],
            }
        )
        # nearest-room labels are remade at every support cell, from the dataset's own matrix
        # when no prompt ablation names another
        chosen = table if table is not None or o2r_outside == "zero" else labels_o2r
        listed = None if chosen is None else chosen.tolist()
        config = DatasetConfig.from_dict(manifest["config"])
        tasks.extend(
            _Chunk(
                str(directory),
                a,
                min(a + _CHUNK, n),
                spec.to_dict(),
                listed,
                o2r_outside,
                o2r_fill_m / config.resolution_m,
                config.visibility_half_cells,
            )
            for a in range(0, n, _CHUNK)
        )
    total = sum(s["samples"] for s in sources)
    s = spec.input_size_cells
    out.mkdir(parents=True, exist_ok=True)
    for stale in out.glob("*.npy"):
        stale.unlink()
    (out / "meta.json").unlink(missing_ok=True)

    def open_array(name: str, shape: tuple, dtype) -> np.ndarray:
        return np.lib.format.open_memmap(out / f"{name}.npy", mode="w+", dtype=dtype, shape=shape)

    maps = open_array(
        "maps", (total, N_MAP_CHANNELS * s * s // 8 + (N_MAP_CHANNELS * s * s % 8 > 0)), np.uint8
    )
    masks = open_array("loss_mask", (total, s * s // 8 + (s * s % 8 > 0)), np.uint8)
    rooms = open_array("agent_room", (total,), np.int16)
    views = open_array("view_room", (total, s * s), np.uint8)
    distance = open_array("distance", (total, N_OBJECTS), np.float32)
    direction = open_array("direction", (total, N_OBJECTS, 2), np.float32)
    counts = np.zeros(total, np.int64)
    cells_path, values_path = out / "label_cells.raw", out / "label_values.raw"
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=total, unit="sample", desc="cache")
    position = 0
    context = mp.get_context("fork" if os.name == "posix" else "spawn")
    with open(cells_path, "wb") as cells_file, open(values_path, "wb") as values_file:
        if workers > 1:
            pool = context.Pool(workers)
            results = pool.imap(_reduce_chunk, tasks)
        else:
            pool = None
            results = map(_reduce_chunk, tasks)
        try:
            for result in results:
                k = len(result["counts"])
                sl = slice(position, position + k)
                maps[sl], masks[sl], rooms[sl] = result["maps"], result["masks"], result["rooms"]
                views[sl] = result["views"]
                distance[sl], direction[sl] = result["distance"], result["direction"]
                counts[sl] = result["counts"]
                cells_file.write(result["cells"].tobytes())
                values_file.write(result["values"].tobytes())
                position += k
                if bar is not None:
                    bar.update(k)
        finally:
            if pool is not None:
                pool.close()
                pool.join()
            if bar is not None:
                bar.close()
    for arr in (maps, masks, rooms, views, distance, direction):
        arr.flush()
    offsets = np.concatenate([[0], np.cumsum(counts)])
    np.save(out / "label_offsets.npy", offsets)
    m = int(offsets[-1])
    np.save(out / "label_cells.npy", np.fromfile(cells_path, np.int32, count=m))
    np.save(
        out / "label_values.npy",
        np.fromfile(values_path, np.float16, count=m * N_LABEL_CHANNELS).reshape(m, -1),
    )
    cells_path.unlink()
    values_path.unlink()
    meta = {
        "version": CACHE_VERSION,
        "spec": spec.to_dict(),
        "examples": total,
        "label_cells": m,
        "sources": sources,
        "o2r_score": (o2r_score if table is None else table).tolist(),
        "o2r_outside": o2r_outside,
        "o2r_fill_m": float(o2r_fill_m),
    }
    if table is not None:
        meta["o2r_labels"] = o2r_labels
    # meta.json last: its presence says the folder is complete.
    (out / "meta.json").write_text(json.dumps(meta, indent=1))
    return out


class TrainingCache:
    """Examples of a cache folder (see the module doc); arrays are memory-mapped, read-only."""

    def __init__(
        self,
        path: Path | str,
        confusion: RoomConfusion | None = None,
        targets: tuple[int, ...] = tuple(range(len(GOAL_CATEGORIES))),
    ) -> None:
        path = Path(path)
        meta_path = path / "meta.json"
        if not meta_path.is_file():
            raise CacheError(
                f"{path} is not a complete training cache (no meta.json); build it with "
                "`lrognav dataset cache`"
            )
        meta = json.loads(meta_path.read_text())
        if meta.get("version") != CACHE_VERSION:
            raise CacheError(
                f"{path}: cache version {meta.get('version')}, this lrognav reads {CACHE_VERSION}"
            )
        self.path = path
        self.meta = meta
        self.spec = InputSpec.from_dict(meta["spec"])
        self.o2r_score = np.asarray(meta["o2r_score"], np.float32)
        self.o2r_labels = str(meta.get("o2r_labels", "score"))
        self.confusion = confusion or RoomConfusion(default_confusion())
        self.targets = tuple(int(t) for t in targets)
        if not self.targets:
            raise ValueError("targets must not be empty")

        def load(name: str) -> np.ndarray:
            return np.load(path / f"{name}.npy", mmap_mode="r")

        self._maps = load("maps")
        self._masks = load("loss_mask")
        self._rooms = load("agent_room")
        self._views = load("view_room")
        self._distance = load("distance")
        self._direction = load("direction")
        self._offsets = load("label_offsets")
        self._cells = load("label_cells")
        self._values = load("label_values")
        if len(self._maps) != meta["examples"] or len(self._offsets) != meta["examples"] + 1:
            raise CacheError(f"{path}: array lengths disagree with meta.json")

    def __len__(self) -> int:
        return int(self.meta["examples"])

    def agent_room(self, i: int) -> int:
        return int(self._rooms[i])

    def view_rooms(self, i: int) -> np.ndarray:
        """``(S, S) int16``: example ``i``'s first-view room per block (``NO_ROOM``: none)."""
        s = self.spec.input_size_cells
        return np.asarray(self._views[i], np.int16).reshape(s, s) - 1

    def inputs_labels(
        self,
        i: int,
        target_index: int,
        belief: list[tuple[int, float]],
        room_beliefs: np.ndarray | None = None,
    ) -> tuple[ModelInputs, ModelLabels]:
        """Example ``i`` for a given target and room belief; ``room_beliefs`` ``(20, 19)``: row
        0 zeros, row ``r + 1`` the belief reported for true room ``r`` (the ``room_map`` input;
        None: zeros)."""
        s = self.spec.input_size_cells
        n_cells = s * s
        planes = np.unpackbits(self._maps[i], count=N_MAP_CHANNELS * n_cells)
        inputs = assemble_inputs(
            planes.reshape(N_MAP_CHANNELS, s, s).astype(np.float32),
            target_index,
            belief,
            self.o2r_score,
            self.spec,
            np.array(self._distance[i]),
            np.array(self._direction[i]),
            None
            if room_beliefs is None
            else room_map_planes(np.asarray(self._views[i]).reshape(s, s), room_beliefs),
        )
        a, b = int(self._offsets[i]), int(self._offsets[i + 1])
        cells = np.asarray(self._cells[a:b])
        dense = np.zeros((N_LABEL_CHANNELS, n_cells), np.float32)
        dense[:, cells] = np.asarray(self._values[a:b], np.float32).T
        dense = dense.reshape(N_LABEL_CHANNELS, s, s)
        support = np.zeros(n_cells, bool)
        support[cells] = True
        labels = ModelLabels(
            object=dense[:N_OBJECTS],
            area=dense[N_OBJECTS : N_OBJECTS + 1],
            o2r=dense[N_OBJECTS + 1 : 2 * N_OBJECTS + 1],
            support=support.reshape(s, s),
            loss_mask=np.unpackbits(self._masks[i], count=n_cells).reshape(s, s).astype(bool),
            o2r_support=dense[2 * N_OBJECTS + 1] > 0.5,
        )
        return inputs, labels

    def room_beliefs(self, i: int, rng: np.random.Generator) -> np.ndarray:
        """``(20, 19)``: one belief drawn through the confusion model for each true room example
        ``i``'s views saw (row ``r + 1``; the other rows zero)."""
        table = np.zeros((N_ROOMS + 1, N_ROOMS), np.float32)
        for code in np.unique(np.asarray(self._views[i])):
            if code > 0:
                table[code] = belief_vector(self.confusion.belief(int(code) - 1, rng))
        return table

    def example(self, i: int, rng: np.random.Generator) -> tuple[ModelInputs, ModelLabels]:
        """Example ``i`` with a target drawn from ``targets`` and a belief drawn through the
        confusion model from the true room at the agent."""
        target = self.targets[int(rng.integers(len(self.targets)))]
        belief = self.confusion.belief(self.agent_room(i), rng)
        return self.inputs_labels(i, target, belief, self.room_beliefs(i, rng))
