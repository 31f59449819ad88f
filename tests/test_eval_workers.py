"""``lrognav eval --workers 2`` outlives its workers and stops when told: a worker killed
mid-run has its episode run again by a fresh one (every row kept, the run completes), and
SIGINT or SIGTERM to the parent stops every worker within seconds, keeps the finished rows,
and the same ``--out`` resumes to the end. Short: procedural houses, few steps."""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from lrognav import evaluation as ev
from tests.bus.helpers import ROOT, wait_for


def test_a_worker_killed_mid_run_costs_no_episode(tmp_path):
    cfg = ev.EvalConfig(method="fbe", max_steps=25, failure_pictures=False)
    jobs = ev.procedural_jobs(4, seed=2, per_house=4)
    killed: list[int] = []

    def progress(row, rows) -> None:
        # Each row is on disk when its progress comes (a house's episodes are not held back).
        on_disk = (tmp_path / ev.ROWS_FILE).read_text().splitlines()
        assert json.loads(on_disk[-1])["episode_id"] == row.episode_id
        if not killed:  # at the first row: the other worker is mid-episode
            for child in mp.active_children():
                os.kill(child.pid, signal.SIGKILL)
                killed.append(child.pid)

    rows = ev.evaluate(jobs, cfg, tmp_path, workers=2, progress=progress)
    assert len(killed) == 2
    assert sorted(r.episode_id for r in rows) == ["0", "1", "2", "3"]
    assert all(r.outcome != "error" for r in rows), [r.error for r in rows]
    assert all(r.cpu_s is not None and r.cpu_s > 0 for r in rows)  # the worker's CPU seconds
    on_disk = [json.loads(line) for line in (tmp_path / ev.ROWS_FILE).read_text().splitlines()]
    assert sorted(r["episode_id"] for r in on_disk) == ["0", "1", "2", "3"]
    assert not mp.active_children()  # the pool stopped what it started


def _workers_of(pid: int) -> list[int]:
    """The spawned worker processes of ``pid`` (not its resource tracker)."""
    out = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        for child in (task / "children").read_text().split():
            cmdline = Path(f"/proc/{child}/cmdline").read_bytes()
            if b"spawn_main" in cmdline:
                out.append(int(child))
    return out


def _gone(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return True
    return state in ("Z", "X")


def _rows(out: Path) -> list[str]:
    path = out / ev.ROWS_FILE
    return path.read_text().splitlines() if path.is_file() else []


# SIGINT is the one a background job inherits ignored (lrognav eval must set its handler): the
# default suite runs it; SIGTERM goes through the same stop, and its run of the episodes is slow.
@pytest.mark.parametrize(
    "sig",
    [signal.SIGINT, pytest.param(signal.SIGTERM, marks=pytest.mark.slow)],
    ids=lambda s: signal.Signals(s).name,
)
def test_sigint_or_sigterm_to_the_parent_stops_the_workers_and_the_run_resumes(tmp_path, sig):
    # Enough episodes that the run cannot end on its own before a signal lands on a loaded
    # machine (6 short ones finished in 5 s while the signal took 3 s).
    n_episodes = 20
    out = tmp_path / "run"
    cmd = [
        sys.executable, "-m", "lrognav.cli", "eval", "--method", "fbe", "--episodes", str(n_episodes),
        "--per-house", "10", "--max-steps", "30", "--workers", "2", "--no-failure-pictures",
        "--out", str(out),
    ]  # fmt: skip
    env = {**os.environ, "MUJOCO_GL": "egl", "PYTHONUNBUFFERED": "1"}
    before = len(_rows(out))
    proc = subprocess.Popen(
        cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        wait_for(lambda: len(_rows(out)) > before, 300, "a finished episode")
        workers = _workers_of(proc.pid)
        assert len(workers) == 2
        t0 = time.monotonic()
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=30)
        took = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130 and took < 10, (sig, took, err[-2000:])
    assert "interrupted;" in err and "rerun to resume" in err
    wait_for(lambda: all(_gone(w) for w in workers), 5, "the workers to stop")
    kept = _rows(out)
    assert len(kept) > before
    keys = [(r["house"], r["episode_id"]) for r in map(json.loads, kept)]
    assert len(set(keys)) == len(keys)  # every line a whole row, none run twice
    done = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    rows = [json.loads(line) for line in _rows(out)]
    assert (
        len(rows) == n_episodes and len({(r["house"], r["episode_id"]) for r in rows}) == n_episodes
    )
    assert len(json.loads((out / ev.RESULTS_FILE).read_text())["episodes"]) == n_episodes
