"""Labelled room frames: rendered camera views of houses, each with the room under its view centre.

Consumes houses (:class:`~lrognav.world.house.House`, any source) and a renderer (the MuJoCo one
by default, with whatever options it takes, e.g. an appearance setting); produces
:class:`RoomFrames`: RGB images, the room (``GIBSON_ROOMS`` index) the camera looks at, and where
each frame came from, savable as one ``.npz``. The room classifiers train on these frames
(:mod:`lrognav.training.rooms`) and are scored on them (:func:`lrognav.learning.rooms_eval`).

Label rule (the room "the camera sees"): the central ray of the camera is horizontal at camera
height and hits a surface at the depth ``d`` of the image centre (the median of the central 3x3
valid depths). The label is the room of the last cell along that ray, walking back from the hit
point towards the camera, that lies inside a room: the hit surface is usually a wall, which
belongs to no room, and the room in front of it is what the view shows. A frame whose centre has
no depth reading (nothing within ``depth_max_m``, or a surface nearer than ``depth_min_m``)
or whose ray crosses no room cell has no label (-1) and is not kept. The true pose is used,
never the odometry: this is ground truth for training and scoring.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from lrognav.categories import GIBSON_ROOMS
from lrognav.errors import LrognavError
from lrognav.world.house import NO_INSTANCE, House

FORMAT = "lrognav.room_frames/1"
# Steps of the walk back along the central ray: half a 5 cm cell, so no cell is skipped.
RAY_STEP_M = 0.025


class RoomFramesError(LrognavError, ValueError):
    """A frames file that is missing, malformed or of another format."""


def centre_depth_m(depth_m: np.ndarray) -> float:
    """The depth at the image centre: the median of the valid readings in the central 3x3
    pixels (0 when none is valid)."""
    h, w = depth_m.shape
    r, c = h // 2, w // 2
    patch = depth_m[max(r - 1, 0) : r + 2, max(c - 1, 0) : c + 2]
    valid = patch[patch > 0]
    return float(np.median(valid)) if valid.size else 0.0


def view_centre_room(house: House, x_m: float, y_m: float, yaw_rad: float, depth_m: float) -> int:
    """``GIBSON_ROOMS`` index of the room under the view centre of a camera at ``(x_m, y_m)``
    looking along ``yaw_rad`` whose central ray hits a surface ``depth_m`` ahead; -1 when
    ``depth_m`` is not positive or no cell along the ray is in a room."""
    if not depth_m > 0:
        return -1
    dx, dy = math.cos(yaw_rad), math.sin(yaw_rad)
    category_of = {r.instance_id: GIBSON_ROOMS.index(r.category) for r in house.rooms}
    for t in np.arange(depth_m, -1e-9, -RAY_STEP_M):
        row, col = house.world_to_cell(x_m + t * dx, y_m + t * dy)
        if not house.in_bounds(row, col):
            continue
        instance = int(house.room_map[row, col])
        if instance != NO_INSTANCE and instance in category_of:
            return category_of[instance]
    return -1


@dataclass(frozen=True)
class RoomFrames:
    """``rgb`` (N, H, W, 3) uint8; ``room`` (N,) int64 ``GIBSON_ROOMS`` indices, the room under
    the view centre (the label); ``agent_room`` (N,) the room of the camera's own cell (what
    the simulator reports as ``truth_room``; -1 between rooms); ``house`` (N,) the house name
    of each frame; ``pose`` (N, 3) the true ``x_m, y_m, yaw_rad``. Optional (``room-frames
    --with-labels``; None otherwise): ``depth_m`` (N, H, W) float32 and ``labels`` (N, H, W)
    uint8, the simulator's per-pixel object labels, which a backend that reads objects
    (``cooccurrence``) needs: its ``gt`` segmenter reads the labels, ``rednet`` the RGB-D."""

    rgb: np.ndarray
    room: np.ndarray
    agent_room: np.ndarray
    house: np.ndarray
    pose: np.ndarray
    meta: Mapping[str, Any]
    depth_m: np.ndarray | None = None
    labels: np.ndarray | None = None

    def __post_init__(self) -> None:
        n = len(self.rgb)
        if self.rgb.ndim != 4 or self.rgb.shape[-1] != 3 or self.rgb.dtype != np.uint8:
            raise RoomFramesError(f"rgb must be (N, H, W, 3) uint8, got {self.rgb.shape}")
        for name in ("room", "agent_room", "house", "pose"):
            if len(getattr(self, name)) != n:
                raise RoomFramesError(f"{name} has {len(getattr(self, name))} rows, rgb {n}")
        if n and (self.room.min() < 0 or self.room.max() >= len(GIBSON_ROOMS)):
            raise RoomFramesError("room labels must be GIBSON_ROOMS indices")
        if (self.depth_m is None) != (self.labels is None):
            raise RoomFramesError("depth_m and labels come together or not at all")
        for name in ("depth_m", "labels"):
            value = getattr(self, name)
            if value is not None and value.shape != self.rgb.shape[:3]:
                raise RoomFramesError(f"{name} has shape {value.shape}, rgb {self.rgb.shape}")

    @property
    def has_labels(self) -> bool:
        return self.labels is not None

    def __len__(self) -> int:
        return len(self.rgb)

    def frame_args(self) -> Callable[[int], dict[str, Any]]:
        """Frame ``i`` as :class:`~lrognav.stages.Frame` keyword arguments: RGB, the camera,
        and the depth and simulator labels (``truth_labels``) where the file has them."""
        hfov_rad = math.radians(float(self.meta.get("hfov_deg", RoomFrameSettings.hfov_deg)))
        height_m = float(self.meta.get("camera_height_m", RoomFrameSettings.camera_height_m))

        def args(i: int) -> dict[str, Any]:
            return {
                "rgb": self.rgb[i],
                "depth_m": None if self.depth_m is None else self.depth_m[i],
                "truth_labels": None if self.labels is None else self.labels[i],
                "hfov_rad": hfov_rad,
                "camera_height_m": height_m,
            }

        return args

    def counts(self) -> np.ndarray:
        """Frames per room, (19,)."""
        return np.bincount(self.room, minlength=len(GIBSON_ROOMS))

    def save(self, path: str | Path) -> None:
        import json

        np.savez_compressed(
            path,
            format=np.array(FORMAT),
            rooms=np.array(GIBSON_ROOMS),
            rgb=self.rgb,
            room=self.room,
            agent_room=self.agent_room,
            house=self.house.astype(str),
            pose=self.pose,
            meta=np.array(json.dumps(dict(self.meta), sort_keys=True)),
            **(
                {"depth_m": self.depth_m.astype(np.float32), "labels": self.labels}
                if self.has_labels
                else {}
            ),
        )

    @classmethod
    def load(cls, path: str | Path) -> RoomFrames:
        import json
        import zipfile

        path = Path(path)
        if not path.is_file():
            raise RoomFramesError(f"room frames {path}: no such file")
        try:
            with np.load(path, allow_pickle=False) as data:
                if "format" not in data or str(data["format"]) != FORMAT:
                    raise RoomFramesError(f"room frames {path}: not a {FORMAT} file")
                if tuple(str(r) for r in data["rooms"]) != GIBSON_ROOMS:
                    raise RoomFramesError(f"room frames {path}: another room vocabulary")
                return cls(
                    rgb=data["rgb"],
                    room=data["room"].astype(np.int64),
                    agent_room=data["agent_room"].astype(np.int64),
                    house=data["house"],
                    pose=data["pose"],
                    meta=json.loads(str(data["meta"])),
                    depth_m=data.get("depth_m"),
                    labels=data["labels"].astype(np.uint8) if "labels" in data else None,
                )
        except (OSError, ValueError, KeyError, zipfile.BadZipFile) as exc:
            if isinstance(exc, RoomFramesError):
                raise
            raise RoomFramesError(f"room frames {path}: unreadable ({exc})") from None

    @staticmethod
    def concatenate(parts: Iterable[RoomFrames], meta: Mapping[str, Any]) -> RoomFrames:
        parts = list(parts)
        if not parts:
            raise RoomFramesError("no frames to join")
        with_labels = all(p.has_labels for p in parts)
        return RoomFrames(
            rgb=np.concatenate([p.rgb for p in parts]),
            room=np.concatenate([p.room for p in parts]),
            agent_room=np.concatenate([p.agent_room for p in parts]),
            house=np.concatenate([p.house for p in parts]),
            pose=np.concatenate([p.pose for p in parts]),
            meta=meta,
            depth_m=np.concatenate([p.depth_m for p in parts]) if with_labels else None,
            labels=np.concatenate([p.labels for p in parts]) if with_labels else None,
        )


@dataclass(frozen=True)
class RoomFrameSettings:
    """Camera of the rendered frames (the evaluation's default camera) and renderer options
    passed through to the renderer as keyword arguments (e.g. an appearance setting);
    ``with_labels`` keeps each frame's depth and ground-truth labels too (the labels' pass
    draws no random number, so the same seed gives the same frames either way)."""

    width: int = 160
    height: int = 120
    hfov_deg: float = 79.0
    camera_height_m: float = 0.88
    renderer_options: tuple[tuple[str, Any], ...] = ()
    with_labels: bool = False


RendererFactory = Callable[[House, RoomFrameSettings], Any]


def mujoco_factory(house: House, settings: RoomFrameSettings) -> Any:
    from lrognav.world.render import Renderer

    return Renderer(
        house,
        width=settings.width,
        height=settings.height,
        hfov_deg=settings.hfov_deg,
        camera_height_m=settings.camera_height_m,
        **dict(settings.renderer_options),
    )


def sample_house_frames(
    house: House,
    n_frames: int,
    seed: int,
    settings: RoomFrameSettings = RoomFrameSettings(),
    renderer_factory: RendererFactory = mujoco_factory,
    max_tries_per_frame: int = 20,
) -> RoomFrames:
    """``n_frames`` labelled frames from uniformly random navigable cells and headings of
    ``house`` (fewer when unlabelled views keep failing: a house without rooms gives none).
    Depends only on (house, seed, settings)."""
    rng = np.random.default_rng(seed)
    rows, cols = np.nonzero(house.navigable)
    rgb: list[np.ndarray] = []
    room: list[int] = []
    agent_room: list[int] = []
    pose: list[tuple[float, float, float]] = []
    depth: list[np.ndarray] = []
    labels: list[np.ndarray] = []
    if len(rows) and house.rooms and n_frames > 0:
        renderer = renderer_factory(house, settings)
        try:
            for _ in range(n_frames * max_tries_per_frame):
                if len(rgb) >= n_frames:
                    break
                k = int(rng.integers(len(rows)))
                x, y = house.cell_to_world(rows[k], cols[k])
                yaw = float(rng.uniform(-math.pi, math.pi))
                frame = renderer.render(x, y, yaw, labels=settings.with_labels)
                label = view_centre_room(house, x, y, yaw, centre_depth_m(frame.depth_m))
                if label < 0:
                    continue
                rgb.append(frame.rgb)
                room.append(label)
                agent_room.append(house.room_category_at(x, y))
                pose.append((x, y, yaw))
                if settings.with_labels:
                    depth.append(np.asarray(frame.depth_m, np.float32))
                    labels.append(np.asarray(frame.labels, np.uint8))
        finally:
            renderer.close()
    shape = (0, settings.height, settings.width, 3)
    extra = {}
    if settings.with_labels:
        extra = {
            "depth_m": np.stack(depth) if depth else np.zeros(shape[:3], np.float32),
            "labels": np.stack(labels) if labels else np.zeros(shape[:3], np.uint8),
        }
    return RoomFrames(
        rgb=np.stack(rgb) if rgb else np.zeros(shape, np.uint8),
        room=np.asarray(room, np.int64),
        agent_room=np.asarray(agent_room, np.int64),
        house=np.asarray([house.name] * len(rgb), dtype=str),
        pose=np.asarray(pose, np.float64).reshape(-1, 3),
        meta={"houses": [house.name], "seed": seed},
        **extra,
    )


def house_seed(seed: int, house_name: str) -> int:
    """A per-house seed that does not depend on the order of the houses."""
    return int(np.random.SeedSequence([seed, *house_name.encode()]).generate_state(1)[0])


def render_frames(
    houses: Iterable[House],
    frames_per_house: int,
    seed: int,
    settings: RoomFrameSettings = RoomFrameSettings(),
    renderer_factory: RendererFactory = mujoco_factory,
    progress: Callable[[str, int], None] | None = None,
) -> RoomFrames:
    """Frames of every house (``frames_per_house`` each), in the given order."""
    parts, names = [], []
    for house in houses:
        part = sample_house_frames(
            house, frames_per_house, house_seed(seed, house.name), settings, renderer_factory
        )
        parts.append(part)
        names.append(house.name)
        if progress is not None:
            progress(house.name, len(part))
    meta = {
        "format": FORMAT,
        "houses": names,
        "frames_per_house": frames_per_house,
        "seed": seed,
        "width": settings.width,
        "height": settings.height,
        "hfov_deg": settings.hfov_deg,
        "camera_height_m": settings.camera_height_m,
        "renderer_options": {k: str(v) for k, v in settings.renderer_options},
        "with_labels": settings.with_labels,
        "label": "room under the view centre (lrognav.learning.rooms_frames)",
    }
    return RoomFrames.concatenate(parts, meta)
