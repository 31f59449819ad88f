"""The camera service over Zenoh: frames at the odometry pose, the episode judged, OpenCV RGB,
and bad input as one clear line."""

from __future__ import annotations

import math
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from lrognav import codec
from lrognav import messages as m
from lrognav.topics import SIM_RESET, alive_key, alive_pattern, query_key, topic
from lrognav.transport.bus import Bus
from lrognav.world.procedural import generate_house
from lrognav.world.render import Renderer
from tests.bus.helpers import ROOT, LineReader, child_env, client_config, wait_for

W, H, HFOV_DEG = 80, 60, 79.0


def _start_camera(port: int, *args: str, env: dict | None = None):
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "services.camera",
            "--house",
            "procedural:0",
            "--width",
            str(W),
            "--height",
            str(H),
            "--n-episodes",
            "4",
            "--autostart",
            "false",
            *args,
        ],
        cwd=ROOT,
        env={**child_env(port), **(env or {})},
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    return proc, LineReader(proc.stdout)


class _Seen:
    def __init__(self, bus: Bus) -> None:
        self.frames: list[m.RgbdFrame] = []
        self.labels: list[m.SemanticFrame] = []
        self.status: list[m.EpisodeStatus] = []
        self.goals: list[m.TaskGoal] = []
        bus.subscribe(topic("sensor/rgbd"), lambda msg, _: self.frames.append(msg))
        bus.subscribe(topic("sim/semantic"), lambda msg, _: self.labels.append(msg))
        bus.subscribe(topic("episode/status"), lambda msg, _: self.status.append(msg))
        bus.subscribe(topic("task/goal"), lambda msg, _: self.goals.append(msg))


class _OdometryStream:
    """Stands in for the base bridge: publishes ``pose`` on sensor/odom at 20 Hz."""

    def __init__(self, bus: Bus, pose: m.Pose2D) -> None:
        self.pose = pose
        self._pub = bus.publisher(topic("sensor/odom"))
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            self._pub.put(m.Odometry(pose=self.pose))
            time.sleep(0.05)

    def close(self) -> None:
        self._stop.set()
        self._t.join(2)


def _reset(bus: Bus, **fields) -> tuple[bool, bytes]:
    replies = bus.get(
        query_key("robot0", SIM_RESET), codec.encode(m.SimReset(**fields)), timeout_s=60
    )
    assert replies, "no reply to the reset"
    return replies[0][3], replies[0][1]


@pytest.fixture
def camera(router, port):
    procs = []

    def start(*args: str, env: dict | None = None):
        proc, out = _start_camera(port, *args, env=env)
        procs.append(proc)
        bus = stack.enter_context(Bus(client_config(port)))
        wait_for(
            lambda: alive_key("robot0", "camera") in bus.alive(alive_pattern()),
            timeout_s=60,
            what="camera up",
        )
        out.wait_for("house procedural-0", timeout_s=60)  # the renderer is built at boot
        return bus, out

    import contextlib

    with contextlib.ExitStack() as stack:
        yield start
        for proc in procs:
            proc.terminate()
            assert proc.wait(timeout=20) == 0


def test_frames_follow_the_odometry_from_the_start_pose_and_stop_ends_the_episode(camera):
    bus, _out = camera()
    seen = _Seen(bus)
    t0 = time.monotonic()
    ok, text = _reset(bus)
    assert not ok and b"odometry" in text  # no base, no episode: a reason, not a timeout ...
    assert time.monotonic() - t0 < 10.0  # ... and at once (the query allows 60 s)

    # An odometry frame with its own origin: the camera anchors it to the episode start.
    odom0 = m.Pose2D(x_m=5.0, y_m=-2.0, yaw_rad=0.3)
    stream = _OdometryStream(bus, odom0)
    try:
        time.sleep(0.3)
        ok, payload = _reset(bus, episode_index=0)
        assert ok, payload
        reply = codec.decode(payload, m.SimResetReply)
        start = reply.start_pose
        wait_for(lambda: any(f.seq == 0 for f in seen.frames), what="frame 0")
        f0 = next(f for f in seen.frames if f.seq == 0)
        assert (f0.pose.x_m, f0.pose.y_m, f0.pose.yaw_rad) == pytest.approx(
            (start.x_m, start.y_m, start.yaw_rad), abs=1e-9
        )
        fx = (W / 2) / math.tan(math.radians(HFOV_DEG) / 2)
        assert f0.intrinsics is not None and f0.intrinsics.fx_px == pytest.approx(fx)
        assert f0.intrinsics.cx_px == pytest.approx((W - 1) / 2)
        assert f0.hfov_rad == pytest.approx(math.radians(HFOV_DEG))
        # The picture is the world's from the start pose, rendered here independently.
        with Renderer(generate_house(0), width=W, height=H, hfov_deg=HFOV_DEG) as r:
            ref = r.render(start.x_m, start.y_m, start.yaw_rad)
        assert np.abs(f0.rgb.astype(int) - ref.rgb).mean() < 2.0
        assert np.abs(f0.depth_m - ref.depth_m).mean() < 0.01
        wait_for(lambda: any(lab.seq == 0 for lab in seen.labels), what="labels 0")
        lab0 = next(lab for lab in seen.labels if lab.seq == 0)
        assert lab0.stamp_ns == f0.stamp_ns and lab0.labels.shape == (H, W)
        assert np.array_equal(lab0.labels, ref.labels)
        wait_for(lambda: seen.goals, what="task goal")
        assert seen.goals[-1].target == reply.target and seen.goals[-1].stamp_ns == f0.stamp_ns

        # The base drives 0.5 m along its heading and turns 0.4 rad left, in its odometry frame.
        stream.pose = m.Pose2D(
            x_m=odom0.x_m + 0.5 * math.cos(0.3), y_m=odom0.y_m + 0.5 * math.sin(0.3), yaw_rad=0.7
        )
        expected = (
            start.x_m + 0.5 * math.cos(start.yaw_rad),
            start.y_m + 0.5 * math.sin(start.yaw_rad),
            math.remainder(start.yaw_rad + 0.4, 2 * math.pi),
        )

        def moved() -> bool:
            f = seen.frames[-1]
            return math.hypot(f.pose.x_m - expected[0], f.pose.y_m - expected[1]) < 1e-6

        wait_for(moved, timeout_s=5, what="a frame at the moved pose")
        last = seen.frames[-1]
        assert math.remainder(last.pose.yaw_rad - expected[2], 2 * math.pi) == pytest.approx(
            0.0, abs=1e-9
        )
        # The status goes once a second: the first one from this frame on (the base stands).
        wait_for(lambda: any(s.step >= last.seq for s in seen.status), what="its status")
        running = next(s for s in seen.status if s.step >= last.seq)
        assert running.phase == m.EpisodePhase.RUNNING
        assert running.path_length_m == pytest.approx(0.5, abs=1e-6)

        # STOP ends the episode where the base stands; no frames after it.
        pub = bus.publisher(topic("cmd/action"))
        assert pub.wait_for_subscribers(5.0)
        pub.put(m.ActionCommand(seq=last.seq, action=m.DiscreteAction.STOP))
        wait_for(
            lambda: seen.status and seen.status[-1].phase == m.EpisodePhase.ENDED, what="ended"
        )
        end = seen.status[-1]
        assert end.outcome in (m.EpisodeOutcome.SUCCESS, m.EpisodeOutcome.STOPPED_OUTSIDE)
        assert end.success is not None and end.spl is not None and end.dts_m is not None
        assert end.path_length_m == pytest.approx(0.5, abs=1e-6)
        n = len(seen.frames)
        time.sleep(0.5)
        assert len(seen.frames) == n
    finally:
        stream.close()


def test_opencv_source_gives_the_video_rgb_with_rendered_depth(camera, tmp_path):
    import cv2

    colour_rgb = (200, 30, 10)
    path = tmp_path / "colour.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (2 * W, 2 * H))
    assert writer.isOpened()
    for _ in range(3):
        writer.write(np.full((2 * H, 2 * W, 3), colour_rgb[::-1], np.uint8))  # OpenCV is BGR
    writer.release()

    bus, _ = camera("--source", "opencv", "--video", str(path))
    seen = _Seen(bus)
    stream = _OdometryStream(bus, m.Pose2D(x_m=0.0, y_m=0.0, yaw_rad=0.0))
    try:
        time.sleep(0.3)
        ok, payload = _reset(bus)
        assert ok, payload
        # More frames than the file holds: it starts over.
        wait_for(lambda: len(seen.frames) >= 6, timeout_s=10, what="frames")
        for f in seen.frames[:6]:
            assert f.rgb.shape == (H, W, 3)
            assert np.abs(f.rgb.astype(int) - colour_rgb).max() <= 12  # MJPG is lossy
            assert (f.depth_m > 0).mean() > 0.5  # the depth is the virtual world's
    finally:
        stream.close()


def _one_line_error(proc: subprocess.Popen) -> str:
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 1, (out, err)
    assert "Traceback" not in err and "Traceback" not in out
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    return lines[0]


def _run_bad(port: int, *args: str, env: dict | None = None) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "services.camera", "--width", "32", "--height", "24", *args],
        cwd=ROOT,
        env={**child_env(port), "LROGNAV_LOG_LEVEL": "ERROR", **(env or {})},
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def test_a_missing_video_is_one_clear_error(port, tmp_path):
    line = _one_line_error(
        _run_bad(port, "--source", "opencv", "--video", str(tmp_path / "none.avi"))
    )
    assert line.startswith("camera: video source") and "none.avi" in line


def test_an_unknown_target_is_one_clear_error(port):
    line = _one_line_error(_run_bad(port, "--target", "sofa"))
    assert "unknown target 'sofa'" in line and "couch" in line


def test_a_renderer_that_cannot_start_is_one_clear_error(router, port):
    line = _one_line_error(_run_bad(port, env={"MUJOCO_GL": "no-such-backend"}))
    assert line.startswith("camera: ") and "MUJOCO_GL=no-such-backend" in line
