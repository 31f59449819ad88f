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
:mod:`lrognav.mapping.snapshot`; the mapping and planning stages are :mod:`lrognav.mapping.stage`
and :mod:`lrognav.planning.stage`. No Zenoh here.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any

from lrognav import DEFAULT_GOAL_METHOD, stages
from lrognav import messages as m
from lrognav.categories import GOAL_CATEGORIES
from lrognav.mapping.mapper import (
    CATEGORY_PROFILE_DEFAULT,
    HEIGHT_BAND_DEFAULT,
    resolve_category_profile,
)
from lrognav.mapping.snapshot import MapSnapshot
from lrognav.mapping.stage import MappingStage, mapper_config_for_frame
from lrognav.planning import PlanStep
from lrognav.planning.stage import PlanningStage, goal_message
from lrognav.stages import Frame, GoalDecision, StageKind

ROOM_TOPIC = "perception/room"

__all__ = ["AgentConfig", "ObjectNavAgent", "AgentStep"]


# ---- the whole agent in one process ---------------------------------------------------------


@dataclass(frozen=True)
class AgentConfig:
    """Which backends the in-process agent runs, and their settings.

    ``segmenter_settings`` / ``policy_settings``: fields of the backends' settings dataclasses
    (:mod:`lrognav.stages`); ``seed`` fills each one's ``seed`` unless given there.
    """

    method: str = DEFAULT_GOAL_METHOD
    segmenter: str = "gt"
    rooms: str = "gt"  # the room classifier, run only for a method that reads room beliefs
    seed: int = 0
    map_size_cells: int = 480
    height_band: str = HEIGHT_BAND_DEFAULT  # the mapper's obstacle/category band (profiles)
    # how labels become mapped categories (lrognav.mapping.mapper.CATEGORY_PROFILE_NAMES; "auto":
    # gt for the simulator's labels, learned for a segmenter's)
    category_profile: str = CATEGORY_PROFILE_DEFAULT
    segmenter_settings: dict[str, Any] = field(default_factory=dict)
    policy_settings: dict[str, Any] = field(default_factory=dict)
    rooms_settings: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        stages.backend(StageKind.GOAL, self.method)  # an unknown name fails here, listing the known
        stages.backend(StageKind.SEGMENTER, self.segmenter)
        stages.backend(StageKind.ROOMS, self.rooms)
        resolve_category_profile(self.category_profile, self.segmenter)

    @property
    def reads_rooms(self) -> bool:
        """Whether the goal backend reads room beliefs (its service subscribes to them)."""
        return ROOM_TOPIC in stages.backend(StageKind.GOAL, self.method).inputs


@dataclass
class AgentStep:
    action: m.DiscreteAction
    snapshot: MapSnapshot
    decision: GoalDecision
    goal: m.LongTermGoal
    plan: PlanStep


class ObjectNavAgent:
    """All the stages in one process (batch evaluation, data generation)."""

    @staticmethod
    def _rooms_settings(c: AgentConfig) -> dict[str, Any]:
        """The rooms backend's settings: a backend that runs its own segmenter (a ``segmenter``
        setting) runs the agent's, with its model file, unless its settings name one."""
        names = {f.name for f in fields(stages.backend(StageKind.ROOMS, c.rooms).settings)}
        if "segmenter" not in names or "segmenter" in c.rooms_settings:
            return dict(c.rooms_settings)
        return {**stages.rooms_segmenter(c.segmenter, c.segmenter_settings), **c.rooms_settings}

    def __init__(self, config: AgentConfig | None = None) -> None:
        self.config = c = config or AgentConfig()
        self.segmenter = stages.build(
            StageKind.SEGMENTER, c.segmenter, {"seed": c.seed, **c.segmenter_settings}
        )
        self.policy = stages.build(StageKind.GOAL, c.method, {"seed": c.seed, **c.policy_settings})
        self.rooms = (
            stages.build(StageKind.ROOMS, c.rooms, {"seed": c.seed, **self._rooms_settings(c)})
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

    def act(self, frame: Frame, room_belief: m.RoomBelief | None = None) -> AgentStep:
        """The action for ``frame``; ``room_belief`` is the latest room estimate, if any (for a
        method that reads rooms and none given: the ``rooms`` backend's belief of this frame)."""
        if self.target is None:
            raise RuntimeError("ObjectNavAgent.act before reset")
        if self.mapping is None:
            self.mapping = MappingStage(
                mapper_config_for_frame(
                    frame,
                    self.config.map_size_cells,
                    self.config.height_band,
                    self.config.category_profile,
                    self.config.segmenter,
                )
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
        return AgentStep(plan.action, snapshot, decision, goal, plan)
