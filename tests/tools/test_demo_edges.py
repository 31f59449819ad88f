"""``lrognav demo`` edges (issue 26, item 6): an ``--out`` it cannot write is one line before
anything starts, and a service that dies is reported without the hint "use --restart", an
option ``demo`` does not have."""

from __future__ import annotations

import os
import subprocess
import sys
import time

from tests.bus.helpers import ROOT, endpoint


def _demo(port: int, *args: str, **env: str) -> tuple[subprocess.CompletedProcess, float]:
    t0 = time.monotonic()
    res = subprocess.run(
        [sys.executable, "-m", "lrognav.cli", "demo", "--listen", endpoint(port), *args],
        cwd=ROOT, env={**os.environ, "MUJOCO_GL": "egl", **env},
        capture_output=True, text=True, timeout=200,
    )  # fmt: skip
    return res, time.monotonic() - t0


def test_an_out_folder_it_cannot_write_is_one_line_before_the_stack_starts(port, tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    for out, words in ((blocker / "run", "Not a directory"), (blocker, "File exists")):
        res, took = _demo(port, "--out", str(out))
        assert res.returncode == 2, res.stderr[-800:]
        assert res.stderr.strip().count("\n") == 0, res.stderr  # one line ...
        assert "Traceback" not in res.stderr  # ... not a traceback
        assert f"cannot write the demo's pictures to {out}" in res.stderr and words in res.stderr
        assert "starting the stack" not in res.stdout and took < 30  # nothing was started


def test_a_dead_service_is_reported_without_an_option_demo_does_not_have(port, tmp_path):
    res, took = _demo(port, "--out", str(tmp_path), LROGNAV_MAPPER_MAP_SIZE_CELLS="50")
    assert res.returncode == 2 and took < 90, (took, res.stderr[-800:])
    assert "mapper exited with code 1" in res.stderr and "Traceback" not in res.stderr
    assert "--restart" not in res.stdout + res.stderr, res.stdout[-2000:]
