"""Empirical object-room statistics, rank correlations, and the stats/compare/show CLI.

Small hand-made data directories (written to tmp_path in the real file formats) pin the counting
rules; tests marked shared_data run the same code on the research data.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest

from lrognav.categories import (
    GIBSON_OBJECTS,
    GIBSON_ROOMS,
    MP3D_OBJECT_TO_GIBSON,
    MP3D_OBJECTS,
    MP3D_ROOMS,
)
from lrognav.cli import CliError
from lrognav.cli import o2r as o2r_cli
from lrognav.knowledge.o2r import O2RMatrix, load_authors_gibson
from lrognav.knowledge.stats import (
    CooccurrenceStats,
    DataNotFoundError,
    canonical_3dsg_room,
    compare,
    compare_all,
    format_markdown,
    format_table,
    load_all,
    load_gibson_3dsg,
    load_mp3d,
)


def run_cli(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="lrognav")
    o2r_cli.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(argv)
    return args.func(args)


def scene(rooms: list[tuple[int, str]], objects: list[tuple[str, int]]) -> str:
    return json.dumps(
        {
            "rooms": [
                {"id": i, "scene_category": c, "floor_number": "A", "location": [0, 0, 0], "size": [1, 1, 1]}
                for i, c in rooms
            ],
            "objects": [
                {"id": k, "class_": c, "parent_room": r, "location": [0, 0, 0], "size": [1, 1, 1]}
                for k, (c, r) in enumerate(objects)
            ],
        }
    )  # fmt: skip


@pytest.fixture
def tiny_data(tmp_path: Path) -> Path:
    """A research-data directory with two 3DSG buildings and a 7-room Matterport3D table."""
    root = tmp_path / "data"
    for folder in ("tiny_verified", "tiny_automated", "medium_automated"):
        (root / "gibson_3dsg" / folder).mkdir(parents=True)
    (root / "gibson_3dsg" / "tiny_verified" / "Alpha.scn").write_text(
        scene(
            [(1, "bathroom"), (2, "bedroom"), (3, "Living-Room"), (4, "elevator")],
            [
                ("toilet", 1), ("sink", 1), ("sink", 1), ("bed", 2), ("chair", 3), ("chair", 3),
                ("couch", 3), ("bowl", 3), ("chair", 99), ("clock", 4), ("dining table", 3),
            ],
        )
    )  # fmt: skip
    # The automated version of a verified building must be ignored.
    (root / "gibson_3dsg" / "tiny_automated" / "Alpha.scn").write_text(
        scene([(1, "bathroom")], [("toilet", 1)] * 10)
    )
    (root / "gibson_3dsg" / "medium_automated" / "Beta.scn").write_text(
        scene([(1, "bathrrom"), (2, "storage")], [("toilet", 1), ("bottle", 2)])
    )
    mp3d = root / "mp3d_cooccurrence"
    (mp3d / "mpcat40_gt").mkdir(parents=True)
    rooms = [
        "None",
        "bathroom",
        "bedroom",
        "family room",
        "living room",
        "television room",
        "balcony",
    ]
    objects = ["bed", "chair", "door", "sofa", "table"]
    (mp3d / "labels_decoded_mpcat40.json").write_text(
        json.dumps({"rooms": rooms, "objects_mpcat40": objects, "buildings": ["house", "office"]})
    )
    room_object = np.array(
        [
            [0, 1, 5, 0, 0],  # None
            [0, 0, 9, 0, 0],  # bathroom
            [6, 2, 4, 0, 1],  # bedroom
            [0, 3, 2, 2, 1],  # family room
            [1, 4, 3, 5, 2],  # living room
            [0, 2, 1, 3, 0],  # television room
            [0, 8, 1, 0, 2],  # balcony
        ],
        dtype=float,
    )
    np.save(mp3d / "mpcat40_gt" / "room_object.npy", room_object)
    np.save(
        mp3d / "mpcat40_gt" / "building_room.npy",
        np.array([[1, 3, 4, 1, 2, 1, 2], [0, 1, 0, 1, 0, 0, 0]], dtype=float),
    )
    return root


def cell(stats: CooccurrenceStats, obj: str, room: str, what: str = "instance_counts") -> float:
    return float(getattr(stats, what)[stats.objects.index(obj), stats.rooms.index(room)])


def test_3dsg_room_names_are_mended_or_left_out() -> None:
    assert canonical_3dsg_room("living_room") == "living_room"
    assert canonical_3dsg_room("Living-Room") == "living_room"
    assert canonical_3dsg_room("storage") == "storage_room"
    assert canonical_3dsg_room("pantry") == "pantry_room"
    assert canonical_3dsg_room("staricase") == "staircase"
    assert canonical_3dsg_room("televisiion_room") == "television_room"
    for other in ("elevator", "sauna", "basement", "shower", "reception", "toolshed"):
        assert canonical_3dsg_room(other) is None


def test_3dsg_counts(tiny_data: Path) -> None:
    stats = load_gibson_3dsg(tiny_data)
    assert stats.objects == GIBSON_OBJECTS and stats.rooms == GIBSON_ROOMS
    assert stats.vocabulary == "gibson"
    p = stats.provenance
    assert p["buildings"] == 2
    assert p["buildings_per_folder"] == {"tiny_verified": 1, "medium_automated": 1}
    assert p["room_categories_left_out"] == {"elevator": 1}
    assert p["room_categories_mended"] == {
        "Living-Room -> living_room": 1,
        "bathrrom -> bathroom": 1,
        "storage -> storage_room": 1,
    }
    assert p["objects_without_parent_room"] == 1
    assert p["objects_in_left_out_rooms"] == 1
    assert p["objects_of_other_classes"] == 1
    rooms = dict(zip(stats.rooms, stats.room_counts, strict=True))
    assert rooms["bathroom"] == 2 and rooms["bedroom"] == 1 and rooms["storage_room"] == 1
    assert stats.room_counts.sum() == 5
    assert cell(stats, "toilet", "bathroom") == 2
    assert cell(stats, "sink", "bathroom") == 2
    assert cell(stats, "sink", "bathroom", "presence_counts") == 1
    assert cell(stats, "chair", "living_room") == 2
    assert cell(stats, "dining-table", "living_room") == 1
    assert cell(stats, "bottle", "storage_room") == 1
    assert stats.instance_counts.sum() == 10
    rate = stats.statistic("instances_per_room")
    presence = stats.statistic("presence")
    share = stats.statistic("p_room_given_object")
    assert rate[GIBSON_OBJECTS.index("sink"), 0] == 1.0  # 2 sinks over 2 bathrooms
    assert presence[GIBSON_OBJECTS.index("sink"), 0] == 0.5  # in one of the 2 bathrooms
    assert np.isnan(rate[0, GIBSON_ROOMS.index("garage")])
    assert share[GIBSON_OBJECTS.index("toilet"), 0] == 1.0
    encoded = json.loads(json.dumps(stats.to_json_dict()))
    assert encoded["statistics"]["presence"][GIBSON_OBJECTS.index("sink")][0] == 0.5


def test_mp3d_counts_in_both_vocabularies(tiny_data: Path) -> None:
    mp3d = load_mp3d(tiny_data, "mp3d")
    assert mp3d.objects == MP3D_OBJECTS and mp3d.rooms == MP3D_ROOMS
    assert mp3d.presence_counts is None and "presence" not in mp3d.statistics
    assert cell(mp3d, "bed", "bedroom") == 6
    assert cell(mp3d, "chair", "porch") == 8  # a balcony counts as a porch
    assert cell(mp3d, "sofa", "family room") == 2
    rooms = dict(zip(mp3d.rooms, mp3d.room_counts, strict=True))
    assert rooms["bathroom"] == 4 and rooms["porch"] == 2 and rooms["family room"] == 2
    assert mp3d.provenance["data_rooms_left_out"] == {"None": 1, "television room": 1}
    gibson = load_mp3d(tiny_data, "gibson")
    assert gibson.vocabulary == "gibson"
    assert gibson.objects == ("chair", "couch", "potted plant", "bed", "toilet", "tv", "sink")
    # mpcat40 "table" (every table) is no dining table here; the furniture statistics count it
    assert "table" in gibson.provenance["data_objects_left_out"]
    assert MP3D_OBJECT_TO_GIBSON["table"] == "dining-table"
    assert "porch" not in gibson.rooms and "childs_room" not in gibson.rooms
    # Family room and living room are both the Gibson living room.
    assert cell(gibson, "couch", "living_room") == 7
    assert cell(gibson, "chair", "television_room") == 2
    assert dict(zip(gibson.rooms, gibson.room_counts, strict=True))["living_room"] == 4
    with pytest.raises(ValueError, match="unknown vocabulary"):
        load_mp3d(tiny_data, "hm3d")


def test_missing_or_broken_data_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(DataNotFoundError, match="gibson_3dsg"):
        load_gibson_3dsg(tmp_path)
    with pytest.raises(DataNotFoundError, match="labels_decoded_mpcat40.json"):
        load_mp3d(tmp_path)
    folder = tmp_path / "gibson_3dsg" / "tiny_verified"
    folder.mkdir(parents=True)
    (folder / "Broken.scn").write_text("{")
    with pytest.raises(DataNotFoundError, match="Broken.scn is not valid JSON"):
        load_gibson_3dsg(tmp_path)


def synthetic(instances: list[list[float]], room_counts: list[float]) -> CooccurrenceStats:
    return CooccurrenceStats(
        name="synthetic",
        title="synthetic",
        vocabulary="gibson",
        objects=("chair", "bed", "cup"),
        rooms=("bedroom", "kitchen", "living_room", "garage", "lobby"),
        instance_counts=np.array(instances, dtype=float),
        room_counts=np.array(room_counts, dtype=float),
    )


def llm(rows: list[list[float]]) -> O2RMatrix:
    positive = (np.array(rows) + 1.0) / 2.0
    return O2RMatrix.from_positive_negative(
        ("chair", "bed", "cup", "tv"),
        ("bedroom", "kitchen", "living_room", "garage", "lobby", "attic"),
        positive,
        np.zeros_like(positive),
    )


def test_correlations_flags_and_left_out_rooms() -> None:
    data = synthetic(
        [[10, 20, 30, 1, 40], [50, 4, 3, 0, 1], [1, 2, 1, 0, 1]],
        [10, 10, 10, 3, 10],
    )
    rows = np.array(
        [
            [-0.5, 0.0, 0.5, 0.9, 0.9, 0.0],  # chair: the data's order on the rooms used
            [0.9, -0.5, -0.8, 0.0, -0.6, 0.0],  # bed: one swap among the rare rooms
            [0.1, 0.2, 0.3, 0.4, 0.5, 0.0],  # cup: too rare in the data
            [0.0] * 6,  # tv: not in the data
        ]
    )
    matrix = llm(rows.tolist())
    result = compare(matrix, data, min_object_count=20, min_room_count=5, llm_name="test")
    assert result.rooms_used == ("bedroom", "kitchen", "living_room", "lobby")
    assert result.rooms_left_out == {"garage": "3 rooms < 5", "attic": "not in the data"}
    assert result.objects_not_in_data == ("tv",)
    by_object = {row.obj: row for row in result.rows}
    assert by_object["chair"].spearman == pytest.approx(1.0)
    assert by_object["chair"].kendall == pytest.approx(1.0)
    assert by_object["chair"].instances == 100
    assert by_object["bed"].spearman == pytest.approx(0.8)
    assert by_object["bed"].top_llm == by_object["bed"].top_data == "bedroom"
    assert by_object["cup"].spearman is None
    assert by_object["cup"].flag == "only 5 instances (< 20)"
    assert result.mean("spearman") == pytest.approx(0.9)
    assert result.goal_objects() == ("chair", "bed")
    encoded = json.loads(json.dumps(result.to_json_dict()))
    assert encoded["n_correlated"] == 2 and encoded["mean_spearman"] == pytest.approx(0.9)
    assert encoded["objects"][2]["flag"] == "only 5 instances (< 20)"
    table = format_table([result])
    assert "only 5 instances (< 20)" in table and "mean (2 objects)" in table
    assert "garage (3 rooms < 5)" in table
    assert "| chair | 100 | +1.00 | +1.00 |" in format_markdown([result])


def test_constant_rows_and_too_few_rooms_are_flagged() -> None:
    data = synthetic([[5, 5, 5, 5, 5], [50, 4, 3, 0, 1], [9, 9, 9, 9, 9]], [10] * 5)
    rows = [[0.1, 0.2, 0.3, 0.4, 0.5, 0.0], [0.2] * 6, [0.1, 0.2, 0.3, 0.4, 0.5, 0.0], [0.0] * 6]
    result = compare(llm(rows), data, min_object_count=1, min_room_count=1)
    flags = {row.obj: row.flag for row in result.rows}
    assert flags["chair"] == "real statistic is the same in every room"
    assert flags["bed"] == "LLM score is the same in every room"
    result = compare(llm(rows), synthetic([[1] * 5] * 3, [10, 10, 10, 0, 0]), min_room_count=5)
    assert {row.flag for row in result.rows} == {"only 3 rooms to rank (< 4)"}


def test_compare_all_matches_vocabularies(tiny_data: Path) -> None:
    sources = load_all(tiny_data)
    comparisons = compare_all(load_authors_gibson(), sources, min_object_count=1, min_room_count=1)
    assert {(c.dataset, c.statistic) for c in comparisons} == {
        ("gibson_3dsg", "instances_per_room"),
        ("gibson_3dsg", "presence"),
        ("gibson_3dsg", "p_room_given_object"),
        ("mp3d_gibson", "instances_per_room"),
        ("mp3d_gibson", "p_room_given_object"),
    }


# ---- CLI -----------------------------------------------------------------------------------


def test_cli_compare_writes_tables_and_figures(
    tiny_data: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
) -> None:
    monkeypatch.setenv("LROGNAV_DATA_DIR", str(tiny_data))
    out = tmp_path / "out"
    argv = ["o2r", "compare", "--out", str(out), "--min-object-count", "2", "--min-room-count", "1"]
    assert run_cli(argv) == 0
    printed = capsys.readouterr().out
    assert "authors' LLM matrix (score) vs Gibson 3D Scene Graph (2 buildings)" in printed
    assert "only 1 instances (< 2)" in printed
    summary = json.loads((out / "o2r_comparison.json").read_text())
    assert summary["llm_provenance"]["licence"] == "MIT"
    assert len(summary["comparisons"]) == 5
    markdown = (out / "o2r_comparison.md").read_text()
    assert markdown.startswith("# O2R matrix vs real")
    assert "| rho P(r\\|o) |" in markdown
    pictures = sorted(p.name for p in out.glob("*.png"))
    assert pictures == sorted(
        [
            "heatmap_llm_score.png",
            "heatmap_llm_positive.png",
            "heatmap_llm_negative.png",
            "heatmap_gibson_3dsg_instances_per_room.png",
            "heatmap_gibson_3dsg_presence.png",
            "heatmap_gibson_3dsg_p_room_given_object.png",
            "heatmap_mp3d_gibson_instances_per_room.png",
            "heatmap_mp3d_gibson_p_room_given_object.png",
            "compare_gibson_3dsg_instances_per_room.png",
            "compare_mp3d_gibson_instances_per_room.png",
        ]
    )
    assert all((out / p).read_bytes().startswith(b"\x89PNG") for p in pictures)


def test_cli_compare_with_a_built_matrix(tiny_data: Path, tmp_path: Path, capsys) -> None:
    authors = load_authors_gibson()
    built = O2RMatrix.from_positive_negative(
        authors.objects[:3],
        authors.rooms,
        authors.positive[:3],
        authors.negative[:3],
        provenance={"model": "some-model"},
    )
    path = built.save(tmp_path / "built.json")
    out = tmp_path / "out"
    argv = ["o2r", "compare", "--data-dir", str(tiny_data), "--llm", str(path), "--out", str(out)]
    assert run_cli([*argv, "--kind", "positive", "--min-room-count", "1"]) == 0
    assert "built.json (some-model) (positive) vs" in capsys.readouterr().out
    summary = json.loads((out / "o2r_comparison.json").read_text())
    assert [row["object"] for row in summary["comparisons"][0]["objects"]] == [
        "chair",
        "couch",
        "potted plant",
    ]


def test_cli_data_errors(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("LROGNAV_DATA_DIR", raising=False)
    with pytest.raises(CliError, match="pass --data-dir DIR or set LROGNAV_DATA_DIR"):
        run_cli(["o2r", "stats"])
    with pytest.raises(CliError, match="does not exist"):
        run_cli(["o2r", "stats", "--data-dir", str(tmp_path / "nowhere")])
    with pytest.raises(CliError, match="gibson_3dsg"):
        run_cli(["o2r", "compare", "--data-dir", str(tmp_path), "--out", str(tmp_path / "o")])
    with pytest.raises(CliError, match="cannot read O2R file"):
        run_cli(["o2r", "show", str(tmp_path / "missing.json")])


def test_cli_stats_and_show(tiny_data: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert run_cli(["o2r", "stats", "--data-dir", str(tiny_data), "--min-room-count", "1"]) == 0
    printed = capsys.readouterr().out
    assert "Gibson 3D Scene Graph (2 buildings): 5 rooms, 10 object instances" in printed
    assert "room categories left out: elevator (1)" in printed
    assert run_cli(["o2r", "show", "--object", "oven"]) == 0
    printed = capsys.readouterr().out
    assert "licence: MIT" in printed and "kitchen              +0.75" in printed
    assert run_cli(["o2r", "show", "--kind", "positive"]) == 0
    assert "chair" in capsys.readouterr().out
    with pytest.raises(CliError, match="unknown object 'sofa'"):
        run_cli(["o2r", "show", "--object", "sofa"])


# ---- the research data ---------------------------------------------------------------------


@pytest.mark.shared_data
def test_real_statistics(data_dir: Path) -> None:
    gibson = load_gibson_3dsg(data_dir)
    assert gibson.provenance["buildings"] == 135
    assert gibson.room_counts.sum() > 2000 and gibson.instance_counts.sum() > 8000
    rate = gibson.statistic("instances_per_room")

    def top(stats: CooccurrenceStats, obj: str) -> str:
        row = stats.statistic("instances_per_room")[stats.objects.index(obj)]
        return stats.rooms[int(np.nanargmax(np.where(stats.room_counts >= 10, row, np.nan)))]

    assert top(gibson, "toilet") == "bathroom"
    assert top(gibson, "oven") == "kitchen"
    assert top(gibson, "couch") == "living_room"
    assert rate[GIBSON_OBJECTS.index("bed"), GIBSON_ROOMS.index("bedroom")] > 1.0
    mp3d = load_mp3d(data_dir, "mp3d")
    assert mp3d.room_counts.sum() > 1900
    assert top(mp3d, "bathtub") == "bathroom" and top(mp3d, "bed") == "bedroom"
    assert top(mp3d, "gym_equipment") == "gym"


@pytest.mark.shared_data
def test_authors_matrix_agrees_with_real_houses(data_dir: Path) -> None:
    comparisons = compare_all(load_authors_gibson(), load_all(data_dir))
    primary = {c.dataset: c for c in comparisons if c.statistic == "instances_per_room"}
    assert set(primary) == {"gibson_3dsg", "mp3d_gibson"}
    gibson = primary["gibson_3dsg"]
    assert len(gibson.correlated()) == 15
    # Measured 0.61 (3DSG) and 0.60 (Matterport3D on 7 objects); a clear positive agreement.
    assert gibson.mean("spearman") > 0.45
    assert primary["mp3d_gibson"].mean("spearman") > 0.4
    by_object = {row.obj: row for row in gibson.rows}
    assert by_object["chair"].spearman > 0.6 and by_object["potted plant"].spearman > 0.8


@pytest.mark.shared_data
def test_cli_compare_on_the_research_data(
    data_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    out = tmp_path / "compare"
    assert run_cli(["o2r", "compare", "--data-dir", str(data_dir), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "vs Gibson 3D Scene Graph (135 buildings): 19 rooms ranked per object" in printed
    assert "mean (15 objects)" in printed
    assert len(list(out.glob("*.png"))) == 10


def test_the_o2r_command_is_registered() -> None:
    from lrognav.cli import _COMMAND_MODULES

    assert "lrognav.cli.o2r" in _COMMAND_MODULES
