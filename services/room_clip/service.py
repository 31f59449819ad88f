"""The room process (``python -m services.room_clip``, ``lrognav-room-clip``); see README.md.

Runs one rooms backend of :data:`lrognav.stages.BACKENDS` (``backend``) on the newest frame it
has (latest wins): the ``gt`` backend reads the simulator's true room on ``sim/semantic``
(``SemanticFrame/v2.truth_room``), a backend that reads ``sensor/rgbd`` gets camera frames.
Produces ``perception/room`` (``RoomBelief`` with the frame's ``seq`` and ``stamp_ns`` and the
backend's name).

Lock-step (``lockstep=true``, the sim and evaluation): one belief per frame, published as the
frame arrives, the backend's random stream reset at each episode's frame 0 and drawn once per
frame (a resent frame gets its earlier belief again), which is exactly what the in-process
agent does before its goal step, so the goal predictor, waiting for the belief of each map's
frame, decides as in process. Free-running (``lockstep=false``, a robot): a belief of the
newest frame every 1 / ``rate_hz`` seconds.

A learned backend whose model cannot be loaded (``ModelLoadError``, or its extra not installed)
is one error line at start-up; the service then stays up, alive and answering stats, with no
subscriptions and no beliefs, rather than taking the stack down with it.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

from lrognav import messages as m
from lrognav import stages
from lrognav.inference.onnx_model import ModelLoadError
from lrognav.stages import Frame, StageKind
from lrognav.topics import topic
from lrognav.transport.service import Service, service_main

log = logging.getLogger("room_clip")


@dataclass(frozen=True)
class _RoomClipBase:
    """Say which room the camera sees."""

    backend: str = field(
        default="gt",
        metadata={"help": "rooms backend: " + ", ".join(stages.backend_names(StageKind.ROOMS))},
    )
    rate_hz: float = field(default=2.0, metadata={"help": "free-running belief rate, Hz"})
    lockstep: bool = field(
        default=True, metadata={"help": "one belief per frame, as the frame arrives"}
    )

    def __post_init__(self) -> None:
        stages.backend(StageKind.ROOMS, self.backend)
        if self.rate_hz <= 0:
            raise ValueError(f"rate_hz must be positive, got {self.rate_hz}")


# The backends' own settings (gt: confusion_accuracy, ...) join as fields: env and flags for free.
RoomClipConfig = stages.with_backend_settings(StageKind.ROOMS, _RoomClipBase, "RoomClipConfig")


class RoomClipService:
    """Every method runs on the service's spin thread."""

    def __init__(self, cfg: RoomClipConfig, svc: Service) -> None:
        self.cfg = cfg
        self.svc = svc
        entry = stages.backend(StageKind.ROOMS, cfg.backend)
        self.pub = svc.publisher(topic("perception/room"))
        self.classifier = None
        try:
            self.classifier = stages.build(StageKind.ROOMS, cfg.backend, cfg)
        except (ModelLoadError, ImportError) as exc:
            # The stack keeps running without beliefs (a room method then decides without
            # them after its room_wait_s), rather than losing a service to a bad file.
            log.error(
                "room_clip: backend %r cannot start: %s; publishing no beliefs", cfg.backend, exc
            )
            return
        self.last_frame: tuple[int, int] | None = None  # (seq, stamp) of the last belief
        self.last_belief: m.RoomBelief | None = None
        self.latest: Frame | None = None  # free-running: the newest frame
        # A backend whose input depends on its settings says which (objects: its segmenter's).
        reads = getattr(self.classifier, "input_topic", None)
        if reads is None:
            reads = "sim/semantic" if "sim/semantic" in entry.inputs else None
        if reads is None and "sensor/rgbd" in entry.inputs:
            reads = "sensor/rgbd"
        if reads == "sim/semantic":
            # Ground truth needs only the simulator's labels and true room.
            svc.subscribe(
                topic("sim/semantic"), lambda msg: self.on_frame(Frame.from_truth(msg)), latest=True
            )
        elif reads == "sensor/rgbd":
            svc.subscribe(
                topic("sensor/rgbd"),
                lambda msg: self.on_frame(Frame.from_message(msg)),
                latest=True,
            )
        else:
            raise ValueError(
                f"rooms backend {cfg.backend!r} reads neither sim/semantic nor sensor/rgbd"
            )
        if not cfg.lockstep:
            svc.every(1.0 / cfg.rate_hz, self.tick)

    def on_frame(self, frame: Frame) -> None:
        if not self.cfg.lockstep:
            self.latest = frame
            return
        key = (frame.seq, frame.stamp_ns)
        if key == self.last_frame and self.last_belief is not None:
            self.pub.put(self.last_belief)  # a resent frame: its belief again, no second draw
            return
        if self.last_frame is not None and frame.seq > 0 and frame.stamp_ns < self.last_frame[1]:
            return  # a late copy of an older frame
        self.classify(frame)

    def tick(self) -> None:
        """Free-running: the belief of the newest frame."""
        if self.latest is not None:
            self.classify(self.latest)

    def classify(self, frame: Frame) -> None:
        key = (frame.seq, frame.stamp_ns)
        if self.last_frame is None or frame.seq == 0 and key != self.last_frame:
            self.classifier.reset()  # a new episode: its random stream restarts, as in process
        elif frame.seq < self.last_frame[0]:
            self.classifier.reset()  # a frame number going back: a new episode joined late
        self.last_belief = self.classifier.classify(frame)
        self.last_frame = key
        self.pub.put(self.last_belief)


def main(argv: list[str] | None = None) -> int:
    return service_main("room_clip", RoomClipConfig, RoomClipService, argv)
