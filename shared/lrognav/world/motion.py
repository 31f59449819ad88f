"""Habitat-style kinematic motion of a disc agent on a house's navigable grid.

Consumes a navigable grid (``House.navigable`` or any bool grid with its placement), discrete
actions (:class:`lrognav.messages.DiscreteAction`) or body velocity commands; produces the true
pose, an odometry pose (optionally noisy, seeded) and per-step collision reports.

Geometry. The agent is a disc of ``radius_m`` (0.18 m, lrog_spec 2.3). A position is *valid* when
a disc of the house's *clearance* radius lies inside the union of navigable cell squares, i.e.
the exact Euclidean distance from the centre to the nearest non-navigable cell square (cells
outside the grid count as non-navigable) is at least that radius.
:attr:`DiscFootprint.valid_cells` is the same rule at cell centres: the navigable grid eroded by
the disc, with a structuring element built from exact point-to-square distances.

The clearance radius depends on what ``navigable`` means (:func:`centre_clearance_m`): on
procedural houses it is free floor, so the clearance is the body radius. On Gibson floors it is
Habitat's navmesh, which already holds agent *centre* positions (built with the body radius
kept off obstacles), sampled and dilated by disk(2); eroding it again by 0.18 m drops 19-36 % of
the navmesh samples and cuts 16 of the 25 training floors into pieces (the largest keeps 37-89 %
of the area; measured on train_info.pbz2), so there the centre only has to stay half a cell
inside navigable cells, which keeps every navigable cell, and so the connectivity, on all 25.
The body's radius is kept from what is drawn instead (:class:`lrognav.world.body.BodyFootprint`,
the agent's footprint by default): Gibson walls are drawn the radius beyond the navigable map.

Collision and sliding (the rule, mimicking Habitat's navmesh ``try_step`` with sliding on):
a translation is cut into sub-steps no longer than ``substep_m``. A valid sub-step is taken.
A blocked one is shortened by bisection to the contact; the rest of it is projected onto the
tangent of the contact (the component along the normal that points from the nearest blocked
point to the agent is removed when it points into the obstacle) and taken if valid; failing
that, its two axis components are tried, the larger first. Against a straight wall the agent
therefore ends where Habitat's would: at the end point projected onto the wall line. Any blocked
sub-step marks the step as collided. Turning never collides (the disc is rotation-invariant).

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
from scipy import ndimage

from lrognav.geometry import wrap_angle
from lrognav.messages import DiscreteAction, Pose2D
from lrognav.world.house import House

AGENT_RADIUS_M = 0.18
FORWARD_STEP_M = 0.25
TURN_ANGLE_RAD = math.radians(30.0)

# Bisection depth when shortening a blocked sub-step: 2**-10 of 2 cm is 0.02 mm.
_BISECTION_STEPS = 10
# Validity is compared with this slack so that sliding exactly along a wall at contact distance
# is not refused by round-off.
_VALID_EPS_M = 1e-9
# Re-projections of a blocked sub-step's remainder: enough to follow a staircase (45 deg) wall.
_MAX_SLIDES = 4


class InvalidPoseError(ValueError):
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


def centre_clearance_m(house: House, radius_m: float = AGENT_RADIUS_M) -> float:
    """How far the agent's centre must stay from ``house``'s non-navigable cells.

    ``radius_m`` for free-floor grids (procedural houses); half a cell for Gibson floors, whose
    navigable grid is already the set of centre positions (see the module docstring).
    """
    if house.source == "gibson":
        return 0.5 * house.resolution_m
    return radius_m


class DiscFootprint:
    """Where a disc of ``radius_m`` fits on a navigable grid; exact clearance queries.

    ``navigable[row, col]`` covers the square ``x in [origin_x_m + col*res, +res)``,
    ``y in [origin_y_m + row*res, +res)`` (the House convention: rows grow with +y).
    """

    def __init__(
        self,
        navigable: np.ndarray,
        resolution_m: float,
        origin_x_m: float = 0.0,
        origin_y_m: float = 0.0,
        radius_m: float = AGENT_RADIUS_M,
    ) -> None:
        navigable = np.asarray(navigable)
        if navigable.ndim != 2 or navigable.dtype != bool:
            raise ValueError(
                f"navigable must be a 2-D bool grid, got {navigable.dtype} {navigable.shape}"
            )
        if resolution_m <= 0 or radius_m <= 0:
            raise ValueError(
                f"resolution_m and radius_m must be positive, got {resolution_m}, {radius_m}"
            )
        self.resolution_m = float(resolution_m)
        self.origin_x_m = float(origin_x_m)
        self.origin_y_m = float(origin_y_m)
        self.radius_m = float(radius_m)
        self.shape: tuple[int, int] = navigable.shape  # type: ignore[assignment]
        # Cells farther than k cells (Chebyshev) cannot touch the disc: k * res >= radius + res.
        self._k = int(math.ceil(self.radius_m / self.resolution_m)) + 1
        k = self._k
        self._blocked = np.pad(~navigable, k, constant_values=True)
        window = np.ones((2 * k + 1, 2 * k + 1), bool)
        # Cells whose whole (2k+1)^2 window is navigable: clearance >= k cells from any point
        # inside them, so queries there skip the exact window scan.
        self._far = ndimage.binary_erosion(navigable, window, border_value=0)
        offs = np.arange(-k, k + 1, dtype=float)
        gap = np.maximum(np.abs(offs) - 0.5, 0.0)
        centre_to_square = np.hypot(gap[:, None], gap[None, :]) * self.resolution_m
        touching = centre_to_square < self.radius_m - _VALID_EPS_M
        self.valid_cells: np.ndarray = ndimage.binary_erosion(navigable, touching, border_value=0)
        self.valid_cells.setflags(write=False)

    @classmethod
    def from_house(cls, house: House, radius_m: float = AGENT_RADIUS_M) -> DiscFootprint:
        """The footprint of a disc of exactly ``radius_m`` on ``house.navigable``."""
        return cls(
            house.navigable, house.resolution_m, house.origin_x_m, house.origin_y_m, radius_m
        )

    @classmethod
    def for_agent(
        cls, house: House, radius_m: float = AGENT_RADIUS_M, clearance_m: float | None = None
    ) -> DiscFootprint:
        """The agent's footprint.

        ``clearance_m`` None: the body (:class:`lrognav.world.body.BodyFootprint`): ``radius_m``
        from all rendered geometry and :func:`centre_clearance_m` inside the navigable grid.
        Given: the navigable grid eroded by ``clearance_m`` alone (the rule before the body).
        """
        if clearance_m is None:
            from lrognav.world.body import BodyFootprint

            return BodyFootprint.for_house(house, radius_m)
        return cls.from_house(house, clearance_m)

    @property
    def horizon_m(self) -> float:
        """Clearances at or beyond this are reported as exactly this (a lower bound)."""
        return self._k * self.resolution_m

    def _nearest_blocked(self, x_m: float, y_m: float) -> tuple[float, float, float]:
        """(clearance_m, nearest blocked x, y); clearance saturates at ``horizon_m``."""
        u = (x_m - self.origin_x_m) / self.resolution_m
        v = (y_m - self.origin_y_m) / self.resolution_m
        col, row = math.floor(u), math.floor(v)
        h, w = self.shape
        if not (0 <= row < h and 0 <= col < w):
            return 0.0, x_m, y_m
        if self._far[row, col]:
            return self.horizon_m, math.nan, math.nan
        k = self._k
        # Padded index of cell (row, col) is (row + k, col + k); the window spans +-k around it.
        win = self._blocked[row : row + 2 * k + 1, col : col + 2 * k + 1]
        rr, cc = np.nonzero(win)
        if rr.size == 0:
            return self.horizon_m, math.nan, math.nan
        c0 = cc + (col - k)
        r0 = rr + (row - k)
        qx = np.clip(u, c0, c0 + 1)
        qy = np.clip(v, r0, r0 + 1)
        d = np.hypot(qx - u, qy - v)
        i = int(np.argmin(d))
        clearance = min(float(d[i]) * self.resolution_m, self.horizon_m)
        return (
            clearance,
            self.origin_x_m + float(qx[i]) * self.resolution_m,
            self.origin_y_m + float(qy[i]) * self.resolution_m,
        )

    def clearance_m(self, x_m: float, y_m: float) -> float:
        """Distance from a point to the nearest non-navigable cell square (0 off the grid).

        Exact below ``horizon_m`` (radius plus one cell), ``horizon_m`` beyond.
        """
        return self._nearest_blocked(x_m, y_m)[0]

    def is_valid(self, x_m: float, y_m: float) -> bool:
        """Whether the disc centred at (x, y) lies in navigable cells."""
        return self.clearance_m(x_m, y_m) >= self.radius_m - _VALID_EPS_M

    def contact_normal(self, x_m: float, y_m: float) -> tuple[float, float] | None:
        """Unit vector from the nearest blocked point to (x, y); None when nothing is near."""
        d, qx, qy = self._nearest_blocked(x_m, y_m)
        if math.isnan(qx) or d <= 0.0:
            return None
        return (x_m - qx) / d, (y_m - qy) / d

    def nearest_valid(
        self, x_m: float, y_m: float, max_distance_m: float
    ) -> tuple[float, float] | None:
        """The valid cell centre nearest to (x, y) within ``max_distance_m``, if any."""
        if self.is_valid(x_m, y_m):
            return x_m, y_m
        rows, cols = np.nonzero(self.valid_cells)
        if rows.size == 0:
            return None
        cx = self.origin_x_m + (cols + 0.5) * self.resolution_m
        cy = self.origin_y_m + (rows + 0.5) * self.resolution_m
        d = np.hypot(cx - x_m, cy - y_m)
        i = int(np.argmin(d))
        if d[i] > max_distance_m:
            return None
        return float(cx[i]), float(cy[i])

    # ---- translation with sliding -------------------------------------------------------------
    def _advance(self, x: float, y: float, dx: float, dy: float) -> tuple[float, float, bool]:
        """Take as much of (dx, dy) as fits: (x, y, whether all of it fitted)."""
        if self.is_valid(x + dx, y + dy):
            return x + dx, y + dy, True
        lo, hi = 0.0, 1.0
        for _ in range(_BISECTION_STEPS):
            mid = 0.5 * (lo + hi)
            if self.is_valid(x + mid * dx, y + mid * dy):
                lo = mid
            else:
                hi = mid
        return x + lo * dx, y + lo * dy, False

    def _slide(self, x: float, y: float, rx: float, ry: float) -> tuple[float, float]:
        """From a contact at (x, y), take what fits of the blocked remainder (rx, ry)."""
        for _ in range(_MAX_SLIDES):
            if math.hypot(rx, ry) < 1e-12:
                break
            candidates: list[tuple[float, float]] = []
            normal = self.contact_normal(x, y)
            if normal is not None:
                into = rx * normal[0] + ry * normal[1]
                if into < 0.0:
                    candidates.append((rx - into * normal[0], ry - into * normal[1]))
            axes = [(rx, 0.0), (0.0, ry)]
            if abs(ry) > abs(rx):
                axes.reverse()
            candidates.extend(a for a in axes if a != (0.0, 0.0))
            for cx, cy in candidates:
                x2, y2, free = self._advance(x, y, cx, cy)
                if (x2, y2) == (x, y):
                    continue
                taken = math.hypot(x2 - x, y2 - y) / math.hypot(cx, cy)
                x, y = x2, y2
                if free:
                    return x, y
                rx, ry = (1.0 - taken) * cx, (1.0 - taken) * cy
                break
            else:
                break
        return x, y

    def translate(
        self, x_m: float, y_m: float, dx_m: float, dy_m: float, substep_m: float = 0.02
    ) -> tuple[float, float, bool]:
        """Move a valid disc by (dx, dy) with sliding; returns (x, y, collided)."""
        length = math.hypot(dx_m, dy_m)
        if length == 0.0:
            return x_m, y_m, False
        n = max(1, math.ceil(length / substep_m))
        sx, sy = dx_m / n, dy_m / n
        x, y = x_m, y_m
        collided = False
        for _ in range(n):
            x1, y1, free = self._advance(x, y, sx, sy)
            if free:
                x, y = x1, y1
                continue
            collided = True
            taken = math.hypot(x1 - x, y1 - y) / math.hypot(sx, sy)
            x2, y2 = self._slide(x1, y1, (1.0 - taken) * sx, (1.0 - taken) * sy)
            if (x2, y2) == (x, y):
                # Wedged: later sub-steps point the same way and would be refused too.
                break
            x, y = x2, y2
        return x, y, collided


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
    :func:`centre_clearance_m` for the house (used by :meth:`KinematicAgent.for_house`).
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
    :func:`centre_clearance_m`); ``config`` the step sizes, control period and odometry noise.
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
