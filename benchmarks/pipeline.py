"""Pipeline benchmark: the time of one agent step, in process and through the services.

The same episodes (procedural houses, FBE, 160x120 frames) run twice in one invocation:
1. in process: the simulator step (render + motion), perception (gt), the map update, the goal
   policy and the planner, each timed;
2. distributed: the five services over Zenoh (client -> Python router -> client, shared memory,
   no compression, as ``lrognav up`` runs them), timed per step end to end, with each
   service's handler time read from its stats queryable; transport is what is left.
Both share this machine's cores with each other's processes. Read the ratios.

    python benchmarks/pipeline.py [--episodes 3] [--max-steps 120]
"""

from __future__ import annotations

import argparse
import os
import socket
import statistics
import time

import numpy as np


def in_process(jobs, cfg) -> dict:  # noqa: ANN001
    from lrognav.agent import (
        AgentConfig,
        MappingStage,
        ObjectNavAgent,
        goal_message,
        mapper_config_for_frame,
    )
    from lrognav.evaluation import job_episodes
    from lrognav.world.simulator import Simulator, SimulatorConfig

    t = {k: [] for k in ("sim", "perception", "map", "goal", "plan", "agent")}
    steps = 0
    sim_cfg = SimulatorConfig(
        width=cfg.width, height=cfg.height, max_steps=cfg.max_steps, seed=cfg.seed
    )
    with Simulator(sim_cfg) as sim:
        for job in jobs:
            house, episodes = job_episodes(job)
            for ep in episodes:
                obs = sim.reset(house, ep)
                agent = ObjectNavAgent(AgentConfig(method=cfg.method, seed=cfg.seed))
                agent.reset(ep.goal_category)
                frame = sim.frame(obs)
                agent.mapping = MappingStage(mapper_config_for_frame(frame, cfg.map_size_cells))
                agent.mapping.reset(frame.pose)
                while not obs.done:
                    frame = sim.frame(obs)
                    t0 = time.perf_counter()
                    labels = agent.segmenter.segment(frame)
                    t1 = time.perf_counter()
                    snap = agent.mapping.run(frame, labels)
                    t2 = time.perf_counter()
                    decision = agent.policy.select(snap, ep.goal_category, None)
                    t3 = time.perf_counter()
                    plan = agent.planning.run(
                        snap, goal_message(decision, snap, ep.goal_category, 0)
                    )
                    t4 = time.perf_counter()
                    obs = sim.step(plan.action)
                    t5 = time.perf_counter()
                    for k, dt in zip(
                        ("perception", "map", "goal", "plan", "sim"),
                        (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4),
                        strict=True,
                    ):
                        t[k].append(dt)
                    t["agent"].append(t5 - t0)
                    steps += 1
    return {
        "steps": steps,
        **{k: 1e3 * float(np.mean(v)) for k, v in t.items()},
        "step_median_ms": 1e3 * statistics.median(t["agent"]),
    }


def distributed(jobs, cfg) -> dict:  # noqa: ANN001
    from lrognav.tools.eval_distributed import evaluate_distributed
    from lrognav.transport.service import fetch_stats

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    listen = f"tcp/127.0.0.1:{port}"
    rows = []
    stats_box = {}

    def take(new):  # noqa: ANN001, ANN202
        rows.extend(new)

    # Read the services' counters just before the stack stops: wrap the last job's reporting.
    import lrognav.tools.eval_distributed as ed

    original = ed._run_one

    def run_one(bus, watch, job, index, robot, done, timeout_s):  # noqa: ANN001, ANN202
        row = original(bus, watch, job, index, robot, done, timeout_s)
        stats_box["stats"] = fetch_stats(bus, robot)
        return row

    ed._run_one = run_one
    try:
        t0 = time.perf_counter()
        evaluate_distributed(jobs, cfg, take, listen=listen)
        wall = time.perf_counter() - t0
    finally:
        ed._run_one = original
    steps = sum(r.steps for r in rows)
    episode_s = sum(r.wall_s for r in rows)
    handler = {}
    for st in stats_box.get("stats", []):
        total = sum(
            t.handler_time_mean_ms * t.messages for t in st.topics if t.direction.value == "in"
        )
        handler[st.service] = total / max(steps, 1)
    return {
        "steps": steps,
        "step_ms": 1e3 * episode_s / max(steps, 1),
        "wall_s": wall,
        "handler_ms_per_step": handler,
        "rows": rows,
    }


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--episodes", type=int, default=3, help="episodes (procedural house 1)")
    ap.add_argument("--max-steps", type=int, default=120)
    args = ap.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")
    from lrognav.evaluation import EvalConfig, HouseJob

    cfg = EvalConfig(
        method="fbe", width=160, height=120, max_steps=args.max_steps, failure_pictures=False
    )
    jobs = [
        HouseJob(
            "procedural:1", tuple(range(args.episodes)), n_sampled=max(5, args.episodes), seed=0
        )
    ]
    a = in_process(jobs, cfg)
    b = distributed(jobs, cfg)
    print(
        f"\npipeline benchmark: FBE, 160x120, procedural house 1, {args.episodes} episodes, {os.cpu_count()} cores shared"
    )
    print(f"\nin process ({a['steps']} steps): mean ms per step")
    for k in ("sim", "perception", "map", "goal", "plan"):
        print(f"  {k:<11} {a[k]:7.2f}")
    print(
        f"  {'total':<11} {a['agent']:7.2f}   (median {a['step_median_ms']:.2f}; {1e3 / a['agent']:.1f} steps/s)"
    )
    print(
        f"\ndistributed ({b['steps']} steps): {b['step_ms']:.2f} ms per step end to end ({1e3 / b['step_ms']:.1f} steps/s)"
    )
    handled = 0.0
    for svc, ms in sorted(b["handler_ms_per_step"].items()):
        print(f"  {svc:<15} handlers {ms:7.2f} ms/step")
        handled += ms
    # The sim's handler is its action handler: the step, the render and the publishing.
    print(f"  transport (the rest)    {b['step_ms'] - handled:7.2f} ms/step")
    print(f"\nratio distributed / in-process step: {b['step_ms'] / a['agent']:.2f}")
    same = all(r.steps > 0 for r in b["rows"])
    print(f"episodes completed distributed: {len(b['rows'])} ({'ok' if same else 'check'})")


if __name__ == "__main__":
    main()
