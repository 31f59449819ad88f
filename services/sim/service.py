"""The simulator process (``python -m services.sim``, ``lrognav-sim``); see README.md.

Consumes ``cmd/action`` and ``cmd/vel`` and reset requests on ``sim/reset``; produces
``sensor/rgbd``, ``sensor/odom``, ``sim/semantic`` (ground-truth labels for perception ``gt``
and the agent's true room for room_clip ``gt``),
``task/goal`` and ``episode/status``. The world itself is :class:`lrognav.world.simulator.Simulator`;
the reset and the episode's messages are :class:`lrognav.world.episode_service.EpisodeBook`'s.

Lock-step mode (evaluation): frame n is published, and only an action carrying ``seq`` n moves
the agent; the next frame is n + 1. An action for any other frame is counted and ignored, and a
frame nobody answered is sent again after ``resend_after_s`` (map fusion is a max, so a repeat
changes nothing downstream), which makes the start order of the services irrelevant.
A restarted sim resumes its episode (``state_file``, which ``lrognav up --restart`` sets): after
every step it writes the episode's reset request, the actions taken and the stamp of the frame it
shows; a new process replays those actions in the same deterministic world (the odometry noise is
seeded per episode) and shows that frame again with its original stamp, so the services take it
for a resent frame and answer it as before, and the episode goes on as if nothing had happened.
Free-running mode (robot-like): the world advances every 1 / ``rate_hz`` seconds with the
latest velocity command (zero after ``cmd_timeout_s``, as a real base's watchdog; cut to the
Kobuki's limits, :mod:`lrognav.base_limits`, counted and logged) or the latest discrete action,
and publishes a frame each tick.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

from lrognav import messages as m
from lrognav.base_limits import clamp_velocity
from lrognav.config import BusConfig
from lrognav.topics import SIM_RESET, query_key, topic
from lrognav.transport.service import Service, release_freed_memory, service_main
from lrognav.world.appearance import APPEARANCES, DEFAULT_APPEARANCE, check_appearance
from lrognav.world.episode_host import EpisodeProgress
from lrognav.world.episode_service import EpisodeBook, reset_queryable
from lrognav.world.episode_source import EpisodeSourceConfig, load_house_episodes
from lrognav.world.episodes import START_SNAP_M
from lrognav.world.simulator import Observation, Simulator, SimulatorConfig


@dataclass(frozen=True)
class SimConfig(EpisodeSourceConfig):
    """Simulate a house, an agent and its episodes."""

    autostart: bool = field(default=True, metadata={"help": "start an episode at boot"})
    width: int = field(default=640, metadata={"help": "image width, px"})
    height: int = field(default=480, metadata={"help": "image height, px"})
    hfov_deg: float = field(default=79.0, metadata={"help": "horizontal field of view, deg"})
    max_steps: int = field(default=500, metadata={"help": "episode step limit"})
    lockstep: bool = field(default=True, metadata={"help": "wait for the action for each frame"})
    rate_hz: float = field(default=10.0, metadata={"help": "free-running step rate, Hz"})
    cmd_timeout_s: float = field(
        default=0.5, metadata={"help": "free-running velocity watchdog, s"}
    )
    resend_after_s: float = field(
        default=2.0, metadata={"help": "lock-step: resend an unanswered frame, s"}
    )
    appearance: str = field(
        default=DEFAULT_APPEARANCE,
        metadata={"help": f"materials and lights: {' | '.join(APPEARANCES)}"},
    )
    state_file: Path | None = field(
        default=None,
        metadata={"help": "keep the running episode here, so a restarted sim resumes it"},
    )
    start_snap_m: float = field(
        default=START_SNAP_M,
        metadata={"help": "move a start the body does not fit this far at most, m (0: refuse)"},
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        check_appearance(self.appearance)
        if self.rate_hz <= 0 or self.resend_after_s <= 0 or self.cmd_timeout_s <= 0:
            raise ValueError("rate_hz, resend_after_s and cmd_timeout_s must be positive")
        if not self.start_snap_m >= 0:
            raise ValueError(f"start_snap_m must be >= 0, got {self.start_snap_m}")


# At most one "cmd/vel clamped" line this often; the count in it covers the silent ones.
CLAMP_LOG_EVERY_S = 5.0

# v2: JSON lines, a header for the episode and then one line per step (its motion and the frame
# it shows), appended: rewriting the whole episode each step grew with its length (16 % of the
# sim's time in a soak). A torn last line, from a crash mid-write, is ignored on resume.
STATE_VERSION = 2


class SimService:
    """Owns the simulator; every method runs on the service's spin thread."""

    def __init__(self, cfg: SimConfig, svc: Service) -> None:
        self.cfg = cfg
        self.svc = svc
        self.sim = Simulator(
            SimulatorConfig(
                width=cfg.width,
                height=cfg.height,
                hfov_deg=cfg.hfov_deg,
                max_steps=cfg.max_steps,
                seed=cfg.seed,
                appearance=cfg.appearance,
                start_snap_m=cfg.start_snap_m,
            )
        )
        self.book = EpisodeBook(cfg, cfg.max_steps)
        self.obs: Observation | None = None
        self.frame_seq = 0
        self.frame_stamp: tuple[int, int] | None = None
        self.episode_stamp = 0
        self.last_frame_s = 0.0
        self.ignored_actions = 0
        self.velocity: tuple[float, float, float] | None = None  # linear, angular, when
        self.clamped_commands = 0  # cmd/vel beyond the base's limits, cut to them
        self._clamp_logged_s = -CLAMP_LOG_EVERY_S
        self.pending_action: m.DiscreteAction | None = None
        # What the state file holds: the episode's reset, and every motion since ("a", action)
        # or ("v", linear, angular, dt), replayed by a restarted sim.
        self.reset_request: dict | None = None
        self.motions: list[list] = []
        self._state_episode: int | None = None  # the episode whose header the state file holds
        self._state_motions = 0  # motions in the state file
        self._pub_rgbd = svc.publisher(topic("sensor/rgbd"))
        self._pub_odom = svc.publisher(topic("sensor/odom"))
        self._pub_labels = svc.publisher(topic("sim/semantic"))
        self._pub_goal = svc.publisher(topic("task/goal"))
        self._pub_status = svc.publisher(topic("episode/status"))
        svc.subscribe(topic("cmd/action"), self.on_action)
        svc.subscribe(topic("cmd/vel"), self.on_velocity, latest=True)
        svc.queryable(
            query_key(svc.bus_config.robot, SIM_RESET),
            reset_queryable(self.reset, svc.call_on_spin),
        )
        if cfg.lockstep:
            svc.every(min(0.25, cfg.resend_after_s / 2), self.resend_if_stale)
        else:
            svc.every(1.0 / cfg.rate_hz, self.tick)
        svc.every(1.0, self.publish_status)
        svc.every(1.0, self.publish_task)

    # ---- episodes ---------------------------------------------------------------------------
    def _data_dir(self) -> Path | None:
        if self.cfg.data_dir is not None:
            return self.cfg.data_dir
        env = os.environ.get("LROGNAV_DATA_DIR")
        return Path(env) if env else None

    def load(self, spec: str) -> None:
        house, episodes = load_house_episodes(self.cfg, spec, self._data_dir())
        # The spec is kept: a reset naming the house by it keeps the house, the state file has it.
        self.book.loaded(house, episodes, spec)
        release_freed_memory()
        self.svc.log.info(
            "house %s: %.1f m2 navigable, %d episodes",
            house.name,
            house.navigable_area_m2,
            len(episodes),
        )

    def reset(self, request: m.SimReset) -> m.SimResetReply:
        spec = self.book.house_to_load(request)
        if spec is not None:
            self.load(spec)
        episode = self.book.pick(request)
        assert self.book.house is not None
        self.obs = self.sim.reset(self.book.house, episode)
        self.book.episode = episode
        self.frame_seq = 0
        self.frame_stamp = None
        self.velocity = None
        self.pending_action = None
        self.reset_request = {
            "house": self.book.spec,
            "target": request.target,
            "episode_index": request.episode_index,
        }
        self.motions = []
        reply = self.book.reply(self.obs.pose, self.obs.distance_to_goal_m)
        self.svc.log.info(
            "episode %s: find a %s, %.2f m away%s",
            reply.episode_id,
            reply.target,
            reply.geodesic_distance_m,
            f"; start moved {self.sim.start_moved_m:.3f} m to where the body fits"
            if self.sim.start_moved_m > 0
            else "",
        )
        # The task goal carries frame 0's stamp, so services can tell which episode it belongs to.
        self.frame_stamp = (0, time.time_ns())
        self.episode_stamp = self.frame_stamp[1]
        self.save_state()
        self.publish_task()
        self.publish_status()
        self.publish_frame()
        return reply

    def publish_task(self) -> None:
        if self.book.episode is not None and self.frame_stamp is not None:
            stamp = self.frame_stamp[1] if self.frame_stamp[0] == 0 else self.episode_stamp
            self._pub_goal.put(self.book.task(stamp))

    # ---- publishing -------------------------------------------------------------------------
    def publish_frame(self) -> None:
        obs = self.obs
        if obs is None or obs.rgb is None or obs.depth_m is None or obs.labels is None:
            return
        # A resent frame keeps its capture stamp: downstream services tell repeats by it.
        if self.frame_stamp is None or self.frame_stamp[0] != self.frame_seq:
            self.frame_stamp = (self.frame_seq, time.time_ns())
        stamp = self.frame_stamp[1]
        pose = obs.odometry  # what a robot knows: its odometry, not the ground truth
        self._pub_odom.put(m.Odometry(stamp_ns=stamp, seq=self.frame_seq, pose=pose))
        frame = dataclasses.replace(self.sim.frame(obs, stamp), seq=self.frame_seq)
        self._pub_labels.put(
            m.SemanticFrame(
                stamp_ns=stamp,
                seq=self.frame_seq,
                labels=obs.labels,
                backend="sim",
                truth_room=frame.truth_room,
            )
        )
        self._pub_rgbd.put(frame.to_message())
        self.last_frame_s = time.monotonic()

    def publish_status(self) -> None:
        obs = self.obs
        if obs is None or self.book.episode is None:
            return
        # The frame shown, not the simulator: after a refused reset it still shows the last one.
        progress = EpisodeProgress(
            done=obs.done,
            step=obs.step,
            path_length_m=self.sim.path_length_m,
            distance_to_goal_m=obs.distance_to_goal_m,
            result=obs.result,
        )
        self._pub_status.put(self.book.status(self.frame_seq, progress))

    # ---- acting -----------------------------------------------------------------------------
    def on_action(self, msg: m.ActionCommand) -> None:
        if self.obs is None or self.obs.done:
            self.ignored_actions += 1
            return
        if not self.cfg.lockstep:
            self.pending_action = msg.action
            return
        if msg.seq != self.frame_seq:
            self.ignored_actions += 1
            self.svc.log.debug(
                "ignored %s for frame %d (current %d)", msg.action.name, msg.seq, self.frame_seq
            )
            return
        self._apply(msg.action)

    def _apply(self, action: m.DiscreteAction) -> None:
        self.obs = self.sim.step(action)
        self.motions.append(["a", int(action)])
        self.frame_seq += 1
        self._after_step()

    def _after_step(self) -> None:
        assert self.obs is not None
        # The next frame's stamp is fixed before it is saved: a sim restarted after this shows
        # the frame with this stamp, which downstream takes for a resend if it saw it already.
        self.frame_stamp = (self.frame_seq, time.time_ns())
        self.save_state()
        if not self.obs.done:
            # The frame first: the stack's next step starts with it, and the status (which
            # nothing in the step waits for) would only delay it.
            self.publish_frame()
        # Lock-step: a status after every step (the step is the pace, and eval watches it).
        # Free-running: once a second (the timer) and at the end, the table's 1 Hz.
        if self.cfg.lockstep or self.obs.done:
            self.publish_status()
        if self.obs.done:
            r = self.obs.result
            assert r is not None
            self.svc.log.info(
                "episode %s ended after %d steps: %s (SPL %.3f, DTS %.2f m)",
                self.book.episode_id,
                r.steps,
                r.outcome.value,
                r.spl,
                r.dts_m,
            )

    def on_velocity(self, msg: m.VelocityCommand) -> None:
        # Cut to the Kobuki's limits, as the real base's bridge does: the agent is that base, and
        # an unclamped 1e6 m/s command teleported it 4.9 m in one tick.
        linear, angular, clamped = clamp_velocity(msg.linear_mps, msg.angular_radps)
        now = time.monotonic()
        if clamped:
            self.clamped_commands += 1
            if now - self._clamp_logged_s >= CLAMP_LOG_EVERY_S:
                self._clamp_logged_s = now
                self.svc.log.warning(
                    "cmd/vel (%g m/s, %g rad/s) is beyond the base's limits: clamped to "
                    "(%g m/s, %g rad/s); %d command(s) clamped so far",
                    msg.linear_mps,
                    msg.angular_radps,
                    linear,
                    angular,
                    self.clamped_commands,
                )
        self.velocity = (linear, angular, now)

    def tick(self) -> None:
        """Free-running: advance one period with the latest command."""
        if self.obs is None or self.obs.done:
            return
        if self.pending_action is not None:
            action, self.pending_action = self.pending_action, None
            self._apply(action)
            return
        linear = angular = 0.0
        if (
            self.velocity is not None
            and time.monotonic() - self.velocity[2] <= self.cfg.cmd_timeout_s
        ):
            linear, angular = self.velocity[0], self.velocity[1]
        self.obs = self.sim.step_velocity(linear, angular, 1.0 / self.cfg.rate_hz)
        self.motions.append(["v", linear, angular, 1.0 / self.cfg.rate_hz])
        self.frame_seq += 1
        self._after_step()

    # ---- surviving a restart ---------------------------------------------------------------
    def save_state(self) -> None:
        """Record the episode so far: its header (atomically) when the episode is new, else one
        appended line with the step's motion and the frame the sim now shows."""
        path = self.cfg.state_file
        if path is None or self.reset_request is None or self.frame_stamp is None:
            return
        if self._state_episode != self.episode_stamp:
            header = {
                "version": STATE_VERSION,
                "reset": self.reset_request,
                "episode_id": self.book.episode_id,
                "episode_stamp_ns": self.episode_stamp,
            }
            entries = [{"motion": mo, "frame": None} for mo in self.motions] or [{"motion": None}]
            entries[-1]["frame"] = list(self.frame_stamp)
            lines = [header, *entries]
            tmp = path.with_name(path.name + ".tmp")
            tmp.write_text("".join(json.dumps(line) + "\n" for line in lines))
            os.replace(tmp, path)
            self._state_episode = self.episode_stamp
            self._state_motions = len(self.motions)
            return
        new = self.motions[self._state_motions :]
        entries = [{"motion": mo, "frame": None} for mo in new] or [{"motion": None}]
        entries[-1]["frame"] = list(self.frame_stamp)
        with path.open("a") as f:
            f.write("".join(json.dumps(e) + "\n" for e in entries))
        self._state_motions = len(self.motions)

    @staticmethod
    def read_state(path: Path) -> dict:
        """The state file as one record: header fields, ``motions`` and the last ``frame``."""
        lines = path.read_text().split("\n")
        state = json.loads(lines[0])
        if state.get("version") != STATE_VERSION:
            raise ValueError(f"state version {state.get('version')!r}")
        motions, frame = [], None
        for line in lines[1:]:
            try:
                entry = json.loads(line)
            except json.JSONDecodeError:
                break  # the last line, torn by a crash mid-write (or the final newline)
            if entry.get("motion") is not None:
                motions.append(entry["motion"])
            if entry.get("frame") is not None:
                frame = entry["frame"]
        if frame is None:
            raise ValueError("no frame recorded")
        return {**state, "motions": motions, "frame": frame}

    def resume(self) -> bool:
        """Resume the episode in ``state_file``: replay its motions, show its frame again.
        False (and a fresh start) when there is none or it cannot be read."""
        path = self.cfg.state_file
        if path is None or not path.is_file():
            return False
        try:
            state = self.read_state(path)
            request = m.SimReset(**state["reset"])
            motions = [list(x) for x in state["motions"]]
            seq, stamp = (int(v) for v in state["frame"])
            episode_stamp = int(state["episode_stamp_ns"])
        except (OSError, ValueError, KeyError, TypeError) as exc:
            self.svc.log.warning("cannot resume from %s (%s): starting afresh", path, exc)
            return False
        if seq != len(motions):
            self.svc.log.warning(
                "cannot resume from %s: frame %d after %d motions", path, seq, len(motions)
            )
            return False
        t0 = time.monotonic()
        try:
            if self.book.house is None or request.house != self.book.spec:
                self.load(request.house)
        except (ValueError, FileNotFoundError) as exc:
            self.svc.log.warning("cannot resume from %s (%s): starting afresh", path, exc)
            return False
        episode = self.book.pick(request)
        assert self.book.house is not None
        obs = self.sim.reset(self.book.house, episode)
        for motion in motions:
            if obs.done:
                break
            if motion[0] == "a":
                obs = self.sim.step(m.DiscreteAction(motion[1]))
            else:
                obs = self.sim.step_velocity(float(motion[1]), float(motion[2]), float(motion[3]))
        self.obs, self.book.episode = obs, episode
        self.reset_request = state["reset"]
        self.motions = motions
        self._state_episode, self._state_motions = episode_stamp, len(motions)
        self.frame_seq = seq
        self.frame_stamp = (seq, stamp)
        self.episode_stamp = episode_stamp
        if self.book.episode_id != state.get("episode_id"):
            self.svc.log.warning(
                "state file %s names episode %s, the house gives %s: starting afresh",
                path,
                state.get("episode_id"),
                self.book.episode_id,
            )
            self.obs = self.book.episode = None
            self.reset_request = None
            return False
        self.svc.log.warning(
            "resumed episode %s at step %d (%d motions replayed in %.1f s)",
            self.book.episode_id,
            obs.step,
            len(motions),
            time.monotonic() - t0,
        )
        self.publish_task()
        self.publish_status()
        if not obs.done:
            self.publish_frame()
        return True

    def resend_if_stale(self) -> None:
        if (
            self.obs is not None
            and not self.obs.done
            and time.monotonic() - self.last_frame_s > self.cfg.resend_after_s
        ):
            self.publish_frame()


def run(cfg: SimConfig, bus_cfg: BusConfig, *, signals: bool = True) -> int:
    with Service("sim", bus_cfg, cfg) as svc:
        if signals:
            svc.install_signal_handlers()
        sim = SimService(cfg, svc)
        try:
            if not sim.resume():
                sim.load(cfg.house)
                if cfg.autostart:
                    sim.reset(m.SimReset())
            svc.spin()
        finally:
            sim.sim.close()
    return 0


def main(argv: list[str] | None = None) -> int:
    # MuJoCo picks its GL backend at import: on a headless host only EGL (or OSMesa) works.
    os.environ.setdefault("MUJOCO_GL", "egl")
    return service_main("sim", SimConfig, argv=argv, run=run, errors=(FileNotFoundError,))
