"""Simulator benchmarks: rendering (frames per second and where the time goes), then the whole
step (action in, frame out) in process and through the sim service over Zenoh.

Render part:

For each house (``procedural:SEED`` by default; ``gibson:NAME`` with ``LROGNAV_DATA_DIR`` set)
and image size (160x120, what SemExp consumes, and 640x480, the Habitat sensor), renders frames
at poses drawn in the agent's free space (0.18 m radius, seeded) and reports, as medians over
the timed frames (after a warm-up):
- full set (RGB + depth + labels, two passes) and RGB + depth alone (one pass), ms and frames/s;
- the split: scene update, colour+depth pass (render + read-back), depth linearisation and
  flips, segmentation pass, label lookup;
- scene size (geoms, triangles, merged boxes) and renderer start-up time.

Run: MUJOCO_GL=egl .venv/bin/python benchmarks/sim.py [--house SPEC ...] [--frames N] [--json]
(MUJOCO_GL defaults to egl here.)
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

SIZES: tuple[tuple[int, int], ...] = ((160, 120), (640, 480))
STAGES = (
    "scene",
    "color_depth_pass",
    "color_depth_post",
    "segmentation_pass",
    "segmentation_post",
)


@dataclass
class RenderResult:
    house: str
    width: int
    height: int
    geoms: int
    triangles: int
    wall_boxes: int
    object_boxes: int
    startup_ms: float
    full_ms: float
    full_p90_ms: float
    full_fps: float
    rgbd_ms: float
    rgbd_fps: float
    split_ms: dict[str, float]


def load_houses(specs: list[str]):
    from lrognav.cli.house_args import DATA_DIR_ENV
    from lrognav.world.sources import load_house

    data_dir = os.environ.get(DATA_DIR_ENV)
    return [load_house(spec, data_dir=Path(data_dir) if data_dir else None) for spec in specs]


def sample_poses(house, n: int, seed: int = 0) -> list[tuple[float, float, float]]:
    """``n`` poses in the free space of a 0.18 m agent, uniform yaw."""
    from lrognav.world.procedural import agent_free_space

    free = np.argwhere(agent_free_space(house.navigable, house.resolution_m, 0.18))
    if len(free) == 0:
        free = np.argwhere(house.navigable)
    rng = np.random.default_rng(seed)
    poses = []
    for row, col in free[rng.integers(0, len(free), n)]:
        x, y = house.cell_to_world(int(row), int(col))
        poses.append((x, y, float(rng.uniform(-np.pi, np.pi))))
    return poses


def bench_render(
    house,
    width: int,
    height: int,
    n_frames: int,
    warmup: int = 5,
    seed: int = 0,
) -> RenderResult:
    """Time full frames and RGB + depth frames of one house at one size."""
    from lrognav.world.render import Renderer

    poses = sample_poses(house, warmup + n_frames, seed)
    t0 = time.perf_counter()
    renderer = Renderer(house, width=width, height=height)
    startup_ms = (time.perf_counter() - t0) * 1e3
    with renderer:
        for pose in poses[:warmup]:
            renderer.render(*pose)
        full, split = [], {k: [] for k in STAGES}
        for pose in poses[warmup:]:
            t = time.perf_counter()
            renderer.render(*pose)
            full.append((time.perf_counter() - t) * 1e3)
            for k in STAGES:
                split[k].append(renderer.last_timings_ms[k])
        rgbd = []
        for pose in poses[warmup:]:
            t = time.perf_counter()
            renderer.render(*pose, labels=False)
            rgbd.append((time.perf_counter() - t) * 1e3)
        scene = renderer.scene
        full_ms, rgbd_ms = statistics.median(full), statistics.median(rgbd)
        return RenderResult(
            house=house.name,
            width=width,
            height=height,
            geoms=int(renderer.model.ngeom),
            triangles=scene.n_triangles,
            wall_boxes=scene.n_wall_boxes,
            object_boxes=scene.n_object_boxes,
            startup_ms=startup_ms,
            full_ms=full_ms,
            full_p90_ms=float(np.percentile(full, 90)),
            full_fps=1e3 / full_ms,
            rgbd_ms=rgbd_ms,
            rgbd_fps=1e3 / rgbd_ms,
            split_ms={k: statistics.median(v) for k, v in split.items()},
        )


def render_section(specs: list[str], n_frames: int, seed: int) -> list[RenderResult]:
    results = []
    for house in load_houses(specs):
        for width, height in SIZES:
            results.append(bench_render(house, width, height, n_frames, seed=seed))
    return results


def print_render(results: list[RenderResult]) -> None:
    backend = os.environ.get("MUJOCO_GL")
    print(f"render: MuJoCo offscreen (MUJOCO_GL={backend}), median of timed frames")
    header = (
        f"{'house':<16} {'size':>8} {'geoms':>5} {'tris':>6} {'start':>7} "
        f"{'full ms':>8} {'p90':>6} {'fps':>6} {'rgbd ms':>8} {'fps':>6} | "
        + " ".join(f"{k:>8}" for k in ("scene", "col+dep", "dep post", "seg", "seg post"))
    )
    print(header)
    print("-" * len(header))
    for r in results:
        split = " ".join(f"{r.split_ms[k]:8.2f}" for k in STAGES)
        print(
            f"{r.house:<16} {r.width:>4}x{r.height:<3} {r.geoms:>5} {r.triangles:>6} "
            f"{r.startup_ms:6.0f}ms {r.full_ms:8.2f} {r.full_p90_ms:6.2f} {r.full_fps:6.1f} "
            f"{r.rgbd_ms:8.2f} {r.rgbd_fps:6.1f} | {split}"
        )


# ---- step part: the whole simulator step, in process and through the sim service ----------

STEP_SCRIPT = (1, 1, 2, 1, 3, 1, 1, 2)  # forward-heavy, like an exploring agent


def bench_step_in_process(spec: str, width: int, height: int, n_steps: int) -> dict:
    from lrognav.world.episodes import sample_episodes
    from lrognav.world.simulator import Simulator, SimulatorConfig
    from lrognav.world.sources import load_house

    house = load_house(spec, data_dir=_data_dir())
    episodes = sample_episodes(house, 4, seed=0)
    times = []
    with Simulator(SimulatorConfig(width=width, height=height, max_steps=10_000)) as sim:
        sim.reset(house, episodes[0])
        for i in range(n_steps):
            t0 = time.perf_counter()
            sim.step(STEP_SCRIPT[i % len(STEP_SCRIPT)])
            times.append(time.perf_counter() - t0)
    return {
        "median_ms": 1e3 * statistics.median(times),
        "p90_ms": 1e3 * float(np.percentile(times, 90)),
    }


def bench_step_service(spec: str, width: int, height: int, n_steps: int) -> dict:
    """Lock-step round trip: action published -> next frame (RGB-D) decoded by this client."""
    import socket
    import subprocess
    import sys
    import threading

    from lrognav import messages as m
    from lrognav.config import BusConfig
    from lrognav.topics import alive_key, alive_pattern, topic
    from lrognav.transport.bus import Bus
    from lrognav.transport.router import host_router

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    endpoint = f"tcp/127.0.0.1:{port}"
    cfg = BusConfig(connect=(endpoint,), compression=False)
    env = {**os.environ, **cfg.to_env(), "LROGNAV_SIM_MAX_STEPS": str(n_steps + 10)}
    with host_router((endpoint,)):
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "services.sim",
                "--house",
                spec,
                "--width",
                str(width),
                "--height",
                str(height),
            ],
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        try:
            with Bus(cfg) as bus:
                deadline = time.monotonic() + 60
                while alive_key("robot0", "sim") not in bus.alive(alive_pattern()):
                    if time.monotonic() > deadline:
                        raise RuntimeError("sim service did not come up")
                    time.sleep(0.1)
                frames: dict[int, float] = {}
                cond = threading.Condition()

                def on_frame(msg, _raw) -> None:
                    with cond:
                        frames.setdefault(msg.seq, time.perf_counter())
                        cond.notify_all()

                bus.subscribe(topic("sensor/rgbd"), on_frame)
                pub = bus.publisher(topic("cmd/action"))
                pub.wait_for_subscribers(10.0)
                times = []
                for seq in range(n_steps):
                    with cond:
                        cond.wait_for(lambda: seq in frames, 30)  # noqa: B023
                    t0 = time.perf_counter()
                    pub.put(m.ActionCommand(seq=seq, action=STEP_SCRIPT[seq % len(STEP_SCRIPT)]))
                    with cond:
                        cond.wait_for(lambda: seq + 1 in frames, 30)  # noqa: B023
                    times.append(frames[seq + 1] - t0)
        finally:
            proc.terminate()
            proc.wait(15)
    return {
        "median_ms": 1e3 * statistics.median(times),
        "p90_ms": 1e3 * float(np.percentile(times, 90)),
    }


def _data_dir():
    env = os.environ.get("LROGNAV_DATA_DIR")
    return Path(env) if env else None


def step_section(spec: str, n_steps: int) -> list[dict]:
    rows = []
    for width, height in SIZES:
        inproc = bench_step_in_process(spec, width, height, n_steps)
        service = bench_step_service(spec, width, height, n_steps)
        rows.append(
            {"house": spec, "size": f"{width}x{height}", "in_process": inproc, "service": service}
        )
    return rows


def print_steps(rows: list[dict]) -> None:
    print("\nsimulator step (action -> RGB + depth + labels), lock-step")
    print(
        f"{'house':<16} {'size':<8} {'in-process ms':>14} {'p90':>7} {'steps/s':>8} {'service ms':>11} {'p90':>7} {'steps/s':>8} {'service/in-proc':>16}"
    )
    for r in rows:
        a, b = r["in_process"], r["service"]
        print(
            f"{r['house']:<16} {r['size']:<8} {a['median_ms']:>14.2f} {a['p90_ms']:>7.2f} {1e3 / a['median_ms']:>8.1f} "
            f"{b['median_ms']:>11.2f} {b['p90_ms']:>7.2f} {1e3 / b['median_ms']:>8.1f} {b['median_ms'] / a['median_ms']:>16.2f}"
        )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--house",
        action="append",
        default=None,
        metavar="SPEC",
        help="procedural:SEED or gibson:NAME, repeatable (default procedural:1 procedural:2)",
    )
    parser.add_argument("--frames", type=int, default=60, help="timed frames per size")
    parser.add_argument("--seed", type=int, default=0, help="pose seed")
    parser.add_argument("--json", type=Path, default=None, help="also write results as JSON")
    parser.add_argument("--steps", type=int, default=100, help="timed simulator steps per size")
    parser.add_argument("--no-steps", action="store_true", help="render part only")
    args = parser.parse_args(argv)
    os.environ.setdefault("MUJOCO_GL", "egl")
    specs = args.house or ["procedural:1", "procedural:2"]
    results = render_section(specs, args.frames, args.seed)
    print_render(results)
    steps = [] if args.no_steps else step_section(specs[0], args.steps)
    if steps:
        print_steps(steps)
    if args.json is not None:
        args.json.write_text(
            json.dumps({"render": [asdict(r) for r in results], "steps": steps}, indent=2)
        )
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
