"""A sim SIGKILLed mid-episode under ``lrognav up --restart`` resumes that episode where it was.

The new process replays the saved actions and shows the last frame again with its original
stamp; the services take it for a resent frame, so the episode ends with exactly the actions of
an uninterrupted in-process run. (Before, the new sim knew no episode: the evaluation waited for
an end that never came, and the fault benchmark had to start the episode again from step 0.)
"""

from __future__ import annotations

import os
import signal
import threading
import time

import pytest

from lrognav import messages as m
from lrognav.config import BusConfig
from lrognav.evaluation import EvalConfig, HouseJob, run_job
from lrognav.tools.eval_distributed import evaluate_distributed
from lrognav.topics import topic
from lrognav.transport.bus import Bus
from lrognav.transport.service import fetch_stats
from tests.bus.helpers import endpoint

KILL_AT_STEP = 12


def _kill_sim_at(port: int, step: int, done: threading.Event, out: dict) -> None:
    """SIGKILL the sim once the running episode has reached ``step``."""
    seen = {"step": -1}
    with Bus(BusConfig(connect=(endpoint(port),), connect_timeout_s=60)) as bus:

        def on_status(s: m.EpisodeStatus, _raw) -> None:
            if s.phase == m.EpisodePhase.RUNNING:
                seen["step"] = max(seen["step"], s.step)

        sub = bus.subscribe(topic("episode/status"), on_status)
        while not done.is_set() and seen["step"] < step:
            time.sleep(0.01)
        if not done.is_set():
            (sim,) = fetch_stats(bus, "robot0", "sim")
            os.kill(sim.pid, signal.SIGKILL)
            out.update(pid=sim.pid, step=seen["step"])
        sub.undeclare()


@pytest.mark.timeout(900)  # about 40 s on a quiet machine; a loaded one loads houses slowly
def test_a_killed_sim_resumes_its_episode_and_the_actions_are_unchanged(port, tmp_path):
    os.environ.setdefault("MUJOCO_GL", "egl")
    cfg = EvalConfig(method="fbe", width=160, height=120, max_steps=60, failure_pictures=False)
    job = HouseJob("procedural:1", (3,), n_sampled=5, seed=0)
    done, killed = threading.Event(), {}
    killer = threading.Thread(target=_kill_sim_at, args=(port, KILL_AT_STEP, done, killed))
    killer.start()
    distributed = []
    try:
        evaluate_distributed(
            [job], cfg, distributed.extend, listen=endpoint(port), restart=True,
            episode_timeout_s=600,
        )  # fmt: skip
    finally:
        done.set()
        killer.join(30)
    in_process = run_job(job, cfg, str(tmp_path))
    assert killed, "the sim was never killed"
    (d,), (p,) = distributed, in_process
    assert KILL_AT_STEP <= killed["step"] < p.steps  # killed mid-episode
    assert d.actions == p.actions
    assert (d.success, d.steps, d.outcome) == (p.success, p.steps, p.outcome)
    assert abs(d.spl - p.spl) < 1e-9 and abs(d.path_length_m - p.path_length_m) < 1e-9


def test_a_new_sim_process_state_is_the_old_ones_after_resume(router, port, tmp_path):
    """The mechanism on its own (no launcher, no other service): a second SimService given the
    first one's state file holds the same world, frame number and frame stamp, and shows that
    frame again with its original stamp (so downstream answers it as a resend). A line torn by
    a crash mid-write is not a step."""
    from lrognav.transport.service import Service
    from services.sim.service import SimConfig, SimService
    from tests.bus.helpers import client_config, wait_for

    state = tmp_path / "sim.json"
    cfg = SimConfig(
        house="procedural:1", n_episodes=5, width=160, height=120, autostart=False, state_file=state
    )
    with Service("sim", client_config(port), cfg) as svc:
        first = SimService(cfg, svc)
        first.load(cfg.house)
        first.reset(m.SimReset(house="procedural:1", episode_index=3))
        for action in (1, 2, 1, 1, 3, 1):
            first._apply(m.DiscreteAction(action))
        before = (first.obs.odometry, first.obs.pose, first.obs.step, first.frame_stamp)
        episode_id, task_stamp = first.book.episode_id, first.episode_stamp
        first.sim.close()
    # Appended, not rewritten: the episode's header, frame 0, then one line per step.
    assert len(state.read_text().splitlines()) == 1 + 1 + 6
    with state.open("a") as f:
        f.write('{"motion": ["a", 1], "fr')  # a crash in the middle of the next step's line
    frames: list[m.RgbdFrame] = []
    with (
        Bus(client_config(port)) as bus,
        Service("sim", client_config(port), cfg) as svc,
    ):
        bus.subscribe(topic("sensor/rgbd"), lambda f, _raw: frames.append(f))
        goals: list[m.TaskGoal] = []
        bus.subscribe(topic("task/goal"), lambda g, _raw: goals.append(g))
        second = SimService(cfg, svc)
        time.sleep(1.0)  # the subscriptions reach the router
        assert second.resume()
        wait_for(lambda: frames and goals, timeout_s=60, what="the resumed frame")
        after = (second.obs.odometry, second.obs.pose, second.obs.step, second.frame_stamp)
        second.sim.close()
    assert after == before
    assert second.book.episode_id == episode_id and second.frame_seq == 6
    assert (frames[-1].seq, frames[-1].stamp_ns) == before[3]  # the same frame, as a resend
    assert goals[-1].stamp_ns == task_stamp  # the same episode to every service
