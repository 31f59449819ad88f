"""Training-data generation speed: samples per second with one worker and with two.

For procedural houses (and the 25 Gibson training floors when ``LROGNAV_DATA_DIR`` is set), the
houses are prepared first (complete maps and FMM distances into a cache, not timed), then the
same build runs into fresh folders with ``--workers 1`` and ``--workers 2``: generation,
compression and writing, timed end to end by :func:`lrognav.learning.dataset.build_dataset`. A per-stage
breakdown of one worker's time per sample follows (start/goal, FMM path, crop + labels +
modalities, record encoding). Target on the 2-core development machine: 10 samples/s.
The machine is shared, so a control run first times the same generation loop in one process and
in two independent processes at once: when that pair is not ~2x faster, neither is a 2-worker
build, and the load average printed with every run says why.

Run: .venv/bin/python benchmarks/dataset.py [--samples N] [--procedural A-B] [--no-gibson]
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np


def stage_times(specs: list[str], paths, cache: Path, n: int) -> dict[str, float]:
    import cv2

    from lrognav.knowledge.o2r import load_authors_gibson
    from lrognav.learning.config import DatasetConfig
    from lrognav.learning.dataset import load_spec_maps
    from lrognav.learning.paths import choose_start_goal, fmm_path
    from lrognav.learning.sample import make_sample, sample_rng
    from lrognav.learning.storage import encode_sample

    cv2.setNumThreads(1)
    cfg = DatasetConfig()
    score = load_authors_gibson().score
    all_maps = [load_spec_maps(s, cfg, paths, cache) for s in specs]
    times: dict[str, list[float]] = {
        "start_goal": [],
        "fmm_path": [],
        "crop_labels": [],
        "encode": [],
    }
    for i in range(n):
        maps = all_maps[i % len(all_maps)]
        rng = sample_rng(0, maps.name, i)
        t0 = time.perf_counter()
        start, goal = choose_start_goal(maps, rng, cfg)
        t1 = time.perf_counter()
        path = fmm_path(maps, start, goal, cfg)
        t2 = time.perf_counter()
        centre = path[int(rng.integers(len(path)))]
        sample = make_sample(
            maps, path, tuple(centre), float(rng.uniform(-math.pi, math.pi)), score, cfg
        )
        t3 = time.perf_counter()
        encode_sample(sample)
        t4 = time.perf_counter()
        for key, dt in zip(times, (t1 - t0, t2 - t1, t3 - t2, t4 - t3), strict=True):
            dt_ms = dt * 1e3
            times[key].append(dt_ms)
    return {k: statistics.mean(v) for k, v in times.items()}


def _generate(n: int) -> float:
    """Wall seconds to generate ``n`` samples of procedural house 0 (no storage)."""
    import cv2

    from lrognav.knowledge.o2r import load_authors_gibson
    from lrognav.learning.complete import house_maps
    from lrognav.learning.config import DatasetConfig
    from lrognav.learning.sample import generate_sample
    from lrognav.world.procedural import generate_house

    cv2.setNumThreads(1)
    cfg = DatasetConfig()
    score = load_authors_gibson().score
    maps = house_maps(generate_house(0), cfg)
    t = time.perf_counter()
    for i in range(n):
        generate_sample(maps, score, cfg, seed=0, sample_index=i)
    return time.perf_counter() - t


def scaling_control(n: int) -> None:
    """Two independent processes doing the same work: what two cores give here at all."""
    import multiprocessing as mp

    with mp.get_context("spawn").Pool(2) as pool:
        one = pool.apply(_generate, (n,))
        both = pool.map(_generate, [n, n])
    rate_one = n / one
    rate_two = 2 * n / max(both)
    print(
        f"control: the same generation loop in 1 process {rate_one:.1f} samples/s, in 2 "
        f"independent processes at once {rate_two:.1f} samples/s ({rate_two / rate_one:.2f}x; "
        f"load average {os.getloadavg()[0]:.2f})"
    )


def run(label: str, specs: list[str], n: int, paths) -> None:
    from lrognav.learning.dataset import build_dataset

    with tempfile.TemporaryDirectory(prefix="lrognav-bench-") as tmp:
        cache = Path(tmp) / "cache"
        t = time.perf_counter()
        prep = build_dataset(
            Path(tmp) / "warm", specs, len(specs), cache_dir=cache, paths=paths, progress=False
        )
        print(
            f"{label}: {len(prep.houses)} houses prepared (maps + FMM distances) in "
            f"{time.perf_counter() - t:.1f} s"
        )
        rates = {}
        for workers in (1, 2):
            # The machine is shared: the load before a run says how much of it the run had.
            load_1min = os.getloadavg()[0]
            result = build_dataset(
                Path(tmp) / f"w{workers}",
                specs,
                n,
                seed=1,
                workers=workers,
                cache_dir=cache,
                paths=paths,
                progress=False,
            )
            rates[workers] = result.samples_per_second
            per_sample_kb = result.bytes / result.n_samples / 1e3
            print(
                f"{label}: workers={workers}: {result.n_samples} samples in "
                f"{result.sample_seconds:.2f} s "
                f"= {rates[workers]:.1f} samples/s ({rates[workers] / workers:.1f} per core), "
                f"{per_sample_kb:.0f} kB/sample (load average before: {load_1min:.2f})"
            )
        stages = stage_times(specs, paths, cache, min(n, 100))
        total = sum(stages.values())
        print(
            f"{label}: one worker, ms/sample: "
            + ", ".join(f"{k} {v:.1f}" for k, v in stages.items())
            + f"; total {total:.1f} ms = {1e3 / total:.1f} samples/s (without file writing)"
        )
        print(f"{label}: 2-worker speed-up {rates[2] / rates[1]:.2f}x")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--samples", type=int, default=300, help="samples per build (default 300)")
    parser.add_argument(
        "--procedural", default="0-9", metavar="A-B", help="procedural seeds (default 0-9)"
    )
    parser.add_argument("--no-gibson", action="store_true", help="skip the Gibson floors")
    args = parser.parse_args()
    from lrognav.learning.dataset import HousePaths, expand_house_specs

    print(f"machine: {os.cpu_count()} CPUs, numpy {np.__version__}")
    scaling_control(150)
    run(
        "procedural",
        expand_house_specs([f"procedural:{args.procedural}"]),
        args.samples,
        HousePaths(),
    )
    data_dir = os.environ.get("LROGNAV_DATA_DIR")
    if data_dir and not args.no_gibson:
        paths = HousePaths(data_dir=Path(data_dir))
        run("gibson-train", expand_house_specs(["gibson-train"], paths), args.samples, paths)
    elif not args.no_gibson:
        print("gibson-train: skipped (set LROGNAV_DATA_DIR to the research data)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
