"""The room programme: which rooms a house of a given gross area holds, and their areas.

Consumes a generator, the furniture statistics (room presence on floors with a kitchen, room
areas) and the gross area; produces one :class:`Spec` per room, areas scaled to the target.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lrognav.world.furniture_stats import FurnitureStats
from lrognav.world.procedural.config import ProceduralConfig

# Optional rooms: the most of each a procedural house holds.
_OPTIONAL_CAPS = {
    "bedroom": 4,
    "bathroom": 2,
    "dining_room": 1,
    "home_office": 1,
    "closet": 2,
    "utility_room": 1,
    "childs_room": 1,
    "storage_room": 1,
    "lobby": 1,
    "pantry_room": 1,
    "television_room": 1,
    "playroom": 1,
    "exercise_room": 1,
    "empty_room": 1,
    "garage": 1,
}
# Real upper floors hold the bedrooms, so a one-floor house needs more of them than the
# kitchen-floor statistics say.
_OPTIONAL_BOOST = {"bedroom": 3.0, "bathroom": 0.6, "childs_room": 2.0}


@dataclass
class Spec:
    category: str
    area_m2: float
    rid: int = -1
    host: int = -2  # rid of the room this one is stacked behind (en-suite), if any


def sample_programme(
    rng: np.random.Generator, stats: FurnitureStats, gross_m2: float, cfg: ProceduralConfig
) -> list[Spec]:
    mandatory = ["living_room", "kitchen", "bathroom", "bedroom"]
    if gross_m2 < 40 and rng.random() < 0.5:
        mandatory.remove("bedroom" if rng.random() < 0.6 else "living_room")  # studio flats
    specs = [Spec(c, stats.sample_room_area_m2(rng, c)) for c in mandatory]
    counts = {c: 1 for c in mandatory}
    weights = {
        c: stats.room_presence_with_kitchen(c) * _OPTIONAL_BOOST.get(c, 1.0) for c in _OPTIONAL_CAPS
    }
    # One room slot stays free for the corridor the layout may add.
    while len(specs) < cfg.max_rooms - 1:
        total = sum(s.area_m2 for s in specs)
        options = [
            c
            for c, cap in _OPTIONAL_CAPS.items()
            if counts.get(c, 0) < cap
            and not (c == "bathroom" and counts.get("bathroom", 0) > counts.get("bedroom", 0))
            and not (c == "pantry_room" and "kitchen" not in counts)
        ]
        if not options:
            break
        w = np.array([weights[c] / (1 + counts.get(c, 0)) for c in options])
        cat = options[int(rng.choice(len(options), p=w / w.sum()))]
        area = stats.sample_room_area_m2(rng, cat)
        if total + 0.35 * area > gross_m2:
            break
        specs.append(Spec(cat, area))
        counts[cat] = counts.get(cat, 0) + 1
    while len(specs) < cfg.min_rooms:
        cat = "bedroom" if counts.get("bedroom", 0) < 2 else "closet"
        specs.append(Spec(cat, stats.sample_room_area_m2(rng, cat)))
        counts[cat] = counts.get(cat, 0) + 1
    scale = float(np.clip(gross_m2 / sum(s.area_m2 for s in specs), 0.5, 1.6))
    for s in specs:
        s.area_m2 *= scale
    for i, s in enumerate(specs):
        s.rid = i
    return specs
