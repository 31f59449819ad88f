"""The laptop/robot split on an emulated network: SR / SPL, step time and outage stops per link.

Two network namespaces made here (``ip netns``; root needed), joined by a veth pair with an
address on each end and nothing else. The "robot" namespace runs the router
(``deploy/zenoh/router.json5``, listening on the veth address and its loopback) and the base
side: sim (the embedded world, lock-step), mapper and planner, plus the episode driver. The
"laptop" namespace runs the goal predictor and perception, as clients configured by
``deploy/zenoh/laptop-client.json5`` (its endpoint pointed at the link emulator), and the link
emulator (:mod:`lrognav.tools.link_emulator`), which relays their TCP connection across the
veth with the profile's delay, jitter and bandwidth, and plays its stalls and cuts at fixed times
after the first episode starts. The loopback row runs the laptop side in the robot namespace on
127.0.0.1, no emulator: the same processes, the same episodes.

The stop time of an outage is when the base last moved after the outage began (odometry, the
same host clock as the emulator's events); "continues" says the pose changed again afterwards.

    sudo python benchmarks/link.py [--episodes 2] [--max-steps 100] [--profiles loopback,wifi,bad] \
        [--free-running]   # adds one free-running episode on the bad link (velocity, watchdog)
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from contextlib import contextmanager
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ROBOT_ADDR = "10.77.0.1"
LAPTOP_ADDR = "10.77.0.2"
ROUTER_PORT = 7447
RELAY_PORT = 17447
BASE_SIDE = ("sim", "mapper", "planner")
LAPTOP_SIDE = ("goal_predictor", "perception", "room_clip")  # the models run on the laptop


class NamespaceError(RuntimeError):
    """Network namespaces cannot be made here (not root, no ``ip``, or the kernel refuses)."""


def _ip(*args: str) -> None:
    res = subprocess.run(["ip", *args], capture_output=True, text=True)
    if res.returncode != 0:
        raise NamespaceError(f"ip {' '.join(args)}: {res.stderr.strip()}")


@contextmanager
def namespaces(tag: str | None = None):
    """Yield ``(robot_ns, laptop_ns)``, joined by a veth pair; removed on exit."""
    if shutil.which("ip") is None:
        raise NamespaceError("the ip command (iproute2) is not installed")
    if os.geteuid() != 0:
        raise NamespaceError("making network namespaces needs root")
    tag = tag or str(os.getpid())
    robot, laptop = f"lrn-r{tag}", f"lrn-l{tag}"
    made = []
    try:
        for ns in (robot, laptop):
            _ip("netns", "add", ns)
            made.append(ns)
        _ip("link", "add", f"lrn-vr{tag}", "type", "veth", "peer", "name", f"lrn-vl{tag}")
        _ip("link", "set", f"lrn-vr{tag}", "netns", robot)
        _ip("link", "set", f"lrn-vl{tag}", "netns", laptop)
        _ip("-n", robot, "addr", "add", f"{ROBOT_ADDR}/30", "dev", f"lrn-vr{tag}")
        _ip("-n", laptop, "addr", "add", f"{LAPTOP_ADDR}/30", "dev", f"lrn-vl{tag}")
        for ns, dev in ((robot, f"lrn-vr{tag}"), (laptop, f"lrn-vl{tag}")):
            _ip("-n", ns, "link", "set", "lo", "up")
            _ip("-n", ns, "link", "set", dev, "up")
        yield robot, laptop
    finally:
        for ns in made:  # deleting a namespace deletes its end of the veth, and so the pair
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)


def _in_ns(ns: str, argv: list[str], **popen) -> subprocess.Popen:
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    env.pop("LROGNAV_ZENOH_CONFIG", None)
    return subprocess.Popen(
        ["ip", "netns", "exec", ns, *argv],
        cwd=ROOT,
        env=env,
        text=True,
        start_new_session=True,
        **popen,
    )


def _stop(proc: subprocess.Popen | None, timeout_s: float = 20.0) -> None:
    if proc is None or proc.poll() is not None:
        return
    try:
        os.killpg(proc.pid, 15)
        proc.wait(timeout=timeout_s)
    except (ProcessLookupError, subprocess.TimeoutExpired):
        try:
            os.killpg(proc.pid, 9)
        except ProcessLookupError:
            pass
        proc.wait(timeout=5)


# Free-running: a 10 Hz tick means a base may move one tick past its watchdog, so a watchdog
# of 0.4 s is what stops it within 0.5 s of its last command.
FREE_RUNNING_ENV = {
    "LROGNAV_SIM_LOCKSTEP": "false",
    "LROGNAV_SIM_RATE_HZ": "10",
    "LROGNAV_SIM_CMD_TIMEOUT_S": "0.4",
    "LROGNAV_PLANNER_COMMAND_MODE": "velocity",
    # Labels cross the link twice (frame out, labels back): 100 ms each way on "bad", so they
    # trail the newest frame by 0.3 s or more, past the mapper's default 0.25 s.
    "LROGNAV_MAPPER_MAX_LABEL_AGE_S": "1.0",
}


def stack_env(
    episodes: int, max_steps: int, seed: int = 0, free_running: bool = False
) -> dict[str, str]:
    """What ``lrognav eval --distributed`` gives the services (FBE, gt, 160x120); with
    ``free_running`` the sim ticks on its own and the planner drives by velocity."""
    return {
        **(FREE_RUNNING_ENV if free_running else {}),
        "LROGNAV_SIM_AUTOSTART": "false",
        "LROGNAV_SIM_WIDTH": "160",
        "LROGNAV_SIM_HEIGHT": "120",
        "LROGNAV_SIM_MAX_STEPS": str(max_steps),
        "LROGNAV_SIM_SEED": str(seed),
        "LROGNAV_SIM_HOUSE": "procedural:1",
        "LROGNAV_SIM_N_EPISODES": str(max(5, episodes)),
        "LROGNAV_GOAL_PREDICTOR_METHOD": "fbe",
        "LROGNAV_GOAL_PREDICTOR_SEED": str(seed),
        "LROGNAV_GOAL_PREDICTOR_PUBLISH_POTENTIALS": "false",
        "LROGNAV_PERCEPTION_BACKEND": "gt",
        "LROGNAV_PERCEPTION_SEED": str(seed),
        "LROGNAV_MAPPER_MAP_SIZE_CELLS": "480",
        "LROGNAV_LOG_LEVEL": "WARNING",
        # What crosses the link pays for the table's codecs (maps: zlib, labels: PNG).
        "LROGNAV_ZENOH_COMPRESS": "true",
    }


# ---- the two sides (run inside a namespace by run_profile) ---------------------------------


def robot_side(args: argparse.Namespace) -> int:
    """Router + base side + driver; prints JSON events, writes the result file."""
    from lrognav import messages as m
    from lrognav.config import BusConfig
    from lrognav.evaluation import HouseJob
    from lrognav.tools.demo import _wait_alive
    from lrognav.tools.eval_distributed import _EpisodeWatch, _run_one
    from lrognav.tools.launcher import Launcher, child_spec
    from lrognav.topics import topic
    from lrognav.transport.bus import Bus

    os.environ["LROGNAV_ZENOH_CONFIG"] = str(ROOT / "deploy" / "zenoh" / "router.json5")
    env = stack_env(args.episodes, args.max_steps, free_running=args.free_running)
    specs = []
    for name in BASE_SIDE:
        spec = child_spec(name)
        spec.env.update(env)
        specs.append(spec)
    listen = (f"tcp/127.0.0.1:{ROUTER_PORT}",)
    if args.veth:
        listen += (f"tcp/{ROBOT_ADDR}:{ROUTER_PORT}",)
    launcher = Launcher(specs, listen=listen, robot="robot0", out=sys.stderr)
    thread = threading.Thread(target=launcher.run, daemon=True)
    thread.start()
    odom: list[tuple[int, float, float, float]] = []
    cmds: list[int] = []
    rows = []

    def say(event: str, **kw) -> None:
        print(json.dumps({"event": event, "time_ns": time.time_ns(), **kw}), flush=True)

    try:
        cfg = BusConfig(connect=(listen[0],), robot="robot0", connect_timeout_s=30)
        with Bus(cfg) as bus:

            def on_odom(o: m.Odometry, _raw) -> None:
                odom.append((time.time_ns(), o.pose.x_m, o.pose.y_m, o.pose.yaw_rad))

            bus.subscribe(topic("sensor/odom"), on_odom)
            for name in ("cmd/vel", "cmd/action"):
                bus.subscribe(topic(name), lambda _msg, _raw: cmds.append(time.time_ns()))
            _wait_alive(bus, "robot0", BASE_SIDE + LAPTOP_SIDE, 180)
            say("ready")
            watch = _EpisodeWatch(bus)
            job = HouseJob(
                "procedural:1", tuple(range(args.episodes)), n_sampled=max(5, args.episodes)
            )
            for index in job.episode_indices:
                say("episode_start", index=index)
                row = _run_one(bus, watch, job, index, "robot0", frozenset(), args.timeout_s)
                rows.append(row)
                say("episode_end", index=index, steps=row.steps, success=row.success)
    finally:
        launcher.stop()
        thread.join(30)
        Path(args.result).write_text(
            json.dumps(
                {
                    "rows": [
                        {
                            "success": r.success,
                            "spl": r.spl,
                            "steps": r.steps,
                            "wall_s": r.wall_s,
                            "episode_id": r.episode_id,
                            "actions": r.actions,
                        }
                        for r in rows
                    ],
                    "odom": odom,
                    "cmds": cmds,
                }
            )
        )
    return 0


def laptop_side(args: argparse.Namespace) -> int:
    """Goal predictor + perception, clients through the laptop config file."""
    from lrognav.tools.launcher import Launcher, child_spec

    env = {
        **stack_env(args.episodes, args.max_steps, free_running=args.free_running),
        "LROGNAV_ZENOH_CONFIG": args.client_config,
        "LROGNAV_ZENOH_CONNECT": "",  # the file's endpoint stands
        "LROGNAV_ZENOH_SHM": "false",
        "LROGNAV_ZENOH_CONNECT_TIMEOUT_S": "60",
    }
    specs = []
    for name in LAPTOP_SIDE:
        spec = child_spec(name)
        spec.env.update(env)
        specs.append(spec)
    launcher = Launcher(
        specs,
        listen=(),
        robot="robot0",
        restart=True,
        host_router_here=False,
        connect=("tcp/127.0.0.1:1",),  # replaced by the file (LROGNAV_ZENOH_CONNECT is empty)
    )
    return launcher.run()


# ---- one profile ---------------------------------------------------------------------------


def _client_config(tmp: Path, endpoint: str) -> Path:
    """deploy/zenoh/laptop-client.json5 with its endpoint pointed at ``endpoint``."""
    text = (ROOT / "deploy" / "zenoh" / "laptop-client.json5").read_text()
    path = tmp / "laptop-client.json5"
    path.write_text(text.replace("tls/192.168.1.10:7447", endpoint))
    return path


class _Lines:
    def __init__(self, stream) -> None:
        self.events: list[dict] = []
        self.lock = threading.Condition()
        threading.Thread(target=self._pump, args=(stream,), daemon=True).start()

    def _pump(self, stream) -> None:
        for line in stream:
            if line.startswith("{"):
                with self.lock:
                    self.events.append(json.loads(line))
                    self.lock.notify_all()

    def wait(self, event: str, timeout_s: float) -> dict:
        deadline = time.monotonic() + timeout_s
        with self.lock:
            while True:
                for e in self.events:
                    if e["event"] == event:
                        return e
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError(f"no {event!r} within {timeout_s:.0f} s")
                self.lock.wait(left)


def run_profile(
    profile_name: str,
    robot_ns: str,
    laptop_ns: str,
    *,
    episodes: int,
    max_steps: int,
    timeout_s: float = 600.0,
    free_running: bool = False,
    log=None,
) -> dict:
    from lrognav.tools.link_emulator import PROFILES

    loopback = profile_name == "loopback"
    profile = None if loopback else PROFILES[profile_name]
    tmp = Path(tempfile.mkdtemp(prefix="lrognav-link-"))
    result = tmp / "result.json"
    endpoint = f"tcp/127.0.0.1:{ROUTER_PORT}" if loopback else f"tcp/127.0.0.1:{RELAY_PORT}"
    client = _client_config(tmp, endpoint)
    common = ["--episodes", str(episodes), "--max-steps", str(max_steps)]
    if free_running:
        common.append("--free-running")
    me = [sys.executable, str(Path(__file__).resolve())]
    robot = relay = laptop = None
    relay_events: _Lines | None = None
    try:
        robot = _in_ns(
            robot_ns,
            [*me, "_robot", *common, "--result", str(result), "--timeout-s", str(timeout_s)]
            + ([] if loopback else ["--veth"]),
            stdout=subprocess.PIPE,
            stderr=log or subprocess.DEVNULL,
        )
        robot_events = _Lines(robot.stdout)
        if not loopback:
            relay = _in_ns(
                laptop_ns,
                [
                    sys.executable,
                    "-m",
                    "lrognav.tools.link_emulator",
                    "--listen",
                    f"127.0.0.1:{RELAY_PORT}",
                    "--target",
                    f"{ROBOT_ADDR}:{ROUTER_PORT}",
                    "--profile",
                    profile_name,
                ],  # fmt: skip
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                stderr=log or subprocess.DEVNULL,
            )
            relay_events = _Lines(relay.stdout)
            relay_events.wait("listening", 60)
        laptop = _in_ns(
            robot_ns if loopback else laptop_ns,
            [*me, "_laptop", *common, "--client-config", str(client)],
            stdout=log or subprocess.DEVNULL,
            stderr=subprocess.STDOUT if log else subprocess.DEVNULL,
        )
        robot_events.wait("ready", 240)
        t0 = robot_events.wait("episode_start", 60)["time_ns"] / 1e9
        schedule = []
        if profile is not None:
            schedule = [(t0 + s, f"stall {d}") for s, d in profile.stalls]
            schedule += [(t0 + s, f"cut {d}") for s, d in profile.cuts]
        for at, command in sorted(schedule):
            while time.time() < at and robot.poll() is None:
                time.sleep(0.01)
            if robot.poll() is not None:
                break
            assert relay is not None and relay.stdin is not None
            relay.stdin.write(command + "\n")
            relay.stdin.flush()
        robot.wait(timeout=timeout_s * episodes + 120)
    finally:
        if relay is not None and relay.poll() is None and relay.stdin is not None:
            try:
                relay.stdin.write("quit\n")
                relay.stdin.flush()
            except BrokenPipeError:
                pass
        for p in (laptop, robot, relay):
            _stop(p)
    if not result.is_file():
        raise RuntimeError(f"{profile_name}: the robot side wrote no result (see its log)")
    data = json.loads(result.read_text())
    outages = []
    if relay_events is not None:
        for e in relay_events.events:
            if e["event"] in ("stall", "cut"):
                span = e.get("duration_s") or e.get("down_s") or 0.0
                outages.append(
                    _outage(e["event"], e["time_ns"] / 1e9, span, data["odom"], data["cmds"])
                )
    shutil.rmtree(tmp, ignore_errors=True)
    rows = data["rows"]
    steps = sum(r["steps"] for r in rows)
    return {
        "profile": profile_name + (" (free-running)" if free_running else ""),
        "episodes": len(rows),
        "sr": sum(r["success"] for r in rows) / max(len(rows), 1),
        "spl": sum(r["spl"] for r in rows) / max(len(rows), 1),
        "steps": steps,
        "step_ms": 1e3 * sum(r["wall_s"] for r in rows) / max(steps, 1),
        "actions": [r["actions"] for r in rows],
        "outages": outages,
    }


def _outage(kind: str, start_s: float, span_s: float, odom: list, cmds: list) -> dict:
    """When the base last moved after ``start_s`` (while the link was out), how long after the
    last command the base saw, and whether it moved again afterwards."""
    last_move = None
    moved_after = False
    prev = None
    for t_ns, x, y, yaw in odom:
        t = t_ns / 1e9
        pose = (round(x, 4), round(y, 4), round(yaw, 4))
        if prev is not None and pose != prev:
            if start_s <= t <= start_s + span_s:
                last_move = t
            elif t > start_s + span_s:
                moved_after = True
        prev = pose
    stop_s = 0.0 if last_move is None else last_move - start_s
    before = [t / 1e9 for t in cmds if t / 1e9 <= (last_move or start_s)]
    after_cmd_s = 0.0 if last_move is None or not before else last_move - before[-1]
    return {
        "kind": kind,
        "span_s": span_s,
        "stop_s": stop_s,
        "after_cmd_s": after_cmd_s,
        "continued": moved_after,
    }


def print_table(results: list[dict]) -> None:
    print(
        f"\nlink profiles: FBE, gt perception, 160x120, procedural house 1, {os.cpu_count()} cores"
    )
    print(
        "| link | episodes | SR | SPL | steps | step time (ms) "
        "| outages: base stopped after (s), episode continued |"
    )
    print("|---|---|---|---|---|---|---|")
    for r in results:
        out = (
            "; ".join(
                f"{o['kind']} {o['span_s']:g} s: {o['stop_s']:.2f} "
                f"({o['after_cmd_s']:.2f} after its last command), "
                f"{'continued' if o['continued'] else 'DID NOT continue'}"
                for o in r["outages"]
            )
            or "-"
        )
        print(
            f"| {r['profile']} | {r['episodes']} | {r['sr']:.2f} | {r['spl']:.3f} | {r['steps']} "
            f"| {r['step_ms']:.0f} | {out} |"
        )
    locked = [r for r in results if "free-running" not in r["profile"]]
    base = locked[0]["actions"] if locked else None
    same = all(r["actions"] == base for r in locked)
    print(f"same actions on every lock-step link: {'yes' if same else 'no'}")
    if len(locked) < len(results):
        print("free-running: the step time is the sim's tick; SR/SPL are not comparable")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = ap.add_subparsers(dest="side")
    for side in ("_robot", "_laptop"):
        p = sub.add_parser(side)
        p.add_argument("--episodes", type=int, required=True)
        p.add_argument("--max-steps", type=int, required=True)
        p.add_argument("--result")
        p.add_argument("--timeout-s", type=float, default=600.0)
        p.add_argument("--veth", action="store_true")
        p.add_argument("--client-config")
        p.add_argument("--free-running", action="store_true")
    ap.add_argument("--episodes", type=int, default=2)
    ap.add_argument("--max-steps", type=int, default=60)
    ap.add_argument("--profiles", default="loopback,wifi,bad")
    ap.add_argument("--log", type=Path, help="write the services' logs here")
    ap.add_argument(
        "--free-running",
        action="store_true",
        help="also run the bad link free-running (velocity commands, sim watchdog)",
    )
    args = ap.parse_args(argv)
    if args.side == "_robot":
        return robot_side(args)
    if args.side == "_laptop":
        return laptop_side(args)
    log = open(args.log, "w") if args.log else None  # noqa: SIM115
    results = []
    try:
        with namespaces() as (robot_ns, laptop_ns):
            for name in args.profiles.split(","):
                t = time.monotonic()
                results.append(
                    run_profile(
                        name,
                        robot_ns,
                        laptop_ns,
                        episodes=args.episodes,
                        max_steps=args.max_steps,
                        log=log,
                    )
                )
                print(f"{name}: done in {time.monotonic() - t:.0f} s", file=sys.stderr)
            if args.free_running:
                results.append(
                    run_profile(
                        "bad",
                        robot_ns,
                        laptop_ns,
                        episodes=1,
                        max_steps=400,
                        free_running=True,
                        log=log,
                    )
                )
    except NamespaceError as exc:
        print(f"cannot run: {exc}", file=sys.stderr)
        return 2
    print_table(results)
    return 0


if __name__ == "__main__":
    sys.exit(main())
