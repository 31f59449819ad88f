"""Furniture statistics: derivation on a small hand-made data tree, the shipped table, sampling."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from lrognav.categories import GIBSON_OBJECTS, GIBSON_ROOMS
from lrognav.cli import main
from lrognav.world.furniture_stats import (
    DEFAULT_STATS_PATH,
    FORMAT,
    FurnitureStats,
    StatsError,
    derive_furniture_stats,
    normalise_room_category,
    write_furniture_stats,
)


def _room(rid: int, category: str, floor: str = "A", z0: float = 0.0) -> dict:
    return {
        "id": rid,
        "scene_category": category,
        "floor_number": floor,
        "location": [rid * 5.0, 0.0, z0 + 1.25],
        "size": [4.0, 4.0, 2.5],
        "floor_area": 12.0 + rid,
    }


def _obj(oid: int, cls: str, room: int | None, size=(0.5, 2.0, 0.8), z0: float = 0.0) -> dict:
    return {
        "id": oid,
        "class_": cls,
        "parent_room": room,
        "location": [0.0, 0.0, z0 + size[2] / 2],
        "size": list(size),
    }


def write_tiny_data(root: Path) -> Path:
    """A data tree with two buildings of 3D Scene Graph and a 3 x 3 co-occurrence matrix."""
    scenes = {
        "tiny_verified/Alpha.scn": {
            "rooms": [_room(1, "bedroom"), _room(2, "kitchen"), _room(3, "bathroom")],
            "objects": [
                _obj(1, "bed", 1, (2.1, 1.6, 1.0)),
                _obj(2, "chair", 1),
                _obj(3, "chair", 1),
                _obj(4, "oven", 2, (0.6, 0.6, 0.9)),
                _obj(5, "cup", 2, (0.1, 0.1, 0.1), z0=0.9),
                _obj(6, "toilet", 3, (0.7, 0.45, 0.8)),
                _obj(7, "dining table", 2, (1.2, 0.8, 0.75)),
                _obj(8, "teddy bear", 1),  # not a Gibson object
                _obj(9, "vase", None),  # no parent room: not counted, no elevation
            ],
        },
        "medium_automated/Beta.scn": {
            "rooms": [
                _room(1, "bedroom"),
                _room(2, "liviing_room"),  # misspelt, as in medium_automated
                _room(3, "elevator"),  # no Gibson category
                _room(4, "kitchen", floor="B", z0=3.0),
            ],
            "objects": [
                _obj(1, "couch", 2, (2.0, 0.9, 0.85)),
                _obj(2, "bed", 1, (2.0, 1.4, 0.9)),
                _obj(3, "chair", 3),
                _obj(4, "cup", 4, (0.1, 0.1, 0.12), z0=3.9),
            ],
        },
    }
    for rel, scene in scenes.items():
        path = root / "gibson_3dsg" / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(scene))
    # Every category needs a sized instance; give the rest one each in Alpha's bedroom.
    extra = root / "gibson_3dsg/tiny_verified/Gamma.scn"
    others = [
        c
        for c in (
            "couch",
            "potted plant",
            "tv",
            "sink",
            "refrigerator",
            "book",
            "clock",
            "bottle",
            "vase",
        )
    ]
    extra.write_text(
        json.dumps(
            {
                "rooms": [_room(1, "living_room")],
                "objects": [_obj(i, c, 1, (0.3, 0.2, 0.3)) for i, c in enumerate(others)],
            }
        )
    )
    mp = root / "mp3d_cooccurrence"
    (mp / "mpcat40_gt").mkdir(parents=True)
    (mp / "labels_decoded_mpcat40.json").write_text(
        json.dumps(
            {
                "rooms": ["bedroom", "kitchen", "yard"],
                "objects_mpcat40": ["bed", "chair", "window"],
                "buildings": ["house"],
            }
        )
    )
    np.save(mp / "mpcat40_gt/room_object.npy", np.array([[5.0, 1.0, 9], [0, 4, 9], [1, 1, 9]]))
    return root


@pytest.fixture
def tiny_data(tmp_path: Path) -> Path:
    return write_tiny_data(tmp_path / "data")


def test_derive_counts_sizes_and_provenance(tiny_data: Path, tmp_path: Path) -> None:
    stats = derive_furniture_stats(tiny_data)
    assert stats["format"] == FORMAT
    assert stats["objects"] == list(GIBSON_OBJECTS) and stats["rooms"] == list(GIBSON_ROOMS)
    prov = stats["provenance"]
    assert [s["path"] for s in prov["sources"]][:2] == [
        "gibson_3dsg/tiny_verified/*.scn",
        "gibson_3dsg/medium_automated/*.scn",
    ]
    assert prov["sources"][0]["files"] == 2 and len(prov["sources"][0]["sha256"]) == 64
    assert prov["counts"]["buildings"] == 3
    assert prov["counts"]["rooms_without_category"] == {"elevator": 1}
    assert prov["counts"]["objects_without_parent_room"] == 1
    assert prov["counts"]["objects_in_rooms_without_category"] == 1  # the chair in the elevator
    assert "lrog_o2r" in " ".join(prov["notes"])

    bedroom = stats["room_objects"]["bedroom"]
    assert bedroom["n_rooms"] == 2
    # Alpha's bedroom holds 2 chairs, Beta's none: P(0) = P(2) = 0.5.
    assert bedroom["objects"]["chair"]["pmf"] == [0.5, 0.0, 0.5]
    assert bedroom["objects"]["chair"]["mean"] == 1.0
    assert bedroom["objects"]["bed"]["presence"] == 1.0
    assert stats["room_objects"]["living_room"]["n_rooms"] == 2  # the misspelt one counts
    assert stats["room_objects"]["kitchen"]["objects"]["cup"]["presence"] == 1.0
    assert stats["room_objects"]["garage"]["n_rooms"] == 0

    bed = stats["object_sizes"]["bed"]
    assert bed["n"] == 2
    assert bed["long_m"][0] == pytest.approx(2.0, abs=0.01)
    assert max(bed["short_m"]) <= 1.6
    cup = stats["object_sizes"]["cup"]
    # Elevation above the parent room's floor, on both floors of Beta.
    assert cup["z_min_m"][0] == pytest.approx(0.9, abs=1e-3)
    assert cup["z_min_m"][-1] == pytest.approx(0.9, abs=1e-3)
    assert len(stats["object_sizes"]["vase"]["long_m"]) == len(stats["quantile_levels"])

    mp = stats["mp3d_cooccurrence"]
    assert mp["counts"]["bedroom"]["bed"] == 5.0 and mp["counts"]["kitchen"]["chair"] == 4.0
    assert "yard" not in mp["counts"]
    assert mp["p_room_given_object_agreement"]["bed"]["top_room_mp3d"] == "bedroom"

    out = tmp_path / "stats.json"
    write_furniture_stats(stats, out)
    assert json.loads(out.read_text()) == json.loads(json.dumps(stats))
    assert FurnitureStats.load(out).n_rooms("bedroom") == 2


def test_derive_reports_missing_data(tmp_path: Path) -> None:
    with pytest.raises(StatsError, match="does not exist"):
        derive_furniture_stats(tmp_path / "nowhere")
    with pytest.raises(StatsError, match="no .scn files"):
        derive_furniture_stats(tmp_path)
    root = write_tiny_data(tmp_path / "d")
    (root / "mp3d_cooccurrence/mpcat40_gt/room_object.npy").unlink()
    with pytest.raises(StatsError, match="room_object.npy"):
        derive_furniture_stats(root)


def test_room_aliases() -> None:
    assert normalise_room_category("storage") == "storage_room"
    assert normalise_room_category("bedroom") == "bedroom"
    assert normalise_room_category("elevator") is None


def test_shipped_table_is_complete_and_sampleable() -> None:
    stats = FurnitureStats.load()
    assert DEFAULT_STATS_PATH.is_file()
    prov = stats.provenance
    assert prov["counts"]["buildings"] == 135 and prov["date"]
    assert {s["path"] for s in prov["sources"]} >= {
        "gibson_3dsg/tiny_verified/*.scn",
        "gibson_3dsg/medium_automated/*.scn",
        "mp3d_cooccurrence/mpcat40_gt/room_object.npy",
    }
    for room in GIBSON_ROOMS:
        for obj in GIBSON_OBJECTS:
            assert stats.count_pmf(room, obj).sum() == pytest.approx(1.0, abs=1e-3) or (
                stats.n_rooms(room) == 0
            )
    # Common sense that the data must show.
    assert stats.presence("bedroom", "bed") > 0.9
    assert stats.presence("bathroom", "toilet") > 0.8
    assert stats.presence("living_room", "couch") > 0.8
    assert stats.mean_count("dining_room", "chair") > 2.0
    rng = np.random.default_rng(0)
    lows, highs = [], []
    for _ in range(200):
        s = stats.sample_size(rng, "bed")
        assert s.short_m > 0 and s.height_m > 0 and s.z_min_m >= 0
        lows.append(s.long_m)
        highs.append(s.height_m)
    assert stats.size_quantile("bed", "long_m", 0.05) <= min(lows)
    assert max(lows) <= stats.size_quantile("bed", "long_m", 0.95)
    cup_z = [stats.sample_size(rng, "cup").z_min_m for _ in range(100)]
    assert np.median(cup_z) > 0.5  # cups stand on tables and counters
    assert 5.0 < stats.sample_room_area_m2(rng, "bedroom") < 40.0


def test_sampled_counts_follow_the_pmf() -> None:
    stats = FurnitureStats.load()
    rng = np.random.default_rng(1)
    draws = [stats.sample_count(rng, "dining_room", "chair") for _ in range(3000)]
    assert np.mean(draws) == pytest.approx(stats.mean_count("dining_room", "chair"), rel=0.1)


def test_bad_table_is_refused(tmp_path: Path) -> None:
    with pytest.raises(StatsError, match="format"):
        FurnitureStats({"format": "something else"})
    with pytest.raises(StatsError, match="derive-stats"):
        FurnitureStats.load(tmp_path / "missing.json")


def test_cli_derive_stats(
    tiny_data: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "stats.json"
    assert main(["house", "derive-stats", "--data-dir", str(tiny_data), "--out", str(out)]) == 0
    assert "3 buildings" in capsys.readouterr().out
    assert json.loads(out.read_text())["provenance"]["counts"]["buildings"] == 3


@pytest.mark.shared_data
def test_shipped_table_matches_the_data(data_dir: Path) -> None:
    derived = derive_furniture_stats(data_dir)
    shipped = FurnitureStats.load().table
    derived["provenance"]["date"] = shipped["provenance"]["date"]
    # Rounded to 4 decimals when shipped; the rank correlations move in the 4th decimal between
    # scipy releases (scipy 1.17.1 here vs the release that derived the table), nothing else may.
    assert _close(json.loads(json.dumps(derived)), shipped, tol=5e-4)


def _close(a, b, tol: float) -> bool:
    if isinstance(a, dict):
        return (
            isinstance(b, dict) and a.keys() == b.keys() and all(_close(a[k], b[k], tol) for k in a)
        )
    if isinstance(a, list):
        return (
            isinstance(b, list)
            and len(a) == len(b)
            and all(_close(x, y, tol) for x, y in zip(a, b, strict=True))
        )
    if isinstance(a, float) and isinstance(b, (int, float)) and not isinstance(b, bool):
        return abs(a - b) <= tol
    return a == b
