"""The perception process (``python -m services.perception``, ``lrognav-perception``); see README.md.

Consumes ``sim/semantic`` (the simulator's ground-truth labels) for the ``gt`` backend; produces
``perception/semantic`` with the same ``seq`` and ``stamp_ns``, after the detector-error model.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from lrognav import messages as m
from lrognav.agent import PerceptionStage
from lrognav.perception.gt import DetectorErrorModel
from lrognav.topics import topic
from lrognav.transport.service import Service, service_main


@dataclass(frozen=True)
class PerceptionConfig:
    """Label each frame."""

    backend: Literal["gt"] = field(
        default="gt", metadata={"help": "gt: simulator labels (+ errors)"}
    )
    miss_probability: float = field(
        default=0.0, metadata={"help": "gt: drop a segment with this probability"}
    )
    confusion_probability: float = field(default=0.0, metadata={"help": "gt: relabel a segment"})
    min_area_px: int = field(
        default=0, metadata={"help": "gt: segments smaller than this are missed"}
    )
    erode_px: int = field(default=0, metadata={"help": "gt: erode masks by this many pixels"})
    seed: int = field(default=0, metadata={"help": "error-model seed"})

    def errors(self) -> DetectorErrorModel:
        return DetectorErrorModel(
            self.miss_probability, self.confusion_probability, self.min_area_px, self.erode_px
        )


def build(cfg: PerceptionConfig, svc: Service) -> None:
    stage = PerceptionStage(cfg.errors(), cfg.seed)
    pub = svc.publisher(topic("perception/semantic"))

    def on_labels(msg: m.SemanticFrame) -> None:
        if msg.seq == 0:
            stage.reset()
        labels = stage.run(msg.labels)
        pub.put(
            m.SemanticFrame(stamp_ns=msg.stamp_ns, seq=msg.seq, labels=labels, backend=cfg.backend)
        )

    svc.subscribe(topic("sim/semantic"), on_labels)


def main(argv: list[str] | None = None) -> int:
    return service_main("perception", PerceptionConfig, build, argv)
