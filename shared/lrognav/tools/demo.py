"""``lrognav demo``: one ObjectNav episode through the whole stack as separate processes.

Hosts the Zenoh router, starts sim, perception, room_clip, mapper, goal predictor and planner
(and the monitor if asked) as child processes, resets the sim to the requested house and target over its
queryable, follows the episode on the bus (frames, map, long-term goal, status) while printing
progress, and writes ``runs/<time>/episode.mp4`` (camera | map with path and goal) and
``trajectory.png`` (the house from above with the path), then stops every process.

``potentials=True`` (``lrognav demo --potentials``) also follows ``goal/potentials`` and draws
the learned policy's maps (fused, object, area, O2R, the goal marked) beside the map in the
video and in ``map.png``. Off by default: the goal predictor then encodes and sends a
480 x 480 float map per plane and decision (about 4.6 MB a step for lrognav), which it skips
while nobody subscribes, and the demo would keep one per step for the video.

``base="virtual-kobuki"`` runs the free-running robot profile instead of the sim: a virtual
Kobuki on a pty (the Kobuki bridge), the camera service rendering the house where the base's
odometry says it is (and judging the episode), the mapper free-running and the planner driving
``cmd/vel``.
"""

from __future__ import annotations

import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lrognav import codec, default_goal_method, stages
from lrognav import messages as m
from lrognav.config import BusConfig
from lrognav.mapping.mapper import CATEGORY_PROFILE_DEFAULT, resolve_category_profile
from lrognav.tools.launcher import Launcher, child_spec
from lrognav.topics import SIM_RESET, alive_key, alive_pattern, query_key, topic
from lrognav.transport.bus import Bus
from lrognav.world.episodes import START_SNAP_M

# room_clip always runs (a method that does not read perception/room ignores its beliefs).
STACK = ("sim", "perception", "room_clip", "mapper", "goal_predictor", "planner")
# The robot profile: the base bridge and a camera instead of the sim.
ROBOT_STACK = ("kobuki", "camera", "perception", "mapper", "goal_predictor", "planner")
BASES = ("sim", "virtual-kobuki")


@dataclass(frozen=True)
class DemoConfig:
    house: str = "procedural:0"
    target: str | None = None
    episode_index: int = 0
    method: str = field(default_factory=default_goal_method)
    perception: str = "gt"
    # Fields of the segmenter backend's settings, e.g. (("model_path", "seg.onnx"),).
    perception_settings: tuple[tuple[str, object], ...] = ()
    # how the mapper turns labels into categories (lrognav.mapping.mapper.CATEGORY_PROFILE_NAMES)
    category_profile: str = CATEGORY_PROFILE_DEFAULT
    rooms: str = "gt"
    rooms_model_path: str = ""
    # Fields of the goal backend's settings, e.g. (("policy", "paper"),).
    policy_settings: tuple[tuple[str, object], ...] = ()
    potentials: bool = False
    width: int = 160
    height: int = 120
    max_steps: int = 500
    listen: str = "tcp/127.0.0.1:7447"
    robot: str = "robot0"
    out_dir: Path | None = None
    monitor: bool = False
    video: bool = True
    timeout_s: float = 600.0
    data_dir: Path | None = None
    base: str = "sim"  # one of BASES
    # How far the sim (or camera) moves a start the body does not fit, m.
    start_snap_m: float = START_SNAP_M

    def __post_init__(self) -> None:
        if self.base not in BASES:
            raise ValueError(f"unknown base {self.base!r}; expected one of {', '.join(BASES)}")
        # A bad setting fails now, not in a child process.
        stages.check_settings(stages.StageKind.SEGMENTER, self.perception, self.perception_settings)
        stages.check_settings(stages.StageKind.GOAL, self.method, self.policy_settings)
        resolve_category_profile(self.category_profile, self.perception)


class _Follower:
    """Collects what the episode publishes (on Zenoh's threads) for progress and pictures."""

    def __init__(self, bus: Bus, keep_frames: bool, potentials: bool = False) -> None:
        self.lock = threading.Lock()
        self.keep_frames = keep_frames
        # seq -> (names, (K, H, W) uint8 planes, 0..255 for [0, 1]): a quarter of the floats
        self.potentials: dict[int, tuple[tuple[str, ...], np.ndarray]] = {}
        self.frames: dict[int, np.ndarray] = {}
        self.poses: dict[int, m.Pose2D] = {}
        self.maps: dict[int, m.SemanticMap] = {}
        self.goals: dict[int, m.LongTermGoal] = {}
        self.actions: dict[int, m.DiscreteAction] = {}
        self.velocities: dict[int, m.VelocityCommand] = {}
        self.status: m.EpisodeStatus | None = None
        self.ended = threading.Event()
        bus.subscribe(topic("sensor/rgbd"), self._on_frame)
        bus.subscribe(topic("map/semantic"), self._on_map)
        bus.subscribe(topic("goal/long_term"), lambda g, _r: self._put(self.goals, g.seq, g))
        bus.subscribe(topic("cmd/action"), lambda a, _r: self._put(self.actions, a.seq, a.action))
        bus.subscribe(topic("cmd/vel"), lambda v, _r: self._put(self.velocities, v.seq, v))
        bus.subscribe(topic("episode/status"), self._on_status)
        if potentials:
            bus.subscribe(topic("goal/potentials"), self._on_potentials)

    def _put(self, store: dict, key: int, value: object) -> None:
        with self.lock:
            store[key] = value

    def _on_frame(self, f: m.RgbdFrame, _raw) -> None:
        with self.lock:
            self.poses[f.seq] = f.pose
            if self.keep_frames:
                self.frames[f.seq] = f.rgb

    def _on_map(self, msg: m.SemanticMap, _raw) -> None:
        with self.lock:
            if self.keep_frames:
                self.maps[msg.seq] = msg
            else:  # the last one is enough for the final picture
                self.maps = {msg.seq: msg}

    def _on_potentials(self, msg: m.Potentials, _raw) -> None:
        planes = (np.clip(np.nan_to_num(msg.values), 0.0, 1.0) * 255).astype(np.uint8)
        with self.lock:
            if not self.keep_frames:
                self.potentials.clear()  # the last one is enough for the final picture
            self.potentials[msg.seq] = (tuple(msg.names), planes)

    def _on_status(self, s: m.EpisodeStatus, _raw) -> None:
        with self.lock:
            self.status = s
        if s.phase == m.EpisodePhase.ENDED:
            self.ended.set()


def _wait_alive(
    bus: Bus,
    robot: str,
    names: tuple[str, ...],
    timeout_s: float,
    check: Callable[[], None] | None = None,
) -> None:
    """Until every service in ``names`` has declared its liveliness token; ``check()`` may
    raise to stop waiting early (a child that died)."""
    deadline = time.monotonic() + timeout_s
    missing = list(names)
    while missing:
        if check is not None:
            check()
        alive = set(bus.alive(alive_pattern(robot)))
        missing = [n for n in names if alive_key(robot, n) not in alive]
        if not missing:
            return
        if time.monotonic() > deadline:
            raise RuntimeError(f"services not up after {timeout_s:.0f} s: {', '.join(missing)}")
        time.sleep(0.2)


def _robot_env(cfg: DemoConfig) -> dict[str, str]:
    """The robot profile's settings: the camera stands in for the sim, nothing is lock-step."""
    env = {
        "LROGNAV_KOBUKI_DEVICE": "virtual",
        "LROGNAV_CAMERA_SOURCE": "virtual",
        "LROGNAV_CAMERA_HOUSE": cfg.house,
        "LROGNAV_CAMERA_AUTOSTART": "false",
        "LROGNAV_CAMERA_WIDTH": str(cfg.width),
        "LROGNAV_CAMERA_HEIGHT": str(cfg.height),
        "LROGNAV_CAMERA_MAX_STEPS": str(cfg.max_steps),
        "LROGNAV_CAMERA_START_SNAP_M": str(cfg.start_snap_m),
        "LROGNAV_MAPPER_LOCKSTEP": "false",
        # No per-frame room beliefs off the sim: a room method takes the latest one.
        "LROGNAV_GOAL_PREDICTOR_LOCKSTEP": "false",
        "LROGNAV_PLANNER_COMMAND_MODE": "velocity",
    }
    if cfg.data_dir is not None:
        env["LROGNAV_CAMERA_DATA_DIR"] = str(cfg.data_dir)
    return env


def _say(text: str) -> None:
    print(f"[demo] {text}", flush=True)


def run_demo(cfg: DemoConfig) -> int:
    out_dir = _out_dir(cfg)
    env = {
        "LROGNAV_SIM_HOUSE": cfg.house,
        "LROGNAV_SIM_AUTOSTART": "false",
        "LROGNAV_SIM_WIDTH": str(cfg.width),
        "LROGNAV_SIM_HEIGHT": str(cfg.height),
        "LROGNAV_SIM_MAX_STEPS": str(cfg.max_steps),
        "LROGNAV_SIM_START_SNAP_M": str(cfg.start_snap_m),
        "LROGNAV_GOAL_PREDICTOR_METHOD": cfg.method,
        "LROGNAV_PERCEPTION_BACKEND": cfg.perception,
        **{f"LROGNAV_PERCEPTION_{k.upper()}": str(v) for k, v in cfg.perception_settings},
        "LROGNAV_MAPPER_CATEGORY_PROFILE": cfg.category_profile,
        "LROGNAV_ROOM_CLIP_BACKEND": cfg.rooms,
        "LROGNAV_ROOM_CLIP_MODEL_PATH": cfg.rooms_model_path,
        # a rooms backend that runs a segmenter runs perception's (other backends ignore it)
        **{
            f"LROGNAV_ROOM_CLIP_{k.upper()}": v
            for k, v in stages.rooms_segmenter(
                cfg.perception, dict(cfg.perception_settings)
            ).items()
        },
        **{f"LROGNAV_GOAL_PREDICTOR_{k.upper()}": str(v) for k, v in cfg.policy_settings},
        "LROGNAV_LOG_LEVEL": "WARNING",
    }
    if cfg.data_dir is not None:
        env["LROGNAV_SIM_DATA_DIR"] = str(cfg.data_dir)
    stack = STACK
    if cfg.base == "virtual-kobuki":
        stack = ROBOT_STACK
        env.update(_robot_env(cfg))
    specs = []
    for name in (*stack, *(("monitor",) if cfg.monitor else ())):
        spec = child_spec(name)
        spec.env.update(env)
        specs.append(spec)
    _check_house(cfg)
    # No restart hint: the demo has no --restart (a dead service ends it, saying which).
    launcher = Launcher(specs, listen=(cfg.listen,), robot=cfg.robot, restart_hint=None)
    ready = threading.Event()
    failure: list[BaseException] = []

    def run_launcher() -> None:
        try:
            launcher.run(on_ready=ready.set)
        except BaseException as exc:  # a busy port: report it here, not as a thread traceback
            failure.append(exc)
            ready.set()

    def check_stack() -> None:
        if failure:
            raise RuntimeError(f"the stack could not start: {failure[0]}")
        for child in launcher.children:
            rc = child.proc.poll() if child.proc is not None else None
            if rc is not None:
                how = f"was killed by signal {-rc}" if rc < 0 else f"exited with code {rc}"
                raise RuntimeError(
                    f"{child.spec.name} {how} (its log is above); the episode cannot go on"
                )

    thread = threading.Thread(target=run_launcher, name="launcher", daemon=True)
    _say(f"starting the stack: router on {cfg.listen}, {', '.join(s.name for s in specs)}")
    thread.start()
    status = None
    # Connect only to our own router: with the port taken, a client would join the other one.
    ready.wait(60)
    bus_cfg = BusConfig(
        connect=(cfg.listen.replace("0.0.0.0", "127.0.0.1"),), robot=cfg.robot, connect_timeout_s=30
    )
    try:
        check_stack()
        with Bus(bus_cfg) as bus:
            _wait_alive(bus, cfg.robot, stack, 120, check_stack)
            follower = _Follower(bus, keep_frames=cfg.video, potentials=cfg.potentials)
            request = m.SimReset(
                house=cfg.house, episode_index=cfg.episode_index, target=cfg.target
            )
            # The virtual camera anchors the episode at the base's odometry: on a loaded host the
            # first odometry may trail the bridge's liveliness token by a moment, so ask again.
            deadline = time.monotonic() + 15.0
            while True:
                replies = bus.get(
                    query_key(cfg.robot, SIM_RESET), codec.encode(request), timeout_s=60
                )
                if replies and replies[0][3]:
                    break
                reason = replies[0][1].decode(errors="replace") if replies else "no reply"
                if "odometry" not in reason or time.monotonic() > deadline:
                    raise RuntimeError(f"the sim refused the reset: {reason}")
                check_stack()
                time.sleep(0.5)
            reply = codec.decode(replies[0][1], m.SimResetReply)
            assert isinstance(reply, m.SimResetReply)
            _say(
                f"episode {reply.episode_id}: find a {reply.target} "
                f"({reply.geodesic_distance_m:.2f} m away by the shortest path)"
            )
            t0 = time.monotonic()
            last_print = -1
            while not follower.ended.wait(0.5):
                s = follower.status
                if s is not None and s.step // 10 != last_print and s.step > 0:
                    last_print = s.step // 10
                    goal = follower.goals.get(max(follower.goals)) if follower.goals else None
                    how = f", heading to a {goal.source.value} goal" if goal else ""
                    dist = (
                        f"{s.distance_to_goal_m:.2f} m to go"
                        if s.distance_to_goal_m is not None
                        else ""
                    )
                    _say(f"step {s.step:3d}: {dist}, {s.path_length_m:.1f} m travelled{how}")
                check_stack()
                if time.monotonic() - t0 > cfg.timeout_s:
                    raise RuntimeError(f"the episode did not end within {cfg.timeout_s:.0f} s")
            wall_s = time.monotonic() - t0
            status = follower.status
            assert status is not None
            time.sleep(0.3)  # let the last frame and map land
            _say(
                f"result: {status.outcome.value if status.outcome else '?'} after {status.step} steps "
                f"in {wall_s:.1f} s ({wall_s / max(status.step, 1) * 1e3:.0f} ms/step); "
                f"success {int(bool(status.success))}, SPL {status.spl:.3f}, DTS {status.dts_m:.2f} m, "
                f"path {status.path_length_m:.2f} m"
            )
            _write_pictures(cfg, reply, follower, status, out_dir)
    finally:
        launcher.stop()
        thread.join(30)
    return 0 if status is not None and status.success is not None else 1


def _potentials_at(potentials: dict, seq: int, goal: m.LongTermGoal | None, shape: tuple):
    """The learned policy's maps in force at frame ``seq`` (the last published at or before
    it: a kept goal publishes none), as :class:`lrognav.viz.PotentialMaps`; None if none, or
    if they are not on the map's ``shape`` grid."""
    from lrognav import viz

    earlier = [s for s in potentials if s <= seq]
    if not earlier:
        return None
    names, planes = potentials[max(earlier)]
    if len(names) < 2 or planes.shape[1:] != tuple(shape):  # 1: FBE's or a fallback's values
        return None
    return viz.PotentialMaps(
        names, planes.astype(np.float32) / 255.0, (goal.row, goal.col) if goal else None
    )


def _out_dir(cfg: DemoConfig) -> Path:
    """The folder the pictures go to, made and checked writable now: not after the episode."""
    out_dir = cfg.out_dir or Path("runs") / time.strftime("%Y%m%d-%H%M%S")
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=out_dir):
            pass
    except OSError as exc:
        raise RuntimeError(
            f"cannot write the demo's pictures to {out_dir}: {exc.strerror or exc}; "
            "give --out a folder you can write to"
        ) from None
    return out_dir


def _check_house(cfg: DemoConfig) -> None:
    """A house the sim cannot load is an error now, not after the stack is up."""
    from lrognav.world.sources import HouseSpecError, load_house, parse_house_spec

    try:
        kind, _ = parse_house_spec(cfg.house)
        if kind == "gibson":
            load_house(cfg.house, data_dir=cfg.data_dir)  # the maps file and the scene exist
    except HouseSpecError as exc:
        raise RuntimeError(str(exc)) from None


def _write_pictures(cfg, reply, follower: _Follower, status, out_dir: Path) -> None:
    from lrognav import viz
    from lrognav.world.sources import load_house

    with follower.lock:
        maps = dict(follower.maps)
        frames = dict(follower.frames)
        poses = dict(follower.poses)
        goals = dict(follower.goals)
        potentials = dict(follower.potentials)
        actions = dict(follower.actions)
        velocities = dict(follower.velocities)
    if maps:
        last = maps[max(maps)]
        path_cells = []
        video = []
        for seq in sorted(poses):
            p = poses[seq]
            path_cells.append(
                (
                    (p.y_m - last.origin_y_m) / last.resolution_m,
                    (p.x_m - last.origin_x_m) / last.resolution_m,
                )
            )
            if cfg.video and seq in frames and seq in maps:
                goal = goals.get(seq)
                view = viz.map_view(
                    maps[seq].channels,
                    reply.target,
                    path_cells,
                    (goal.row, goal.col) if goal else None,
                )
                shown = _potentials_at(potentials, seq, goal, maps[seq].channels.shape[1:])
                view = viz.with_potentials(view, maps[seq].channels, shown, path_cells)
                act = actions.get(seq)
                vel = velocities.get(seq)
                doing = act.name if act is not None else ""
                if vel is not None and act is None:
                    doing = f"{vel.linear_mps:.2f} m/s {vel.angular_radps:+.2f} rad/s"
                caption = f"find a {reply.target} | step {seq} | {doing}"
                video.append(viz.compose_frame(frames[seq], view, caption))
        if video:
            path = viz.write_video(video, out_dir / "episode.mp4")
            _say(f"wrote {path}")
        goal = goals.get(max(goals)) if goals else None
        final = viz.map_view(
            last.channels,
            reply.target,
            path_cells,
            (goal.row, goal.col) if goal else None,
            size_px=480,
        )
        shown = _potentials_at(potentials, max(maps), goal, last.channels.shape[1:])
        final = viz.with_potentials(final, last.channels, shown, path_cells)
        from lrognav.world.draw import save_picture

        save_picture(final, str(out_dir / "map.png"))
    try:
        house = load_house(cfg.house, data_dir=cfg.data_dir)
        title = (
            f"{house.name}: find a {reply.target} - {status.outcome.value if status.outcome else '?'}, "
            f"SPL {status.spl:.2f}, {status.step} steps"
        )
        pic = viz.trajectory_picture(
            house, [(p.x_m, p.y_m) for _, p in sorted(poses.items())], reply.target, title
        )
        from lrognav.world.draw import save_picture

        save_picture(pic, str(out_dir / "trajectory.png"))
        _say(f"wrote {out_dir / 'trajectory.png'} and {out_dir / 'map.png'}")
    except Exception as exc:  # the trajectory picture needs the house locally; say why if not
        _say(f"no trajectory picture: {exc}")
