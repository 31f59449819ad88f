"""Placement of the Gibson objects and their boxes (sizes from the statistics, clamped).

:class:`ObjectPlacer` puts beds, couches, toilets, tables, chairs, ... on the floor, small objects
on supports and clocks and TVs on walls; each placement is an axis-aligned box (cells, heights).
:func:`object_layers` turns the placed boxes into the house's instance map and objects.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from lrognav.world.house import NO_INSTANCE, ObjectInstance
from lrognav.world.procedural.canvas import PLACEMENT_TRIES, Canvas, Placed, RoomState, Support
from lrognav.world.procedural.layout import Rect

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


class ObjectPlacer(Canvas):
    """Places the Gibson objects: on the floor, on supports, on walls, with their boxes."""

    # -- boxes --
    def size(self, category: str) -> tuple[float, float, float, float]:
        s = self.stats.sample_size(self.rng, category)
        (l0, l1), (s0, s1), (h0, h1) = _SIZE_BOUNDS_M[category]
        long_m = float(np.clip(s.long_m, l0, l1))
        short_m = float(np.clip(s.short_m, s0, min(s1, long_m)))
        return long_m, short_m, float(np.clip(s.height_m, h0, h1)), s.z_min_m

    # -- objects --
    def place_floor_object(self, room: RoomState, category: str) -> bool:
        long_m, short_m, height_m, _ = self.size(category)
        length, breadth = self.cells(long_m), self.cells(short_m)
        if category == "bed":
            return self._bed(room, length, breadth, height_m)
        if category == "couch":
            return self._couch(room, length, breadth, long_m, height_m)
        if category == "toilet":
            got = self.against_wall(room, length, breadth)
            return self._stand(room, category, got, height_m)
        if category in ("refrigerator", "oven"):
            got = self.against_wall(room, breadth, length if category == "oven" else breadth)
            return self._stand(room, category, got, height_m)
        if category == "dining-table":
            return self._dining_table(room, length, breadth, height_m)
        if category == "chair":
            return self._chair(room, long_m, short_m, height_m)
        if category in ("potted plant", "vase"):
            got = self.against_wall(room, breadth, breadth, corner=self.rng.random() < 0.7)
            return self._stand(room, category, got, height_m)
        return False

    def _stand(
        self, room: RoomState, category: str, got: tuple[Rect, str] | None, height_m: float
    ) -> bool:
        """Record a floor-standing object where :meth:`against_wall` found room, if it did."""
        if got is None:
            return False
        self.add(room, category, got[0], 0.0, height_m, True)
        return True

    def _bed(self, room: RoomState, length: int, breadth: int, height_m: float) -> bool:
        got = self.against_wall(room, length, breadth, front_clearance=False)
        if got is None and breadth > self.cells(1.0):
            breadth = self.cells(
                self.rng.uniform(0.9, 1.0)
            )  # a single bed fits where a double does not
            got = self.against_wall(room, length, breadth, front_clearance=False)
        if got is None:
            return False
        rect, side = got
        self.add(room, "bed", rect, 0.0, height_m, True)
        room.bed_rects.append(rect)
        self._nightstands(room, rect, side)
        return True

    def _couch(
        self, room: RoomState, length: int, breadth: int, long_m: float, height_m: float
    ) -> bool:
        sides = "SNWE"
        if room.couch_rects and self.rng.random() < 0.8:
            # A second couch faces or flanks the first rather than lining up beside it.
            sides = sides.replace(room.couch_rects[0][1], "")
        got = self.against_wall(room, breadth, length, sides=sides)
        if got is None:
            return False
        rect, side = got
        self.add(room, "couch", rect, 0.0, height_m, True)
        room.couch_rects.append((rect, side))
        if len(room.couch_rects) == 1 and self.rng.random() < 0.7:
            d, w = self.cells(self.rng.uniform(0.45, 0.6)), self.cells(min(long_m * 0.6, 1.2))
            ct = self.in_front(rect, side, self.cells(0.4), d, w)
            if self.inside(room, ct) and self.block(room, ct):
                self.fixture(room, "coffee_table", ct, 0.45, True)
        return True

    def _nightstands(self, room: RoomState, bed: Rect, side: str) -> None:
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

    def _dining_table(self, room: RoomState, length: int, breadth: int, height_m: float) -> bool:
        r0, r1, c0, c1 = room.inner
        ring = self.cells(0.55)
        for _ in range(PLACEMENT_TRIES):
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
                room.supports.append(Support("dining-table", rect, height_m, np.zeros(shape, bool)))
                return True
        return False

    def _chair_slots(self, room: RoomState, c: int) -> list[Rect]:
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

    def _chair(self, room: RoomState, long_m: float, short_m: float, height_m: float) -> bool:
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

    def place_on_support(self, room: RoomState, category: str, kinds: tuple[str, ...]) -> bool:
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

    def place_sink(self, room: RoomState, allow_new_vanity: bool = True) -> bool:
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

    def on_wall(self, room: RoomState, category: str, z_range: tuple[float, float]) -> bool:
        """A wall-mounted object: one cell deep along a wall, above head height; floor stays free."""
        long_m, short_m, height_m, z_stat = self.size(category)
        w = self.cells(long_m)
        d = max(1, self.cells(short_m))
        for _ in range(PLACEMENT_TRIES):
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

    def place_tv(self, room: RoomState) -> bool:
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


def object_layers(
    placed: list[Placed], shape: tuple[int, int]
) -> tuple[np.ndarray, tuple[ObjectInstance, ...]]:
    """The instance map and the objects of the placed boxes; every listed object owns a cell."""
    object_map = np.full(shape, NO_INSTANCE, np.int32)
    objects = []
    # Floor-standing objects first, so that objects standing on them win the top-down view.
    ordered = sorted(placed, key=lambda p: (not p.blocks_floor, p.z_min_m))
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
    return remap[object_map + 1], tuple(kept)
