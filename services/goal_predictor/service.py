"""The goal-predictor process (``python -m services.goal_predictor``); see README.md.

Consumes ``map/semantic`` and ``task/goal``; produces ``goal/long_term`` (same seq and stamp as
the map) and, when the policy has one, ``goal/potentials`` (the value map it chose from). Its
policy is frontier-based exploration (FBE) or the random baseline; learned predictors plug in
here and fall back to FBE.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from lrognav import messages as m
from lrognav.agent import GoalStage, MapSnapshot, goal_channels, goal_message
from lrognav.planning import DecisionOutcome
from lrognav.topics import topic
from lrognav.transport.service import Service, service_main


@dataclass(frozen=True)
class GoalPredictorConfig:
    """Choose the long-term goal."""

    method: Literal["fbe", "random"] = field(default="fbe", metadata={"help": "goal policy"})
    seed: int = field(default=0, metadata={"help": "policy seed"})
    replan_every_steps: int = field(
        default=10, metadata={"help": "FBE: pick a new frontier every T steps"}
    )
    publish_potentials: bool = field(
        default=True, metadata={"help": "publish the value map for monitoring"}
    )


class GoalPredictorService:
    def __init__(self, cfg: GoalPredictorConfig, svc: Service) -> None:
        self.cfg = cfg
        self.svc = svc
        self.stage = GoalStage(cfg.method, cfg.seed, cfg.replan_every_steps)
        self.target: str | None = None
        self.task_stamp_ns: int | None = None  # = the stamp of its episode's frame 0
        self.pending: m.SemanticMap | None = None  # a map that came before its task goal
        self.last_frame: tuple[int, int] | None = None
        self.stage_task_ns: int | None = None  # the task the stage was last reset for
        self.last_goal: m.LongTermGoal | None = None
        self.pub_goal = svc.publisher(topic("goal/long_term"))
        self.pub_potentials = svc.publisher(topic("goal/potentials"))
        svc.subscribe(topic("task/goal"), self.on_task)
        svc.subscribe(topic("map/semantic"), self.on_map)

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
        # Free-running, frame 0 may never be mapped (its labels came too late), so a new task
        # starts the episode too.
        if msg.seq == 0 or self.stage_task_ns != self.task_stamp_ns:
            self.stage.reset(self.target)
            self.stage_task_ns = self.task_stamp_ns
        elif self.last_frame is not None and msg.stamp_ns < self.last_frame[1]:
            return  # a late copy of an older frame
        snapshot = MapSnapshot.from_message(msg, only=goal_channels(self.target))
        decision = self.stage.run(snapshot)
        self.last_goal = goal_message(decision, snapshot, self.target, msg.stamp_ns)
        self.last_frame = frame
        self.pub_goal.put(self.last_goal)
        # The value map only changes with a new decision; a kept goal repeats the last one.
        fresh = decision.outcome != DecisionOutcome.KEPT
        if self.cfg.publish_potentials and decision.value_map is not None and fresh:
            self.pub_potentials.put(
                m.Potentials(
                    stamp_ns=time.time_ns(),
                    seq=msg.seq,
                    target=self.target,
                    values=np.asarray(decision.value_map, np.float32)[None],
                    names=(f"{self.cfg.method}_value",),
                    resolution_m=msg.resolution_m,
                    origin_x_m=msg.origin_x_m,
                    origin_y_m=msg.origin_y_m,
                )
            )


def main(argv: list[str] | None = None) -> int:
    return service_main("goal_predictor", GoalPredictorConfig, GoalPredictorService, argv)
