"""The robot profile under ``lrognav up --restart``: the camera SIGKILLed (or SIGSTOPped: hung,
so the launcher kills it) mid-episode comes back with the episode, and the episode ends (issue
26, item 3).

Before, the restarted camera knew no episode: the base stopped (its watchdog) and nothing moved
or said why until the caller gave up. The whole profile runs as separate processes on loopback
Zenoh, as ``lrognav demo --base virtual-kobuki`` starts it, but under a restarting launcher.
"""

from __future__ import annotations

import io
import os
import signal
import threading
import time

import pytest

from lrognav import codec
from lrognav import messages as m
from lrognav.config import BusConfig
from lrognav.tools.demo import ROBOT_STACK, DemoConfig, _robot_env, _wait_alive
from lrognav.tools.launcher import Launcher, child_spec
from lrognav.topics import SIM_RESET, query_key
from lrognav.transport.bus import Bus
from lrognav.transport.service import fetch_stats
from tests.bus.helpers import endpoint
from tests.services.test_robot_profile import EASY_EPISODE, _Watch

KILL_AT_STEP = 15
EPISODE_LIMIT_S = 180.0  # the episode, a camera restart (imports, house, renderer) included


# What the launcher says before it restarts the camera.
RESTARTED = {
    signal.SIGKILL: "camera killed by SIGKILL; restarting",
    signal.SIGSTOP: "no stats answer for",  # "camera (pid N, stopped) is hung: ..."
}


@pytest.mark.timeout(600)
# Slow, both: the whole profile to the episode's end (20-30 s each). The default suite has the
# parts: the camera's resume in tests/services/test_camera_restart.py, the launcher's state
# files in tests/services/test_sim_restart.py (the same code gives the camera its file), the
# hang detector in tests/tools/test_up_hang.py; benchmarks/faults.py runs both in the profile.
@pytest.mark.slow
@pytest.mark.parametrize("how", [signal.SIGKILL, signal.SIGSTOP], ids=lambda s: s.name)
def test_a_killed_camera_in_the_robot_profile_comes_back_and_the_episode_ends(port, how):
    env = {
        **_robot_env(DemoConfig(house="procedural:0", max_steps=450)),
        "LROGNAV_PERCEPTION_BACKEND": "gt",
        "LROGNAV_GOAL_PREDICTOR_METHOD": "fbe",
        "LROGNAV_LOG_LEVEL": "WARNING",
    }
    specs = [child_spec(n) for n in ROBOT_STACK]
    for s in specs:
        s.env.update(env)
    out = io.StringIO()
    launcher = Launcher(specs, listen=(endpoint(port),), robot="robot0", restart=True, out=out)
    thread = threading.Thread(target=launcher.run, daemon=True)
    thread.start()
    killed: dict[str, int] = {}
    try:
        with Bus(BusConfig(connect=(endpoint(port),), connect_timeout_s=30)) as bus:
            _wait_alive(bus, "robot0", ROBOT_STACK, 180)
            watch = _Watch(bus)
            request = m.SimReset(house="procedural:0", episode_index=EASY_EPISODE)
            deadline = time.monotonic() + 30
            while True:  # the camera anchors the episode at the first odometry: ask until it has
                replies = bus.get(query_key("robot0", SIM_RESET), codec.encode(request), 60)
                if (replies and replies[0][3]) or time.monotonic() > deadline:
                    break
                time.sleep(0.5)
            assert replies and replies[0][3], replies
            reply = codec.decode(replies[0][1], m.SimResetReply)
            t0 = time.monotonic()

            def latest() -> m.EpisodeStatus | None:
                with watch.lock:
                    return watch.status[-1] if watch.status else None

            while (s := latest()) is None or s.step < KILL_AT_STEP:
                assert s is None or s.phase == m.EpisodePhase.RUNNING, s
                assert time.monotonic() - t0 < EPISODE_LIMIT_S, "the episode never got going"
                time.sleep(0.05)
            (camera,) = fetch_stats(bus, "robot0", "camera")
            os.kill(camera.pid, how)
            killed.update(pid=camera.pid, step=s.step)
            with watch.lock:
                watch.status.clear()
            while (s := latest()) is None or s.phase != m.EpisodePhase.ENDED:
                assert time.monotonic() - t0 < EPISODE_LIMIT_S, (
                    f"no end within {EPISODE_LIMIT_S:.0f} s; last status {s}\n{out.getvalue()}"
                )
                time.sleep(0.2)
            with watch.lock:
                after = list(watch.status)
    finally:
        launcher.stop()
        thread.join(60)
    log = out.getvalue()
    print(f"{how.name} to the camera at step {killed['step']}; ended: {s.outcome}, {s.step} steps")
    assert RESTARTED[how] in log and "restart 1)" in log, log
    assert f"resumed episode {reply.episode_id}" in log, log
    # The same episode went on: never back to step 0, and it ended past the kill.
    assert all(x.episode_id == reply.episode_id for x in after)
    assert min(x.step for x in after) >= killed["step"] - 1  # a status sent just before the kill
    assert s.step > killed["step"] and s.outcome is not None
