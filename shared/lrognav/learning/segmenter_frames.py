"""Frames for training the RedNet segmenter: rendered RGB-D views of houses with their labels.

Consumes house specs (``procedural:A-B``, ``gibson-training``, ``gibson:NAME``, as
``lrognav dataset build`` reads them) and :class:`SegmenterFrameSettings`; produces
:class:`SegmenterFrames` and, in a cache folder, one ``.npz`` per house and frame setting
(``rgb`` (N, h, w, 3) uint8, ``depth_m`` (N, h, w) float16, ``labels`` (N, h, w) uint8, at the
network's input size), named by the hash of everything that made it, so a rerun reuses what
exists and a change of settings renders anew. The trainer is :mod:`lrognav.training.segmenter`.

A pose is a random valid agent cell with a random heading, or (``object_fraction`` of them) a
valid cell ``min_object_distance_m``-``max_object_distance_m`` from an object instance, facing
it (a random pose in a house mostly sees walls). ``goal_fraction`` of the object poses aim at a
goal category drawn uniformly from those the house has (then an instance of it), so a category
with few instances (a toilet, a tv) is seen as often as chairs are; ``uniform_distance`` draws the
distance uniformly in the range first (then a cell near it), so the far views a target must be
found from are as common as near ones; ``visible_retries`` re-draws an object pose whose frame
shows no pixel of the object's category (it stood behind a wall). The camera is the simulator's (160x120, 79 deg, 0.88 m); frames are resized to the
network's input with the runtime's own :func:`lrognav.perception.rednet.resize_frame`, labels
nearest. Labels are the renderer's (0 none, object index + 1); anything beyond the 16 classes
(``LABEL_OTHER``) counts as none. ``render_options`` go to the renderer as keyword arguments
(an appearance switch, when the renderer has one, is one ``--render-set`` away).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from lrognav.categories import LABEL_NONE
from lrognav.errors import LrognavError
from lrognav.learning.dataset import HousePaths

# /2: poses and rendering interleave (an object pose is re-drawn when its frame misses it)
FRAMES_VERSION = "lrognav.segmenter_frames/2"
MIN_OBJECT_DISTANCE_M = 0.6
MAX_OBJECT_DISTANCE_M = 3.0
HEADING_NOISE_RAD = 0.3
DISTANCE_BAND_M = 0.25
MIN_VISIBLE_PIXELS = 12


class SegmenterFramesError(LrognavError, RuntimeError):
    """Frames that cannot be made: a house that does not load or has no cell to stand on."""


@dataclass(frozen=True)
class SegmenterFrameSettings:
    """How frames are made (everything that goes into a frame file's name)."""

    frames_per_house: int = 60
    seed: int = 0
    camera_width: int = 160
    camera_height: int = 120
    hfov_deg: float = 79.0
    camera_height_m: float = 0.88
    input_width: int = 128
    input_height: int = 96
    object_fraction: float = 0.5
    render_options: tuple[tuple[str, Any], ...] = ()
    min_object_distance_m: float = MIN_OBJECT_DISTANCE_M
    max_object_distance_m: float = MAX_OBJECT_DISTANCE_M
    goal_fraction: float = 0.0
    uniform_distance: bool = False
    visible_retries: int = 0

    def __post_init__(self) -> None:
        if self.frames_per_house < 1:
            raise ValueError(f"frames per house must be >= 1, got {self.frames_per_house}")
        for name in ("object_fraction", "goal_fraction"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        if not 0.0 <= self.min_object_distance_m < self.max_object_distance_m:
            raise ValueError(
                f"object distance range [{self.min_object_distance_m}, "
                f"{self.max_object_distance_m}] m is empty"
            )
        if self.visible_retries < 0:
            raise ValueError(f"visible_retries must be >= 0, got {self.visible_retries}")

    def file_key(self, spec: str) -> str:
        values = {"version": FRAMES_VERSION, "house": spec, **dataclasses.asdict(self)}
        values["render_options"] = [list(kv) for kv in self.render_options]
        text = json.dumps(values, sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:16]


@dataclass
class SegmenterFrames:
    rgb: np.ndarray  # (N, h, w, 3) uint8
    depth_m: np.ndarray  # (N, h, w) float32
    labels: np.ndarray  # (N, h, w) uint8
    houses: list[str] = field(default_factory=list)

    def __len__(self) -> int:
        return int(self.rgb.shape[0])


def _seed_of(spec: str, seed: int) -> int:
    return int.from_bytes(hashlib.sha256(f"{seed}:{spec}".encode()).digest()[:8], "little")


@dataclass(frozen=True)
class _Targets:
    """What object poses aim at: instance centres and categories, the valid cells' centres."""

    xs: np.ndarray
    ys: np.ndarray
    centres: list[tuple[float, float]]
    categories: list[str]


def _targets(house) -> _Targets:
    from lrognav.world.body import DiscFootprint
    from lrognav.world.house import NO_INSTANCE

    valid = np.argwhere(DiscFootprint.for_agent(house).valid_cells)
    if len(valid) == 0:
        raise SegmenterFramesError(f"house {house.name}: no cell the agent can stand on")
    xs, ys = house.cell_to_world(valid[:, 0], valid[:, 1])  # elementwise on arrays
    centres, categories = [], []
    for obj in house.objects:
        cells = np.argwhere(house.object_map == obj.instance_id)
        if obj.instance_id != NO_INSTANCE and len(cells):
            centres.append(house.cell_to_world(*cells.mean(axis=0)))
            categories.append(obj.category)
    return _Targets(np.asarray(xs), np.asarray(ys), centres, categories)


def _pick_instance(
    targets: _Targets, settings: SegmenterFrameSettings, rng: np.random.Generator
) -> int:
    from lrognav.categories import GOAL_CATEGORIES

    if settings.goal_fraction > 0 and rng.random() < settings.goal_fraction:
        goals = sorted({c for c in targets.categories if c in GOAL_CATEGORIES})
        if goals:
            category = goals[int(rng.integers(len(goals)))]
            members = [i for i, c in enumerate(targets.categories) if c == category]
            return members[int(rng.integers(len(members)))]
    return int(rng.integers(len(targets.centres)))


def _object_pose(
    targets: _Targets, k: int, settings: SegmenterFrameSettings, rng: np.random.Generator
) -> tuple[float, float, float] | None:
    """A valid cell in the distance range of instance ``k``, facing it; None if none is."""
    cx, cy = targets.centres[k]
    d = np.hypot(targets.xs - cx, targets.ys - cy)
    lo, hi = settings.min_object_distance_m, settings.max_object_distance_m
    near = np.flatnonzero((d >= lo) & (d <= hi))
    if not len(near):
        return None
    if settings.uniform_distance:
        band = near[np.abs(d[near] - rng.uniform(lo, hi)) <= DISTANCE_BAND_M]
        if len(band):
            near = band
    i = int(near[rng.integers(len(near))])
    xs, ys = targets.xs, targets.ys
    yaw = math.atan2(cy - ys[i], cx - xs[i]) + rng.normal(0.0, HEADING_NOISE_RAD)
    return float(xs[i]), float(ys[i]), float(yaw)


def _random_pose(targets: _Targets, rng: np.random.Generator) -> tuple[float, float, float]:
    i = int(rng.integers(len(targets.xs)))
    return float(targets.xs[i]), float(targets.ys[i]), float(rng.uniform(-math.pi, math.pi))


def sample_poses(house, n: int, rng: np.random.Generator, object_fraction: float):
    """``n`` camera poses ``(x_m, y_m, yaw_rad)``: random valid cells and headings, and
    ``object_fraction`` of them facing an object instance from 0.6-3 m (the first frames'
    sampling; :func:`render_house_frames` has the settings' full one)."""
    settings = SegmenterFrameSettings(object_fraction=object_fraction)
    targets = _targets(house)
    poses = []
    for _ in range(n):
        pose = None
        if targets.centres and rng.random() < object_fraction:
            pose = _object_pose(targets, _pick_instance(targets, settings, rng), settings, rng)
        poses.append(pose or _random_pose(targets, rng))
    return poses


def render_house_frames(
    house, settings: SegmenterFrameSettings, rng: np.random.Generator
) -> SegmenterFrames:
    """``settings.frames_per_house`` frames of ``house`` at the network's input size."""
    from lrognav.categories import LABEL_OFFSET, object_index
    from lrognav.perception.rednet import N_LABELS, resize_frame, resize_labels
    from lrognav.world.render import Renderer

    w, h = settings.input_width, settings.input_height
    n = settings.frames_per_house
    rgb = np.empty((n, h, w, 3), np.uint8)
    depth = np.empty((n, h, w), np.float32)
    labels = np.empty((n, h, w), np.uint8)
    targets = _targets(house)
    with Renderer(
        house,
        width=settings.camera_width,
        height=settings.camera_height,
        hfov_deg=settings.hfov_deg,
        camera_height_m=settings.camera_height_m,
        **dict(settings.render_options),
    ) as renderer:
        for k in range(n):
            frame = None
            if targets.centres and rng.random() < settings.object_fraction:
                instance = _pick_instance(targets, settings, rng)
                label = LABEL_OFFSET + object_index(targets.categories[instance])
                for _ in range(1 + settings.visible_retries):
                    pose = _object_pose(targets, instance, settings, rng)
                    if pose is None:
                        break
                    frame = renderer.render(*pose)
                    if np.count_nonzero(frame.labels == label) >= MIN_VISIBLE_PIXELS:
                        break
            if frame is None:
                frame = renderer.render(*_random_pose(targets, rng))
            rgb[k], depth[k] = resize_frame(frame.rgb, frame.depth_m, w, h)
            lab = resize_labels(frame.labels, w, h)
            labels[k] = np.where(lab < N_LABELS, lab, LABEL_NONE)
    return SegmenterFrames(rgb, depth, labels, [house.name] * n)


def load_frames(
    specs: Sequence[str],
    settings: SegmenterFrameSettings,
    cache_dir: Path,
    paths: HousePaths | None = None,
    log: Callable[[str], None] = print,
    progress: bool = True,
) -> SegmenterFrames:
    """The frames of every house, rendered once into ``cache_dir`` and read from there after."""
    from lrognav.world.sources import HouseSpecError, load_house

    paths = paths or HousePaths()
    cache_dir.mkdir(parents=True, exist_ok=True)
    parts: list[SegmenterFrames] = []
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(specs), unit="house", desc="frames", dynamic_ncols=True)
    rendered = 0
    t0 = time.perf_counter()
    for spec in specs:
        path = cache_dir / f"{spec.replace(':', '_')}-{settings.file_key(spec)}.npz"
        if not path.is_file():
            try:
                house = load_house(
                    spec, maps=paths.maps, rooms_dir=paths.rooms_dir, data_dir=paths.data_dir
                )
            except (HouseSpecError, ValueError) as exc:
                raise SegmenterFramesError(f"house {spec}: {exc}") from None
            frames = render_house_frames(
                house, settings, np.random.default_rng(_seed_of(spec, settings.seed))
            )
            tmp = path.with_name(path.stem + ".tmp.npz")
            np.savez_compressed(
                tmp,
                rgb=frames.rgb,
                depth_m=frames.depth_m.astype(np.float16),
                labels=frames.labels,
            )
            tmp.replace(path)
            rendered += 1
        with np.load(path) as data:
            parts.append(
                SegmenterFrames(
                    data["rgb"],
                    data["depth_m"].astype(np.float32),
                    data["labels"],
                    [spec] * len(data["rgb"]),
                )
            )
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    log(
        f"frames: {sum(len(p) for p in parts)} from {len(specs)} houses ({rendered} rendered, "
        f"{len(specs) - rendered} from {cache_dir}) in {time.perf_counter() - t0:.1f} s"
    )
    return concat_frames(parts)


def concat_frames(parts: Sequence[SegmenterFrames]) -> SegmenterFrames:
    """One frame set of several, in order."""
    return SegmenterFrames(
        np.concatenate([p.rgb for p in parts]),
        np.concatenate([p.depth_m for p in parts]),
        np.concatenate([p.labels for p in parts]),
        [h for p in parts for h in p.houses],
    )
