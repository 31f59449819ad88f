"""Starts from other tools: a start the body does not fit moves to the nearest cell where it fits
(``START_SNAP_M``), one with no such cell near is refused, and a start that fits never moves."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from lrognav.messages import Pose2D
from lrognav.world.body import DiscFootprint
from lrognav.world.episodes import (
    START_SNAP_M,
    InvalidStartError,
    check_starts,
    place_start,
    placed_episode,
    sample_episodes,
)
from lrognav.world.procedural import generate_house
from lrognav.world.simulator import Simulator, SimulatorConfig
from tests.world.test_simulator import RES, corridor_house, episode_at


def _moved(episode, x_m: float, y_m: float):
    return dataclasses.replace(
        episode, start=Pose2D(x_m=x_m, y_m=y_m, yaw_rad=episode.start.yaw_rad)
    )


def test_place_start_keeps_a_fitting_start_and_moves_one_that_does_not() -> None:
    house = corridor_house()
    fp = DiscFootprint.for_agent(house)
    assert place_start(fp, 1.0, 0.65).moved_m == 0.0  # the corridor's middle: it fits
    p = place_start(fp, 1.0, 0.1)  # 5 cm from the south wall's face: 0.13 m too close
    assert p is not None and fp.is_valid(p.x_m, p.y_m)
    assert 0.13 <= p.moved_m <= 0.13 + RES  # to the nearest cell centre where the body fits
    assert p.moved_m == pytest.approx(math.hypot(p.x_m - 1.0, p.y_m - 0.1))
    assert place_start(fp, 1.0, 0.1, snap_m=0.1) is None  # not that near
    assert place_start(fp, 1.0, 0.1, snap_m=0.0) is None
    assert place_start(fp, 41.0, 0.65) is None  # 40 m off the map
    assert place_start(fp, math.nan, 0.65) is None


def test_place_start_prefers_a_cell_the_goal_can_be_reached_from() -> None:
    house = corridor_house()
    fp = DiscFootprint.for_agent(house)
    reachable = np.zeros(fp.shape, bool)
    reachable[:, 40:] = True  # pretend only x >= 2 m reaches the goal
    p = place_start(fp, 1.9, 0.1, reachable=reachable)
    assert p is not None and p.x_m >= 2.0 and p.moved_m <= START_SNAP_M
    assert place_start(fp, 1.9, 0.1).x_m < 2.0  # without the mask: straight up


def test_the_simulator_refuses_a_start_it_cannot_place_in_one_line() -> None:
    house = corridor_house()
    sim = Simulator(SimulatorConfig(), renderer_factory=None)
    with pytest.raises(InvalidStartError, match=r"episode hand-1 .* within 0.25 m") as info:
        sim.reset(house, episode_at(house, 41.0, 0.65, 0.0))
    assert "\n" not in str(info.value)
    footprint = DiscFootprint.for_agent(house)
    with pytest.raises(InvalidStartError, match="start_snap_m"):
        placed_episode(house, episode_at(house, 41.0, 0.65, 0.0), footprint)
    ep, moved = placed_episode(house, episode_at(house, 1.0, 0.1, 0.0), footprint)
    assert 0 < moved <= START_SNAP_M and footprint.is_valid(ep.start.x_m, ep.start.y_m)


def test_sampled_starts_fit_so_the_default_snap_changes_no_episode() -> None:
    """Every start the sampler draws fits the body: the simulator places it exactly there with
    snap 0 and with the default 0.25 m, and check_starts reports nothing to move."""
    for seed in range(4):
        house = generate_house(seed)
        episodes = sample_episodes(house, 15, seed=seed)
        snap0 = Simulator(SimulatorConfig(start_snap_m=0.0), renderer_factory=None)
        snap = Simulator(SimulatorConfig(), renderer_factory=None)
        assert snap.config.start_snap_m == START_SNAP_M == 0.25
        for ep in episodes:
            a, b = snap0.reset(house, ep), snap.reset(house, ep)
            assert (
                a.pose
                == b.pose
                == Pose2D(x_m=ep.start.x_m, y_m=ep.start.y_m, yaw_rad=a.pose.yaw_rad)
            )
            assert snap.start_moved_m == 0.0
            assert a.distance_to_goal_m == b.distance_to_goal_m
        checks = check_starts(house, episodes)
        assert [c.moved_m for c in checks] == [0.0] * len(episodes)
        assert all(math.isfinite(c.goal_distance_m) and not c.problem for c in checks)


def test_check_starts_counts_moves_and_starts_that_cannot_be_placed() -> None:
    house = corridor_house()
    good = episode_at(house, 1.0, 0.65, 0.0)
    checks = check_starts(
        house, [good, _moved(good, 1.0, 0.1), _moved(good, 41.0, 0.65)], snap_m=START_SNAP_M
    )
    assert checks[0].moved_m == 0.0 and checks[0].problem == ""
    assert 0.13 <= checks[1].moved_m <= 0.18 and math.isfinite(checks[1].goal_distance_m)
    assert checks[2].moved_m is None and "no cell where the body fits" in checks[2].problem
