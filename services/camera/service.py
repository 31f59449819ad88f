"""The camera process (``python -m services.camera``, ``lrognav-camera``); see README.md.

Consumes ``sensor/odom`` (the base's odometry), ``cmd/action`` (STOP ends the episode) and reset
requests on ``sim/reset``; produces ``sensor/rgbd`` at ``rate_hz``, ``sim/semantic`` (ground-truth
labels for perception ``gt``), ``task/goal`` and ``episode/status``. The camera itself is
:class:`lrognav.camera.virtual.VirtualCamera`: the embedded world rendered where the odometry
says the base is, mapped into the house frame from the episode's start pose; ``source=opencv``
replaces its RGB with OpenCV video (:class:`lrognav.camera.video.VideoRgbSource`). The reset
and the episode's messages are :class:`lrognav.world.episode_service.EpisodeBook`'s, as the sim's.

This is the robot profile's stand-in for the sim: it answers the same reset query and judges
the episode the same way, but never moves anything; the base moves (and stops) itself.
A restarted camera resumes its episode (``state_file``, which ``lrognav up --restart`` sets): at
the reset it writes the request and the odometry it anchored the episode to, then one line per
step with the odometry pose of the frame (or of the STOP); a new process scores those steps
again (:meth:`VirtualCamera.resume`) and goes on from the base's current odometry, with the
episode's stamp, so every service takes it for the same episode.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Literal

from lrognav import messages as m
from lrognav.camera.virtual import CameraFrame, VirtualCamera, VirtualCameraConfig
from lrognav.config import BusConfig
from lrognav.topics import SIM_RESET, query_key, topic
from lrognav.transport.service import Service, service_main
from lrognav.world.body import DiscFootprint
from lrognav.world.episode_service import (
    EpisodeBook,
    EpisodeJournal,
    JournalError,
    reset_queryable,
)
from lrognav.world.episode_source import EpisodeSourceConfig, load_house_episodes
from lrognav.world.episodes import START_SNAP_M, placed_episode

if TYPE_CHECKING:
    from lrognav.camera.video import VideoRgbSource

LOG_EVERY_S = 5.0
# The state file's layout (services/camera/README.md): a header, then one line per step.
STATE_VERSION = 1


@dataclass(frozen=True)
class CameraConfig(EpisodeSourceConfig):
    """Publish RGB-D frames at the base's odometry pose and judge the episode."""

    source: Literal["virtual", "opencv"] = field(
        default="virtual",
        metadata={"help": "virtual: render the world; opencv: RGB from video, depth rendered"},
    )
    video: str = field(default="0", metadata={"help": "opencv: device index or video file/URL"})
    video_loop: bool = field(default=True, metadata={"help": "opencv: restart a file at its end"})
    autostart: bool = field(
        default=True, metadata={"help": "start an episode once the first odometry arrives"}
    )
    width: int = field(default=640, metadata={"help": "image width, px"})
    height: int = field(default=480, metadata={"help": "image height, px"})
    hfov_deg: float = field(default=79.0, metadata={"help": "horizontal field of view, deg"})
    camera_height_m: float = field(default=0.88, metadata={"help": "camera height, m"})
    max_steps: int = field(default=500, metadata={"help": "episode step limit (frames)"})
    rate_hz: float = field(default=10.0, metadata={"help": "frame rate, Hz"})
    odom_timeout_s: float = field(
        default=0.5, metadata={"help": "no frame when the odometry is older than this, s"}
    )
    start_snap_m: float = field(
        default=START_SNAP_M,
        metadata={"help": "move a start the body does not fit this far at most, m (0: refuse)"},
    )
    state_file: Path | None = field(
        default=None,
        metadata={"help": "keep the running episode here, so a restarted camera resumes it"},
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.rate_hz <= 0 or self.odom_timeout_s <= 0:
            raise ValueError("rate_hz and odom_timeout_s must be positive")
        if not self.start_snap_m >= 0:
            raise ValueError(f"start_snap_m must be >= 0, got {self.start_snap_m}")
        self.camera()  # image size, field of view and step limit are checked there

    def camera(self) -> VirtualCameraConfig:
        return VirtualCameraConfig(
            width=self.width,
            height=self.height,
            hfov_deg=self.hfov_deg,
            camera_height_m=self.camera_height_m,
            max_steps=self.max_steps,
        )


class CameraService:
    """Owns the camera; every method but the reset query runs on the service's spin thread."""

    def __init__(
        self, cfg: CameraConfig, svc: Service, video: VideoRgbSource | None = None
    ) -> None:
        self.cfg = cfg
        self.svc = svc
        self.camera = VirtualCamera(cfg.camera())
        self.video = video  # a VideoRgbSource in opencv mode
        self.intrinsics = cfg.camera().intrinsics()
        self.book = EpisodeBook(cfg, cfg.max_steps)
        self.footprint: DiscFootprint | None = None  # of the loaded house, to place starts
        self.house_spec: str | None = None  # what the loaded house was loaded as
        self.journal = (
            EpisodeJournal(cfg.state_file, STATE_VERSION) if cfg.state_file is not None else None
        )
        self.odom: m.Odometry | None = None
        self.odom_at_s = 0.0
        self.frame_seq = 0
        self.episode_stamp_ns = 0
        self.autostart_pending = cfg.autostart
        self._last_log_s: dict[str, float] = {}
        self._pub_rgbd = svc.publisher(topic("sensor/rgbd"))
        self._pub_labels = svc.publisher(topic("sim/semantic"))
        self._pub_goal = svc.publisher(topic("task/goal"))
        self._pub_status = svc.publisher(topic("episode/status"))
        svc.subscribe(topic("sensor/odom"), self.on_odom, latest=True)
        svc.subscribe(topic("cmd/action"), self.on_action)
        svc.queryable(
            query_key(svc.bus_config.robot, SIM_RESET),
            reset_queryable(self.reset, svc.call_on_spin),
        )
        svc.every(1.0 / cfg.rate_hz, self.tick)
        svc.every(1.0, self.publish_status)
        svc.every(1.0, self.publish_task)

    def _warn_every(self, what: str, text: str, *args: object) -> None:
        now = time.monotonic()
        if now - self._last_log_s.get(what, -1e9) >= LOG_EVERY_S:
            self._last_log_s[what] = now
            self.svc.log.warning(text, *args)

    # ---- episodes ---------------------------------------------------------------------------
    def load(self, spec: str) -> None:
        env = os.environ.get("LROGNAV_DATA_DIR")
        house, episodes = load_house_episodes(self.cfg, spec, Path(env) if env else None)
        self.camera.load(house)  # a renderer that cannot start fails here, at boot
        self.footprint = DiscFootprint.for_agent(house, self.cfg.camera().radius_m)
        # The book is not given the spec: a reset that names the house by it, not by its name,
        # reloads it. The state file keeps it, so that a resume loads this very house.
        self.book.loaded(house, episodes)
        self.house_spec = spec
        self.svc.log.info(
            "house %s: %.1f m2 navigable, %d episodes, %dx%d camera at %.1f Hz (%s)",
            house.name,
            house.navigable_area_m2,
            len(episodes),
            self.cfg.width,
            self.cfg.height,
            self.cfg.rate_hz,
            self.cfg.source,
        )

    def fresh_odom(self) -> m.Odometry | None:
        if self.odom is None or time.monotonic() - self.odom_at_s > self.cfg.odom_timeout_s:
            return None
        return self.odom

    def reset(self, request: m.SimReset) -> m.SimResetReply:
        odom = self.fresh_odom()
        if odom is None:
            raise RuntimeError(
                "no fresh odometry on sensor/odom: the camera places the episode start at the "
                "base's current pose, so the base bridge (kobuki) must be running"
            )
        spec = self.book.house_to_load(request)
        if spec is not None:
            self.load(spec)
        assert self.book.house is not None and self.footprint is not None
        # The base is put where the body fits in the virtual world (the sim's rule).
        episode, moved_m = placed_episode(
            self.book.house, self.book.pick(request), self.footprint, self.cfg.start_snap_m
        )
        frame = self.camera.reset(self.book.house, episode, odom.pose)
        self.book.episode = episode
        self.frame_seq = 0
        self.episode_stamp_ns = time.time_ns()
        self._keep(
            lambda j: j.start(
                {
                    "reset": {
                        "house": self.house_spec,
                        "target": request.target,
                        "episode_index": request.episode_index,
                    },
                    "episode_id": self.book.episode_id,
                    "episode_stamp_ns": self.episode_stamp_ns,
                    "odom_at_start": _pose_list(odom.pose),
                }
            )
        )
        reply = self.book.reply(episode.start, frame.distance_to_goal_m)
        self.svc.log.info(
            "episode %s: find a %s, %.2f m away; odometry (%.2f, %.2f, %.0f deg) is the start%s",
            reply.episode_id,
            reply.target,
            reply.geodesic_distance_m,
            odom.pose.x_m,
            odom.pose.y_m,
            math.degrees(odom.pose.yaw_rad),
            f" (moved {moved_m:.3f} m to where the body fits)" if moved_m > 0 else "",
        )
        # The task goal carries frame 0's stamp, so services can tell which episode it is for.
        self.publish_task()
        self.publish_status()
        self.publish_frame(frame, self.episode_stamp_ns)
        return reply

    # ---- inputs -----------------------------------------------------------------------------
    def on_odom(self, msg: m.Odometry) -> None:
        self.odom = msg
        self.odom_at_s = time.monotonic()

    def on_action(self, msg: m.ActionCommand) -> None:
        # Other discrete actions are the base's to execute; the camera only sees where it went.
        if msg.action != m.DiscreteAction.STOP or not self.camera.running:
            return
        odom = self.odom  # a stale pose is still where the base last was: score it there
        if odom is None:
            return
        r = self.camera.stop(odom.pose)
        self._keep(lambda j: j.append({"odom": _pose_list(odom.pose), "stop": True}))
        self.publish_status()
        self.svc.log.info(
            "episode %s ended after %d steps: %s (SPL %.3f, DTS %.2f m, path %.2f m%s)",
            self.book.episode_id,
            r.steps,
            r.outcome.value,
            r.spl,
            r.dts_m,
            r.path_length_m,
            f", {self.camera.off_floor_frames} frames off the floor"
            if self.camera.off_floor_frames
            else "",
        )

    # ---- frames -----------------------------------------------------------------------------
    def tick(self) -> None:
        odom = self.fresh_odom()
        if self.autostart_pending and odom is not None:
            self.autostart_pending = False
            self.reset(m.SimReset())
            return
        if not self.camera.running:
            return
        if odom is None:
            self._warn_every("odom", "no fresh odometry on sensor/odom: not publishing frames")
            return
        frame = self.camera.capture(odom.pose)
        self.frame_seq += 1
        self._keep(lambda j: j.append({"odom": _pose_list(odom.pose)}))
        if frame.off_floor:
            self._warn_every(
                "floor", "the base is off the floor (inside a wall or object) in the virtual world"
            )
        self.publish_frame(frame, time.time_ns())
        if self.camera.done:
            # Between the start and the end, the status goes once a second (the table's 1 Hz).
            self.publish_status()
            r = self.camera.result()
            assert r is not None
            self.svc.log.info(
                "episode %s ended at the step limit (%d steps)", self.book.episode_id, r.steps
            )

    # ---- surviving a restart ---------------------------------------------------------------
    def _keep(self, write: Callable[[EpisodeJournal], None]) -> None:
        """Write to the state file, if there is one; a failed write costs the resume only."""
        if self.journal is None:
            return
        try:
            write(self.journal)
        except OSError as exc:
            self._warn_every(
                "state", "cannot write the state file %s (%s): a restart loses this episode",
                self.journal.path, exc,
            )  # fmt: skip

    def resume(self) -> bool:
        """Take up the episode in ``state_file``: load its house, score its steps again.
        False (the caller starts afresh) when there is none; a file that cannot be resumed
        from says why, in one warning."""
        if self.journal is None or not self.journal.path.is_file():
            return False
        path = self.journal.path
        try:
            header, entries = self.journal.read()
            request = m.SimReset(**header["reset"])
            odom_at_start = _pose(header["odom_at_start"])
            episode_stamp_ns = int(header["episode_stamp_ns"])
            steps = [(_pose(e["odom"]), bool(e.get("stop", False))) for e in entries]
        except (OSError, JournalError, KeyError, TypeError, ValueError) as exc:
            self.svc.log.warning("cannot resume from %s (%s): starting afresh", path, exc)
            return False
        try:
            if self.book.house is None or request.house != self.house_spec:
                self.load(request.house)
            episode = self.book.pick(request)
        except (ValueError, FileNotFoundError) as exc:
            self.svc.log.warning("cannot resume from %s (%s): starting afresh", path, exc)
            return False
        assert self.book.house is not None
        self.book.episode = episode
        if self.book.episode_id != header.get("episode_id"):
            self.svc.log.warning(
                "state file %s names episode %s, the house gives %s: starting afresh",
                path, header.get("episode_id"), self.book.episode_id,
            )  # fmt: skip
            self.book.episode = None
            return False
        t0 = time.monotonic()
        self.camera.resume(self.book.house, episode, odom_at_start, steps)
        self.frame_seq = sum(not stopped for _, stopped in steps)
        self.episode_stamp_ns = episode_stamp_ns
        self.autostart_pending = False  # the episode runs already
        self.svc.log.warning(
            "resumed episode %s at step %d%s (%d steps scored again in %.2f s); frames go on "
            "from the base's current odometry",
            self.book.episode_id,
            self.camera.steps,
            ", ended" if self.camera.done else "",
            len(steps),
            time.monotonic() - t0,
        )
        self.publish_task()
        self.publish_status()
        return True

    def publish_frame(self, frame: CameraFrame, stamp_ns: int) -> None:
        rgb = frame.rgb
        if self.video is not None:
            rgb = self.video.read()
        self._pub_labels.put(
            m.SemanticFrame(
                stamp_ns=stamp_ns, seq=self.frame_seq, labels=frame.labels, backend="sim"
            )
        )
        self._pub_rgbd.put(
            m.RgbdFrame(
                stamp_ns=stamp_ns,
                seq=self.frame_seq,
                rgb=rgb,
                depth_m=frame.depth_m,
                hfov_rad=math.radians(self.cfg.hfov_deg),
                camera_height_m=self.cfg.camera_height_m,
                pose=frame.pose,
                intrinsics=self.intrinsics,
            )
        )

    def publish_task(self) -> None:
        if self.book.episode is not None:
            self._pub_goal.put(self.book.task(self.episode_stamp_ns))

    def publish_status(self) -> None:
        if self.book.episode is not None:
            self._pub_status.put(self.book.status(self.frame_seq, self.camera.progress()))


def _pose_list(pose: m.Pose2D) -> list[float]:
    return [pose.x_m, pose.y_m, pose.yaw_rad]


def _pose(values: list[float]) -> m.Pose2D:
    x_m, y_m, yaw_rad = values
    return m.Pose2D(x_m=x_m, y_m=y_m, yaw_rad=yaw_rad)


def run(cfg: CameraConfig, bus_cfg: BusConfig, *, signals: bool = True) -> int:
    from contextlib import ExitStack

    with ExitStack() as stack:
        video = None
        if cfg.source == "opencv":
            from lrognav.camera.video import VideoRgbSource

            video = stack.enter_context(
                VideoRgbSource(cfg.video, cfg.width, cfg.height, loop=cfg.video_loop)
            )
        svc = stack.enter_context(Service("camera", bus_cfg, cfg))
        if signals:
            svc.install_signal_handlers()
        camera = CameraService(cfg, svc, video)
        stack.callback(camera.camera.close)
        if not camera.resume():
            camera.load(cfg.house)
        svc.spin()
    return 0


def main(argv: list[str] | None = None) -> int:
    # Headless by default: MuJoCo picks its GL backend at import, and a robot has no display.
    os.environ.setdefault("MUJOCO_GL", "egl")
    return service_main("camera", CameraConfig, argv=argv, run=run, errors=(FileNotFoundError,))
