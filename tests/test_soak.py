"""The soak, shortened: episodes through the distributed stack under ``lrognav up --restart``;
none may get stuck and no service may grow by more than 10 % after the warm-up episodes.

Slow (minutes): ``pytest -m slow tests/test_soak.py``. The full soak of the issue is
``python benchmarks/soak.py --episodes 200 --out runs/soak``.
"""

from __future__ import annotations

import subprocess
import sys

import pytest

from tests.bus.helpers import ROOT, child_env
from tests.conftest import free_port


@pytest.mark.slow
def test_a_short_soak_has_no_stuck_episode_and_no_memory_growth(tmp_path):
    res = subprocess.run(
        [
            sys.executable, "benchmarks/soak.py", "--episodes", "30", "--warmup", "10",
            "--max-steps", "200", "--out", str(tmp_path / "soak"),
        ],
        cwd=ROOT, env=child_env(free_port()), capture_output=True, text=True, timeout=3600,
    )  # fmt: skip
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    assert "30/30 episodes" in res.stdout and "stuck: none" in res.stdout
