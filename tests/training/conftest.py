"""A small real training cache (one procedural house, 16 samples) and the models entry points."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

pytest.importorskip("torch")

N_SAMPLES = 16


@pytest.fixture(scope="session")
def cache_dir(tmp_path_factory) -> Path:
    from lrognav.learning import build_dataset
    from lrognav.learning.cache import build_cache
    from lrognav.learning.inputs import InputSpec

    root = tmp_path_factory.mktemp("training")
    build_dataset(
        root / "ds", ["procedural:0"], N_SAMPLES, seed=3, samples_per_shard=8, progress=False
    )
    return build_cache([root / "ds"], root / "cache", InputSpec(), workers=1, progress=False)


@pytest.fixture(autouse=True)
def models(monkeypatch):
    """The real lrognav.models when it is there, else the stand-in of standin.py."""
    if importlib.util.find_spec("lrognav.models") is not None:
        return None
    from lrognav.training import export, trainer
    from tests.training import standin

    monkeypatch.setattr(trainer, "models_api", standin.api)
    monkeypatch.setattr(export, "models_api", standin.api)
    return standin
