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
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from types import TracebackType
from typing import TYPE_CHECKING, Protocol

import numpy as np

from lrognav.messages import DiscreteAction, Pose2D
from lrognav.world.appearance import DEFAULT_APPEARANCE, check_appearance
from lrognav.world.body import AGENT_RADIUS_M, DiscFootprint
from lrognav.world.episodes import Episode
from lrognav.world.house import House
from lrognav.world.metrics import (
    GOAL_RADIUS_M,
    MAX_STEPS,
    STOP_TOLERANCE_M,
    EpisodeResult,
    EpisodeScorer,
    GoalDistanceField,
    StepRecord,
    goal_distance_field,
)
from lrognav.world.motion import (
    FORWARD_STEP_M,
    TURN_ANGLE_RAD,
    InvalidPoseError,
    KinematicAgent,
    MotionConfig,
    MotionResult,
    OdometryNoise,
)

if TYPE_CHECKING:
    from lrognav.stages import Frame
    from lrognav.world.render import RenderedFrame


class FrameSource(Protocol):
    """What the simulator needs from a renderer (``lrognav.world.render.Renderer`` fits)."""

    def render(self, x_m: float, y_m: float, yaw_rad: float) -> RenderedFrame: ...

    def close(self) -> None: ...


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
    # navmesh erosion); move such starts to the nearest valid cell centre within this distance.
    start_snap_m: float = 0.0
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


class Simulator:
    """One agent in one house at a time; reuse it across episodes (the renderer is kept)."""

    def __init__(
        self,
        config: SimulatorConfig | None = None,
        renderer_factory: RendererFactory | None = mujoco_renderer,
    ) -> None:
        self.config = config or SimulatorConfig()
        self._factory = renderer_factory
        self._renderer: FrameSource | None = None
        self._house: House | None = None
        self._agent: KinematicAgent | None = None
        self._scorer = EpisodeScorer(
            self.config.max_steps,
            self.config.stop_tolerance_m,
            object_boundary_m=self.config.goal_radius_m,
        )
        self._episode: Episode | None = None
        self._field: GoalDistanceField | None = None

    # ---- lifetime -----------------------------------------------------------------------------
    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        self._house = None

    def __enter__(self) -> Simulator:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # ---- episodes -----------------------------------------------------------------------------
    @property
    def house(self) -> House:
        if self._house is None:
            raise RuntimeError("no house loaded; call reset() first")
        return self._house

    @property
    def episode(self) -> Episode:
        if self._episode is None:
            raise RuntimeError("no episode; call reset() first")
        return self._episode

    @property
    def agent(self) -> KinematicAgent:
        if self._agent is None:
            raise RuntimeError("no agent; call reset() first")
        return self._agent

    @property
    def done(self) -> bool:
        return self._scorer.done

    def _load_house(self, house: House) -> None:
        if house is self._house:
            return
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        # Cleared first so that a failing renderer factory leaves no half-loaded house behind.
        self._house = None
        motion = self.config.motion()
        footprint = DiscFootprint.for_agent(house, motion.radius_m, motion.clearance_m)
        self._agent = KinematicAgent(footprint, motion)
        if self._factory is not None:
            self._renderer = self._factory(house, self.config)
        self._house = house

    def reset(self, house: House, episode: Episode) -> Observation:
        """Start ``episode`` in ``house``; raises when the start or goal is unusable."""
        self._episode = None
        self._field = None
        if episode.house_name != house.name:
            raise ValueError(
                f"episode {episode.episode_id} is for house {episode.house_name!r}, "
                f"not {house.name!r}"
            )
        self._load_house(house)
        agent = self.agent
        field = goal_distance_field(house, episode.goal_category, self.config.goal_radius_m)
        start = episode.start
        if not agent.footprint.is_valid(start.x_m, start.y_m) and self.config.start_snap_m > 0:
            snapped = agent.footprint.nearest_valid(start.x_m, start.y_m, self.config.start_snap_m)
            if snapped is not None:
                start = Pose2D(x_m=snapped[0], y_m=snapped[1], yaw_rad=start.yaw_rad)
        try:
            agent.reset(start, seed=_episode_seed(self.config.seed, episode.episode_id))
        except InvalidPoseError as exc:
            raise InvalidPoseError(
                f"episode {episode.episode_id} in house {house.name}: {exc}"
            ) from None
        self._scorer.reset(field, agent.pose.x_m, agent.pose.y_m)
        self._episode = episode
        self._field = field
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

    @property
    def path_length_m(self) -> float:
        """Distance actually travelled in the current episode so far."""
        return float(self._scorer.path_length.get()) if self._episode is not None else 0.0

    def _check_running(self) -> None:
        if self._episode is None:
            raise RuntimeError("no episode; call reset() first")
        if self._scorer.done:
            raise RuntimeError(
                f"episode {self._episode.episode_id} is over; call reset() for the next one"
            )

    def _advance(self, motion: MotionResult, stopped: bool) -> Observation:
        self._scorer.update(
            StepRecord(
                x_m=motion.pose.x_m,
                y_m=motion.pose.y_m,
                path_increment_m=motion.path_length_m,
                stopped=stopped,
            )
        )
        return self._observe(motion)

    def _observe(self, motion: MotionResult | None) -> Observation:
        agent = self.agent
        pose = agent.pose
        rgb = depth = labels = None
        if self._renderer is not None:
            frame = self._renderer.render(pose.x_m, pose.y_m, pose.yaw_rad)
            rgb, depth, labels = frame.rgb, frame.depth_m, frame.labels
        done = self._scorer.done
        dist = self._field.at(pose.x_m, pose.y_m) if self._field is not None else math.inf
        return Observation(
            rgb=rgb,
            depth_m=depth,
            labels=labels,
            pose=pose,
            odometry=agent.odometry_pose,
            step=self._scorer.steps,
            collided=bool(motion.collided) if motion else False,
            displacement_m=motion.displacement_m if motion else 0.0,
            done=done,
            goal_category=self.episode.goal_category if self._episode else "",
            distance_to_goal_m=dist,
            result=self._scorer.result() if done else None,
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
