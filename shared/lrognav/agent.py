"""The ObjectNav agent as stages, composed in one process or run as services.

Consumes :class:`~lrognav.stages.Frame` s (RGB, depth, odometry pose, camera; in simulation the
ground-truth labels and true room too), an optional room belief and a target category; produces
discrete actions. Each stage is exactly what one service runs, and the messages between services
carry exactly a stage's inputs, so a distributed episode and an in-process episode take the same
actions:

    perception  Frame -> labels                        (services/perception, a Segmenter backend)
    mapping     Frame, labels -> MapSnapshot           (services/mapper, publishes SemanticMap)
    rooms       Frame -> RoomBelief                    (services/room_clip, a RoomClassifier backend)
    goal        MapSnapshot, room belief -> decision   (services/goal_predictor, a GoalPolicy backend)
    planning    MapSnapshot, goal -> action            (services/planner, ActionCommand)

The rooms stage runs only for a goal backend that reads ``perception/room``: here once per
frame before the goal step, drawn from a stream reset with the episode; in lock-step the
room_clip service publishes the same belief per frame and the goal predictor decides each map
with the belief of its own frame, so the two agree.

Backends come from :data:`lrognav.stages.BACKENDS`; the map snapshot and its uint8 wire form are
:mod:`lrognav.mapping.snapshot`. No Zenoh here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from lrognav import messages as m
from lrognav import stages
from lrognav.categories import (
    GOAL_CATEGORIES,
    ONLINE_CATEGORY_OFFSET,
    ONLINE_EXPLORED,
    ONLINE_OBSTACLE,
    goal_index,
)
from lrognav.mapping import MapperConfig, SemanticMapper
from lrognav.mapping.mapper import HEIGHT_BAND_DEFAULT
from lrognav.mapping.snapshot import MAP_SCALE, MapSnapshot, dequantize_map, quantize_map
from lrognav.planning import (
    GoalDecision,
    GridPose,
    LocalPlanner,
    PlannerConfig,
    PlanStep,
    target_cells,
)
from lrognav.stages import Frame, StageKind

ROOM_TOPIC = "perception/room"

__all__ = [
    "MAP_SCALE",
    "AgentConfig",
    "Frame",
    "MapSnapshot",
    "MappingStage",
    "ObjectNavAgent",
    "PlanningStage",
    "StepRecord",
    "dequantize_map",
    "goal_channels",
    "goal_mask_for",
    "goal_message",
    "mapper_config_for",
    "plan_key",
    "quantize_map",
]


def goal_channels(target: str) -> tuple[int, ...]:
    """The map channels the map-reading goal policies and the planner read."""
    return (ONLINE_OBSTACLE, ONLINE_EXPLORED, ONLINE_CATEGORY_OFFSET + goal_index(target))


# ---- stages -------------------------------------------------------------------------------


class MappingStage:
    """The mapper plus its wire form, kept up to date only where the last frame changed it
    (quantising the whole 20 x 480 x 480 map each step would cost more than mapping)."""

    def __init__(self, config: MapperConfig | None = None) -> None:
        self.mapper = SemanticMapper(config)
        shape = self.mapper.map.shape
        self._u8 = np.zeros(shape, np.uint8)
        self._f32 = np.zeros(shape, np.float32)

    @property
    def config(self) -> MapperConfig:
        return self.mapper.config

    def reset(self, pose: m.Pose2D) -> None:
        self.mapper.reset(pose.x_m, pose.y_m)
        for a in (self._u8, self._f32):
            a.setflags(write=True)
        self._u8[:] = quantize_map(self.mapper.map)
        self._f32[:] = dequantize_map(self._u8)

    def run(self, frame: Frame, labels: np.ndarray | None) -> MapSnapshot:
        if frame.depth_m is None or frame.pose is None:
            raise ValueError(f"frame {frame.seq}: the mapper needs depth and a pose")
        pose = frame.pose
        channels = self.mapper.update(frame.depth_m, labels, pose.x_m, pose.y_m, pose.yaw_rad)
        rows, cols = self.mapper.last_update_box or (slice(None), slice(None))
        for a in (self._u8, self._f32):
            a.setflags(write=True)
        self._u8[:, rows, cols] = quantize_map(channels[:, rows, cols])
        self._f32[:, rows, cols] = dequantize_map(self._u8[:, rows, cols])
        # Consumers get read-only views: the next frame updates these arrays in place.
        for a in (self._u8, self._f32):
            a.setflags(write=False)
        return MapSnapshot(
            seq=frame.seq,
            channels_u8=self._u8,
            resolution_m=self.mapper.config.resolution_m,
            origin_x_m=self.mapper.origin_x_m,
            origin_y_m=self.mapper.origin_y_m,
            pose=pose,
            channels=self._f32,
        )


def mapper_config_for(
    hfov_rad: float,
    camera_height_m: float,
    map_size_cells: int = 480,
    intrinsics: m.CameraIntrinsics | None = None,
    height_band: str = HEIGHT_BAND_DEFAULT,
) -> MapperConfig:
    """The mapper's settings for a camera, derived the same way in process and in the service
    (the same float operations, so both build bit-identical maps)."""
    kwargs = {}
    if intrinsics is not None:
        kwargs = {
            "fx_px": intrinsics.fx_px,
            "fy_px": intrinsics.fy_px,
            "cx_px": intrinsics.cx_px,
            "cy_px": intrinsics.cy_px,
        }
    return MapperConfig(
        map_size_cells=map_size_cells,
        hfov_deg=math.degrees(hfov_rad),
        camera_height_m=camera_height_m,
        height_band=height_band,
        **kwargs,
    )


def mapper_config_for_frame(
    frame: Frame, map_size_cells: int = 480, height_band: str = HEIGHT_BAND_DEFAULT
) -> MapperConfig:
    """The mapper's settings for the camera that took ``frame``."""
    if frame.hfov_rad is None or frame.camera_height_m is None:
        raise ValueError(f"frame {frame.seq}: the mapper needs the camera's hfov and height")
    return mapper_config_for(
        frame.hfov_rad, frame.camera_height_m, map_size_cells, frame.intrinsics, height_band
    )


def goal_message(
    decision: GoalDecision,
    snapshot: MapSnapshot,
    target: str,
    stamp_ns: int,
    method: str = "",
    fallback_reason: str | None = None,
) -> m.LongTermGoal:
    """The long-term goal of ``decision``; ``method`` and ``fallback_reason`` say which goal
    backend decided and why it explores with FBE instead of its model, if it does."""
    res = snapshot.resolution_m
    return m.LongTermGoal(
        stamp_ns=stamp_ns,
        seq=snapshot.seq,
        row=decision.goal_row,
        col=decision.goal_col,
        x_m=snapshot.origin_x_m + (decision.goal_col + 0.5) * res,
        y_m=snapshot.origin_y_m + (decision.goal_row + 0.5) * res,
        source=decision.source,
        target=target,
        target_found=decision.target_found,
        method=method,
        fallback_reason=fallback_reason,
    )


def plan_key(goal: m.LongTermGoal) -> tuple:
    """What of a goal the planner reads (with the map, :func:`goal_mask_for`): two goals with the
    same key give the same step on the same map and planner state."""
    if goal.source == m.GoalSource.TARGET:
        return (True, goal.target, goal.target_found)
    return (False, goal.row, goal.col, goal.target_found)


def goal_mask_for(goal: m.LongTermGoal, snapshot: MapSnapshot) -> np.ndarray:
    """The planner's goal cells from a long-term goal: every mapped target cell once the target
    is found (as the policy chose from the same map), else the one goal cell."""
    if goal.source == m.GoalSource.TARGET:
        return target_cells(snapshot.channels, goal_index(goal.target))
    shape = snapshot.channels.shape[1:]
    mask = np.zeros(shape, bool)
    if not (0 <= goal.row < shape[0] and 0 <= goal.col < shape[1]):
        raise ValueError(f"goal cell ({goal.row}, {goal.col}) is outside the {shape} map")
    mask[goal.row, goal.col] = True
    return mask


class PlanningStage:
    def __init__(self, config: PlannerConfig | None = None) -> None:
        self.planner = LocalPlanner(config)
        self._prev: GridPose | None = None
        self._last_action: m.DiscreteAction | None = None

    def reset(self) -> None:
        self.planner.reset()
        self._prev = None
        self._last_action = None

    def reset_motion(self) -> None:
        """Skip the collision check on the next run (velocity control: no discrete step)."""
        self._prev = None
        self._last_action = None

    def checkpoint(self) -> tuple:
        """The stage's state before a :meth:`run`, for :meth:`restore`."""
        return (self.planner.checkpoint(), self._prev, self._last_action)

    def restore(self, state: tuple) -> None:
        planner, self._prev, self._last_action = state
        self.planner.restore(planner)

    def run(self, snapshot: MapSnapshot, goal: m.LongTermGoal) -> PlanStep:
        pose = snapshot.grid_pose()
        if self._prev is not None and self._last_action is not None:
            self.planner.observe_motion(self._prev, pose, self._last_action)
        step = self.planner.plan(
            snapshot.channels[ONLINE_OBSTACLE],
            goal_mask_for(goal, snapshot),
            pose.row,
            pose.col,
            pose.yaw_rad,
            goal.target_found,
        )
        self._prev = pose
        self._last_action = step.action
        return step


# ---- the whole agent in one process ---------------------------------------------------------


@dataclass(frozen=True)
class AgentConfig:
    """Which backends the in-process agent runs, and their settings.

    ``segmenter_settings`` / ``policy_settings``: fields of the backends' settings dataclasses
    (:mod:`lrognav.stages`); ``seed`` fills each one's ``seed`` unless given there.
    """

    method: str = "fbe"
    segmenter: str = "gt"
    rooms: str = "gt"  # the room classifier, run only for a method that reads room beliefs
    seed: int = 0
    map_size_cells: int = 480
    height_band: str = HEIGHT_BAND_DEFAULT  # the mapper's obstacle/category band (profiles)
    segmenter_settings: dict[str, Any] = field(default_factory=dict)
    policy_settings: dict[str, Any] = field(default_factory=dict)
    rooms_settings: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        stages.backend(StageKind.GOAL, self.method)  # an unknown name fails here, listing the known
        stages.backend(StageKind.SEGMENTER, self.segmenter)
        stages.backend(StageKind.ROOMS, self.rooms)

    @property
    def reads_rooms(self) -> bool:
        """Whether the goal backend reads room beliefs (its service subscribes to them)."""
        return ROOM_TOPIC in stages.backend(StageKind.GOAL, self.method).inputs


@dataclass
class StepRecord:
    action: m.DiscreteAction
    snapshot: MapSnapshot
    decision: GoalDecision
    goal: m.LongTermGoal
    plan: PlanStep


class ObjectNavAgent:
    """All the stages in one process (batch evaluation, data generation)."""

    def __init__(self, config: AgentConfig | None = None) -> None:
        self.config = c = config or AgentConfig()
        self.segmenter = stages.build(
            StageKind.SEGMENTER, c.segmenter, {"seed": c.seed, **c.segmenter_settings}
        )
        self.policy = stages.build(StageKind.GOAL, c.method, {"seed": c.seed, **c.policy_settings})
        self.rooms = (
            stages.build(StageKind.ROOMS, c.rooms, {"seed": c.seed, **c.rooms_settings})
            if c.reads_rooms
            else None
        )
        self.mapping: MappingStage | None = None
        self.planning = PlanningStage()
        self.target: str | None = None
        self.episode_seed = 0

    def reset(self, target: str, episode_seed: int = 0) -> None:
        """A new episode; the map starts with the next frame (sized for its camera)."""
        if target not in GOAL_CATEGORIES:
            raise ValueError(
                f"unknown goal category {target!r}; expected one of {', '.join(GOAL_CATEGORIES)}"
            )
        self.target = target
        self.episode_seed = episode_seed
        self.segmenter.reset(episode_seed)
        if self.rooms is not None:
            self.rooms.reset(episode_seed)
        self.policy.reset(target, episode_seed)
        self.planning.reset()
        self.mapping = None

    def act(self, frame: Frame, room_belief: m.RoomBelief | None = None) -> StepRecord:
        """The action for ``frame``; ``room_belief`` is the latest room estimate, if any (for a
        method that reads rooms and none given: the ``rooms`` backend's belief of this frame)."""
        if self.target is None:
            raise RuntimeError("ObjectNavAgent.act before reset")
        if self.mapping is None:
            self.mapping = MappingStage(
                mapper_config_for_frame(frame, self.config.map_size_cells, self.config.height_band)
            )
            self.mapping.reset(frame.pose)
        labels = self.segmenter.segment(frame)
        snapshot = self.mapping.run(frame, labels)
        if room_belief is None and self.rooms is not None:
            room_belief = self.rooms.classify(frame)
        decision = self.policy.select(snapshot, self.target, room_belief)
        goal = goal_message(
            decision,
            snapshot,
            self.target,
            frame.stamp_ns,
            self.config.method,
            getattr(self.policy, "fallback_reason", None),
        )
        plan = self.planning.run(snapshot, goal)
        return StepRecord(plan.action, snapshot, decision, goal, plan)
