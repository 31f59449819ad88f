"""The floor plan on the grid: rooms, walls and doors.

Consumes the rooms' rects (:mod:`lrognav.world.procedural.layout`), the config and a generator;
produces a :class:`FloorPlan`: the room of each cell, 10 cm interior and 15 cm exterior walls,
doors on a cheapest spanning tree of the room adjacency graph plus open-plan extras, and the
cells in front of the doors that furniture keeps clear.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from lrognav.world.house import NO_INSTANCE
from lrognav.world.procedural.config import ProceduralConfig
from lrognav.world.procedural.layout import Rect, RoomRects
from lrognav.world.procedural.programme import Spec

_LEAF_ROOMS = {"bathroom", "closet", "pantry_room", "storage_room", "utility_room", "garage"}
_OPEN_PLAN = {"living_room", "dining_room", "kitchen", "lobby", "corridor", "television_room"}


@dataclass
class Door:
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


def _edge_cost(sa: Spec, sb: Spec) -> float:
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


@dataclass
class FloorPlan:
    """The rooms on the grid, with their walls (doors cut) and the cells the doors keep clear.

    ``label``: index of the room in ``rooms`` per cell, ``NO_INSTANCE`` outside; ``footprint``:
    the cells of some room (walls between rooms included); ``keepout``: door swing areas.
    """

    rooms: RoomRects
    label: np.ndarray
    footprint: np.ndarray
    wall: np.ndarray
    keepout: np.ndarray
    doors: list[Door]
    half_wall: int

    @property
    def shape(self) -> tuple[int, int]:
        h, w = self.label.shape
        return h, w


def floor_plan(
    rng: np.random.Generator, rooms: RoomRects, cfg: ProceduralConfig
) -> FloorPlan | None:
    """The rooms padded onto a grid with walls and doors; None when no door tree joins them."""
    res = cfg.resolution_m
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
    wall = _walls(label, footprint, half, ext)
    doors = choose_doors(rng, rooms, cfg, half)
    if doors is None:
        return None
    keepout = _cut_doors(wall, doors, res)
    return FloorPlan(rooms, label, footprint, wall, keepout, doors, half)


def _walls(label: np.ndarray, footprint: np.ndarray, half: int, ext: int) -> np.ndarray:
    """Interior walls ``half`` cells either side of a room boundary, exterior walls ``ext`` out."""
    wall = np.zeros(label.shape, bool)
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
    return wall


def _cut_doors(wall: np.ndarray, doors: list[Door], res: float) -> np.ndarray:
    """Open the doors in ``wall`` (in place); returns the cells their swing keeps clear."""
    keepout = np.zeros(wall.shape, bool)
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
    return keepout


def choose_doors(
    rng: np.random.Generator,
    rooms: RoomRects,
    cfg: ProceduralConfig,
    half_wall: int,
) -> list[Door] | None:
    """Doors on a cheapest spanning tree of the adjacency graph, plus open-plan extras."""
    res = cfg.resolution_m
    margin = half_wall + round(0.12 / res)
    door_lo, door_hi = (round(w / res) for w in cfg.door_width_m)
    edges = _adjacency(rooms, door_lo + 2 * margin)
    specs = [s for s, _ in rooms]
    cats = [s.category for s in specs]
    tree = _spanning_tree(rng, specs, edges)
    if tree is None:
        return None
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
            doors.append(Door(i, j, along, across, opening))
        else:
            doors.append(Door(i, j, across, along, opening))
    return doors


def _adjacency(rooms: RoomRects, min_edge: int) -> dict[tuple[int, int], tuple[str, int, int, int]]:
    """The longest shared boundary of each pair of rooms ``(i, j)``, i < j, long enough for a door."""
    edges: dict[tuple[int, int], tuple[str, int, int, int]] = {}
    for i in range(len(rooms)):
        for j in range(i + 1, len(rooms)):
            best = None
            for ra in rooms[i][1]:
                for rb in rooms[j][1]:
                    e = _shared_edge(ra, rb)
                    if e is not None and (best is None or e[3] - e[2] > best[3] - best[2]):
                        best = e
            if best is not None and best[3] - best[2] >= min_edge:
                edges[(i, j)] = best
    return edges


def _spanning_tree(
    rng: np.random.Generator,
    specs: list[Spec],
    edges: dict[tuple[int, int], tuple[str, int, int, int]],
) -> list[tuple[int, int]] | None:
    """A cheapest tree from the corridor (or living room) out; None when a room is cut off."""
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
    while len(in_tree) < len(specs):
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
    return tree
