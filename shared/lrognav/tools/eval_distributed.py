"""``lrognav eval --distributed``: the same episodes through the services over Zenoh.

Consumes evaluation jobs (:mod:`lrognav.evaluation`); starts the stack as child processes (as
``lrognav demo`` does; room_clip seeded as the in-process agent's rooms backend), resets the sim to each episode over its queryable, waits for the episode
to end on ``episode/status`` and turns the status into a result row. The actions of each episode
are recorded from ``cmd/action`` so they can be compared with the in-process agent's, and the
goal predictor's ``fallback_reason`` from ``goal/long_term`` (a learned method that explored with
FBE says so in its rows).

As in process, one bad episode never ends the run: a reset the sim refuses because the start
cannot be placed is an ``invalid_start`` row, any other refusal or an episode that does not end
is an ``error`` row, and the next episode goes on. ``start_moved_m`` is known where the episodes
come from a file (the reply's start against the file's); sampled starts leave it None.
"""

from __future__ import annotations

import functools
import math
import threading
import time
from collections.abc import Callable
from pathlib import Path

from lrognav import codec, stages
from lrognav import messages as m
from lrognav.config import BusConfig
from lrognav.errors import LrognavError
from lrognav.evaluation import (
    EpisodeRow,
    EvalConfig,
    HouseJob,
    error_row,
    invalid_start_row,
    job_episodes,
    one_line,
)
from lrognav.tools.demo import STACK, _wait_alive
from lrognav.tools.launcher import Launcher, child_spec
from lrognav.topics import SIM_RESET, query_key, topic
from lrognav.transport.bus import Bus
from lrognav.world.episodes import Episode, InvalidStartError, load_episodes
from lrognav.world.metrics import GOAL_RADIUS_M

# Resets in a row that get no reply at all before the run stops (the stack is gone, not one
# episode: each waits out the reset timeout).
SILENT_RESETS = 3


class _NoReply(LrognavError, RuntimeError):
    """The sim did not answer a reset at all."""


class _ResetRefused(LrognavError, RuntimeError):
    """The sim answered the reset with an error (its text: ``Type: message``)."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason

    @property
    def invalid_start(self) -> bool:
        return self.reason.startswith(f"{InvalidStartError.__name__}:")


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
        "LROGNAV_SIM_START_SNAP_M": str(cfg.start_snap_m),
        "LROGNAV_GOAL_PREDICTOR_METHOD": cfg.method,
        "LROGNAV_GOAL_PREDICTOR_SEED": str(cfg.seed),
        "LROGNAV_GOAL_PREDICTOR_MODEL_PATH": cfg.model_path,
        "LROGNAV_PERCEPTION_BACKEND": cfg.perception,
        "LROGNAV_PERCEPTION_SEED": str(cfg.seed),
        **{f"LROGNAV_PERCEPTION_{k.upper()}": str(v) for k, v in cfg.perception_settings},
        "LROGNAV_ROOM_CLIP_SEED": str(cfg.seed),
        "LROGNAV_ROOM_CLIP_BACKEND": cfg.rooms,
        "LROGNAV_ROOM_CLIP_MODEL_PATH": cfg.rooms_model_path,
        # a rooms backend that runs a segmenter runs perception's (other backends ignore it)
        **{
            f"LROGNAV_ROOM_CLIP_{k.upper()}": v
            for k, v in stages.rooms_segmenter(
                cfg.perception, dict(cfg.perception_settings)
            ).items()
        },
        "LROGNAV_MAPPER_MAP_SIZE_CELLS": str(cfg.map_size_cells),
        "LROGNAV_MAPPER_HEIGHT_BAND": cfg.height_band,
        "LROGNAV_MAPPER_CATEGORY_PROFILE": cfg.category_profile,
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
            silent = 0  # resets in a row the sim did not answer at all
            for job in jobs:
                for index in job.episode_indices:
                    episode = _file_episode(job, index)
                    if episode is not None and _key(episode) in done:
                        continue
                    t0 = time.perf_counter()
                    try:
                        row = _run_one(bus, watch, job, index, robot, done, episode_timeout_s)
                    except _ResetRefused as exc:
                        row = _refused_row(job, index, episode, exc, cfg, time.perf_counter() - t0)
                    except _NoReply as exc:
                        silent += 1
                        if silent >= SILENT_RESETS:
                            raise RuntimeError(
                                f"the sim answered none of {silent} resets in a row (is the "
                                "stack down?); the rows so far are saved, rerun to resume"
                            ) from None
                        row = _error_row(job, index, episode, exc, time.perf_counter() - t0)
                    except (RuntimeError, ValueError, TimeoutError) as exc:
                        row = _error_row(job, index, episode, exc, time.perf_counter() - t0)
                    else:
                        silent = 0
                    if row is not None:
                        # The mapper service keeps one size for the run (no per-house fit).
                        row.map_size_cells = cfg.map_size_cells
                        take([row])
                        if after_episode is not None:
                            after_episode(bus, row)
    finally:
        launcher.stop()
        thread.join(30)


def _key(episode: Episode) -> tuple[str, str]:
    return episode.house_name, str(episode.episode_id)


@functools.lru_cache(maxsize=4)
def _episodes_of(path: str, _mtime_ns: int) -> list[Episode]:
    return load_episodes(path)


def _file_episode(job: HouseJob, index: int) -> Episode | None:
    """The episode a reset of ``index`` starts, where the job reads a file (as the sim picks
    it: the file's episodes of its house, the index modulo their count)."""
    if not job.episodes_file:
        return None
    episodes = _episodes_of(job.episodes_file, Path(job.episodes_file).stat().st_mtime_ns)
    kind, _, arg = job.house_spec.partition(":")
    name = f"procedural-{arg}" if kind == "procedural" else arg  # the house's name, as the sim's
    pool = [e for e in episodes if e.house_name == name] or episodes
    return pool[index % len(pool)] if pool else None


def _error_row(
    job: HouseJob, index: int, episode: Episode | None, exc: Exception, wall_s: float
) -> EpisodeRow:
    house, episode_id = _key(episode) if episode else (job.house_spec, f"#{index}")
    target = episode.goal_category if episode else ""
    return error_row(house, episode_id, target, f"{type(exc).__name__}: {exc}", wall_s)


def _refused_row(
    job: HouseJob,
    index: int,
    episode: Episode | None,
    exc: _ResetRefused,
    cfg: EvalConfig,
    wall_s: float,
) -> EpisodeRow:
    if not exc.invalid_start:
        return _error_row(job, index, episode, exc, wall_s)
    # Rare: the house is loaded here only to score the start where the episode put it.
    try:
        house, episodes = job_episodes(job, Path(cfg.data_dir) if cfg.data_dir else None, False)
        ep = episode or episodes[index % len(episodes)]
        return invalid_start_row(house, ep, exc.reason.partition(": ")[2], wall_s)
    except Exception as inner:
        return _error_row(job, index, episode, inner, wall_s)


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
    if not replies:
        raise _NoReply(f"no reply from the sim to a reset of {job.house_spec} #{index}")
    if not replies[0][3]:
        raise _ResetRefused(one_line(replies[0][1].decode(errors="replace")))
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
    moved_m = None
    episode = _file_episode(job, index)
    if episode is not None and _key(episode) == (house, episode_id):
        moved_m = math.hypot(
            reply.start_pose.x_m - episode.start.x_m, reply.start_pose.y_m - episode.start.y_m
        )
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
        start_moved_m=moved_m,
    )
