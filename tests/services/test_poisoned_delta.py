"""One message must not stall the stack (issue 26): a real lock-step stack on loopback (sim,
perception gt, mapper, goal predictor fbe, planner, each its own process under the launcher),
and a stranger with a plain zenoh session who publishes, once each, mid-episode on ``map/delta``:

- the repo's own golden ``SemanticMapDelta`` (schema-valid, another layout): the planner kept
  it, failed the frame that applied it, and answered that frame's resends with nothing (the
  join was marked done before its stage raised), so the next episode stalled at step 0 for good;
- a 5 KB keyframe stamped ``map_stamp_ns = 2**63``: map stamps were ranked across maps, so every
  real delta after it was STALE, in every later episode, until a restart.

Each episode it lands in must still end, and so must the next; the bad delta is counted as a
handler error of ``map/delta`` where it was refused.
"""

from __future__ import annotations

import json
import threading
import time

import zenoh

from lrognav import codec
from lrognav import messages as m
from lrognav.config import BusConfig
from lrognav.tools.demo import _wait_alive
from lrognav.tools.launcher import Launcher, child_spec
from lrognav.topics import SIM_RESET, query_key, topic
from lrognav.transport.bus import Bus
from lrognav.transport.service import fetch_stats
from tests.bus.helpers import endpoint, wait_for
from tests.contract.bombs import GOLDEN_DELTA, future_keyframe

NAMES = ("sim", "perception", "mapper", "goal_predictor", "planner")
MAX_STEPS = 20
# A lock-step episode of MAX_STEPS steps at 160x120 takes a few seconds; a stalled one never ends.
EPISODE_LIMIT_S = 90.0


def _plain_session(port: int) -> zenoh.Session:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/endpoints", json.dumps([endpoint(port)]))
    return zenoh.open(conf)


class _Watch:
    def __init__(self, bus: Bus) -> None:
        self.lock = threading.Lock()
        self.status: list[m.EpisodeStatus] = []
        self.actions: list[m.ActionCommand] = []
        bus.subscribe(topic("episode/status"), self._on(self.status))
        bus.subscribe(topic("cmd/action"), self._on(self.actions))

    def _on(self, store: list):
        def on(msg, _raw) -> None:
            with self.lock:
                store.append(msg)

        return on

    def ended(self, episode_id: str) -> m.EpisodeStatus | None:
        with self.lock:
            return next(
                (
                    s
                    for s in self.status
                    if s.episode_id == episode_id and s.phase == m.EpisodePhase.ENDED
                ),
                None,
            )

    def actions_after(self, n: int) -> int:
        with self.lock:
            return len(self.actions) - n


def _episode(bus: Bus, watch: _Watch, index: int, poison: tuple[zenoh.Session, bytes] | None):
    """Run episode ``index`` to its end; with ``poison``, publish it after the first action."""
    request = m.SimReset(house="procedural:0", episode_index=index)
    replies = bus.get(query_key("robot0", SIM_RESET), codec.encode(request), timeout_s=60)
    assert replies and replies[0][3], replies
    reply = codec.decode(replies[0][1], m.SimResetReply)
    with watch.lock:
        before = len(watch.actions)
    t0 = time.monotonic()
    if poison is not None:
        session, payload = poison
        wait_for(lambda: watch.actions_after(before) >= 1, 60, "the episode's first action")
        session.put(
            topic("map/delta").key("robot0"),
            payload,
            encoding=zenoh.Encoding(codec.encoding_of(m.SemanticMapDelta)),
        )
    wait_for(
        lambda: watch.ended(reply.episode_id) is not None,
        EPISODE_LIMIT_S,
        f"episode {reply.episode_id} to end ({watch.actions_after(before)} actions so far)",
    )
    status = watch.ended(reply.episode_id)
    print(f"{reply.episode_id}: {status.outcome} at step {status.step}, "
          f"{time.monotonic() - t0:.1f} s")  # fmt: skip
    return status


def test_a_poisoned_delta_is_refused_and_every_episode_still_ends(port):
    env = {
        "LROGNAV_SIM_HOUSE": "procedural:0",
        "LROGNAV_SIM_AUTOSTART": "false",
        "LROGNAV_SIM_WIDTH": "160",
        "LROGNAV_SIM_HEIGHT": "120",
        "LROGNAV_SIM_MAX_STEPS": str(MAX_STEPS),
        "LROGNAV_PERCEPTION_BACKEND": "gt",
        "LROGNAV_GOAL_PREDICTOR_METHOD": "fbe",
        "LROGNAV_GOAL_PREDICTOR_PUBLISH_POTENTIALS": "false",
        "LROGNAV_MAPPER_MAP_SIZE_CELLS": "240",
        "LROGNAV_LOG_LEVEL": "WARNING",
    }
    specs = [child_spec(n) for n in NAMES]
    for s in specs:
        s.env.update(env)
    launcher = Launcher(specs, listen=(endpoint(port),), robot="robot0")
    thread = threading.Thread(target=launcher.run, daemon=True)
    thread.start()
    try:
        with (
            Bus(BusConfig(connect=(endpoint(port),), connect_timeout_s=30)) as bus,
            _plain_session(port) as plain,
        ):
            _wait_alive(bus, "robot0", NAMES, 120)
            watch = _Watch(bus)
            _episode(bus, watch, 0, None)
            # The golden delta of another layout, mid-episode: this episode and the next end.
            _episode(bus, watch, 1, (plain, GOLDEN_DELTA.read_bytes()))
            _episode(bus, watch, 2, None)
            stats = {s.service: s for s in fetch_stats(bus, "robot0")}
            # A keyframe from the far future, mid-episode: this episode and the next end.
            keyframe = future_keyframe()
            assert len(keyframe) < 6_000
            codec.decode(keyframe, m.SemanticMapDelta)  # schema-valid: it reaches the handlers
            _episode(bus, watch, 3, (plain, keyframe))
            _episode(bus, watch, 4, None)
    finally:
        launcher.stop()
        thread.join(30)
    delta_key = topic("map/delta").key("robot0")
    for service in ("planner", "goal_predictor"):
        (counters,) = [t for t in stats[service].topics if t.key == delta_key]
        assert counters.handler_errors == 1, (service, counters)  # refused, and counted
