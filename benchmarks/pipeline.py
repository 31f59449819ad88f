"""Pipeline benchmark: the time of one agent step, in process and through the services.

The same episodes (procedural houses, FBE, 160x120 frames, a goal decided every step) run both
ways in one invocation, ``--rounds`` times, alternating, so both see the same load:
1. in process: the simulator step (render + motion), perception (gt), the map update, the goal
   policy and the planner, each timed; the step is perception to the simulator's next frame;
2. distributed: the services over Zenoh (client -> Python router -> client, shared memory, no
   compression, as ``lrognav up`` runs them; the map travels as ``map/delta``). The step is the
   time between consecutive ``cmd/action`` arrivals (action n to action n + 1: the sim's step
   and render, perception, mapping, the goal and the plan), so episode resets count neither way.
   Each service's handler time comes from its stats queryable, its CPU time from /proc.
   Where the step goes: the arrival times (at the benchmark's own listener) of each frame's
   ``sim/semantic``, ``perception/semantic``, ``map/delta``, ``goal/long_term`` and
   ``cmd/action`` split the step into five stages, each from the previous stage's output to
   its own (so each includes one hop through the router); their medians are printed.
   A handler time includes the time its process was off the CPU, and a put wakes the
   consumers, which on two cores often run before the put returns: the handler times of the
   mapper and the goal predictor read high for that reason (their puts of a 12 kB delta and a
   157-byte goal took 2-3 ms of wall time at 0.14 ms of CPU), the stage times do not.
On a shared machine the load changes from minute to minute: read the per-round ratios and
their median.

Measured here (2 cores shared with other work; ``/work/runs/quiet.sh`` pausing only the
background training), FBE, procedural house 1, 3 episodes, 270 steps a round:

- before the frame-before-status change, load 1.2: mean-step ratios 1.30, 1.21, 0.87
  (median 1.21), median-step ratios 1.52, 1.40, 0.94 (median 1.40); in process 50-57 ms mean,
  29-35 ms median a step; distributed 49-70 ms mean, 33-45 ms median.
- after it, 03:16 UTC, load 13.3 (other sessions' work, which quiet.sh does not pause):
  mean-step ratios 2.13, 1.73, 1.60 (median 1.73), median-step ratios 2.47, 1.89, 1.91
  (median 1.91); in process 32-39 ms mean, 20-25 ms median; distributed 56-69 ms mean, 40-49 ms
  median. A loaded machine hurts the stack far more than one process: each of the step's five
  hops waits for its process to be scheduled again.
- where the distributed step goes (round 3 of that run; medians, ms):

  | stage (output it ends with) | distributed | in process | the difference is |
  |---|---|---|---|
  | sim (``sim/semantic``) | 11.7 | sim 8.3 | decode the action, state file, puts, one hop |
  | perception (``perception/semantic``) | 2.2 | 0.02 | a hop and a decode/encode of the labels |
  | mapper (``map/delta``) | 6.5 | map 1.2 | decode frame and labels, delta encode, a hop |
  | goal_predictor (``goal/long_term``) | 11.1 | goal 5.1 | delta decode and apply, a hop |
  | planner (``cmd/action``) | 5.6 | plan 6.2 | planned ahead while the goal was decided |
  | step | 39.9 | 21.0 | |

  One client -> router -> client hop on this machine: 0.46 ms median (put 0.10 ms) for 200 B.

- stop 31, 08:00 UTC, the background training and evaluation paused (SIGSTOP), load 1-2:
  mean-step ratios 1.38, 1.40, 1.50 (median 1.40), median-step ratios 1.60, 1.61, 1.76 (median
  1.61); in process 12.2 ms mean, 6.4 ms median (sim 2.5, map 0.7, goal 1.4, plan 1.7);
  distributed 18.3 ms mean, 11.2 ms median (stages perception 1.2, mapper 1.8, goal 3.4,
  planner 1.0, sim 3.8). Variants run the same way, none clear of that: without room_clip
  (FBE reads no rooms) 1.47; children in peer mode (``LROGNAV_UP_CHILD_MODE=peer``) 1.41;
  keyframes raw instead of deflated 1.43; no shared memory 1.48. The hops themselves are not
  it: five Service relays with the chain's payload sizes loop in 1.1 ms
  (``benchmarks/hops.py``).

    python benchmarks/pipeline.py [--episodes 3] [--max-steps 120] [--rounds 3]
"""

from __future__ import annotations

import argparse
import os
import socket
import statistics
import time
from pathlib import Path

import numpy as np


def in_process(jobs, cfg) -> dict:
    from lrognav.agent import AgentConfig, ObjectNavAgent
    from lrognav.evaluation import job_episodes
    from lrognav.mapping.stage import MappingStage, mapper_config_for_frame
    from lrognav.planning.stage import goal_message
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
                    t_frame = time.perf_counter()
                    frame = sim.frame(obs)  # the sim service builds it too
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
                        (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4 + t0 - t_frame),
                        strict=True,
                    ):
                        t[k].append(dt)
                    t["agent"].append(t5 - t_frame)
                    steps += 1
    return {
        "steps": steps,
        **{k: 1e3 * float(np.mean(v)) for k, v in t.items()},
        "medians": {k: 1e3 * statistics.median(v) for k, v in t.items()},
        "step_median_ms": 1e3 * statistics.median(t["agent"]),
    }


def _cpu_s(pid: int) -> float | None:
    """User + system CPU seconds of a live process (None once it is gone)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def distributed(jobs, cfg) -> dict:
    from lrognav.tools.eval_distributed import evaluate_distributed
    from lrognav.topics import topic
    from lrognav.transport.service import fetch_stats

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    listen = f"tcp/127.0.0.1:{port}"
    rows = []
    stats_box: dict = {}
    arrivals: list[tuple[float, int]] = []  # (perf_counter, seq) of each first cmd/action
    chain: dict[str, list[float]] = {name: [] for name in CHAIN}

    def take(new):
        rows.extend(new)

    # Read the services' counters just before the stack stops: wrap the last job's reporting.
    import lrognav.tools.eval_distributed as ed

    original = ed._run_one

    def run_one(bus, watch, job, index, robot, done, timeout_s):
        if "sub" not in stats_box:
            seen: set[tuple[int, int]] = set()

            def on_action(a, _raw):
                if (a.seq, a.stamp_ns) not in seen:  # a resent frame's action counts once
                    seen.add((a.seq, a.stamp_ns))
                    arrivals.append((time.perf_counter(), a.seq))

            stats_box["sub"] = bus.subscribe(topic("cmd/action"), on_action)
            # Arrival times of the chain's other per-frame topics, undecoded (the listener must
            # not load the cores it measures): where each step's time goes.
            stats_box["chain"] = [
                bus.subscribe_raw(
                    topic(name).key(robot),
                    lambda _s, name=name: chain[name].append(time.perf_counter()),
                )
                for name in CHAIN
            ]
        arrivals.append((time.perf_counter(), -1))  # an episode boundary
        row = original(bus, watch, job, index, robot, done, timeout_s)
        stats_box["stats"] = fetch_stats(bus, robot)
        stats_box["cpu"] = {st.service: _cpu_s(st.pid) for st in stats_box["stats"]}
        return row

    ed._run_one = run_one
    try:
        t0 = time.perf_counter()
        evaluate_distributed(jobs, cfg, take, listen=listen)
        wall = time.perf_counter() - t0
    finally:
        ed._run_one = original
    steps = sum(r.steps for r in rows)
    intervals = [
        b[0] - a[0]
        for a, b in zip(arrivals, arrivals[1:], strict=False)
        if a[1] >= 0 and b[1] == a[1] + 1
    ]
    handler = {}
    for st in stats_box.get("stats", []):
        total = sum(
            t.handler_time_mean_ms * t.messages for t in st.topics if t.direction.value == "in"
        )
        handler[st.service] = total / max(steps, 1)
    cpu = {k: 1e3 * v / max(steps, 1) for k, v in stats_box.get("cpu", {}).items() if v}
    return {
        "stages": _stages(arrivals, chain),
        "steps": steps,
        "step_ms": 1e3 * float(np.mean(intervals)),
        "step_median_ms": 1e3 * statistics.median(intervals),
        "intervals": len(intervals),
        "episode_ms": 1e3 * sum(r.wall_s for r in rows) / max(steps, 1),
        "wall_s": wall,
        "handler_ms_per_step": handler,
        "cpu_ms_per_step": cpu,
        "rows": rows,
    }


# The lock-step chain after the sim's frame (sim/semantic goes out just before sensor/rgbd):
# perception's labels, the mapper's delta, the goal, then the planner's cmd/action.
CHAIN = ("sim/semantic", "perception/semantic", "map/delta", "goal/long_term")
STAGES = (
    ("perception", "sim/semantic", "perception/semantic"),
    ("mapper", "perception/semantic", "map/delta"),
    ("goal_predictor", "map/delta", "goal/long_term"),
    ("planner", "goal/long_term", "cmd/action"),
    ("sim", "cmd/action", "sim/semantic"),
)


def _stages(arrivals: list[tuple[float, int]], chain: dict[str, list[float]]) -> dict:
    """Median ms from one chain topic's arrival to the next's within each step: the step from
    action n to action n + 1 split at the frame, labels, delta and goal of frame n + 1 (as a
    listener sees them, so each stage includes one hop). Steps whose chain is not complete in
    order (an episode boundary, a resend) are left out."""
    times = {name: np.asarray(ts) for name, ts in chain.items()}
    actions = [t for t, seq in arrivals if seq >= 0]
    gaps: dict[str, list[float]] = {name: [] for name, _, _ in STAGES}
    for a, b in zip(actions, actions[1:], strict=False):
        marks = [a]
        for name in CHAIN:
            ts = times[name]
            inside = ts[(ts > marks[-1]) & (ts < b)]
            if len(inside) != 1:
                break
            marks.append(float(inside[0]))
        else:
            marks.append(b)
            # marks: action n, frame, labels, delta, goal, action n + 1
            for (name, _, _), t0, t1 in zip(
                (STAGES[-1], *STAGES[:-1]), marks[:-1], marks[1:], strict=True
            ):
                gaps[name].append(1e3 * (t1 - t0))
    return {name: (statistics.median(v) if v else float("nan"), len(v)) for name, v in gaps.items()}


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--episodes", type=int, default=3, help="episodes (procedural house 1)")
    ap.add_argument("--max-steps", type=int, default=120)
    ap.add_argument("--rounds", type=int, default=3, help="in process, distributed, alternating")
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
    print(
        f"pipeline benchmark: FBE, 160x120, procedural house 1, {args.episodes} episodes, "
        f"{args.rounds} rounds, {os.cpu_count()} cores shared (load {os.getloadavg()[0]:.1f})"
    )
    ratios, medians = [], []
    for r in range(args.rounds):
        a = in_process(jobs, cfg)
        b = distributed(jobs, cfg)
        print(f"\nround {r + 1}: in process ({a['steps']} steps): mean (median) ms per step")
        for k in ("sim", "perception", "map", "goal", "plan"):
            print(f"  {k:<11} {a[k]:7.2f}  ({a['medians'][k]:.2f})")
        print(
            f"  {'total':<11} {a['agent']:7.2f}   (median {a['step_median_ms']:.2f}; "
            f"{1e3 / a['agent']:.1f} steps/s)"
        )
        print(
            f"distributed ({b['steps']} steps, {b['intervals']} action-to-action intervals): "
            f"{b['step_ms']:.2f} ms per step (median {b['step_median_ms']:.2f}; "
            f"{1e3 / b['step_ms']:.1f} steps/s; {b['episode_ms']:.2f} with the resets)"
        )
        handled = 0.0
        for svc, ms in sorted(b["handler_ms_per_step"].items()):
            cpu = b["cpu_ms_per_step"].get(svc)
            cpu_text = f", process CPU {cpu:7.2f}" if cpu is not None else ""
            print(f"  {svc:<15} handlers {ms:7.2f} ms/step{cpu_text}")
            handled += ms
        print(f"  transport and waiting (the rest) {b['step_ms'] - handled:7.2f} ms/step")
        print("  where the median step goes, from the previous stage's output to this one's:")
        for name, (ms, n) in b["stages"].items():
            print(f"    {name:<15} {ms:7.2f} ms  ({n} steps)")
        ratio = b["step_ms"] / a["agent"]
        ratios.append(ratio)
        medians.append(b["step_median_ms"] / a["step_median_ms"])
        same = all(row.steps > 0 for row in b["rows"])
        print(
            f"ratio distributed / in-process step: mean {ratio:.2f}, median {medians[-1]:.2f}; "
            f"episodes completed distributed: {len(b['rows'])} ({'ok' if same else 'check'})"
        )
    print(
        f"\nratio over {args.rounds} rounds: mean-step ratios "
        + ", ".join(f"{x:.2f}" for x in ratios)
        + f" (median {statistics.median(ratios):.2f}); median-step ratios "
        + ", ".join(f"{x:.2f}" for x in medians)
        + f" (median {statistics.median(medians):.2f})"
    )


if __name__ == "__main__":
    main()
