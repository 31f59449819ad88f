"""The mapper process (``python -m services.mapper``, ``lrognav-mapper``); see README.md.

Consumes ``sensor/rgbd`` and ``perception/semantic``; produces ``map/semantic`` (uint8 channels,
value x 255, SemExp layout). Lock-step: a frame's depth and labels are paired by (seq, stamp);
free-running: each frame is mapped with the newest labels, whatever frame they came from.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from lrognav import messages as m
from lrognav.agent import MappingStage, MapSnapshot, mapper_config_for_frame
from lrognav.lockstep import JoinEvent, SeqJoiner
from lrognav.stages import Frame
from lrognav.topics import topic
from lrognav.transport.service import Service, service_main


@dataclass(frozen=True)
class MapperServiceConfig:
    """Build the semantic map."""

    map_size_cells: int = field(
        default=480, metadata={"help": "map side, cells of 5 cm (480 = 24 m)"}
    )
    lockstep: bool = field(default=True, metadata={"help": "pair depth and labels by frame"})

    def __post_init__(self) -> None:
        if self.map_size_cells < 100:
            raise ValueError("map_size_cells must be at least 100 (the 5 m vision range)")


class MapperService:
    def __init__(self, cfg: MapperServiceConfig, svc: Service) -> None:
        self.cfg = cfg
        self.svc = svc
        self.stage: MappingStage | None = None
        self.last: m.SemanticMap | None = None
        self.latest_labels: m.SemanticFrame | None = None
        parts = {"rgbd": topic("sensor/rgbd"), "labels": topic("perception/semantic")}
        self.joiner = SeqJoiner(tuple(parts), on_drop=lambda name: svc.note_dropped(parts[name]))
        self.pub = svc.publisher(topic("map/semantic"))
        svc.subscribe(parts["rgbd"], self.on_frame)
        svc.subscribe(parts["labels"], self.on_labels)

    def on_frame(self, msg: m.RgbdFrame) -> None:
        if self.cfg.lockstep:
            self._joined(self.joiner.add("rgbd", msg))
        elif (
            self.latest_labels is not None and self.latest_labels.labels.shape == msg.depth_m.shape
        ):
            self._map(
                JoinEvent.NEW_EPISODE if self.stage is None or msg.seq == 0 else JoinEvent.NEW,
                msg,
                self.latest_labels,
            )

    def on_labels(self, msg: m.SemanticFrame) -> None:
        if self.cfg.lockstep:
            self._joined(self.joiner.add("labels", msg))
        else:
            self.latest_labels = msg

    def _joined(self, joined) -> None:
        if joined is not None:
            event, parts = joined
            self._map(event, parts["rgbd"], parts["labels"])

    def _map(self, event: JoinEvent, msg: m.RgbdFrame, labels: m.SemanticFrame) -> None:
        if event == JoinEvent.REPEAT and self.last is not None:
            self.pub.put(self.last)
            return
        frame = Frame.from_message(msg)
        if event == JoinEvent.NEW_EPISODE or self.stage is None:
            self.stage = MappingStage(mapper_config_for_frame(frame, self.cfg.map_size_cells))
            self.stage.reset(frame.pose)
            self.svc.log.info(
                "new episode: map of %d cells around (%.2f, %.2f), hfov %.1f deg",
                self.cfg.map_size_cells,
                frame.pose.x_m,
                frame.pose.y_m,
                math.degrees(frame.hfov_rad),
            )
        snapshot: MapSnapshot = self.stage.run(frame, labels.labels)
        self.last = snapshot.to_message(msg.stamp_ns)
        self.pub.put(self.last)


def main(argv: list[str] | None = None) -> int:
    return service_main("mapper", MapperServiceConfig, MapperService, argv)
