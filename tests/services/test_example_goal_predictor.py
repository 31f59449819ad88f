"""Swapping a service, proven from the outside: ``examples/goal_predictor_minimal.py`` (zenoh and
msgpack, no lrognav) stands in for our goal predictor, and a lock-step episode completes."""

from __future__ import annotations

import ast
import sys
import threading
import time

from lrognav import codec
from lrognav import messages as m
from lrognav.config import BusConfig
from lrognav.tools.demo import _wait_alive
from lrognav.tools.launcher import ChildSpec, Launcher, child_spec
from lrognav.topics import SIM_RESET, query_key, topic
from lrognav.transport.bus import Bus
from lrognav.transport.service import fetch_stats
from tests.bus.helpers import ROOT, endpoint

EXAMPLE = ROOT / "examples" / "goal_predictor_minimal.py"
EPISODE_LIMIT_S = 90.0
# Run the example with lrognav and numpy made unimportable: any import of them fails at once.
GUARDED_RUN = (
    "import runpy, sys; sys.modules.update(lrognav=None, numpy=None, services=None); "
    f"runpy.run_path({str(EXAMPLE)!r}, run_name='__main__')"
)


def test_the_example_needs_only_zenoh_msgpack_and_the_standard_library():
    source = EXAMPLE.read_text()
    assert len(source.splitlines()) < 150
    imported = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            imported |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            imported.add(node.module.split(".")[0])
    assert imported - set(sys.stdlib_module_names) == {"zenoh", "msgpack"}


def test_the_stack_completes_an_episode_with_the_example_goal_predictor(port):
    env = {
        "LROGNAV_SIM_HOUSE": "procedural:0",
        "LROGNAV_SIM_AUTOSTART": "false",
        "LROGNAV_SIM_WIDTH": "160",
        "LROGNAV_SIM_HEIGHT": "120",
        "LROGNAV_SIM_MAX_STEPS": "300",
        "LROGNAV_LOG_LEVEL": "WARNING",
    }
    ours = ("sim", "perception", "mapper", "planner")
    specs = [child_spec(n) for n in ours]
    for s in specs:
        s.env.update(env)
    specs.append(ChildSpec("example", [sys.executable, "-c", GUARDED_RUN]))
    launcher = Launcher(specs, listen=(endpoint(port),), robot="robot0")
    thread = threading.Thread(target=launcher.run, daemon=True)
    thread.start()
    maps: dict[int, int] = {}
    goals: list[m.LongTermGoal] = []
    status: list[m.EpisodeStatus] = []
    try:
        with Bus(BusConfig(connect=(endpoint(port),), connect_timeout_s=30)) as bus:
            # The example declares the goal predictor's token, as ours does.
            _wait_alive(bus, "robot0", (*ours, "goal_predictor"), 120)
            bus.subscribe(topic("map/semantic"), lambda g, _: maps.setdefault(g.seq, g.stamp_ns))
            # Bus.subscribe decodes with our codec and validates: every goal here is well formed.
            bus.subscribe(topic("goal/long_term"), lambda g, _: goals.append(g))
            bus.subscribe(topic("episode/status"), lambda s, _: status.append(s))
            # Find a bed 3 m away: frontiers first, then the bed once it is on the map.
            request = m.SimReset(house="procedural:0", episode_index=2)
            replies = bus.get(query_key("robot0", SIM_RESET), codec.encode(request), timeout_s=60)
            assert replies and replies[0][3], replies
            reply = codec.decode(replies[0][1], m.SimResetReply)
            t0 = time.monotonic()
            while time.monotonic() - t0 < EPISODE_LIMIT_S:
                if status and status[-1].phase == m.EpisodePhase.ENDED:
                    break
                time.sleep(0.2)
            wall_s = time.monotonic() - t0
            planner = fetch_stats(bus, "robot0", "planner")
    finally:
        launcher.stop()
        thread.join(30)
    ended = [s for s in status if s.phase == m.EpisodePhase.ENDED]
    assert ended, f"the episode did not end within {EPISODE_LIMIT_S:.0f} s"
    s = ended[-1]
    print(
        f"example goal predictor: {s.outcome} after {s.step} steps in {wall_s:.1f} s, "
        f"SPL {s.spl:.3f}, path {s.path_length_m:.2f} m"
    )
    assert s.episode_id == reply.episode_id
    assert s.success and s.outcome == m.EpisodeOutcome.SUCCESS
    # Lock-step: each goal answers a map of the same frame (seq and stamp copied).
    assert len(goals) >= s.step
    assert all(maps.get(g.seq) == g.stamp_ns for g in goals if g.seq in maps)
    assert any(g.source == m.GoalSource.FRONTIER and not g.target_found for g in goals)
    assert any(g.source == m.GoalSource.TARGET and g.target_found for g in goals)
    # The planner decoded every goal the example sent.
    counters = {c.key: c for c in planner[0].topics}
    goal_in = counters[topic("goal/long_term").key("robot0")]
    assert goal_in.messages >= s.step and goal_in.decode_errors == 0
