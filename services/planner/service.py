"""The planner process (``python -m services.planner``, ``lrognav-planner``); see README.md.

Consumes ``map/delta`` (rebuilding the mapper's map; a gap is filled from ``map/keyframe``; with
``map_input=full``, whole maps on ``map/semantic``) and ``goal/long_term`` of the same frame;
produces ``cmd/action`` (the
discrete action for that frame, same seq) or, in velocity mode, ``cmd/vel`` for a real base.

Planning ahead: when a frame's map comes before its goal (always, in lock-step: the goal
predictor decides on that map), the planner plans it at once with the previous frame's goal,
on the second core while the goal predictor decides. A goal that asks for the same plan
(:func:`lrognav.planning.stage.plan_key`: FBE keeps its frontier for several steps, a found target stays
the goal) is answered with that step at once; any other goal undoes the guess (planner state
restored) and plans from scratch, so every action is the one planning after the goal would
give (``tests/services/test_equivalence*.py``); :class:`lrognav.planning.stage.PlanAhead` keeps
the guess.
"""

from __future__ import annotations

import collections
import time
from dataclasses import dataclass, field
from typing import Literal

from lrognav import messages as m
from lrognav.lockstep import JoinEvent, SeqJoiner
from lrognav.mapping.delta import Applied, MapReceiver
from lrognav.mapping.snapshot import MapSnapshot
from lrognav.planning import VelocityConfig, VelocityController
from lrognav.planning.stage import Guess, PlanAhead, PlanningStage, goal_channels
from lrognav.topics import topic
from lrognav.transport.map_feed import KeyframeFetcher
from lrognav.transport.service import Service, service_main

MapMessage = m.SemanticMap | m.SemanticMapDelta
# Deltas received and not yet applied (a map waits for its goal); beyond this many the oldest
# go, and the gap they leave is filled from the mapper's keyframe.
DELTA_BUFFER = 64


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
    map_input: Literal["delta", "full"] = field(
        default="delta",
        metadata={"help": "map/delta from our mapper, or whole maps on map/semantic"},
    )
    map_timeout_s: float = field(
        default=0.2,
        metadata={"help": "velocity mode: no new map for this long: command zero, s"},
    )

    def __post_init__(self) -> None:
        if not self.map_timeout_s > 0:  # NaN too
            raise ValueError(f"map_timeout_s must be positive, got {self.map_timeout_s}")


class PlannerService:
    def __init__(self, cfg: PlannerServiceConfig, svc: Service) -> None:
        self.cfg = cfg
        self.svc = svc
        self.stage = PlanningStage()
        self.ahead = PlanAhead(self.stage, reset_motion=cfg.command_mode == "velocity")
        self.velocity = VelocityController(
            VelocityConfig(
                max_linear_mps=cfg.max_linear_mps, max_angular_radps=cfg.max_angular_radps
            )
        )
        map_topic = topic("map/delta" if cfg.map_input == "delta" else "map/semantic")
        parts = {"map": map_topic, "goal": topic("goal/long_term")}
        self.joiner = SeqJoiner(tuple(parts), on_drop=lambda name: svc.note_dropped(parts[name]))
        self.map_topic = map_topic
        self.maps = MapReceiver()
        self.fetch_keyframe = KeyframeFetcher(svc)
        self.deltas: collections.deque[m.SemanticMapDelta] = collections.deque()
        self.last_action: m.ActionCommand | None = None
        self.last_command_s: float | None = None  # when the last velocity command went out
        self.last_plan_s: float | None = None  # when its planning began (the controller's dt)
        self.last_vel: m.VelocityCommand | None = None
        self.stale_stops = 0  # zero commanded because no map came within map_timeout_s
        self.pub_action = svc.publisher(topic("cmd/action"))
        self.pub_vel = svc.publisher(topic("cmd/vel"))
        if cfg.map_input == "delta":
            svc.subscribe(map_topic, self.on_delta, latest=False, queue_length=DELTA_BUFFER)
        else:
            svc.subscribe(map_topic, lambda msg: self._joined(self.joiner.add("map", msg)))
        svc.subscribe(
            topic("goal/long_term"), lambda msg: self._joined(self.joiner.add("goal", msg))
        )
        if cfg.command_mode == "velocity":
            svc.every(min(0.02, cfg.map_timeout_s / 4), self.check_map_age)

    def check_map_age(self) -> None:
        """Velocity mode: a base moving on a map that stopped coming (perception gone, so the
        mapper skips its frames; the mapper or the goal predictor gone) is stopped now, not
        after the base's watchdog (0.5 s on a Kobuki) on top of the mapper's label age."""
        last = self.last_vel
        if (
            last is None
            or self.last_command_s is None
            or (last.linear_mps == 0.0 and last.angular_radps == 0.0)
            or time.monotonic() - self.last_command_s < self.cfg.map_timeout_s
        ):
            return
        self.velocity.reset()
        self.stale_stops += 1
        self.last_vel = m.VelocityCommand(
            stamp_ns=last.stamp_ns, seq=last.seq, linear_mps=0.0, angular_radps=0.0
        )
        self.pub_vel.put(self.last_vel)
        self.svc.log.warning(
            "no map and goal for %.2f s after frame %d (is perception running? the mapper "
            "skips frames whose labels are old): base stopped (%d such stops so far)",
            time.monotonic() - self.last_command_s,
            last.seq,
            self.stale_stops,
        )

    def on_delta(self, msg: m.SemanticMapDelta) -> None:
        # A delta no map of ours is built from (another layout) raises here, counted as this
        # topic's handler error: kept, it would fail the frame that applies it.
        self.maps.check(msg)
        self.deltas.append(msg)
        while len(self.deltas) > DELTA_BUFFER:
            self.deltas.popleft()
        joined = self.joiner.add("map", msg)
        if joined is not None:
            self._joined(joined)
        else:
            self._plan_ahead(msg)

    @property
    def guess(self) -> Guess | None:
        """The frame planned ahead and not yet answered by its goal, if any."""
        return self.ahead.guess

    @property
    def guesses(self) -> dict[str, int]:
        """How many guesses the goal confirmed (``hit``) and undid (``miss``)."""
        return self.ahead.guesses

    def _plan_ahead(self, msg: m.SemanticMapDelta) -> None:
        """Plan ``msg``'s frame with the last goal while its own goal is being decided."""
        frame = (msg.seq, msg.stamp_ns)
        goal = self.ahead.goal_ahead(frame, msg.map_stamp_ns)
        if goal is None or self.joiner.open_frames() != [frame]:
            return  # nothing to guess with, or an older frame still waits for its goal
        snapshot = self._snapshot(msg, goal.target)
        if snapshot is not None:
            self.ahead.plan_ahead(frame, snapshot, goal)

    def _snapshot(self, msg: MapMessage, target: str) -> MapSnapshot | None:
        """The map of ``msg``'s frame: every buffered delta up to it applied in order."""
        if isinstance(msg, m.SemanticMap):
            return MapSnapshot.from_message(msg, only=goal_channels(target))
        # The deltas that came up to this one, in the order they came (map stamps are not
        # ranked across maps: see lrognav.mapping.delta); later frames' deltas stay buffered.
        upto = next((i for i, d in enumerate(self.deltas) if d is msg), -1)
        for _ in range(upto + 1):
            self.maps.take(self.deltas.popleft(), self.fetch_keyframe)
        if not self.maps.holds(msg) and self.maps.take(msg, self.fetch_keyframe) != Applied.APPLIED:
            return None  # the map has moved past this frame (a resync brought a newer one)
        return self.maps.snapshot()

    def _joined(self, joined) -> None:
        if joined is None:
            return
        event, parts = joined
        if event == JoinEvent.REPEAT:
            if self.last_action is not None and self.cfg.command_mode == "discrete":
                self.pub_action.put(self.last_action)
            return
        map_msg: MapMessage = parts["map"]
        try:
            self._act(event, map_msg, parts["goal"])
        except Exception:
            # Not handled: the resend of this frame plans it again (see SeqJoiner.failed); the
            # error is counted as the handler error of the topic that completed the frame.
            self.joiner.failed((map_msg.seq, map_msg.stamp_ns))
            raise

    def _act(self, event: JoinEvent, map_msg: MapMessage, goal: m.LongTermGoal) -> None:
        new_episode = event == JoinEvent.NEW_EPISODE
        if new_episode:
            self.velocity.reset()
        # Only a map built from deltas lets the next frame be planned ahead (see on_delta).
        delta = isinstance(map_msg, m.SemanticMapDelta)
        planned = self.ahead.plan(
            (map_msg.seq, map_msg.stamp_ns),
            goal,
            lambda: self._snapshot(map_msg, goal.target),
            new_episode=new_episode,
            map_stamp_ns=map_msg.map_stamp_ns if delta else None,
        )
        if planned is None:  # no map of this frame (no keyframe came): its resend tries again
            self.svc.note_dropped(self.map_topic)
            self.joiner.failed((map_msg.seq, map_msg.stamp_ns))
            return
        snapshot, step = planned
        if self.cfg.command_mode == "discrete":
            self.last_action = m.ActionCommand(
                stamp_ns=map_msg.stamp_ns, seq=map_msg.seq, action=step.action
            )
            self.pub_action.put(self.last_action)
            return
        now = time.monotonic()
        dt = 0.1 if self.last_plan_s is None else max(1e-3, now - self.last_plan_s)
        self.last_plan_s = now
        twist = self.velocity.command(
            step, snapshot.agent_row_f, snapshot.agent_col_f, snapshot.pose.yaw_rad, dt
        )
        if step.action == m.DiscreteAction.STOP:
            # The episode ends here: command zero at once rather than the controller's braking
            # ramp, and say STOP for this frame (the judge scores it, the bridge stops the base).
            self.velocity.reset()
            twist = self.velocity.last
        self.last_vel = m.VelocityCommand(
            stamp_ns=map_msg.stamp_ns,
            seq=map_msg.seq,
            linear_mps=twist.linear_mps,
            angular_radps=twist.angular_radps,
        )
        self.pub_vel.put(self.last_vel)
        # The map timeout counts from when the command went out, not from when planning began:
        # on a loaded machine the plan and the put took long enough that the zero followed the
        # last command by less than map_timeout_s.
        self.last_command_s = time.monotonic()
        if step.action == m.DiscreteAction.STOP:
            self.pub_action.put(
                m.ActionCommand(stamp_ns=map_msg.stamp_ns, seq=map_msg.seq, action=step.action)
            )


def main(argv: list[str] | None = None) -> int:
    return service_main("planner", PlannerServiceConfig, PlannerService, argv)
