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
            episode_timeout_s=120,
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
