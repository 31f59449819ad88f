"""The floor plan in room rectangles: columns, bands, corridor and the square's symmetries.

Consumes the room programme (:class:`~lrognav.world.procedural.programme.Spec`) and a
generator; produces each room's rects (half-open cells) in the plan's frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lrognav.world.procedural.config import ProceduralConfig
from lrognav.world.procedural.programme import Spec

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

Rect = tuple[int, int, int, int]  # row0, row1, col0, col1 (half-open cells)


@dataclass
class _Column:
    host: Spec
    back: Spec | None = None

    @property
    def area_m2(self) -> float:
        return self.host.area_m2 + (self.back.area_m2 if self.back else 0.0)


def _min_side(category: str) -> float:
    return _MIN_SIDE_M.get(category, _DEFAULT_MIN_SIDE_M)


def _make_columns(rng: np.random.Generator, specs: list[Spec]) -> list[_Column]:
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
) -> tuple[list[tuple[Spec, list[Rect]]], int]:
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
) -> tuple[list[tuple[Spec, list[Rect]]], int]:
    """Rooms of a band of columns starting at column ``x0``; returns them and the end column."""
    out: list[tuple[Spec, list[Rect]]] = []
    x = x0
    for col in cols:
        rooms, w = _column_rects(rng, col, x, depth, row0, back_low, res)
        out.extend(rooms)
        x += w
    return out, x


RoomRects = list[tuple[Spec, list[Rect]]]


def room_rects(rng: np.random.Generator, specs: list[Spec], cfg: ProceduralConfig) -> RoomRects:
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
        corridor = Spec("corridor", (c1 - c0) * corridor_w * res * res, rid=len(specs))
        rooms.append((corridor, [(depth_q, depth_q + corridor_w, c0, c1)]))
    # Shift so that every index is non-negative.
    min_r = min(r[0] for _, rects in rooms for r in rects)
    min_c = min(r[2] for _, rects in rooms for r in rects)
    return [
        (s, [(r[0] - min_r, r[1] - min_r, r[2] - min_c, r[3] - min_c) for r in rects])
        for s, rects in rooms
    ]


def transform(rooms: RoomRects, k: int) -> RoomRects:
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
