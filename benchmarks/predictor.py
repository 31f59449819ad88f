"""Goal-predictor benchmark: torch eager vs onnxruntime per config, and the agent step with it.

1. For each config (default tiny, poni, base) at its own input size, one forward pass of batch 1
   in torch eager and in onnxruntime (the same weights, exported here), both with ``--threads``
   intra-op threads (default 1: on a machine whose cores are busy, two torch threads are several
   times slower than one), ``--reps`` timed runs after two warm-ups, eager and onnxruntime taking
   turns within each rep; prints the medians and the ratio eager / onnxruntime (target: >= 1.5x).
2. The in-process agent step with a goal decided every step by the ``lrognav`` backend (tiny
   model): the simulator, gt perception, the mapper, the goal stage and the planner on
   procedural episodes; prints steps/s (target: >= 10) and the goal stage's share.

Weights are random unless ``--model`` names a trained ONNX file (timings do not depend on
them). Needs the ``train`` extra (torch, onnx) for part 1.

    python benchmarks/predictor.py [--configs tiny poni base] [--reps 10] [--steps 150]
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np


def _example_feed(spec, rng):
    from lrognav.inference.inputs import INPUT_NAMES, ModelInputs

    s = spec.input_size_cells
    inputs = ModelInputs(
        map=(rng.random((17, s, s)) > 0.9).astype(np.float32),
        room_index=np.array([1, 4, 19], np.int64),
        room_weight=np.array([0.6, 0.3, 0.1], np.float32),
        llm_room_index=np.array([1, 2, 11], np.int64),
        llm_room_weight=np.array([0.85, 0.5, -0.6], np.float32),
        target_index=np.asarray(3, np.int64),
        distance=np.where(rng.random(15) > 0.5, rng.random(15), -1).astype(np.float32),
        direction=rng.standard_normal((15, 2)).astype(np.float32),
    )
    return inputs.feed(INPUT_NAMES)


def _paired_median_ms(fns: list, reps: int) -> list[float]:
    """Median ms of each of ``fns``, timed in turn within every rep: on a shared machine the
    load drifts over seconds, and timing one after the other would put the drift in the ratio."""
    for _ in range(2):
        for fn in fns:
            fn()
    times: list[list[float]] = [[] for _ in fns]
    for _ in range(reps):
        for fn, t in zip(fns, times, strict=True):
            t0 = time.perf_counter()
            fn()
            t.append(time.perf_counter() - t0)
    return [1e3 * statistics.median(t) for t in times]


def eager_vs_onnxruntime(configs: list[str], reps: int, threads: int) -> None:
    import onnxruntime as ort
    import torch

    from lrognav.inference.inputs import InputSpec
    from lrognav.models import build_model
    from lrognav.models.config import model_config
    from lrognav.training.export import export_goal_predictor

    torch.set_num_threads(threads)
    rng = np.random.default_rng(0)
    print(f"## torch eager vs onnxruntime, batch 1, {threads} threads, median of {reps}")
    print("| config | input | params | torch eager ms | onnxruntime ms | eager / ort |")
    print("|---|---|---|---|---|---|")
    for name in configs:
        config = model_config(name)
        model = build_model(config).eval()
        spec = InputSpec(input_size_cells=config.input_size_cells)
        feed = _example_feed(spec, rng)
        tensors = {k: torch.from_numpy(v) for k, v in feed.items()}
        params = sum(p.numel() for p in model.parameters())

        def eager(model=model, tensors=tensors) -> None:
            with torch.inference_mode():
                model(**tensors)

        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / f"{name}.onnx"
            export_goal_predictor(model, path, tensors)
            options = ort.SessionOptions()
            options.intra_op_num_threads = threads
            options.inter_op_num_threads = 1
            session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
            declared = [i.name for i in session.get_inputs()]
            ort_feed = {k: feed[k] for k in declared}
            eager_ms, ort_ms = _paired_median_ms(
                [eager, lambda s=session, f=ort_feed: s.run(None, f)], reps
            )
        print(
            f"| {name} | {config.input_size_cells}^2 | {params / 1e6:.1f} M | {eager_ms:.1f} | "
            f"{ort_ms:.1f} | {eager_ms / ort_ms:.2f}x |",
            flush=True,
        )


def agent_steps(model_path: str | None, steps: int, seed: int, threads: int) -> None:
    from lrognav.agent import AgentConfig, ObjectNavAgent
    from lrognav.evaluation import job_episodes, procedural_jobs
    from lrognav.world.simulator import Simulator, SimulatorConfig

    policy_settings = {"model_path": model_path} if model_path else {}
    times = {"total": [], "goal": []}
    done_steps = 0
    with Simulator(SimulatorConfig(width=160, height=120, max_steps=500, seed=seed)) as sim:
        house_seed = seed
        while done_steps < steps:
            house, episodes = job_episodes(procedural_jobs(2, house_seed, 2)[0])
            house_seed += 1
            for ep in episodes:
                obs = sim.reset(house, ep)
                agent = ObjectNavAgent(
                    AgentConfig(
                        method="lrognav",
                        seed=seed,
                        policy_settings={**policy_settings, "threads": threads},
                    )
                )
                agent.reset(ep.goal_category, episode_seed=0)
                select = agent.policy.select

                def timed_select(*a, _select=select, **k):
                    t0 = time.perf_counter()
                    try:
                        return _select(*a, **k)
                    finally:
                        times["goal"].append(time.perf_counter() - t0)

                agent.policy.select = timed_select
                while not obs.done and done_steps < steps:
                    frame = sim.frame(obs)
                    t0 = time.perf_counter()
                    action = agent.act(frame).action
                    times["total"].append(time.perf_counter() - t0)
                    obs = sim.step(action)
                    done_steps += 1
                fallback = getattr(agent.policy, "fallback_reason", None)
                if fallback:
                    raise SystemExit(f"the lrognav backend fell back to frontiers: {fallback}")
    total = statistics.mean(times["total"])
    goal = statistics.mean(times["goal"])
    print(
        f"\n## agent step, lrognav tiny, a goal every step ({done_steps} steps, sim excluded)\n"
        f"agent step {1e3 * total:.1f} ms = {1 / total:.1f} steps/s; goal stage {1e3 * goal:.1f} "
        f"ms ({goal / total:.0%} of the step)"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--configs", nargs="+", default=["tiny", "poni", "base"])
    parser.add_argument("--reps", type=int, default=10)
    parser.add_argument(
        "--threads", type=int, default=1, help="intra-op threads of both (default 1: see doc)"
    )
    parser.add_argument("--steps", type=int, default=150, help="agent steps (0: skip part 2)")
    parser.add_argument("--model", default=None, help="trained tiny ONNX file for part 2")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")
    print(f"machine: {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f}")
    if args.configs:
        eager_vs_onnxruntime(args.configs, args.reps, args.threads)
    if args.steps > 0:
        agent_steps(args.model, args.steps, args.seed, args.threads)


if __name__ == "__main__":
    main()
