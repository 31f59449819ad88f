"""The mobile base's velocity limits (Kobuki hardware spec, part B), with no dependencies.

Consumes nothing; produces the two limits. :mod:`lrognav.kobuki.kinematics` clamps the bridge's
set-points to them, and the free-running sim clamps ``cmd/vel`` to them so that its agent can go
no faster than the base it stands in for. They live outside :mod:`lrognav.kobuki` because that
package needs pyserial (the ``kobuki`` extra), which the sim's install does not have.
"""

from __future__ import annotations

import math

# Hardware spec (part B): 0.7 m/s, 180 deg/s.
MAX_LINEAR_MPS = 0.7
MAX_ANGULAR_RADPS = math.pi


def clamp_velocity(
    linear_mps: float,
    angular_radps: float,
    max_linear_mps: float = MAX_LINEAR_MPS,
    max_angular_radps: float = MAX_ANGULAR_RADPS,
) -> tuple[float, float, bool]:
    """(linear, angular) cut to the symmetric limits, and whether anything was cut."""
    lin = min(max(linear_mps, -max_linear_mps), max_linear_mps)
    ang = min(max(angular_radps, -max_angular_radps), max_angular_radps)
    return lin, ang, (lin != linear_mps or ang != angular_radps)
