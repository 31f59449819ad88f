"""``lrognav eval``'s summary: both SPLs named, SR by start-distance band, collisions, the
failure reason, on hand-made rows (the numbers are easy to check by hand)."""

from __future__ import annotations

import pytest

from lrognav.evaluation import (
    STUCK_COLLISIONS,
    EpisodeRow,
    failure_reason,
    format_summary,
    summarize,
)


def _row(i: int, success: bool, start_m: float, collisions: int, outcome: str) -> EpisodeRow:
    return EpisodeRow(
        house="h",
        episode_id=str(i),
        target="chair" if i % 2 else "tv",
        success=success,
        spl=0.5 if success else 0.0,
        spl_poni=0.75 if success else 0.0,
        dts_m=0.0 if success else 2.0,
        steps=100,
        path_length_m=5.0,
        start_distance_m=start_m,
        outcome=outcome,
        wall_s=1.0,
        collisions=collisions,
    )


def test_summary_names_both_spls_and_bands_by_start_distance() -> None:
    rows = [
        _row(0, True, 1.5, 3, "success"),
        _row(1, True, 2.5, 5, "success"),
        _row(2, False, 6.0, 200, "step_limit"),
        _row(3, False, 9.0, 10, "stopped_outside"),
    ]
    s = summarize(rows)
    a = s["all"]
    assert a["spl_semexp"]["mean"] == pytest.approx(0.375)  # (0.75 + 0.75) / 4
    assert a["spl_strict"]["mean"] == pytest.approx(0.25)
    assert a["collisions_mean"] == pytest.approx(54.5) and a["collisions_max"] == 200
    assert a["episodes_stuck"] == 1
    bands = s["per_distance_band"]
    assert list(bands) == ["1-2 m", "2-3 m", "5-8 m", "8+ m"]
    assert [b["sr"]["mean"] for b in bands.values()] == [1.0, 1.0, 0.0, 0.0]
    text = format_summary(s, "t")
    assert "SPL (SemExp, +1 m)" in text and "SPL (strict)" in text and "8+ m" in text
    assert failure_reason(rows[2]) == "stuck (200 collisions)" and STUCK_COLLISIONS <= 200
    assert failure_reason(rows[3]) == "false stop"
    assert failure_reason(_row(4, False, 3.0, 20, "step_limit")) == "step limit"


def test_compare_runs_uses_common_episodes_and_pairs_differences(tmp_path, capsys) -> None:
    import json
    from dataclasses import asdict

    from lrognav.cli import main
    from lrognav.evaluation import ROWS_FILE, compare_runs

    base = [_row(i, i % 2 == 0, 2.0, 0, "success") for i in range(4)]  # SR 50 %
    better = [_row(i, True, 2.0, 0, "success") for i in range(5)]  # one extra episode
    table, keys = compare_runs([("fbe", base), ("poni", better)])
    assert keys == [("h", str(i)) for i in range(4)]
    assert "4 episodes finished by every run" in table
    lines = table.splitlines()
    assert lines[4].startswith("| fbe | 50.0 [") and lines[5].startswith(
        "| poni | 100.0 [100.0, 100.0]"
    )
    # paired SR difference: +100 pts on the two failures, 0 on the two successes -> mean 50
    assert "| poni - fbe | 50.0 [" in table
    with pytest.raises(ValueError, match="share no episode"):
        compare_runs([("a", base), ("b", [_row(9, True, 2.0, 0, "success")])])
    for name, rows in (("fbe", base), ("poni", better)):
        (tmp_path / name).mkdir()
        (tmp_path / name / ROWS_FILE).write_text(
            "".join(json.dumps(asdict(r)) + "\n" for r in rows)
        )
    assert main(["compare", str(tmp_path / "fbe"), str(tmp_path / "poni")]) == 0
    assert "| poni - fbe |" in capsys.readouterr().out
    assert main(["compare", str(tmp_path / "nope")]) != 0
    assert "no episodes.jsonl" in capsys.readouterr().err


def test_rows_from_before_still_load_and_moves_invalid_starts_and_errors_are_counted(
    tmp_path,
) -> None:
    import json
    from dataclasses import asdict

    from lrognav.evaluation import ROWS_FILE, error_row, load_rows, read_rows

    old = asdict(_row(0, True, 2.0, 0, "success"))
    for name in ("start_moved_m", "error", "fallback_reason", "collisions"):
        old.pop(name)  # a row written before these fields
    moved = _row(1, False, 4.0, 3, "step_limit")
    moved.start_moved_m = 0.17
    fits = _row(2, True, 2.5, 1, "success")
    fits.start_moved_m = 0.0
    invalid = _row(3, False, 20.0, 0, "invalid_start")
    broken = error_row("h", "4", "tv", "RuntimeError: boom\nsecond line")
    (tmp_path / ROWS_FILE).write_text(
        "\n".join(json.dumps(r) for r in (old, *map(asdict, (moved, fits, invalid, broken)))) + "\n"
    )
    rows = load_rows(tmp_path)
    assert rows[0].start_moved_m is None and rows[0].collisions == -1
    assert broken.error == "RuntimeError: boom second line"  # one line
    s = summarize(rows)
    assert s["all"]["episodes"] == 4  # the error row is not scored; the invalid start is
    assert s["all"]["sr"]["mean"] == pytest.approx(0.5)
    assert s["starts"]["moved"] == 1 and s["starts"]["moved_max_m"] == pytest.approx(0.17)
    assert s["starts"]["invalid"] == 1 and s["starts"]["not_known"] == 1
    assert s["errors"]["episodes"] == 1 and s["errors"]["rows"][0]["episode_id"] == "4"
    # invalid starts are in no start-distance band (their distance is no path's)
    assert sum(b["episodes"] for b in s["per_distance_band"].values()) == 3
    text = format_summary(s, "t")
    assert "starts: 1 moved to where the body fits (max 0.17 m" in text
    assert "1 could not be placed (invalid_start" in text
    assert "1 episodes raised and are not scored" in text and "h/4: RuntimeError: boom" in text
    # a later row of an episode replaces an earlier one (an error run again)
    again = _row(4, True, 2.0, 0, "success")
    with open(tmp_path / ROWS_FILE, "a") as f:
        f.write(json.dumps(asdict(again)) + "\n")
    rows, skipped = read_rows(tmp_path)
    assert skipped == [] and [r.outcome for r in rows if r.episode_id == "4"] == ["success"]
    with pytest.raises(ValueError, match="1 raised"):
        summarize([broken])
