"""Eval throughput: how long 1,000 LROGNav episodes take, projected from a timed N-episode run.

Issue 25 item 4 asks for 1,000 LROGNav episodes (gt labels, 2 workers, a goal decided every step)
within 60 minutes on this machine, and ``--perception rednet`` steps at no more than 1.5x the gt
per-step time. This script runs the real ``lrognav eval`` as a subprocess and reports:

1. the timed run: ``--episodes`` (default 100) LROGNav episodes, gt labels, 2 workers, on
   training floors that are not the dev floors (Cosmos, Merom, Mifflinburg, Pinesdale, Tolstoy):
   10 Gibson training houses, 10 episodes each, sampled by ``lrognav episodes sample`` (seed
   2900) into ``--episodes-dir`` when it has none. Prints s/episode (wall / episodes), steps/s,
   the 1,000-episode projection (wall / episodes x 1,000) and a second one from CPU time: the
   process tree's CPU seconds / 2 cores, what the run takes with the machine to itself (on a
   machine shared with other work the wall time says more about the others than about us);
2. the rednet ratio: ``--ratio-episodes`` (default 10) episodes of the same set with
   ``--perception rednet``, then with gt; per step = the rows' summed ``wall_s`` (and ``cpu_s``)
   over their summed steps (rednet episodes run longer, so per episode would compare different
   things);
3. where the time goes: a ``--profile-episodes`` (default 10) run with 2 workers under py-spy
   (sampling, so the code runs at its own speed; ``--subprocesses`` follows the workers), every
   worker sample put in the component of its innermost frame that names one (render, mapping,
   onnxruntime, FMM, ...), as % of the samples.

``--baseline DIR`` runs parts 1 and 2 with another checkout's code first (before/after under
the same load). Run it through ``/work/runs/quiet.sh`` (pauses the background training).

    python benchmarks/eval_throughput.py [--episodes 100] [--ratio-episodes 10]
        [--profile-episodes 10] [--skip timed,ratio,profile] [--work DIR] [--baseline DIR]
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import resource
import shutil
import subprocess
import sys
import time
from pathlib import Path

DATA = Path(os.environ.get("LROGNAV_DATA_DIR", "/work/shared/data"))
MAPS = DATA / "gibson_semexp_v1.1" / "train" / "train_info.pbz2"
ROOMS = DATA / "gibson_3dsg" / "tiny_verified"
# Training floors, none of them a dev floor; 10 episodes each make the default 100.
HOUSES = (
    "Lakeville",
    "Leonardo",
    "Lindenwood",
    "Marstons",
    "Newfields",
    "Onaga",
    "Pomaria",
    "Ranchester",
    "Shelbyville",
    "Stockman",
)
SAMPLE_SEED = 2900
BIN = Path(sys.executable).parent

# (frame pattern, component); a sample goes to the innermost frame that matches one.
COMPONENTS = (
    ("distance (skfmm/", "planner: FMM (scikit-fmm)"),
    ("OnnxPotentialModel.run", "goal: onnxruntime"),
    ("inputs_from_online_map", "goal: model inputs"),
    ("PotentialPolicyStage.select", "goal: rest (frontiers, fusion, argmax)"),
    ("PlanningStage.run", "planner: rest (traversible, STG)"),
    ("Renderer.render", "sim: render (MuJoCo)"),
    ("Simulator.step", "sim: motion, collisions"),
    ("Simulator.frame", "sim: frame message"),
    ("MappingStage.run", "mapping"),
    (".segment (lrognav/perception", "perception (segmenter)"),
    (".classify (lrognav/perception", "rooms (classifier)"),
    ("Simulator.reset", "episode setup (house, scene, reset)"),
    ("_EpisodeRunner._load", "episode setup (house, scene, reset)"),
    ("ObjectNavAgent.__init__", "episode setup (agent, models)"),
    ("_EpisodeRunner._episode", "episode loop, rows"),
)


def ensure_episodes(episodes_dir: Path, per_house: int) -> None:
    """Sample the training-floor set into ``episodes_dir`` unless it is there already."""
    episodes_dir.mkdir(parents=True, exist_ok=True)
    for house in HOUSES:
        if (episodes_dir / f"{house}_episodes.json.gz").exists():
            continue
        cmd = [str(BIN / "lrognav"), "episodes", "sample", "--house", f"gibson:{house}"]
        cmd += ["--maps", str(MAPS), "--rooms-dir", str(ROOMS), "--n", str(per_house)]
        cmd += ["--seed", str(SAMPLE_SEED), "--out", str(episodes_dir)]
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)


def eval_cmd(episodes_dir: Path, n: int, workers: int, out: Path, perception: str) -> list[str]:
    cmd = [str(BIN / "lrognav"), "eval", "--method", "lrognav", "--policy-set", "threads=1"]
    cmd += ["--perception", perception, "--maps", str(MAPS), "--episodes-dir", str(episodes_dir)]
    cmd += ["--rooms-dir", str(ROOMS), "--episodes", str(n), "--workers", str(workers)]
    cmd += ["--no-failure-pictures", "--out", str(out)]
    return cmd


def run_eval(cmd: list[str], out: Path, code: Path | None) -> dict:
    """One fresh eval run: its wall time, the CPU time of the whole process tree (parent and
    workers: getrusage of waited-for children) and its rows."""
    shutil.rmtree(out, ignore_errors=True)
    env = dict(os.environ)
    if code is not None:
        env["PYTHONPATH"] = f"{code / 'shared'}{os.pathsep}{code}"
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    with open(out / "episodes.jsonl") as f:
        rows = [json.loads(line) for line in f if line.strip()]
    return {"wall_s": wall, "cpu_s": cpu, "rows": rows}


def per_step_ms(rows: list[dict], key: str) -> float | None:
    """Summed per-episode ``wall_s`` or ``cpu_s`` over summed steps (None: rows without it)."""
    if any(r.get(key) is None for r in rows):
        return None
    return 1000.0 * sum(r[key] for r in rows) / max(1, sum(r["steps"] for r in rows))


def load() -> str:
    return " ".join(f"{x:.1f}" for x in os.getloadavg())


def timed(args) -> None:
    for label, code in args.codes:
        out = args.work / f"timed_{label}"
        print(f"timed run [{label}]: {args.episodes} LROGNav episodes, gt labels, 2 workers")
        print(f"  load average before {load()}")
        run = run_eval(eval_cmd(args.episodes_dir, args.episodes, 2, out, "gt"), out, code)
        rows, wall, cpu = run["rows"], run["wall_s"], run["cpu_s"]
        n, steps = len(rows), sum(r["steps"] for r in rows)
        sr = 100.0 * sum(r["success"] for r in rows) / max(1, n)
        print(f"  load average after {load()}")
        print(f"  {n} episodes, {steps} steps ({steps / n:.0f} per episode), SR {sr:.1f} %")
        print(f"  wall {wall:.1f} s   {wall / n:.2f} s/episode   {steps / wall:.1f} steps/s")
        print(f"  projection for 1,000 episodes (wall): {wall / n * 1000 / 60:.1f} min")
        # A 2-core machine running nothing else does this CPU work in cpu / 2 seconds at best;
        # on a shared machine that is what the run would take alone.
        alone = cpu / 2.0
        print(
            f"  CPU of the process tree {cpu:.1f} s; alone on 2 cores >= {alone:.1f} s: "
            f"1,000 episodes in >= {alone / n * 1000 / 60:.1f} min"
        )
        for key in ("wall_s", "cpu_s"):
            ms = per_step_ms(rows, key)
            if ms is not None:
                print(f"  per step in a worker, rows' {key}: {ms:.1f} ms")


def ratio(args) -> None:
    n = args.ratio_episodes
    for label, code in args.codes:
        per: dict[str, dict] = {}
        for perception in ("rednet", "gt"):
            out = args.work / f"ratio_{label}_{perception}"
            run = run_eval(eval_cmd(args.episodes_dir, n, 2, out, perception), out, code)
            rows = run["rows"]
            per[perception] = {
                "steps": sum(r["steps"] for r in rows),
                "wall": per_step_ms(rows, "wall_s"),
                "cpu": per_step_ms(rows, "cpu_s"),
            }
        print(f"rednet vs gt [{label}]: {n} episodes each, 2 workers, same episodes")
        for k in ("gt", "rednet"):
            p = per[k]
            cpu = "" if p["cpu"] is None else f", CPU {p['cpu']:.1f} ms"
            print(f"  {k:7s} {p['steps']:6d} steps   per step: wall {p['wall']:.1f} ms{cpu}")
        print(
            f"  ratio rednet / gt per step (wall): {per['rednet']['wall'] / per['gt']['wall']:.2f}"
        )
        if per["gt"]["cpu"] is not None:
            print(
                f"  ratio rednet / gt per step (CPU): {per['rednet']['cpu'] / per['gt']['cpu']:.2f}"
            )
        print("  (target <= 1.5)")


def components(raw: Path) -> tuple[collections.Counter, int]:
    """py-spy raw (collapsed) stacks -> samples per component."""
    counts: collections.Counter = collections.Counter()
    total = 0
    for line in raw.read_text().splitlines():
        stack, _, n_text = line.rpartition(" ")
        if not stack or "_EpisodeRunner.run" not in stack:
            continue  # the parent's and helper threads' samples: not episode work
        n = int(n_text)
        total += n
        for frame in reversed(stack.split(";")):
            hit = next((name for pat, name in COMPONENTS if pat in frame), None)
            if hit:
                counts[hit] += n
                break
        else:
            counts["other"] += n
    return counts, total


def profile(args) -> None:
    out = args.work / "profile"
    raw = args.work / "profile.txt"
    cmd = [str(BIN / "py-spy"), "record", "-r", "50", "--subprocesses", "--format", "raw"]
    cmd += ["-o", str(raw), "--"]
    cmd += eval_cmd(args.episodes_dir, args.profile_episodes, 2, out, args.profile_perception)
    shutil.rmtree(out, ignore_errors=True)
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    counts, total = components(raw)
    with open(out / "episodes.jsonl") as f:
        steps = sum(json.loads(line)["steps"] for line in f if line.strip())
    print(
        f"where the time goes: {args.profile_episodes} episodes ({steps} steps), "
        f"{args.profile_perception} labels, 2 workers, py-spy at 50 Hz, {total} samples"
    )
    for name, n in counts.most_common():
        print(f"  {100.0 * n / max(1, total):5.1f} %  {name}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--episodes", type=int, default=100, help="episodes of the timed run")
    p.add_argument("--ratio-episodes", type=int, default=10, help="episodes per perception")
    p.add_argument("--profile-episodes", type=int, default=10)
    p.add_argument("--profile-perception", default="gt", choices=("gt", "rednet"))
    p.add_argument("--episodes-dir", type=Path, default=None, help="default WORK/episodes")
    p.add_argument("--work", type=Path, default=Path("/tmp/lrognav_eval_throughput"))
    p.add_argument("--skip", default="", help="comma-separated: timed, ratio, profile")
    p.add_argument(
        "--baseline",
        type=Path,
        default=None,
        help="another checkout (its shared/ and root go on PYTHONPATH): the timed and ratio "
        "parts run its code first, then this environment's, under the same load",
    )
    args = p.parse_args()
    if args.episodes <= 0 or args.ratio_episodes <= 0 or args.profile_episodes <= 0:
        p.error("episode counts must be positive")
    skip = {s for s in args.skip.split(",") if s}
    unknown = skip - {"timed", "ratio", "profile"}
    if unknown:
        p.error(f"--skip: unknown part(s) {', '.join(sorted(unknown))}")
    args.work.mkdir(parents=True, exist_ok=True)
    args.codes = [("current", None)]
    if args.baseline is not None:
        args.codes.insert(0, ("baseline", args.baseline))
    if args.episodes_dir is None:
        args.episodes_dir = args.work / "episodes"
        per_house = -(-max(args.episodes, args.ratio_episodes) // len(HOUSES))
        ensure_episodes(args.episodes_dir, per_house)
    print(f"episodes: {args.episodes_dir} (training floors {', '.join(HOUSES)})")
    commit = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=False
    ).stdout.strip()
    print(f"commit {commit or '?'}; {os.cpu_count()} CPUs; {time.strftime('%Y-%m-%d %H:%M')}")
    for part, fn in (("profile", profile), ("timed", timed), ("ratio", ratio)):
        if part not in skip:
            fn(args)
            sys.stdout.flush()


if __name__ == "__main__":
    main()
