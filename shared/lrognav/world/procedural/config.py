"""The generator's knobs (:class:`ProceduralConfig`) and its one error."""

from __future__ import annotations

from dataclasses import dataclass

from lrognav.errors import LrognavError
from lrognav.world.body import AGENT_RADIUS_M


@dataclass(frozen=True)
class ProceduralConfig:
    """Knobs of the generator; the defaults give Gibson-like single-floor houses."""

    resolution_m: float = 0.05
    median_navigable_m2: float = 46.0
    sigma_log_navigable: float = 0.4
    min_navigable_m2: float = 20.0
    max_navigable_m2: float = 150.0
    min_rooms: int = 3
    max_rooms: int = 12
    interior_wall_m: float = 0.10
    exterior_wall_m: float = 0.15
    door_width_m: tuple[float, float] = (0.85, 1.0)
    outside_margin_m: float = 0.5
    agent_radius_m: float = AGENT_RADIUS_M
    wall_height_m: float = 2.5
    ensure_goal_categories: bool = True
    # Room/object pairs rarer than this in the 3D Scene Graph are mostly annotation noise or
    # unusual homes (a refrigerator in a bathroom, a bed in a living room) and are not sampled.
    min_presence: float = 0.08
    furniture: bool = True
    max_attempts: int = 30

    def __post_init__(self) -> None:
        if not 0 < self.min_navigable_m2 < self.median_navigable_m2 < self.max_navigable_m2:
            raise ValueError("need 0 < min_navigable_m2 < median_navigable_m2 < max_navigable_m2")
        if not 2 <= self.min_rooms <= self.max_rooms:
            raise ValueError("need 2 <= min_rooms <= max_rooms")
        if self.door_width_m[0] < 2 * self.agent_radius_m + 0.3:
            raise ValueError(
                f"doors of {self.door_width_m[0]} m are too narrow for a "
                f"{self.agent_radius_m} m-radius agent"
            )


class GenerationError(LrognavError, RuntimeError):
    """No valid house came out of ``max_attempts`` sub-seeds (a config that cannot be met)."""
