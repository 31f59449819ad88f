"""The in-process simulator: motion + scoring without images, and with the MuJoCo renderer."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from lrognav.categories import LABEL_OFFSET, goal_index
from lrognav.messages import DiscreteAction, EpisodeOutcome, Pose2D
from lrognav.world.episodes import (
    Episode,
    habitat_position,
    habitat_rotation_from_yaw,
    sample_episodes,
)
from lrognav.world.house import House, ObjectInstance
from lrognav.world.motion import InvalidPoseError, OdometryNoise
from lrognav.world.simulator import Simulator, SimulatorConfig

RES = 0.05
F, L, R, STOP = (
    DiscreteAction.MOVE_FORWARD,
    DiscreteAction.TURN_LEFT,
    DiscreteAction.TURN_RIGHT,
    DiscreteAction.STOP,
)


def corridor_house(name: str = "sim-corridor") -> House:
    """A 1.2 m x 8 m corridor (walls one cell thick all round); a bed at its east end.

    Free cells: rows 1-24, columns 1-158; the bed fills columns 150-158 (x >= 7.5 m), so its
    1 m region starts at column 130 (x = 6.5 m).
    """
    h, w = 26, 160
    nav = np.zeros((h, w), bool)
    nav[1:-1, 1:-1] = True
    object_map = np.full((h, w), -1, np.int32)
    object_map[1:-1, 150:-1] = 0
    nav &= object_map < 0
    return House(
        name=name,
        resolution_m=RES,
        origin_x_m=0.0,
        origin_y_m=0.0,
        navigable=nav,
        obstacle=~nav,
        room_map=np.full((h, w), -1, np.int32),
        rooms=(),
        object_map=object_map,
        objects=(ObjectInstance(0, "bed", 0.0, 0.6),),
    )


def episode_at(house: House, x: float, y: float, yaw_deg: float, category: str = "bed") -> Episode:
    yaw = math.radians(yaw_deg)
    return Episode(
        house_name=house.name,
        episode_id="hand-1",
        start=Pose2D(x_m=x, y_m=y, yaw_rad=yaw),
        goal_category=category,
        scene_id=f"procedural/{house.name}.glb",
        start_position=tuple(habitat_position(x, y)),
        start_rotation=tuple(habitat_rotation_from_yaw(yaw)),
        object_id=goal_index(category),
    )


@pytest.fixture(scope="module")
def house() -> House:
    return corridor_house()


def headless(**kw: object) -> Simulator:
    return Simulator(SimulatorConfig(**kw), renderer_factory=None)


def test_walk_to_the_bed_and_stop(house: House) -> None:
    sim = headless()
    obs = sim.reset(house, episode_at(house, 1.1, 0.65, 0.0))
    assert obs.step == 0 and not obs.done and obs.result is None and obs.rgb is None
    start_distance = obs.distance_to_goal_m
    assert start_distance == pytest.approx(6.5 - 1.1 - 0.025, abs=1e-3)  # cell 22 to the edge
    while obs.distance_to_goal_m > 0.0:
        obs = sim.step(F)
        assert not obs.collided and obs.displacement_m == pytest.approx(0.25)
    obs = sim.step(STOP)
    assert obs.done
    r = obs.result
    assert r is not None and r.outcome == EpisodeOutcome.SUCCESS and r.success
    assert r.steps == obs.step == 23  # 22 steps of 0.25 m reach x = 6.6 m, then STOP
    assert r.path_length_m == pytest.approx(22 * 0.25)
    assert r.spl == pytest.approx(start_distance / (22 * 0.25), rel=1e-4)
    assert r.spl_poni == pytest.approx(1.0)  # S + 1 m exceeds the path
    assert r.dts_m == 0.0
    with pytest.raises(RuntimeError, match="is over"):
        sim.step(F)


def test_stop_far_from_the_goal(house: House) -> None:
    sim = headless()
    sim.reset(house, episode_at(house, 1.1, 0.65, 0.0))
    obs = sim.step(STOP)
    assert obs.done and obs.result.outcome == EpisodeOutcome.STOPPED_OUTSIDE
    assert obs.result.dts_m == pytest.approx(5.375, abs=1e-3)
    assert obs.result.spl == 0.0


def test_step_limit_and_collisions(house: House) -> None:
    sim = headless(max_steps=6)
    obs = sim.reset(house, episode_at(house, 1.0, 0.65, 90.0))  # facing the north wall
    obs = sim.step(F)
    assert not obs.collided and obs.pose.y_m == pytest.approx(0.9)
    obs = sim.step(F)  # the wall's face is at y = 1.25 m
    assert obs.collided and obs.pose.y_m == pytest.approx(1.25 - 0.18, abs=1e-4)
    assert obs.displacement_m == pytest.approx(0.17, abs=1e-4)
    for _ in range(3):
        obs = sim.step(L)
        assert not obs.done
    obs = sim.step(L)
    assert obs.done and obs.step == 6
    assert obs.result.outcome == EpisodeOutcome.STEP_LIMIT and not obs.result.success


def test_velocity_steps_count_and_move(house: House) -> None:
    sim = headless(max_steps=3, control_period_s=0.1)
    sim.reset(house, episode_at(house, 1.0, 0.65, 0.0))
    obs = sim.step_velocity(0.5, 0.0, 1.0)
    assert obs.step == 1 and obs.pose.x_m == pytest.approx(1.5)
    obs = sim.step_velocity(0.0, math.pi / 2, 1.0)
    assert obs.pose.yaw_rad == pytest.approx(math.pi / 2)
    obs = sim.step_velocity(0.5, 0.0, 1.0)  # into the north wall at y = 1.25 m
    assert obs.collided and obs.pose.y_m == pytest.approx(1.25 - 0.18, abs=1e-4)
    assert obs.done and obs.result.outcome == EpisodeOutcome.STEP_LIMIT


def test_odometry_noise_is_reproducible_per_episode(house: House) -> None:
    noise = OdometryNoise(translation_std_per_m=0.05, rotation_std_per_rad=0.05)
    actions = [F, F, L, F, R, R, F, F]

    def run(**kw: object) -> tuple[Pose2D, Pose2D]:
        sim = headless(**kw)
        sim.reset(house, episode_at(house, 1.0, 0.65, 0.0))
        for a in actions:
            obs = sim.step(a)
        return obs.pose, obs.odometry

    clean_pose, clean_odom = run()
    a_pose, a_odom = run(odometry_noise=noise, seed=3)
    b_pose, b_odom = run(odometry_noise=noise, seed=3)
    c_pose, c_odom = run(odometry_noise=noise, seed=4)
    assert clean_odom == clean_pose
    assert a_pose == b_pose == c_pose == clean_pose
    assert a_odom == b_odom and a_odom != c_odom and a_odom != a_pose


def test_episode_of_another_house_is_refused(house: House) -> None:
    other = corridor_house("elsewhere")
    with pytest.raises(ValueError, match="is for house 'elsewhere'"):
        headless().reset(house, episode_at(other, 1.0, 0.65, 0.0))


def test_invalid_start_is_refused_or_snapped(house: House) -> None:
    bad = episode_at(house, 1.0, 0.1, 0.0)  # 5 cm from the south wall's face
    with pytest.raises(InvalidPoseError, match="hand-1"):
        headless(start_snap_m=0.0).reset(house, bad)
    sim = headless()  # the default snaps 0.25 m
    obs = sim.reset(house, bad)
    assert obs.pose.y_m == pytest.approx(0.25 + RES / 2, abs=RES)
    assert obs.odometry == obs.pose
    assert sim.start_moved_m == pytest.approx(math.hypot(obs.pose.x_m - 1.0, obs.pose.y_m - 0.1))


def test_sampled_episodes_run(house: House) -> None:
    sim = headless(max_steps=20)
    for ep in sample_episodes(house, 3, seed=0):
        obs = sim.reset(house, ep)
        assert obs.distance_to_goal_m >= 1.0
        while not obs.done:
            obs = sim.step(F)
        assert obs.result.steps == 20


# ---- with the MuJoCo renderer ---------------------------------------------------------------


def test_rendered_observations(house: House) -> None:
    cfg = SimulatorConfig(width=80, height=60)
    with Simulator(cfg) as sim:
        obs = sim.reset(house, episode_at(house, 5.0, 0.65, 0.0))  # 2.5 m from the bed, facing it
        assert obs.rgb.shape == (60, 80, 3) and obs.rgb.dtype == np.uint8
        assert obs.depth_m.shape == (60, 80) and obs.depth_m.dtype == np.float32
        assert obs.labels.shape == (60, 80) and obs.labels.dtype == np.uint8
        bed_label = LABEL_OFFSET + goal_index("bed")
        assert (obs.labels == bed_label).mean() > 0.05
        centre_depth = obs.depth_m[40, 40]  # below the horizon, on the bed's face at x = 7.5 m
        assert centre_depth == pytest.approx(2.5, abs=0.1)
        renderer = sim._renderer
        obs = sim.step(F)
        assert obs.depth_m[40, 40] == pytest.approx(2.25, abs=0.1)
        obs = sim.step(L)
        obs = sim.step(L)
        obs = sim.step(L)  # facing north: the wall 0.6 m away fills the view, no bed
        assert not (obs.labels == bed_label).any()
        # Same house: the renderer is kept; another house gets a new one.
        sim.reset(house, episode_at(house, 2.0, 0.65, 0.0))
        assert sim._renderer is renderer
        other = corridor_house("sim-corridor-2")
        sim.reset(other, episode_at(other, 2.0, 0.65, 0.0))
        assert sim._renderer is not renderer


@pytest.mark.shared_data
def test_gibson_floor_episode_with_rendering(data_dir: Path) -> None:
    from lrognav.world.gibson import load_gibson_house

    house = load_gibson_house("Allensville", data_dir / "gibson_semexp_v1.1/train/train_info.pbz2")
    episodes = sample_episodes(house, 4, seed=0)
    seeing = 0
    with Simulator(SimulatorConfig(width=64, height=48, max_steps=12)) as sim:
        for ep in episodes:
            obs = sim.reset(house, ep)
            assert obs.rgb.shape == (48, 64, 3)
            # A start facing a wall closer than 0.5 m sees no valid depth, as in Habitat.
            seeing += bool((obs.depth_m > 0).any())
            moved = 0.0
            while not obs.done:
                obs = sim.step(F if obs.step % 3 else L)
                moved += obs.displacement_m
            assert obs.result.outcome == EpisodeOutcome.STEP_LIMIT
            assert obs.result.path_length_m == pytest.approx(moved)
            assert moved > 0.0
    assert seeing >= len(episodes) - 1
