"""The trained goal-predictor models shipped with lrognav: present, small, described, runnable."""

from __future__ import annotations

import hashlib
import re

import numpy as np
import pytest

from lrognav import default_goal_method, models_dir
from lrognav.categories import GIBSON_OBJECTS, ONLINE_CATEGORY_OFFSET, ONLINE_EXPLORED
from lrognav.inference.inputs import inputs_from_online_map
from lrognav.inference.onnx_model import OnnxPotentialModel
from lrognav.planning.potential_policy import DEFAULT_MODEL_FILES

MAX_BYTES = 15 * 1024 * 1024


@pytest.mark.parametrize("method", sorted(DEFAULT_MODEL_FILES))
def test_shipped_model_loads_runs_and_matches_its_card(method):
    path = models_dir() / DEFAULT_MODEL_FILES[method]
    assert path.is_file(), f"{path} is not shipped"
    assert path.stat().st_size <= MAX_BYTES
    model = OnnxPotentialModel.load(path, threads=1)
    assert model.method == method
    card_md = path.with_suffix(".md").read_text()
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    assert digest in card_md, "the model card's sha256 is not the file's"
    # the card reports the evaluation, not the placeholder
    assert re.search(r"development floors", card_md), "the model card has no evaluation"
    # a plausible online map: explored room, walls, a bed on the map
    channels = np.zeros((20, 300, 300), np.float32)
    channels[ONLINE_EXPLORED, 100:200, 100:200] = 1.0
    channels[0, 100:200, 100] = 1.0
    channels[ONLINE_CATEGORY_OFFSET + GIBSON_OBJECTS.index("bed"), 150:160, 180:190] = 1.0
    inputs, _ = inputs_from_online_map(
        channels, 150.0, 150.0, 0, [(1, 0.7)], np.zeros((15, 19)), model.spec
    )
    out = model.run(inputs)
    assert out["object"].shape[0] == 15 and np.isfinite(out["object"]).all()
    assert out["object"].min() >= 0.0 and out["object"].max() <= 1.0


def test_the_default_method_is_lrognav_only_once_it_beats_fbe(monkeypatch):
    import lrognav

    assert default_goal_method() == ("lrognav" if lrognav.SHIPPED_LROGNAV_BEATS_FBE else "fbe")
    monkeypatch.setattr(lrognav, "SHIPPED_LROGNAV_BEATS_FBE", True)
    assert default_goal_method() == "lrognav"  # the shipped file is installed
