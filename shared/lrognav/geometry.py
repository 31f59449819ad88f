"""Plane geometry every layer shares: angles.

Consumes angles in radians; produces them wrapped to one turn. The motion model, the Kobuki
odometry, the velocity controller and the virtual camera's odometry anchor all wrap with this
one function, so a heading means the same number everywhere.
"""

from __future__ import annotations

import math


def wrap_angle(angle_rad: float) -> float:
    """The same angle in [-pi, pi)."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi
