"""The O2R matrix type, its file format, and the shipped authors' Gibson matrix."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from lrognav.categories import GIBSON_OBJECTS, GIBSON_ROOMS
from lrognav.knowledge.o2r import (
    O2RFormatError,
    O2RMatrix,
    convert_authors_file,
    load_authors_gibson,
    normalize_name,
)

# Rows copied from the project spec (specs/lrog_spec.md), Appendix (O2R_POS, O2R_NEG, O2R = POS - NEG);
# columns in GIBSON_ROOMS order, bathroom .. utility_room.
SPEC_POSITIVE = {
    "chair": [
        0.1,
        0.6,
        0.6,
        0.1,
        0.2,
        0.95,
        0.3,
        0.2,
        0.2,
        0.9,
        0.8,
        0.9,
        0.7,
        0.05,
        0.5,
        0.05,
        0.2,
        0.95,
        0.1,
    ],
    "toilet": [0.95] + [0.0] * 18,
    "dining-table": [
        0,
        0.1,
        0.1,
        0,
        0.2,
        0.95,
        0.4,
        0.1,
        0.1,
        0.2,
        0.3,
        0.2,
        0.3,
        0.1,
        0.2,
        0,
        0.1,
        0.2,
        0,
    ],
    "bottle": [
        0.4,
        0.6,
        0.5,
        0.2,
        0.3,
        0.5,
        0.3,
        0.4,
        0.3,
        0.4,
        0.7,
        0.5,
        0.3,
        0.2,
        0.4,
        0.2,
        0.3,
        0.5,
        0.3,
    ],
}
SPEC_NEGATIVE = {
    "chair": [
        0.9,
        0.2,
        0.3,
        0.8,
        0.7,
        0.1,
        0.9,
        0.6,
        0.7,
        0.1,
        0.3,
        0.1,
        0.5,
        0.9,
        0.4,
        0.9,
        0.8,
        0.1,
        0.8,
    ],
    "toilet": [
        0.1,
        0.95,
        0.95,
        0.99,
        0.99,
        0.99,
        0.99,
        0.99,
        0.99,
        0.99,
        0.95,
        0.99,
        0.99,
        0.99,
        0.99,
        0.99,
        0.99,
        0.99,
        0.99,
    ],
    "oven": [
        0.99,
        0.99,
        0.99,
        0.99,
        0.99,
        0.95,
        0.95,
        0.98,
        0.98,
        0.97,
        0.2,
        0.98,
        0.98,
        0.99,
        0.99,
        0.99,
        0.95,
        0.97,
        0.9,
    ],
    "bottle": [
        0.6,
        0.5,
        0.5,
        0.7,
        0.75,
        0.6,
        0.7,
        0.6,
        0.7,
        0.5,
        0.4,
        0.5,
        0.65,
        0.75,
        0.6,
        0.8,
        0.65,
        0.6,
        0.5,
    ],
}
SPEC_SCORE = {
    "chair": [-0.8, 0.4, 0.3, -0.7, -0.5, 0.85, -0.6, -0.4, -0.5, 0.8, 0.5, 0.8, 0.2, -0.85, 0.1, -0.85, -0.6, 0.85, -0.7],
    "bed": [-0.95, 0.85, 0.5, -0.95, -0.95, -0.9, -0.3, -0.9, -0.9, -0.7, -0.95, -0.6, -0.95, -0.95, -0.4, -0.95, -0.7, -0.7, -0.95],
    "refrigerator": [-0.89, -0.88, -0.87, -0.99, -0.99, -0.75, -0.7, -0.88, -0.7, -0.85, 0.75, -0.88, -0.88, -0.75, -0.87, -0.99, -0.55, -0.87, -0.3],
    "bottle": [-0.2, 0.1, 0, -0.5, -0.45, -0.1, -0.4, -0.2, -0.4, -0.1, 0.3, 0, -0.35, -0.55, -0.2, -0.6, -0.35, -0.1, -0.2],
}  # fmt: skip


def small(**overrides: object) -> O2RMatrix:
    fields = {
        "objects": ("chair", "bed"),
        "rooms": ("bedroom", "kitchen", "living_room"),
        "positive": [[0.5, 0.6, 0.9], [1.0, 0.0, 0.1]],
        "negative": [[0.2, 0.1, 0.0], [0.0, 0.9, 0.6]],
        "provenance": {"source": "test"},
    }
    fields.update(overrides)
    if "score" not in fields:
        fields["score"] = np.array(fields["positive"]) - np.array(fields["negative"])
    return O2RMatrix(**fields)


def test_authors_matrix_is_the_spec_appendix() -> None:
    matrix = load_authors_gibson()
    assert matrix.objects == GIBSON_OBJECTS and matrix.rooms == GIBSON_ROOMS
    assert matrix.vocabulary == "gibson" and matrix.shape == (15, 19)
    for table, kind in (
        (SPEC_POSITIVE, "positive"),
        (SPEC_NEGATIVE, "negative"),
        (SPEC_SCORE, "score"),
    ):
        for obj, row in table.items():
            got = [matrix.row(obj, kind)[room] for room in GIBSON_ROOMS]
            np.testing.assert_allclose(got, row, atol=1e-9, err_msg=f"{kind} {obj}")
    np.testing.assert_allclose(matrix.score, matrix.positive - matrix.negative, atol=1e-9)
    assert matrix.score.min() == pytest.approx(-0.99) and matrix.score.max() == pytest.approx(0.85)


def test_authors_matrix_says_where_it_comes_from() -> None:
    provenance = load_authors_gibson().provenance
    assert provenance["licence"] == "MIT"
    assert "sunleyuan/lrog" in provenance["source"]
    assert "poni/dataset_lrognav.py" in provenance["source"]


def test_lookup_by_names() -> None:
    matrix = load_authors_gibson()
    assert matrix.value("toilet", "bathroom") == pytest.approx(0.85)
    assert matrix.value("Dining Table", "Dining Room", "positive") == pytest.approx(0.95)
    assert matrix.value("potted_plant", "living room", "negative") == pytest.approx(0.3)
    assert matrix.ranked_rooms("oven")[0] == ("kitchen", pytest.approx(0.75))
    with pytest.raises(KeyError, match="unknown room 'attic'; expected one of bathroom"):
        matrix.value("chair", "attic")
    with pytest.raises(ValueError, match="unknown matrix kind"):
        matrix.matrix("likelihood")  # type: ignore[arg-type]
    assert normalize_name("Child's_Room") == normalize_name("childs room") == "childs room"


def test_arrays_are_read_only() -> None:
    matrix = load_authors_gibson()
    with pytest.raises(ValueError):
        matrix.score[0, 0] = 1.0


def test_save_and_load_round_trip(tmp_path: Path) -> None:
    matrix = load_authors_gibson()
    path = matrix.save(tmp_path / "sub" / "o2r.json")
    again = O2RMatrix.load(path)
    for kind in ("positive", "negative", "score"):
        np.testing.assert_array_equal(again.matrix(kind), matrix.matrix(kind))
    assert again.objects == matrix.objects and again.rooms == matrix.rooms
    assert again.provenance == matrix.provenance and again.vocabulary == "gibson"
    data = json.loads(path.read_text())
    assert data["format"] == "lrognav-o2r" and data["version"] == 1
    # One row per line keeps diffs readable.
    assert "  [0.1, 0.6, 0.6, 0.1, 0.2, 0.95," in path.read_text()


def test_from_positive_negative_computes_the_score() -> None:
    matrix = O2RMatrix.from_positive_negative(
        ["a", "b"], ["r1", "r2"], [[0.9, 0.1], [0.5, 0.5]], [[0.05, 0.95], [0.5, 0.0]]
    )
    np.testing.assert_allclose(matrix.score, [[0.85, -0.85], [0.0, 0.5]])
    assert matrix.vocabulary is None


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (
            {"positive": [[0.5, 0.6], [1.0, 0.0]], "score": np.zeros((2, 3))},
            r"positive: shape \(2, 2\), expected \(2, 3\)",
        ),
        (
            {"positive": [[0.5, 0.6, 1.2], [1.0, 0.0, 0.1]]},
            r"positive\['chair', 'living_room'\] = 1.2",
        ),
        (
            {"negative": [[0.2, 0.1, -0.3], [0.0, 0.9, 0.6]]},
            r"negative\['chair', 'living_room'\] = -0.3",
        ),
        (
            {"positive": [[0.5, np.nan, 0.9], [1.0, 0.0, 0.1]]},
            "non-finite value at row 0, column 1",
        ),
        (
            {"positive": [["a", 0.6, 0.9], [1.0, 0.0, 0.1]], "score": np.zeros((2, 3))},
            "not a numeric matrix",
        ),
        ({"score": [[0.4, 0.5, 0.9], [1.0, -0.9, -0.5]]}, "= 0.4 but positive - negative = 0.3"),
        ({"objects": ("chair", "Chair")}, "'chair' and 'Chair' are the same name"),
        ({"rooms": ()}, "no rooms given"),
        ({"vocabulary": "gibson"}, "objects are not the gibson vocabulary"),
        ({"vocabulary": "hm3d"}, "unknown vocabulary 'hm3d'"),
    ],
)
def test_validation_errors_name_the_problem(overrides: dict, message: str) -> None:
    with pytest.raises(O2RFormatError, match=message):
        small(**overrides)


def test_wrong_vocabulary_order_is_reported() -> None:
    matrix = load_authors_gibson()
    rooms = list(matrix.rooms)
    rooms[0], rooms[1] = rooms[1], rooms[0]
    with pytest.raises(O2RFormatError, match="wrong order"):
        O2RMatrix(
            objects=matrix.objects,
            rooms=tuple(rooms),
            positive=matrix.positive,
            negative=matrix.negative,
            score=matrix.score,
            vocabulary="gibson",
        )


def test_file_errors(tmp_path: Path) -> None:
    with pytest.raises(O2RFormatError, match="cannot read O2R file"):
        O2RMatrix.load(tmp_path / "missing.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(O2RFormatError, match="not valid JSON"):
        O2RMatrix.load(bad)
    data = small().to_json_dict()
    for change, message in (
        ({"format": "other"}, "format is 'other'"),
        ({"version": 2}, "version 2 is not supported"),
    ):
        bad.write_text(json.dumps({**data, **change}))
        with pytest.raises(O2RFormatError, match=message):
            O2RMatrix.load(bad)
    del data["score"]
    bad.write_text(json.dumps(data))
    with pytest.raises(O2RFormatError, match=f"{bad}: missing fields score"):
        O2RMatrix.load(bad)
    data = small().to_json_dict()
    data["negative"][1][2] = 2.0
    bad.write_text(json.dumps(data))
    with pytest.raises(O2RFormatError, match=rf"{bad}: negative\['bed', 'living_room'\] = 2"):
        O2RMatrix.load(bad)


@pytest.mark.shared_data
def test_shipped_matrix_is_the_research_data_table(data_dir: Path) -> None:
    source = data_dir / "lrog_o2r" / "gibson_o2r.json"
    fresh = convert_authors_file(source)
    shipped = load_authors_gibson()
    for kind in ("positive", "negative", "score"):
        np.testing.assert_allclose(fresh.matrix(kind), shipped.matrix(kind), atol=1e-9)
    raw = json.loads(source.read_text())
    np.testing.assert_allclose(shipped.score, raw["score"], atol=1e-9)
    fresh_provenance = {k: v for k, v in fresh.provenance.items() if k != "converted_on"}
    shipped_provenance = {k: v for k, v in shipped.provenance.items() if k != "converted_on"}
    assert fresh_provenance == shipped_provenance
