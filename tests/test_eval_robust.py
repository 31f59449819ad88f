"""``lrognav eval`` on other people's data survives it: starts a little inside drawn geometry
move to where the body fits and are counted, a start 40 m off the map is one ``invalid_start``
row, an episode that raises is an ``error`` row (the run goes on, exits 1), a torn last line of
``episodes.jsonl`` is skipped and reported, ``--out`` is checked up front, and a learned method
without its model is refused unless ``--allow-fallback`` (then the run says ``fbe (fallback)``).
The episode sets are SemExp-format files made here on procedural houses."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

from lrognav import evaluation as ev
from lrognav.categories import GOAL_CATEGORIES, goal_index
from lrognav.cli import main
from lrognav.messages import EpisodeOutcome, Pose2D
from lrognav.world.body import AGENT_RADIUS_M, DiscFootprint, rendered_geometry
from lrognav.world.episodes import (
    Episode,
    episodes_filename,
    habitat_position,
    habitat_rotation_from_yaw,
    place_start,
    scene_id_for,
    write_episodes,
)
from lrognav.world.house import MAP_FIT_MARGIN_M, map_cells_to_hold
from lrognav.world.metrics import UnreachableGoalError, goal_distance_field
from lrognav.world.procedural import generate_house

SEED = 3  # procedural:3
FAST = ("--method", "fbe", "--max-steps", "12", "--no-failure-pictures", "--seed", "0")


def _episode(house, i, x_m: float, y_m: float, category: str, yaw: float = 0.0) -> Episode:
    return Episode(
        house_name=house.name,
        episode_id=i,
        start=Pose2D(x_m=x_m, y_m=y_m, yaw_rad=yaw),
        goal_category=category,
        scene_id=scene_id_for(house),
        start_position=tuple(habitat_position(x_m, y_m)),
        start_rotation=tuple(habitat_rotation_from_yaw(yaw)),
        object_id=goal_index(category),
    )


def _inside_starts(house, clearances_m: list[float]) -> list[tuple[float, float, str]]:
    """Points whose clearance from drawn geometry or the floor's edge is about each of
    ``clearances_m`` (so the 0.18 m body overlaps it by 0.18 - c), each with a goal category
    reachable from where the start will be placed."""
    free = house.navigable & ~rendered_geometry(house)
    exact = DiscFootprint(free, house.resolution_m, house.origin_x_m, house.origin_y_m)
    body = DiscFootprint.for_agent(house)
    fields = {}
    for c in GOAL_CATEGORIES:
        try:
            fields[c] = goal_distance_field(house, c)
        except UnreachableGoalError:
            pass
    rng = np.random.default_rng(0)
    rows, cols = np.nonzero(free)
    out: list[tuple[float, float, str]] = []
    wanted = list(clearances_m)
    for k in rng.permutation(rows.size):
        if not wanted:
            break
        x = house.origin_x_m + (cols[k] + rng.uniform()) * house.resolution_m
        y = house.origin_y_m + (rows[k] + rng.uniform()) * house.resolution_m
        c = exact.clearance_m(x, y)
        target = next((w for w in wanted if 0 <= c - w < 0.005), None)
        if target is None or body.is_valid(x, y):
            continue
        placed = place_start(body, x, y)
        goals = [
            name
            for name, f in fields.items()
            if placed and 1.0 < f.at(placed.x_m, placed.y_m) < math.inf
        ]
        if goals:
            wanted.remove(target)
            out.append((x, y, goals[len(out) % len(goals)]))
    assert not wanted, f"no start found with clearance {wanted}"
    return out


@pytest.fixture(scope="module")
def semexp_dir(tmp_path_factory) -> tuple[Path, list[Episode]]:
    """A SemExp episode folder on procedural:3: six starts 0.01-0.17 m inside drawn geometry,
    one that fits, one 40 m off the map."""
    house = generate_house(SEED)
    # The body overlaps geometry by 0.18 - c: 0.17 m down to 0.01 m.
    clearances = [AGENT_RADIUS_M - 0.17, 0.04, 0.07, 0.10, 0.13, 0.17]
    inside = _inside_starts(house, clearances)
    episodes = [_episode(house, i, x, y, c) for i, (x, y, c) in enumerate(inside)]
    fits = [(x, y) for x, y, _ in inside]
    body = DiscFootprint.for_agent(house)
    placed = place_start(body, *fits[0])
    episodes.append(_episode(house, 6, placed.x_m, placed.y_m, inside[0][2]))  # fits as it is
    far_x = house.origin_x_m + house.shape[1] * house.resolution_m + 40.0
    episodes.append(_episode(house, 7, far_x, house.origin_y_m, inside[0][2]))
    folder = tmp_path_factory.mktemp("semexp")
    write_episodes(folder / episodes_filename(house.name), episodes)
    assert episodes[0].scene_id.startswith("procedural/")
    return folder, episodes


def test_a_semexp_set_with_starts_inside_geometry_runs_to_the_end(semexp_dir, tmp_path, capsys):
    folder, episodes = semexp_dir
    out = tmp_path / "run"
    assert main(["eval", "--episodes-dir", str(folder), *FAST, "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "starts: 6 moved to where the body fits" in text
    assert "1 could not be placed (invalid_start" in text
    results = json.loads((out / ev.RESULTS_FILE).read_text())
    starts = results["summary"]["starts"]
    assert starts["moved"] == 6 and starts["invalid"] == 1
    # The start 0.17 m inside must move at least 0.17 m; none more than the 0.25 m setting.
    assert 0.169 <= starts["moved_max_m"] <= 0.25
    rows = {r["episode_id"]: r for r in results["episodes"]}
    assert len(rows) == len(episodes) == 8
    for i in range(6):
        assert 0 < rows[str(i)]["start_moved_m"] <= 0.25, rows[str(i)]
        assert rows[str(i)]["outcome"] in ("success", "stopped_outside", "step_limit")
        assert rows[str(i)]["steps"] > 0
    assert rows["6"]["start_moved_m"] == 0.0
    far = rows["7"]
    assert far["outcome"] == EpisodeOutcome.INVALID_START and not far["success"]
    assert far["spl"] == far["spl_poni"] == 0.0 and far["steps"] == 0
    assert "does not fit" in far["error"] and "\n" not in far["error"]
    assert 0 < far["dts_m"] < math.inf  # SemExp's value for an unreachable cell
    assert results["summary"]["all"]["episodes"] == 8  # the invalid start is a failure
    assert results["meta"]["start_snap_m"] == 0.25


def test_episodes_check_reports_fits_moves_and_starts_that_cannot_be_placed(semexp_dir, capsys):
    folder, _ = semexp_dir
    rc = main(["episodes", "check", str(folder), "--house", f"procedural:{SEED}"])
    text = capsys.readouterr().out
    assert rc == 1  # one episode cannot run
    assert "8 episodes on house procedural-3" in text
    assert "starts where the body fits:  1" in text
    assert "starts that would move:      6 (max 0.2" in text or "6 (max 0.17" in text
    assert "starts that cannot be placed: 1" in text
    assert "goals reachable from the start: 7 of 8" in text
    assert "episode 7 (" in text and "no cell where the body fits within 0.25 m" in text


def test_an_episode_that_raises_is_an_error_row_and_the_run_goes_on(tmp_path, capsys):
    """A file of house procedural:3 with one episode of another house in it (a merged set):
    that episode raises in the simulator, the other runs."""
    house = generate_house(SEED)
    body = DiscFootprint.for_agent(house)
    category = "bed"
    dist = goal_distance_field(house, category).distance_m
    ok = body.valid_cells & np.isfinite(dist) & (dist > 1.0)
    rows, cols = np.nonzero(ok)
    x, y = house.cell_to_world(int(rows[0]), int(cols[0]))
    stray = dataclasses.replace(
        _episode(house, 0, x, y, category),
        house_name="procedural-9",
        scene_id="procedural/procedural-9.glb",
    )
    folder = tmp_path / "eps"
    write_episodes(
        folder / episodes_filename(house.name), [_episode(house, 1, x, y, category), stray]
    )
    out = tmp_path / "run"
    args = ["eval", "--episodes-dir", str(folder), *FAST, "--out", str(out)]
    assert main(args) == 1  # the run finished, but an episode raised
    captured = capsys.readouterr()
    assert "1 episodes raised and are not scored" in captured.out
    assert "procedural-3/0: ValueError: episode 0 is for house 'procedural-9'" in captured.out
    results = json.loads((out / ev.RESULTS_FILE).read_text())
    assert results["summary"]["all"]["episodes"] == 1  # only the one that ran is scored
    assert results["summary"]["errors"]["episodes"] == 1
    (bad,) = [r for r in results["episodes"] if r["outcome"] == "error"]
    assert "not 'procedural-3'" in bad["error"] and "\n" not in bad["error"]
    lines = (out / ev.ROWS_FILE).read_text().splitlines()
    assert main(args) == 1  # resume: the error runs again, the finished episode does not
    again = (out / ev.ROWS_FILE).read_text().splitlines()
    assert again[: len(lines)] == lines and len(again) == len(lines) + 1
    assert json.loads(again[-1])["episode_id"] == "0"


def test_a_torn_last_line_is_skipped_and_reported_on_resume(tmp_path, capsys):
    out = tmp_path / "run"
    args = ["eval", "--episodes", "2", "--per-house", "2", *FAST, "--out", str(out)]
    assert main(args) == 0
    path = out / ev.ROWS_FILE
    first, second = path.read_text().splitlines()
    path.write_text(first + "\n" + second[: len(second) // 2])  # killed mid-write
    capsys.readouterr()
    assert main(args) == 0
    captured = capsys.readouterr()
    assert "skipped 1 unreadable line(s) (line 2:" in captured.err
    assert "Traceback" not in captured.err
    lines = path.read_text().splitlines()
    assert lines[0] == first and lines[1] == second[: len(second) // 2]
    assert json.loads(lines[2])["episode_id"] == json.loads(second)["episode_id"]
    assert len(json.loads((out / ev.RESULTS_FILE).read_text())["episodes"]) == 2


def test_an_unwritable_out_is_one_line_before_anything_runs(tmp_path, capsys):
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    for out in (blocker, blocker / "sub"):
        assert main(["eval", "--episodes", "1", *FAST, "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert f"--out {out}: cannot write there" in err and len(err.splitlines()) == 1


def test_a_learned_method_without_its_model_is_refused_unless_fallback_is_allowed(tmp_path, capsys):
    corrupt = tmp_path / "corrupt.onnx"
    corrupt.write_bytes(b"not an onnx model")
    for model in (tmp_path / "missing.onnx", corrupt):
        args = ["eval", "--method", "lrognav", "--model", str(model), "--episodes", "1"]
        assert main([*args, "--out", str(tmp_path / "refused")]) == 2
        err = capsys.readouterr().err
        assert "cannot run its model" in err and "--allow-fallback" in err
        assert len(err.splitlines()) == 1
        assert not (tmp_path / "refused" / ev.RESULTS_FILE).exists()
    out = tmp_path / "fallback"
    args = [
        "eval", "--method", "lrognav", "--model", str(tmp_path / "missing.onnx"),
        "--allow-fallback", "--episodes", "1", "--max-steps", "6", "--no-failure-pictures",
        "--out", str(out),
    ]  # fmt: skip
    assert main(args) == 0
    assert capsys.readouterr().out.startswith(f"{ev.FALLBACK_METHOD}: ")
    results = json.loads((out / ev.RESULTS_FILE).read_text())
    assert results["meta"]["method"] == "fbe (fallback)"
    assert results["meta"]["method_requested"] == "lrognav"
    assert "missing.onnx" in results["meta"]["fallback_reason"]
    assert all(r["fallback_reason"] for r in results["episodes"])
    assert results["summary"]["fallback"]["episodes"] == 1


def test_the_distributed_run_places_the_same_starts(semexp_dir, port, tmp_path, capsys):
    """Through the services: the sim moves the same starts as far as in process (the rows'
    ``start_moved_m``, from the reply's start pose) and the start off the map is one
    ``invalid_start`` row (from the sim's refusal), and the run finishes."""
    from tests.bus.helpers import endpoint

    folder, episodes = semexp_dir
    out = tmp_path / "dist"
    args = ["eval", "--distributed", "--listen", endpoint(port), "--episodes-dir", str(folder)]
    assert main([*args, *FAST, "--out", str(out)]) == 0
    results = json.loads((out / ev.RESULTS_FILE).read_text())
    rows = {r["episode_id"]: r for r in results["episodes"]}
    assert len(rows) == 8 and results["summary"]["starts"]["moved"] == 6
    assert rows["7"]["outcome"] == "invalid_start" and rows["7"]["steps"] == 0
    assert "does not fit" in rows["7"]["error"]
    body = DiscFootprint.for_agent(generate_house(SEED))
    for e in episodes[:7]:
        placed = place_start(body, e.start.x_m, e.start.y_m)
        assert rows[str(e.episode_id)]["start_moved_m"] == pytest.approx(placed.moved_m, abs=1e-6)


def test_starts_that_fit_take_the_same_actions_with_snap_0_and_the_default(tmp_path):
    """The default moving from 0.0 to 0.25 m changes no episode whose start fits: the agent
    takes the same actions, and no start moved."""
    job = ev.procedural_jobs(3, seed=5, per_house=3)[0]
    runs = []
    for snap in (0.0, 0.25):
        cfg = ev.EvalConfig(method="fbe", max_steps=25, failure_pictures=False, start_snap_m=snap)
        runs.append(ev.run_job(job, cfg, str(tmp_path)))
    assert ev.EvalConfig().start_snap_m == 0.25
    for a, b in zip(*runs, strict=True):
        assert a.key == b.key and a.actions == b.actions and len(a.actions) > 0
        assert (a.dts_m, a.steps, a.outcome) == (b.dts_m, b.steps, b.outcome)
        assert a.start_moved_m == b.start_moved_m == 0.0


def test_the_map_grows_to_hold_a_house_that_does_not_fit_around_the_start(tmp_path):
    """An agent that walks off its map is clamped to the edge and plans on nothing (issue 25:
    4 of the 23 training-floor loops); the evaluation sizes each map to hold the house."""
    house = generate_house(SEED)
    rows, cols = np.nonzero(house.navigable)
    mid = np.argmin((rows - rows.mean()) ** 2 + (cols - cols.mean()) ** 2)
    centre = house.cell_to_world(int(rows[mid]), int(cols[mid]))
    assert map_cells_to_hold(house, *centre, 480) == 480  # fits around its middle: as SemExp
    x_m, y_m = house.cell_to_world(int(rows[0]), int(cols[0]))  # a corner start: far to go
    assert map_cells_to_hold(house, x_m, y_m, 480) > 480
    size = map_cells_to_hold(house, x_m, y_m, 64)
    assert size > 64 and size % 32 == 0
    r0, c0 = house.world_to_cell(x_m, y_m)
    reach = max(np.abs(rows - r0).max(), np.abs(cols - c0).max()) + 1
    margin = int(MAP_FIT_MARGIN_M / house.resolution_m)
    assert size // 2 >= reach + margin and size - 32 < 2 * (reach + margin) + 2

    job = ev.procedural_jobs(2, seed=5, per_house=2)[0]
    for fit, expect in ((True, None), (False, 64)):
        cfg = ev.EvalConfig(
            method="fbe", max_steps=8, failure_pictures=False, map_size_cells=64, map_fit=fit
        )
        for row in ev.run_job(job, cfg, str(tmp_path)):
            assert row.outcome != EpisodeOutcome.ERROR, row.error
            if expect is None:
                assert row.map_size_cells > 64
            else:
                assert row.map_size_cells == expect
