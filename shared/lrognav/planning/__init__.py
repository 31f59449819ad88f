"""Planning (no Zenoh): Fast-Marching local planner, frontiers, long-term goal policies.

Consumes the online semantic map (``ONLINE_MAP_CHANNELS``: obstacle, explored, locations,
objects) and the agent's pose in map cells; produces discrete actions or body velocities
(:mod:`~lrognav.planning.fmm_planner`, :mod:`~lrognav.planning.velocity`), frontier masks and
geodesic fields (:mod:`~lrognav.planning.frontiers`, :mod:`~lrognav.planning.geodesic`) and
long-term goals (:mod:`~lrognav.planning.policies`). Pure numpy / scikit-fmm / OpenCV.
"""

from lrognav.planning.fmm_planner import (
    FieldSource,
    LocalPlanner,
    MotionOutcome,
    PlannerConfig,
    PlanStatus,
    PlanStep,
    dilate,
    disk,
    traversible_map,
)
from lrognav.planning.frontiers import (
    FrontierChoice,
    FrontierClusters,
    agent_distance_field,
    free_cells,
    frontier_clusters,
    frontier_mask,
    nearest_reachable_frontier,
    reach_distances,
)
from lrognav.planning.geodesic import DistanceField, connected_to_sources, geodesic_field
from lrognav.planning.policies import (
    FrontierPolicy,
    FrontierPolicyConfig,
    MapPolicy,
    RandomPolicy,
    RandomPolicyConfig,
    random_reachable_cell,
    target_cells,
)
from lrognav.planning.velocity import Twist, VelocityConfig, VelocityController, velocity_command

__all__ = [
    "DistanceField",
    "FieldSource",
    "FrontierChoice",
    "FrontierClusters",
    "FrontierPolicy",
    "FrontierPolicyConfig",
    "MapPolicy",
    "LocalPlanner",
    "MotionOutcome",
    "PlanStatus",
    "PlanStep",
    "PlannerConfig",
    "RandomPolicy",
    "RandomPolicyConfig",
    "Twist",
    "VelocityConfig",
    "VelocityController",
    "agent_distance_field",
    "connected_to_sources",
    "dilate",
    "disk",
    "free_cells",
    "frontier_clusters",
    "frontier_mask",
    "geodesic_field",
    "nearest_reachable_frontier",
    "random_reachable_cell",
    "reach_distances",
    "target_cells",
    "traversible_map",
    "velocity_command",
]
