"""The episode side of the sim and camera services, in process: which house a reset loads, the
episode host's progress as an EpisodeStatus, and the reset query's decode/encode."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lrognav import codec
from lrognav import messages as m
from lrognav.categories import goal_index
from lrognav.world.episode_host import EpisodeProgress
from lrognav.world.episode_service import RESET_TIMEOUT_S, EpisodeBook, reset_queryable
from lrognav.world.episode_source import EpisodeSourceConfig
from lrognav.world.episodes import Episode, habitat_position, habitat_rotation_from_yaw
from lrognav.world.house import House, ObjectInstance
from lrognav.world.simulator import Simulator, SimulatorConfig


def corridor() -> House:
    """A 1.2 m x 4 m corridor with a bed at its east end."""
    h, w = 26, 80
    nav = np.zeros((h, w), bool)
    nav[1:-1, 1:-1] = True
    object_map = np.full((h, w), -1, np.int32)
    object_map[1:-1, 70:-1] = 0
    nav &= object_map < 0
    return House(
        name="corridor-1",
        resolution_m=0.05,
        origin_x_m=0.0,
        origin_y_m=0.0,
        navigable=nav,
        obstacle=~nav,
        room_map=np.full((h, w), -1, np.int32),
        rooms=(),
        object_map=object_map,
        objects=(ObjectInstance(0, "bed", 0.0, 0.6),),
    )


def episode(house: House, episode_id: str = "e0", target: str = "bed") -> Episode:
    return Episode(
        house_name=house.name,
        episode_id=episode_id,
        start=m.Pose2D(x_m=0.6, y_m=0.65, yaw_rad=0.0),
        goal_category=target,
        scene_id=f"procedural/{house.name}.glb",
        start_position=tuple(habitat_position(0.6, 0.65)),
        start_rotation=tuple(habitat_rotation_from_yaw(0.0)),
        object_id=goal_index(target),
    )


def test_a_reset_keeps_the_house_it_names_by_spec_or_name_and_loads_any_other():
    house = corridor()
    book = EpisodeBook(EpisodeSourceConfig(house="corridor:1"), max_steps=50)
    assert book.house_to_load(m.SimReset()) == "corridor:1"  # nothing loaded: the config's
    assert book.house_to_load(m.SimReset(house="other:2")) == "other:2"
    book.loaded(house, [episode(house)], spec="corridor:1")
    assert book.house_to_load(m.SimReset()) is None
    assert book.house_to_load(m.SimReset(house="corridor:1")) is None
    assert book.house_to_load(m.SimReset(house="corridor-1")) is None
    assert book.house_to_load(m.SimReset(house="other:2")) == "other:2"
    # Loaded without its spec (the camera service): only the house's name keeps it.
    book.loaded(house, [episode(house)])
    assert book.house_to_load(m.SimReset(house="corridor-1")) is None
    assert book.house_to_load(m.SimReset(house="corridor:1")) == "corridor:1"


def test_the_reply_task_and_status_report_the_hosts_episode():
    house = corridor()
    episodes = [episode(house, "e0"), episode(house, "e1")]
    book = EpisodeBook(EpisodeSourceConfig(house="corridor:1"), max_steps=50)
    book.loaded(house, episodes, spec="corridor:1")
    book.episode = book.pick(m.SimReset(episode_index=1))
    assert book.episode is episodes[1] and book.episode_id == "corridor-1/e1"
    sim = Simulator(SimulatorConfig(max_steps=50), renderer_factory=None)
    obs = sim.reset(house, book.episode)
    reply = book.reply(obs.pose, obs.distance_to_goal_m)
    assert (reply.episode_id, reply.house, reply.target, reply.max_steps) == (
        "corridor-1/e1",
        "corridor-1",
        "bed",
        50,
    )
    assert book.task(7) == m.TaskGoal(stamp_ns=7, target="bed", episode_id="corridor-1/e1")
    running = book.status(0, sim.progress())
    assert running.phase == m.EpisodePhase.RUNNING and running.outcome is None
    assert running.distance_to_goal_m == pytest.approx(obs.distance_to_goal_m)
    for _ in range(3):
        obs = sim.step(m.DiscreteAction.MOVE_FORWARD)
    obs = sim.step(m.DiscreteAction.STOP)
    ended = book.status(4, sim.progress())
    r = obs.result
    assert r is not None and ended.phase == m.EpisodePhase.ENDED and ended.step == 4
    assert (ended.success, ended.spl, ended.dts_m, ended.path_length_m) == (
        r.success,
        r.spl,
        r.dts_m,
        r.path_length_m,
    )
    assert ended.outcome == m.EpisodeOutcome(r.outcome.value)
    off = EpisodeProgress(
        done=False, step=1, path_length_m=0.5, distance_to_goal_m=math.inf, result=None
    )
    assert book.status(1, off).distance_to_goal_m is None


def test_the_reset_query_runs_the_reset_on_the_spin_thread_and_encodes_its_reply():
    calls: list[float] = []

    def call_on_spin(fn, timeout_s: float):
        calls.append(timeout_s)
        return fn()

    seen: list[tuple] = []

    def reset(request: m.SimReset) -> m.SimResetReply:
        seen.append((request.house, request.episode_index, request.target))
        return m.SimResetReply(
            episode_id="h/1",
            house="h",
            target="bed",
            start_pose=m.Pose2D(x_m=1.0, y_m=2.0, yaw_rad=0.5),
            geodesic_distance_m=3.0,
            max_steps=5,
        )

    answer = reset_queryable(reset, call_on_spin)
    payload, encoding = answer(b"", "")
    assert seen == [("", None, None)] and calls == [RESET_TIMEOUT_S]  # no payload: defaults
    assert encoding == codec.encoding_of(m.SimResetReply)
    assert codec.decode(payload, m.SimResetReply).episode_id == "h/1"
    answer(codec.encode(m.SimReset(house="h", episode_index=2, target="bed")), "")
    assert seen[-1] == ("h", 2, "bed")


def test_the_journal_keeps_the_header_and_steps_and_skips_a_torn_last_line(tmp_path):
    from lrognav.world.episode_service import EpisodeJournal, JournalError

    path = tmp_path / "camera.json"
    journal = EpisodeJournal(path, version=3)
    journal.start({"episode_id": "old"}, [{"step": 0}])
    journal.start({"episode_id": "a", "odom": [1.0, 2.0, 0.5]})  # a new episode: file replaced
    journal.append({"step": 1})
    journal.append({"step": 2}, {"step": 3})
    with path.open("a") as f:
        f.write('{"step": 4, "od')  # a crash in mid-write
    header, entries = journal.read()
    assert header == {"version": 3, "episode_id": "a", "odom": [1.0, 2.0, 0.5]}
    assert entries == [{"step": 1}, {"step": 2}, {"step": 3}]
    assert not path.with_name("camera.json.tmp").exists()
    with pytest.raises(JournalError, match="version 3, expected 4"):
        EpisodeJournal(path, version=4).read()
    path.write_text("not json\n")
    with pytest.raises(JournalError, match="unreadable header"):
        journal.read()
