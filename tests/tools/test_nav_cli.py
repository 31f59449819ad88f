"""``lrognav demo`` and ``lrognav eval`` end to end, as a user runs them."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from tests.bus.helpers import ROOT, endpoint


def _run(*args: str, timeout: int = 300) -> subprocess.CompletedProcess:
    env = {**os.environ, "MUJOCO_GL": "egl", "PYTHONUNBUFFERED": "1"}
    return subprocess.run(
        [sys.executable, "-m", "lrognav.cli", *args],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def test_demo_runs_an_episode_through_the_services(port, tmp_path):
    res = _run(
        "demo", "--seed", "1", "--target", "bed", "--listen", endpoint(port), "--out", str(tmp_path)
    )
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    out = res.stdout
    assert "[demo] episode procedural-1/" in out and "find a bed" in out
    assert "[demo] result: success" in out
    for name in ("episode.mp4", "trajectory.png", "map.png"):
        assert (tmp_path / name).stat().st_size > 1000, name
    assert "stopped 6 process(es)" in out  # sim, perception, room_clip, mapper, goal, planner


def test_eval_writes_results_and_resumes(tmp_path):
    args = (
        "eval",
        "--method",
        "fbe",
        "--episodes",
        "3",
        "--per-house",
        "3",
        "--seed",
        "1",
        "--max-steps",
        "40",
        "--out",
        str(tmp_path),
    )
    res = _run(*args)
    assert res.returncode == 0, res.stderr[-3000:]
    assert "SR" in res.stdout and "SPL" in res.stdout
    results = json.loads((tmp_path / "results.json").read_text())
    assert len(results["episodes"]) == 3
    assert set(results["summary"]["all"]) >= {"sr", "spl", "dts_m", "episodes"}
    assert (tmp_path / "per_category.png").stat().st_size > 1000
    failures = [e for e in results["episodes"] if not e["success"]]
    assert len(list(tmp_path.glob("failures/*.png"))) == len(failures)
    lines = (tmp_path / "episodes.jsonl").read_text().splitlines()
    again = _run(*args)  # everything is done: nothing runs twice
    assert again.returncode == 0
    assert (tmp_path / "episodes.jsonl").read_text().splitlines() == lines


def test_eval_rejects_half_a_semexp_set(tmp_path):
    res = _run("eval", "--maps", str(tmp_path / "x.pbz2"), "--out", str(tmp_path))
    assert res.returncode == 2 and "--maps and --episodes-dir go together" in res.stderr


# Slow: tests/test_eval_workers.py's killed-worker run checks the same (each row on disk when
# its progress comes, two workers, one house) in the default suite.
@pytest.mark.slow
def test_eval_with_workers_saves_each_episode_the_moment_it_ends(tmp_path):
    """Two workers, one house: every progress callback finds its row already on disk (a house's
    episodes are not held back until the house is done), and the bar moves per episode."""
    from lrognav import evaluation as ev

    os.environ.setdefault("MUJOCO_GL", "egl")
    cfg = ev.EvalConfig(method="fbe", max_steps=30, failure_pictures=False)
    jobs = ev.procedural_jobs(4, seed=2, per_house=4)
    assert len(jobs) == 1
    seen: list[int] = []

    def progress(row, rows) -> None:
        on_disk = (tmp_path / ev.ROWS_FILE).read_text().splitlines()
        assert json.loads(on_disk[-1])["episode_id"] == row.episode_id
        seen.append(len(on_disk))

    rows = ev.evaluate(jobs, cfg, tmp_path, workers=2, progress=progress)
    assert seen == [1, 2, 3, 4] and len(rows) == 4
    assert len({r.key for r in rows}) == 4


def test_demo_fails_fast_and_in_one_line(port, tmp_path):
    """No waiting out timeouts: a house that cannot load, a port that is taken and a service
    that dies at start are each one line within seconds, and nothing is left running."""
    import socket
    import time

    from tests.conftest import free_port

    def demo(*args: str, at: int = port, **env: str) -> tuple[subprocess.CompletedProcess, float]:
        t0 = time.monotonic()
        res = subprocess.run(
            [sys.executable, "-m", "lrognav.cli", "demo", "--listen", endpoint(at),
             "--out", str(tmp_path), *args],
            cwd=ROOT, env={**os.environ, "MUJOCO_GL": "egl", **env},
            capture_output=True, text=True, timeout=200,
        )  # fmt: skip
        return res, time.monotonic() - t0

    for house, words in (
        ("mars:1", "unknown house spec"),
        ("gibson:Nowhere", "needs the SemExp maps"),
    ):
        res, took = demo("--house", house, LROGNAV_DATA_DIR="")
        assert res.returncode == 2 and words in res.stderr and took < 20, res.stderr[-800:]
        assert "Traceback" not in res.stderr
    res, took = demo(LROGNAV_MAPPER_MAP_SIZE_CELLS="50")  # the mapper refuses its config
    assert res.returncode == 2 and took < 60, (took, res.stderr[-800:])
    assert "mapper exited with code 1" in res.stderr and "Traceback" not in res.stderr
    assert "stopped" in res.stdout  # the rest of the stack was stopped
    taken = free_port()
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", taken))
        busy.listen()
        res, took = demo(at=taken)
    assert res.returncode == 2 and took < 30, (took, res.stderr[-800:])
    assert "could not start" in res.stderr and "Traceback" not in res.stderr + res.stdout
