"""Commitment sweep: `lrognav eval` of a learned goal backend over a grid of (switch_margin,
give_up_steps), on a tuning set that is not the development floors, and the table.

The committed policy's knobs (``lrognav.stages.POLICIES["committed"]``) were set after failures
on the development floors they are reported on (issue 24.4). This sweep chooses them on other
episodes: procedural houses ``--seed`` .. (default 9400-9439, 5 episodes each: no model trains
or reports on them), or SemExp episodes of training floors (``--maps`` and ``--episodes-dir``;
a folder holding a development floor, ``lrognav.world.gibson.DEVELOPMENT_FLOORS``, is refused).
Each grid point is one ``lrognav eval`` run in ``--out/margin<M>_giveup<G>`` (rerun to resume,
as eval does); the ``paper`` policy (a new argmax every step) is run beside them for reference.
Prints one Markdown table (SR, SemExp SPL, DTS with 95 % bootstrap intervals, and the paired
SPL difference against the committed default on the same episodes) and writes it to
``--out/sweep.md``.

    python benchmarks/commitment_sweep.py --out runs/sweep               # 20 points x 200 eps
    python benchmarks/commitment_sweep.py --margins 0,1 --give-ups 60 --episodes 2 \\
        --max-steps 20 --out /tmp/sweep                                    # a quick check
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

DEFAULT_MARGINS = (0.0, 0.25, 0.5, 1.0, 2.0)
DEFAULT_GIVE_UPS = (0, 30, 60, 120)
TUNING_SEED = 9400  # procedural houses 9400..9439 at 200 episodes, 5 a house


def _floats(text: str) -> tuple[float, ...]:
    return tuple(float(v) for v in text.split(",") if v.strip())


def _ints(text: str) -> tuple[int, ...]:
    return tuple(int(v) for v in text.split(",") if v.strip())


def development_floors_in(episodes_dir: Path) -> list[str]:
    """The development floors among the ``<Scene>_episodes.json.gz`` files of a folder."""
    from lrognav.world.gibson import DEVELOPMENT_FLOORS

    scenes = {p.name.split("_episodes")[0] for p in episodes_dir.glob("*_episodes.json*")}
    return sorted(scenes & set(DEVELOPMENT_FLOORS))


def point_dir(out: Path, margin: float | None, give_up: int | None) -> Path:
    if margin is None:
        return out / "paper"
    return out / f"margin{margin:g}_giveup{give_up}"


def eval_command(args: argparse.Namespace, out: Path, settings: dict[str, object]) -> list[str]:
    cmd = [sys.executable, "-m", "lrognav.cli", "eval", "--method", args.method]
    cmd += ["--max-steps", str(args.max_steps), "--workers", str(args.workers)]
    cmd += ["--no-failure-pictures", "--out", str(out)]
    if args.maps:
        cmd += ["--maps", str(args.maps), "--episodes-dir", str(args.episodes_dir)]
        if args.episodes is not None:
            cmd += ["--episodes", str(args.episodes)]
    else:
        cmd += ["--seed", str(args.seed), "--per-house", str(args.per_house)]
        cmd += ["--episodes", str(args.episodes if args.episodes is not None else 200)]
    if args.model:
        cmd += ["--model", str(args.model)]
    for key, value in {**dict(args.extra), **settings}.items():
        cmd += ["--policy-set", f"{key}={value}"]
    return cmd


def sweep_table(points: list[tuple[str, str, Path]], reference: Path | None, seed: int) -> str:
    """Markdown rows, one per finished point: its knobs, its metrics, and its paired SemExp
    SPL difference against ``reference`` (the committed default) on their common episodes."""
    import numpy as np

    from lrognav import evaluation as ev
    from lrognav.world.metrics import bootstrap_ci

    lines = [
        "| switch_margin | give_up_steps | episodes | SR % | SPL SemExp % | DTS m "
        "| SPL - committed (paired) |",
        "|---|---|---|---|---|---|---|",
    ]
    ref = {r.key: r for r in ev.load_rows(reference)} if reference is not None else {}
    best: tuple[float, str] | None = None
    for margin, give_up, folder in points:
        rows = ev.load_rows(folder)
        if not rows:
            lines.append(f"| {margin} | {give_up} | 0 | - | - | - | - |")
            continue
        s = ev.summarize(rows, seed=seed)["all"]

        def cell(name: str, scale: float = 100.0, digits: int = 1, s=s) -> str:
            mean, (lo, hi) = s[name]["mean"], s[name]["ci95"]
            return f"{mean * scale:.{digits}f} [{lo * scale:.{digits}f}, {hi * scale:.{digits}f}]"

        common = [r for r in rows if r.key in ref]
        paired = "-"
        if common and folder != reference:
            d = np.array([r.spl_poni - ref[r.key].spl_poni for r in common])
            mean, lo, hi = bootstrap_ci(d, seed=seed)
            paired = f"{mean * 100:+.1f} [{lo * 100:+.1f}, {hi * 100:+.1f}] ({len(common)})"
        lines.append(
            f"| {margin} | {give_up} | {len(rows)} | {cell('sr')} | {cell('spl_semexp')} | "
            f"{cell('dts_m', 1.0, 2)} | {paired} |"
        )
        spl = s["spl_semexp"]["mean"]
        if best is None or spl > best[0]:
            label = "policy=paper" if "paper" in margin else f"switch_margin={margin}"
            best = (spl, f"{label}, give_up_steps={give_up.split()[0]}")
    if best is not None:
        lines.append(f"\nbest SemExp SPL: {best[1]} ({best[0] * 100:.1f})")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--method", default="lrognav", choices=("lrognav", "poni"))
    parser.add_argument("--model", default=None, help="ONNX model (default: the shipped one)")
    parser.add_argument("--margins", type=_floats, default=DEFAULT_MARGINS, metavar="M,M,...")
    parser.add_argument("--give-ups", type=_ints, default=DEFAULT_GIVE_UPS, metavar="G,G,...")
    parser.add_argument("--seed", type=int, default=TUNING_SEED, help="first procedural house")
    parser.add_argument("--episodes", type=int, default=None, help="per point (default 200)")
    parser.add_argument("--per-house", type=int, default=5)
    parser.add_argument("--maps", type=Path, default=None, help="SemExp maps of training floors")
    parser.add_argument("--episodes-dir", type=Path, default=None)
    parser.add_argument("--max-steps", type=int, default=500)
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument(
        "--policy-set",
        dest="extra",
        action="append",
        default=[],
        type=lambda t: tuple(t.split("=", 1)),
        metavar="KEY=VALUE",
        help="another goal backend setting for every point (e.g. goal_support=frontier)",
    )
    parser.add_argument("--no-paper", action="store_true", help="skip the paper-policy run")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)
    if any(len(kv) != 2 for kv in args.extra):
        parser.error("--policy-set takes KEY=VALUE")
    if bool(args.maps) != bool(args.episodes_dir):
        parser.error("--maps and --episodes-dir go together")
    if args.episodes_dir is not None:
        dev = development_floors_in(args.episodes_dir)
        if dev:
            parser.error(
                f"{args.episodes_dir} holds development floors ({', '.join(dev)}): the sweep must "
                "not choose settings on the episodes they are reported on"
            )
    if not args.margins or not args.give_ups:
        parser.error("--margins and --give-ups need at least one value each")
    args.out.mkdir(parents=True, exist_ok=True)

    grid = [(m, g) for m in args.margins for g in args.give_ups]
    runs: list[tuple[str, str, Path]] = []
    jobs = [({"switch_margin": m, "give_up_steps": g}, point_dir(args.out, m, g)) for m, g in grid]
    if not args.no_paper:
        jobs.append(({"policy": "paper"}, point_dir(args.out, None, None)))
    for settings, folder in jobs:
        cmd = eval_command(args, folder, settings)
        print(f"[sweep] {' '.join(cmd[2:])}", flush=True)
        done = subprocess.run(cmd, check=False)
        if done.returncode != 0:
            print(f"[sweep] {folder.name}: lrognav eval exited {done.returncode}", file=sys.stderr)
            return done.returncode
        if "policy" in settings:
            runs.append(("0 (paper)", "0 (paper)", folder))
        else:
            runs.append((f"{settings['switch_margin']:g}", str(settings["give_up_steps"]), folder))

    from lrognav.stages import DEFAULT_POLICY, POLICIES

    committed = POLICIES[DEFAULT_POLICY]
    reference = point_dir(args.out, committed["switch_margin"], committed["give_up_steps"])
    where = (
        f"SemExp episodes in {args.episodes_dir}"
        if args.maps
        else f"procedural houses from {args.seed}, {args.per_house} episodes a house"
    )
    table = sweep_table(runs, reference if reference.is_dir() else None, args.seed)
    text = f"{args.method} commitment sweep on {where}, max {args.max_steps} steps\n\n{table}\n"
    print("\n" + text)
    (args.out / "sweep.md").write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
