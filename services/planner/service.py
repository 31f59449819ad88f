"""The planner process (``python -m services.planner``, ``lrognav-planner``); see README.md.

Consumes ``map/semantic`` and ``goal/long_term`` of the same frame; produces ``cmd/action`` (the
discrete action for that frame, same seq) or, in velocity mode, ``cmd/vel`` for a real base.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Literal

from lrognav import messages as m
from lrognav.agent import MapSnapshot, PlanningStage, goal_channels
from lrognav.lockstep import JoinEvent, SeqJoiner
from lrognav.planning import VelocityConfig, VelocityController
from lrognav.topics import topic
from lrognav.transport.service import Service, service_main


@dataclass(frozen=True)
class PlannerServiceConfig:
    """Plan the next motion."""

    command_mode: Literal["discrete", "velocity"] = field(
        default="discrete",
        metadata={"help": "discrete actions (sim, eval) or velocities (a real base)"},
    )
    max_linear_mps: float = field(
        default=0.25, metadata={"help": "velocity mode: linear speed bound, m/s"}
    )
    max_angular_radps: float = field(
        default=1.0, metadata={"help": "velocity mode: turn rate bound, rad/s"}
    )


class PlannerService:
    def __init__(self, cfg: PlannerServiceConfig, svc: Service) -> None:
        self.cfg = cfg
        self.svc = svc
        self.stage = PlanningStage()
        self.velocity = VelocityController(
            VelocityConfig(
                max_linear_mps=cfg.max_linear_mps, max_angular_radps=cfg.max_angular_radps
            )
        )
        parts = {"map": topic("map/semantic"), "goal": topic("goal/long_term")}
        self.joiner = SeqJoiner(tuple(parts), on_drop=lambda name: svc.note_dropped(parts[name]))
        self.last_action: m.ActionCommand | None = None
        self.last_command_s: float | None = None
        self.pub_action = svc.publisher(topic("cmd/action"))
        self.pub_vel = svc.publisher(topic("cmd/vel"))
        svc.subscribe(topic("map/semantic"), lambda msg: self._joined(self.joiner.add("map", msg)))
        svc.subscribe(
            topic("goal/long_term"), lambda msg: self._joined(self.joiner.add("goal", msg))
        )

    def _joined(self, joined) -> None:
        if joined is None:
            return
        event, parts = joined
        if event == JoinEvent.REPEAT:
            if self.last_action is not None and self.cfg.command_mode == "discrete":
                self.pub_action.put(self.last_action)
            return
        if event == JoinEvent.NEW_EPISODE:
            self.stage.reset()
            self.velocity.reset()
        map_msg: m.SemanticMap = parts["map"]
        goal: m.LongTermGoal = parts["goal"]
        snapshot = MapSnapshot.from_message(map_msg, only=goal_channels(goal.target))
        if self.cfg.command_mode == "velocity":
            # SemExp's collision rule reads a forward step that moved under 0.2 m as a bump; a
            # base under velocity control moves a few cm per frame, which that rule would take
            # for a wall ahead on every frame. A real base has bumpers (sensor/base_event).
            self.stage.reset_motion()
        step = self.stage.run(snapshot, goal)
        if self.cfg.command_mode == "discrete":
            self.last_action = m.ActionCommand(
                stamp_ns=map_msg.stamp_ns, seq=map_msg.seq, action=step.action
            )
            self.pub_action.put(self.last_action)
            return
        now = time.monotonic()
        dt = 0.1 if self.last_command_s is None else max(1e-3, now - self.last_command_s)
        self.last_command_s = now
        twist = self.velocity.command(
            step, snapshot.agent_row_f, snapshot.agent_col_f, snapshot.pose.yaw_rad, dt
        )
        if step.action == m.DiscreteAction.STOP:
            # The episode ends here: command zero at once rather than the controller's braking
            # ramp, and say STOP for this frame (the judge scores it, the bridge stops the base).
            self.velocity.reset()
            twist = self.velocity.last
        self.pub_vel.put(
            m.VelocityCommand(
                stamp_ns=map_msg.stamp_ns,
                seq=map_msg.seq,
                linear_mps=twist.linear_mps,
                angular_radps=twist.angular_radps,
            )
        )
        if step.action == m.DiscreteAction.STOP:
            self.pub_action.put(
                m.ActionCommand(stamp_ns=map_msg.stamp_ns, seq=map_msg.seq, action=step.action)
            )


def main(argv: list[str] | None = None) -> int:
    return service_main("planner", PlannerServiceConfig, PlannerService, argv)
