"""Semantic-map update time: SemanticMapper.update at 160x120 and 640x480 on 480² and 960² maps.

Frames are real renders (MuJoCo, ground-truth labels) of procedural house 0 from its navigable
lattice, 12 headings per position, rendered once up front so only the mapper is timed. Each
round resets the map and fuses every frame in order, so the timed updates see a map that is
filling up as it does in an episode. Prints median and p90 per update, and model_input() per map
size (the PONI network input the goal predictor builds every step).

Run: .venv/bin/python benchmarks/mapping.py [--rounds N] [--positions N] [--seed S]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import numpy as np

# The renderer picks its GL backend at the first mujoco import; headless machines need EGL.
os.environ.setdefault("MUJOCO_GL", "egl")

from lrognav.mapping import MapperConfig, SemanticMapper, model_input
from lrognav.world.procedural import generate_house
from lrognav.world.render import Renderer

RESOLUTIONS = [(160, 120), (640, 480)]
MAP_SIZES = [480, 960]


def frames(seed: int, n_positions: int, width: int, height: int) -> list[tuple]:
    house = generate_house(seed)
    rows, cols = np.nonzero(house.navigable)
    rng = np.random.default_rng(seed)
    picks = rng.choice(rows.size, size=n_positions, replace=False)
    out = []
    with Renderer(house, width=width, height=height, hfov_deg=79.0, camera_height_m=0.88) as r:
        for i in picks:
            x, y = house.cell_to_world(rows[i], cols[i])
            for k in range(12):
                yaw = k * np.pi / 6
                f = r.render(x, y, yaw)
                out.append((f.depth_m, f.labels, x, y, yaw))
    return out


def time_updates(map_size: int, data: list[tuple], rounds: int) -> list[float]:
    mapper = SemanticMapper(MapperConfig(map_size_cells=map_size))
    x0, y0 = data[0][2], data[0][3]
    times = []
    for _ in range(rounds):
        mapper.reset(x0, y0)
        for depth, labels, x, y, yaw in data:
            t = time.perf_counter()
            mapper.update(depth, labels, x, y, yaw)
            times.append(time.perf_counter() - t)
    return times


def time_model_input(map_size: int, repeats: int = 30) -> list[float]:
    semantic = np.zeros((20, map_size, map_size), np.float32)
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        model_input(semantic)
        times.append(time.perf_counter() - t)
    return times


def summary(times: list[float]) -> str:
    ms = np.asarray(times) * 1e3
    return f"median {statistics.median(ms):6.2f} ms  p90 {np.percentile(ms, 90):6.2f} ms"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5, help="map resets per configuration")
    parser.add_argument("--positions", type=int, default=4, help="positions (x 12 headings)")
    parser.add_argument("--seed", type=int, default=0, help="procedural house seed")
    args = parser.parse_args()

    print(f"procedural house {args.seed}, {args.positions} positions x 12 headings per round")
    for width, height in RESOLUTIONS:
        data = frames(args.seed, args.positions, width, height)
        for size in MAP_SIZES:
            times = time_updates(size, data, args.rounds)
            print(
                f"update  {width:4d}x{height:<4d} map {size:4d}x{size:<4d}: {summary(times)}"
                f"  ({len(times)} updates)"
            )
    for size in MAP_SIZES:
        print(f"model_input          map {size:4d}x{size:<4d}: {summary(time_model_input(size))}")


if __name__ == "__main__":
    main()
