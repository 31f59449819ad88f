"""The O2R prompt ablations: caches whose O2R labels come from one prompt of the LLM matrix,
and `lrognav train --ablation` presets that train only on the labels they name."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("torch")

from lrognav.cli import main
from lrognav.inference.inputs import InputSpec
from lrognav.knowledge.o2r import load_authors_gibson
from lrognav.learning.cache import CacheError, TrainingCache, build_cache
from lrognav.learning.o2r_labels import label_table, relabel_o2r
from lrognav.learning.storage import DatasetReader
from lrognav.models import ABLATIONS, model_config

FAST = ["--batch-size", "4", "--no-progress", "--threads", "1", "--val-samples", "4"]


@pytest.fixture(scope="module")
def prompt_caches(cache_dir, tmp_path_factory):
    """The tests' dataset (conftest) cached with each prompt's labels."""
    root = tmp_path_factory.mktemp("prompts")
    ds = cache_dir.parent / "ds"
    return {
        "score": cache_dir,
        **{
            kind: build_cache(
                [ds], root / kind, InputSpec(), workers=1, progress=False, o2r_labels=kind
            )
            for kind in ("positive", "negative")
        },
    }


def test_relabelling_with_the_datasets_own_score_gives_back_its_labels(cache_dir):
    reader = DatasetReader(cache_dir.parent / "ds")
    table = label_table(load_authors_gibson(), "score")
    cells = differ = 0
    for i in range(len(reader)):
        sample = reader[i]
        again = relabel_o2r(sample, table)
        assert again.shape == sample.o2r_q.shape
        cells += again.size
        differ += int((again != sample.o2r_q).sum())
        assert np.abs(again.astype(int) - sample.o2r_q).max() <= 1  # rounding at most
    assert cells > 0 and differ <= cells // 1000


def _o2r(cache: TrainingCache, i: int, target: int = 0) -> np.ndarray:
    inputs, labels = cache.inputs_labels(i, target, [(0, 1.0)])
    return labels.o2r, inputs


def test_prompt_caches_hold_that_prompts_labels(prompt_caches):
    matrix = load_authors_gibson()
    score, pos, neg = (TrainingCache(prompt_caches[k]) for k in ("score", "positive", "negative"))
    assert (score.o2r_labels, pos.o2r_labels, neg.o2r_labels) == ("score", "positive", "negative")
    # the llm tokens read the prompt's table too (and the exported card says which)
    assert np.allclose(pos.o2r_score, matrix.positive, atol=1e-6)
    assert np.allclose(neg.o2r_score, -np.asarray(matrix.negative), atol=1e-6)
    some_positive = False
    for i in range(len(score)):
        s, _ = _o2r(score, i)
        p, _ = _o2r(pos, i)
        n, _ = _o2r(neg, i)
        assert p.min() >= 0.0 and n.max() <= 0.0
        # positive - negative = positive + (-negative), block by block (float16 storage)
        assert np.abs((p + n) - s).max() < 4e-3
        some_positive |= bool(p.max() > 0.1)
    assert some_positive
    # inputs other than the llm tokens are the same
    _, a = _o2r(score, 0)
    _, b = _o2r(pos, 0)
    assert np.array_equal(a.map, b.map)


def test_an_unknown_label_kind_is_a_clear_error(cache_dir, tmp_path):
    with pytest.raises(CacheError, match="O2R labels must be one of"):
        build_cache(
            [cache_dir.parent / "ds"], tmp_path / "c", InputSpec(), workers=1, progress=False,
            o2r_labels="both",
        )  # fmt: skip


def test_prompt_presets_name_their_labels():
    assert model_config("tiny", "o2r-pos").o2r_labels == "positive"
    assert not model_config("tiny", "o2r-pos").o2r_negative  # sigmoid: labels in [0, 1]
    assert model_config("tiny", "o2r-neg").o2r_labels == "negative"
    assert model_config("tiny", "o2r-neg").o2r_negative  # tanh: labels in [-1, 0]
    assert model_config("tiny", "o2r-posneg").o2r_labels == "score"
    clamped = model_config("tiny", "o2r-clamped")
    assert clamped.o2r_labels == "score" and not clamped.o2r_negative
    assert ABLATIONS["o2r-positive"] == ABLATIONS["o2r-clamped"]  # the models README's old name
    # the labels do not change the network: same hash as the default
    assert model_config("tiny", "o2r-neg").config_hash() == model_config("tiny").config_hash()
    with pytest.raises(ValueError, match="need o2r_negative"):
        model_config("tiny", o2r_labels="negative", o2r_negative=False)


@pytest.mark.parametrize(
    ("ablation", "kind"),
    # o2r-clamped trains on the same score labels as o2r-posneg: slow.
    [("o2r-pos", "positive"), ("o2r-neg", "negative"), ("o2r-posneg", "score"),
     pytest.param("o2r-clamped", "score", marks=pytest.mark.slow)],
)  # fmt: skip
def test_each_prompt_preset_trains_two_steps_on_its_labels(prompt_caches, tmp_path, ablation, kind):
    data = str(prompt_caches[kind])
    run = tmp_path / "run"
    args = ["train", "--config", "tiny", "--ablation", ablation, "--data", data]
    args += ["--val-data", data, "--out", str(run), "--steps", "2", "--val-every", "2", *FAST]
    assert main(args) == 0
    info = json.loads((run / "run.json").read_text())
    assert info["config"]["o2r_labels"] == kind
    assert info["steps"] == 2 and (run / "last.pt").is_file()


def test_a_prompt_preset_refuses_a_cache_of_other_labels(prompt_caches, tmp_path, capsys):
    args = ["train", "--config", "tiny", "--ablation", "o2r-pos", "--data"]
    args += [str(prompt_caches["score"]), "--out", str(tmp_path / "run"), "--steps", "1", *FAST]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "--o2r-labels positive" in err and len(err.strip().splitlines()) == 1
