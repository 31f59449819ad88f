"""lrognav train under torchrun: two CPU processes (gloo), one slice of each epoch per rank."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

torch = pytest.importorskip("torch")


@pytest.mark.slow
def test_torchrun_two_processes(cache_dir, tmp_path, port):
    run = tmp_path / "ddp"
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc-per-node", "2"]
    cmd += ["--master-port", str(port), "-m", "lrognav.cli", "train", "--config", "poni"]
    cmd += ["--data", str(cache_dir), "--val-data", str(cache_dir), "--out", str(run)]
    cmd += ["--steps", "3", "--batch-size", "4", "--val-every", "2", "--val-samples", "4"]
    cmd += ["--threads", "1", "--log-every", "1", "--no-progress"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stderr[-3000:]
    info = json.loads((run / "run.json").read_text())
    assert info["world_size"] == 2 and info["status"] == "finished"
    # 16 examples, 2 ranks of 4 per batch: two steps an epoch.
    assert info["steps_per_epoch"] == 2 and info["steps_done"] == 3
    assert torch.load(run / "last.pt", weights_only=False)["step"] == 3
    assert (run / "best.pt").is_file() and (run / "loss_curves.png").is_file()
