"""Furnishing: what each room holds (counts from the statistics) and the order it is placed in.

Consumes the rooms, the furniture statistics and the config; fills a :class:`Furnisher`'s canvas:
anchors against walls first (kitchen counters, beds, toilets, couches), then tables and chairs,
storage that carries small objects, the small objects, clocks on walls.
"""

from __future__ import annotations

import numpy as np

from lrognav.categories import GOAL_CATEGORIES
from lrognav.world.furniture_stats import FurnitureStats
from lrognav.world.procedural.canvas import RoomState
from lrognav.world.procedural.config import ProceduralConfig
from lrognav.world.procedural.layout import Rect
from lrognav.world.procedural.objects import ObjectPlacer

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


class Furnisher(ObjectPlacer):
    """Places fixtures and objects room by room on the canvas; keeps every room passable."""

    # -- fixtures per room --
    def kitchen_counter(self, room: RoomState, want_fridge: int, want_oven: int) -> tuple[int, int]:
        """A counter run along one wall with the fridge at an end and the oven in it."""
        depth = self.cells(0.6)
        sides = sorted("SNWE", key=lambda s: -self.side_length(room, s))
        placed_fridge = placed_oven = 0
        for side in sides[:2] if self.rng.random() < 0.5 else sides[:1]:
            if self.depth_room(room, side) < depth + 2 * self.r_cells + 4:
                continue
            for k0, k1 in self._free_runs(room, side, depth):
                if k1 - k0 < self.cells(0.9):
                    continue
                pieces, got_fridge, got_oven = self._counter_pieces(
                    k0, k1, placed_fridge < want_fridge, placed_oven < want_oven
                )
                placed_fridge += got_fridge
                placed_oven += got_oven
                self._build_counter(room, side, depth, pieces)
        return placed_fridge, placed_oven

    def _free_runs(self, room: RoomState, side: str, depth: int) -> list[tuple[int, int]]:
        """Free stretches ``[k0, k1)`` of a wall (doors keep their swing area clear)."""
        length = self.side_length(room, side)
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
        return runs

    def _counter_pieces(
        self, a: int, b: int, want_fridge: bool, want_oven: bool
    ) -> tuple[list[tuple[str, int, int]], int, int]:
        """The pieces of one counter run ``[a, b)``: (kind, start, end), fridge and oven placed."""
        pieces: list[tuple[str, int, int]] = []
        got_fridge = got_oven = 0
        if want_fridge and b - a >= self.cells(1.6):
            fw = self.cells(self.size("refrigerator")[1])
            if self.rng.random() < 0.5:
                pieces.append(("refrigerator", a, a + fw))
                a += fw
            else:
                pieces.append(("refrigerator", b - fw, b))
                b -= fw
            got_fridge = 1
        if want_oven and b - a >= self.cells(1.5):
            ow = self.cells(0.6)
            o = int(self.rng.integers(a + self.cells(0.3), b - ow - self.cells(0.3) + 1))
            pieces += [("counter", a, o), ("oven", o, o + ow), ("counter", o + ow, b)]
            got_oven = 1
        else:
            pieces.append(("counter", a, b))
        return pieces, got_fridge, got_oven

    def _build_counter(
        self, room: RoomState, side: str, depth: int, pieces: list[tuple[str, int, int]]
    ) -> None:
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

    def wall_fixture(
        self,
        room: RoomState,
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


def furnish(
    fur: Furnisher, rooms: list[RoomState], stats: FurnitureStats, cfg: ProceduralConfig
) -> None:
    """Draw each room's object counts, then place them room by room (the canvas is ``fur``)."""
    plans = {room.rid: _room_plan(fur, room, stats, cfg) for room in rooms}
    if cfg.ensure_goal_categories:
        _plan_missing_goals(plans, rooms, stats)
    for room in rooms:
        _furnish_room(fur, room, plans[room.rid])
    if cfg.ensure_goal_categories:
        _place_missing_goals(fur, rooms, stats)


def _room_plan(
    fur: Furnisher, room: RoomState, stats: FurnitureStats, cfg: ProceduralConfig
) -> dict[str, int]:
    """How many of each Gibson object ``room`` gets."""
    rng = fur.rng
    objects = list(stats.table["objects"])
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
    return plan


def _plan_missing_goals(
    plans: dict[int, dict[str, int]], rooms: list[RoomState], stats: FurnitureStats
) -> None:
    """One of each goal category no room drew, in the room most likely to hold it."""
    for goal in GOAL_CATEGORIES:
        if any(plans[r.rid][goal] for r in rooms):
            continue
        best = max(rooms, key=lambda r: (stats.mean_count(r.category, goal), r.area_m2_cells))
        plans[best.rid][goal] = 1


def _place_missing_goals(fur: Furnisher, rooms: list[RoomState], stats: FurnitureStats) -> None:
    """A goal category that did not fit where it was planned goes to the next likeliest room."""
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


def _furnish_room(fur: Furnisher, room: RoomState, plan: dict[str, int]) -> None:
    # Anchors first: they need the long free walls.
    _wall_anchors(fur, room, plan)
    _floor_anchors(fur, room, plan)
    _tables_and_appliances(fur, room, plan)
    # Storage that carries the small objects.
    _storage(fur, room, plan)
    _small_objects(fur, room, plan)


def _wall_anchors(fur: Furnisher, room: RoomState, plan: dict[str, int]) -> None:
    """Kitchen counters (with the fridge and oven), utility counters, bathtubs and vanities."""
    rng = fur.rng
    cat = room.category
    area_m2 = room.area_m2_cells * fur.res**2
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


def _floor_anchors(fur: Furnisher, room: RoomState, plan: dict[str, int]) -> None:
    """Beds, toilets and couches, then wardrobes and desks."""
    rng = fur.rng
    cat = room.category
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


def _tables_and_appliances(fur: Furnisher, room: RoomState, plan: dict[str, int]) -> None:
    """Dining tables, TVs, the fridges and ovens not in a counter run, sinks, chairs."""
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


def _storage(fur: Furnisher, room: RoomState, plan: dict[str, int]) -> None:
    """Shelves, sideboards and consoles: the supports the small objects stand on."""
    rng = fur.rng
    cat = room.category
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


def _small_objects(fur: Furnisher, room: RoomState, plan: dict[str, int]) -> None:
    """Plants and vases (on the floor or a support), books, cups and bottles, clocks."""
    rng = fur.rng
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
