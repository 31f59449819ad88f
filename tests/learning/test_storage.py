"""Records, shards, builds: round trip, resumability, worker-count independence, the CLI."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from lrognav.cli import main
from lrognav.knowledge.o2r import load_authors_gibson
from lrognav.learning.complete import house_maps
from lrognav.learning.config import DatasetConfig
from lrognav.learning.dataset import DatasetBuildError, build_dataset, expand_house_specs
from lrognav.learning.sample import generate_sample
from lrognav.learning.storage import (
    INDEX_NAME,
    SHARDS_DIR,
    DatasetError,
    DatasetReader,
    decode_sample,
    encode_sample,
    read_record,
    write_shard,
)
from lrognav.world.procedural import generate_house

HOUSES = ["procedural:0", "procedural:1"]


def shard_bytes(directory) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted((directory / SHARDS_DIR).glob("*.lrs"))}


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    out = tmp_path_factory.mktemp("ds")
    result = build_dataset(out, HOUSES, 10, seed=3, samples_per_shard=2, progress=False)
    return out, result


def test_record_round_trip(tmp_path):
    cfg = DatasetConfig()
    maps = house_maps(generate_house(2), cfg)
    sample = generate_sample(maps, load_authors_gibson().score, cfg, seed=1, sample_index=0)
    back = decode_sample(encode_sample(sample))
    assert encode_sample(back) == encode_sample(sample)
    for name in ("objects", "rooms", "input_objects", "object_pf", "area_pf", "o2r_pf", "pf_mask"):
        assert np.array_equal(getattr(back, name), getattr(sample, name)), name
    assert back.modalities.equals(sample.modalities)
    assert back.centre_cell == sample.centre_cell and back.rotation_rad == sample.rotation_rad
    entries = write_shard(tmp_path, "s", [sample, sample])
    assert entries[1].offset == entries[0].length
    again = read_record(tmp_path / "s.lrs", entries[1].offset, entries[1].length)
    assert encode_sample(again) == encode_sample(sample)
    # A flipped byte is caught by the record's CRC.
    data = bytearray((tmp_path / "s.lrs").read_bytes())
    data[entries[0].length + 40] ^= 0xFF
    (tmp_path / "s.lrs").write_bytes(bytes(data))
    with pytest.raises(DatasetError, match="CRC"):
        read_record(tmp_path / "s.lrs", entries[1].offset, entries[1].length)


def test_build_writes_an_index_and_a_manifest(built):
    out, result = built
    assert result.n_samples == result.n_generated == 10 and result.shards == 6
    reader = DatasetReader(out)
    assert reader.complete and len(reader) == 10 and reader.sample_ids == list(range(10))
    manifest = reader.manifest
    assert manifest["complete"] and manifest["config_hash"] == result.config_hash
    assert [h["n_samples"] for h in manifest["houses"]] == [5, 5]
    assert manifest["config"]["d_max_m"] == 10.0
    for e in reader.entries:
        s = reader.read(e.sample_id)
        assert (s.sample_id, s.house, s.sample_index) == (e.sample_id, e.house, e.sample_index)
        assert s.config_hash == result.config_hash
    assert reader[7].house == "procedural-1" and reader[7].sample_index == 2
    with pytest.raises(DatasetError, match="no sample 99"):
        reader.read(99)
    # Files are readable by others, as datasets are shared.
    assert os.stat(out / INDEX_NAME).st_mode & 0o044 == 0o044


def test_resume_rebuilds_only_missing_shards(built, tmp_path):
    out, _ = built
    reference = shard_bytes(out)
    copy = tmp_path / "copy"
    build_dataset(copy, HOUSES, 10, seed=3, samples_per_shard=2, progress=False)
    assert shard_bytes(copy) == reference
    # Lose one shard completely, the index of another (as if killed before it was written).
    (copy / SHARDS_DIR / "shard-0000-0001.lrs").unlink()
    (copy / SHARDS_DIR / "shard-0001-0002.json").unlink()
    (copy / INDEX_NAME).unlink()
    stale = copy / SHARDS_DIR / ".shard-0000-0001abc.lrs.tmp"  # what a killed worker leaves
    stale.write_bytes(b"partial")
    assert not DatasetReader(copy).complete and len(DatasetReader(copy)) == 7
    result = build_dataset(copy, HOUSES, 10, seed=3, samples_per_shard=2, progress=False)
    assert (result.n_generated, result.n_resumed) == (3, 7)
    assert shard_bytes(copy) == reference and not stale.exists()
    assert len(DatasetReader(copy)) == 10
    with pytest.raises(DatasetBuildError, match="another plan"):
        build_dataset(copy, HOUSES, 10, seed=4, samples_per_shard=2, progress=False)


def test_two_workers_give_the_same_bytes(built, tmp_path):
    out, _ = built
    result = build_dataset(
        tmp_path, HOUSES, 10, seed=3, samples_per_shard=2, workers=2, progress=False
    )
    assert result.n_generated == 10
    assert shard_bytes(tmp_path) == shard_bytes(out)
    assert (tmp_path / INDEX_NAME).read_text() == (out / INDEX_NAME).read_text()


def test_house_specs():
    assert expand_house_specs(["procedural:3-5", "procedural:9,procedural:1"]) == [
        "procedural:3",
        "procedural:4",
        "procedural:5",
        "procedural:9",
        "procedural:1",
    ]
    with pytest.raises(DatasetBuildError, match="listed twice"):
        expand_house_specs(["procedural:1-2", "procedural:2"])
    with pytest.raises(DatasetBuildError, match="procedural:A-B"):
        expand_house_specs(["kitchen:1"])
    with pytest.raises(DatasetBuildError, match="SemExp maps"):
        expand_house_specs(["gibson-train"])


def test_cli_build_info_show(tmp_path, capsys):
    out = tmp_path / "ds"
    argv = [
        "dataset",
        "build",
        "--houses",
        "procedural:2",
        "--samples",
        "3",
        "--out",
        str(out),
        "--no-progress",
        "--d-max-m",
        "5",
    ]
    assert main(argv) == 0
    assert "done: 3 samples" in capsys.readouterr().out
    assert main(argv) == 0  # a finished build is a no-op
    assert "(0 generated, 3 resumed)" in capsys.readouterr().out
    assert main(["dataset", "info", str(out), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["complete"] and info["samples_present"] == 3 and info["config"]["d_max_m"] == 5.0
    png = tmp_path / "s.png"
    assert main(["dataset", "show", str(out), "1", "--out", str(png), "--category", "bed"]) == 0
    assert png.stat().st_size > 10_000
    assert main(["dataset", "show", str(out), "9", "--out", str(png)]) == 2
    assert "no sample 9" in capsys.readouterr().err
    assert (
        main(["dataset", "build", "--houses", "nowhere:1", "--samples", "3", "--out", str(out)])
        == 2
    )
    assert main(["dataset", "info", str(tmp_path)]) == 2


@pytest.mark.shared_data
def test_gibson_training_floors(data_dir, tmp_path):
    from lrognav.learning.dataset import HousePaths

    specs = expand_house_specs(["gibson-train"], HousePaths(data_dir=data_dir))
    assert len(specs) == 25 and specs[0] == "gibson:Allensville"
    result = build_dataset(
        tmp_path, ["gibson:Allensville"], 4, paths=HousePaths(data_dir=data_dir), progress=False
    )
    assert result.houses[0]["has_rooms"]
    reader = DatasetReader(tmp_path)
    samples = list(reader)
    assert any(s.o2r_q.any() for s in samples) and all(
        s.modalities.agent_room >= 0 for s in samples
    )
