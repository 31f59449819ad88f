"""Fault tests under ``lrognav up --restart``: a killed or hung service comes back and the
episode completes (``benchmarks/faults.py``). A restarted service starts from its own empty
state (the goal predictor forgets its frontier, the mapper its map), so the path may differ
from the fault-free run; the episode must still end in success.

The default suite runs two representative cases on one stack (SIGKILL of the planner, SIGSTOP of
the goal predictor, which only the hang detection can bring back); the full matrix (every
service x SIGKILL/SIGSTOP, and the Kobuki's stop times) is marked slow:
``MUJOCO_GL=egl .venv/bin/pytest -m slow tests/test_faults.py -s``.
"""

from __future__ import annotations

import pytest

from benchmarks.faults import STACK, print_table, run_episode_faults, run_kobuki_faults


def _check_episode_rows(rows) -> None:
    baseline = rows[0]
    assert baseline.note == "baseline" and baseline.outcome.startswith("success"), baseline
    for row in rows[1:]:
        assert row.recovery_s is not None and row.recovery_s != float("inf"), row
        # The restarted service resumed the episode and it still succeeds (the same steps only
        # where nothing the service remembered mattered).
        assert row.outcome.startswith("success"), row


@pytest.mark.timeout(240)
def test_killed_planner_and_hung_goal_predictor_recover_and_the_episode_completes(capsys):
    rows = run_episode_faults(
        cases=[("planner", "SIGKILL"), ("goal_predictor", "SIGSTOP")], hang_timeout_s=2.0
    )
    with capsys.disabled():
        print()
        print_table(rows)
    _check_episode_rows(rows)
    hung = next(r for r in rows if r.fault == "SIGSTOP")
    assert "hang detected" in hung.note, hung


@pytest.mark.slow
@pytest.mark.timeout(1800)
def test_full_fault_matrix(capsys):
    rows = run_episode_faults(
        cases=[(s, f) for s in STACK for f in ("SIGKILL", "SIGSTOP")], hang_timeout_s=5.0
    )
    krows, samples = run_kobuki_faults(3, hang_timeout_s=5.0)
    with capsys.disabled():
        print()
        print_table(rows + krows)
        for key, stops in samples.items():
            print(key, [round(s, 3) for s in stops])
    _check_episode_rows(rows)
    for row in krows:
        assert row.outcome == "drives again", row
    for key, stops in samples.items():
        bound = 0.55 if key.endswith("stops") else 0.5  # the watchdog: 0.5 s after the last command
        assert max(stops) < bound, (key, stops)
