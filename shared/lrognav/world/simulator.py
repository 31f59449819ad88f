"""The in-process ObjectNav simulator: a renderer, Habitat-style motion and SemExp scoring.

Consumes a :class:`~lrognav.world.house.House`, an :class:`~lrognav.world.episodes.Episode` and
then discrete actions (or velocity commands); produces :class:`Observation` records (RGB, metric
depth, ground-truth labels, true and odometry poses, step index, collision and done flags) and,
when the episode ends, its :class:`~lrognav.world.metrics.EpisodeResult`.

Episode rules (lrog_spec 2.3 and 8): every call of :meth:`Simulator.step` or
:meth:`Simulator.step_velocity` is one step; STOP ends the episode and is scored where the agent
stands; otherwise the episode ends after ``max_steps`` (500) steps. The metrics read the true
pose, never the odometry.

Rendering is delegated: ``renderer_factory(house, config)`` returns anything with
``render(x_m, y_m, yaw_rad) -> RenderedFrame`` and ``close()``; the default builds
:class:`lrognav.world.render.Renderer` (MuJoCo, imported only then). ``renderer_factory=None``
runs without images (the image fields are ``None``), for metric-only or map-only runs.
Loading houses and renderers, starting and scoring episodes is the
:class:`~lrognav.world.episode_host.EpisodeHost`'s (the virtual camera's too); this module places
and moves the agent.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np

from lrognav.messages import DiscreteAction, Pose2D
from lrognav.world.appearance import DEFAULT_APPEARANCE, check_appearance
from lrognav.world.body import AGENT_RADIUS_M, DiscFootprint
from lrognav.world.episode_host import EpisodeHost, FrameSource
from lrognav.world.episodes import START_SNAP_M, Episode, InvalidStartError, place_start
from lrognav.world.house import House
from lrognav.world.metrics import GOAL_RADIUS_M, MAX_STEPS, STOP_TOLERANCE_M, EpisodeResult
from lrognav.world.motion import (
    FORWARD_STEP_M,
    TURN_ANGLE_RAD,
    KinematicAgent,
    MotionConfig,
    MotionResult,
    OdometryNoise,
)

if TYPE_CHECKING:
    from lrognav.stages import Frame


@dataclass(frozen=True)
class SimulatorConfig:
    """Camera, motion and episode settings; defaults are SemExp's Gibson ObjectNav."""

    width: int = 640
    height: int = 480
    hfov_deg: float = 79.0
    camera_height_m: float = 0.88
    radius_m: float = AGENT_RADIUS_M
    # None: the body radius on free-floor houses, half a cell on Gibson navmesh floors
    # (lrognav.world.body.centre_clearance_m).
    clearance_m: float | None = None
    forward_step_m: float = FORWARD_STEP_M
    turn_angle_rad: float = TURN_ANGLE_RAD
    control_period_s: float = 0.05
    odometry_noise: OdometryNoise = OdometryNoise()
    max_steps: int = MAX_STEPS
    goal_radius_m: float = GOAL_RADIUS_M
    stop_tolerance_m: float = STOP_TOLERANCE_M
    # Episodes from other tools may start a little off this agent's valid set (a different
    # navmesh erosion); move such starts to the nearest valid cell centre within this distance
    # (lrognav.world.episodes.place_start; 0: refuse them). A start that fits never moves.
    start_snap_m: float = START_SNAP_M
    # Seeds the odometry noise of each episode together with the episode id, and each house's
    # random appearance together with the house name.
    seed: int = 0
    # lrognav.world.appearance: "random" materials and lights per house, or "category" (the
    # fixed look where colour gives the category away: pictures only).
    appearance: str = DEFAULT_APPEARANCE

    def __post_init__(self) -> None:
        check_appearance(self.appearance)

    def motion(self) -> MotionConfig:
        return MotionConfig(
            radius_m=self.radius_m,
            clearance_m=self.clearance_m,
            forward_step_m=self.forward_step_m,
            turn_angle_rad=self.turn_angle_rad,
            control_period_s=self.control_period_s,
            noise=self.odometry_noise,
        )


RendererFactory = Callable[[House, SimulatorConfig], FrameSource]


class CameraSettings(Protocol):
    width: int
    height: int
    hfov_deg: float
    camera_height_m: float


def mujoco_renderer(house: House, config: CameraSettings) -> FrameSource:
    """The default factory: :class:`lrognav.world.render.Renderer` with the config's camera
    (any config with these four fields: the simulator's, the virtual camera's) and, where the
    config has them (the simulator's), its ``appearance`` and ``seed``."""
    from lrognav.world.render import Renderer

    return Renderer(
        house,
        width=config.width,
        height=config.height,
        hfov_deg=config.hfov_deg,
        camera_height_m=config.camera_height_m,
        appearance=getattr(config, "appearance", DEFAULT_APPEARANCE),
        appearance_seed=getattr(config, "seed", 0),
    )


@dataclass(frozen=True)
class Observation:
    """What the agent gets after reset and after every step.

    ``rgb`` (H, W, 3) uint8, ``depth_m`` (H, W) float32 (0 = no reading), ``labels`` (H, W)
    uint8 (:mod:`lrognav.categories` label convention); all ``None`` without a renderer.
    ``displacement_m`` is what the last step actually moved (0 after reset).
    """

    rgb: np.ndarray | None
    depth_m: np.ndarray | None
    labels: np.ndarray | None
    pose: Pose2D
    odometry: Pose2D
    step: int
    collided: bool
    displacement_m: float
    done: bool
    goal_category: str
    distance_to_goal_m: float
    result: EpisodeResult | None = None


def _episode_seed(seed: int, episode_id: int | str) -> int:
    # A stable per-episode seed: Python's str hash is salted per process, so use the bytes.
    key = str(episode_id).encode()
    return int(np.random.SeedSequence([seed, *key]).generate_state(1)[0])


class Simulator(EpisodeHost[SimulatorConfig]):
    """One agent in one house at a time; reuse it across episodes (the renderer is kept)."""

    def __init__(
        self,
        config: SimulatorConfig | None = None,
        renderer_factory: RendererFactory | None = mujoco_renderer,
    ) -> None:
        super().__init__(config or SimulatorConfig(), renderer_factory)
        self._agent: KinematicAgent | None = None
        # How far the last reset moved the episode's start to where the body fits (0: it fit).
        self.start_moved_m = 0.0

    # ---- episodes -----------------------------------------------------------------------------
    @property
    def agent(self) -> KinematicAgent:
        if self._agent is None:
            raise RuntimeError("no agent; call reset() first")
        return self._agent

    @property
    def done(self) -> bool:
        # The scorer's flag even between episodes (the virtual camera's is False without one).
        return self._scorer.done

    def _fit(self, house: House) -> None:
        motion = self.config.motion()
        footprint = DiscFootprint.for_agent(house, motion.radius_m, motion.clearance_m)
        self._agent = KinematicAgent(footprint, motion)

    def _position(self) -> Pose2D | None:
        return self._agent.pose if self._agent is not None else None

    def reset(self, house: House, episode: Episode) -> Observation:
        """Start ``episode`` in ``house``; a start the body does not fit moves to the nearest
        cell where it does within ``start_snap_m`` (:attr:`start_moved_m` says how far).

        Raises :class:`InvalidStartError` when no such cell is that near, and
        :class:`~lrognav.world.metrics.UnreachableGoalError` when the goal cannot be reached."""
        self._episode = None  # even a reset refused for the wrong house ends the episode
        self.start_moved_m = 0.0
        field = self._prepare(house, episode)
        agent = self.agent
        start = episode.start
        placed = place_start(
            agent.footprint,
            start.x_m,
            start.y_m,
            self.config.start_snap_m,
            reachable=np.isfinite(field.distance_m),
        )
        if placed is None:
            raise InvalidStartError.of(episode, house.name, self.config.start_snap_m)
        start = Pose2D(x_m=placed.x_m, y_m=placed.y_m, yaw_rad=start.yaw_rad)
        agent.reset(start, seed=_episode_seed(self.config.seed, episode.episode_id))
        self._begin(episode, field, agent.pose.x_m, agent.pose.y_m)
        self.start_moved_m = placed.moved_m
        return self._observe(None)

    def step(self, action: DiscreteAction | int) -> Observation:
        """Apply one discrete action; STOP ends the episode."""
        action = DiscreteAction(action)
        self._check_running()
        motion = self.agent.step(action)
        return self._advance(motion, stopped=action == DiscreteAction.STOP)

    def step_velocity(
        self, linear_mps: float, angular_radps: float, duration_s: float
    ) -> Observation:
        """Hold a body velocity for ``duration_s`` (the continuous/robot mode); one step."""
        self._check_running()
        motion = self.agent.step_velocity(linear_mps, angular_radps, duration_s)
        return self._advance(motion, stopped=False)

    def _advance(self, motion: MotionResult, stopped: bool) -> Observation:
        self._score(motion.pose.x_m, motion.pose.y_m, motion.path_length_m, stopped)
        return self._observe(motion)

    def _observe(self, motion: MotionResult | None) -> Observation:
        agent = self.agent
        pose = agent.pose
        rgb = depth = labels = None
        if self._renderer is not None:
            frame = self._renderer.render(pose.x_m, pose.y_m, pose.yaw_rad)
            rgb, depth, labels = frame.rgb, frame.depth_m, frame.labels
        return Observation(
            rgb=rgb,
            depth_m=depth,
            labels=labels,
            pose=pose,
            odometry=agent.odometry_pose,
            step=self.steps,
            collided=bool(motion.collided) if motion else False,
            displacement_m=motion.displacement_m if motion else 0.0,
            done=self.done,
            goal_category=self.episode.goal_category if self._episode else "",
            distance_to_goal_m=self.distance_to_goal_m(),
            result=self.result(),
        )

    # ---- what a robot would see ---------------------------------------------------------------
    def frame(self, obs: Observation, stamp_ns: int = 0) -> Frame:
        """``obs`` as the agent's stages read it: the odometry pose (never the true one), the
        camera with its intrinsics, and the ground truth for ``gt`` backends: the labels and
        the room category of the agent's true cell (-1 between rooms: doorways, walls)."""
        from lrognav.stages import Frame

        intrinsics = getattr(self._renderer, "intrinsics", None)
        truth_room = (
            self._house.room_category_at(obs.pose.x_m, obs.pose.y_m)
            if self._house is not None
            else -1
        )
        return Frame(
            seq=obs.step,
            depth_m=obs.depth_m,
            pose=obs.odometry,
            hfov_rad=math.radians(self.config.hfov_deg),
            camera_height_m=self.config.camera_height_m,
            rgb=obs.rgb,
            intrinsics=intrinsics.to_message() if intrinsics is not None else None,
            truth_labels=obs.labels,
            truth_room=truth_room,
            stamp_ns=stamp_ns,
        )
