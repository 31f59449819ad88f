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
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from lrognav import DEFAULT_GOAL_METHOD
from lrognav.categories import GOAL_CATEGORIES
from lrognav.mapping.mapper import HEIGHT_BAND_DEFAULT
from lrognav.messages import EpisodeOutcome
from lrognav.world.appearance import DEFAULT_APPEARANCE, check_appearance
from lrognav.world.metrics import bootstrap_ci

ROWS_FILE = "episodes.jsonl"
RESULTS_FILE = "results.json"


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
    map_size_cells: int = 480
    failure_pictures: bool = True
    height_band: str = HEIGHT_BAND_DEFAULT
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

    def __post_init__(self) -> None:
        from dataclasses import fields

        from lrognav import stages

        check_appearance(self.appearance)
        stages.backend(stages.StageKind.ROOMS, self.rooms)
        for kind, name, settings in (
            (stages.StageKind.GOAL, self.method, self.policy_settings),
            (stages.StageKind.SEGMENTER, self.perception, self.perception_settings),
        ):
            entry = stages.backend(kind, name)
            known = {f.name for f in fields(entry.settings)}
            unknown = sorted({k for k, _ in settings} - known)
            if unknown:
                raise ValueError(
                    f"{kind.value} backend {name!r} has no setting {', '.join(unknown)}; "
                    f"known: {', '.join(sorted(known)) or 'none'}"
                )
            # a bad value (policy=greedy, switch_margin=-1) fails here, not in every worker
            stages.settings_for(entry, dict(settings))

    def goal_settings(self) -> dict:
        """The goal backend's settings this evaluation sets (model path, then the others)."""
        out = {"model_path": self.model_path} if self.model_path else {}
        out.update(dict(self.policy_settings))
        return out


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
    # A learned method that could not run its model explored with FBE; why (None: it ran).
    fallback_reason: str | None = None

    def __post_init__(self) -> None:
        # Rows read back from episodes.jsonl carry the outcome as its string ("" before it
        # could be None).
        if isinstance(self.outcome, str) and not isinstance(self.outcome, EpisodeOutcome):
            self.outcome = EpisodeOutcome(self.outcome) if self.outcome else None

    @property
    def key(self) -> tuple[str, str]:
        return self.house, self.episode_id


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
    maps: Path, episodes_dir: Path, rooms_dir: Path | None, n_episodes: int | None
) -> list[HouseJob]:
    """One job per ``<Scene>_episodes.json.gz``; with ``n_episodes``, the first N / houses of
    each file in file order."""
    from lrognav.world.episodes import load_episodes

    if not Path(maps).is_file():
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
        jobs.append(
            HouseJob(
                f"gibson:{name}",
                tuple(range(count)),
                episodes_file=str(f),
                maps=str(maps),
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
    ) -> EpisodeRow | None:
        """Episode ``index`` of ``job``; None when the job has no such episode or it is done."""
        from lrognav.agent import AgentConfig, ObjectNavAgent

        self._load(job, cfg)
        if index >= len(self._episodes):
            return None
        house, ep, sim = self._house, self._episodes[index], self._sim
        if (house.name, str(ep.episode_id)) in done:
            return None
        t0 = time.perf_counter()
        obs = sim.reset(house, ep)
        agent = ObjectNavAgent(
            AgentConfig(
                method=cfg.method,
                segmenter=cfg.perception,
                segmenter_settings=dict(cfg.perception_settings),
                seed=cfg.seed,
                map_size_cells=cfg.map_size_cells,
                height_band=cfg.height_band,
                policy_settings=cfg.goal_settings(),
                rooms=cfg.rooms,
                rooms_settings={"model_path": cfg.rooms_model_path} if cfg.rooms_model_path else {},
            )
        )
        agent.reset(ep.goal_category)
        actions, path = [], [(obs.pose.x_m, obs.pose.y_m)]
        hits: list[int] = []
        snapshot, cells = None, []  # the agent's own map and its path on it, for the picture
        while not obs.done:
            step = agent.act(sim.frame(obs))
            action, snapshot = step.action, step.snapshot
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
            actions=actions,
            collisions=len(hits),
            fallback_reason=getattr(agent.policy, "fallback_reason", None),
        )
        if cfg.failure_pictures and not r.success:
            last = getattr(agent.policy, "last_potentials", None)
            mapped = (snapshot, cells, last) if snapshot is not None and last is not None else None
            _failure_picture(house, path, row, Path(out_dir), hits, mapped)
        return row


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


def load_rows(out_dir: Path) -> list[EpisodeRow]:
    path = Path(out_dir) / ROWS_FILE
    if not path.is_file():
        return []
    rows = []
    for line in path.read_text().splitlines():
        if line.strip():
            rows.append(EpisodeRow(**json.loads(line)))
    return rows


def compare_runs(
    runs: list[tuple[str, list[EpisodeRow]]], seed: int = 0
) -> tuple[str, list[tuple[str, str]]]:
    """A markdown table of several runs on the episodes they all finished, and the paired
    differences of each run against the first (mean of per-episode differences, 95 % bootstrap
    interval): on the same episodes a paired interval is much narrower than two separate ones.

    Returns the table and the ``(house, episode_id)`` keys it covers."""
    if len(runs) < 1:
        raise ValueError("compare_runs needs at least one run")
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
    """Run every job (skipping episodes already in ``out_dir``), appending rows as they finish."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    rows = load_rows(out_dir)
    done = frozenset(r.key for r in rows)
    with open(out_dir / ROWS_FILE, "a") as sink:

        def take(row: EpisodeRow | None) -> None:
            if row is None:
                return
            sink.write(json.dumps(asdict(row)) + "\n")
            sink.flush()
            rows.append(row)
            if progress:
                progress(row, rows)

        tasks = [(job, i, cfg, str(out_dir), done) for job in jobs for i in job.episode_indices]
        if workers <= 1:
            runner = _EpisodeRunner()
            try:
                for job, i, *rest in tasks:
                    take(runner.run(job, i, *rest))
            finally:
                runner.close()
        else:
            import multiprocessing as mp

            # spawn: each worker makes its own EGL context; a forked one would share the parent's.
            # One episode per task, in order, so rows land (and the bar moves) per episode.
            with mp.get_context("spawn").Pool(workers) as pool:
                for row in pool.imap_unordered(_run_task, tasks, chunksize=1):
                    take(row)
    return rows


_WORKER_RUNNER: _EpisodeRunner | None = None


def _run_task(args) -> EpisodeRow | None:
    global _WORKER_RUNNER
    if _WORKER_RUNNER is None:
        _WORKER_RUNNER = _EpisodeRunner()
    return _WORKER_RUNNER.run(*args)


# ---- summary ------------------------------------------------------------------------------


# Geodesic start-distance bands (m) for SR by distance: SemExp's val median is about 3 m.
DISTANCE_BANDS_M = ((1.0, 2.0), (2.0, 3.0), (3.0, 5.0), (5.0, 8.0), (8.0, math.inf))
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
    """
    if not rows:
        raise ValueError("no episodes to summarise")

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
        out["start_distance_m_mean"] = float(np.mean([r.start_distance_m for r in rs]))
        return out

    summary = {"all": block(rows), "per_category": {}, "per_distance_band": {}}
    for category in GOAL_CATEGORIES:
        rs = [r for r in rows if r.target == category]
        if rs:
            summary["per_category"][category] = block(rs)
    for lo, hi in DISTANCE_BANDS_M:
        rs = [r for r in rows if lo <= r.start_distance_m < hi]
        if rs:
            summary["per_distance_band"][band_name(lo, hi)] = block(rs)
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
        ),
    ]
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
