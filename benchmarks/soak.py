"""Soak: many episodes through the distributed stack under ``lrognav up --restart``, with the
resident memory of every service sampled after each episode.

Prints, per service, the resident set after the warm-up episodes and the largest one after
them (growth in %), the episodes that got stuck (no end within the timeout) or that a service
restart interrupted, and SR / SPL over the run. Rows and samples go to ``--out`` as they come
(``soak.jsonl``), so a long soak can be read while it runs.

    python benchmarks/soak.py --episodes 200 --out runs/soak

Exits 1 when an episode got stuck or a service grew by more than ``--max-growth-pct`` over its
size after the warm-up (``tests/test_soak.py``, marked slow, runs a short soak this way).
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import time
from dataclasses import asdict
from pathlib import Path


def _rss_mb(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except (FileNotFoundError, ProcessLookupError):
        return None
    return None


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--warmup", type=int, default=20, help="episodes before the memory baseline")
    ap.add_argument("--max-steps", type=int, default=500)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--timeout-s", type=float, default=300.0, help="an episode longer is stuck")
    ap.add_argument("--out", type=Path, default=Path("runs/soak"))
    ap.add_argument(
        "--max-growth-pct", type=float, default=10.0, help="a service growing more fails the soak"
    )
    args = ap.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")
    from lrognav.evaluation import EvalConfig, procedural_jobs
    from lrognav.tools.eval_distributed import evaluate_distributed
    from lrognav.transport.service import fetch_stats

    args.out.mkdir(parents=True, exist_ok=True)
    log = open(args.out / "soak.jsonl", "a")  # noqa: SIM115 - closed below
    cfg = EvalConfig(method="fbe", max_steps=args.max_steps, seed=args.seed, failure_pictures=False)
    jobs = procedural_jobs(args.episodes, args.seed, per_house=5)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        listen = f"tcp/127.0.0.1:{s.getsockname()[1]}"
    rows, samples = [], []
    t0 = time.monotonic()

    def take(new) -> None:
        rows.extend(new)

    def sample(bus, row) -> None:
        rss = {st.service: (st.pid, _rss_mb(st.pid)) for st in fetch_stats(bus, bus.robot)}
        samples.append(rss)
        log.write(
            json.dumps(
                {
                    "episode": len(rows),
                    "row": asdict(row) | {"actions": len(row.actions)},
                    "rss_mb": rss,
                }
            )
            + "\n"
        )
        log.flush()
        if len(rows) % 10 == 0:
            sr = sum(r.success for r in rows) / len(rows)
            print(
                f"[soak] {len(rows)} episodes, {time.monotonic() - t0:.0f} s, SR {sr:.2f}, rss { ({k: round(v[1] or 0) for k, v in rss.items()}) }",
                flush=True,
            )

    stuck = None
    try:
        evaluate_distributed(
            jobs,
            cfg,
            take,
            listen=listen,
            restart=True,
            episode_timeout_s=args.timeout_s,
            after_episode=sample,
        )
    except RuntimeError as exc:  # an episode that did not end: the soak's failure
        stuck = str(exc)
    finally:
        log.close()
    n = len(rows)
    print(
        f"\nsoak: {n}/{args.episodes} episodes in {time.monotonic() - t0:.0f} s through the distributed stack (--restart)"
    )
    if n:
        print(
            f"SR {100 * sum(r.success for r in rows) / n:.1f}  SPL {100 * sum(r.spl for r in rows) / n:.1f}"
        )
    print(f"stuck: {stuck or 'none'}")
    failed = stuck is not None
    if len(samples) > args.warmup:
        base, after = samples[args.warmup - 1], samples[args.warmup :]
        mid = samples[args.warmup + (len(samples) - args.warmup) // 2 - 1]
        print(
            f"\nresident memory, MB: after episode {args.warmup} -> at episode "
            f"{samples.index(mid) + 1} -> at the end ({len(samples)}) -> largest after "
            f"{args.warmup} (growth)"
        )
        for svc, (pid, mb) in sorted(base.items()):
            later = [s[svc][1] for s in after if svc in s and s[svc][1] is not None]
            pids = {s[svc][0] for s in after if svc in s}
            if mb and later:
                peak = max(later)
                growth = 100 * (peak - mb) / mb
                note = "" if pids == {pid} else f"  (restarted: pids {sorted(pids)})"
                over = growth > args.max_growth_pct
                failed |= over
                print(
                    f"  {svc:<15} {mb:7.1f} -> {mid.get(svc, (0, 0))[1] or 0:7.1f} -> "
                    f"{later[-1]:7.1f} -> {peak:7.1f}  ({growth:+.1f} %)"
                    f"{'  OVER ' + str(args.max_growth_pct) + ' %' if over else ''}{note}"
                )
    raise SystemExit(1 if failed else 0)


if __name__ == "__main__":
    main()
