"""A small real training cache (one procedural house, 16 samples) for the trainer tests."""

from __future__ import annotations

from pathlib import Path

import pytest

pytest.importorskip("torch")

N_SAMPLES = 16


@pytest.fixture(scope="session")
def cache_dir(tmp_path_factory) -> Path:
    from lrognav.inference.inputs import InputSpec
    from lrognav.learning.cache import build_cache
    from lrognav.learning.dataset import build_dataset

    root = tmp_path_factory.mktemp("training")
    build_dataset(
        root / "ds", ["procedural:0"], N_SAMPLES, seed=3, samples_per_shard=8, progress=False
    )
    return build_cache([root / "ds"], root / "cache", InputSpec(), workers=1, progress=False)
