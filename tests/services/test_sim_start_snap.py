"""The sim service places starts from an episode file as ``lrognav eval`` does: a start 0.17 m
inside drawn geometry moves to where the body fits (the reply's start pose), one 40 m off the map
is refused with an ``InvalidStartError`` reply (what ``eval --distributed`` makes an
``invalid_start`` row of)."""

from __future__ import annotations

import math
import subprocess
import sys

from lrognav import codec
from lrognav import messages as m
from lrognav.topics import SIM_RESET, alive_key, alive_pattern, query_key, topic
from lrognav.transport.bus import Bus
from lrognav.world.episodes import episodes_filename, write_episodes
from lrognav.world.procedural import generate_house
from tests.bus.helpers import ROOT, child_env, client_config, wait_for
from tests.test_eval_robust import _episode, _inside_starts


def test_sim_moves_a_start_inside_geometry_and_refuses_one_off_the_map(router, port, tmp_path):
    house = generate_house(1)
    ((x, y, category),) = _inside_starts(house, [0.01])
    far = _episode(
        house, 1, house.origin_x_m + house.shape[1] * house.resolution_m + 40, y, category
    )
    path = write_episodes(
        tmp_path / episodes_filename(house.name), [_episode(house, 0, x, y, category), far]
    )
    proc = subprocess.Popen(
        [sys.executable, "-m", "services.sim", "--house", "procedural:1", "--episodes", str(path),
         "--autostart", "false", "--width", "64", "--height", "48"],
        cwd=ROOT, env=child_env(port), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    try:
        with Bus(client_config(port)) as bus:
            wait_for(lambda: alive_key("robot0", "sim") in bus.alive(alive_pattern()), 30, "sim up")
            key = query_key("robot0", SIM_RESET)
            ok = bus.get(key, codec.encode(m.SimReset(episode_index=0)), timeout_s=30)
            assert ok and ok[0][3], ok
            reply = codec.decode(ok[0][1], m.SimResetReply)
            moved = math.hypot(reply.start_pose.x_m - x, reply.start_pose.y_m - y)
            assert 0.17 <= moved <= 0.25
            bad = bus.get(key, codec.encode(m.SimReset(episode_index=1)), timeout_s=30)
            assert bad and not bad[0][3]
            text = bad[0][1].decode()
            assert text.startswith("InvalidStartError: episode 1 in house procedural-1"), text
            assert "within 0.25 m" in text
    finally:
        proc.terminate()
        out, _ = proc.communicate(timeout=15)
    assert proc.returncode == 0, out[-2000:]
    assert "start moved 0.1" in out or "start moved 0.2" in out


def test_camera_anchors_the_base_where_the_body_fits(router, port, tmp_path):
    """The robot profile's camera places the same starts the same way: the reply's start pose
    (where the base's odometry is anchored) is the moved one; a start off the map is refused."""
    import threading
    import time

    house = generate_house(0)
    ((x, y, category),) = _inside_starts(house, [0.05])
    far = _episode(house, 1, house.origin_x_m - 40.0, y, category)
    path = write_episodes(
        tmp_path / episodes_filename(house.name), [_episode(house, 0, x, y, category), far]
    )
    proc = subprocess.Popen(
        [sys.executable, "-m", "services.camera", "--house", "procedural:0", "--episodes",
         str(path), "--autostart", "false", "--width", "64", "--height", "48"],
        cwd=ROOT, env=child_env(port), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    stop = threading.Event()
    try:
        with Bus(client_config(port)) as bus:
            wait_for(
                lambda: alive_key("robot0", "camera") in bus.alive(alive_pattern()), 60, "camera"
            )
            pub = bus.publisher(topic("sensor/odom"))

            def odometry() -> None:  # the base bridge's stand-in
                while not stop.is_set():
                    pub.put(m.Odometry(pose=m.Pose2D(x_m=0.0, y_m=0.0, yaw_rad=0.0)))
                    time.sleep(0.05)

            threading.Thread(target=odometry, daemon=True).start()
            time.sleep(0.5)
            key = query_key("robot0", SIM_RESET)
            ok = bus.get(key, codec.encode(m.SimReset(episode_index=0)), timeout_s=60)
            assert ok and ok[0][3], ok
            reply = codec.decode(ok[0][1], m.SimResetReply)
            moved = math.hypot(reply.start_pose.x_m - x, reply.start_pose.y_m - y)
            assert 0.13 <= moved <= 0.25
            bad = bus.get(key, codec.encode(m.SimReset(episode_index=1)), timeout_s=60)
            assert bad and not bad[0][3]
            assert bad[0][1].decode().startswith("InvalidStartError: episode 1")
    finally:
        stop.set()
        proc.terminate()
        out, _ = proc.communicate(timeout=20)
    assert proc.returncode == 0, out[-2000:]
