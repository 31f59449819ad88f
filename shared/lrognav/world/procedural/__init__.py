"""Procedural multi-room houses, deterministic per seed.

Consumes a seed, an optional :class:`ProceduralConfig` and the derived furniture statistics
(:mod:`lrognav.world.furniture_stats`, by default the table shipped in the package). Produces a
:class:`~lrognav.world.house.House` at 5 cm per cell.

How a house is made:
1. A target navigable area is drawn (log-normal around the Gibson training floors, ~46 m2), and a
   room programme is grown to fit it: always a living room, a kitchen, a bathroom and usually a
   bedroom, then optional rooms weighted by how often real floors with a kitchen hold them
   (3D Scene Graph), with per-room floor areas drawn from the same data and scaled to the target.
2. Layout: a public band (living room, dining room, kitchen, ...) and a private band (bedrooms,
   bathrooms, closets, ...) with a corridor between them in most houses of five or more rooms.
   Each band is a row of columns, one room per column or a room with an en-suite bathroom,
   walk-in closet or pantry behind it. Bands of different length give L- and T-shaped houses;
   the whole plan is then rotated/mirrored by one of the eight symmetries of the square.
3. Walls: 10 cm between rooms, 15 cm outside. Doors (0.85-1.0 m) and wider open-plan openings
   are chosen on a spanning tree of the room adjacency graph rooted at the corridor (or living
   room), with costs that make bathrooms and closets leaves, plus a few extra openings.
4. Furniture: per room, the number of instances of each of the 15 Gibson objects is drawn from
   P(k | room) and the boxes from the per-object size quantiles (clamped to physical ranges,
   because the 3D Scene Graph boxes are axis-aligned and noisy). Beds, couches, toilets,
   counters and wardrobes go against walls, dining tables in the middle with chairs around,
   small objects (book, cup, bottle, vase, small plants) on top of tables, counters and shelves
   with ``z_min_m`` at the surface, clocks on walls. Uncategorised support furniture (counters,
   vanities, nightstands, desks, shelves, TV stands, bathtubs, wardrobes) blocks the floor like
   Gibson's unlabelled furniture and is listed in ``house.meta["fixtures"]`` as
   ``[kind, row0, row1, col0, col1, top_m]`` (half-open cell ranges) so a renderer can give it its
   real height. Nothing is placed in front of a door.
5. Connectivity for a 0.18 m agent: every placement is checked on its room (free space eroded by
   the agent radius must stay one piece) and the final house on the whole grid; an attempt that
   fails is regenerated from the next sub-seed, so a seed always yields the same house.

Kitchens always get a sink, an oven and a refrigerator, bathrooms a toilet and a sink, bedrooms a
bed (the annotations miss some of these). The six ObjectNav goal categories are added where the
statistics missed them (``ensure_goal_categories``), in the room category most likely to hold
them.

The steps live in this package's modules: :mod:`.programme` (1), :mod:`.layout` (2, the rooms'
rects), :mod:`.floor_plan` (3, the grid, walls and doors), :mod:`.canvas`, :mod:`.objects` and
:mod:`.furnishing` (4), :mod:`.free_space` and :mod:`.assembly` (5, the house and its retries).
"""

from __future__ import annotations

from lrognav.world.procedural.assembly import GENERATOR, generate_house
from lrognav.world.procedural.config import GenerationError, ProceduralConfig
from lrognav.world.procedural.free_space import (
    agent_components,
    agent_free_space,
    is_connected_for_agent,
)
from lrognav.world.procedural.layout import PUBLIC_ROOMS

__all__ = [
    "GENERATOR",
    "PUBLIC_ROOMS",
    "GenerationError",
    "ProceduralConfig",
    "agent_components",
    "agent_free_space",
    "generate_house",
    "is_connected_for_agent",
]
