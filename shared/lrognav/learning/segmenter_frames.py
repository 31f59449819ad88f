"""Frames for training the RedNet segmenter: rendered RGB-D views of houses with their labels.

Consumes house specs (``procedural:A-B``, ``gibson-training``, ``gibson:NAME``, as
``lrognav dataset build`` reads them) and :class:`SegmenterFrameSettings`; produces
:class:`SegmenterFrames` and, in a cache folder, one ``.npz`` per house and frame setting
(``rgb`` (N, h, w, 3) uint8, ``depth_m`` (N, h, w) float16, ``labels`` (N, h, w) uint8, at the
network's input size), named by the hash of everything that made it, so a rerun reuses what
exists and a change of settings renders anew. The trainer is :mod:`lrognav.training.segmenter`.

A pose is a random valid agent cell with a random heading, or (``object_fraction`` of them) a
valid cell 0.6-3 m from an object instance, facing it (a random pose in a house mostly sees
walls). The camera is the simulator's (160x120, 79 deg, 0.88 m); frames are resized to the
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

FRAMES_VERSION = "lrognav.segmenter_frames/1"
MIN_OBJECT_DISTANCE_M = 0.6
MAX_OBJECT_DISTANCE_M = 3.0
HEADING_NOISE_RAD = 0.3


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

    def __post_init__(self) -> None:
        if self.frames_per_house < 1:
            raise ValueError(f"frames per house must be >= 1, got {self.frames_per_house}")
        if not 0.0 <= self.object_fraction <= 1.0:
            raise ValueError(f"object_fraction must be in [0, 1], got {self.object_fraction}")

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


def sample_poses(house, n: int, rng: np.random.Generator, object_fraction: float):
    """``n`` camera poses ``(x_m, y_m, yaw_rad)``: random valid cells and headings, and
    ``object_fraction`` of them facing an object instance from 0.6-3 m."""
    from lrognav.world.body import DiscFootprint
    from lrognav.world.house import NO_INSTANCE

    valid = np.argwhere(DiscFootprint.for_agent(house).valid_cells)
    if len(valid) == 0:
        raise SegmenterFramesError(f"house {house.name}: no cell the agent can stand on")
    xs, ys = house.cell_to_world(valid[:, 0], valid[:, 1])  # elementwise on arrays
    centres = []
    for obj in house.objects:
        cells = np.argwhere(house.object_map == obj.instance_id)
        if obj.instance_id != NO_INSTANCE and len(cells):
            centres.append(house.cell_to_world(*cells.mean(axis=0)))
    poses = []
    for _ in range(n):
        if centres and rng.random() < object_fraction:
            cx, cy = centres[int(rng.integers(len(centres)))]
            d = np.hypot(xs - cx, ys - cy)
            near = np.flatnonzero((d >= MIN_OBJECT_DISTANCE_M) & (d <= MAX_OBJECT_DISTANCE_M))
            if len(near):
                i = int(near[rng.integers(len(near))])
                yaw = math.atan2(cy - ys[i], cx - xs[i]) + rng.normal(0.0, HEADING_NOISE_RAD)
                poses.append((float(xs[i]), float(ys[i]), float(yaw)))
                continue
        i = int(rng.integers(len(valid)))
        poses.append((float(xs[i]), float(ys[i]), float(rng.uniform(-math.pi, math.pi))))
    return poses


def render_house_frames(
    house, settings: SegmenterFrameSettings, rng: np.random.Generator
) -> SegmenterFrames:
    """``settings.frames_per_house`` frames of ``house`` at the network's input size."""
    from lrognav.perception.rednet import N_LABELS, resize_frame, resize_labels
    from lrognav.world.render import Renderer

    w, h = settings.input_width, settings.input_height
    n = settings.frames_per_house
    rgb = np.empty((n, h, w, 3), np.uint8)
    depth = np.empty((n, h, w), np.float32)
    labels = np.empty((n, h, w), np.uint8)
    poses = sample_poses(house, n, rng, settings.object_fraction)
    with Renderer(
        house,
        width=settings.camera_width,
        height=settings.camera_height,
        hfov_deg=settings.hfov_deg,
        camera_height_m=settings.camera_height_m,
        **dict(settings.render_options),
    ) as renderer:
        for k, pose in enumerate(poses):
            f = renderer.render(*pose)
            rgb[k], depth[k] = resize_frame(f.rgb, f.depth_m, w, h)
            lab = resize_labels(f.labels, w, h)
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
    return SegmenterFrames(
        np.concatenate([p.rgb for p in parts]),
        np.concatenate([p.depth_m for p in parts]),
        np.concatenate([p.labels for p in parts]),
        [h for p in parts for h in p.houses],
    )
