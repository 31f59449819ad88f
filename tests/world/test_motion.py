"""Habitat-style disc motion: clearance, sliding on hand-made walls, turns, velocities, odometry."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import ndimage

from lrognav.geometry import wrap_angle
from lrognav.messages import DiscreteAction, Pose2D
from lrognav.world.body import DiscFootprint, centre_clearance_m
from lrognav.world.house import House
from lrognav.world.motion import (
    InvalidPoseError,
    KinematicAgent,
    MotionConfig,
    OdometryNoise,
    compose,
    relative,
)

RES = 0.05
R = 0.18


def agent_on(navigable: np.ndarray, config: MotionConfig | None = None, seed: int = 0):
    return KinematicAgent(DiscFootprint(navigable, RES, radius_m=R), config, seed)


def pose(x: float, y: float, yaw_deg: float = 0.0) -> Pose2D:
    return Pose2D(x_m=x, y_m=y, yaw_rad=math.radians(yaw_deg))


@pytest.fixture
def east_wall() -> np.ndarray:
    """A 5 m x 5 m room whose east wall (blocked from x = 3.0 m) is axis-aligned."""
    nav = np.ones((100, 100), bool)
    nav[:, 60:] = False
    return nav


# ---- footprint -------------------------------------------------------------------------------


def test_clearance_is_the_exact_distance_to_blocked_squares(east_wall: np.ndarray) -> None:
    fp = DiscFootprint(east_wall, RES, radius_m=R)
    assert fp.clearance_m(2.9, 2.5) == pytest.approx(0.1)
    assert fp.clearance_m(2.85, 2.5) == pytest.approx(0.15)
    # Grid edges count as blocked: x = 0 is the west edge.
    assert fp.clearance_m(0.1, 2.5) == pytest.approx(0.1)
    assert fp.clearance_m(1.5, 2.5) == fp.horizon_m  # far from everything: saturated
    assert fp.clearance_m(-1.0, 2.5) == 0.0
    assert fp.is_valid(2.82, 2.5) and not fp.is_valid(2.8201, 2.5)


def test_clearance_to_a_corner_is_euclidean() -> None:
    nav = np.ones((40, 40), bool)
    nav[20:, 20:] = False  # blocked quadrant with its corner at (1.0, 1.0)
    fp = DiscFootprint(nav, RES, radius_m=R)
    assert fp.clearance_m(0.9, 0.9) == pytest.approx(math.hypot(0.1, 0.1))
    assert fp.contact_normal(0.9, 0.9) == pytest.approx((-math.sqrt(0.5), -math.sqrt(0.5)))


def test_valid_cells_equal_the_point_rule_at_cell_centres() -> None:
    rng = np.random.default_rng(3)
    nav = np.ones((60, 70), bool)
    for _ in range(12):
        r, c = rng.integers(0, 55), rng.integers(0, 65)
        nav[r : r + rng.integers(1, 6), c : c + rng.integers(1, 6)] = False
    fp = DiscFootprint(nav, RES, origin_x_m=-1.0, origin_y_m=2.0, radius_m=R)
    expect = np.zeros_like(nav)
    for r in range(nav.shape[0]):
        for c in range(nav.shape[1]):
            expect[r, c] = fp.is_valid(-1.0 + (c + 0.5) * RES, 2.0 + (r + 0.5) * RES)
    np.testing.assert_array_equal(fp.valid_cells, expect)


def test_corridor_narrower_than_the_agent_has_no_valid_cell() -> None:
    for width_cells, passable in ((7, False), (8, True)):  # 0.35 m < 0.36 m diameter <= 0.40 m
        nav = np.zeros((40, 40), bool)
        nav[:, 10 : 10 + width_cells] = True
        fp = DiscFootprint(nav, RES, radius_m=R)
        centre_x = (10 + width_cells / 2) * RES
        assert fp.is_valid(centre_x, 1.0) is passable
        # Cell centres never sit on the 0.40 m corridor's centre line: no valid cell either way.
        assert not fp.valid_cells.any()


# ---- discrete motion -------------------------------------------------------------------------


def test_forward_step_in_open_space(east_wall: np.ndarray) -> None:
    agent = agent_on(east_wall)
    agent.reset(pose(1.0, 1.0, 90.0))
    r = agent.step(DiscreteAction.MOVE_FORWARD)
    assert (r.pose.x_m, r.pose.y_m) == pytest.approx((1.0, 1.25))
    assert not r.collided
    assert r.displacement_m == pytest.approx(0.25) == pytest.approx(r.path_length_m)
    assert r.odometry == r.pose


def test_head_on_into_an_axis_aligned_wall_stops_at_contact(east_wall: np.ndarray) -> None:
    agent = agent_on(east_wall)
    agent.reset(pose(2.5, 2.5, 0.0))
    r1 = agent.step(DiscreteAction.MOVE_FORWARD)
    assert r1.pose.x_m == pytest.approx(2.75) and not r1.collided
    r2 = agent.step(DiscreteAction.MOVE_FORWARD)
    assert r2.collided
    assert r2.pose.x_m == pytest.approx(3.0 - R, abs=1e-4)
    assert r2.pose.y_m == pytest.approx(2.5)
    assert r2.displacement_m == pytest.approx(0.07, abs=1e-4)
    r3 = agent.step(DiscreteAction.MOVE_FORWARD)
    assert r3.collided and r3.displacement_m == pytest.approx(0.0, abs=1e-4)


def test_oblique_step_slides_along_an_axis_aligned_wall(east_wall: np.ndarray) -> None:
    agent = agent_on(east_wall)
    agent.reset(pose(3.0 - R, 2.0, 30.0))  # touching the wall, heading 30 deg into it
    r = agent.step(DiscreteAction.MOVE_FORWARD)
    assert r.collided
    # Habitat's navmesh slide: the step's end point projected onto the wall line.
    assert r.pose.x_m == pytest.approx(3.0 - R, abs=1e-4)
    assert r.pose.y_m == pytest.approx(2.0 + 0.25 * math.sin(math.radians(30)), abs=1e-4)
    assert r.pose.yaw_rad == pytest.approx(math.radians(30))


def test_step_slides_along_a_45_degree_wall() -> None:
    rows, cols = np.mgrid[:100, :100]
    nav = (cols + 0.5) + (rows + 0.5) < 120  # free where x + y < 6 m (cell centres)
    agent = agent_on(nav)
    agent.reset(pose(2.0, 3.0, 0.0))
    for _ in range(2):
        agent.step(DiscreteAction.MOVE_FORWARD)
    results = [agent.step(DiscreteAction.MOVE_FORWARD) for _ in range(6)]
    assert results[0].collided
    for a, b in zip(results[1:-1], results[2:], strict=True):
        dx, dy = b.pose.x_m - a.pose.x_m, b.pose.y_m - a.pose.y_m
        assert b.collided
        # Along the wall (1, -1)/sqrt2, close to the ideal 0.25 cos 45 = 0.177 m per step.
        assert math.degrees(math.atan2(dy, dx)) == pytest.approx(-45.0, abs=6.0)
        assert 0.15 < b.displacement_m <= 0.25 * math.cos(math.radians(45)) + 1e-3
        # The staircase's corners lie on x + y = 5.95 m; the disc keeps its radius from them.
        gap = (5.95 - b.pose.x_m - b.pose.y_m) / math.sqrt(2)
        assert R - 0.01 < gap < R + 0.01


def test_concave_corner_wedges_the_agent() -> None:
    nav = np.ones((60, 60), bool)
    nav[40:, :] = False
    nav[:, 40:] = False  # corner at (2.0, 2.0)
    agent = agent_on(nav)
    agent.reset(pose(2.0 - R, 2.0 - R, 45.0))
    r = agent.step(DiscreteAction.MOVE_FORWARD)
    assert r.collided and r.displacement_m == pytest.approx(0.0, abs=1e-4)


def test_agent_cannot_enter_a_corridor_narrower_than_itself() -> None:
    nav = np.zeros((60, 120), bool)
    nav[10:50, 0:40] = True  # west room
    nav[10:50, 80:120] = True  # east room
    nav[27:34, 40:80] = True  # 0.35 m corridor between them
    agent = agent_on(nav)
    agent.reset(pose(1.0, 1.525, 0.0))
    for _ in range(8):
        r = agent.step(DiscreteAction.MOVE_FORWARD)
    assert r.collided
    assert r.pose.x_m < 2.0  # still in the west room, x = 2.0 m is the corridor entrance

    nav[27:34, 40:80] = False
    nav[26:35, 40:80] = True  # 0.45 m: passable
    agent = agent_on(nav)
    agent.reset(pose(1.0, 1.525, 0.0))
    for _ in range(16):
        agent.step(DiscreteAction.MOVE_FORWARD)
    assert agent.pose.x_m > 4.0


def test_turns_are_thirty_degrees_and_never_collide(east_wall: np.ndarray) -> None:
    agent = agent_on(east_wall)
    agent.reset(pose(3.0 - R, 2.0, 0.0))
    r = agent.step(DiscreteAction.TURN_LEFT)
    assert r.pose.yaw_rad == pytest.approx(math.radians(30))
    assert not r.collided and r.displacement_m == 0.0
    r = agent.step(DiscreteAction.TURN_RIGHT)
    r = agent.step(DiscreteAction.TURN_RIGHT)
    assert r.pose.yaw_rad == pytest.approx(math.radians(-30))
    for _ in range(12):
        r = agent.step(DiscreteAction.TURN_LEFT)
    assert r.pose.yaw_rad == pytest.approx(math.radians(-30))
    assert -math.pi <= r.pose.yaw_rad < math.pi
    r = agent.step(DiscreteAction.STOP)
    assert r.pose == agent.pose and r.displacement_m == 0.0


def test_reset_rejects_a_pose_where_the_disc_does_not_fit(east_wall: np.ndarray) -> None:
    agent = agent_on(east_wall)
    with pytest.raises(InvalidPoseError, match="does not fit"):
        agent.reset(pose(2.9, 2.5))
    with pytest.raises(RuntimeError, match="reset"):
        _ = agent.pose


def test_nearest_valid_snaps_within_a_distance(east_wall: np.ndarray) -> None:
    fp = DiscFootprint(east_wall, RES, radius_m=R)
    snapped = fp.nearest_valid(2.9, 2.5, 0.2)
    assert snapped is not None and fp.is_valid(*snapped)
    assert snapped[0] == pytest.approx(2.775)
    assert fp.nearest_valid(4.0, 2.5, 0.2) is None


# ---- continuous motion -----------------------------------------------------------------------


def test_velocity_straight_line_and_turn_in_place(east_wall: np.ndarray) -> None:
    agent = agent_on(east_wall)
    agent.reset(pose(1.0, 1.0, 90.0))
    r = agent.step_velocity(0.5, 0.0, 1.0)
    assert (r.pose.x_m, r.pose.y_m) == pytest.approx((1.0, 1.5))
    assert r.path_length_m == pytest.approx(0.5) and not r.collided
    r = agent.step_velocity(0.0, math.pi / 2, 1.0)
    assert abs(wrap_angle(r.pose.yaw_rad - math.pi)) < 1e-9
    assert r.displacement_m == 0.0


def test_velocity_arc_follows_the_unicycle_model(east_wall: np.ndarray) -> None:
    agent = agent_on(east_wall, MotionConfig(control_period_s=0.05))
    agent.reset(pose(1.5, 1.0, 0.0))
    v, w = 0.4, 0.4  # radius 1 m
    r = agent.step_velocity(v, w, math.pi / w)  # half a circle, including a partial period
    assert (r.pose.x_m, r.pose.y_m) == pytest.approx((1.5, 3.0), abs=2e-3)
    assert abs(wrap_angle(r.pose.yaw_rad - math.pi)) < 1e-9
    assert r.path_length_m == pytest.approx(math.pi, rel=1e-3)
    assert r.displacement_m == pytest.approx(2.0, abs=2e-3)


def test_velocity_into_a_wall_collides_and_slides(east_wall: np.ndarray) -> None:
    agent = agent_on(east_wall)
    agent.reset(pose(2.5, 2.0, 60.0))
    r = agent.step_velocity(0.5, 0.0, 2.0)
    assert r.collided
    assert r.pose.x_m == pytest.approx(3.0 - R, abs=1e-4)
    # Sliding keeps the along-wall component of the whole 1 m: the end point projected.
    assert r.pose.y_m == pytest.approx(2.0 + 1.0 * math.sin(math.radians(60)), abs=1e-3)
    with pytest.raises(ValueError, match="finite"):
        agent.step_velocity(math.nan, 0.0, 1.0)
    with pytest.raises(ValueError, match="duration_s"):
        agent.step_velocity(0.1, 0.0, 0.0)


# ---- odometry --------------------------------------------------------------------------------


def test_compose_and_relative_are_inverse() -> None:
    a = pose(1.0, -2.0, 120.0)
    b = compose(a, 0.3, -0.1, math.radians(-50))
    forward, left, dyaw = relative(a, b)
    assert (forward, left, math.degrees(dyaw)) == pytest.approx((0.3, -0.1, -50.0))


def test_odometry_noise_is_seeded_and_leaves_the_true_pose_alone(east_wall: np.ndarray) -> None:
    noise = OdometryNoise(
        translation_std_per_m=0.1, rotation_std_per_rad=0.1, rotation_std_per_m=0.1
    )
    actions = [1, 1, 2, 1, 3, 3, 1, 1, 2, 1] * 3

    def run(seed: int, cfg: MotionConfig) -> KinematicAgent:
        agent = agent_on(east_wall, cfg, seed=seed)
        agent.reset(pose(1.0, 1.0, 45.0))
        for a in actions:
            agent.step(a)
        return agent

    clean = run(0, MotionConfig())
    a1, a2, b = (run(s, MotionConfig(noise=noise)) for s in (7, 7, 8))
    assert clean.odometry_pose == clean.pose
    assert a1.pose == clean.pose and b.pose == clean.pose
    assert a1.odometry_pose == a2.odometry_pose
    assert a1.odometry_pose != b.odometry_pose
    assert a1.odometry_pose != a1.pose


def test_odometry_noise_scales_with_motion(east_wall: np.ndarray) -> None:
    noise = OdometryNoise(
        translation_std_per_m=0.1, rotation_std_per_rad=0.05, rotation_std_per_m=0.0
    )
    agent = agent_on(east_wall, MotionConfig(noise=noise), seed=1)
    fwd_err, yaw_err_turn, yaw_err_fwd = [], [], []
    for _ in range(1500):
        agent.reset(pose(1.0, 1.0, 0.0))
        r = agent.step(DiscreteAction.MOVE_FORWARD)
        _, _, d = relative(r.pose, r.odometry)
        fwd_err.append(r.odometry.x_m - r.pose.x_m)
        yaw_err_fwd.append(d)
        agent.reset(pose(1.0, 1.0, 0.0))
        r = agent.step(DiscreteAction.TURN_LEFT)
        yaw_err_turn.append(wrap_angle(r.odometry.yaw_rad - r.pose.yaw_rad))
    assert np.std(fwd_err) == pytest.approx(0.1 * 0.25, rel=0.1)
    assert np.std(yaw_err_turn) == pytest.approx(0.05 * math.radians(30), rel=0.1)
    assert np.max(np.abs(yaw_err_fwd)) == 0.0  # no rotation noise from translation here


def test_clearance_follows_what_navigable_means() -> None:
    """Free floor: keep the body radius off it; a Gibson navmesh: stay inside its cells, and
    the body radius off the walls, which a Gibson floor draws that far beyond the navmesh."""
    nav = np.zeros((30, 60), bool)
    nav[13:18, :] = True  # a 0.25 m strip: too narrow for the body, fine for navmesh centres
    kw = dict(
        resolution_m=RES,
        origin_x_m=0.0,
        origin_y_m=0.0,
        navigable=nav,
        room_map=np.full(nav.shape, -1, np.int32),
        rooms=(),
        object_map=np.full(nav.shape, -1, np.int32),
        objects=(),
    )
    floor = House(name="floor", source="procedural", obstacle=~nav, **kw)
    walls_at_edge = House(name="navmesh", source="gibson", obstacle=~nav, **kw)
    far = ndimage.distance_transform_edt(~nav) * RES >= R + RES
    navmesh = House(name="navmesh", source="gibson", obstacle=far, **kw)
    assert centre_clearance_m(floor) == R
    assert centre_clearance_m(navmesh) == RES / 2
    assert not DiscFootprint.for_agent(floor).valid_cells.any()
    assert not DiscFootprint.for_agent(walls_at_edge).valid_cells.any()
    # Off the grid counts as geometry: the strip's last 4 cells are too near its ends.
    np.testing.assert_array_equal(
        DiscFootprint.for_agent(navmesh).valid_cells[:, 4:-4], nav[:, 4:-4]
    )
    agent = KinematicAgent.for_house(navmesh)
    agent.reset(pose(0.5, 0.775, 0.0))
    for _ in range(4):
        assert not agent.step(DiscreteAction.MOVE_FORWARD).collided
    assert agent.pose.x_m == pytest.approx(1.5)
    with pytest.raises(InvalidPoseError):
        KinematicAgent.for_house(floor).reset(pose(0.5, 0.775, 0.0))
    explicit = KinematicAgent.for_house(floor, MotionConfig(clearance_m=0.1))
    explicit.reset(pose(0.5, 0.775, 0.0))
