"""The canvas furniture is placed on: blocked cells, placed objects and fixtures, room states.

Consumes the grid shape, the door keep-out cells, a generator, the furniture statistics and the
config; :class:`Canvas` answers where a rect fits (against a wall, in front of a piece) without
splitting a room for the agent, and records what was placed.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage

from lrognav.world.furniture_stats import FurnitureStats
from lrognav.world.procedural.config import ProceduralConfig
from lrognav.world.procedural.free_space import agent_free_space
from lrognav.world.procedural.layout import Rect

PLACEMENT_TRIES = 12


@dataclass
class Support:
    kind: str
    rect: Rect
    top_m: float
    used: np.ndarray


@dataclass
class Placed:
    category: str
    rect: Rect
    z_min_m: float
    z_max_m: float
    room: int
    blocks_floor: bool


@dataclass
class RoomState:
    rid: int
    category: str
    inner: Rect
    supports: list[Support] = field(default_factory=list)
    bed_rects: list[Rect] = field(default_factory=list)
    couch_rects: list[tuple[Rect, str]] = field(default_factory=list)
    desk_rects: list[tuple[Rect, str]] = field(default_factory=list)
    tables: list[Rect] = field(default_factory=list)

    @property
    def area_m2_cells(self) -> int:
        r0, r1, c0, c1 = self.inner
        return (r1 - r0) * (c1 - c0)


class Canvas:
    """The floor being furnished: what is blocked, what was placed, where the agent still fits."""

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
        self.placed: list[Placed] = []
        self.fixtures: list[list] = []
        self.wall_used = np.zeros(shape, bool)
        self.r_cells = int(np.ceil(cfg.agent_radius_m / cfg.resolution_m - 1e-9))

    # -- geometry --
    def cells(self, metres: float) -> int:
        return max(1, int(round(metres / self.res)))

    def _free(self, rect: Rect, allow_keepout: bool = False) -> bool:
        r0, r1, c0, c1 = rect
        if self.blocked[r0:r1, c0:c1].any():
            return False
        return allow_keepout or not self.keepout[r0:r1, c0:c1].any()

    def _room_ok(self, room: RoomState) -> bool:
        r0, r1, c0, c1 = room.inner
        free = ~self.blocked[r0:r1, c0:c1]
        eroded = agent_free_space(free, self.res, self.cfg.agent_radius_m)
        _, n = ndimage.label(eroded)
        return n == 1

    def block(self, room: RoomState, rect: Rect, check: bool = True) -> bool:
        """Mark a rect as floor-standing furniture; undo and refuse if the room splits."""
        if not self._free(rect):
            return False
        r0, r1, c0, c1 = rect
        self.blocked[r0:r1, c0:c1] = True
        if check and not self._room_ok(room):
            self.blocked[r0:r1, c0:c1] = False
            return False
        return True

    def _wall_rect(self, room: RoomState, side: str, depth: int, width: int, offset: int) -> Rect:
        r0, r1, c0, c1 = room.inner
        if side == "S":
            return (r0, r0 + depth, c0 + offset, c0 + offset + width)
        if side == "N":
            return (r1 - depth, r1, c0 + offset, c0 + offset + width)
        if side == "W":
            return (r0 + offset, r0 + offset + width, c0, c0 + depth)
        return (r0 + offset, r0 + offset + width, c1 - depth, c1)

    def side_length(self, room: RoomState, side: str) -> int:
        r0, r1, c0, c1 = room.inner
        return c1 - c0 if side in "SN" else r1 - r0

    def depth_room(self, room: RoomState, side: str) -> int:
        r0, r1, c0, c1 = room.inner
        return r1 - r0 if side in "SN" else c1 - c0

    def against_wall(
        self,
        room: RoomState,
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
            if connectivity_tests >= PLACEMENT_TRIES:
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

    def inside(self, room: RoomState, rect: Rect) -> bool:
        r0, r1, c0, c1 = room.inner
        return r0 <= rect[0] and rect[1] <= r1 and c0 <= rect[2] and rect[3] <= c1

    # -- bookkeeping --
    def fixture(self, room: RoomState, kind: str, rect: Rect, top_m: float, support: bool) -> None:
        self.fixtures.append([kind, *map(int, rect), round(top_m, 3)])
        if support:
            shape = (rect[1] - rect[0], rect[3] - rect[2])
            room.supports.append(Support(kind, rect, top_m, np.zeros(shape, bool)))

    def add(
        self, room: RoomState, category: str, rect: Rect, z0: float, z1: float, floor: bool
    ) -> None:
        self.placed.append(
            Placed(category, rect, round(z0, 3), round(max(z1, z0 + 0.02), 3), room.rid, floor)
        )
