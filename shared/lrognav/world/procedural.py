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
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from scipy import ndimage

from lrognav.categories import GOAL_CATEGORIES
from lrognav.world.furniture_stats import FurnitureStats
from lrognav.world.house import NO_INSTANCE, House, ObjectInstance, Room

AGENT_RADIUS_M = 0.18
GENERATOR = "lrognav.world.procedural/1"

# Which band a room lives in; rooms in neither band do not appear in procedural houses
# (a staircase needs a second floor).
PUBLIC_ROOMS = (
    "living_room",
    "kitchen",
    "dining_room",
    "lobby",
    "television_room",
    "playroom",
    "garage",
    "exercise_room",
    "pantry_room",
    "empty_room",
)
PRIVATE_ROOMS = (
    "bedroom",
    "childs_room",
    "bathroom",
    "closet",
    "home_office",
    "utility_room",
    "storage_room",
)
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
# A room stacked behind its host shares the host's column: (room, host, probability).
_STACKING = (
    ("bathroom", "bedroom", 0.45),
    ("closet", "bedroom", 0.6),
    ("pantry_room", "kitchen", 0.8),
    ("storage_room", "garage", 0.6),
    ("utility_room", "kitchen", 0.3),
)
_MIN_SIDE_M = {
    "bedroom": 2.7,
    "childs_room": 2.5,
    "closet": 1.3,
    "pantry_room": 1.3,
    "storage_room": 1.4,
    "bathroom": 1.7,
    "utility_room": 1.6,
    "lobby": 1.8,
}
_DEFAULT_MIN_SIDE_M = 2.4
_LEAF_ROOMS = {"bathroom", "closet", "pantry_room", "storage_room", "utility_room", "garage"}
_OPEN_PLAN = {"living_room", "dining_room", "kitchen", "lobby", "corridor", "television_room"}

# Physical ranges the sampled boxes are clamped to: (long, short, height) in metres. The 3D Scene
# Graph boxes are axis-aligned around noisy meshes (a rotated bed is 2.1 x 2.1 m).
_SIZE_BOUNDS_M = {
    "chair": ((0.45, 0.75), (0.42, 0.7), (0.75, 1.05)),
    "couch": ((1.4, 2.6), (0.8, 1.0), (0.7, 0.95)),
    "potted plant": ((0.2, 0.7), (0.2, 0.65), (0.25, 1.6)),
    "bed": ((1.95, 2.2), (0.95, 1.9), (0.5, 1.1)),
    "toilet": ((0.62, 0.78), (0.38, 0.5), (0.7, 0.85)),
    "tv": ((0.6, 1.5), (0.08, 0.25), (0.4, 0.9)),
    "dining-table": ((0.9, 2.0), (0.75, 1.05), (0.72, 0.78)),
    "oven": ((0.6, 0.76), (0.58, 0.65), (0.85, 0.92)),
    "sink": ((0.45, 0.85), (0.38, 0.5), (0.15, 0.3)),
    "refrigerator": ((0.6, 0.9), (0.62, 0.75), (1.5, 2.0)),
    "book": ((0.15, 0.35), (0.1, 0.3), (0.03, 0.3)),
    "clock": ((0.2, 0.5), (0.05, 0.1), (0.2, 0.5)),
    "vase": ((0.1, 0.35), (0.1, 0.35), (0.15, 0.6)),
    "cup": ((0.08, 0.15), (0.08, 0.15), (0.08, 0.15)),
    "bottle": ((0.07, 0.12), (0.07, 0.12), (0.2, 0.35)),
}
_SMALL_SUPPORTS = {
    "cup": ("counter", "dining-table", "coffee_table", "desk", "nightstand", "sideboard", "vanity"),
    "bottle": ("counter", "dining-table", "vanity", "sideboard", "desk", "nightstand"),
    "book": ("shelf", "desk", "nightstand", "coffee_table", "tv_stand", "sideboard", "console"),
    "vase": (
        "dining-table",
        "coffee_table",
        "sideboard",
        "console",
        "shelf",
        "tv_stand",
        "nightstand",
        "counter",
        "vanity",
    ),
    "potted plant": (
        "counter",
        "shelf",
        "sideboard",
        "console",
        "desk",
        "nightstand",
        "tv_stand",
        "dining-table",
        "coffee_table",
        "vanity",
    ),
    "clock": ("shelf", "nightstand", "sideboard", "desk", "console"),
}
_PLACEMENT_TRIES = 12
# The 3D Scene Graph "closets" include small spare rooms with a bed or a fridge; the closets
# generated here are walk-ins.
_EXCLUDED_PAIRS = {("closet", "bed"), ("closet", "refrigerator")}
# What makes a room what it is; the annotations miss some (an unlabelled oven), a generated
# room should not.
_ESSENTIALS = {
    "kitchen": ("sink", "oven", "refrigerator"),
    "bathroom": ("toilet", "sink"),
    "bedroom": ("bed",),
}
# Objects whose count follows room size; anchors (bed, toilet, oven, ...) do not.
_MOVABLE = ("chair", "potted plant", "book", "vase", "bottle", "cup", "clock", "couch")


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


class GenerationError(RuntimeError):
    """No valid house came out of ``max_attempts`` sub-seeds (a config that cannot be met)."""


# ---- agent-space helpers ------------------------------------------------------------------------
def agent_free_space(navigable: np.ndarray, resolution_m: float, radius_m: float) -> np.ndarray:
    """Cells where a disc of ``radius_m`` centred on the cell touches only navigable cells.

    The grid is ``navigable`` eroded by a disc of ``ceil(radius / resolution)`` cells: a cell is
    free when no non-navigable cell centre lies within that many cells.
    """
    r_cells = int(np.ceil(radius_m / resolution_m - 1e-9))
    padded = np.pad(navigable, 1, constant_values=False)
    dist = ndimage.distance_transform_edt(padded)[1:-1, 1:-1]
    return dist > r_cells


def agent_components(house: House, radius_m: float = AGENT_RADIUS_M) -> tuple[np.ndarray, int]:
    """(labels, count) of the 4-connected pieces of the agent's free space (0 = not free)."""
    free = agent_free_space(house.navigable, house.resolution_m, radius_m)
    labels, n = ndimage.label(free)
    return labels, int(n)


def is_connected_for_agent(house: House, radius_m: float = AGENT_RADIUS_M) -> bool:
    """True when the agent's free space is one piece (every free cell reaches every other)."""
    return agent_components(house, radius_m)[1] == 1


# ---- programme ----------------------------------------------------------------------------------
@dataclass
class _Spec:
    category: str
    area_m2: float
    rid: int = -1
    host: int = -2  # rid of the room this one is stacked behind (en-suite), if any


def _sample_programme(
    rng: np.random.Generator, stats: FurnitureStats, gross_m2: float, cfg: ProceduralConfig
) -> list[_Spec]:
    mandatory = ["living_room", "kitchen", "bathroom", "bedroom"]
    if gross_m2 < 40 and rng.random() < 0.5:
        mandatory.remove("bedroom" if rng.random() < 0.6 else "living_room")  # studio flats
    specs = [_Spec(c, stats.sample_room_area_m2(rng, c)) for c in mandatory]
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
        specs.append(_Spec(cat, area))
        counts[cat] = counts.get(cat, 0) + 1
    while len(specs) < cfg.min_rooms:
        cat = "bedroom" if counts.get("bedroom", 0) < 2 else "closet"
        specs.append(_Spec(cat, stats.sample_room_area_m2(rng, cat)))
        counts[cat] = counts.get(cat, 0) + 1
    scale = float(np.clip(gross_m2 / sum(s.area_m2 for s in specs), 0.5, 1.6))
    for s in specs:
        s.area_m2 *= scale
    for i, s in enumerate(specs):
        s.rid = i
    return specs


# ---- layout -------------------------------------------------------------------------------------
Rect = tuple[int, int, int, int]  # row0, row1, col0, col1 (half-open cells)


@dataclass
class _Column:
    host: _Spec
    back: _Spec | None = None

    @property
    def area_m2(self) -> float:
        return self.host.area_m2 + (self.back.area_m2 if self.back else 0.0)


def _min_side(category: str) -> float:
    return _MIN_SIDE_M.get(category, _DEFAULT_MIN_SIDE_M)


def _make_columns(rng: np.random.Generator, specs: list[_Spec]) -> list[_Column]:
    columns = [_Column(s) for s in specs if not any(s.category == a for a, _, _ in _STACKING)]
    for s in specs:
        rule = next(((h, p) for a, h, p in _STACKING if a == s.category), None)
        if rule is None:
            continue
        host, p = rule
        free_hosts = [c for c in columns if c.host.category == host and c.back is None]
        if free_hosts and rng.random() < p:
            chosen = free_hosts[int(rng.integers(len(free_hosts)))]
            chosen.back = s
            s.host = chosen.host.rid
        else:
            columns.append(_Column(s))
    return columns


def _order_public(rng: np.random.Generator, cols: list[_Column]) -> list[_Column]:
    rank = {"living_room": 1, "lobby": 0, "dining_room": 2, "kitchen": 3, "garage": 5}
    core = sorted(
        (c for c in cols if c.host.category in rank),
        key=lambda c: (rank[c.host.category], c.host.rid),
    )
    if len(core) > 1 and core[0].host.category == "lobby" and rng.random() < 0.5:
        core[0], core[1] = core[1], core[0]
    rest = [c for c in cols if c.host.category not in rank]
    for c in rest:
        core.insert(0 if rng.random() < 0.5 else len(core), c)
    return core[::-1] if rng.random() < 0.5 else core


def _column_rects(
    rng: np.random.Generator,
    col: _Column,
    x: int,
    depth: int,
    row0: int,
    back_low: bool,
    res: float,
) -> tuple[list[tuple[_Spec, list[Rect]]], int]:
    """The rooms of one column of a band and its width in cells.

    A room stacked behind its host takes a corner at the back of the column; the host keeps a
    full-depth part and the strip in front of the back room (an L), so en-suite bathrooms and
    walk-in closets get room-like proportions. Columns too narrow for that split get the back
    room across their whole width.
    """
    depth_m = depth * res
    w_m = max(col.area_m2 / depth_m, _min_side(col.host.category))
    if col.back is None:
        w = max(1, round(w_m / res))
        return [(col.host, [(row0, row0 + depth, x, x + w)])], w
    back = col.back
    wb_m = float(
        np.clip(np.sqrt(back.area_m2) * rng.uniform(0.85, 1.15), _min_side(back.category), 3.0)
    )
    if w_m >= wb_m + _min_side(col.host.category):
        db_m = float(np.clip(back.area_m2 / wb_m, _min_side(back.category), depth_m - 1.3))
        w, wb, db = round(w_m / res), round(wb_m / res), round(db_m / res)
        xb = x if rng.random() < 0.5 else x + w - wb
        xm0, xm1 = (xb + wb, x + w) if xb == x else (x, xb)
        if back_low:
            back_rect, wing = (row0, row0 + db, xb, xb + wb), (row0 + db, row0 + depth, xb, xb + wb)
        else:
            back_rect = (row0 + depth - db, row0 + depth, xb, xb + wb)
            wing = (row0, row0 + depth - db, xb, xb + wb)
        main = (row0, row0 + depth, xm0, xm1)
        return [(col.host, [main, wing]), (back, [back_rect])], w
    w_m = max(w_m, _min_side(back.category))
    w = round(w_m / res)
    lo = round(_min_side(back.category) / res)
    hi = depth - round(_min_side(col.host.category) / res)
    db = int(np.clip(round(back.area_m2 / (w_m * res)), lo, max(lo, hi)))
    if back_low:
        return [
            (back, [(row0, row0 + db, x, x + w)]),
            (col.host, [(row0 + db, row0 + depth, x, x + w)]),
        ], w
    return [
        (col.host, [(row0, row0 + depth - db, x, x + w)]),
        (back, [(row0 + depth - db, row0 + depth, x, x + w)]),
    ], w


def _band_rects(
    rng: np.random.Generator,
    cols: list[_Column],
    x0: int,
    depth: int,
    row0: int,
    back_low: bool,
    res: float,
) -> tuple[list[tuple[_Spec, list[Rect]]], int]:
    """Rooms of a band of columns starting at column ``x0``; returns them and the end column."""
    out: list[tuple[_Spec, list[Rect]]] = []
    x = x0
    for col in cols:
        rooms, w = _column_rects(rng, col, x, depth, row0, back_low, res)
        out.extend(rooms)
        x += w
    return out, x


RoomRects = list[tuple[_Spec, list[Rect]]]


def _layout(rng: np.random.Generator, specs: list[_Spec], cfg: ProceduralConfig) -> RoomRects:
    """Room rects in a canonical frame (rows up), corridor included when the plan needs one."""
    res = cfg.resolution_m
    columns = _make_columns(rng, specs)
    public = [c for c in columns if c.host.category in PUBLIC_ROOMS]
    private = [c for c in columns if c.host.category not in PUBLIC_ROOMS]
    if not private:
        private = [public.pop()] if len(public) > 1 else []
    public = _order_public(rng, public)
    rng.shuffle(private)

    n_rooms = len(specs)
    p_corridor = 0.9 if (n_rooms >= 5 and len(private) >= 2) else 0.3 if n_rooms == 4 else 0.0
    has_corridor = bool(private) and n_rooms < cfg.max_rooms and rng.random() < p_corridor

    depth_q = round(rng.uniform(3.3, 4.6) / res)
    depth_p = round(rng.uniform(3.8, 5.6) / res)
    width_q = sum(c.area_m2 for c in private) / (depth_q * res)
    width_p = sum(c.area_m2 for c in public) / (depth_p * res)
    # Long private wings overflow into the top band, on the far side of the corridor.
    overflow: list[_Column] = []
    while has_corridor and len(private) > 1 and width_q > 1.3 * width_p + 2.0:
        moved = private.pop()
        overflow.append(moved)
        width_q -= moved.area_m2 / (depth_q * res)
        width_p += moved.area_m2 / (depth_p * res)
    corridor_w = round(rng.uniform(1.05, 1.5) / res) if has_corridor else 0

    top_row = depth_q + corridor_w
    top, top_end = _band_rects(rng, public, 0, depth_p, top_row, False, res)
    overflow_start = top_end if overflow else None
    more, top_end = _band_rects(rng, overflow, top_end, depth_p, top_row, False, res)
    top += more
    bottom_width = round(width_q / res) if private else 0
    if overflow:
        bx0 = top_end - bottom_width
    elif bottom_width < top_end:
        choice = rng.random()
        slack = top_end - bottom_width
        bx0 = 0 if choice < 0.35 else slack if choice < 0.7 else int(rng.integers(0, slack + 1))
    else:
        bx0 = 0
    bottom, bottom_end = _band_rects(rng, private, bx0, depth_q, 0, True, res)
    rooms = top + bottom
    if has_corridor:
        c0 = min(bx0, overflow_start if overflow_start is not None else bx0)
        c1 = max(bottom_end, top_end if overflow else bottom_end)
        corridor = _Spec("corridor", (c1 - c0) * corridor_w * res * res, rid=len(specs))
        rooms.append((corridor, [(depth_q, depth_q + corridor_w, c0, c1)]))
    # Shift so that every index is non-negative.
    min_r = min(r[0] for _, rects in rooms for r in rects)
    min_c = min(r[2] for _, rects in rooms for r in rects)
    return [
        (s, [(r[0] - min_r, r[1] - min_r, r[2] - min_c, r[3] - min_c) for r in rects])
        for s, rects in rooms
    ]


def _transform(rooms: RoomRects, k: int) -> RoomRects:
    """Apply symmetry ``k`` (0..7) of the square to the rects."""
    h = max(r[1] for _, rects in rooms for r in rects)
    w = max(r[3] for _, rects in rooms for r in rects)
    out = []
    for s, rects in rooms:
        moved = []
        for r0, r1, c0, c1 in rects:
            if k & 1:
                r0, r1 = h - r1, h - r0
            if k & 2:
                c0, c1 = w - c1, w - c0
            if k & 4:
                r0, r1, c0, c1 = c0, c1, r0, r1
            moved.append((r0, r1, c0, c1))
        out.append((s, moved))
    return out


# ---- walls and doors ----------------------------------------------------------------------------
@dataclass
class _Door:
    a: int
    b: int
    rows: tuple[int, int]
    cols: tuple[int, int]
    opening: bool


def _shared_edge(ra: Rect, rb: Rect) -> tuple[str, int, int, int] | None:
    """(orientation, line, start, end) of the boundary two rects share, if any."""
    a0, a1, ac0, ac1 = ra
    b0, b1, bc0, bc1 = rb
    if ac1 == bc0 or bc1 == ac0:
        line = ac1 if ac1 == bc0 else ac0
        lo, hi = max(a0, b0), min(a1, b1)
        if hi > lo:
            return ("v", line, lo, hi)
    if a1 == b0 or b1 == a0:
        line = a1 if a1 == b0 else a0
        lo, hi = max(ac0, bc0), min(ac1, bc1)
        if hi > lo:
            return ("h", line, lo, hi)
    return None


def _edge_cost(sa: _Spec, sb: _Spec) -> float:
    if sa.host == sb.rid or sb.host == sa.rid:
        return 0.5  # an en-suite room opens onto its own host
    pair = {sa.category, sb.category}
    if "corridor" in pair:
        return 1.0
    if pair <= _OPEN_PLAN | {"playroom"}:
        return 1.0
    if pair in ({"kitchen", "pantry_room"}, {"bedroom", "closet"}, {"garage", "storage_room"}):
        return 1.0
    if pair in ({"bedroom", "bathroom"}, {"kitchen", "utility_room"}, {"garage", "kitchen"}):
        return 2.0
    if "living_room" in pair or "lobby" in pair:
        return 3.0
    if pair in ({"bedroom"}, {"kitchen", "bathroom"}):
        return 12.0
    return 6.0


def _choose_doors(
    rng: np.random.Generator,
    rooms: RoomRects,
    cfg: ProceduralConfig,
    half_wall: int,
) -> list[_Door] | None:
    """Doors on a cheapest spanning tree of the adjacency graph, plus open-plan extras."""
    res = cfg.resolution_m
    margin = half_wall + round(0.12 / res)
    door_lo, door_hi = (round(w / res) for w in cfg.door_width_m)
    edges: dict[tuple[int, int], tuple[str, int, int, int]] = {}
    for i in range(len(rooms)):
        for j in range(i + 1, len(rooms)):
            best = None
            for ra in rooms[i][1]:
                for rb in rooms[j][1]:
                    e = _shared_edge(ra, rb)
                    if e is not None and (best is None or e[3] - e[2] > best[3] - best[2]):
                        best = e
            if best is not None and best[3] - best[2] >= door_lo + 2 * margin:
                edges[(i, j)] = best
    specs = [s for s, _ in rooms]
    cats = [s.category for s in specs]
    hub = (
        cats.index("corridor")
        if "corridor" in cats
        else cats.index("living_room")
        if "living_room" in cats
        else 0
    )
    in_tree = {hub}
    tree: list[tuple[int, int]] = []
    while len(in_tree) < len(rooms):
        best_edge = None
        for i, j in edges:
            for u, v in ((i, j), (j, i)):
                if u in in_tree and v not in in_tree:
                    cost = _edge_cost(specs[u], specs[v]) + (
                        30.0 if cats[u] in _LEAF_ROOMS else 0.0
                    )
                    cost += rng.uniform(0, 0.5)
                    if best_edge is None or cost < best_edge[0]:
                        best_edge = (cost, u, v)
        if best_edge is None:
            return None
        in_tree.add(best_edge[2])
        tree.append((best_edge[1], best_edge[2]))
    chosen = {(min(u, v), max(u, v)) for u, v in tree}
    for i, j in edges:
        if (i, j) not in chosen and {cats[i], cats[j]} <= _OPEN_PLAN and rng.random() < 0.5:
            chosen.add((i, j))
    doors = []
    for i, j in sorted(chosen):
        orient, line, lo, hi = edges[(i, j)]
        span = hi - lo - 2 * margin
        opening = {cats[i], cats[j]} <= _OPEN_PLAN and rng.random() < 0.6
        if opening:
            widest = max(round(1.2 / res), min(span, round(3.0 / res)))
            width = int(rng.integers(round(1.2 / res), widest + 1))
        else:
            width = int(rng.integers(door_lo, door_hi + 1))
        width = min(width, span)
        start = lo + margin + int(rng.integers(0, span - width + 1))
        across = (line - half_wall, line + half_wall)
        along = (start, start + width)
        if orient == "v":
            doors.append(_Door(i, j, along, across, opening))
        else:
            doors.append(_Door(i, j, across, along, opening))
    return doors


# ---- furniture ----------------------------------------------------------------------------------
@dataclass
class _Support:
    kind: str
    rect: Rect
    top_m: float
    used: np.ndarray


@dataclass
class _Placed:
    category: str
    rect: Rect
    z_min_m: float
    z_max_m: float
    room: int
    blocks_floor: bool


@dataclass
class _RoomState:
    rid: int
    category: str
    inner: Rect
    supports: list[_Support] = field(default_factory=list)
    bed_rects: list[Rect] = field(default_factory=list)
    couch_rects: list[tuple[Rect, str]] = field(default_factory=list)
    desk_rects: list[tuple[Rect, str]] = field(default_factory=list)
    tables: list[Rect] = field(default_factory=list)

    @property
    def area_m2_cells(self) -> int:
        r0, r1, c0, c1 = self.inner
        return (r1 - r0) * (c1 - c0)


class _Furnisher:
    """Places fixtures and objects room by room on the canvas; keeps every room passable."""

    def __init__(
        self,
        rng: np.random.Generator,
        stats: FurnitureStats,
        cfg: ProceduralConfig,
        shape: tuple[int, int],
        keepout: np.ndarray,
    ) -> None:
        self.rng = rng
        self.stats = stats
        self.cfg = cfg
        self.res = cfg.resolution_m
        self.blocked = np.zeros(shape, bool)
        self.keepout = keepout
        self.placed: list[_Placed] = []
        self.fixtures: list[list] = []
        self.wall_used = np.zeros(shape, bool)
        self.r_cells = int(np.ceil(cfg.agent_radius_m / cfg.resolution_m - 1e-9))

    # -- geometry --
    def cells(self, metres: float) -> int:
        return max(1, int(round(metres / self.res)))

    def size(self, category: str) -> tuple[float, float, float, float]:
        s = self.stats.sample_size(self.rng, category)
        (l0, l1), (s0, s1), (h0, h1) = _SIZE_BOUNDS_M[category]
        long_m = float(np.clip(s.long_m, l0, l1))
        short_m = float(np.clip(s.short_m, s0, min(s1, long_m)))
        return long_m, short_m, float(np.clip(s.height_m, h0, h1)), s.z_min_m

    def _free(self, rect: Rect, allow_keepout: bool = False) -> bool:
        r0, r1, c0, c1 = rect
        if self.blocked[r0:r1, c0:c1].any():
            return False
        return allow_keepout or not self.keepout[r0:r1, c0:c1].any()

    def _room_ok(self, room: _RoomState) -> bool:
        r0, r1, c0, c1 = room.inner
        free = ~self.blocked[r0:r1, c0:c1]
        eroded = agent_free_space(free, self.res, self.cfg.agent_radius_m)
        _, n = ndimage.label(eroded)
        return n == 1

    def block(self, room: _RoomState, rect: Rect, check: bool = True) -> bool:
        """Mark a rect as floor-standing furniture; undo and refuse if the room splits."""
        if not self._free(rect):
            return False
        r0, r1, c0, c1 = rect
        self.blocked[r0:r1, c0:c1] = True
        if check and not self._room_ok(room):
            self.blocked[r0:r1, c0:c1] = False
            return False
        return True

    def _wall_rect(self, room: _RoomState, side: str, depth: int, width: int, offset: int) -> Rect:
        r0, r1, c0, c1 = room.inner
        if side == "S":
            return (r0, r0 + depth, c0 + offset, c0 + offset + width)
        if side == "N":
            return (r1 - depth, r1, c0 + offset, c0 + offset + width)
        if side == "W":
            return (r0 + offset, r0 + offset + width, c0, c0 + depth)
        return (r0 + offset, r0 + offset + width, c1 - depth, c1)

    def side_length(self, room: _RoomState, side: str) -> int:
        r0, r1, c0, c1 = room.inner
        return c1 - c0 if side in "SN" else r1 - r0

    def depth_room(self, room: _RoomState, side: str) -> int:
        r0, r1, c0, c1 = room.inner
        return r1 - r0 if side in "SN" else c1 - c0

    def against_wall(
        self,
        room: _RoomState,
        depth: int,
        width: int,
        sides: str = "SNWE",
        corner: bool = False,
        check: bool = True,
        front_clearance: bool = True,
    ) -> tuple[Rect, str] | None:
        """Find and block a free rect ``depth`` deep and ``width`` wide along one of the walls.

        ``front_clearance`` keeps room for the agent in front of the piece; without it only the
        room's connectivity limits the placement (a bed may nearly fill a small bedroom).
        """
        spare = 2 * self.r_cells + 2 if front_clearance else 2
        options = [
            s
            for s in sides
            if self.side_length(room, s) >= width and self.depth_room(room, s) >= depth + spare
        ]
        if not options:
            return None
        # Every position along every wall, in random order: the cheap overlap test discards most,
        # the connectivity test runs on a few.
        candidates = []
        for side in options:
            slack = self.side_length(room, side) - width
            if corner:
                offsets = sorted({0, slack})
            else:
                offsets = list(range(0, slack + 1, max(1, slack // 24)))
            candidates += [(side, o) for o in offsets]
        connectivity_tests = 0
        for k in self.rng.permutation(len(candidates)):
            side, offset = candidates[k]
            rect = self._wall_rect(room, side, depth, width, offset)
            if not self._free(rect):
                continue
            if self.block(room, rect, check):
                return rect, side
            connectivity_tests += 1
            if connectivity_tests >= _PLACEMENT_TRIES:
                break
        return None

    def in_front(self, rect: Rect, side: str, gap: int, depth: int, width: int) -> Rect:
        """A rect ``gap`` cells in front of a wall-backed rect, centred on it."""
        r0, r1, c0, c1 = rect
        if side in "SN":
            mid = (c0 + c1) // 2
            cc0, cc1 = mid - width // 2, mid - width // 2 + width
            if side == "S":
                return (r1 + gap, r1 + gap + depth, cc0, cc1)
            return (r0 - gap - depth, r0 - gap, cc0, cc1)
        mid = (r0 + r1) // 2
        rr0, rr1 = mid - width // 2, mid - width // 2 + width
        if side == "W":
            return (rr0, rr1, c1 + gap, c1 + gap + depth)
        return (rr0, rr1, c0 - gap - depth, c0 - gap)

    def inside(self, room: _RoomState, rect: Rect) -> bool:
        r0, r1, c0, c1 = room.inner
        return r0 <= rect[0] and rect[1] <= r1 and c0 <= rect[2] and rect[3] <= c1

    # -- bookkeeping --
    def fixture(self, room: _RoomState, kind: str, rect: Rect, top_m: float, support: bool) -> None:
        self.fixtures.append([kind, *map(int, rect), round(top_m, 3)])
        if support:
            shape = (rect[1] - rect[0], rect[3] - rect[2])
            room.supports.append(_Support(kind, rect, top_m, np.zeros(shape, bool)))

    def add(
        self, room: _RoomState, category: str, rect: Rect, z0: float, z1: float, floor: bool
    ) -> None:
        self.placed.append(
            _Placed(category, rect, round(z0, 3), round(max(z1, z0 + 0.02), 3), room.rid, floor)
        )

    # -- objects --
    def place_floor_object(self, room: _RoomState, category: str) -> bool:
        long_m, short_m, height_m, _ = self.size(category)
        length, breadth = self.cells(long_m), self.cells(short_m)
        if category == "bed":
            got = self.against_wall(room, length, breadth, front_clearance=False)
            if got is None and breadth > self.cells(1.0):
                breadth = self.cells(
                    self.rng.uniform(0.9, 1.0)
                )  # a single bed fits where a double does not
                got = self.against_wall(room, length, breadth, front_clearance=False)
            if got is None:
                return False
            rect, side = got
            self.add(room, category, rect, 0.0, height_m, True)
            room.bed_rects.append(rect)
            self._nightstands(room, rect, side)
            return True
        if category == "couch":
            sides = "SNWE"
            if room.couch_rects and self.rng.random() < 0.8:
                # A second couch faces or flanks the first rather than lining up beside it.
                sides = sides.replace(room.couch_rects[0][1], "")
            got = self.against_wall(room, breadth, length, sides=sides)
            if got is None:
                return False
            rect, side = got
            self.add(room, category, rect, 0.0, height_m, True)
            room.couch_rects.append((rect, side))
            if len(room.couch_rects) == 1 and self.rng.random() < 0.7:
                d, w = self.cells(self.rng.uniform(0.45, 0.6)), self.cells(min(long_m * 0.6, 1.2))
                ct = self.in_front(rect, side, self.cells(0.4), d, w)
                if self.inside(room, ct) and self.block(room, ct):
                    self.fixture(room, "coffee_table", ct, 0.45, True)
            return True
        if category == "toilet":
            got = self.against_wall(room, length, breadth)
            if got is None:
                return False
            self.add(room, category, got[0], 0.0, height_m, True)
            return True
        if category in ("refrigerator", "oven"):
            got = self.against_wall(room, breadth, length if category == "oven" else breadth)
            if got is None:
                return False
            self.add(room, category, got[0], 0.0, height_m, True)
            return True
        if category == "dining-table":
            return self._dining_table(room, length, breadth, height_m)
        if category == "chair":
            return self._chair(room, long_m, short_m, height_m)
        if category in ("potted plant", "vase"):
            got = self.against_wall(room, breadth, breadth, corner=self.rng.random() < 0.7)
            if got is None:
                return False
            self.add(room, category, got[0], 0.0, height_m, True)
            return True
        return False

    def _nightstands(self, room: _RoomState, bed: Rect, side: str) -> None:
        d, w = self.cells(0.4), self.cells(0.45)
        r0, r1, c0, c1 = bed
        cands: list[Rect]
        if side == "S":
            cands = [(r0, r0 + d, c0 - w, c0), (r0, r0 + d, c1, c1 + w)]
        elif side == "N":
            cands = [(r1 - d, r1, c0 - w, c0), (r1 - d, r1, c1, c1 + w)]
        elif side == "W":
            cands = [(r0 - w, r0, c0, c0 + d), (r1, r1 + w, c0, c0 + d)]
        else:
            cands = [(r0 - w, r0, c1 - d, c1), (r1, r1 + w, c1 - d, c1)]
        for rect in cands:
            if self.rng.random() < 0.75 and self.inside(room, rect) and self.block(room, rect):
                self.fixture(room, "nightstand", rect, 0.55, True)

    def _dining_table(self, room: _RoomState, length: int, breadth: int, height_m: float) -> bool:
        r0, r1, c0, c1 = room.inner
        ring = self.cells(0.55)
        for _ in range(_PLACEMENT_TRIES):
            horizontal = self.rng.random() < 0.5
            h, w = (breadth, length) if horizontal else (length, breadth)
            lo_r, hi_r = r0 + ring + self.r_cells, r1 - ring - self.r_cells - h
            lo_c, hi_c = c0 + ring + self.r_cells, c1 - ring - self.r_cells - w
            if hi_r < lo_r or hi_c < lo_c:
                continue
            # Tables sit near the room centre, not in a random corner.
            rr = int(
                np.clip(
                    round((lo_r + hi_r) / 2 + self.rng.normal(0, 0.15) * (hi_r - lo_r)), lo_r, hi_r
                )
            )
            cc = int(
                np.clip(
                    round((lo_c + hi_c) / 2 + self.rng.normal(0, 0.15) * (hi_c - lo_c)), lo_c, hi_c
                )
            )
            rect = (rr, rr + h, cc, cc + w)
            if not self._free((rect[0] - ring, rect[1] + ring, rect[2] - ring, rect[3] + ring)):
                continue
            if self.block(room, rect):
                self.add(room, "dining-table", rect, 0.0, height_m, True)
                room.tables.append(rect)
                shape = (rect[1] - rect[0], rect[3] - rect[2])
                room.supports.append(
                    _Support("dining-table", rect, height_m, np.zeros(shape, bool))
                )
                return True
        return False

    def _chair_slots(self, room: _RoomState, c: int) -> list[Rect]:
        slots: list[Rect] = []
        for r0, r1, c0, c1 in room.tables:
            for along_lo, along_hi, fixed, horiz, before in (
                (c0, c1, r0, True, True),
                (c0, c1, r1, True, False),
                (r0, r1, c0, False, True),
                (r0, r1, c1, False, False),
            ):
                n = max(0, (along_hi - along_lo) // (c + self.cells(0.1)))
                if n == 0:
                    continue
                step = (along_hi - along_lo) / n
                for k in range(n):
                    a = int(along_lo + step * (k + 0.5) - c / 2)
                    if horiz:
                        rows = (fixed - c, fixed) if before else (fixed, fixed + c)
                        slots.append((rows[0], rows[1], a, a + c))
                    else:
                        cols = (fixed - c, fixed) if before else (fixed, fixed + c)
                        slots.append((a, a + c, cols[0], cols[1]))
        for rect, side in room.desk_rects:
            slots.insert(0, self.in_front(rect, side, 0, c, c))
        return slots

    def _chair(self, room: _RoomState, long_m: float, short_m: float, height_m: float) -> bool:
        c = self.cells(min(short_m, 0.5) if room.tables or room.desk_rects else short_m)
        for rect in self._chair_slots(room, c):
            if self.inside(room, rect) and self.block(room, rect):
                self.add(room, "chair", rect, 0.0, height_m, True)
                return True
        got = self.against_wall(
            room, self.cells(short_m), self.cells(long_m), corner=self.rng.random() < 0.5
        )
        if got is None:
            return False
        self.add(room, "chair", got[0], 0.0, height_m, True)
        return True

    def place_on_support(self, room: _RoomState, category: str, kinds: tuple[str, ...]) -> bool:
        long_m, short_m, height_m, z_stat = self.size(category)
        a, b = self.cells(long_m), self.cells(short_m)
        supports = [s for s in room.supports if s.kind in kinds]
        self.rng.shuffle(supports)
        for sup in supports:
            hs, ws = sup.used.shape
            if sup.used.mean() > 0.5:
                continue
            for _ in range(8):
                h, w = (a, b) if self.rng.random() < 0.5 else (b, a)
                if h > hs or w > ws:
                    h, w = min(h, hs), min(w, ws)
                i = int(self.rng.integers(0, hs - h + 1))
                j = int(self.rng.integers(0, ws - w + 1))
                if sup.used[i : i + h, j : j + w].any():
                    continue
                sup.used[i : i + h, j : j + w] = True
                r0, c0 = sup.rect[0] + i, sup.rect[2] + j
                z0 = sup.top_m
                if sup.kind == "shelf":
                    # Books and vases stand on one of the shelf boards, not only on top.
                    z0 = float(np.clip(z_stat, 0.3, max(0.3, sup.top_m - height_m)))
                self.add(room, category, (r0, r0 + h, c0, c0 + w), z0, z0 + height_m, False)
                return True
        return False

    def place_sink(self, room: _RoomState, allow_new_vanity: bool = True) -> bool:
        long_m, short_m, height_m, _ = self.size("sink")
        for sup in room.supports:
            if sup.kind not in ("counter", "vanity"):
                continue
            hs, ws = sup.used.shape
            # The basin runs along the counter, a few cm in from its front edge.
            along, across = self.cells(long_m), min(self.cells(short_m), min(hs, ws) - 1)
            if across < 1:
                continue
            horizontal = ws >= hs
            h, w = (across, along) if horizontal else (along, across)
            if h > hs or w > ws:
                continue
            for _ in range(8):
                i = int(self.rng.integers(0, hs - h + 1))
                j = int(self.rng.integers(0, ws - w + 1))
                if sup.used[i : i + h, j : j + w].any():
                    continue
                sup.used[i : i + h, j : j + w] = True
                rect = (sup.rect[0] + i, sup.rect[0] + i + h, sup.rect[2] + j, sup.rect[2] + j + w)
                self.add(
                    room, "sink", rect, max(0.0, sup.top_m - height_m), sup.top_m + 0.02, False
                )
                return True
        if not allow_new_vanity:
            return False
        # No counter: a small vanity or kitchen base unit against a wall carries the sink.
        got = self.against_wall(room, self.cells(0.5), self.cells(max(0.6, long_m + 0.15)))
        if got is None:
            return False
        self.fixture(room, "vanity", got[0], 0.85, True)
        return self.place_sink(room, allow_new_vanity=False)

    def on_wall(self, room: _RoomState, category: str, z_range: tuple[float, float]) -> bool:
        """A wall-mounted object: one cell deep along a wall, above head height; floor stays free."""
        long_m, short_m, height_m, z_stat = self.size(category)
        w = self.cells(long_m)
        d = max(1, self.cells(short_m))
        for _ in range(_PLACEMENT_TRIES):
            side = "SNWE"[int(self.rng.integers(4))]
            slack = self.side_length(room, side) - w
            if slack < 0:
                continue
            rect = self._wall_rect(room, side, d, w, int(self.rng.integers(0, slack + 1)))
            r0, r1, c0, c1 = rect
            if self.wall_used[r0:r1, c0:c1].any() or self.blocked[r0:r1, c0:c1].any():
                continue
            self.wall_used[r0:r1, c0:c1] = True
            z0 = float(np.clip(z_stat, *z_range))
            self.add(room, category, rect, z0, z0 + height_m, False)
            return True
        return False

    def place_tv(self, room: _RoomState) -> bool:
        long_m, short_m, height_m, _ = self.size("tv")
        if self.rng.random() < 0.7:
            stand_d = self.cells(self.rng.uniform(0.4, 0.5))
            stand_w = self.cells(long_m + 0.3)
            sides = "SNWE"
            if room.couch_rects:
                opposite = {"S": "N", "N": "S", "W": "E", "E": "W"}[room.couch_rects[0][1]]
                sides = opposite if self.rng.random() < 0.8 else sides
            got = self.against_wall(room, stand_d, stand_w, sides=sides) or self.against_wall(
                room, stand_d, stand_w
            )
            if got is not None:
                rect, side = got
                top = float(self.rng.uniform(0.45, 0.6))
                self.fixture(room, "tv_stand", rect, top, True)
                sup = room.supports[-1]
                tv_d = min(self.cells(short_m), rect[1] - rect[0], rect[3] - rect[2])
                tv_w = self.cells(long_m)
                r0, r1, c0, c1 = rect
                # The screen stands at the back of the stand, against the wall.
                if side == "S":
                    tv = (
                        r0,
                        r0 + tv_d,
                        c0 + (c1 - c0 - tv_w) // 2,
                        c0 + (c1 - c0 - tv_w) // 2 + tv_w,
                    )
                elif side == "N":
                    tv = (
                        r1 - tv_d,
                        r1,
                        c0 + (c1 - c0 - tv_w) // 2,
                        c0 + (c1 - c0 - tv_w) // 2 + tv_w,
                    )
                elif side == "W":
                    tv = (
                        r0 + (r1 - r0 - tv_w) // 2,
                        r0 + (r1 - r0 - tv_w) // 2 + tv_w,
                        c0,
                        c0 + tv_d,
                    )
                else:
                    tv = (
                        r0 + (r1 - r0 - tv_w) // 2,
                        r0 + (r1 - r0 - tv_w) // 2 + tv_w,
                        c1 - tv_d,
                        c1,
                    )
                sup.used[tv[0] - r0 : tv[1] - r0, tv[2] - c0 : tv[3] - c0] = True
                self.add(room, "tv", tv, top, top + height_m, False)
                return True
        return self.on_wall(room, "tv", (1.0, 1.5))

    # -- fixtures per room --
    def kitchen_counter(
        self, room: _RoomState, want_fridge: int, want_oven: int
    ) -> tuple[int, int]:
        """A counter run along one wall with the fridge at an end and the oven in it."""
        depth = self.cells(0.6)
        sides = sorted("SNWE", key=lambda s: -self.side_length(room, s))
        placed_fridge = placed_oven = 0
        for side in sides[:2] if self.rng.random() < 0.5 else sides[:1]:
            length = self.side_length(room, side)
            if self.depth_room(room, side) < depth + 2 * self.r_cells + 4:
                continue
            # Free stretches of this wall (doors keep their swing area clear).
            line = np.array(
                [self._free(self._wall_rect(room, side, depth, 1, k)) for k in range(length)]
            )
            runs = []
            k = 0
            while k < length:
                if line[k]:
                    j = k
                    while j < length and line[j]:
                        j += 1
                    runs.append((k, j))
                    k = j
                else:
                    k += 1
            for k0, k1 in runs:
                if k1 - k0 < self.cells(0.9):
                    continue
                pieces: list[tuple[str, int, int]] = []
                a, b = k0, k1
                if placed_fridge < want_fridge and b - a >= self.cells(1.6):
                    fw = self.cells(self.size("refrigerator")[1])
                    if self.rng.random() < 0.5:
                        pieces.append(("refrigerator", a, a + fw))
                        a += fw
                    else:
                        pieces.append(("refrigerator", b - fw, b))
                        b -= fw
                    placed_fridge += 1
                if placed_oven < want_oven and b - a >= self.cells(1.5):
                    ow = self.cells(0.6)
                    o = int(self.rng.integers(a + self.cells(0.3), b - ow - self.cells(0.3) + 1))
                    pieces += [("counter", a, o), ("oven", o, o + ow), ("counter", o + ow, b)]
                    placed_oven += 1
                else:
                    pieces.append(("counter", a, b))
                for kind, p0, p1 in pieces:
                    if p1 - p0 < 2:
                        continue
                    d = depth
                    if kind == "refrigerator":
                        d = self.cells(self.size("refrigerator")[1])
                    rect = self._wall_rect(room, side, d, p1 - p0, p0)
                    if not self.block(room, rect):
                        continue
                    if kind == "counter":
                        self.fixture(room, "counter", rect, 0.9, True)
                    else:
                        h = self.size(kind)[2]
                        self.add(room, kind, rect, 0.0, h, True)
        return placed_fridge, placed_oven

    def wall_fixture(
        self,
        room: _RoomState,
        kind: str,
        depth_m: float,
        width_m: tuple[float, float],
        top_m: float,
        support: bool,
    ) -> Rect | None:
        width = self.cells(self.rng.uniform(*width_m))
        got = self.against_wall(room, self.cells(depth_m), width)
        if got is None:
            return None
        self.fixture(room, kind, got[0], top_m, support)
        return got[0]


def _furnish(
    fur: _Furnisher, rooms: list[_RoomState], stats: FurnitureStats, cfg: ProceduralConfig
) -> None:
    rng = fur.rng
    objects = list(stats.table["objects"])
    plans: dict[int, dict[str, int]] = {}
    for room in rooms:
        area = room.area_m2_cells * fur.res**2
        plan = {
            o: stats.sample_count(rng, room.category, o)
            if stats.presence(room.category, o) >= cfg.min_presence
            and (room.category, o) not in _EXCLUDED_PAIRS
            else 0
            for o in objects
        }
        # Counts were observed in rooms of the real size; a smaller room keeps each movable
        # instance with probability area / median area (constant density).
        keep = min(1.0, area / stats.room_area_quantile_m2(room.category, 0.5))
        for o in _MOVABLE:
            plan[o] = int(rng.binomial(plan[o], keep))
        for o in _ESSENTIALS.get(room.category, ()):
            plan[o] = max(plan[o], 1)
        plans[room.rid] = plan
    if cfg.ensure_goal_categories:
        for goal in GOAL_CATEGORIES:
            if any(plans[r.rid][goal] for r in rooms):
                continue
            best = max(rooms, key=lambda r: (stats.mean_count(r.category, goal), r.area_m2_cells))
            plans[best.rid][goal] = 1
    for room in rooms:
        _furnish_room(fur, room, plans[room.rid])
    if cfg.ensure_goal_categories:
        have = {p.category for p in fur.placed}
        for goal in GOAL_CATEGORIES:
            if goal in have:
                continue
            ranked = sorted(
                rooms, key=lambda r: (-stats.mean_count(r.category, goal), -r.area_m2_cells)
            )
            for room in ranked:
                ok = fur.place_tv(room) if goal == "tv" else fur.place_floor_object(room, goal)
                if ok:
                    break


def _furnish_room(fur: _Furnisher, room: _RoomState, plan: dict[str, int]) -> None:
    rng = fur.rng
    cat = room.category
    area_m2 = room.area_m2_cells * fur.res**2
    # Anchors first: they need the long free walls.
    if cat == "kitchen":
        got_f, got_o = fur.kitchen_counter(room, plan["refrigerator"], plan["oven"])
        plan["refrigerator"] -= got_f
        plan["oven"] -= got_o
    elif cat == "utility_room" and rng.random() < 0.8:
        fur.wall_fixture(room, "counter", 0.6, (1.0, 2.0), 0.9, True)
    if cat == "bathroom":
        if area_m2 >= 4.5 and rng.random() < 0.6:
            fur.wall_fixture(room, "bathtub", 0.75, (1.5, 1.7), 0.55, False)
        if plan["sink"] > 0 and rng.random() < 0.8:
            fur.wall_fixture(
                room, "vanity", 0.5, (0.7, 1.4 if plan["sink"] > 1 else 1.0), 0.85, True
            )
    for _ in range(plan["bed"]):
        fur.place_floor_object(room, "bed")
    for _ in range(plan["toilet"]):
        fur.place_floor_object(room, "toilet")
    for _ in range(plan["couch"]):
        fur.place_floor_object(room, "couch")
    if cat in ("bedroom", "childs_room") and rng.random() < 0.7:
        fur.wall_fixture(room, "wardrobe", 0.6, (1.0, 2.0), 2.0, False)
    if cat == "home_office" or (cat in ("bedroom", "childs_room") and rng.random() < 0.3):
        rect = fur.wall_fixture(room, "desk", 0.65, (1.0, 1.5), 0.75, True)
        if rect is not None:
            side = _side_of(room.inner, rect)
            room.desk_rects.append((rect, side))
    for _ in range(plan["dining-table"]):
        if not fur.place_floor_object(room, "dining-table"):
            break
    for _ in range(plan["tv"]):
        fur.place_tv(room)
    for _ in range(plan["refrigerator"]):
        fur.place_floor_object(room, "refrigerator")
    for _ in range(plan["oven"]):
        fur.place_floor_object(room, "oven")
    for _ in range(plan["sink"]):
        fur.place_sink(room)
    for _ in range(plan["chair"]):
        if not fur.place_floor_object(room, "chair"):
            break
    # Storage that carries the small objects.
    wants_small = sum(plan[o] for o in ("book", "vase", "cup", "bottle"))
    if plan["book"] > 0 or (
        cat in ("living_room", "home_office", "playroom") and rng.random() < 0.5
    ):
        fur.wall_fixture(room, "shelf", 0.35, (0.8, 1.6), 1.8, True)
    if cat == "dining_room" and rng.random() < 0.5:
        fur.wall_fixture(room, "sideboard", 0.45, (1.2, 1.8), 0.85, True)
    if cat in ("lobby", "corridor") and wants_small and rng.random() < 0.6:
        fur.wall_fixture(room, "console", 0.35, (0.8, 1.2), 0.8, True)
    if cat in ("closet", "pantry_room", "storage_room", "garage") and rng.random() < 0.8:
        fur.wall_fixture(room, "shelf", 0.45, (1.0, 2.0), 1.8, True)
    if wants_small and not room.supports:
        fur.wall_fixture(room, "sideboard", 0.4, (0.8, 1.2), 0.8, True)
    for _ in range(plan["potted plant"]):
        _, _, height_m, z_stat = fur.size("potted plant")
        small = z_stat > 0.2 or height_m < 0.45
        if not (
            small and fur.place_on_support(room, "potted plant", _SMALL_SUPPORTS["potted plant"])
        ):
            fur.place_floor_object(room, "potted plant")
    for _ in range(plan["vase"]):
        _, _, height_m, z_stat = fur.size("vase")
        if z_stat < 0.15 and height_m >= 0.45:
            fur.place_floor_object(room, "vase")
        else:
            fur.place_on_support(room, "vase", _SMALL_SUPPORTS["vase"])
    for obj in ("book", "cup", "bottle"):
        for _ in range(plan[obj]):
            if not fur.place_on_support(room, obj, _SMALL_SUPPORTS[obj]):
                break
    for _ in range(plan["clock"]):
        if rng.random() < 0.8 or not fur.place_on_support(room, "clock", _SMALL_SUPPORTS["clock"]):
            fur.on_wall(room, "clock", (1.4, 2.0))


def _side_of(inner: Rect, rect: Rect) -> str:
    r0, r1, c0, c1 = inner
    if rect[0] == r0:
        return "S"
    if rect[1] == r1:
        return "N"
    if rect[2] == c0:
        return "W"
    return "E"


# ---- assembly -----------------------------------------------------------------------------------
def _attempt(
    seed: int,
    attempt: int,
    cfg: ProceduralConfig,
    stats: FurnitureStats,
    target_navigable_m2: float | None,
) -> House | None:
    rng = np.random.default_rng(np.random.SeedSequence([seed, attempt]))
    res = cfg.resolution_m
    if target_navigable_m2 is None:
        target = float(np.exp(rng.normal(np.log(cfg.median_navigable_m2), cfg.sigma_log_navigable)))
    else:
        target = float(target_navigable_m2)
    target = float(np.clip(target, cfg.min_navigable_m2 * 1.1, cfg.max_navigable_m2 * 0.9))
    # Walls and floor-standing furniture take about a fifth of the gross floor (measured).
    gross = target / 0.82
    specs = _sample_programme(rng, stats, gross, cfg)
    rooms = _transform(_layout(rng, specs, cfg), int(rng.integers(8)))
    if not cfg.min_rooms <= len(rooms) <= cfg.max_rooms:
        return None

    ext = max(1, round(cfg.exterior_wall_m / res))
    half = max(1, round(cfg.interior_wall_m / 2 / res))
    pad = ext + max(0, round(cfg.outside_margin_m / res))
    h = max(r[1] for _, rects in rooms for r in rects) + 2 * pad
    w = max(r[3] for _, rects in rooms for r in rects) + 2 * pad
    rooms = [
        (s, [(r[0] + pad, r[1] + pad, r[2] + pad, r[3] + pad) for r in rects]) for s, rects in rooms
    ]
    label = np.full((h, w), NO_INSTANCE, np.int32)
    for i, (_, rects) in enumerate(rooms):
        for r0, r1, c0, c1 in rects:
            label[r0:r1, c0:c1] = i
    footprint = label >= 0

    wall = np.zeros((h, w), bool)
    for d in range(1, half + 1):
        for axis in (0, 1):
            a = label
            b = np.roll(label, -d, axis=axis)
            diff = (a != b) & (a >= 0) & (b >= 0)
            if axis == 0:
                diff[-d:, :] = False
            else:
                diff[:, -d:] = False
            wall |= diff
            wall |= np.roll(diff, d, axis=axis)
    wall |= (
        ndimage.binary_dilation(footprint, np.ones((2 * ext + 1, 2 * ext + 1), bool)) & ~footprint
    )

    doors = _choose_doors(rng, rooms, cfg, half)
    if doors is None:
        return None
    keepout = np.zeros((h, w), bool)
    swing = round(0.9 / res)
    side_margin = round(0.1 / res)
    for door in doors:
        r0, r1 = door.rows
        c0, c1 = door.cols
        wall[r0:r1, c0:c1] = False
        if (r1 - r0) > (c1 - c0):  # vertical wall: opening runs along rows
            keepout[r0 - side_margin : r1 + side_margin, max(0, c0 - swing) : c1 + swing] = True
        else:
            keepout[max(0, r0 - swing) : r1 + swing, c0 - side_margin : c1 + side_margin] = True

    states = []
    for i, (s, rects) in enumerate(rooms):
        # Furniture goes in the main rect; an L-shaped room's wing stays open floor.
        r0, r1, c0, c1 = rects[0]
        inner = (r0 + half, r1 - half, c0 + half, c1 - half)
        states.append(_RoomState(i, s.category, inner))
    fur = _Furnisher(rng, stats, cfg, (h, w), keepout & footprint)
    if cfg.furniture:
        _furnish(fur, states, stats, cfg)

    obstacle = wall | fur.blocked
    navigable = footprint & ~obstacle
    room_map = np.where(footprint & ~wall, label, NO_INSTANCE).astype(np.int32)
    object_map = np.full((h, w), NO_INSTANCE, np.int32)
    objects = []
    # Floor-standing objects first, so that objects standing on them win the top-down view.
    ordered = sorted(fur.placed, key=lambda p: (not p.blocks_floor, p.z_min_m))
    for k, p in enumerate(ordered):
        r0, r1, c0, c1 = p.rect
        object_map[r0:r1, c0:c1] = k
        objects.append(ObjectInstance(k, p.category, p.z_min_m, p.z_max_m, p.room))
    visible = set(np.unique(object_map).tolist()) - {NO_INSTANCE}
    # Renumber so that every listed object owns at least one cell.
    remap = np.full(len(objects) + 1, NO_INSTANCE, np.int32)
    kept = []
    for o in objects:
        if o.instance_id in visible:
            remap[o.instance_id + 1] = len(kept)
            kept.append(replace(o, instance_id=len(kept)))
    object_map = remap[object_map + 1]

    house_rooms = tuple(Room(i, s.category) for i, (s, _) in enumerate(rooms))
    x0 = -round(w / 2) * res
    y0 = -round(h / 2) * res
    house = House(
        name=f"procedural-{seed}",
        resolution_m=res,
        origin_x_m=x0,
        origin_y_m=y0,
        navigable=navigable,
        obstacle=obstacle,
        room_map=room_map,
        rooms=house_rooms,
        object_map=object_map,
        objects=tuple(kept),
        wall_height_m=cfg.wall_height_m,
        source="procedural",
        meta={
            "generator": GENERATOR,
            "seed": seed,
            "attempt": attempt,
            "target_navigable_m2": round(target, 2),
            "stats_date": stats.provenance.get("date"),
            "fixtures": fur.fixtures,
            "doors": [[d.a, d.b, *d.rows, *d.cols, int(d.opening)] for d in doors],
        },
    )
    if not cfg.min_navigable_m2 <= house.navigable_area_m2 <= cfg.max_navigable_m2:
        return None
    if not is_connected_for_agent(house, cfg.agent_radius_m):
        return None
    return house


def generate_house(
    seed: int,
    config: ProceduralConfig | None = None,
    stats: FurnitureStats | None = None,
    *,
    target_navigable_m2: float | None = None,
) -> House:
    """The procedural house of ``seed`` (a non-negative integer); same seed, same house.

    ``target_navigable_m2`` overrides the drawn size (the result lands near it, not on it).
    Raises :class:`GenerationError` when no attempt meets the constraints.
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    cfg = config or ProceduralConfig()
    stats = stats or _default_stats()
    for attempt in range(cfg.max_attempts):
        house = _attempt(int(seed), attempt, cfg, stats, target_navigable_m2)
        if house is not None:
            return house
    raise GenerationError(
        f"seed {seed}: no house met the constraints in {cfg.max_attempts} attempts "
        f"({cfg.min_navigable_m2}-{cfg.max_navigable_m2} m2, {cfg.min_rooms}-{cfg.max_rooms} rooms)"
    )


_STATS_CACHE: list[FurnitureStats] = []


def _default_stats() -> FurnitureStats:
    if not _STATS_CACHE:
        _STATS_CACHE.append(FurnitureStats.load())
    return _STATS_CACHE[0]
