"""The perception process (``python -m services.perception``, ``lrognav-perception``); see README.md.

Runs one segmenter backend of :data:`lrognav.stages.BACKENDS` (``backend``). A backend that reads
``sensor/rgbd`` gets each frame (latest wins: a slow model labels the newest frame, never a
backlog); the ``gt`` backend reads the simulator's labels on ``sim/semantic``. Produces
``perception/semantic`` with the frame's ``seq`` and ``stamp_ns`` and the backend's name.
A backend that cannot be built (a missing or wrong model file) is one error line at start-up;
the process then stays up publishing nothing.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from lrognav import messages as m
from lrognav import stages
from lrognav.stages import Frame, StageKind
from lrognav.topics import topic
from lrognav.transport.service import Service, service_main


@dataclass(frozen=True)
class _PerceptionBase:
    """Label each frame."""

    backend: str = field(
        default="gt",
        metadata={"help": "segmenter: " + ", ".join(stages.backend_names(StageKind.SEGMENTER))},
    )

    def __post_init__(self) -> None:
        stages.backend(StageKind.SEGMENTER, self.backend)


# The backends' own settings (gt: miss_probability, ...) join as fields: env and flags for free.
PerceptionConfig = stages.with_backend_settings(
    StageKind.SEGMENTER, _PerceptionBase, "PerceptionConfig"
)


def build(cfg: PerceptionConfig, svc: Service) -> None:
    entry = stages.backend(StageKind.SEGMENTER, cfg.backend)
    try:
        segmenter = stages.build(StageKind.SEGMENTER, cfg.backend, cfg)
    except Exception as exc:
        # A perception that cannot start must not take the stack down with it: the service
        # stays up (its presence token says so) and publishes nothing, and the mapper, which
        # waits for labels, shows the gap instead of a crash loop.
        svc.log.error("segmenter %r cannot start, publishing nothing: %s", cfg.backend, exc)
        return
    pub = svc.publisher(topic("perception/semantic"))

    def publish(frame: Frame) -> None:
        if frame.seq == 0:
            segmenter.reset()
        labels = segmenter.segment(frame)
        pub.put(
            m.SemanticFrame(
                stamp_ns=frame.stamp_ns, seq=frame.seq, labels=labels, backend=cfg.backend
            )
        )

    if "sensor/rgbd" in entry.inputs:
        svc.subscribe(topic("sensor/rgbd"), lambda msg: publish(Frame.from_message(msg)))
    elif "sim/semantic" in entry.inputs:
        # Ground truth needs only the simulator's labels.
        svc.subscribe(
            topic("sim/semantic"),
            lambda msg: publish(Frame.from_truth(msg)),
        )
    else:
        raise ValueError(f"segmenter {cfg.backend!r} reads neither sensor/rgbd nor sim/semantic")


def main(argv: list[str] | None = None) -> int:
    return service_main("perception", PerceptionConfig, build, argv)
