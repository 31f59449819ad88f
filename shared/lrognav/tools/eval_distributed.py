"""``lrognav eval --distributed``: the same episodes through the services over Zenoh.

Consumes evaluation jobs (:mod:`lrognav.evaluation`); starts the stack as child processes (as
``lrognav demo`` does; room_clip seeded as the in-process agent's rooms backend), resets the sim to each episode over its queryable, waits for the episode
to end on ``episode/status`` and turns the status into a result row. The actions of each episode
are recorded from ``cmd/action`` so they can be compared with the in-process agent's, and the
goal predictor's ``fallback_reason`` from ``goal/long_term`` (a learned method that explored with
FBE says so in its rows).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from pathlib import Path

from lrognav import codec
from lrognav import messages as m
from lrognav.config import BusConfig
from lrognav.evaluation import EpisodeRow, EvalConfig, HouseJob
from lrognav.tools.demo import STACK, _wait_alive
from lrognav.tools.launcher import Launcher, child_spec
from lrognav.topics import SIM_RESET, query_key, topic
from lrognav.transport.bus import Bus
from lrognav.world.metrics import GOAL_RADIUS_M


class _EpisodeWatch:
    def __init__(self, bus: Bus) -> None:
        self.lock = threading.Lock()
        self.actions: dict[int, int] = {}
        self.status: m.EpisodeStatus | None = None
        self.ended = threading.Event()
        self.episode_id: str | None = None
        self.fallback_reason: str | None = None
        bus.subscribe(topic("cmd/action"), self._on_action)
        bus.subscribe(topic("episode/status"), self._on_status)
        bus.subscribe(topic("goal/long_term"), self._on_goal)

    def start(self, episode_id: str) -> None:
        with self.lock:
            self.episode_id = episode_id
            self.actions = {}
            self.status = None
            self.fallback_reason = None
            self.ended.clear()

    def _on_goal(self, g: m.LongTermGoal, _raw) -> None:
        if g.fallback_reason is not None:
            with self.lock:
                self.fallback_reason = g.fallback_reason

    def _on_action(self, a: m.ActionCommand, _raw) -> None:
        with self.lock:
            self.actions.setdefault(a.seq, int(a.action))

    def _on_status(self, s: m.EpisodeStatus, _raw) -> None:
        with self.lock:
            if s.episode_id != self.episode_id:
                return
            self.status = s
        if s.phase == m.EpisodePhase.ENDED:
            self.ended.set()


def evaluate_distributed(
    jobs: list[HouseJob],
    cfg: EvalConfig,
    take: Callable[[list[EpisodeRow]], None],
    done: frozenset[tuple[str, str]] = frozenset(),
    listen: str = "tcp/127.0.0.1:7447",
    robot: str = "robot0",
    episode_timeout_s: float = 900.0,
    restart: bool = False,
    after_episode: Callable[[Bus, EpisodeRow], None] | None = None,
) -> None:
    """Run the jobs' episodes through the services; ``take([row])`` after each. ``restart``:
    the launcher restarts a service that dies; ``after_episode(bus, row)`` (a soak's memory
    sampling) runs after each episode on the same bus."""
    sim_env = {
        "LROGNAV_SIM_AUTOSTART": "false",
        "LROGNAV_SIM_WIDTH": str(cfg.width),
        "LROGNAV_SIM_HEIGHT": str(cfg.height),
        "LROGNAV_SIM_MAX_STEPS": str(cfg.max_steps),
        "LROGNAV_SIM_SEED": str(cfg.seed),
        "LROGNAV_SIM_APPEARANCE": cfg.appearance,
        "LROGNAV_GOAL_PREDICTOR_METHOD": cfg.method,
        "LROGNAV_GOAL_PREDICTOR_SEED": str(cfg.seed),
        "LROGNAV_GOAL_PREDICTOR_MODEL_PATH": cfg.model_path,
        "LROGNAV_PERCEPTION_BACKEND": cfg.perception,
        "LROGNAV_PERCEPTION_SEED": str(cfg.seed),
        **{f"LROGNAV_PERCEPTION_{k.upper()}": str(v) for k, v in cfg.perception_settings},
        "LROGNAV_ROOM_CLIP_SEED": str(cfg.seed),
        "LROGNAV_ROOM_CLIP_BACKEND": cfg.rooms,
        "LROGNAV_ROOM_CLIP_MODEL_PATH": cfg.rooms_model_path,
        "LROGNAV_MAPPER_MAP_SIZE_CELLS": str(cfg.map_size_cells),
        "LROGNAV_MAPPER_HEIGHT_BAND": cfg.height_band,
        "LROGNAV_LOG_LEVEL": "WARNING",
    }
    first = jobs[0]
    if first.episodes_file:
        sim_env["LROGNAV_SIM_EPISODES"] = str(Path(first.episodes_file).parent)
        if first.maps:
            sim_env["LROGNAV_SIM_MAPS"] = first.maps
        if first.rooms_dir:
            sim_env["LROGNAV_SIM_ROOMS_DIR"] = first.rooms_dir
    else:
        sim_env["LROGNAV_SIM_N_EPISODES"] = str(first.n_sampled)
    sim_env["LROGNAV_SIM_HOUSE"] = first.house_spec
    specs = []
    for name in STACK:
        spec = child_spec(name)
        spec.env.update(sim_env)
        specs.append(spec)
    launcher = Launcher(specs, listen=(listen,), robot=robot, restart=restart)
    thread = threading.Thread(target=launcher.run, name="launcher", daemon=True)
    thread.start()
    try:
        with Bus(BusConfig(connect=(listen,), robot=robot, connect_timeout_s=30)) as bus:
            _wait_alive(bus, robot, STACK, 120)
            watch = _EpisodeWatch(bus)
            for job in jobs:
                for index in job.episode_indices:
                    row = _run_one(bus, watch, job, index, robot, done, episode_timeout_s)
                    if row is not None:
                        take([row])
                        if after_episode is not None:
                            after_episode(bus, row)
    finally:
        launcher.stop()
        thread.join(30)


def _run_one(
    bus, watch, job: HouseJob, index: int, robot: str, done, timeout_s: float
) -> EpisodeRow | None:
    t0 = time.perf_counter()
    request = m.SimReset(house=job.house_spec, episode_index=index)
    deadline = time.monotonic() + 120
    while True:
        replies = bus.get(query_key(robot, SIM_RESET), codec.encode(request), timeout_s=120)
        if replies or time.monotonic() > deadline:
            break
        # No reply at all: the sim's token is up but its reset queryable not yet (a slow start,
        # or a sim restarting); ask again rather than fail the run.
        time.sleep(0.5)
    if not replies or not replies[0][3]:
        reason = replies[0][1].decode(errors="replace") if replies else "no reply"
        raise RuntimeError(f"sim refused {job.house_spec} episode {index}: {reason}")
    reply = codec.decode(replies[0][1], m.SimResetReply)
    assert isinstance(reply, m.SimResetReply)
    house, _, episode_id = reply.episode_id.rpartition("/")
    if (house, episode_id) in done:
        return None
    watch.start(reply.episode_id)
    if not watch.ended.wait(timeout_s):
        raise RuntimeError(f"episode {reply.episode_id} did not end within {timeout_s:.0f} s")
    with watch.lock:
        s = watch.status
        actions = [watch.actions[k] for k in sorted(watch.actions)]
        fallback_reason = watch.fallback_reason
    assert s is not None and s.success is not None and s.spl is not None and s.dts_m is not None
    start = reply.geodesic_distance_m
    spl_poni = (
        float(s.success) * (start + GOAL_RADIUS_M) / max(s.path_length_m, start + GOAL_RADIUS_M)
    )
    return EpisodeRow(
        house=house,
        episode_id=episode_id,
        target=reply.target,
        success=bool(s.success),
        spl=s.spl,
        spl_poni=spl_poni,
        dts_m=s.dts_m,
        steps=s.step,
        path_length_m=s.path_length_m,
        start_distance_m=start,
        outcome=s.outcome,
        wall_s=time.perf_counter() - t0,
        actions=actions,
        fallback_reason=fallback_reason,
    )
