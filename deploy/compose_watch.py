"""Read `lrognav echo TOPIC --json` lines until a condition holds (deploy/compose_check.sh).

    python3 compose_watch.py episode -- lrognav echo episode/status --json --duration 600
    python3 compose_watch.py motion -- lrognav echo sensor/odom --json --duration 600
    lrognav echo sensor/odom --json | python3 compose_watch.py motion

With a command after ``--`` it runs it and stops it once the condition holds (an echo whose
reader has gone keeps running: its callbacks count the broken pipe and go on); else it reads
standard input.
``episode``: the first status whose phase is ``ended``; ``motion``: the first odometry pose at
least 0.05 m or 0.1 rad from the first one seen. Prints one line and exits 0 when it holds, 1
when the echo ends first (its last lines, which say why, on stderr). Standard library only: it
runs in any lrognav image or on the host.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time

MOVED_M = 0.05
TURNED_RAD = 0.1


def _episode(msg: dict) -> str | None:
    if msg.get("phase") != "ended":
        return None
    spl = msg.get("spl")
    return (
        f"episode {msg.get('episode_id')} ({msg.get('house')}, target {msg.get('target')}) "
        f"ended: {msg.get('outcome')}, success {msg.get('success')}, "
        f"SPL {spl if spl is None else round(spl, 3)}, {msg.get('step')} steps, "
        f"path {msg.get('path_length_m', 0.0):.2f} m"
    )


class _Motion:
    def __init__(self) -> None:
        self.first: dict | None = None
        self.samples = 0

    def __call__(self, msg: dict) -> str | None:
        pose = msg.get("pose") or {}
        if not {"x_m", "y_m", "yaw_rad"} <= pose.keys():
            return None
        self.samples += 1
        if self.first is None:
            self.first = pose
            return None
        a, b = self.first, pose
        dist = math.hypot(b["x_m"] - a["x_m"], b["y_m"] - a["y_m"])
        turn = abs(math.remainder(b["yaw_rad"] - a["yaw_rad"], math.tau))
        if dist < MOVED_M and turn < TURNED_RAD:
            return None
        return (
            f"base moved {dist:.3f} m, turned {turn:.3f} rad: odometry "
            f"({a['x_m']:.3f}, {a['y_m']:.3f}, {a['yaw_rad']:.3f}) -> "
            f"({b['x_m']:.3f}, {b['y_m']:.3f}, {b['yaw_rad']:.3f}) after {self.samples} samples, "
            f"speed {msg.get('linear_mps', 0.0):.3f} m/s"
        )


def main(argv: list[str]) -> int:
    modes = {"episode": _episode, "motion": _Motion()}
    command = argv[argv.index("--") + 1 :] if "--" in argv else []
    argv = argv[: argv.index("--")] if "--" in argv else argv
    if len(argv) != 1 or argv[0] not in modes or ("--" in sys.argv and not command):
        print(f"usage: compose_watch.py {{{','.join(modes)}}} [-- COMMAND]", file=sys.stderr)
        return 2
    if not command:
        return _watch(argv[0], modes[argv[0]], sys.stdin)
    proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        return _watch(argv[0], modes[argv[0]], proc.stdout)
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()


def _watch(mode: str, check, lines) -> int:
    start = time.monotonic()
    other: list[str] = []
    for line in lines:
        try:
            msg = json.loads(line)
        except json.JSONDecodeError:
            other = [*other[-4:], line.rstrip()]  # the echo's own messages: why it stopped
            continue
        if isinstance(msg, dict) and (said := check(msg)):
            print(f"{said} ({time.monotonic() - start:.0f} s after the echo started)", flush=True)
            return 0
    print(f"no {mode} before the echo ended; its last lines:", *other, sep="\n", file=sys.stderr)
    return 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
