"""A room classifier's measured confusion as the belief model of training and of the gt rooms
backend: counts to rows, the eval-rooms JSON and a model card read, bad files one clear error."""

from __future__ import annotations

import json

import numpy as np
import pytest

from lrognav import stages
from lrognav.categories import GIBSON_ROOMS
from lrognav.inference.rooms import default_confusion, load_confusion, measured_confusion
from lrognav.stages import Frame, StageKind

N = len(GIBSON_ROOMS)


def _counts() -> np.ndarray:
    counts = np.zeros((N, N + 1))
    counts[0, 0], counts[0, 3], counts[0, N] = 6, 2, 2  # 'none' column dropped: 6/8 and 2/8
    counts[5, 7] = 4  # always mistaken for room 7
    return counts


def test_rows_are_the_measured_frequencies_and_unseen_rooms_keep_the_default():
    matrix = measured_confusion(_counts(), fallback_accuracy=0.6)
    assert matrix.shape == (N, N)
    np.testing.assert_allclose(matrix.sum(axis=1), 1.0)
    assert matrix[0, 0] == pytest.approx(0.75) and matrix[0, 3] == pytest.approx(0.25)
    assert matrix[5, 7] == 1.0 and matrix[5, 5] == 0.0
    np.testing.assert_allclose(matrix[1], default_confusion(0.6)[1])


@pytest.mark.parametrize(
    "wrap", [lambda c: {"confusion": c}, lambda c: {"evaluation": {"confusion": c}}]
)
def test_eval_rooms_json_and_model_cards_load(tmp_path, wrap):
    path = tmp_path / "scores.json"
    path.write_text(json.dumps(wrap(_counts().tolist())))
    np.testing.assert_allclose(load_confusion(path), measured_confusion(_counts()))


def test_bad_files_are_one_clear_error(tmp_path):
    with pytest.raises(ValueError, match="no such file|No such file"):
        load_confusion(tmp_path / "missing.json")
    (tmp_path / "a.json").write_text("{not json")
    with pytest.raises(ValueError, match="is not JSON"):
        load_confusion(tmp_path / "a.json")
    (tmp_path / "b.json").write_text(json.dumps({"top1": 0.3}))
    with pytest.raises(ValueError, match="eval-rooms --json"):
        load_confusion(tmp_path / "b.json")
    (tmp_path / "c.json").write_text(json.dumps({"confusion": [[1, 2], [3, 4]]}))
    with pytest.raises(ValueError, match="got shape"):
        load_confusion(tmp_path / "c.json")


def test_gt_rooms_backend_reports_what_the_measured_classifier_would(tmp_path):
    path = tmp_path / "scores.json"
    path.write_text(json.dumps({"confusion": _counts().tolist()}))
    gt = stages.build(StageKind.ROOMS, "gt", {"confusion_file": str(path), "seed": 3})
    tops = [gt.classify(Frame(i, truth_room=5)).rooms[0].room for i in range(200)]
    # room 5's row is all room 7: the Dirichlet draws put room 7 on top nearly every time
    assert tops.count(GIBSON_ROOMS[7]) > 190
