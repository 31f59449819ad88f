"""Object shapes made of a few boxes, inside each instance's own box.

Consumes one object instance's footprint (its cells, cut to its bounding box), its height range
``[z_min_m, z_max_m]`` and which side of it is its back; produces :class:`Part` records (a name
for the material, the cells it covers, its height range) for the scene builder
(:mod:`lrognav.world.scene`) to turn into meshes.

The six goal categories get shapes a detector can tell apart (the rest stay prisms):
- chair: four legs, a seat at sitting height, a back along the back side;
- couch: feet, a base, seat cushions, a back and two arms;
- bed: legs, a frame, a mattress, pillows at the head end, a head board along the back side;
- toilet: a pedestal, a bowl with a seat, a tank along the back side;
- tv: a thin panel with its screen facing out, on a foot and neck when it stands on furniture;
- potted plant: a pot, a stem and a two-tier bush of foliage.

Invariant: every part lies inside the instance's cells and height range, so the object map, the
map channels, the goal geometry and what occupies each cell are unchanged; only what is drawn
inside the box changes (depth and labels can only grow farther, never nearer, than the prism's).
Part cells are whole grid cells (5 cm): a leg is one cell. Footprints too small for a shape (or
categories without one) are the plain prism, part ``"body"``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

OBJECT_SHAPES: tuple[str, ...] = ("parts", "prisms")
DEFAULT_OBJECT_SHAPES = "parts"
SIDES = ("S", "N", "W", "E")  # rows grow north: S = row 0 side, W = column 0 side


def check_object_shapes(shapes: str) -> str:
    """``shapes`` itself, or one ValueError naming the choices."""
    if shapes not in OBJECT_SHAPES:
        raise ValueError(
            f"unknown object shapes {shapes!r}; expected one of {', '.join(OBJECT_SHAPES)}"
        )
    return shapes


@dataclass(frozen=True)
class Part:
    """``cells``: bool mask shaped like the instance's bounding box; heights in world metres."""

    name: str
    cells: np.ndarray
    z0_m: float
    z1_m: float


def _band(
    grid: np.ndarray, r0: int, c0: int, r1: int, c1: int, side: str, depth: int
) -> np.ndarray:
    """The ``depth`` cells just outside one side of a box; outside the grid reads True."""
    pad = np.pad(grid, depth, constant_values=True)
    r0, c0, r1, c1 = r0 + depth, c0 + depth, r1 + depth, c1 + depth
    if side == "S":
        return pad[r0 - depth : r0, c0:c1]
    if side == "N":
        return pad[r1 : r1 + depth, c0:c1]
    if side == "W":
        return pad[r0:r1, c0 - depth : c0]
    return pad[r0:r1, c1 : c1 + depth]


def back_side(
    category: str,
    bounds: tuple[int, int, int, int],
    blocked: np.ndarray,
    tables: np.ndarray | None = None,
) -> str:
    """The side an object turns its back to (``"S" | "N" | "W" | "E"``).

    ``bounds``: ``(row0, col0, row1, col1)``; ``blocked``: wall cells and the void outside the
    floor (not furniture: a TV's stand lies in front of it); ``tables``: table and desk cells.
    Beds and toilets put their head or tank on a short side, couches and TVs their back on a long
    side, each the one with most blocked cells just behind it (against the wall); a chair faces
    a table it touches, else turns its back to the wall.
    """
    r0, c0, r1, c1 = bounds
    n_rows, n_cols = r1 - r0, c1 - c0
    across_rows = ("S", "N")  # sides as long as the box is wide (n_cols)
    candidates: tuple[str, ...] = SIDES
    if category in ("bed", "toilet") and n_rows != n_cols:
        candidates = across_rows if n_cols < n_rows else ("W", "E")
    elif category in ("couch", "tv") and n_rows != n_cols:
        candidates = across_rows if n_cols > n_rows else ("W", "E")
    opposite = {"S": "N", "N": "S", "W": "E", "E": "W"}
    if category == "chair" and tables is not None:
        touch = [float(_band(tables, r0, c0, r1, c1, s, 2).mean()) for s in SIDES]
        if max(touch) > 0.0:
            return opposite[SIDES[int(np.argmax(touch))]]
    score = [float(_band(blocked, r0, c0, r1, c1, s, 2).mean()) for s in candidates]
    return candidates[int(np.argmax(score))]


class _Oriented:
    """Boxes given in the object's own frame: depth ``d`` from the back (0) to the front, width
    ``w`` across; each comes out as a mask in grid orientation, cut to the instance's cells."""

    def __init__(self, cells: np.ndarray, back: str, resolution_m: float) -> None:
        self.cells = cells
        self.back = back
        self.res = resolution_m
        n_rows, n_cols = cells.shape
        self.nd, self.nw = (n_rows, n_cols) if back in ("S", "N") else (n_cols, n_rows)

    def n(self, length_m: float) -> int:
        """Whole cells for a length, at least one."""
        return max(1, int(round(length_m / self.res)))

    def box(self, d0: int, d1: int, w0: int, w1: int) -> np.ndarray:
        m = np.zeros((self.nd, self.nw), bool)
        m[max(0, d0) : min(self.nd, d1), max(0, w0) : min(self.nw, w1)] = True
        if self.back == "N":
            m = m[::-1]
        elif self.back == "W":
            m = m.T
        elif self.back == "E":
            m = m.T[:, ::-1]
        return np.ascontiguousarray(m) & self.cells

    def all(self) -> np.ndarray:
        return self.cells.copy()

    def corners(self) -> np.ndarray:
        out = np.zeros_like(self.cells)
        for d in (0, self.nd - 1):
            for w in (0, self.nw - 1):
                out |= self.box(d, d + 1, w, w + 1)
        return out


def object_parts(
    category: str,
    cells: np.ndarray,
    z_min_m: float,
    z_max_m: float,
    resolution_m: float,
    back: str = "S",
    on_support: bool = False,
) -> list[Part]:
    """The parts of one instance (see the module docstring); the prism where no shape fits."""
    cells = np.asarray(cells, bool)
    prism = [Part("body", cells, z_min_m, z_max_m)]
    f = _Oriented(cells, back, resolution_m)
    h = z_max_m - z_min_m
    build = _SHAPES.get(category)
    if build is None:
        return prism
    raw = build(f, h, on_support)
    if raw is None:
        return prism
    parts = []
    for name, mask, z0, z1 in raw:
        z0, z1 = max(0.0, z0), min(h, z1)
        if z1 - z0 > 1e-6 and mask.any():
            parts.append(Part(name, mask, z_min_m + z0, z_min_m + z1))
    return parts or prism


# Each builder: (frame, height, on_support) -> [(part, mask, z0, z1)] in metres above z_min, or
# None when the footprint is too small for the shape.
def _chair(f: _Oriented, h: float, on_support: bool):
    if f.nd < 4 or f.nw < 4 or h < 0.5:
        return None
    seat = min(0.47, 0.55 * h)
    return [
        ("legs", f.corners(), 0.0, seat - 0.05),
        ("body", f.all(), seat - 0.05, seat),
        ("body", f.box(0, f.n(0.06), 0, f.nw), seat, h),
    ]


def _couch(f: _Oriented, h: float, on_support: bool):
    if f.nd < 8 or f.nw < 10 or h < 0.55:
        return None
    back_d, arm_w = f.n(0.2), f.n(0.15)
    base = min(0.28, 0.35 * h)
    cushion = min(0.45, 0.55 * h)
    return [
        ("legs", f.corners(), 0.0, 0.08),
        ("body", f.all(), 0.08, base),
        ("cushions", f.box(back_d, f.nd, arm_w, f.nw - arm_w), base, cushion),
        ("body", f.box(0, back_d, 0, f.nw), base, h),
        ("body", f.box(0, f.nd, 0, arm_w), base, min(h, cushion + 0.18)),
        ("body", f.box(0, f.nd, f.nw - arm_w, f.nw), base, min(h, cushion + 0.18)),
    ]


def _bed(f: _Oriented, h: float, on_support: bool):
    if f.nd < 10 or f.nw < 10 or h < 0.4:
        return None
    head = f.n(0.06)
    frame_top = min(0.3, 0.6 * h)
    mattress = min(0.55, frame_top + 0.6 * (h - frame_top))
    parts = [
        ("frame", f.box(0, head, 0, f.nw), 0.0, h),
        ("frame", f.corners(), 0.0, 0.1),
        ("frame", f.box(head, f.nd, 0, f.nw), 0.1, frame_top),
        ("mattress", f.box(head, f.nd, 0, f.nw), frame_top, mattress),
        (
            "blanket",
            f.box(head + int(0.4 * (f.nd - head)), f.nd, 0, f.nw),
            mattress,
            mattress + 0.02,
        ),
    ]
    if h - mattress >= 0.05:
        pillow_d, edge, gap = f.n(0.35), f.n(0.08), f.n(0.05)
        if f.nw >= 24:  # two pillows on a double bed
            mid = f.nw // 2
            spans = [(edge, mid - gap // 2 - 1), (mid + gap // 2 + 1, f.nw - edge)]
        else:
            spans = [(edge, f.nw - edge)]
        for w0, w1 in spans:
            parts.append(
                ("pillows", f.box(head, head + pillow_d, w0, w1), mattress, mattress + 0.1)
            )
    return parts


def _toilet(f: _Oriented, h: float, on_support: bool):
    if f.nd < 8 or f.nw < 6 or h < 0.5:
        return None
    tank_d, inset = f.n(0.18), f.n(0.07)
    bowl = min(0.4, 0.55 * h)
    return [
        ("body", f.box(f.n(0.1), f.nd - f.n(0.12), inset, f.nw - inset), 0.0, bowl - 0.1),
        ("body", f.box(tank_d // 2, f.nd, 0, f.nw), bowl - 0.1, bowl),
        ("seat", f.box(tank_d, f.nd, 0, f.nw), bowl, bowl + 0.03),
        ("tank", f.box(0, tank_d, 0, f.nw), bowl - 0.1, h),
    ]


def _tv(f: _Oriented, h: float, on_support: bool):
    if f.nw < 6 or h < 0.2:
        return None
    foot = 0.08 if on_support else 0.0
    parts = [("frame", f.box(0, 1, 0, f.nw), foot, h)]
    if f.nd >= 2:
        parts.append(("screen", f.box(1, 2, 1, f.nw - 1), foot + 0.04, h - 0.04))
    if on_support:
        mid = f.nw // 2
        neck = max(1, f.nw // 12)
        parts.append(("frame", f.box(0, f.nd, int(0.3 * f.nw), int(0.7 * f.nw) + 1), 0.0, 0.025))
        parts.append(("frame", f.box(0, 1, mid - neck, mid + neck), 0.0, foot))
    return parts


def _plant(f: _Oriented, h: float, on_support: bool):
    if f.nd < 3 or f.nw < 3 or h < 0.2:
        return None
    pot = float(np.clip(0.3 * h, 0.08, 0.4))
    k = 1 if min(f.nd, f.nw) >= 5 else 0
    leaves = h - pot
    stem_top = pot + 0.15 * leaves
    crown = pot + 0.7 * leaves
    md, mw = f.nd // 2, f.nw // 2
    top_inset = min(2, (min(f.nd, f.nw) - 1) // 2)
    return [
        ("pot", f.box(k, f.nd - k, k, f.nw - k), 0.0, pot),
        ("foliage", f.box(md - 1, md + 1, mw - 1, mw + 1), pot, stem_top),
        ("foliage", f.all(), stem_top, crown),
        ("foliage", f.box(top_inset, f.nd - top_inset, top_inset, f.nw - top_inset), crown, h),
    ]


_SHAPES = {
    "chair": _chair,
    "couch": _couch,
    "bed": _bed,
    "toilet": _toilet,
    "tv": _tv,
    "potted plant": _plant,
}
