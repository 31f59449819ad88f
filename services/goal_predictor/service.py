"""The goal-predictor process (``python -m services.goal_predictor``); see README.md.

Consumes ``map/delta`` (rebuilding the mapper's map; a gap is filled from ``map/keyframe``) or,
with ``map_input=full``, whole maps on ``map/semantic`` (a mapper that publishes only those),
and ``task/goal``; produces ``goal/long_term`` (same seq and stamp as
the map) and, when the policy has one, ``goal/potentials`` (the value map it chose from). Its
policy is a goal backend of :data:`lrognav.stages.BACKENDS` (``method``); the latest
``perception/room`` belief goes to the policy as a side input.

Which belief: in lock-step (``lockstep=true``, the sim) a method that reads ``perception/room``
decides each map with the belief of the same frame (matched by seq and stamp, as the in-process
agent classifies the frame before its goal step), so a map waits for its belief, for at most
``room_wait_s`` (no room service running: then the latest belief, or none, with one warning).
Free-running, and for a map whose belief never comes, the latest belief is used.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from lrognav import DEFAULT_GOAL_METHOD, stages
from lrognav import messages as m
from lrognav.lockstep import SideInputJoiner
from lrognav.mapping.delta import Applied, MapReceiver
from lrognav.mapping.snapshot import MapSnapshot
from lrognav.planning.stage import goal_message
from lrognav.stages import DecisionOutcome, StageKind
from lrognav.topics import topic
from lrognav.transport.map_feed import KeyframeFetcher
from lrognav.transport.service import Service, service_main

MapMessage = m.SemanticMap | m.SemanticMapDelta
# Deltas queue (each one is needed to rebuild the map); the decision is taken on the newest.
DELTA_QUEUE_LENGTH = 64


@dataclass(frozen=True)
class _GoalPredictorBase:
    """Choose the long-term goal."""

    method: str = field(
        default=DEFAULT_GOAL_METHOD,
        metadata={"help": "goal policy: " + ", ".join(stages.backend_names(StageKind.GOAL))},
    )
    seed: int = field(default=0, metadata={"help": "policy seed"})
    replan_every_steps: int = field(
        default=10, metadata={"help": "fbe: pick a new frontier every T steps"}
    )
    publish_potentials: bool = field(
        default=True, metadata={"help": "publish the value map for monitoring"}
    )
    lockstep: bool = field(
        default=True,
        metadata={"help": "decide each map with its own frame's room belief (a room method)"},
    )
    room_wait_s: float = field(
        default=1.0, metadata={"help": "lock-step: longest wait for a map's room belief, s"}
    )
    map_input: Literal["delta", "full"] = field(
        default="delta",
        metadata={"help": "map/delta from our mapper, or whole maps on map/semantic"},
    )

    def __post_init__(self) -> None:
        stages.backend(StageKind.GOAL, self.method)
        if self.room_wait_s <= 0:
            raise ValueError(f"room_wait_s must be positive, got {self.room_wait_s}")


GoalPredictorConfig = stages.with_backend_settings(
    StageKind.GOAL, _GoalPredictorBase, "GoalPredictorConfig"
)


class GoalPredictorService:
    def __init__(self, cfg: GoalPredictorConfig, svc: Service) -> None:
        self.cfg = cfg
        self.svc = svc
        self.policy = stages.build(StageKind.GOAL, cfg.method, cfg)
        self.target: str | None = None
        self.task_stamp_ns: int | None = None  # = the stamp of its episode's frame 0
        self.policy_episode: int | None = None  # the task stamp the policy was last reset for
        self.pending: MapMessage | None = None  # a map that came before its task goal
        self.last_frame: tuple[int, int] | None = None
        self.last_goal: m.LongTermGoal | None = None
        self.reported_fallback: str | None = None
        entry = stages.backend(StageKind.GOAL, cfg.method)
        # Lock-step with a room-reading method: a map waits for the belief of its own frame.
        self.join_rooms = cfg.lockstep and "perception/room" in entry.inputs
        self.rooms = SideInputJoiner(self.join_rooms, cfg.room_wait_s)
        self.warned_no_room = False
        self.pub_goal = svc.publisher(topic("goal/long_term"))
        self.pub_potentials = svc.publisher(topic("goal/potentials"))
        svc.subscribe(topic("task/goal"), self.on_task)
        self.maps = MapReceiver()
        self.fetch_keyframe = KeyframeFetcher(svc)
        if cfg.map_input == "delta":
            svc.subscribe(
                topic("map/delta"), self.on_delta, latest=False, queue_length=DELTA_QUEUE_LENGTH
            )
        else:
            svc.subscribe(topic("map/semantic"), self.on_map)
        if self.join_rooms:
            # Every belief counts (one per frame): none may be dropped for a newer one.
            svc.subscribe(topic("perception/room"), self.on_room, latest=False)
            svc.every(min(0.1, cfg.room_wait_s), self.check_waiting)
        else:
            svc.subscribe(topic("perception/room"), self.on_room, latest=True)

    def on_room(self, msg: m.RoomBelief) -> None:
        waiting = self.rooms.add(msg)
        if waiting is not None:
            self.on_map(waiting)

    def check_waiting(self) -> None:
        """A map whose belief did not come within ``room_wait_s``: decide with the latest."""
        waiting = self.rooms.expired()
        if waiting is None:
            return
        if not self.warned_no_room:
            self.svc.log.warning(
                "no room belief for frame %d within %.1f s (is room_clip running?): "
                "deciding with the latest belief",
                waiting.seq,
                self.cfg.room_wait_s,
            )
            self.warned_no_room = True
        self.on_map(waiting, wait_for_room=False)

    def on_task(self, msg: m.TaskGoal) -> None:
        if msg.stamp_ns != self.task_stamp_ns:
            self.svc.log.info("task: find a %s (%s)", msg.target, msg.episode_id)
        self.target = msg.target
        self.task_stamp_ns = msg.stamp_ns
        if self.pending is not None:
            pending, self.pending = self.pending, None
            self.on_map(pending)

    def on_delta(self, msg: m.SemanticMapDelta) -> None:
        result = self.maps.take(msg, self.fetch_keyframe)
        if result in (Applied.STALE, Applied.GAP):
            self.svc.note_dropped(topic("map/delta"))
            return
        if result == Applied.APPLIED and self.svc.pending(topic("map/delta")):
            return  # a newer map is queued: decide on that one (latest wins, as whole maps do)
        self.on_map(msg)

    def on_map(self, msg: MapMessage, wait_for_room: bool = True) -> None:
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
        ready, room_belief = self.rooms.side_input(msg, wait=wait_for_room)
        if not ready:
            return  # it waits for the belief of its own frame
        if isinstance(msg, m.SemanticMapDelta) and not self.maps.holds(msg):
            return  # it waited, and a newer map has been applied since (that one is decided)
        # A new episode starts at frame 0; a (re)started process joins one in its middle, so the
        # policy is also reset the first time it sees a map of a task it was not reset for.
        if msg.seq == 0 or self.policy_episode != self.task_stamp_ns:
            self.policy.reset(self.target)
            self.policy_episode = self.task_stamp_ns
            if msg.seq > 0:
                self.svc.log.info("joined the episode at frame %d: policy reset", msg.seq)
        if isinstance(msg, m.SemanticMapDelta):
            snapshot = self.maps.snapshot()
        else:
            reads = getattr(self.policy, "map_channels", None)
            snapshot = MapSnapshot.from_message(msg, only=reads(self.target) if reads else None)
        decision = self.policy.select(snapshot, self.target, room_belief)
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
        if not self.pub_potentials.has_subscribers():
            return  # nobody watches: a 480 x 480 float map per decision is not worth encoding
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
