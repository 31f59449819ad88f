"""Evaluation of an ObjectNav method over a stated episode set, with SemExp's metrics.

Consumes an episode set (procedural houses with sampled episodes, or SemExp maps + episode files
as the held-out Gibson set is given) and a method; produces one row per episode (house, episode
id, target, success, SPL, the PONI SPL variant, DTS, steps, path length, outcome), the summary
(SR, SPL, DTS with 95 % bootstrap intervals, per category), ``results.json``, a per-category bar
chart and a trajectory picture per failure. Episodes run in process here (the same stages as the
services, :mod:`lrognav.agent`); ``lrognav eval --distributed`` drives the services instead.
Every episode's row is appended to ``episodes.jsonl`` the moment it finishes (with
``--workers`` too: the workers take single episodes and keep each house loaded between them), so
an interrupted run loses at most the episodes in flight and resumes from the rest.

One bad episode never ends a run: a start the body does not fit moves to where it does (within
``start_snap_m``, :func:`lrognav.world.episodes.place_start`; the row's ``start_moved_m``); a
start that cannot be placed is an ``invalid_start`` row, scored as a failure; any other
exception is an ``error`` row with its message, not scored and run again on resume. With
``--workers``, a worker that dies has its episode run again once (an ``error`` row the second
time) by a fresh worker; an interrupt stops every worker within seconds (:func:`evaluate`).
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from types import TracebackType

import numpy as np

from lrognav import DEFAULT_GOAL_METHOD
from lrognav.categories import GOAL_CATEGORIES
from lrognav.errors import LrognavError
from lrognav.mapping.mapper import CATEGORY_PROFILE_DEFAULT, HEIGHT_BAND_DEFAULT
from lrognav.messages import EpisodeOutcome
from lrognav.world.appearance import DEFAULT_APPEARANCE, check_appearance
from lrognav.world.episodes import START_SNAP_M, InvalidStartError
from lrognav.world.house import map_cells_to_hold
from lrognav.world.metrics import bootstrap_ci

log = logging.getLogger(__name__)

ROWS_FILE = "episodes.jsonl"
RESULTS_FILE = "results.json"
# A run's method when the learned one could not load its model and FBE ran instead.
FALLBACK_METHOD = "fbe (fallback)"
# Episodes whose worker died this many times are an error row instead of a third try.
WORKER_DEATHS_PER_EPISODE = 2


# SemExp's full map: 2400 cm at 5 cm.
SEMEXP_MAP_CELLS = 480


class OutDirError(LrognavError, OSError):
    """An output folder that cannot be written."""


@dataclass(frozen=True)
class HouseJob:
    """One house and the episodes to run in it (the unit a worker takes)."""

    house_spec: str
    episode_indices: tuple[int, ...]
    n_sampled: int = 0  # procedural: sample this many episodes with `seed`
    seed: int = 0
    episodes_file: str | None = None  # SemExp episodes (Gibson)
    maps: str | None = None
    rooms_dir: str | None = None


@dataclass(frozen=True)
class EvalConfig:
    """``method``: a goal backend, ``perception``: a segmenter backend (:mod:`lrognav.stages`);
    ``data_dir``: the research-data root for ``gibson:`` houses named without a maps file."""

    method: str = DEFAULT_GOAL_METHOD
    perception: str = "gt"
    seed: int = 0
    width: int = 160
    height: int = 120
    max_steps: int = 500
    map_size_cells: int = SEMEXP_MAP_CELLS
    # Grow the agent's map beyond map_size_cells where the house does not fit in it around the
    # start (see map_cells_to_hold); False keeps every map at map_size_cells, as SemExp.
    map_fit: bool = True
    failure_pictures: bool = True
    height_band: str = HEIGHT_BAND_DEFAULT
    category_profile: str = CATEGORY_PROFILE_DEFAULT
    data_dir: str | None = None
    model_path: str = ""  # a learned method's ONNX file ("" = the shipped one)
    # Other fields of the goal backend's settings, e.g. (("fusion", "uncertainty"),).
    policy_settings: tuple[tuple[str, object], ...] = ()
    # The world's look (lrognav.world.appearance): "random" per house, or "category".
    appearance: str = DEFAULT_APPEARANCE
    # Fields of the segmenter backend's settings, e.g. (("model_path", "seg.onnx"),).
    perception_settings: tuple[tuple[str, object], ...] = ()
    rooms: str = "gt"  # the rooms backend, run for a method that reads room beliefs
    rooms_model_path: str = ""  # its ONNX model (trained: "" = the shipped one)
    # How far a start the body does not fit may move to where it fits (SimulatorConfig's).
    start_snap_m: float = START_SNAP_M

    def __post_init__(self) -> None:

        from lrognav import stages

        check_appearance(self.appearance)
        if not self.start_snap_m >= 0:
            raise ValueError(f"start_snap_m must be >= 0, got {self.start_snap_m}")
        stages.backend(stages.StageKind.ROOMS, self.rooms)
        # A bad value (policy=greedy, switch_margin=-1) fails here, not in every worker.
        stages.check_settings(stages.StageKind.GOAL, self.method, self.policy_settings)
        stages.check_settings(stages.StageKind.SEGMENTER, self.perception, self.perception_settings)

    def goal_settings(self) -> dict:
        """The goal backend's settings this evaluation sets (model path, then the others)."""
        out = {"model_path": self.model_path} if self.model_path else {}
        out.update(dict(self.policy_settings))
        return out

    def model_fallback_reason(self) -> str | None:
        """Why the goal backend would explore with FBE instead of its model (a learned method
        whose model is missing or does not load); None when it runs as asked."""
        from lrognav import stages

        # The stage would log the reason as a warning; the caller reports it once, itself.
        quiet = logging.getLogger("lrognav.planning.potential_policy")
        was = quiet.disabled
        quiet.disabled = True
        try:
            policy = stages.build(
                stages.StageKind.GOAL, self.method, {"seed": self.seed, **self.goal_settings()}
            )
        finally:
            quiet.disabled = was
        return getattr(policy, "fallback_reason", None)


@dataclass
class EpisodeRow:
    house: str
    episode_id: str
    target: str
    success: bool
    spl: float
    spl_poni: float
    dts_m: float
    steps: int
    path_length_m: float
    start_distance_m: float
    # None only in a distributed row whose final status named no outcome.
    outcome: EpisodeOutcome | None
    wall_s: float
    actions: list[int] = field(default_factory=list)
    # Steps whose motion was blocked (the body touched geometry); -1 in rows from before.
    collisions: int = -1
    # Steps whose long-term goal jumped more than GOAL_SWITCH_M from the last one; -1 before.
    goal_switches: int = -1
    # A learned method that could not run its model explored with FBE; why (None: it ran).
    fallback_reason: str | None = None
    # How far the start moved to where the body fits (0: it fit). None: rows from before, a
    # start that could not be placed, or a distributed row of sampled episodes (not known).
    start_moved_m: float | None = None
    # Why an invalid_start or error row could not run its episode (one line).
    error: str | None = None
    # CPU seconds of the worker process over the episode (all its threads; None: not measured).
    # Unlike wall_s it hardly grows when other programs share the CPUs (benchmarks read it).
    cpu_s: float | None = None
    # The agent map's side in cells (map_size_cells, or more with map_fit); None: rows from before.
    map_size_cells: int | None = None

    def __post_init__(self) -> None:
        # Rows read back from episodes.jsonl carry the outcome as its string ("" before it
        # could be None).
        if isinstance(self.outcome, str) and not isinstance(self.outcome, EpisodeOutcome):
            self.outcome = EpisodeOutcome(self.outcome) if self.outcome else None

    @property
    def key(self) -> tuple[str, str]:
        return self.house, self.episode_id

    @property
    def scored(self) -> bool:
        """Whether the row counts in the metrics (an ``error`` row does not: it is ours)."""
        return self.outcome != EpisodeOutcome.ERROR


def one_line(text: str, limit: int = 400) -> str:
    """``text`` on one line, at most ``limit`` characters (a row's ``error``)."""
    flat = " ".join(str(text).split())
    return flat if len(flat) <= limit else flat[: limit - 3] + "..."


def error_row(
    house: str, episode_id: str, target: str, reason: str, wall_s: float = 0.0
) -> EpisodeRow:
    """The row of an episode that raised: not scored, its message kept."""
    return EpisodeRow(
        house=house,
        episode_id=episode_id,
        target=target,
        success=False,
        spl=0.0,
        spl_poni=0.0,
        dts_m=0.0,
        steps=0,
        path_length_m=0.0,
        start_distance_m=0.0,
        outcome=EpisodeOutcome.ERROR,
        wall_s=wall_s,
        error=one_line(reason),
    )


def invalid_start_row(house, episode, reason: str, wall_s: float = 0.0) -> EpisodeRow:
    """The row of an episode whose start cannot be placed: a failure (success and SPL 0) and,
    as SemExp scores an agent that never moved, DTS the goal distance where the episode put it
    (:func:`~lrognav.world.episodes.unplaced_distance_m`; the start distance too)."""
    from lrognav.world.episodes import unplaced_distance_m
    from lrognav.world.metrics import goal_distance_field

    goal = goal_distance_field(house, episode.goal_category)
    d = unplaced_distance_m(goal, episode.start.x_m, episode.start.y_m)
    return EpisodeRow(
        house=house.name,
        episode_id=str(episode.episode_id),
        target=episode.goal_category,
        success=False,
        spl=0.0,
        spl_poni=0.0,
        dts_m=d,
        steps=0,
        path_length_m=0.0,
        start_distance_m=d,
        outcome=EpisodeOutcome.INVALID_START,
        wall_s=wall_s,
        error=one_line(reason),
    )


def check_out_dir(out_dir: Path) -> None:
    """Make ``out_dir`` and check that rows can be written there (before anything runs)."""
    out_dir = Path(out_dir)
    rows = out_dir / ROWS_FILE
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        if rows.exists():
            with open(rows, "a"):
                pass
        else:
            # A probe, not the rows file: a run refused later (bad settings) leaves no rows.
            import tempfile

            with tempfile.NamedTemporaryFile(dir=out_dir, prefix=".write-probe-"):
                pass
    except OSError as exc:
        raise OutDirError(f"--out {out_dir}: cannot write there ({exc.strerror or exc})") from None


# ---- episode sets -------------------------------------------------------------------------


def procedural_jobs(n_episodes: int, seed: int, per_house: int = 5) -> list[HouseJob]:
    """``n_episodes`` over procedural houses ``seed``, ``seed + 1``, ...; ``per_house`` each."""
    if n_episodes <= 0 or per_house <= 0:
        raise ValueError("n_episodes and per_house must be positive")
    jobs = []
    for i in range(math.ceil(n_episodes / per_house)):
        k = min(per_house, n_episodes - i * per_house)
        jobs.append(
            HouseJob(f"procedural:{seed + i}", tuple(range(k)), n_sampled=per_house, seed=seed)
        )
    return jobs


def semexp_jobs(
    maps: Path | None, episodes_dir: Path, rooms_dir: Path | None, n_episodes: int | None
) -> list[HouseJob]:
    """One job per ``<Scene>_episodes.json.gz``; with ``n_episodes``, the first N / houses of
    each file in file order. A file of a procedural house (``scene_id`` ``procedural/
    procedural-SEED.glb``, as ``lrognav episodes sample`` writes) needs no ``maps``; a Gibson
    one reads ``maps`` (None: the research-data root's)."""
    import re

    from lrognav.world.episodes import load_episodes

    if maps is not None and not Path(maps).is_file():
        raise FileNotFoundError(f"maps file not found: {maps}")
    files = sorted(Path(episodes_dir).glob("*_episodes.json*"))
    if not files:
        raise FileNotFoundError(f"no *_episodes.json.gz files in {episodes_dir}")
    per_house = None if n_episodes is None else max(1, n_episodes // len(files))
    jobs = []
    for f in files:
        episodes = load_episodes(f)
        count = len(episodes) if per_house is None else min(per_house, len(episodes))
        name = episodes[0].house_name if episodes else f.name.split("_episodes")[0]
        procedural = re.fullmatch(r"procedural-(\d+)", name)
        if procedural and episodes and episodes[0].scene_id.startswith("procedural/"):
            spec = f"procedural:{procedural.group(1)}"
        else:
            spec = f"gibson:{name}"
        jobs.append(
            HouseJob(
                spec,
                tuple(range(count)),
                episodes_file=str(f),
                maps=str(maps) if maps and spec.startswith("gibson:") else None,
                rooms_dir=str(rooms_dir) if rooms_dir else None,
            )
        )
    return jobs


def job_episodes(job: HouseJob, data_dir: Path | None = None, indices: bool = True):
    """The job's house and its episodes: those of ``job.episode_indices``, or all with
    ``indices=False``."""
    from lrognav.world.episodes import load_episodes
    from lrognav.world.sources import load_house

    house = load_house(
        job.house_spec,
        maps=Path(job.maps) if job.maps else None,
        rooms_dir=Path(job.rooms_dir) if job.rooms_dir else None,
        data_dir=data_dir,
    )
    if job.episodes_file:
        episodes = load_episodes(job.episodes_file)
    else:
        from lrognav.world.visibility import sample_visible_episodes

        episodes = sample_visible_episodes(house, job.n_sampled, seed=job.seed)
    if not indices:
        return house, list(episodes)
    return house, [episodes[i] for i in job.episode_indices if i < len(episodes)]


# ---- running ------------------------------------------------------------------------------


class _EpisodeRunner:
    """Runs single episodes, keeping the last house, its episodes and the simulator loaded
    (a Gibson house takes seconds to load; a worker gets the episodes of a house in turn)."""

    def __init__(self) -> None:
        self._key: tuple | None = None
        self._house = None
        self._episodes: list = []
        self._sim = None
        self._sim_cfg = None

    def close(self) -> None:
        if self._sim is not None:
            self._sim.close()
            self._sim = None

    def _load(self, job: HouseJob, cfg: EvalConfig) -> None:
        from lrognav.world.simulator import Simulator, SimulatorConfig

        key = (job.house_spec, job.n_sampled, job.seed, job.episodes_file, job.maps, job.rooms_dir)
        if key != self._key:
            data_dir = Path(cfg.data_dir) if cfg.data_dir else None
            self._house, self._episodes = job_episodes(job, data_dir, indices=False)
            self._key = key
        sim_cfg = SimulatorConfig(
            width=cfg.width,
            height=cfg.height,
            max_steps=cfg.max_steps,
            seed=cfg.seed,
            appearance=cfg.appearance,
            start_snap_m=cfg.start_snap_m,
        )
        if self._sim is None or sim_cfg != self._sim_cfg:
            self.close()
            self._sim, self._sim_cfg = Simulator(sim_cfg), sim_cfg

    def run(
        self,
        job: HouseJob,
        index: int,
        cfg: EvalConfig,
        out_dir: str,
        done: frozenset[tuple[str, str]] = frozenset(),
        started: Callable[[str, str, str], None] | None = None,
    ) -> EpisodeRow | None:
        """Episode ``index`` of ``job``; None when the job has no such episode or it is done.

        Whatever the episode raises becomes its row (``invalid_start`` or ``error``), except a
        model that cannot load (:class:`~lrognav.inference.onnx_model.ModelLoadError`), which
        ends the run; ``started(house, episode_id, target)`` is called once the episode is
        known."""
        from lrognav.inference.onnx_model import ModelLoadError

        t0, cpu0 = time.perf_counter(), time.process_time()
        try:
            self._load(job, cfg)
        except Exception as exc:
            # No episode ids without the house: the row is named by the spec and the index.
            self._key = None
            return error_row(job.house_spec, f"#{index}", "", _reason(exc), 0.0)
        if index >= len(self._episodes):
            return None
        house, ep = self._house, self._episodes[index]
        if (house.name, str(ep.episode_id)) in done:
            return None
        if started is not None:
            started(house.name, str(ep.episode_id), ep.goal_category)
        failed: Exception
        try:
            return self._episode(house, ep, cfg, Path(out_dir), t0, cpu0)
        except ModelLoadError:
            # A model that cannot load fails every episode alike: the run's setup is wrong, and
            # a row per episode would hide that behind a table of errors.
            raise
        except InvalidStartError as exc:
            failed = exc
            try:
                return invalid_start_row(house, ep, str(exc), time.perf_counter() - t0)
            except Exception as inner:
                failed = inner  # e.g. the house has no such goal: an error row after all
        except Exception as exc:
            failed = exc
        # A simulator or renderer that raised may be broken: the next episode gets a new one.
        self.close()
        log.warning("episode %s/%s raised: %s", house.name, ep.episode_id, _reason(failed))
        return error_row(
            house.name,
            str(ep.episode_id),
            ep.goal_category,
            _reason(failed),
            time.perf_counter() - t0,
        )

    def _episode(
        self, house, ep, cfg: EvalConfig, out_dir: Path, t0: float, cpu0: float
    ) -> EpisodeRow:
        from lrognav.agent import AgentConfig, ObjectNavAgent

        sim = self._sim
        assert sim is not None
        obs = sim.reset(house, ep)
        map_cells = cfg.map_size_cells
        if cfg.map_fit:
            map_cells = map_cells_to_hold(house, obs.pose.x_m, obs.pose.y_m, cfg.map_size_cells)
        agent = ObjectNavAgent(
            AgentConfig(
                method=cfg.method,
                segmenter=cfg.perception,
                segmenter_settings=dict(cfg.perception_settings),
                seed=cfg.seed,
                map_size_cells=map_cells,
                height_band=cfg.height_band,
                category_profile=cfg.category_profile,
                policy_settings=cfg.goal_settings(),
                rooms=cfg.rooms,
                rooms_settings={"model_path": cfg.rooms_model_path} if cfg.rooms_model_path else {},
            )
        )
        agent.reset(ep.goal_category)
        actions, path = [], [(obs.pose.x_m, obs.pose.y_m)]
        hits: list[int] = []
        snapshot, cells = None, []  # the agent's own map and its path on it, for the picture
        switches, last_goal = 0, None
        while not obs.done:
            step = agent.act(sim.frame(obs))
            action, snapshot = step.action, step.snapshot
            goal = (step.goal.row, step.goal.col)
            if last_goal is not None and math.dist(goal, last_goal) * snapshot.resolution_m > (
                GOAL_SWITCH_M
            ):
                switches += 1
            last_goal = goal
            cells.append((snapshot.agent_row_f, snapshot.agent_col_f))
            actions.append(int(action))
            obs = sim.step(action)
            path.append((obs.pose.x_m, obs.pose.y_m))
            if obs.collided:
                hits.append(len(path) - 1)
        r = obs.result
        assert r is not None
        row = EpisodeRow(
            house=house.name,
            episode_id=str(ep.episode_id),
            target=ep.goal_category,
            success=r.success,
            spl=r.spl,
            spl_poni=r.spl_poni,
            dts_m=r.dts_m,
            steps=r.steps,
            path_length_m=r.path_length_m,
            start_distance_m=r.start_distance_m,
            outcome=r.outcome,
            wall_s=time.perf_counter() - t0,
            cpu_s=time.process_time() - cpu0,
            actions=actions,
            collisions=len(hits),
            goal_switches=switches,
            fallback_reason=getattr(agent.policy, "fallback_reason", None),
            start_moved_m=sim.start_moved_m,
            map_size_cells=map_cells,
        )
        if cfg.failure_pictures and not r.success:
            last = getattr(agent.policy, "last_potentials", None)
            mapped = (snapshot, cells, last) if snapshot is not None and last is not None else None
            try:
                _failure_picture(house, path, row, Path(out_dir), hits, mapped)
            except Exception as exc:
                # The picture is extra: its failure must not cost the episode's row.
                log.warning("no failure picture for %s/%s: %s", row.house, row.episode_id, exc)
        return row


def _reason(exc: BaseException) -> str:
    return one_line(f"{type(exc).__name__}: {exc}")


def run_job(
    job: HouseJob, cfg: EvalConfig, out_dir: str, done: frozenset[tuple[str, str]] = frozenset()
) -> list[EpisodeRow]:
    """Run a house's episodes in process; rows in episode order (skipping those in ``done``)."""
    runner = _EpisodeRunner()
    try:
        rows = [runner.run(job, i, cfg, out_dir, done) for i in job.episode_indices]
        return [r for r in rows if r is not None]
    finally:
        runner.close()


def failure_reason(row: EpisodeRow) -> str:
    """Why an episode failed, in a reviewer's words: false stop, stuck, or step limit."""
    if row.outcome == EpisodeOutcome.STOPPED_OUTSIDE:
        return "false stop"
    if row.collisions >= STUCK_COLLISIONS:
        return f"stuck ({row.collisions} collisions)"
    return "step limit"


def _failure_picture(house, path, row: EpisodeRow, out_dir: Path, hits=(), mapped=None) -> None:
    """``mapped``: (the agent's last map snapshot, its path on that grid, a learned policy's
    ``last_potentials``), drawn under the trajectory."""
    from lrognav.viz import PotentialMaps, failure_picture
    from lrognav.world.draw import save_picture

    folder = out_dir / "failures"
    folder.mkdir(parents=True, exist_ok=True)
    title = (
        f"{row.house} #{row.episode_id}: find a {row.target} - {failure_reason(row)}; "
        f"DTS {row.dts_m:.2f} m, {row.steps} steps, start {row.start_distance_m:.1f} m"
    )
    safe = f"{row.house}_{row.episode_id}".replace("/", "_").replace(":", "_")
    extra: dict = {}
    if mapped is not None:
        snapshot, cells, (names, stack, goal) = mapped
        extra = {
            "channels": snapshot.channels,
            "path_cells": cells,
            "potentials": PotentialMaps(tuple(names), stack, goal),
        }
    picture = failure_picture(house, path, row.target, title, hits, **extra)
    save_picture(picture, str(folder / f"{safe}.png"))


def read_rows(out_dir: Path) -> tuple[list[EpisodeRow], list[str]]:
    """The rows of ``out_dir/episodes.jsonl`` and what was skipped (``"line N: why"``).

    A line that is not a row (torn by a run killed mid-write) is skipped, not fatal: its episode
    is simply not done. A later row of an episode replaces an earlier one (an ``error`` row run
    again on resume)."""
    path = Path(out_dir) / ROWS_FILE
    if not path.is_file():
        return [], []
    by_key: dict[tuple[str, str], EpisodeRow] = {}
    skipped = []
    for n, line in enumerate(path.read_text(errors="replace").splitlines(), start=1):
        if not line.strip():
            continue
        try:
            row = EpisodeRow(**json.loads(line))
        except (ValueError, TypeError) as exc:  # JSONDecodeError is a ValueError
            skipped.append(f"line {n}: {one_line(str(exc), 120)}")
            continue
        by_key[row.key] = row
    return list(by_key.values()), skipped


def load_rows(out_dir: Path) -> list[EpisodeRow]:
    """:func:`read_rows` without the report of skipped lines."""
    return read_rows(out_dir)[0]


class RowSink:
    """Appends rows to ``out_dir/episodes.jsonl``, one flushed line each; a torn last line left
    by a killed run gets its own line ended first, so the next row does not join it."""

    def __init__(self, out_dir: Path) -> None:
        path = Path(out_dir) / ROWS_FILE
        self._fh = open(path, "a+b")  # noqa: SIM115 (closed by close() / the with block)
        if self._fh.tell() > 0:
            self._fh.seek(-1, 2)
            if self._fh.read(1) != b"\n":
                self._fh.write(b"\n")

    def write(self, row: EpisodeRow) -> None:
        self._fh.write((json.dumps(asdict(row)) + "\n").encode())
        self._fh.flush()

    def close(self) -> None:
        self._fh.close()

    def __enter__(self) -> RowSink:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def compare_runs(
    runs: list[tuple[str, list[EpisodeRow]]], seed: int = 0
) -> tuple[str, list[tuple[str, str]]]:
    """A markdown table of several runs on the episodes they all finished, and the paired
    differences of each run against the first (mean of per-episode differences, 95 % bootstrap
    interval): on the same episodes a paired interval is much narrower than two separate ones.

    Returns the table and the ``(house, episode_id)`` keys it covers (``error`` rows are no
    run's: left out)."""
    if len(runs) < 1:
        raise ValueError("compare_runs needs at least one run")
    runs = [(label, [r for r in rows if r.scored]) for label, rows in runs]
    common = set.intersection(*({r.key for r in rows} for _, rows in runs))
    if not common:
        raise ValueError("the runs share no episode")
    keys = sorted(common)
    by_key = [({r.key: r for r in rows}) for _, rows in runs]

    def values(i: int, name: str) -> np.ndarray:
        rows = [by_key[i][k] for k in keys]
        if name == "sr":
            return np.array([float(r.success) for r in rows])
        if name == "spl_semexp":
            return np.array([r.spl_poni for r in rows])
        if name == "spl_strict":
            return np.array([r.spl for r in rows])
        return np.array([r.dts_m for r in rows])

    def cell(x: np.ndarray, scale: float, digits: int = 1) -> str:
        mean, lo, hi = bootstrap_ci(x, seed=seed)
        return f"{mean * scale:.{digits}f} [{lo * scale:.{digits}f}, {hi * scale:.{digits}f}]"

    metrics = (
        ("sr", 100.0, 1),
        ("spl_semexp", 100.0, 1),
        ("spl_strict", 100.0, 1),
        ("dts_m", 1.0, 2),
    )
    lines = [
        f"{len(keys)} episodes finished by every run; 95 % bootstrap intervals.",
        "",
        "| run | SR % | SPL SemExp % | SPL strict % | DTS m | fell back to FBE |",
        "|---|---|---|---|---|---|",
    ]
    for i, (label, _) in enumerate(runs):
        fallback = sum(by_key[i][k].fallback_reason is not None for k in keys)
        lines.append(
            f"| {label} | "
            + " | ".join(cell(values(i, name), scale, d) for name, scale, d in metrics)
            + f" | {fallback} |"
        )
    if len(runs) > 1:
        base = runs[0][0]
        lines += [
            "",
            f"Paired differences against {base} (same episodes):",
            "",
            "| run | SR pts | SPL SemExp pts | SPL strict pts | DTS m |",
            "|---|---|---|---|---|",
        ]
        for i, (label, _) in enumerate(runs[1:], start=1):
            lines.append(
                f"| {label} - {base} | "
                + " | ".join(
                    cell(values(i, name) - values(0, name), scale, d) for name, scale, d in metrics
                )
                + " |"
            )
    return "\n".join(lines), keys


def evaluate(
    jobs: list[HouseJob],
    cfg: EvalConfig,
    out_dir: Path,
    workers: int = 1,
    progress: Callable[[EpisodeRow, list[EpisodeRow]], None] | None = None,
) -> list[EpisodeRow]:
    """Run every job (skipping episodes already in ``out_dir``), appending rows as they finish.

    ``error`` rows of an earlier run are run again. With ``workers`` > 1 the episodes go to that
    many spawned processes; KeyboardInterrupt (SIGINT, or SIGTERM where the caller maps it so)
    stops them all within seconds, and every row taken so far is on disk."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    rows = [r for r in load_rows(out_dir) if r.scored]
    done = frozenset(r.key for r in rows)
    with RowSink(out_dir) as sink:

        def take(row: EpisodeRow | None) -> None:
            if row is None:
                return
            sink.write(row)
            rows.append(row)
            if progress:
                progress(row, rows)

        tasks = [(job, i, cfg, str(out_dir)) for job in jobs for i in job.episode_indices]
        if workers <= 1:
            runner = _EpisodeRunner()
            try:
                for job, i, *rest in tasks:
                    take(runner.run(job, i, *rest, done))
            finally:
                runner.close()
        else:
            from functools import partial

            from lrognav.process_pool import run_in_workers

            run_in_workers(
                tasks,
                workers,
                partial(_EpisodeWorker, done),
                take,
                _lost_episode,
                deaths_per_task=WORKER_DEATHS_PER_EPISODE,
            )
    return rows


class _EpisodeWorker:
    """What a worker process runs: one runner, kept across its episodes."""

    def __init__(self, done: frozenset[tuple[str, str]]) -> None:
        self.done = done
        self.runner = _EpisodeRunner()

    def __call__(self, task: tuple, announce: Callable[[tuple], None]) -> EpisodeRow | None:
        job, index, cfg, out_dir = task
        return self.runner.run(
            job, index, cfg, out_dir, self.done, started=lambda *info: announce(info)
        )

    def close(self) -> None:
        self.runner.close()


def _lost_episode(task: tuple, info: tuple | None, reason: str) -> EpisodeRow:
    """The error row of an episode whose workers kept dying (named by the spec and the index
    when the worker died before it knew the episode)."""
    job, index = task[0], task[1]
    house, episode_id, target = info if info else (job.house_spec, f"#{index}", "")
    return error_row(house, episode_id, target, f"WorkerDied: {reason}")


# ---- summary ------------------------------------------------------------------------------


# Geodesic start-distance bands (m) for SR by distance: SemExp's val median is about 3 m.
DISTANCE_BANDS_M = ((1.0, 2.0), (2.0, 3.0), (3.0, 5.0), (5.0, 8.0), (8.0, math.inf))
# A long-term goal that moves further than this from one step to the next has switched (a goal
# re-chosen a few cells away, as a block boundary slides, is not a new goal).
GOAL_SWITCH_M = 1.0
# An episode with this many collisions counts as stuck (issue 14's bar for the closing note).
STUCK_COLLISIONS = 150


def band_name(lo_m: float, hi_m: float) -> str:
    return f"{lo_m:g}+ m" if math.isinf(hi_m) else f"{lo_m:g}-{hi_m:g} m"


def summarize(rows: list[EpisodeRow], seed: int = 0) -> dict:
    """SR, both SPLs, DTS (mean and 95 % bootstrap interval), overall, per target category and
    per start-distance band; collisions per episode.

    ``spl_semexp`` is SPL as SemExp and PONI compute it, with 1 m added to the start distance
    (the row's ``spl_poni``): use it wherever a number is compared with a paper. ``spl_strict``
    is SPL with the plain geodesic start distance (the row's ``spl``). ``spl`` and ``spl_poni``
    stay as aliases for readers of older results.

    ``error`` rows are not scored (``errors`` lists them); ``invalid_start`` rows are failures in
    every block but the distance bands (their distance was never a path's). ``starts`` counts
    the starts moved to where the body fits and those that could not be placed; ``fallback``
    the episodes a learned method explored with FBE.
    """
    errors = [r for r in rows if not r.scored]
    rows = [r for r in rows if r.scored]
    if not rows:
        raise ValueError(
            "no episodes to summarise"
            + (f" ({len(errors)} raised; see their error in {ROWS_FILE})" if errors else "")
        )

    def block(rs: list[EpisodeRow]) -> dict:
        out = {"episodes": len(rs)}
        for name, values in (
            ("sr", [float(r.success) for r in rs]),
            ("spl_semexp", [r.spl_poni for r in rs]),
            ("spl_strict", [r.spl for r in rs]),
            ("dts_m", [r.dts_m for r in rs]),
        ):
            mean, lo, hi = bootstrap_ci(values, seed=seed)
            out[name] = {"mean": mean, "ci95": [lo, hi]}
        out["spl"], out["spl_poni"] = out["spl_strict"], out["spl_semexp"]
        out["steps_mean"] = float(np.mean([r.steps for r in rs]))
        out["wall_s_per_episode"] = float(np.mean([r.wall_s for r in rs]))
        counted = [r.collisions for r in rs if r.collisions >= 0]
        if counted:
            out["collisions_mean"] = float(np.mean(counted))
            out["collisions_max"] = int(np.max(counted))
            out["episodes_stuck"] = int(sum(c >= STUCK_COLLISIONS for c in counted))
        switched = [r for r in rs if r.goal_switches >= 0 and r.steps > 0]
        if switched:
            out["goal_switches_per_100_steps"] = float(
                100.0 * sum(r.goal_switches for r in switched) / sum(r.steps for r in switched)
            )
        out["start_distance_m_mean"] = float(np.mean([r.start_distance_m for r in rs]))
        # how episodes ended; "stopped_outside" is a false stop (the agent called STOP away
        # from every goal), what a wrong label that reaches the map costs
        out["outcomes"] = {
            str(o): n for o in EpisodeOutcome if (n := sum(r.outcome == o for r in rs))
        }
        out["false_stops"] = out["outcomes"].get(str(EpisodeOutcome.STOPPED_OUTSIDE), 0)
        return out

    summary = {"all": block(rows), "per_category": {}, "per_distance_band": {}}
    for category in GOAL_CATEGORIES:
        rs = [r for r in rows if r.target == category]
        if rs:
            summary["per_category"][category] = block(rs)
    placed = [r for r in rows if r.outcome != EpisodeOutcome.INVALID_START]
    for lo, hi in DISTANCE_BANDS_M:
        rs = [r for r in placed if lo <= r.start_distance_m < hi]
        if rs:
            summary["per_distance_band"][band_name(lo, hi)] = block(rs)
    moved = [r.start_moved_m for r in placed if r.start_moved_m]
    summary["starts"] = {
        "moved": len(moved),
        "moved_max_m": float(max(moved, default=0.0)),
        "moved_median_m": float(np.median(moved)) if moved else 0.0,
        "invalid": len(rows) - len(placed),
        "not_known": sum(r.start_moved_m is None for r in placed),
        "snap_rule": "a start the body does not fit moves to the nearest cell centre where it "
        "fits within start_snap_m; one with none that near is an invalid_start row: success "
        "and SPL 0, DTS the goal distance where the episode put it (SemExp's largest distance "
        "plus one cell where that is unreachable or off the map)",
    }
    summary["errors"] = {
        "episodes": len(errors),
        "rows": [{"house": r.house, "episode_id": r.episode_id, "error": r.error} for r in errors],
    }
    summary["fallback"] = {"episodes": sum(r.fallback_reason is not None for r in rows)}
    sizes = [r.map_size_cells for r in placed if r.map_size_cells is not None]
    summary["maps"] = {
        "episodes": len(sizes),
        "smallest_cells": int(min(sizes, default=0)),
        "largest_cells": int(max(sizes, default=0)),
        "above_semexp": sum(s > SEMEXP_MAP_CELLS for s in sizes),
    }
    return summary


def format_summary(summary: dict, title: str) -> str:
    def fmt(b: dict, key: str, scale: float = 100.0, unit: str = "") -> str:
        v = b[key]
        return f"{v['mean'] * scale:6.1f}{unit} [{v['ci95'][0] * scale:5.1f}, {v['ci95'][1] * scale:5.1f}]"

    def collisions(b: dict) -> str:
        if "collisions_mean" not in b:
            return ""
        return f"{b['collisions_mean']:6.1f} / {b['collisions_max']:>3}"

    a = summary["all"]
    lines = [
        title,
        f"  episodes {a['episodes']}   SR {fmt(a, 'sr')}   SPL (SemExp, +1 m) {fmt(a, 'spl_semexp')}"
        f"   SPL (strict) {fmt(a, 'spl_strict')}   DTS {fmt(a, 'dts_m', 1.0, ' m')}",
        f"  steps per episode {a['steps_mean']:.0f}, {a['wall_s_per_episode']:.1f} s per episode"
        + (
            f"; collisions per episode {a['collisions_mean']:.1f} (max {a['collisions_max']}, "
            f"{a['episodes_stuck']} episodes with {STUCK_COLLISIONS} or more)"
            if "collisions_mean" in a
            else ""
        )
        + (
            f"; goal switches per 100 steps {a['goal_switches_per_100_steps']:.1f}"
            if "goal_switches_per_100_steps" in a
            else ""
        ),
        "  outcomes: "
        + ", ".join(f"{k} {v}" for k, v in a.get("outcomes", {}).items())
        + f" (false stops {a.get('false_stops', 0)})",
    ]
    starts = summary.get("starts", {})
    if starts.get("moved") or starts.get("invalid"):
        lines.append(
            f"  starts: {starts['moved']} moved to where the body fits"
            + (
                f" (max {starts['moved_max_m']:.2f} m, median {starts['moved_median_m']:.2f} m)"
                if starts["moved"]
                else ""
            )
            + f"; {starts['invalid']} could not be placed (invalid_start, scored as failures)"
        )
    maps = summary.get("maps", {})
    if maps.get("above_semexp"):
        lines.append(
            f"  maps: {maps['above_semexp']} of {maps['episodes']} larger than SemExp's "
            f"{SEMEXP_MAP_CELLS} cells to hold the house (up to {maps['largest_cells']}; "
            "--no-map-fit keeps them all at --map-size-cells)"
        )
    fallback = summary.get("fallback", {}).get("episodes", 0)
    if fallback:
        lines.append(f"  {fallback} episodes explored with FBE (fallback_reason in their rows)")
    errors = summary.get("errors", {"episodes": 0, "rows": []})
    if errors["episodes"]:
        lines.append(
            f"  {errors['episodes']} episodes raised and are not scored (the same --out runs "
            "them again):"
        )
        for e in errors["rows"][:10]:
            lines.append(f"    {e['house']}/{e['episode_id']}: {e['error']}")
        if errors["episodes"] > 10:
            lines.append(f"    ... {errors['episodes'] - 10} more in {ROWS_FILE}")
    header = (
        f"{'n':>4}  {'SR % [95% CI]':>22}  {'SPL SemExp % [95% CI]':>22}  "
        f"{'SPL strict % [95% CI]':>22}  {'DTS m [95% CI]':>22}  {'coll. mean/max':>14}"
    )
    for name, key in (("category", "per_category"), ("start distance", "per_distance_band")):
        lines += ["", f"  {name:<14} {header}"]
        for label, b in summary.get(key, {}).items():
            lines.append(
                f"  {label:<14} {b['episodes']:>4}  {fmt(b, 'sr'):>22}  {fmt(b, 'spl_semexp'):>22}  "
                f"{fmt(b, 'spl_strict'):>22}  {fmt(b, 'dts_m', 1.0):>22}  {collisions(b):>14}"
            )
    return "\n".join(lines)


def category_chart(summary: dict, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(12, 4), dpi=110)
    FigureCanvasAgg(fig)
    bars = (
        (-0.27, "sr", "SR"),
        (0.0, "spl_semexp", "SPL (SemExp, +1 m)"),
        (0.27, "spl_strict", "SPL (strict)"),
    )
    panels = (("per_category", "per category"), ("per_distance_band", "per start distance"))
    for i, (key, what) in enumerate(panels):
        groups = summary.get(key, {})
        ax = fig.add_subplot(1, 2, i + 1)
        names = list(groups)
        x = np.arange(len(names))
        for offset, metric, label in bars:
            blocks = [groups[c].get(metric) or groups[c]["spl"] for c in names]
            means = np.array([b["mean"] for b in blocks]) * 100
            lo = np.array([b["ci95"][0] for b in blocks]) * 100
            hi = np.array([b["ci95"][1] for b in blocks]) * 100
            ax.bar(x + offset, means, 0.27, yerr=[means - lo, hi - means], capsize=2, label=label)
        ax.set_xticks(x, [f"{c}\n(n={groups[c]['episodes']})" for c in names], fontsize=7)
        ax.set_ylabel("% (95% bootstrap CI)")
        ax.set_ylim(0, 100)
        ax.set_title(f"{title}: {what}", fontsize=9)
        if i == 0:
            ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)


def write_results(rows: list[EpisodeRow], summary: dict, meta: dict, out_dir: Path) -> Path:
    path = Path(out_dir) / RESULTS_FILE
    payload = {
        "meta": meta,
        "summary": summary,
        "episodes": [{k: v for k, v in asdict(r).items() if k != "actions"} for r in rows],
    }
    path.write_text(json.dumps(payload, indent=2))
    return path
