"""The virtual camera in process: its odometry anchor, and frames and scores equal to the
simulator's when it is shown the simulator's path through another odometry frame."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from lrognav import messages as m
from lrognav.camera.virtual import OdometryAnchor, VirtualCamera, VirtualCameraConfig
from lrognav.world.episodes import sample_episodes
from lrognav.world.procedural import generate_house
from lrognav.world.simulator import Simulator, SimulatorConfig

A = m.DiscreteAction
W, H = 64, 48

coord = st.floats(-20, 20, allow_nan=False)
angle = st.floats(-math.pi, math.pi, allow_nan=False)


@given(coord, coord, angle, coord, coord, angle, coord, coord, angle)
def test_anchor_is_the_rigid_motion_taking_the_reset_odometry_to_the_start(
    sx, sy, syaw, ox, oy, oyaw, dx, dy, dyaw
):
    start = m.Pose2D(x_m=sx, y_m=sy, yaw_rad=syaw)
    odom0 = m.Pose2D(x_m=ox, y_m=oy, yaw_rad=oyaw)
    anchor = OdometryAnchor(start=start, odom_at_start=odom0)
    at0 = anchor.to_house(odom0)
    assert (at0.x_m, at0.y_m) == pytest.approx((sx, sy), abs=1e-9)
    assert math.remainder(at0.yaw_rad - syaw, 2 * math.pi) == pytest.approx(0.0, abs=1e-9)
    # A motion (dx forward, dy left, dyaw) in the base's own frame is the same motion in the
    # house: distances and turns are kept, only the frame changes.
    moved = m.Pose2D(
        x_m=ox + dx * math.cos(oyaw) - dy * math.sin(oyaw),
        y_m=oy + dx * math.sin(oyaw) + dy * math.cos(oyaw),
        yaw_rad=oyaw + dyaw,
    )
    h = anchor.to_house(moved)
    assert h.x_m == pytest.approx(sx + dx * math.cos(syaw) - dy * math.sin(syaw), abs=1e-6)
    assert h.y_m == pytest.approx(sy + dx * math.sin(syaw) + dy * math.cos(syaw), abs=1e-6)
    assert math.remainder(h.yaw_rad - (syaw + dyaw), 2 * math.pi) == pytest.approx(0.0, abs=1e-9)
    assert -math.pi <= h.yaw_rad < math.pi


def test_frames_and_score_equal_the_simulators_along_the_same_path():
    house = generate_house(1)
    episode = sample_episodes(house, 3, seed=0)[0]
    script = [A.TURN_LEFT, A.MOVE_FORWARD, A.MOVE_FORWARD, A.TURN_RIGHT, A.MOVE_FORWARD] * 3
    sim_cfg = SimulatorConfig(width=W, height=H, max_steps=100)
    cam_cfg = VirtualCameraConfig(width=W, height=H, max_steps=100)
    # The base's odometry frame: it woke up at (7, -3) facing 100 deg.
    odom0 = m.Pose2D(x_m=7.0, y_m=-3.0, yaw_rad=math.radians(100.0))
    start = episode.start
    # The inverse anchor (start -> odom0) turns the simulator's house poses into odometry.
    to_odom = OdometryAnchor(start=odom0, odom_at_start=start)

    with Simulator(sim_cfg) as sim, VirtualCamera(cam_cfg) as cam:
        obs = sim.reset(house, episode)
        frame = cam.reset(house, episode, odom0)
        assert cam.distance_to_goal_m() == pytest.approx(obs.distance_to_goal_m)
        for action in script:
            assert np.array_equal(frame.rgb, obs.rgb)
            assert np.array_equal(frame.depth_m, obs.depth_m)
            assert np.array_equal(frame.labels, obs.labels)
            obs = sim.step(action)
            frame = cam.capture(to_odom.to_house(obs.pose))
            assert (frame.pose.x_m, frame.pose.y_m) == pytest.approx(
                (obs.pose.x_m, obs.pose.y_m), abs=1e-9
            )
            assert frame.step == obs.step and not frame.off_floor
            assert frame.distance_to_goal_m == pytest.approx(obs.distance_to_goal_m)
        assert cam.path_length_m == pytest.approx(sim.path_length_m)
        final = sim.step(A.STOP).result
        result = cam.stop(to_odom.to_house(obs.pose))
    assert final is not None and cam.done and not cam.running
    assert result.steps == final.steps == len(script) + 1
    assert result.outcome == final.outcome
    assert (result.success, result.spl, result.dts_m, result.path_length_m) == pytest.approx(
        (final.success, final.spl, final.dts_m, final.path_length_m)
    )


def test_the_step_limit_ends_the_episode_and_stop_after_the_end_is_refused():
    house = generate_house(0)
    episode = sample_episodes(house, 1, seed=0)[0]
    odom = m.Pose2D(x_m=0.0, y_m=0.0, yaw_rad=0.0)
    with VirtualCamera(VirtualCameraConfig(width=W, height=H, max_steps=3)) as cam:
        cam.reset(house, episode, odom)
        for _ in range(3):
            cam.capture(odom)
        assert cam.done and cam.result().outcome == m.EpisodeOutcome.STEP_LIMIT
        with pytest.raises(RuntimeError, match="over"):
            cam.stop(odom)


def test_a_pose_inside_a_wall_is_flagged_not_corrected():
    house = generate_house(0)
    episode = sample_episodes(house, 1, seed=0)[0]
    odom = m.Pose2D(x_m=0.0, y_m=0.0, yaw_rad=0.0)
    with VirtualCamera(VirtualCameraConfig(width=W, height=H)) as cam:
        cam.reset(house, episode, odom)
        far = m.Pose2D(x_m=100.0, y_m=0.0, yaw_rad=0.0)  # 100 m ahead: out of the house
        frame = cam.capture(far)
        assert frame.off_floor and cam.off_floor_frames == 1
        assert frame.pose == cam.house_pose(far)


@pytest.mark.shared_data
def test_a_gibson_floor_renders_at_the_odometry_pose(data_dir: Path):
    from lrognav.world.gibson import load_gibson_house

    house = load_gibson_house("Allensville", data_dir / "gibson_semexp_v1.1/train/train_info.pbz2")
    episode = sample_episodes(house, 1, seed=0)[0]
    odom = m.Pose2D(x_m=0.0, y_m=0.0, yaw_rad=0.0)
    with VirtualCamera(VirtualCameraConfig(width=W, height=H)) as cam:
        frame = cam.reset(house, episode, odom)
        assert frame.rgb.shape == (H, W, 3) and math.isfinite(frame.distance_to_goal_m)
        frame = cam.capture(m.Pose2D(x_m=0.0, y_m=0.0, yaw_rad=math.pi / 2))
        assert frame.pose.yaw_rad == pytest.approx(
            math.remainder(episode.start.yaw_rad + math.pi / 2, 2 * math.pi)
        )


def test_a_resumed_episode_scores_and_renders_as_the_uninterrupted_one():
    """A camera in a new process takes the episode up from the reset's odometry and the steps'
    poses: without rendering them it holds the same score, and its next frame is the one the
    first camera renders there (one of the poses is off the floor: that count is kept too)."""
    house = generate_house(1)
    episode = sample_episodes(house, 3, seed=0)[0]
    cfg = VirtualCameraConfig(width=W, height=H, max_steps=100)
    odom0 = m.Pose2D(x_m=7.0, y_m=-3.0, yaw_rad=math.radians(100.0))
    poses = [
        m.Pose2D(x_m=7.0 + 0.05 * i * math.cos(0.3 * i), y_m=-3.0 + 0.04 * i, yaw_rad=0.2 * i)
        for i in range(1, 12)
    ]
    poses.insert(5, m.Pose2D(x_m=107.0, y_m=-3.0, yaw_rad=0.0))  # 100 m away: off the floor
    nxt = m.Pose2D(x_m=7.3, y_m=-2.6, yaw_rad=1.0)
    with VirtualCamera(cfg) as first, VirtualCamera(cfg) as second:
        first.reset(house, episode, odom0)
        for odom in poses:
            first.capture(odom)
        second.resume(house, episode, odom0, [(p, False) for p in poses])
        assert second.progress() == first.progress()
        assert (second.steps, second.off_floor_frames) == (first.steps, first.off_floor_frames)
        assert first.off_floor_frames >= 1  # the far pose at least
        a, b = first.capture(nxt), second.capture(nxt)
        assert np.array_equal(a.rgb, b.rgb) and np.array_equal(a.depth_m, b.depth_m)
        assert (a.pose, a.step, a.distance_to_goal_m) == (b.pose, b.step, b.distance_to_goal_m)
        assert second.path_length_m == first.path_length_m
        stopped = first.stop(nxt)
        # A STOP in the steps ends the resumed episode with the same result; later steps are
        # ignored (a journal line written after the end changes nothing).
        with VirtualCamera(cfg) as third:
            steps = [(p, False) for p in poses] + [(nxt, False), (nxt, True), (odom0, False)]
            third.resume(house, episode, odom0, steps)
            assert third.done and third.result() == stopped
