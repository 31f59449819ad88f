"""ObjectNav episodes in the SemExp format: load, convert, sample and write.

Consumes SemExp episode files (``<Scene>_episodes.json.gz``: gzip JSON ``{"episodes": [...]}``
with ``episode_id``, ``scene_id`` = ``gibson_semantic/<Scene>.glb``, ``start_position`` [x, y, z]
and ``start_rotation`` [x, y, z, w] in Habitat's frame, ``object_category``, ``object_id``,
``floor_id``) or a :class:`~lrognav.world.house.House` to sample from; produces
:class:`Episode` records with the start as a world pose, and episode files of the same format.

Frame conversion (Habitat y-up -> world z-up, see :mod:`lrognav.world.house`):
- position: world ``(x, y) = (z_h, x_h)``; ``y_h`` is the floor height, kept in the record.
- rotation: Habitat's agent looks along ``-z_h`` at identity rotation. A rotation by ``theta``
  about ``+y_h`` turns that forward vector into ``(x_h, z_h) = (-sin theta, -cos theta)``, which
  is world ``(x, y) = (-cos theta, -sin theta)``, so ``yaw = theta + pi``. Because the frame map
  is a proper rotation (+y_h goes to +z), "counter-clockwise seen from above" is the same sense
  in both frames. Examples: identity -> yaw pi (looking along -z_h = world -x); looking along
  +x_h (theta = -pi/2) -> yaw +pi/2 (world +y); looking along +z_h (theta = pi) -> yaw 0.
  The loader rotates ``(0, 0, -1)`` by the full quaternion and takes
  ``yaw = atan2(f_x_h, f_z_h)``, so non-normalised or sign-flipped quaternions work too.

Goal: every cell of the goal category (``House.category_mask``); object_id is the index in
``GOAL_CATEGORIES`` (SemExp's goal id; the map channel is ``object_id + 1``).

Sampler: starts at centres of cells where the agent fits
(:attr:`~lrognav.world.body.DiscFootprint.valid_cells` of
:meth:`~lrognav.world.body.DiscFootprint.for_agent`), in a 4-connected component of those
cells that contains a cell within the success distance of the goal region (so the agent can
succeed), with a geodesic start distance of at least ``min_geodesic_m``; goal categories
round-robin over those present and reachable in the house; uniform yaw; deterministic per seed.

Starts from other tools (:func:`place_start`): Habitat samples starts on its own navmesh, which
is not this body's valid set (SemExp's Gibson val set: 66 of 1,000 starts 0.01-0.18 m too close
to geometry this world draws). A start where the body does not fit moves to the nearest valid
cell centre within ``START_SNAP_M`` (preferring cells from which the goal can be reached); a
start with none that near cannot be placed (:class:`InvalidStartError`). A start that fits is
never moved. :func:`check_starts` reports all of it for an episode set before a run.
"""

from __future__ import annotations

import gzip
import json
import math
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from scipy import ndimage

from lrognav.categories import GOAL_CATEGORIES, goal_index
from lrognav.errors import LrognavError
from lrognav.geometry import wrap_angle
from lrognav.messages import Pose2D
from lrognav.world.body import AGENT_RADIUS_M, DiscFootprint
from lrognav.world.house import House
from lrognav.world.metrics import (
    GOAL_RADIUS_M,
    STOP_TOLERANCE_M,
    GoalDistanceField,
    UnreachableGoalError,
    goal_distance_field,
)
from lrognav.world.motion import InvalidPoseError

EPISODES_SUFFIX = "_episodes.json.gz"
_REQUIRED = ("episode_id", "scene_id", "start_position", "start_rotation", "object_category")


class EpisodeFormatError(LrognavError, ValueError):
    """An episode file or record that is not in the SemExp format."""


# ---- frame conversion ----------------------------------------------------------------------


def world_xy_from_habitat(position: Sequence[float]) -> tuple[float, float]:
    """World (x, y) of a Habitat position [x_h, y_h, z_h]."""
    x_h, _, z_h = (float(v) for v in position)
    return z_h, x_h


def habitat_position(x_m: float, y_m: float, height_m: float = 0.0) -> list[float]:
    """Habitat [x_h, y_h, z_h] of a world point at ``height_m`` (the floor height)."""
    return [float(y_m), float(height_m), float(x_m)]


def yaw_from_habitat_rotation(rotation_xyzw: Sequence[float]) -> float:
    """World yaw (rad, [-pi, pi)) of a Habitat agent rotation quaternion [x, y, z, w]."""
    q = np.asarray(rotation_xyzw, dtype=float)
    if q.shape != (4,) or not np.all(np.isfinite(q)):
        raise EpisodeFormatError(f"start_rotation must be 4 finite numbers [x, y, z, w], got {q}")
    norm = float(np.linalg.norm(q))
    if norm < 1e-9:
        raise EpisodeFormatError("start_rotation is a zero quaternion")
    u, w = q[:3] / norm, q[3] / norm
    v = np.array([0.0, 0.0, -1.0])
    t = 2.0 * np.cross(u, v)
    f = v + w * t + np.cross(u, t)
    horizontal = math.hypot(f[0], f[2])
    if horizontal < 0.5:
        raise EpisodeFormatError(
            f"start_rotation {list(q)} tilts the agent's view {math.degrees(math.acos(min(1.0, horizontal))):.0f} "
            "deg out of the floor plane; expected a rotation about the vertical y axis"
        )
    return wrap_angle(math.atan2(f[0], f[2]))


def habitat_rotation_from_yaw(yaw_rad: float) -> list[float]:
    """Habitat quaternion [x, y, z, w] (about +y_h, w >= 0) for a world yaw."""
    theta = wrap_angle(yaw_rad - math.pi)
    return [0.0, math.sin(theta / 2.0), 0.0, math.cos(theta / 2.0)]


# ---- records -------------------------------------------------------------------------------


@dataclass(frozen=True)
class Episode:
    """One ObjectNav episode: start pose (world), goal category, and the SemExp fields."""

    house_name: str
    episode_id: int | str
    start: Pose2D
    goal_category: str
    scene_id: str
    start_position: tuple[float, float, float]
    start_rotation: tuple[float, float, float, float]
    object_id: int
    floor_id: int = 0
    info: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        idx = goal_index(self.goal_category)
        if idx != self.object_id:
            raise EpisodeFormatError(
                f"episode {self.episode_id}: object_id {self.object_id} does not match "
                f"object_category {self.goal_category!r} (expected object_id {idx})"
            )

    @property
    def object_category(self) -> str:
        return self.goal_category

    def goal_mask(self, house: House) -> np.ndarray:
        """Every cell of the goal category in ``house``."""
        return house.category_mask(self.goal_category)

    def to_semexp(self) -> dict[str, Any]:
        record: dict[str, Any] = {
            "episode_id": self.episode_id,
            "scene_id": self.scene_id,
            "start_position": list(self.start_position),
            "start_rotation": list(self.start_rotation),
            "object_category": self.goal_category,
            "object_id": self.object_id,
            "floor_id": self.floor_id,
        }
        if self.info:
            record["info"] = dict(self.info)
        return record

    @classmethod
    def from_semexp(cls, record: dict[str, Any]) -> Episode:
        missing = [k for k in _REQUIRED if k not in record]
        if missing:
            raise EpisodeFormatError(
                f"episode {record.get('episode_id', '?')}: missing {', '.join(missing)}"
            )
        position = record["start_position"]
        if len(position) != 3:
            raise EpisodeFormatError(
                f"episode {record['episode_id']}: start_position must be [x, y, z], got {position}"
            )
        category = record["object_category"]
        if category not in GOAL_CATEGORIES:
            raise EpisodeFormatError(
                f"episode {record['episode_id']}: object_category {category!r} is not one of "
                f"{', '.join(GOAL_CATEGORIES)}"
            )
        x_m, y_m = world_xy_from_habitat(position)
        yaw = yaw_from_habitat_rotation(record["start_rotation"])
        return cls(
            house_name=scene_name(record["scene_id"]),
            episode_id=record["episode_id"],
            start=Pose2D(x_m=x_m, y_m=y_m, yaw_rad=yaw),
            goal_category=category,
            scene_id=record["scene_id"],
            start_position=tuple(float(v) for v in position),  # type: ignore[arg-type]
            start_rotation=tuple(float(v) for v in record["start_rotation"]),  # type: ignore[arg-type]
            object_id=int(record.get("object_id", goal_index(category))),
            floor_id=int(record.get("floor_id", 0)),
            info=dict(record.get("info", {})),
        )


def scene_name(scene_id: str) -> str:
    """``gibson_semantic/Allensville.glb`` -> ``Allensville``."""
    name = Path(scene_id).name
    return name[: -len(".glb")] if name.endswith(".glb") else name


def episodes_filename(house_name: str) -> str:
    """``<Scene>_episodes.json.gz``, with characters unsafe in file names replaced by ``_``."""
    return re.sub(r"[^A-Za-z0-9_.-]", "_", house_name) + EPISODES_SUFFIX


def load_episodes(path: str | Path) -> list[Episode]:
    """Episodes of a SemExp ``.json.gz`` (or plain ``.json``) file."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"episode file not found: {path}")
    opener = gzip.open if path.suffix == ".gz" else open
    try:
        with opener(path, "rt", encoding="utf-8") as fh:
            data = json.load(fh)
    except (OSError, EOFError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        # EOFError: a gzip stream cut short (a copy or a download that did not finish)
        raise EpisodeFormatError(f"{path}: not a (gzip) JSON episode file: {exc}") from exc
    if not isinstance(data, dict) or not isinstance(data.get("episodes"), list):
        raise EpisodeFormatError(f'{path}: expected {{"episodes": [...]}} at the top level')
    try:
        return [Episode.from_semexp(r) for r in data["episodes"]]
    except (EpisodeFormatError, ValueError, TypeError) as exc:
        raise EpisodeFormatError(f"{path}: {exc}") from exc


def write_episodes(path: str | Path, episodes: Iterable[Episode]) -> Path:
    """Write a SemExp episode file (gzip when the name ends in ``.gz``); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {"episodes": [e.to_semexp() for e in episodes]}
    opener = gzip.open if path.suffix == ".gz" else open
    with opener(path, "wt", encoding="utf-8") as fh:
        json.dump(payload, fh)
    return path


def scene_id_for(house: House) -> str:
    """SemExp ``scene_id`` of a house: ``gibson_semantic/<name>.glb`` for Gibson floors."""
    prefix = "gibson_semantic" if house.source == "gibson" else house.source
    return f"{prefix}/{house.name}.glb"


def check_episode(
    house: House,
    episode: Episode,
    radius_m: float = AGENT_RADIUS_M,
    clearance_m: float | None = None,
) -> None:
    """Raise ``ValueError`` unless ``episode`` starts where the agent fits and has a goal."""
    footprint = DiscFootprint.for_agent(house, radius_m, clearance_m)
    s = episode.start
    if not footprint.is_valid(s.x_m, s.y_m):
        raise ValueError(
            f"episode {episode.episode_id}: start ({s.x_m:.3f}, {s.y_m:.3f}) m is not a valid "
            f"position for the agent (clearance {footprint.radius_m} m) in house {house.name}"
        )
    if not episode.goal_mask(house).any():
        raise UnreachableGoalError(
            f"episode {episode.episode_id}: house {house.name} has no {episode.goal_category!r}"
        )


# ---- placing starts from other tools ------------------------------------------------------

# How far a start the body does not fit may move to a cell where it does (every entry point that
# places an agent from an episode file uses this default). 0.25 m covers the 0.01-0.18 m
# clearances of SemExp's Gibson val starts plus the half-cell diagonal to a cell centre (0.035 m).
START_SNAP_M = 0.25


class InvalidStartError(InvalidPoseError):
    """An episode start where the body does not fit, with no cell where it does near enough."""

    @classmethod
    def of(cls, episode: Episode, house_name: str, snap_m: float) -> InvalidStartError:
        s = episode.start
        return cls(
            f"episode {episode.episode_id} in house {house_name}: start ({s.x_m:.3f}, "
            f"{s.y_m:.3f}) m: the body does not fit there and no cell where it fits is within "
            f"{snap_m:g} m (start_snap_m)"
        )


@dataclass(frozen=True)
class StartPlacement:
    """Where the body starts: ``(x_m, y_m)``, ``moved_m`` from the episode's start (0: it fit)."""

    x_m: float
    y_m: float
    moved_m: float


def place_start(
    footprint: DiscFootprint,
    x_m: float,
    y_m: float,
    snap_m: float = START_SNAP_M,
    reachable: np.ndarray | None = None,
) -> StartPlacement | None:
    """Where the body starts for an episode start at ``(x_m, y_m)``.

    There, when the body fits; else the nearest centre of a cell where it fits within
    ``snap_m``, among the ``reachable`` cells (the goal's geodesic field is finite there) when
    any is that near; None when no cell is.
    """
    if not (math.isfinite(x_m) and math.isfinite(y_m)):
        return None
    if footprint.is_valid(x_m, y_m):
        return StartPlacement(x_m, y_m, 0.0)
    if not snap_m > 0:
        return None
    res = footprint.resolution_m
    h, w = footprint.shape
    u = (x_m - footprint.origin_x_m) / res
    v = (y_m - footprint.origin_y_m) / res
    reach = snap_m / res + 1.0
    c0, c1 = max(math.floor(u - reach), 0), min(math.ceil(u + reach), w)
    r0, r1 = max(math.floor(v - reach), 0), min(math.ceil(v + reach), h)
    if c0 >= c1 or r0 >= r1:
        return None  # the window lies off the grid (a start from another map)
    rows, cols = np.nonzero(footprint.valid_cells[r0:r1, c0:c1])
    rows, cols = rows + r0, cols + c0
    cx = footprint.origin_x_m + (cols + 0.5) * res
    cy = footprint.origin_y_m + (rows + 0.5) * res
    d = np.hypot(cx - x_m, cy - y_m)
    near = d <= snap_m
    if reachable is not None and (near & reachable[rows, cols]).any():
        near &= reachable[rows, cols]
    for i in np.flatnonzero(near)[np.argsort(d[near], kind="stable")]:
        # valid_cells is the rule at cell centres; the exact query decides (round-off at edges).
        if footprint.is_valid(float(cx[i]), float(cy[i])):
            return StartPlacement(float(cx[i]), float(cy[i]), float(d[i]))
    return None


def placed_episode(
    house: House,
    episode: Episode,
    footprint: DiscFootprint,
    snap_m: float = START_SNAP_M,
    goal_radius_m: float = GOAL_RADIUS_M,
) -> tuple[Episode, float]:
    """``episode`` with its start where the body fits (:func:`place_start`) and how far it
    moved; raises :class:`InvalidStartError` when it cannot be placed."""
    s = episode.start
    if math.isfinite(s.x_m) and math.isfinite(s.y_m) and footprint.is_valid(s.x_m, s.y_m):
        return episode, 0.0
    try:
        goal = goal_distance_field(house, episode.goal_category, goal_radius_m)
        reachable = np.isfinite(goal.distance_m)
    except UnreachableGoalError:
        reachable = None
    placed = place_start(footprint, s.x_m, s.y_m, snap_m, reachable)
    if placed is None:
        raise InvalidStartError.of(episode, house.name, snap_m)
    start = Pose2D(x_m=placed.x_m, y_m=placed.y_m, yaw_rad=s.yaw_rad)
    return replace(episode, start=start), placed.moved_m


def unplaced_distance_m(goal: GoalDistanceField, x_m: float, y_m: float) -> float:
    """The goal distance of a start that was never placed: the field's where it is finite, else
    SemExp's value for a cell the front does not reach (the largest distance plus one cell)."""
    d = goal.at(x_m, y_m)
    if math.isfinite(d):
        return d
    finite = goal.distance_m[np.isfinite(goal.distance_m)]
    return float(finite.max() if finite.size else 0.0) + goal.resolution_m


@dataclass(frozen=True)
class StartCheck:
    """One episode's start and goal as a run would find them (:func:`check_starts`).

    ``moved_m``: 0 when the body fits, None when it cannot be placed; ``goal_distance_m``:
    geodesic from the placed start (inf: unreachable; None: not placed or no such goal).
    """

    episode_id: int | str
    goal_category: str
    moved_m: float | None
    goal_distance_m: float | None
    problem: str = ""  # why it cannot run ("" when it can)


def check_starts(
    house: House,
    episodes: Sequence[Episode],
    snap_m: float = START_SNAP_M,
    radius_m: float = AGENT_RADIUS_M,
    clearance_m: float | None = None,
    goal_radius_m: float = GOAL_RADIUS_M,
) -> list[StartCheck]:
    """Place each episode's start as the simulator does and measure its goal distance."""
    footprint = DiscFootprint.for_agent(house, radius_m, clearance_m)
    fields: dict[str, GoalDistanceField | None] = {}
    out = []
    for e in episodes:
        if e.goal_category not in fields:
            try:
                fields[e.goal_category] = goal_distance_field(house, e.goal_category, goal_radius_m)
            except UnreachableGoalError:
                fields[e.goal_category] = None
        goal = fields[e.goal_category]
        reachable = np.isfinite(goal.distance_m) if goal is not None else None
        placed = place_start(footprint, e.start.x_m, e.start.y_m, snap_m, reachable)
        if placed is None:
            out.append(
                StartCheck(
                    e.episode_id,
                    e.goal_category,
                    None,
                    None,
                    f"start ({e.start.x_m:.2f}, {e.start.y_m:.2f}) m: no cell where the body "
                    f"fits within {snap_m:g} m",
                )
            )
            continue
        if goal is None:
            out.append(
                StartCheck(
                    e.episode_id,
                    e.goal_category,
                    placed.moved_m,
                    None,
                    f"house {house.name} has no {e.goal_category}",
                )
            )
            continue
        dist = goal.at(placed.x_m, placed.y_m)
        problem = "" if math.isfinite(dist) else f"no path to a {e.goal_category}"
        out.append(StartCheck(e.episode_id, e.goal_category, placed.moved_m, dist, problem))
    return out


# ---- sampling ------------------------------------------------------------------------------


# SemExp's Gibson val episodes (the ones papers report on): geodesic start distance to the goal
# region mean about 3.8 m, median about 3.0 m, max about 14.8 m (issue 14). The target is a
# log-normal cut to [1.0, 14.8] m whose parameters were fitted (grid search, 5 mm / 0.005 steps)
# so that the *cut* distribution has mean 3.80 m and median 3.00 m: scale 2.765 m, sigma 0.79.
SEMEXP_MAX_GEODESIC_M = 14.8
SEMEXP_LOG_SCALE_M = 2.765
SEMEXP_LOG_SIGMA = 0.79
DISTANCE_BIN_M = 0.25
# calibrate_bin_weights over the 25 Gibson training floors, 20 episodes each, 1.0-14.8 m in
# 0.25 m bins (2026-12-18). With them, seed 0: mean 3.85 m, median 2.92 m, max 13.96 m.
GIBSON_TRAIN_BIN_WEIGHTS = (
    1.0,
    1.0,
    1.0,
    1.0,
    1.0379,
    1.0379,
    1.0655,
    1.0655,
    1.0655,
    1.1033,
    1.1033,
    1.1546,
    1.1839,
    1.2453,
    1.2661,
    1.3039,
    1.3039,
    1.3202,
    1.379,
    1.423,
    1.4641,
    1.5066,
    1.6304,
    1.7561,
    1.8206,
    1.8473,
    1.9308,
    2.0526,
    2.1356,
    2.209,
    2.3258,
    2.4357,
    2.5551,
    2.6024,
    2.7989,
    2.9026,
    3.0236,
    3.1595,
    3.4483,
    3.5299,
    3.6736,
    4.0139,
    4.1221,
    4.386,
    5.1351,
    5.6951,
    5.6951,
    6.1933,
    6.1933,
    6.3974,
    6.6589,
    7.7005,
    8.7927,
    8.7927,
    8.7927,
    9.2752,
)


def semexp_distance_cdf(
    d_m: np.ndarray | float, lo_m: float = 1.0, hi_m: float = SEMEXP_MAX_GEODESIC_M
) -> np.ndarray:
    """CDF of the target start-distance distribution (log-normal cut to [lo_m, hi_m])."""
    from scipy.stats import lognorm

    dist = lognorm(s=SEMEXP_LOG_SIGMA, scale=SEMEXP_LOG_SCALE_M)
    d = np.clip(np.asarray(d_m, float), lo_m, hi_m)
    return (dist.cdf(d) - dist.cdf(lo_m)) / (dist.cdf(hi_m) - dist.cdf(lo_m))


@dataclass(frozen=True)
class SamplerConfig:
    """Constraints of sampled episodes (SemExp: at least 1 m geodesic start distance).

    ``distance_profile``: "semexp" draws each start distance from SemExp's Gibson val
    distribution (:func:`semexp_distance_cdf`): a 0.25 m distance bin with the target's mass,
    renormalised over the bins the house offers for the category, then a cell of that bin;
    "uniform" draws start cells uniformly (the rule before issue 14: mean 4.9 m, max 19.3 m).
    """

    min_geodesic_m: float = 1.0
    max_geodesic_m: float = SEMEXP_MAX_GEODESIC_M
    distance_profile: str = "semexp"
    # Per-bin weights on the target (calibrate_bin_weights); None: the target as it is.
    bin_weights: tuple[float, ...] | None = GIBSON_TRAIN_BIN_WEIGHTS
    radius_m: float = AGENT_RADIUS_M
    # None: lrognav.world.body.centre_clearance_m (body radius; half a cell on Gibson floors).
    clearance_m: float | None = None
    goal_radius_m: float = GOAL_RADIUS_M
    stop_tolerance_m: float = STOP_TOLERANCE_M
    categories: tuple[str, ...] = GOAL_CATEGORIES

    def __post_init__(self) -> None:
        if not 0 <= self.min_geodesic_m <= self.max_geodesic_m:
            raise ValueError(
                f"need 0 <= min_geodesic_m <= max_geodesic_m, got {self.min_geodesic_m}, "
                f"{self.max_geodesic_m}"
            )
        for c in self.categories:
            goal_index(c)
        if self.distance_profile not in ("semexp", "uniform"):
            raise ValueError(
                f"distance_profile must be 'semexp' or 'uniform', got {self.distance_profile!r}"
            )


def _start_candidates(
    house: House, config: SamplerConfig
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per usable category: (flat indices of start cells, their geodesic distances)."""
    footprint = DiscFootprint.for_agent(house, config.radius_m, config.clearance_m)
    valid = footprint.valid_cells
    labels, _ = ndimage.label(valid)
    out: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for category in config.categories:
        if not house.category_mask(category).any():
            continue
        dist = goal_distance_field(house, category, config.goal_radius_m).distance_m
        near = valid & (dist <= config.stop_tolerance_m + 1e-6)
        good = np.setdiff1d(np.unique(labels[near]), [0])
        if good.size == 0:
            continue
        ok = (
            np.isin(labels, good)
            & (dist >= config.min_geodesic_m)
            & (dist <= config.max_geodesic_m)
        )
        flat = np.flatnonzero(ok)
        if flat.size:
            out[category] = (flat, dist.ravel()[flat])
    return out


def sample_episodes(
    house: House, n: int, seed: int = 0, config: SamplerConfig | None = None
) -> list[Episode]:
    """``n`` episodes on ``house``, balanced over its reachable goal categories."""
    config = config or SamplerConfig()
    if n <= 0:
        raise ValueError(f"n must be positive, got {n}")
    candidates = _start_candidates(house, config)
    if not candidates:
        raise UnreachableGoalError(
            f"house {house.name}: none of {', '.join(config.categories)} can be reached from a "
            f"start at least {config.min_geodesic_m} m away"
        )
    # The house name joins the seed: with one seed for every house, houses would all drop the
    # same categories whenever n is not a multiple of the categories in reach.
    rng = np.random.default_rng([seed, *house.name.encode()])
    usable = [c for c in config.categories if c in candidates]
    order = [usable[i] for i in rng.permutation(len(usable))]
    height_m = float(house.meta.get("floor_height_m", 0.0))
    floor_id = int(house.meta.get("floor", 0))
    scene_id = scene_id_for(house)
    _, w = house.shape
    episodes = []
    for i in range(n):
        category = order[i % len(order)]
        cells, dists = candidates[category]
        j = _draw_start(rng, dists, config)
        row, col = divmod(int(cells[j]), w)
        x_m, y_m = house.cell_to_world(row, col)
        yaw = wrap_angle(float(rng.uniform(-math.pi, math.pi)))
        episodes.append(
            Episode(
                house_name=house.name,
                episode_id=i,
                start=Pose2D(x_m=x_m, y_m=y_m, yaw_rad=yaw),
                goal_category=category,
                scene_id=scene_id,
                start_position=tuple(habitat_position(x_m, y_m, height_m)),  # type: ignore[arg-type]
                start_rotation=tuple(habitat_rotation_from_yaw(yaw)),  # type: ignore[arg-type]
                object_id=goal_index(category),
                floor_id=floor_id,
                info={"geodesic_distance": round(float(dists[j]), 4)},
            )
        )
    return episodes


def distance_bins(config: SamplerConfig) -> tuple[np.ndarray, np.ndarray]:
    """(bin edges, target mass per bin) of the start-distance target."""
    lo = config.min_geodesic_m
    hi = min(config.max_geodesic_m, SEMEXP_MAX_GEODESIC_M)
    edges = np.arange(lo, hi + DISTANCE_BIN_M - 1e-9, DISTANCE_BIN_M)
    edges[-1] = hi
    return edges, np.diff(semexp_distance_cdf(edges, lo, hi))


def _bin_of(dists: np.ndarray, edges: np.ndarray) -> np.ndarray:
    return np.clip(np.searchsorted(edges, dists, side="right") - 1, 0, edges.size - 2)


def distance_offers(house: House, config: SamplerConfig | None = None) -> dict[str, np.ndarray]:
    """Per usable category, which distance bins the house has start cells in."""
    config = config or SamplerConfig()
    edges, mass = distance_bins(config)
    return {
        c: np.bincount(_bin_of(d, edges), minlength=mass.size) > 0
        for c, (_, d) in _start_candidates(house, config).items()
    }


def calibrate_bin_weights(
    offers: list[tuple[dict[str, np.ndarray], int]],
    config: SamplerConfig | None = None,
    iterations: int = 200,
) -> np.ndarray:
    """Bin weights that make a whole episode set's distances follow the target.

    A house offers each category only the distances its floor has, so drawing each episode
    from the target renormalised over what is offered over-weights short distances (on the 25
    training floors: mean 3.3 m, median 2.6 m). ``offers``: (``distance_offers`` of a house,
    episodes it gets). Iterative proportional fitting: weight *= target / expected.
    """
    config = config or SamplerConfig()
    _, mass = distance_bins(config)
    w = np.ones_like(mass)
    for _ in range(iterations):
        expected = np.zeros_like(mass)
        for by_cat, n in offers:
            if not by_cat:
                continue
            for offered in by_cat.values():
                p = np.where(offered, w * mass, 0.0)
                if p.sum() > 0:
                    expected += (n / len(by_cat)) * p / p.sum()
        expected /= max(expected.sum(), 1e-12)
        ratio = np.where(expected > 0, mass / np.maximum(expected, 1e-12), 1.0)
        w = np.clip(w * ratio, 1e-3, 1e3)
    return w / w[0]


def _draw_start(rng: np.random.Generator, dists: np.ndarray, config: SamplerConfig) -> int:
    """Index of a start among candidates at geodesic distances ``dists`` (see SamplerConfig)."""
    if config.distance_profile == "uniform":
        return int(rng.integers(dists.size))
    edges, mass = distance_bins(config)
    if config.bin_weights is not None and len(config.bin_weights) == mass.size:
        mass = mass * np.asarray(config.bin_weights, float)
    bins = _bin_of(dists, edges)
    offered = np.bincount(bins, minlength=mass.size) > 0
    p = np.where(offered, mass, 0.0)
    if p.sum() <= 0:
        return int(rng.integers(dists.size))
    b = int(rng.choice(mass.size, p=p / p.sum()))
    members = np.flatnonzero(bins == b)
    return int(members[rng.integers(members.size)])
