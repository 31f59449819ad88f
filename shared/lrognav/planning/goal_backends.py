"""The map-reading goal backends of :data:`lrognav.stages.BACKENDS` (``fbe``, ``random``).

Consumes a :class:`~lrognav.mapping.snapshot.MapSnapshot` per frame; produces the
:class:`~lrognav.stages.GoalDecision` of a :class:`~lrognav.planning.policies.MapPolicy`
(frontier exploration, random goals). The adapter keeps the step count those policies re-plan by
and says which map channels they read, so a service dequantises only those.
"""

from __future__ import annotations

import dataclasses

from lrognav import messages as m
from lrognav.categories import goal_index
from lrognav.mapping.snapshot import MapSnapshot
from lrognav.planning.policies import (
    FrontierPolicy,
    FrontierPolicyConfig,
    MapPolicy,
    RandomPolicy,
    RandomPolicyConfig,
)
from lrognav.planning.stage import goal_channels
from lrognav.stages import FrontierSettings, GoalDecision, RandomGoalSettings


class MapPolicyStage:
    """A :class:`MapPolicy` as a goal stage. ``policy.reset`` gets ``seed + episode_seed``."""

    def __init__(self, policy: MapPolicy, seed: int = 0) -> None:
        self.policy = policy
        self.seed = seed
        self.step = 0

    def reset(self, target: str, episode_seed: int = 0) -> None:
        self.policy.reset(goal_index(target), seed=self.seed + episode_seed)
        self.step = 0

    def map_channels(self, target: str) -> tuple[int, ...]:
        """Obstacle, explored and the target's channel: all these policies read."""
        return goal_channels(target)

    def select(
        self, snapshot: MapSnapshot, target: str, room_belief: m.RoomBelief | None = None
    ) -> GoalDecision:
        del target, room_belief  # set at reset / not read by map-only policies
        decision = self.policy.select(
            snapshot.channels,
            snapshot.agent_row_f,
            snapshot.agent_col_f,
            snapshot.pose.yaw_rad,
            self.step,
        )
        self.step += 1
        return decision


def build_frontier(settings: FrontierSettings) -> MapPolicyStage:
    knobs = {f.name: getattr(settings, f.name) for f in dataclasses.fields(settings)}
    return MapPolicyStage(FrontierPolicy(FrontierPolicyConfig(**knobs)), settings.seed)


def build_random(settings: RandomGoalSettings) -> MapPolicyStage:
    return MapPolicyStage(RandomPolicy(RandomPolicyConfig(seed=settings.seed)), settings.seed)
