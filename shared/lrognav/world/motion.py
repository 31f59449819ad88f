"""Habitat-style kinematic motion of a disc agent on a house's navigable grid.

Consumes a navigable grid (``House.navigable`` or any bool grid with its placement), discrete
actions (:class:`lrognav.messages.DiscreteAction`) or body velocity commands; produces the true
pose, an odometry pose (optionally noisy, seeded) and per-step collision reports.

The disc's geometry (where it fits, exact clearances, how a blocked translation slides along a
wall, mimicking Habitat's navmesh ``try_step`` with sliding on) is the footprint's:
:class:`lrognav.world.body.DiscFootprint` and the agent's
:class:`lrognav.world.body.BodyFootprint`. Turning never collides (the disc is rotation-invariant).

Continuous mode integrates (linear_mps, angular_radps) with the midpoint heading per control
period ``control_period_s`` and the same collision handling.

Odometry noise (off by default): each motion's true body-frame increment (forward, left, yaw)
gets zero-mean Gaussian noise, std ``translation_std_per_m`` x distance on both translation
components and ``rotation_std_per_rad`` x |turn| + ``rotation_std_per_m`` x distance on the yaw
(the odometry motion model of Thrun et al., Probabilistic Robotics 5.4), integrated into an
odometry pose that drifts from the true pose. The true pose is never perturbed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from lrognav.errors import LrognavError
from lrognav.geometry import wrap_angle
from lrognav.messages import DiscreteAction, Pose2D
from lrognav.world.body import AGENT_RADIUS_M, DiscFootprint
from lrognav.world.house import House

FORWARD_STEP_M = 0.25
TURN_ANGLE_RAD = math.radians(30.0)


class InvalidPoseError(LrognavError, ValueError):
    """A pose where the agent's disc does not fit on the navigable grid."""


def compose(pose: Pose2D, forward_m: float, left_m: float, dyaw_rad: float) -> Pose2D:
    """``pose`` moved by a body-frame increment (forward along its heading, left of it, turn)."""
    c, s = math.cos(pose.yaw_rad), math.sin(pose.yaw_rad)
    return Pose2D(
        x_m=pose.x_m + c * forward_m - s * left_m,
        y_m=pose.y_m + s * forward_m + c * left_m,
        yaw_rad=wrap_angle(pose.yaw_rad + dyaw_rad),
    )


def relative(start: Pose2D, end: Pose2D) -> tuple[float, float, float]:
    """Body-frame increment (forward_m, left_m, dyaw_rad) that takes ``start`` to ``end``."""
    dx, dy = end.x_m - start.x_m, end.y_m - start.y_m
    c, s = math.cos(start.yaw_rad), math.sin(start.yaw_rad)
    return c * dx + s * dy, -s * dx + c * dy, wrap_angle(end.yaw_rad - start.yaw_rad)


@dataclass(frozen=True)
class OdometryNoise:
    """Gaussian odometry noise, proportional to motion; all zero means exact odometry."""

    translation_std_per_m: float = 0.0
    rotation_std_per_rad: float = 0.0
    rotation_std_per_m: float = 0.0

    def __post_init__(self) -> None:
        for name in ("translation_std_per_m", "rotation_std_per_rad", "rotation_std_per_m"):
            if getattr(self, name) < 0:
                raise ValueError(f"OdometryNoise.{name} must be >= 0")

    @property
    def enabled(self) -> bool:
        return (
            self.translation_std_per_m > 0
            or self.rotation_std_per_rad > 0
            or self.rotation_std_per_m > 0
        )


@dataclass(frozen=True)
class MotionConfig:
    """Habitat ObjectNav motion (lrog_spec 2.3) plus the continuous-mode control period.

    ``clearance_m``: how far the centre keeps from non-navigable cells; None picks
    :func:`~lrognav.world.body.centre_clearance_m` for the house (used by
    :meth:`KinematicAgent.for_house`).
    """

    radius_m: float = AGENT_RADIUS_M
    clearance_m: float | None = None
    forward_step_m: float = FORWARD_STEP_M
    turn_angle_rad: float = TURN_ANGLE_RAD
    substep_m: float = 0.02
    control_period_s: float = 0.05
    noise: OdometryNoise = OdometryNoise()

    def __post_init__(self) -> None:
        for name in ("radius_m", "forward_step_m", "turn_angle_rad", "substep_m"):
            if getattr(self, name) <= 0:
                raise ValueError(f"MotionConfig.{name} must be positive")
        if self.control_period_s <= 0:
            raise ValueError("MotionConfig.control_period_s must be positive")
        if self.clearance_m is not None and self.clearance_m <= 0:
            raise ValueError("MotionConfig.clearance_m must be positive (or None)")


@dataclass(frozen=True)
class MotionResult:
    """What one action or velocity command did.

    ``displacement_m`` is the straight-line distance from start to end; ``path_length_m`` sums
    it per control period (equal for a discrete step), which is what SemExp's path length adds.
    """

    pose: Pose2D
    odometry: Pose2D
    collided: bool
    displacement_m: float
    path_length_m: float


class KinematicAgent:
    """A disc agent that moves like Habitat's: discrete actions or integrated velocities.

    ``footprint`` decides where the centre may go (its radius is the clearance, see
    :func:`~lrognav.world.body.centre_clearance_m`); ``config`` the step sizes, control period
    and odometry noise.
    """

    def __init__(
        self, footprint: DiscFootprint, config: MotionConfig | None = None, seed: int = 0
    ) -> None:
        self.config = config or MotionConfig()
        self.footprint = footprint
        self._rng = np.random.default_rng(seed)
        self._pose: Pose2D | None = None
        self._odom: Pose2D | None = None

    @classmethod
    def for_house(
        cls, house: House, config: MotionConfig | None = None, seed: int = 0
    ) -> KinematicAgent:
        config = config or MotionConfig()
        footprint = DiscFootprint.for_agent(house, config.radius_m, config.clearance_m)
        return cls(footprint, config, seed)

    @property
    def pose(self) -> Pose2D:
        """The true pose."""
        if self._pose is None:
            raise RuntimeError("agent has no pose yet; call reset() first")
        return self._pose

    @property
    def odometry_pose(self) -> Pose2D:
        """The pose integrated from (possibly noisy) odometry; equals the start pose at reset."""
        if self._odom is None:
            raise RuntimeError("agent has no pose yet; call reset() first")
        return self._odom

    def reset(self, pose: Pose2D, seed: int | None = None) -> None:
        """Place the agent; raises :class:`InvalidPoseError` where its disc does not fit."""
        if not self.footprint.is_valid(pose.x_m, pose.y_m):
            clearance = self.footprint.clearance_m(pose.x_m, pose.y_m)
            raise InvalidPoseError(
                f"start ({pose.x_m:.3f}, {pose.y_m:.3f}) m: the agent does not fit there "
                f"({clearance:.3f} m from non-navigable cells, needs {self.footprint.radius_m} m)"
            )
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        pose = Pose2D(x_m=pose.x_m, y_m=pose.y_m, yaw_rad=wrap_angle(pose.yaw_rad))
        self._pose = pose
        self._odom = pose

    def step(self, action: DiscreteAction | int) -> MotionResult:
        """Apply one discrete action (STOP does not move)."""
        action = DiscreteAction(action)
        start = self.pose
        if action == DiscreteAction.MOVE_FORWARD:
            d = self.config.forward_step_m
            x, y, collided = self.footprint.translate(
                start.x_m,
                start.y_m,
                d * math.cos(start.yaw_rad),
                d * math.sin(start.yaw_rad),
                self.config.substep_m,
            )
            end = Pose2D(x_m=x, y_m=y, yaw_rad=start.yaw_rad)
        elif action in (DiscreteAction.TURN_LEFT, DiscreteAction.TURN_RIGHT):
            sign = 1.0 if action == DiscreteAction.TURN_LEFT else -1.0
            end = Pose2D(
                x_m=start.x_m,
                y_m=start.y_m,
                yaw_rad=wrap_angle(start.yaw_rad + sign * self.config.turn_angle_rad),
            )
            collided = False
        else:
            end, collided = start, False
        moved = math.hypot(end.x_m - start.x_m, end.y_m - start.y_m)
        return self._commit(start, end, collided, moved)

    def step_velocity(
        self, linear_mps: float, angular_radps: float, duration_s: float
    ) -> MotionResult:
        """Hold a body velocity for ``duration_s``, integrated per control period."""
        if not (math.isfinite(linear_mps) and math.isfinite(angular_radps)):
            raise ValueError(f"velocity must be finite, got ({linear_mps}, {angular_radps})")
        if not duration_s > 0:
            raise ValueError(f"duration_s must be positive, got {duration_s}")
        start = self.pose
        period = self.config.control_period_s
        n_full = int(duration_s / period + 1e-9)
        periods = [period] * n_full
        rest = duration_s - n_full * period
        if rest > 1e-9:
            periods.append(rest)
        x, y, yaw = start.x_m, start.y_m, start.yaw_rad
        collided = False
        path = 0.0
        for h in periods:
            heading = yaw + 0.5 * angular_radps * h
            d = linear_mps * h
            if d != 0.0:
                x1, y1, hit = self.footprint.translate(
                    x, y, d * math.cos(heading), d * math.sin(heading), self.config.substep_m
                )
                path += math.hypot(x1 - x, y1 - y)
                x, y, collided = x1, y1, collided or hit
            yaw = wrap_angle(yaw + angular_radps * h)
        end = Pose2D(x_m=x, y_m=y, yaw_rad=yaw)
        return self._commit(start, end, collided, path)

    def _commit(
        self, start: Pose2D, end: Pose2D, collided: bool, path_length_m: float
    ) -> MotionResult:
        noise = self.config.noise
        if noise.enabled:
            forward, left, dyaw = relative(start, end)
            dist = math.hypot(forward, left)
            t_std = noise.translation_std_per_m * dist
            r_std = noise.rotation_std_per_rad * abs(dyaw) + noise.rotation_std_per_m * dist
            e = self._rng.standard_normal(3)
            forward += t_std * e[0]
            left += t_std * e[1]
            dyaw += r_std * e[2]
            self._odom = compose(self.odometry_pose, forward, left, dyaw)
        else:
            # Exact odometry stays bit-identical to the true pose (no compose round-off).
            self._odom = end
        self._pose = end
        return MotionResult(
            pose=end,
            odometry=self._odom,
            collided=collided,
            displacement_m=math.hypot(end.x_m - start.x_m, end.y_m - start.y_m),
            path_length_m=path_length_m,
        )
