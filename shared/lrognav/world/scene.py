"""House -> MuJoCo scene (MJCF built in memory plus mesh arrays) for the renderer.

Consumes a :class:`~lrognav.world.house.House` and its look (:mod:`lrognav.world.appearance`:
every material and the lights); produces a :class:`SceneDescription`: the MJCF
text (materials, textures, lights, ground, camera), the meshes as numpy arrays (attached through
``mujoco.MjSpec``, because printing a Gibson floor's 100k vertex coordinates into XML takes half a
second), and per geom, in MuJoCo geom-id order, the label the segmentation pass must report
(``LABEL_OFFSET + category index`` for objects, ``LABEL_NONE`` for floors, walls and supports).
Nothing here opens a GL context; :mod:`lrognav.world.render` does.

Geometry, in world coordinates (x east, y north, z up, metres):
- a ground plane just below z = 0 under the whole grid, in the default floor material (navigable
  cells outside any room), and the open floor of each room at z = 0 (its material per room in
  the random look, per room category in the category look);
- obstacle cells listed as furniture in ``house.meta["fixtures"]`` (procedural houses: counters,
  wardrobes, nightstands, ... as ``[kind, row0, row1, col0, col1, top_m]``) become boxes from 0
  to their ``top_m``, one material per kind (shelves as open boards, :func:`fixture_slabs_m`);
- other obstacle cells that belong to no object instance become walls from 0 to ``wall_height_m``;
- each object instance becomes boxes inside ``z_min_m`` .. ``z_max_m`` over its cells: the parts
  of its shape (:mod:`lrognav.world.shapes`: a chair's legs, seat and back, ...), or the whole
  prism with ``object_shapes="prisms"``, every part labelled as the object; where those
  cells are obstacles and the object does not start at the floor, the fixture it stands on (or a
  plain support box) fills 0..``z_min_m``, and a closed fixture also fills the space above the
  object up to its top (:func:`fixture_column_m`); all of these are labelled as no object.

Cells are first merged into axis-aligned rectangles (:func:`merge_rectangles`; a Gibson floor has
up to hundreds of thousands of obstacle cells), then all boxes that share a material and a label
become **one mesh geom** (per category in the category look, per instance and part material in
the random one: a few dozen geoms in a procedural house). MuJoCo's renderer pays per geom (a
draw call and state changes), about 8 us per geom and pass on this CPU, so 3000 box geoms cost
50 ms a frame and 30 meshes almost nothing. What is left costs per triangle, so a mesh holds
only faces a camera can see (:func:`mask_surface`): no faces between cells of the same prism, no
wall tops when the camera is below them, no side faces towards sealed pockets
(:func:`visible_space`). Meshes carry their own
texture coordinates (world metres times the texture's repeat), so patterns stay continuous across
merged boxes. Object meshes sit in geom group ``OBJECT_GROUP``, everything else in
``SCENERY_GROUP``, so the segmentation pass can draw the objects alone.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from lrognav.categories import LABEL_NONE, LABEL_OFFSET, object_index
from lrognav.world.appearance import DEFAULT_APPEARANCE, HouseLook, MaterialStyle
from lrognav.world.house import NO_INSTANCE, House
from lrognav.world.shapes import DEFAULT_OBJECT_SHAPES, back_side, check_object_shapes, object_parts

# Room floors sit at z = 0 and the ground plane under everything 2 mm lower: enough for a 32-bit
# reversed-Z depth buffer to keep them apart, far below the 5 cm map resolution.
GROUND_PLANE_Z_M = -0.002
# MuJoCo geom groups: the segmentation pass draws only objects (see lrognav.world.render).
OBJECT_GROUP = 0
SCENERY_GROUP = 1
# A support is only worth a box when the object floats at least one 5 cm cell above the floor.
MIN_SUPPORT_HEIGHT_M = 0.05


def row_runs(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Maximal runs of True cells along each row: ``(row, col0, col1)`` arrays, col1 exclusive."""
    h, w = mask.shape
    padded = np.zeros((h, w + 2), np.int8)
    padded[:, 1:-1] = mask
    step = np.diff(padded, axis=1)
    # np.nonzero walks row-major, so the k-th start and the k-th end belong to the same run.
    run_row, run_c0 = np.nonzero(step == 1)
    _, run_c1 = np.nonzero(step == -1)
    return run_row, run_c0, run_c1


def merge_rectangles(mask: np.ndarray) -> np.ndarray:
    """Cover the True cells of a 2-D mask with disjoint axis-aligned rectangles.

    Greedy row-run merging: each row's maximal runs of True cells, then runs with the same column
    span in consecutive rows stacked into one rectangle, then rectangles with the same row span
    that touch side by side joined. Exact cover (no cell added or lost), fully vectorised.

    Returns an (N, 4) int64 array of ``(row0, col0, row1, col1)`` with exclusive ends.
    """
    mask = np.asarray(mask, dtype=bool)
    if mask.ndim != 2:
        raise ValueError(f"merge_rectangles needs a 2-D mask, got shape {mask.shape}")
    if not mask.any():
        return np.zeros((0, 4), np.int64)
    run_row, run_c0, run_c1 = row_runs(mask)

    # Vertical stacking: sort by (c0, c1, row); a run extends the previous rectangle when it has
    # the same span and sits on the next row.
    order = np.lexsort((run_row, run_c1, run_c0))
    r, c0, c1 = run_row[order], run_c0[order], run_c1[order]
    new = np.ones(len(r), bool)
    new[1:] = (c0[1:] != c0[:-1]) | (c1[1:] != c1[:-1]) | (r[1:] != r[:-1] + 1)
    first = np.flatnonzero(new)
    last = np.r_[first[1:] - 1, len(r) - 1]
    rects = np.stack([r[first], c0[first], r[last] + 1, c1[first]], axis=1)

    # Horizontal joining: same (row0, row1), col0 equal to the previous rectangle's col1.
    order = np.lexsort((rects[:, 1], rects[:, 2], rects[:, 0]))
    rects = rects[order]
    new = np.ones(len(rects), bool)
    new[1:] = (
        (rects[1:, 0] != rects[:-1, 0])
        | (rects[1:, 2] != rects[:-1, 2])
        | (rects[1:, 1] != rects[:-1, 3])
    )
    first = np.flatnonzero(new)
    last = np.r_[first[1:] - 1, len(rects) - 1]
    out = rects[first].copy()
    out[:, 3] = rects[last, 3]
    return out.astype(np.int64)


# Shelves are open: boards every SHELF_BOARD_SPACING_M, so what stands on them stays visible.
# Every other kind is a solid block from the floor to its top.
OPEN_FIXTURES = frozenset({"shelf"})
SHELF_BOARD_SPACING_M = 0.4
SHELF_BOARD_M = 0.03
SHELF_BASE_M = 0.08


def fixture_slabs_m(kind: str, top_m: float) -> list[tuple[float, float]]:
    """Solid height intervals of a fixture cell with nothing on it."""
    if kind not in OPEN_FIXTURES:
        return [(0.0, top_m)]
    slabs = [(0.0, min(SHELF_BASE_M, top_m))]
    z = SHELF_BOARD_SPACING_M
    while z < top_m - SHELF_BOARD_M - 0.05:
        slabs.append((z - SHELF_BOARD_M, z))
        z += SHELF_BOARD_SPACING_M
    if top_m > SHELF_BASE_M + SHELF_BOARD_M:
        slabs.append((top_m - SHELF_BOARD_M, top_m))
    return slabs


def fixture_column_m(
    kind: str, top_m: float, z_min_m: float, z_max_m: float
) -> list[tuple[float, float]]:
    """Solid intervals a fixture keeps in a cell where an object spans ``[z_min_m, z_max_m]``.

    Closed fixtures fill below a raised object and above it up to their top (a sink set into a
    counter); open ones keep the boards clear of the object plus one board under it.
    """
    raised = z_min_m >= MIN_SUPPORT_HEIGHT_M
    if kind not in OPEN_FIXTURES:
        out = [(0.0, z_min_m)] if raised else []
        if top_m - z_max_m >= 0.01:
            out.append((z_max_m, top_m))
        return out
    out = [
        (z0, z1)
        for z0, z1 in fixture_slabs_m(kind, top_m)
        if z1 <= z_min_m - SHELF_BOARD_M or z0 >= z_max_m
    ]
    if raised:
        out.append((max(0.0, z_min_m - SHELF_BOARD_M), z_min_m))
    return out


@dataclass(frozen=True)
class Fixture:
    """A piece of uncategorised furniture: kind, half-open cell ranges and its top height."""

    kind: str
    row0: int
    row1: int
    col0: int
    col1: int
    top_m: float


def parse_fixtures(house: House) -> tuple[Fixture, ...]:
    """``house.meta["fixtures"]`` (``[kind, row0, row1, col0, col1, top_m]`` rows), validated.

    Houses without the entry (Gibson floors) have none: their furniture is plain obstacle.
    """
    raw = house.meta.get("fixtures", ()) if isinstance(house.meta, dict) else ()
    out = []
    h, w = house.shape
    for k, item in enumerate(raw):
        try:
            kind, r0, r1, c0, c1, top = item
            fx = Fixture(str(kind), int(r0), int(r1), int(c0), int(c1), float(top))
        except (TypeError, ValueError) as exc:
            raise ValueError(
                f"house {house.name}: meta['fixtures'][{k}] = {item!r} is not "
                "[kind, row0, row1, col0, col1, top_m]"
            ) from exc
        if not (0 <= fx.row0 < fx.row1 <= h and 0 <= fx.col0 < fx.col1 <= w and fx.top_m > 0):
            raise ValueError(
                f"house {house.name}: fixture {k} {item!r} lies outside the {h}x{w} grid "
                "or has no height"
            )
        out.append(fx)
    return tuple(out)


# ---- MJCF -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class CameraSpec:
    """Intrinsics baked into the model: image size and the horizontal field of view."""

    width: int
    height: int
    hfov_deg: float

    @property
    def fovy_deg(self) -> float:
        return vertical_fov_deg(self.hfov_deg, self.width, self.height)


def vertical_fov_deg(hfov_deg: float, width: int, height: int) -> float:
    """MuJoCo's ``fovy`` (vertical, degrees) for a horizontal FOV on a W x H image, square pixels."""
    if not 0.0 < hfov_deg < 180.0:
        raise ValueError(f"hfov_deg must be in (0, 180), got {hfov_deg}")
    half = np.tan(np.deg2rad(hfov_deg) / 2.0) * height / width
    return float(np.rad2deg(2.0 * np.arctan(half)))


@dataclass(frozen=True)
class SceneMesh:
    """One mesh geom: all boxes of a material and a label."""

    name: str
    material: str
    label: int
    group: int  # OBJECT_GROUP or SCENERY_GROUP
    vertices: np.ndarray  # (M, 3) float64, world metres
    triangles: np.ndarray  # (K, 3) int32, counter-clockwise seen from outside
    texcoords: np.ndarray | None  # (M, 2) float32, already multiplied by the texture repeat


@dataclass(frozen=True)
class SceneDescription:
    """A house scene: MJCF without the meshes, the meshes, and each geom's segmentation label.

    Geom ids: the MJCF's geoms first (the ground plane), then ``meshes`` in order.
    """

    xml: str
    meshes: tuple[SceneMesh, ...]
    geom_labels: np.ndarray  # (ngeom,) uint8, indexed by MuJoCo geom id
    geom_names: tuple[str, ...]
    n_floor_boxes: int
    n_wall_boxes: int
    n_object_boxes: int
    n_support_boxes: int
    n_fixture_boxes: int
    near_m: float
    far_m: float

    @property
    def n_triangles(self) -> int:
        return sum(len(m.triangles) for m in self.meshes)

    def compile(self):
        """The ``mujoco.MjModel`` (raises ``ValueError`` with MuJoCo's message on failure)."""
        return self._spec().compile()

    def to_xml(self) -> str:
        """Complete MJCF with the meshes inlined, for inspection in MuJoCo's viewer."""
        spec = self._spec()
        spec.compile()
        return spec.to_xml()

    def _spec(self):
        import mujoco

        spec = mujoco.MjSpec.from_string(self.xml)
        for m in self.meshes:
            mesh = spec.add_mesh(name=m.name)
            mesh.uservert = m.vertices.ravel()
            mesh.userface = m.triangles.ravel()
            if m.texcoords is not None:
                mesh.usertexcoord = m.texcoords.ravel()
            # Floors are flat meshes with no volume; nothing here has mass anyway.
            mesh.inertia = mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL
            spec.worldbody.add_geom(
                name=m.name,
                type=mujoco.mjtGeom.mjGEOM_MESH,
                meshname=m.name,
                material=m.material,
                group=m.group,
                contype=0,
                conaffinity=0,
            )
        return spec


# Faces of a box [x0, x1] x [y0, y1] x [z0, z1] as corner indices into (x, y, z) choices, listed
# counter-clockwise seen from outside (MuJoCo culls back faces), with the two world axes that
# serve as texture coordinates.
_X0, _Y0, _Z0, _X1, _Y1, _Z1 = range(6)
_FACES: dict[str, tuple[tuple[tuple[int, int, int], ...], tuple[int, int]]] = {
    "top": (((_X0, _Y0, _Z1), (_X1, _Y0, _Z1), (_X1, _Y1, _Z1), (_X0, _Y1, _Z1)), (0, 1)),
    "bottom": (((_X0, _Y0, _Z0), (_X0, _Y1, _Z0), (_X1, _Y1, _Z0), (_X1, _Y0, _Z0)), (0, 1)),
    "south": (((_X0, _Y0, _Z0), (_X1, _Y0, _Z0), (_X1, _Y0, _Z1), (_X0, _Y0, _Z1)), (0, 2)),
    "north": (((_X1, _Y1, _Z0), (_X0, _Y1, _Z0), (_X0, _Y1, _Z1), (_X1, _Y1, _Z1)), (0, 2)),
    "west": (((_X0, _Y1, _Z0), (_X0, _Y0, _Z0), (_X0, _Y0, _Z1), (_X0, _Y1, _Z1)), (1, 2)),
    "east": (((_X1, _Y0, _Z0), (_X1, _Y1, _Z0), (_X1, _Y1, _Z1), (_X1, _Y0, _Z1)), (1, 2)),
}
SIDE_FACES = ("top", "south", "north", "west", "east")


def box_mesh(
    boxes: np.ndarray, faces: tuple[str, ...] = SIDE_FACES
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Triangle mesh of boxes given as (N, 6) ``[x0, y0, z0, x1, y1, z1]`` rows.

    Returns ``(vertices (M, 3), triangles (K, 3) int, uv_m (M, 2))`` with four vertices per face so
    every face shades flat, and texture coordinates in metres along the face's two world axes.
    A degenerate box (zero thickness across a face) stands for that single face.
    """
    boxes = np.asarray(boxes, np.float64).reshape(-1, 6)
    verts, uvs = [], []
    for name in faces:
        corners, (ua, va) = _FACES[name]
        v = np.stack([boxes[:, list(c)] for c in corners], axis=1)  # (N, 4, 3)
        verts.append(v.reshape(-1, 3))
        uvs.append(v[:, :, [ua, va]].reshape(-1, 2))
    if not verts or len(boxes) == 0:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64), np.zeros((0, 2))
    verts_all = np.concatenate(verts)
    quad = np.array([[0, 1, 2], [0, 2, 3]], np.int64)
    offsets = 4 * np.arange(len(verts_all) // 4, dtype=np.int64)
    tris = (offsets[:, None, None] + quad[None]).reshape(-1, 3)
    return verts_all, tris, np.concatenate(uvs)


def visible_space(navigable: np.ndarray, blocking: np.ndarray) -> np.ndarray:
    """Cells a camera standing on navigable cells can look into, padded by one cell all round.

    ``blocking`` cells (full-height walls) stop every sight line of a camera below their top, so
    the cells that matter are the 8-connected components of the rest that hold a navigable cell
    (8-connected: a sight line can slip between two diagonal wall cells). The padding ring
    counts as open ground, so a house whose free space touches the grid edge keeps its border.
    On Gibson floors the obstacle band's outer side faces an unreachable void; dropping those
    faces halves the wall triangles.
    """
    see = np.pad(~np.asarray(blocking, bool), 1, constant_values=True)
    labels, _ = ndimage.label(see, structure=np.ones((3, 3), bool))
    keep = np.unique(labels[np.pad(np.asarray(navigable, bool), 1)])
    return np.isin(labels, keep[keep > 0])


def mask_surface(
    mask: np.ndarray,
    z0_m: float,
    z1_m: float,
    resolution_m: float,
    origin_x_m: float,
    origin_y_m: float,
    *,
    top: bool = True,
    bottom: bool = False,
    seen_from: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Outer surface of the prism ``mask x [z0_m, z1_m]`` as a mesh (see :func:`box_mesh`).

    Caps come from :func:`merge_rectangles`; side walls only where a True cell borders a False
    one, merged into runs. Faces between neighbouring cells of the mask are never emitted: they
    are hidden, and rasterising them (then losing the depth test) is most of the cost on a CPU.
    ``seen_from``, shaped like the mask padded by one cell on each side, drops side faces whose
    neighbour cell no camera can be in or look through (see :func:`visible_space`).
    """
    mask = np.asarray(mask, bool)
    res = resolution_m
    pieces: list[tuple[np.ndarray, tuple[str, ...]]] = []
    if top or bottom:
        rects = merge_rectangles(mask)
        caps = np.empty((len(rects), 6))
        caps[:, 0] = origin_x_m + rects[:, 1] * res
        caps[:, 1] = origin_y_m + rects[:, 0] * res
        caps[:, 3] = origin_x_m + rects[:, 3] * res
        caps[:, 4] = origin_y_m + rects[:, 2] * res
        caps[:, 2], caps[:, 5] = z0_m, z1_m
        pieces.append((caps, (("top",) if top else ()) + (("bottom",) if bottom else ())))
    if z1_m > z0_m:
        # A face is needed towards a neighbour outside the mask that a camera can see it from.
        pad = np.pad(mask, 1)
        if seen_from is not None:
            if seen_from.shape != pad.shape:
                raise ValueError(f"seen_from has shape {seen_from.shape}, expected {pad.shape}")
            pad = pad | ~seen_from
        inner = mask
        # Boundary cells per face direction; rows grow with +y (north), columns with +x (east).
        for name, edge, along_rows in (
            ("south", inner & ~pad[:-2, 1:-1], True),
            ("north", inner & ~pad[2:, 1:-1], True),
            ("west", inner & ~pad[1:-1, :-2], False),
            ("east", inner & ~pad[1:-1, 2:], False),
        ):
            if along_rows:
                r, c0, c1 = row_runs(edge)
                y = origin_y_m + (r + (1 if name == "north" else 0)) * res
                x0, x1 = origin_x_m + c0 * res, origin_x_m + c1 * res
                faces = np.stack([x0, y, np.full_like(x0, z0_m), x1, y, np.full_like(x0, z1_m)], 1)
            else:
                c, r0, r1 = row_runs(edge.T)
                x = origin_x_m + (c + (1 if name == "east" else 0)) * res
                y0, y1 = origin_y_m + r0 * res, origin_y_m + r1 * res
                faces = np.stack([x, y0, np.full_like(x, z0_m), x, y1, np.full_like(x, z1_m)], 1)
            pieces.append((faces.reshape(-1, 6), (name,)))
    verts, tris, uvs = [], [], []
    base = 0
    for boxes, faces in pieces:
        if len(boxes) == 0 or not faces:
            continue
        v, t, uv = box_mesh(boxes, faces)
        verts.append(v)
        tris.append(t + base)
        uvs.append(uv)
        base += len(v)
    if not verts:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64), np.zeros((0, 2))
    return np.concatenate(verts), np.concatenate(tris), np.concatenate(uvs)


def _f(v: float) -> str:
    return f"{v:.6g}"


def _rgb(c) -> str:
    return " ".join(_f(x) for x in c)


Mesh = tuple[np.ndarray, np.ndarray, np.ndarray]  # vertices, triangles, uv in metres


def instance_bounds(instance_map: np.ndarray) -> dict[int, tuple[int, int, int, int]]:
    """Bounding box ``(row0, col0, row1, col1)`` (exclusive ends) of every id >= 0 in a map."""
    rows, cols = np.nonzero(instance_map >= 0)
    if len(rows) == 0:
        return {}
    ids = instance_map[rows, cols]
    order = np.argsort(ids, kind="stable")
    ids, rows, cols = ids[order], rows[order], cols[order]
    starts = np.flatnonzero(np.r_[True, ids[1:] != ids[:-1]])
    r0 = np.minimum.reduceat(rows, starts)
    r1 = np.maximum.reduceat(rows, starts) + 1
    c0 = np.minimum.reduceat(cols, starts)
    c1 = np.maximum.reduceat(cols, starts) + 1
    return {
        int(i): (int(a), int(b), int(c), int(d))
        for i, a, b, c, d in zip(ids[starts], r0, c0, r1, c1, strict=True)
    }


class _SceneBuilder:
    def __init__(self, house: House) -> None:
        self.house = house
        self.assets: list[str] = []
        self.meshes: list[SceneMesh] = []
        self._materials: dict[str, tuple[str, MaterialStyle]] = {}

    def material(self, key: str, style: MaterialStyle, *, plane: bool = False) -> str:
        """Declare a material once; returns its MJCF name."""
        if key in self._materials:
            return self._materials[key][0]
        k = len(self._materials)
        tex_attr = ""
        if style.texture is not None:
            t = style.texture
            self.assets.append(
                f'<texture name="tex{k}" type="2d" builtin="{t.builtin}" '
                f'rgb1="{_rgb(t.rgb1)}" rgb2="{_rgb(t.rgb2)}" mark="{t.mark}" '
                f'markrgb="{_rgb(t.markrgb)}" random="{_f(t.random)}" '
                f'width="{t.size_px}" height="{t.size_px}"/>'
            )
            # Meshes carry the repeat in their texture coordinates; a plane needs texuniform to
            # repeat per metre rather than per plane.
            if plane:
                u, v = t.repeat_per_m
                tex_attr = f' texture="tex{k}" texrepeat="{_f(u)} {_f(v)}" texuniform="true"'
            else:
                tex_attr = f' texture="tex{k}" texrepeat="1 1"'
        self.assets.append(
            f'<material name="mat{k}" rgba="{_rgb(style.rgba)}" specular="{_f(style.specular)}" '
            f'shininess="{_f(style.shininess)}" emission="{_f(style.emission)}" '
            f'reflectance="0"{tex_attr}/>'
        )
        self._materials[key] = (f"mat{k}", style)
        return f"mat{k}"

    def surface(self, mask: np.ndarray, z0_m: float, z1_m: float, **kw) -> Mesh:
        h = self.house
        return mask_surface(mask, z0_m, z1_m, h.resolution_m, h.origin_x_m, h.origin_y_m, **kw)

    def mesh(self, name: str, pieces: list[Mesh], key: str, style: MaterialStyle, label: int):
        pieces = [p for p in pieces if len(p[1])]
        if not pieces:
            return
        material = self.material(key, style)
        verts = np.concatenate([p[0] for p in pieces])
        offsets = np.cumsum([0] + [len(p[0]) for p in pieces[:-1]])
        tris = np.concatenate([p[1] + o for p, o in zip(pieces, offsets, strict=True)])
        uv = None
        if style.texture is not None:
            repeat = np.asarray(style.texture.repeat_per_m)
            uv = (np.concatenate([p[2] for p in pieces]) * repeat).astype(np.float32)
        group = OBJECT_GROUP if label != LABEL_NONE else SCENERY_GROUP
        self.meshes.append(
            SceneMesh(name, material, label, group, verts, tris.astype(np.int32), uv)
        )


def build_scene(
    house: House,
    camera: CameraSpec,
    near_m: float = 0.05,
    camera_height_m: float | None = None,
    appearance: str = DEFAULT_APPEARANCE,
    appearance_seed: int = 0,
    object_shapes: str = DEFAULT_OBJECT_SHAPES,
) -> SceneDescription:
    """Scene of a house, with one camera on a mocap body the renderer moves.

    ``near_m`` is the near clipping distance; the far one covers twice the house diagonal so RGB
    shows distant rooms even though depth beyond the sensor range reads 0. Given the camera
    height, wall tops the camera can never see (walls taller than it) are left out.
    ``appearance`` and ``appearance_seed`` choose the materials and lights
    (:mod:`lrognav.world.appearance`); ``object_shapes`` is ``"parts"``
    (:mod:`lrognav.world.shapes`) or ``"prisms"`` (each object its full box, as the
    visibility check and the grid ray caster of the tests model it).
    """
    if near_m <= 0:
        raise ValueError(f"near_m must be positive, got {near_m}")
    check_object_shapes(object_shapes)
    look = HouseLook(house, appearance, appearance_seed)
    b = _SceneBuilder(house)
    size_x, size_y = house.size_m
    cx, cy = house.origin_x_m + size_x / 2.0, house.origin_y_m + size_y / 2.0
    far_m = max(2.0 * float(np.hypot(size_x, size_y)), 20.0)

    obstacle = house.obstacle
    object_map = house.object_map
    room_map = house.room_map
    open_floor = ~obstacle
    counts = dict.fromkeys(("floor", "wall", "object", "support", "fixture"), 0)

    ground = b.material(*look.default_floor(), plane=True)
    in_room = np.isin(room_map, [r.instance_id for r in house.rooms])
    counts["floor"] += len(merge_rectangles(house.navigable & ~in_room))

    # Floors: one mesh per material (a room type in the category look, a room in the random
    # one), top faces only.
    rooms_of: dict[str, tuple[MaterialStyle, list]] = {}
    for room in sorted(house.rooms, key=lambda r: (r.category, r.instance_id)):
        key, style = look.room_floor(room)
        rooms_of.setdefault(key, (style, []))[1].append(room)
    for key, (style, rooms) in rooms_of.items():
        mask = open_floor & np.isin(room_map, [r.instance_id for r in rooms])
        counts["floor"] += len(merge_rectangles(mask))
        name = f"floor_{rooms[0].category}"
        if look.random:
            name += f"_{rooms[0].instance_id}"
        b.mesh(name, [b.surface(mask, 0.0, 0.0)], key, style, LABEL_NONE)

    res = house.resolution_m
    fixtures = parse_fixtures(house)
    fixture_id = np.full(house.shape, -1, np.int32)
    for i, fx in enumerate(fixtures):
        fixture_id[fx.row0 : fx.row1, fx.col0 : fx.col1] = i
    # Only obstacle cells can hold furniture; anything else in the list is ignored.
    fixture_id[~obstacle] = -1

    walls = obstacle & (object_map == NO_INSTANCE) & (fixture_id < 0)
    counts["wall"] = len(merge_rectangles(walls))
    # A camera below the wall tops sees neither them nor over them: both can go.
    below_walls = camera_height_m is not None and camera_height_m < house.wall_height_m
    if below_walls:
        seen = visible_space(house.navigable, walls)
    else:
        seen = np.ones((house.shape[0] + 2, house.shape[1] + 2), bool)

    def seen_around(r0: int, c0: int, r1: int, c1: int) -> np.ndarray:
        return seen[r0 : r1 + 2, c0 : c1 + 2]

    b.mesh(
        "walls",
        [b.surface(walls, 0.0, house.wall_height_m, top=not below_walls, seen_from=seen)],
        *look.wall(),
        LABEL_NONE,
    )

    # Fixture bodies (less the cells objects stand on, handled below), one mesh per kind.
    fixture_meshes: dict[str, list[Mesh]] = {}
    for i, fx in enumerate(fixtures):
        crop = (slice(fx.row0, fx.row1), slice(fx.col0, fx.col1))
        body = (fixture_id[crop] == i) & (object_map[crop] == NO_INSTANCE)
        if not body.any():
            continue
        counts["fixture"] += len(merge_rectangles(body))
        ox, oy = house.origin_x_m + fx.col0 * res, house.origin_y_m + fx.row0 * res
        pieces = fixture_meshes.setdefault(fx.kind, [])
        around = seen_around(fx.row0, fx.col0, fx.row1, fx.col1)
        for z0, z1 in fixture_slabs_m(fx.kind, min(fx.top_m, house.wall_height_m)):
            pieces.append(
                mask_surface(body, z0, z1, res, ox, oy, bottom=z0 > 0.0, seen_from=around)
            )

    # Objects: one mesh per label and material (per category in the category look). Each part
    # of an instance (lrognav.world.shapes) lies in the instance's cells and height range and
    # carries its label. Under a raised object standing on an obstacle cell: the fixture it
    # stands in (fixture_column_m: also above it, up to the fixture top), or a generic support.
    # Each instance is cut to its bounding box first: full-grid masks per instance dominate the
    # build time on a Gibson floor with dozens of objects.
    object_meshes: dict[tuple[int, str], tuple[MaterialStyle, list[Mesh]]] = {}
    supports: list[Mesh] = []
    bounds = instance_bounds(object_map)
    # What an object turns its back to: walls and the void outside the floor, not the furniture
    # it stands on or beside (a TV's stand is in front of it, a nightstand beside a bed).
    blocked = walls | (~house.navigable & ~obstacle & (object_map == NO_INSTANCE))
    tables = np.isin(
        object_map,
        [o.instance_id for o in house.objects if o.category == "dining-table"],
    )
    for i, fx in enumerate(fixtures):
        if fx.kind == "desk":
            tables |= fixture_id == i
    for obj in house.objects:
        if obj.instance_id not in bounds:
            continue
        r0, c0, r1, c1 = bounds[obj.instance_id]
        cells = object_map[r0:r1, c0:c1] == obj.instance_id
        ox, oy = house.origin_x_m + c0 * res, house.origin_y_m + r0 * res
        counts["object"] += len(merge_rectangles(cells))
        around = seen_around(r0, c0, r1, c1)
        under = cells & obstacle[r0:r1, c0:c1]
        if object_shapes == "parts":
            parts = object_parts(
                obj.category,
                cells,
                obj.z_min_m,
                obj.z_max_m,
                res,
                back=back_side(obj.category, (r0, c0, r1, c1), blocked, tables),
                on_support=bool(under.any()) and obj.z_min_m >= MIN_SUPPORT_HEIGHT_M,
            )
        else:
            parts = object_parts("", cells, obj.z_min_m, obj.z_max_m, res)
        k = object_index(obj.category)
        for part in parts:
            key, style = look.object_part(obj, part.name)
            pieces = object_meshes.setdefault((k, key), (style, []))[1]
            pieces.append(
                mask_surface(
                    part.cells,
                    part.z0_m,
                    part.z1_m,
                    res,
                    ox,
                    oy,
                    bottom=part.z0_m > 0.0,
                    seen_from=around,
                )
            )
        if not under.any():
            continue
        fid = np.where(under, fixture_id[r0:r1, c0:c1], -2)
        generic = fid == -1
        if obj.z_min_m >= MIN_SUPPORT_HEIGHT_M and generic.any():
            counts["support"] += len(merge_rectangles(generic))
            supports.append(
                mask_surface(generic, 0.0, obj.z_min_m, res, ox, oy, top=False, seen_from=around)
            )
        for i in np.unique(fid[fid >= 0]).tolist():
            fx, part = fixtures[i], fid == i
            pieces = fixture_meshes.setdefault(fx.kind, [])
            top_m = min(fx.top_m, house.wall_height_m)
            for z0, z1 in fixture_column_m(fx.kind, top_m, obj.z_min_m, obj.z_max_m):
                pieces.append(
                    mask_surface(part, z0, z1, res, ox, oy, bottom=z0 > 0.0, seen_from=around)
                )
    # Sorted by label, so geom order (and ids) follow the category order in both looks.
    per_label: dict[int, int] = {}
    for (k, key), (style, pieces) in sorted(object_meshes.items(), key=lambda kv: kv[0][0]):
        j = per_label.get(k, 0)
        per_label[k] = j + 1
        b.mesh(f"object_{k}" + (f"_{j}" if j else ""), pieces, key, style, LABEL_OFFSET + k)
    b.mesh("supports", supports, *look.support(), LABEL_NONE)
    for kind in sorted(fixture_meshes):
        b.mesh(f"fixture_{kind}", fixture_meshes[kind], *look.fixture(kind), LABEL_NONE)

    fovy = camera.fovy_deg
    light = look.lighting
    assets = "\n    ".join(b.assets)
    # extent = 1 makes znear/zfar absolute metres.
    xml = f"""<mujoco model="{_xml_escape(house.name)}">
  <compiler angle="radian"/>
  <statistic extent="1" center="{_f(cx)} {_f(cy)} 1"/>
  <visual>
    <global offwidth="{camera.width}" offheight="{camera.height}" fovy="{_f(fovy)}"/>
    <quality shadowsize="0" offsamples="0"/>
    <map znear="{_f(near_m)}" zfar="{_f(far_m)}" haze="0"/>
    <headlight ambient="{_rgb(light.ambient)}" diffuse="{_rgb(light.headlight_diffuse)}" specular="0.05 0.05 0.05"/>
  </visual>
  <asset>
    {assets}
  </asset>
  <worldbody>
    <light name="ceiling" directional="true" castshadow="false" dir="{_rgb(light.key_dir)}" diffuse="{_rgb(light.key_diffuse)}" specular="0.1 0.1 0.1"/>
    <light name="fill" directional="true" castshadow="false" dir="{_rgb(light.fill_dir)}" diffuse="{_rgb(light.fill_diffuse)}" specular="0 0 0"/>
    <geom name="ground" type="plane" pos="{_f(cx)} {_f(cy)} {_f(GROUND_PLANE_Z_M)}" size="{_f(size_x / 2 + 1)} {_f(size_y / 2 + 1)} 0.1" material="{ground}" group="{SCENERY_GROUP}" contype="0" conaffinity="0"/>
    <body name="agent" mocap="true" pos="{_f(cx)} {_f(cy)} 1">
      <camera name="rgbd" pos="0 0 0" xyaxes="0 -1 0 0 0 1" fovy="{_f(fovy)}"/>
    </body>
  </worldbody>
</mujoco>
"""
    return SceneDescription(
        xml=xml,
        meshes=tuple(b.meshes),
        geom_labels=np.asarray([LABEL_NONE] + [m.label for m in b.meshes], np.uint8),
        geom_names=("ground", *(m.name for m in b.meshes)),
        n_floor_boxes=counts["floor"],
        n_wall_boxes=counts["wall"],
        n_object_boxes=counts["object"],
        n_support_boxes=counts["support"],
        n_fixture_boxes=counts["fixture"],
        near_m=near_m,
        far_m=far_m,
    )


def _xml_escape(s: str) -> str:
    return s.replace("&", "&amp;").replace('"', "&quot;").replace("<", "&lt;").replace(">", "&gt;")
