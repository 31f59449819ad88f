"""A virtual camera: the embedded world rendered at the pose a base's odometry reports.

Consumes a :class:`~lrognav.world.house.House`, an :class:`~lrognav.world.episodes.Episode` and
the base's odometry poses (in the odometry frame, whatever its origin); produces
:class:`CameraFrame` records (RGB, metric depth, ground-truth labels, the pose in the house
frame, the step index) and, once STOP is called or the step limit is reached, the episode's
:class:`~lrognav.world.metrics.EpisodeResult` from the SemExp scorer the simulator uses.

Frames: the odometry pose read at :meth:`VirtualCamera.reset` is taken to be the episode's start
pose, so ``house = start * inverse(odom_at_reset) * odom`` (:class:`OdometryAnchor`). Unlike
:class:`~lrognav.world.simulator.Simulator`, nothing here moves an agent: the base moves itself
(a virtual or real Kobuki), so walls do not stop it. A frame whose pose leaves the agent's
footprint outside the navigable floor is flagged ``off_floor`` (and counted), not corrected.

Steps: frame 0 comes with the reset; every later :meth:`VirtualCamera.capture` is one step (its
path increment is the planar distance from the previous frame's pose), and :meth:`stop` is one
more, scored where the base stands. The episode ends at STOP or after ``max_steps`` steps.
:meth:`VirtualCamera.resume` takes an episode up again in a new process (the camera restarted,
the base kept its odometry): the reset's odometry and the steps' poses scored again, unrendered.
Loading houses and renderers, starting and scoring episodes is the
:class:`~lrognav.world.episode_host.EpisodeHost`'s (the simulator's too); this module maps the
odometry into the house and flags frames off the floor.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np

from lrognav import messages as m
from lrognav.geometry import wrap_angle
from lrognav.mapping.projection import PinholeIntrinsics
from lrognav.world.body import AGENT_RADIUS_M, DiscFootprint
from lrognav.world.episode_host import EpisodeHost, FrameSource
from lrognav.world.episodes import Episode
from lrognav.world.house import House
from lrognav.world.metrics import GOAL_RADIUS_M, MAX_STEPS, STOP_TOLERANCE_M, EpisodeResult
from lrognav.world.simulator import mujoco_renderer


@dataclass(frozen=True)
class VirtualCameraConfig:
    """Camera and episode settings; the defaults are the simulator's (SemExp's Gibson camera)."""

    width: int = 640
    height: int = 480
    hfov_deg: float = 79.0
    camera_height_m: float = 0.88
    max_steps: int = MAX_STEPS
    radius_m: float = AGENT_RADIUS_M  # for the off-floor flag only
    goal_radius_m: float = GOAL_RADIUS_M
    stop_tolerance_m: float = STOP_TOLERANCE_M

    def __post_init__(self) -> None:
        if self.width < 16 or self.height < 16:
            raise ValueError(f"image size must be at least 16x16, got {self.width}x{self.height}")
        if not 0.0 < self.hfov_deg < 180.0:
            raise ValueError(f"hfov_deg must be in (0, 180), got {self.hfov_deg}")
        if self.camera_height_m <= 0 or self.max_steps <= 0:
            raise ValueError("camera_height_m and max_steps must be positive")

    def intrinsics(self) -> m.CameraIntrinsics:
        """The renderer's pinhole model (SemExp's ``get_camera_matrix`` rule)."""
        return PinholeIntrinsics.from_hfov(self.width, self.height, self.hfov_deg).to_message()


CameraRendererFactory = Callable[[House, VirtualCameraConfig], FrameSource]


# The simulator's factory: it reads only the camera fields, which this config shares.
mujoco_camera: CameraRendererFactory = mujoco_renderer


@dataclass(frozen=True)
class OdometryAnchor:
    """The rigid transform from the odometry frame to the house frame, fixed at a reset."""

    start: m.Pose2D  # the episode's start pose (house frame)
    odom_at_start: m.Pose2D  # what the odometry read then

    def to_house(self, odom: m.Pose2D) -> m.Pose2D:
        turn = self.start.yaw_rad - self.odom_at_start.yaw_rad
        dx, dy = odom.x_m - self.odom_at_start.x_m, odom.y_m - self.odom_at_start.y_m
        c, s = math.cos(turn), math.sin(turn)
        return m.Pose2D(
            x_m=self.start.x_m + c * dx - s * dy,
            y_m=self.start.y_m + s * dx + c * dy,
            yaw_rad=wrap_angle(odom.yaw_rad + turn),
        )


@dataclass(frozen=True)
class CameraFrame:
    """One capture. ``rgb`` (H, W, 3) uint8, ``depth_m`` (H, W) float32 (0 = no reading),
    ``labels`` (H, W) uint8; ``pose`` is in the house frame."""

    rgb: np.ndarray
    depth_m: np.ndarray
    labels: np.ndarray
    pose: m.Pose2D
    step: int
    distance_to_goal_m: float
    off_floor: bool


class VirtualCamera(EpisodeHost[VirtualCameraConfig]):
    """Renders one house at odometry poses and judges its episodes; reuse it across episodes.

    One instance per thread: the renderer's OpenGL context is bound to the thread that made it.
    """

    _LOAD_HINT = "load() or reset()"

    def __init__(
        self,
        config: VirtualCameraConfig | None = None,
        renderer_factory: CameraRendererFactory = mujoco_camera,
    ) -> None:
        super().__init__(config or VirtualCameraConfig(), renderer_factory)
        self._footprint: DiscFootprint | None = None
        self._anchor: OdometryAnchor | None = None
        self._pose: m.Pose2D | None = None
        self.off_floor_frames = 0

    # ---- houses and episodes ------------------------------------------------------------------
    def load(self, house: House) -> None:
        """Build the renderer for ``house`` (raises RenderError when rendering is impossible)."""
        self._load_house(house)

    def _fit(self, house: House) -> None:
        self._footprint = DiscFootprint.for_agent(house, self.config.radius_m)

    def _position(self) -> m.Pose2D | None:
        return self._pose

    def reset(self, house: House, episode: Episode, odom: m.Pose2D) -> CameraFrame:
        """Start ``episode``: the base, wherever its odometry says it is, is at the start pose."""
        self._start(house, episode, odom)
        return self._render(episode.start)

    def resume(
        self,
        house: House,
        episode: Episode,
        odom_at_start: m.Pose2D,
        steps: Iterable[tuple[m.Pose2D, bool]],
    ) -> None:
        """Take ``episode`` up where it was: started with the odometry at ``odom_at_start``,
        then ``steps`` (the odometry pose of each capture, and whether it was the STOP) scored
        again as :meth:`capture` and :meth:`stop` scored them, with nothing rendered. The anchor
        holds as long as the base kept its odometry. Steps past the episode's end are ignored."""
        self._start(house, episode, odom_at_start)
        self._check_floor(episode.start)
        for odom, stopped in steps:
            if not self.running:
                break
            pose = self.house_pose(odom)
            self._record(pose, stopped)
            if not stopped:  # a STOP renders nothing, so it is never a frame off the floor
                self._check_floor(pose)

    def _start(self, house: House, episode: Episode, odom: m.Pose2D) -> None:
        field = self._prepare(house, episode)
        start = episode.start
        self._begin(episode, field, start.x_m, start.y_m)
        self._anchor = OdometryAnchor(start=start, odom_at_start=odom)
        self._pose = start
        self.off_floor_frames = 0

    def house_pose(self, odom: m.Pose2D) -> m.Pose2D:
        if self._anchor is None:
            raise RuntimeError("no episode; call reset() first")
        return self._anchor.to_house(odom)

    def capture(self, odom: m.Pose2D) -> CameraFrame:
        """One step: the frame at the pose ``odom`` maps to."""
        self._check_running()
        pose = self.house_pose(odom)
        self._record(pose, stopped=False)
        return self._render(pose)

    def stop(self, odom: m.Pose2D) -> EpisodeResult:
        """The agent calls STOP where ``odom`` puts it: the last step, scored there."""
        self._check_running()
        self._record(self.house_pose(odom), stopped=True)
        return self._scorer.result()

    def _record(self, pose: m.Pose2D, stopped: bool) -> None:
        assert self._pose is not None
        step = math.hypot(pose.x_m - self._pose.x_m, pose.y_m - self._pose.y_m)
        self._score(pose.x_m, pose.y_m, step, stopped)
        self._pose = pose

    def _render(self, pose: m.Pose2D) -> CameraFrame:
        assert self._renderer is not None and self._footprint is not None
        frame = self._renderer.render(pose.x_m, pose.y_m, pose.yaw_rad)
        off_floor = self._check_floor(pose)
        return CameraFrame(
            rgb=frame.rgb,
            depth_m=frame.depth_m,
            labels=frame.labels,
            pose=pose,
            step=self.steps,
            distance_to_goal_m=self.distance_to_goal_m(),
            off_floor=off_floor,
        )

    def _check_floor(self, pose: m.Pose2D) -> bool:
        """Whether a frame at ``pose`` is off the floor (counted in :attr:`off_floor_frames`)."""
        assert self._footprint is not None
        off_floor = not self._footprint.is_valid(pose.x_m, pose.y_m)
        self.off_floor_frames += off_floor
        return off_floor

    # ---- lifetime -----------------------------------------------------------------------------
    def close(self) -> None:
        super().close()
        self._footprint = None
