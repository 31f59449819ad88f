"""The goal-predictor process (``python -m services.goal_predictor``); see README.md.

Consumes ``map/semantic`` and ``task/goal``; produces ``goal/long_term`` (same seq and stamp as
the map) and, when the policy has one, ``goal/potentials`` (the value map it chose from). Its
policy is a goal backend of :data:`lrognav.stages.BACKENDS` (``method``); the latest
``perception/room`` belief, when a room classifier runs, goes to the policy as a side input.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from lrognav import messages as m
from lrognav import stages
from lrognav.agent import MapSnapshot, goal_message
from lrognav.planning import DecisionOutcome
from lrognav.stages import StageKind
from lrognav.topics import topic
from lrognav.transport.service import Service, service_main


@dataclass(frozen=True)
class _GoalPredictorBase:
    """Choose the long-term goal."""

    method: str = field(
        default="fbe",
        metadata={"help": "goal policy: " + ", ".join(stages.backend_names(StageKind.GOAL))},
    )
    seed: int = field(default=0, metadata={"help": "policy seed"})
    replan_every_steps: int = field(
        default=10, metadata={"help": "fbe: pick a new frontier every T steps"}
    )
    publish_potentials: bool = field(
        default=True, metadata={"help": "publish the value map for monitoring"}
    )

    def __post_init__(self) -> None:
        stages.backend(StageKind.GOAL, self.method)


GoalPredictorConfig = stages.with_backend_settings(
    StageKind.GOAL, _GoalPredictorBase, "GoalPredictorConfig"
)


class GoalPredictorService:
    def __init__(self, cfg: GoalPredictorConfig, svc: Service) -> None:
        self.cfg = cfg
        self.svc = svc
        self.policy = stages.build(StageKind.GOAL, cfg.method, cfg)
        self.room_belief: m.RoomBelief | None = None
        self.target: str | None = None
        self.task_stamp_ns: int | None = None  # = the stamp of its episode's frame 0
        self.policy_episode: int | None = None  # the task stamp the policy was last reset for
        self.pending: m.SemanticMap | None = None  # a map that came before its task goal
        self.last_frame: tuple[int, int] | None = None
        self.last_goal: m.LongTermGoal | None = None
        self.reported_fallback: str | None = None
        self.pub_goal = svc.publisher(topic("goal/long_term"))
        self.pub_potentials = svc.publisher(topic("goal/potentials"))
        svc.subscribe(topic("task/goal"), self.on_task)
        svc.subscribe(topic("map/semantic"), self.on_map)
        svc.subscribe(topic("perception/room"), self.on_room, latest=True)

    def on_room(self, msg: m.RoomBelief) -> None:
        self.room_belief = msg  # a side input: the latest belief, not joined to a frame

    def on_task(self, msg: m.TaskGoal) -> None:
        if msg.stamp_ns != self.task_stamp_ns:
            self.svc.log.info("task: find a %s (%s)", msg.target, msg.episode_id)
        self.target = msg.target
        self.task_stamp_ns = msg.stamp_ns
        if self.pending is not None:
            pending, self.pending = self.pending, None
            self.on_map(pending)

    def on_map(self, msg: m.SemanticMap) -> None:
        # Frame 0 of an episode waits for that episode's task (matched by stamp).
        if self.target is None or (msg.seq == 0 and msg.stamp_ns != self.task_stamp_ns):
            self.pending = msg
            return
        frame = (msg.seq, msg.stamp_ns)
        if frame == self.last_frame and self.last_goal is not None:
            self.pub_goal.put(self.last_goal)  # a resent frame: same answer, no second decision
            return
        if self.last_frame is not None and msg.seq > 0 and msg.stamp_ns < self.last_frame[1]:
            return  # a late copy of an older frame
        # A new episode starts at frame 0; a (re)started process joins one in its middle, so the
        # policy is also reset the first time it sees a map of a task it was not reset for.
        if msg.seq == 0 or self.policy_episode != self.task_stamp_ns:
            self.policy.reset(self.target)
            self.policy_episode = self.task_stamp_ns
            if msg.seq > 0:
                self.svc.log.info("joined the episode at frame %d: policy reset", msg.seq)
        reads = getattr(self.policy, "map_channels", None)
        snapshot = MapSnapshot.from_message(msg, only=reads(self.target) if reads else None)
        decision = self.policy.select(snapshot, self.target, self.room_belief)
        reason = getattr(self.policy, "fallback_reason", None)
        if reason is not None and reason != self.reported_fallback:
            self.svc.log.warning("method %s runs as fbe: %s", self.cfg.method, reason)
            self.reported_fallback = reason
        self.last_goal = goal_message(
            decision, snapshot, self.target, msg.stamp_ns, self.cfg.method, reason
        )
        self.last_frame = frame
        self.pub_goal.put(self.last_goal)
        # The value map only changes with a new decision; a kept goal repeats the last one.
        if not self.cfg.publish_potentials or decision.outcome == DecisionOutcome.KEPT:
            return
        # A learned policy's potentials when its model ran this step, else the value map.
        stack = getattr(self.policy, "potentials", None)
        if stack is not None:
            values, names = stack, tuple(self.policy.potential_names)
        elif decision.value_map is not None:
            prefix = self.cfg.method if reason is None else "fallback"
            values, names = decision.value_map[None], (f"{prefix}_value",)
        else:
            return
        self.pub_potentials.put(
            m.Potentials(
                stamp_ns=time.time_ns(),
                seq=msg.seq,
                target=self.target,
                values=np.asarray(values, np.float32),
                names=names,
                resolution_m=msg.resolution_m,
                origin_x_m=msg.origin_x_m,
                origin_y_m=msg.origin_y_m,
            )
        )


def main(argv: list[str] | None = None) -> int:
    return service_main("goal_predictor", GoalPredictorConfig, GoalPredictorService, argv)
