"""A camera SIGKILLed mid-episode resumes that episode in its next process (``state_file``).

Before, the new camera knew no episode: it published nothing, the base stood still, and nothing
said why. Now it scores the old steps again, says so, and goes on from the base's odometry with
the same episode stamp; the path, the steps and the end are those of one uninterrupted episode.
"""

from __future__ import annotations

import math
import time

import pytest

from lrognav import codec
from lrognav import messages as m
from lrognav.topics import alive_key, alive_pattern, topic
from lrognav.transport.bus import Bus
from tests.bus.helpers import client_config, wait_for
from tests.services.test_camera_service import _OdometryStream, _reset, _Seen, _start_camera


def _ahead(pose: m.Pose2D, d_m: float) -> m.Pose2D:
    return m.Pose2D(
        x_m=pose.x_m + d_m * math.cos(pose.yaw_rad),
        y_m=pose.y_m + d_m * math.sin(pose.yaw_rad),
        yaw_rad=pose.yaw_rad,
    )


@pytest.mark.timeout(300)
def test_a_killed_camera_resumes_its_episode_where_it_was(router, port, tmp_path):
    env = {"LROGNAV_CAMERA_STATE_FILE": str(tmp_path / "camera.json")}
    procs = []
    with Bus(client_config(port)) as bus:
        seen = _Seen(bus)
        odom0 = m.Pose2D(x_m=5.0, y_m=-2.0, yaw_rad=0.3)
        stream = _OdometryStream(bus, odom0)

        def start():
            proc, out = _start_camera(port, env=env)
            procs.append(proc)
            out.wait_for("house procedural-0", timeout_s=90)  # loaded, renderer built
            wait_for(
                lambda: alive_key("robot0", "camera") in bus.alive(alive_pattern()),
                timeout_s=60,
                what="camera up",
            )
            return proc, out

        try:
            first, _ = start()
            time.sleep(0.3)
            ok, payload = _reset(bus, episode_index=0)
            assert ok, payload
            reply = codec.decode(payload, m.SimResetReply)
            wait_for(lambda: seen.goals, what="the task goal")
            episode_stamp = seen.goals[-1].stamp_ns
            stream.pose = _ahead(odom0, 0.5)

            def path_is(p_m: float, after_step: int = -1):
                def ok() -> bool:
                    return any(
                        s.step > after_step and abs(s.path_length_m - p_m) < 1e-6
                        for s in seen.status
                    )

                return ok

            wait_for(path_is(0.5), timeout_s=10, what="the base's first 0.5 m")
            time.sleep(0.5)  # a few more frames at that pose
            first.kill()
            first.wait(10)
            killed_at = max(s.step for s in seen.status)
            seen.status.clear()
            seen.goals.clear()

            _, out = start()
            line = out.wait_for("resumed episode", timeout_s=60)
            assert reply.episode_id in line, line
            wait_for(lambda: seen.status and seen.goals, timeout_s=10, what="status after resume")
            assert seen.goals[-1].stamp_ns == episode_stamp  # the same episode to every service
            resumed = seen.status[0]
            assert resumed.episode_id == reply.episode_id
            assert resumed.phase == m.EpisodePhase.RUNNING
            assert resumed.step >= killed_at  # the steps seen before the kill (more if unsent)
            assert resumed.path_length_m == pytest.approx(0.5, abs=1e-6)

            # The base drives on; frames and the path go on from where they were.
            stream.pose = _ahead(odom0, 0.8)
            wait_for(path_is(0.8, resumed.step), timeout_s=10, what="the next 0.3 m")
            frames = [f for f in seen.frames if f.stamp_ns > episode_stamp]
            last = frames[-1]
            assert last.seq > killed_at
            pub = bus.publisher(topic("cmd/action"))
            assert pub.wait_for_subscribers(5.0)
            pub.put(m.ActionCommand(seq=last.seq, action=m.DiscreteAction.STOP))
            wait_for(
                lambda: seen.status and seen.status[-1].phase == m.EpisodePhase.ENDED,
                what="the end",
            )
            end = seen.status[-1]
            assert end.episode_id == reply.episode_id
            assert end.path_length_m == pytest.approx(0.8, abs=1e-6)
            assert end.outcome in (m.EpisodeOutcome.SUCCESS, m.EpisodeOutcome.STOPPED_OUTSIDE)
        finally:
            stream.close()
            for proc in procs:
                if proc.poll() is None:
                    proc.terminate()
                    proc.wait(timeout=20)


def test_a_state_file_of_another_version_is_one_warning_and_a_fresh_start(router, port, tmp_path):
    state = tmp_path / "camera.json"
    state.write_text('{"version": 99, "reset": {}}\n')
    proc, out = _start_camera(port, env={"LROGNAV_CAMERA_STATE_FILE": str(state)})
    try:
        line = out.wait_for("cannot resume from", timeout_s=90)
        assert "version 99" in line and "starting afresh" in line
        out.wait_for("house procedural-0", timeout_s=60)  # and it serves as a fresh camera
    finally:
        proc.terminate()
        assert proc.wait(timeout=20) == 0, out.text()
    assert "Traceback" not in out.text()
