"""The mapper process (``python -m services.mapper``, ``lrognav-mapper``); see README.md.

Consumes ``sensor/rgbd`` and ``perception/semantic``; produces ``map/delta`` (what each frame
changed, with a keyframe for each new map and every ``keyframe_every`` frames; the goal
predictor and the planner rebuild the map from it), answers ``map/keyframe`` (the whole current
map, for a consumer that missed a delta), and publishes ``map/semantic`` (the whole map: uint8
channels, value x 255, SemExp layout) while anyone subscribes to it (monitors, the ROS 2 bridge,
an external goal predictor); encoding 4.6 MB per frame for nobody cost more than mapping it.
Lock-step: a frame's depth and labels are paired by (seq, stamp);
free-running: a frame is mapped with its own labels (whichever of the two comes first waits for
the other) unless the next frame comes before them; then it is mapped with the newest labels of
its episode, whatever frame they came from (a slow detector delays the map by one frame, never
stops it), unless the camera has moved on more than ``max_label_age_s`` since those were
captured: then the frame is not mapped (perception is gone or far behind, and old labels would
be painted where the camera no longer looks), so no map goes out and the planner stops the base.
Skipped frames count as ``dropped`` on ``sensor/rgbd`` (``lrognav stats``); frames mapped with
another frame's labels are counted too, and both are logged while they grow. A new episode
shows as frame 0 or as a frame number going back; labels captured before its first frame are
never used in it.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

from lrognav import codec
from lrognav import messages as m
from lrognav.lockstep import FreeRunningJoiner, JoinEvent, SeqJoiner
from lrognav.mapping.delta import DEFAULT_KEYFRAME_EVERY, KEYFRAME_CODECS, MapDeltaEncoder
from lrognav.mapping.mapper import (
    CATEGORY_PROFILE_DEFAULT,
    CATEGORY_PROFILE_NAMES,
    HEIGHT_BAND_DEFAULT,
    HEIGHT_BANDS_M,
)
from lrognav.mapping.snapshot import MapSnapshot
from lrognav.mapping.stage import MappingStage, mapper_config_for_frame
from lrognav.stages import Frame
from lrognav.topics import MAP_KEYFRAME, query_key, topic
from lrognav.transport.service import Service, service_main

LOG_EVERY_S = 5.0  # free-running: the late and skipped frame counts, at most this often


@dataclass(frozen=True)
class MapperServiceConfig:
    """Build the semantic map."""

    map_size_cells: int = field(
        default=480, metadata={"help": "map side, cells of 5 cm (480 = 24 m)"}
    )
    lockstep: bool = field(default=True, metadata={"help": "pair depth and labels by frame"})
    height_band: str = field(
        default=HEIGHT_BAND_DEFAULT,
        metadata={"help": "obstacle and category height band: " + ", ".join(HEIGHT_BANDS_M)},
    )
    category_profile: str = field(
        default=CATEGORY_PROFILE_DEFAULT,
        metadata={
            "help": "how labels become mapped categories: gt (mapped at first sight, for "
            "ground-truth labels), learned (evidence over frames, for a segmenter), auto (by "
            "each episode's first labels: gt for the gt backend's, learned for any other)"
        },
    )
    keyframe_every: int = field(
        default=DEFAULT_KEYFRAME_EVERY,
        metadata={"help": "map/delta: send the whole map every N frames"},
    )
    max_label_age_s: float = field(
        default=0.25,
        metadata={
            "help": "free-running: labels older than this (by the newest frame's stamp) are "
            "not fused; the frame is skipped, s"
        },
    )

    def __post_init__(self) -> None:
        if self.height_band not in HEIGHT_BANDS_M:
            raise ValueError(
                f"height_band {self.height_band!r}: expected one of {', '.join(HEIGHT_BANDS_M)}"
            )
        if self.category_profile not in CATEGORY_PROFILE_NAMES:
            raise ValueError(
                f"category_profile {self.category_profile!r}: expected one of "
                f"{', '.join(CATEGORY_PROFILE_NAMES)}"
            )
        if self.keyframe_every < 1:
            raise ValueError(f"keyframe_every must be at least 1, got {self.keyframe_every}")
        if self.map_size_cells < 100:
            raise ValueError("map_size_cells must be at least 100 (the 5 m vision range)")
        if not self.max_label_age_s > 0:  # NaN too
            raise ValueError(f"max_label_age_s must be positive, got {self.max_label_age_s}")


class MapperService:
    def __init__(self, cfg: MapperServiceConfig, svc: Service) -> None:
        self.cfg = cfg
        self.svc = svc
        self.stage: MappingStage | None = None
        self.last: tuple[MapSnapshot, int] | None = None  # the last map and its frame's stamp
        parts = {"rgbd": topic("sensor/rgbd"), "labels": topic("perception/semantic")}
        self.joiner = SeqJoiner(tuple(parts), on_drop=lambda name: svc.note_dropped(parts[name]))
        self.free = FreeRunningJoiner(
            self._map,
            fits=_labels_fit,
            max_age_ns=round(cfg.max_label_age_s * 1e9),
            on_skip=self._skipped,
        )
        self.reported: tuple[float, int, int] = (-LOG_EVERY_S, 0, 0)  # when, late, skipped
        self.warned_old_s = -LOG_EVERY_S
        self.encoder = MapDeltaEncoder(cfg.keyframe_every)
        self.last_delta: m.SemanticMapDelta | None = None
        self.pub = svc.publisher(topic("map/semantic"))
        self.pub_delta = svc.publisher(topic("map/delta"))
        svc.queryable(query_key(svc.bus_config.robot, MAP_KEYFRAME), self.on_keyframe_query)
        svc.subscribe(parts["rgbd"], self.on_frame)
        svc.subscribe(parts["labels"], self.on_labels)

    def on_frame(self, msg: m.RgbdFrame) -> None:
        if self.cfg.lockstep:
            self._joined(self.joiner.add("rgbd", msg))
        else:
            self.free.add_frame(msg)

    def on_labels(self, msg: m.SemanticFrame) -> None:
        if self.cfg.lockstep:
            self._joined(self.joiner.add("labels", msg))
        else:
            self.free.add_side(msg)

    def _skipped(self, frame: m.RgbdFrame, reason: str) -> None:
        self.svc.note_dropped(topic("sensor/rgbd"))
        now = time.monotonic()
        if reason != "old" or now - self.warned_old_s < LOG_EVERY_S:
            self._report()
            return
        self.warned_old_s = now
        age_s = self.free.age_ns(frame, self.free.latest) / 1e9
        self.svc.log.warning(
            "frame %d not mapped: the newest labels are %.2f s old (max_label_age_s %.2f; is "
            "perception running?); %s",
            frame.seq,
            age_s,
            self.cfg.max_label_age_s,
            self._counts(),
        )

    def _counts(self) -> str:
        skipped = sum(self.free.skipped.values())
        why = ", ".join(f"{n} {r}" for r, n in sorted(self.free.skipped.items())) or "none"
        return (
            f"{skipped} frames skipped so far ({why}), {self.free.late} mapped with another "
            "frame's labels"
        )

    def _report(self) -> None:
        """Say, at most every LOG_EVERY_S while they grow, how many free-running frames were
        mapped with another frame's labels and how many were skipped."""
        now = time.monotonic()
        counts = (self.free.late, sum(self.free.skipped.values()))
        if now - self.reported[0] < LOG_EVERY_S or counts == self.reported[1:]:
            return
        self.reported = (now, *counts)
        self.svc.log.info("free-running: %s", self._counts())

    def _joined(self, joined) -> None:
        if joined is None:
            return
        event, parts = joined
        try:
            self._map(event, parts["rgbd"], parts["labels"])
        except Exception:
            # Not mapped: its resend maps it again instead of repeating the last frame's delta.
            self.joiner.failed((parts["rgbd"].seq, parts["rgbd"].stamp_ns))
            raise

    def _map(self, event: JoinEvent, msg: m.RgbdFrame, labels: m.SemanticFrame) -> None:
        if event == JoinEvent.REPEAT and self.last_delta is not None:
            self._put_delta(self.last_delta)
            if self.last is not None and self.pub.has_subscribers():
                self.pub.put(self.last[0].to_message(self.last[1]))
            return
        frame = Frame.from_message(msg)
        if event == JoinEvent.NEW_EPISODE or self.stage is None:
            config = mapper_config_for_frame(
                frame,
                self.cfg.map_size_cells,
                self.cfg.height_band,
                self.cfg.category_profile,
                labels.backend,
            )
            if self.stage is None or self.stage.config != config:
                # a new camera: new arrays; the same one reuses them (no 40 MB churn per episode)
                self.stage = MappingStage(config)
            self.stage.reset(frame.pose)
            self.encoder.start(msg.stamp_ns)
            self.svc.log.info(
                "new episode: map of %d cells around (%.2f, %.2f), hfov %.1f deg, categories "
                "by the %s profile (labels from %r)",
                self.cfg.map_size_cells,
                frame.pose.x_m,
                frame.pose.y_m,
                math.degrees(frame.hfov_rad),
                config.category_profile,
                labels.backend,
            )
        snapshot: MapSnapshot = self.stage.run(frame, labels.labels)
        if not self.cfg.lockstep and self.free.late:
            self._report()
        self.last_delta = self.encoder.delta(
            snapshot, msg.stamp_ns, self.stage.mapper.last_update_box
        )
        self._put_delta(self.last_delta)
        self.last = (snapshot, msg.stamp_ns)
        if self.pub.has_subscribers():
            self.pub.put(snapshot.to_message(msg.stamp_ns))

    def _put_delta(self, delta: m.SemanticMapDelta) -> None:
        self.pub_delta.put(delta, KEYFRAME_CODECS if delta.keyframe else None)

    def on_keyframe_query(self, _payload: bytes, _params: str) -> tuple[bytes, str]:
        """The whole current map (from Zenoh's thread; the map lives on the spin thread)."""
        keyframe = self.svc.call_on_spin(self.encoder.keyframe, timeout_s=5.0)
        if keyframe is None:
            raise LookupError("no map yet")
        return codec.encode(keyframe, KEYFRAME_CODECS), codec.encoding_of(m.SemanticMapDelta)


def _labels_fit(frame: m.RgbdFrame, labels: m.SemanticFrame) -> bool:
    return labels.labels.shape == frame.depth_m.shape


def main(argv: list[str] | None = None) -> int:
    return service_main("mapper", MapperServiceConfig, MapperService, argv)
