"""On-disk form of a dataset: compressed sample records in shard files, an index, a manifest.

Consumes :class:`~lrognav.learning.sample.Sample` objects; produces (and reads back, bit for bit)
this layout under a dataset folder:

- ``manifest.json``: format, config and config hash, seed, houses (spec, name, content hash,
  samples), shard plan, label scales, O2R provenance; written before the first shard.
- ``shards/shard-HHHH-CCCC.lrs``: records of one house's samples, concatenated. A record is
  ``b"LRS1"``, payload length and CRC-32 (two little-endian uint32), then the payload: a
  zlib-compressed msgpack map ``{"meta": {...}, "arrays": {name: [dtype, shape, bytes]}}``.
  Binary planes are bit-packed (``numpy.packbits``, little bit order); the 17- and 21-channel
  maps are one ``uint32`` per cell (bit k = channel k); potentials are integers
  (``PF_SCALE``) at the support cells only. The same sample always gives the same bytes.
- ``shards/shard-HHHH-CCCC.json``: the shard's index (sample id, index in the house, offset,
  length); written after the shard file is complete and renamed into place, so its presence
  (with a matching size and config hash) is what marks a shard done when a build resumes.
- ``index.csv``: ``sample_id, house_index, house, sample_index, seed, config_hash, shard,
  offset, length`` for every sample, written when a build finishes.
"""

from __future__ import annotations

import csv
import json
import os
import struct
import tempfile
import zlib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import msgpack
import numpy as np

from lrognav.errors import LrognavError
from lrognav.learning.complete import publish_file
from lrognav.learning.modalities import Modalities
from lrognav.learning.sample import Sample

RECORD_FORMAT = "lrognav.sample/1"
MANIFEST_FORMAT = "lrognav.dataset/1"
SHARD_INDEX_FORMAT = "lrognav.shard/1"
MANIFEST_NAME = "manifest.json"
INDEX_NAME = "index.csv"
SHARDS_DIR = "shards"
_MAGIC = b"LRS1"
_HEADER = struct.Struct("<4sII")
# Level 3: half the encoding time of 6 (which was a third of a sample's cost) for ~25 % more bytes.
_ZLIB_LEVEL = 3
_BITPLANES = ("visible", "frontier", "support")
_ARRAYS = ("path_cells", "object_code", "room_code", "object_pf_q", "area_pf_q", "o2r_q")
_MODALITY_ARRAYS = (
    "nearest_present",
    "nearest_distance_m",
    "nearest_direction_rad",
    "nearest_direction_bin",
    "top_rooms",
    "top_room_scores",
)
INDEX_FIELDS = (
    "sample_id",
    "house_index",
    "house",
    "sample_index",
    "seed",
    "config_hash",
    "shard",
    "offset",
    "length",
)


class DatasetError(LrognavError, ValueError):
    """A dataset folder, shard or record that is missing, damaged or of another format."""


# ---- records --------------------------------------------------------------------------------
def _pack_array(arr: np.ndarray) -> list:
    arr = np.ascontiguousarray(arr)
    return [arr.dtype.str, list(arr.shape), arr.tobytes()]


def _unpack_array(item: list) -> np.ndarray:
    dtype, shape, data = item
    return np.frombuffer(data, dtype=np.dtype(dtype)).reshape(shape).copy()


def encode_sample(sample: Sample) -> bytes:
    """A sample as one record payload (zlib'd msgpack, see the module doc)."""
    meta = {
        "house": sample.house,
        "house_index": sample.house_index,
        "sample_index": sample.sample_index,
        "sample_id": sample.sample_id,
        "seed": sample.seed,
        "config_hash": sample.config_hash,
        "resolution_m": sample.resolution_m,
        "start_cell": list(sample.start_cell),
        "goal_cell": list(sample.goal_cell),
        "centre_cell": list(sample.centre_cell),
        "rotation_rad": sample.rotation_rad,
        "agent_world_xyz_m": list(sample.agent_world_xyz_m),
        "agent_room": sample.modalities.agent_room,
    }
    arrays = {name: _pack_array(getattr(sample, name)) for name in _ARRAYS}
    for name in _BITPLANES:
        plane = np.asarray(getattr(sample, name), dtype=bool)
        arrays[name] = ["bits", list(plane.shape), np.packbits(plane, bitorder="little").tobytes()]
    for name in _MODALITY_ARRAYS:
        arrays[f"modalities.{name}"] = _pack_array(getattr(sample.modalities, name))
    payload = msgpack.packb(
        {"format": RECORD_FORMAT, "meta": meta, "arrays": arrays}, use_bin_type=True
    )
    return zlib.compress(payload, _ZLIB_LEVEL)


def decode_sample(payload: bytes) -> Sample:
    """Inverse of :func:`encode_sample`."""
    try:
        data = msgpack.unpackb(zlib.decompress(payload), raw=False)
    except (zlib.error, ValueError, msgpack.UnpackException) as exc:
        raise DatasetError(f"damaged sample record ({exc})") from None
    if not isinstance(data, dict) or data.get("format") != RECORD_FORMAT:
        got = data.get("format") if isinstance(data, dict) else type(data).__name__
        raise DatasetError(f"not a {RECORD_FORMAT} record (format {got!r})")
    meta, raw = data["meta"], data["arrays"]
    arrays: dict[str, np.ndarray] = {}
    for name, item in raw.items():
        if item[0] == "bits":
            shape = tuple(item[1])
            bits = np.unpackbits(
                np.frombuffer(item[2], np.uint8), count=int(np.prod(shape)), bitorder="little"
            )
            arrays[name] = bits.reshape(shape).astype(bool)
        else:
            arrays[name] = _unpack_array(item)
    modalities = Modalities(
        **{name: arrays[f"modalities.{name}"] for name in _MODALITY_ARRAYS},
        agent_room=int(meta["agent_room"]),
    )
    return Sample(
        house=meta["house"],
        house_index=int(meta["house_index"]),
        sample_index=int(meta["sample_index"]),
        sample_id=int(meta["sample_id"]),
        seed=int(meta["seed"]),
        config_hash=meta["config_hash"],
        resolution_m=float(meta["resolution_m"]),
        start_cell=tuple(meta["start_cell"]),
        goal_cell=tuple(meta["goal_cell"]),
        centre_cell=tuple(meta["centre_cell"]),
        rotation_rad=float(meta["rotation_rad"]),
        agent_world_xyz_m=tuple(meta["agent_world_xyz_m"]),
        modalities=modalities,
        **{name: arrays[name] for name in (*_ARRAYS, *_BITPLANES)},
    )


# ---- shards ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class IndexEntry:
    """Where one sample lives."""

    sample_id: int
    house_index: int
    house: str
    sample_index: int
    seed: int
    config_hash: str
    shard: str
    offset: int
    length: int


def shard_name(house_index: int, chunk: int) -> str:
    return f"shard-{house_index:04d}-{chunk:04d}"


def write_shard(
    directory: str | Path, name: str, samples: Iterable[Sample], meta: dict | None = None
) -> list[IndexEntry]:
    """Write ``samples`` as ``directory/name.lrs`` and then its ``name.json`` index.

    Both files are written under temporary names and renamed, the index last.
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    entries: list[IndexEntry] = []
    data_path = directory / f"{name}.lrs"
    fd, tmp = tempfile.mkstemp(dir=directory, prefix=f".{name}", suffix=".lrs.tmp")
    config_hash = None
    try:
        with os.fdopen(fd, "wb") as fp:
            offset = 0
            for sample in samples:
                payload = encode_sample(sample)
                record = _HEADER.pack(_MAGIC, len(payload), zlib.crc32(payload)) + payload
                fp.write(record)
                entries.append(
                    IndexEntry(
                        sample_id=sample.sample_id,
                        house_index=sample.house_index,
                        house=sample.house,
                        sample_index=sample.sample_index,
                        seed=sample.seed,
                        config_hash=sample.config_hash,
                        shard=f"{SHARDS_DIR}/{name}.lrs",
                        offset=offset,
                        length=len(record),
                    )
                )
                config_hash = sample.config_hash
                offset += len(record)
            fp.flush()
            os.fsync(fp.fileno())
        publish_file(tmp, data_path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    index = {
        "format": SHARD_INDEX_FORMAT,
        "config_hash": config_hash,
        "bytes": sum(e.length for e in entries),
        "meta": meta or {},
        "records": [
            [e.sample_id, e.house_index, e.house, e.sample_index, e.seed, e.offset, e.length]
            for e in entries
        ],
    }
    _write_json_atomic(directory / f"{name}.json", index)
    return entries


def read_shard_index(
    directory: str | Path, name: str, config_hash: str | None = None
) -> list[IndexEntry] | None:
    """The entries of a complete shard, or None when it is missing, partial or of other settings."""
    directory = Path(directory)
    index_path = directory / f"{name}.json"
    data_path = directory / f"{name}.lrs"
    if not (index_path.is_file() and data_path.is_file()):
        return None
    try:
        index = json.loads(index_path.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    if index.get("format") != SHARD_INDEX_FORMAT or data_path.stat().st_size != index.get("bytes"):
        return None
    if config_hash is not None and index.get("records") and index.get("config_hash") != config_hash:
        return None
    return [
        IndexEntry(
            sample_id=int(sid),
            house_index=int(hi),
            house=str(house),
            sample_index=int(si),
            seed=int(seed),
            config_hash=str(index["config_hash"]),
            shard=f"{SHARDS_DIR}/{name}.lrs",
            offset=int(off),
            length=int(length),
        )
        for sid, hi, house, si, seed, off, length in index["records"]
    ]


def read_record(path: str | Path, offset: int, length: int) -> Sample:
    """The sample stored at ``offset`` in shard file ``path``."""
    with open(path, "rb") as fp:
        fp.seek(offset)
        record = fp.read(length)
    if len(record) != length or length < _HEADER.size:
        raise DatasetError(
            f"{path}: record at {offset} is truncated ({len(record)} of {length} bytes)"
        )
    magic, n, crc = _HEADER.unpack_from(record)
    payload = record[_HEADER.size :]
    if magic != _MAGIC or n != len(payload):
        raise DatasetError(f"{path}: no sample record at offset {offset}")
    if zlib.crc32(payload) != crc:
        raise DatasetError(f"{path}: record at offset {offset} fails its CRC check")
    return decode_sample(payload)


# ---- index and manifest ---------------------------------------------------------------------
def write_index(path: str | Path, entries: Iterable[IndexEntry]) -> None:
    rows = sorted(entries, key=lambda e: e.sample_id)
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".index", suffix=".csv.tmp")
    try:
        with os.fdopen(fd, "w", newline="") as fp:
            writer = csv.writer(fp)
            writer.writerow(INDEX_FIELDS)
            for e in rows:
                writer.writerow([getattr(e, f) for f in INDEX_FIELDS])
        publish_file(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def read_index(path: str | Path) -> list[IndexEntry]:
    with open(path, newline="") as fp:
        reader = csv.DictReader(fp)
        if tuple(reader.fieldnames or ()) != INDEX_FIELDS:
            raise DatasetError(
                f"{path}: index columns {reader.fieldnames}, expected {list(INDEX_FIELDS)}"
            )
        return [
            IndexEntry(
                sample_id=int(r["sample_id"]),
                house_index=int(r["house_index"]),
                house=r["house"],
                sample_index=int(r["sample_index"]),
                seed=int(r["seed"]),
                config_hash=r["config_hash"],
                shard=r["shard"],
                offset=int(r["offset"]),
                length=int(r["length"]),
            )
            for r in reader
        ]


def _write_json_atomic(path: Path, data: dict) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}", suffix=".json.tmp")
    try:
        with os.fdopen(fd, "w") as fp:
            json.dump(data, fp, indent=1)
        publish_file(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def write_manifest(directory: str | Path, manifest: dict) -> None:
    _write_json_atomic(Path(directory) / MANIFEST_NAME, {"format": MANIFEST_FORMAT, **manifest})


def read_manifest(directory: str | Path) -> dict:
    path = Path(directory) / MANIFEST_NAME
    if not path.is_file():
        raise DatasetError(
            f"{directory}: no {MANIFEST_NAME}; not a dataset folder (build one with "
            "lrognav dataset build)"
        )
    try:
        manifest = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise DatasetError(f"{path}: not JSON ({exc})") from None
    if manifest.get("format") != MANIFEST_FORMAT:
        raise DatasetError(
            f"{path}: format {manifest.get('format')!r}, expected {MANIFEST_FORMAT!r}"
        )
    return manifest


class DatasetReader:
    """Random access to a built dataset's samples by sample id (or position in id order).

    Uses ``index.csv`` when the build finished, else the index files of the shards done so far.
    Files are opened per read, so a reader may be shared by forked data-loader workers.
    """

    def __init__(self, directory: str | Path) -> None:
        self.directory = Path(directory)
        self.manifest = read_manifest(self.directory)
        index_path = self.directory / INDEX_NAME
        if index_path.is_file():
            entries = read_index(index_path)
            self.complete = True
        else:
            entries = []
            for shard in self.manifest.get("shards", []):
                got = read_shard_index(
                    self.directory / SHARDS_DIR, shard["name"], self.manifest["config_hash"]
                )
                entries.extend(got or [])
            self.complete = False
        self.entries = sorted(entries, key=lambda e: e.sample_id)
        self._by_id = {e.sample_id: e for e in self.entries}

    def __len__(self) -> int:
        return len(self.entries)

    @property
    def sample_ids(self) -> list[int]:
        return [e.sample_id for e in self.entries]

    def entry(self, sample_id: int) -> IndexEntry:
        try:
            return self._by_id[int(sample_id)]
        except KeyError:
            lo = self.entries[0].sample_id if self.entries else None
            hi = self.entries[-1].sample_id if self.entries else None
            raise DatasetError(
                f"{self.directory}: no sample {sample_id} (holds {len(self)} samples, "
                f"ids {lo}..{hi})"
            ) from None

    def read(self, sample_id: int) -> Sample:
        e = self.entry(sample_id)
        return read_record(self.directory / e.shard, e.offset, e.length)

    def __getitem__(self, position: int) -> Sample:
        e = self.entries[position]
        return read_record(self.directory / e.shard, e.offset, e.length)

    def __iter__(self) -> Iterator[Sample]:
        for position in range(len(self)):
            yield self[position]
