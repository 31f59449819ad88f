"""Fault tests under ``lrognav up --restart``: a killed or hung service comes back and the
episode completes (``benchmarks/faults.py``). A restarted service starts from its own empty
state (the goal predictor forgets its frontier, the mapper its map), so the path may differ
from the fault-free run; the episode must still end in success.

Every test here is slow. Two representative cases on one stack (SIGKILL of the planner, SIGSTOP
of the goal predictor, which only the hang detection can bring back) take 20-40 s; the default
suite has their parts quickly: a killed service restarted (tests/tools/test_up.py), a hung one
killed and restarted (tests/tools/test_up_hang.py), a lock-step episode that completes across a
restart with the same actions (tests/services/test_sim_restart.py). The full matrix (every
service x SIGKILL/SIGSTOP, the poisoned deltas and bombs, the robot profile's camera and
perception faults, and the Kobuki's stop times) and the 640x480 burst are marked slow:
``MUJOCO_GL=egl .venv/bin/pytest -m slow tests/test_faults.py -s``.
"""

from __future__ import annotations

import pytest

from benchmarks.burst import print_result, run_burst
from benchmarks.faults import (
    STACK,
    print_table,
    run_episode_faults,
    run_kobuki_faults,
    run_robot_faults,
)


def _check_episode_rows(rows) -> None:
    baseline = rows[0]
    assert baseline.note == "baseline" and baseline.outcome.startswith("success"), baseline
    for row in rows[1:]:
        assert row.recovery_s is not None and row.recovery_s != float("inf"), row
        # The restarted service resumed the episode and it still succeeds (the same steps only
        # where nothing the service remembered mattered).
        assert row.outcome.startswith("success"), row


@pytest.mark.slow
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
        cases=[(s, f) for s in STACK for f in ("SIGKILL", "SIGSTOP")],
        hang_timeout_s=5.0,
        hostile=True,
    )
    rrows = run_robot_faults(hang_timeout_s=5.0)
    krows, samples = run_kobuki_faults(3, hang_timeout_s=5.0)
    with capsys.disabled():
        print()
        print_table(rows + rrows + krows)
        for key, stops in samples.items():
            print(key, [round(s, 3) for s in stops])
    hostile = [r for r in rows if r.service == "map/delta" or "bombs" in r.fault]
    _check_episode_rows([r for r in rows if r not in hostile])
    for row in hostile:
        # This episode and the next end in success; every bomb is refused.
        assert row.outcome.count("success") == (2 if row.service == "map/delta" else 1), row
        if "bombs" in row.fault:
            got = row.fault.split()[0]
            assert row.outcome.startswith(f"refused {got} of {got}"), row
    assert rrows[0].note == "baseline" and rrows[0].outcome.startswith("success"), rrows[0]
    for row in rrows[1:]:
        # The base stops, the service comes back, the base drives again, the episode ends.
        assert row.recovery_s is not None and row.recovery_s != float("inf"), row
        assert row.outcome != "did not end", row
        if row.service.startswith("perception") and row.fault == "SIGKILL":
            assert row.stop_s <= 0.5, row
    for row in krows:
        assert row.outcome == "drives again", row
    for key, stops in samples.items():
        bound = 0.55 if key.endswith("stops") else 0.5  # the watchdog: 0.5 s after the last command
        assert max(stops) < bound, (key, stops)


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_a_camera_burst_is_handled_or_counted_at_every_hop(capsys):
    result = run_burst(rate_hz=88.0, duration_s=5.0)
    with capsys.disabled():
        print()
        print_result(result)
    assert result.holds
    assert all(h.sent > 0 for h in result.hops if h.key.endswith(("rgbd", "semantic")))
