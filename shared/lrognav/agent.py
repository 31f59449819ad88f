"""The ObjectNav agent as four stages, composed in one process or run as four services.

Consumes frames (depth, ground-truth or predicted labels, odometry pose) and a target category;
produces discrete actions. Each stage is exactly what one service runs, and the messages between
services carry exactly a stage's inputs, so a distributed episode and an in-process episode take
the same actions:

    perception  labels -> labels                      (services/perception)
    mapping     depth, labels, pose -> MapSnapshot    (services/mapper, publishes SemanticMap)
    goal        MapSnapshot -> GoalDecision           (services/goal_predictor, LongTermGoal)
    planning    MapSnapshot, goal -> action           (services/planner, ActionCommand)

The map travels as uint8 (value x 255; SemExp's channels only take the values k/5 and 0/1 with
the default thresholds, all exact in uint8) and every stage downstream of the mapper, in process
too, reads the dequantised map, so both ways see bit-identical inputs. No Zenoh here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from lrognav import messages as m
from lrognav.categories import (
    GOAL_CATEGORIES,
    ONLINE_CATEGORY_OFFSET,
    ONLINE_EXPLORED,
    ONLINE_MAP_CHANNELS,
    ONLINE_OBSTACLE,
    goal_index,
)
from lrognav.mapping import MapperConfig, SemanticMapper
from lrognav.mapping.mapper import HEIGHT_BAND_DEFAULT
from lrognav.perception.gt import DetectorErrorModel, GroundTruthSegmenter
from lrognav.planning import (
    FrontierPolicy,
    FrontierPolicyConfig,
    GoalDecision,
    GridPose,
    LocalPlanner,
    PlannerConfig,
    PlanStep,
    RandomPolicy,
    RandomPolicyConfig,
    target_cells,
)

METHODS = ("random", "fbe")
MAP_SCALE = 255.0


# ---- the map on the wire ------------------------------------------------------------------


def quantize_map(channels: np.ndarray) -> np.ndarray:
    """float [0, 1] map -> uint8, as the mapper publishes it."""
    return np.rint(np.clip(channels, 0.0, 1.0) * MAP_SCALE).astype(np.uint8)


def dequantize_map(channels: np.ndarray) -> np.ndarray:
    """uint8 map as received -> the float32 map every downstream stage reads."""
    if channels.dtype != np.uint8:
        raise ValueError(f"a wire map is uint8, got {channels.dtype}")
    return channels.astype(np.float32) / np.float32(MAP_SCALE)


@dataclass(frozen=True)
class MapSnapshot:
    """The semantic map after one frame, as downstream stages see it."""

    seq: int
    channels_u8: np.ndarray  # (20, H, W) uint8, the wire form
    resolution_m: float
    origin_x_m: float
    origin_y_m: float
    pose: m.Pose2D  # the agent's (odometry) pose in the world frame
    # The dequantised map; computed from channels_u8 unless the producer already has it.
    channels: np.ndarray | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        if self.channels is None:
            object.__setattr__(self, "channels", dequantize_map(self.channels_u8))

    @property
    def agent_row_f(self) -> float:
        """Fractional cell coordinates; ``int()`` gives the agent's cell."""
        return (self.pose.y_m - self.origin_y_m) / self.resolution_m

    @property
    def agent_col_f(self) -> float:
        return (self.pose.x_m - self.origin_x_m) / self.resolution_m

    def grid_pose(self) -> GridPose:
        return GridPose(self.agent_row_f, self.agent_col_f, self.pose.yaw_rad)

    def to_message(self, stamp_ns: int) -> m.SemanticMap:
        return m.SemanticMap(
            stamp_ns=stamp_ns,
            seq=self.seq,
            channels=self.channels_u8,
            channel_names=ONLINE_MAP_CHANNELS,
            resolution_m=self.resolution_m,
            origin_x_m=self.origin_x_m,
            origin_y_m=self.origin_y_m,
            agent_pose=self.pose,
            agent_row=int(math.floor(self.agent_row_f)),
            agent_col=int(math.floor(self.agent_col_f)),
        )

    @classmethod
    def from_message(cls, msg: m.SemanticMap, only: tuple[int, ...] | None = None) -> MapSnapshot:
        """The snapshot of a received map. ``only``: dequantise just these channels and leave
        the others zero (a stage that reads three channels need not pay for twenty: 18 MB of
        float32 per frame at 480 x 480)."""
        if msg.channels.dtype != np.uint8:
            raise ValueError(
                f"map seq {msg.seq}: channels must be uint8 (value x 255), got {msg.channels.dtype}"
            )
        if tuple(msg.channel_names) != ONLINE_MAP_CHANNELS:
            raise ValueError(f"map seq {msg.seq}: channels are not the SemExp layout")
        channels = None
        if only is not None:
            channels = np.zeros(msg.channels.shape, np.float32)  # calloc: untouched pages are free
            for c in only:
                channels[c] = dequantize_map(msg.channels[c])
        return cls(
            seq=msg.seq,
            channels_u8=msg.channels,
            resolution_m=msg.resolution_m,
            origin_x_m=msg.origin_x_m,
            origin_y_m=msg.origin_y_m,
            pose=msg.agent_pose,
            channels=channels,
        )


def goal_channels(target: str) -> tuple[int, ...]:
    """The map channels the goal policies and the planner read."""
    return (ONLINE_OBSTACLE, ONLINE_EXPLORED, ONLINE_CATEGORY_OFFSET + goal_index(target))


# ---- stages -------------------------------------------------------------------------------


class PerceptionStage:
    """Ground-truth labels with an optional detector-error model (the ``gt`` backend)."""

    def __init__(self, errors: DetectorErrorModel | None = None, seed: int = 0) -> None:
        self.seed = seed
        self.segmenter = GroundTruthSegmenter(errors, seed)

    def reset(self, episode_seed: int = 0) -> None:
        self.segmenter.reset(self.seed + episode_seed)

    def run(self, labels: np.ndarray) -> np.ndarray:
        return self.segmenter.segment(labels)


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

    def run(
        self, seq: int, depth_m: np.ndarray, labels: np.ndarray | None, pose: m.Pose2D
    ) -> MapSnapshot:
        channels = self.mapper.update(depth_m, labels, pose.x_m, pose.y_m, pose.yaw_rad)
        rows, cols = self.mapper.last_update_box or (slice(None), slice(None))
        for a in (self._u8, self._f32):
            a.setflags(write=True)
        self._u8[:, rows, cols] = quantize_map(channels[:, rows, cols])
        self._f32[:, rows, cols] = dequantize_map(self._u8[:, rows, cols])
        # Consumers get read-only views: the next frame updates these arrays in place.
        for a in (self._u8, self._f32):
            a.setflags(write=False)
        return MapSnapshot(
            seq=seq,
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


def make_policy(method: str, seed: int = 0, replan_every_steps: int = 10):  # noqa: ANN201
    """The long-term-goal policy of a method name (``random``, ``fbe``)."""
    if method == "fbe":
        return FrontierPolicy(
            FrontierPolicyConfig(replan_every_steps=replan_every_steps, seed=seed)
        )
    if method == "random":
        return RandomPolicy(RandomPolicyConfig(seed=seed))
    raise ValueError(f"unknown method {method!r}; expected one of {', '.join(METHODS)}")


class GoalStage:
    def __init__(self, method: str = "fbe", seed: int = 0, replan_every_steps: int = 10) -> None:
        self.method = method
        self.seed = seed
        self.policy = make_policy(method, seed, replan_every_steps)
        self.step = 0

    def reset(self, target: str, episode_seed: int = 0) -> None:
        self.policy.reset(goal_index(target), seed=self.seed + episode_seed)
        self.step = 0

    def run(self, snapshot: MapSnapshot) -> GoalDecision:
        decision = self.policy.select(
            snapshot.channels,
            snapshot.agent_row_f,
            snapshot.agent_col_f,
            snapshot.pose.yaw_rad,
            self.step,
        )
        self.step += 1
        return decision


def goal_message(
    decision: GoalDecision, snapshot: MapSnapshot, target: str, stamp_ns: int
) -> m.LongTermGoal:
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
    )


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
    method: str = "fbe"
    seed: int = 0
    replan_every_steps: int = 10
    map_size_cells: int = 480
    errors: DetectorErrorModel = DetectorErrorModel()
    height_band: str = HEIGHT_BAND_DEFAULT

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(
                f"unknown method {self.method!r}; expected one of {', '.join(METHODS)}"
            )


@dataclass
class StepRecord:
    action: m.DiscreteAction
    snapshot: MapSnapshot
    decision: GoalDecision
    goal: m.LongTermGoal
    plan: PlanStep


class ObjectNavAgent:
    """All four stages in one process (batch evaluation, data generation)."""

    def __init__(self, config: AgentConfig | None = None) -> None:
        self.config = config or AgentConfig()
        c = self.config
        self.perception = PerceptionStage(c.errors, c.seed)
        self.mapping: MappingStage | None = None
        self.goal = GoalStage(c.method, c.seed, c.replan_every_steps)
        self.planning = PlanningStage()
        self.target: str | None = None
        self.seq = 0

    def reset(
        self,
        target: str,
        start_pose: m.Pose2D,
        hfov_rad: float,
        camera_height_m: float,
        episode_seed: int = 0,
    ) -> None:
        if target not in GOAL_CATEGORIES:
            raise ValueError(f"unknown goal category {target!r}")
        self.target = target
        self.perception.reset(episode_seed)
        self.mapping = MappingStage(
            mapper_config_for(
                hfov_rad,
                camera_height_m,
                self.config.map_size_cells,
                height_band=self.config.height_band,
            )
        )
        self.mapping.reset(start_pose)
        self.goal.reset(target, episode_seed)
        self.planning.reset()
        self.seq = 0

    def act(self, depth_m: np.ndarray, labels: np.ndarray, pose: m.Pose2D) -> StepRecord:
        if self.target is None or self.mapping is None:
            raise RuntimeError("ObjectNavAgent.act before reset")
        seen = self.perception.run(labels)
        snapshot = self.mapping.run(self.seq, depth_m, seen, pose)
        decision = self.goal.run(snapshot)
        goal = goal_message(decision, snapshot, self.target, 0)
        plan = self.planning.run(snapshot, goal)
        self.seq += 1
        return StepRecord(plan.action, snapshot, decision, goal, plan)
