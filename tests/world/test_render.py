"""MuJoCo rendering of a House: real offscreen renders (MUJOCO_GL=egl, set in conftest), no mocks.

Depth and labels are checked against an independent ray caster that walks the house grid cell by
cell (Amanatides-Woo) through the solid height intervals each cell holds, following the geometry
rules of ``lrognav.world.scene``: walls 0..wall height, fixtures 0..top, objects z_min..z_max,
a support under raised objects on obstacle cells, the fixture's own column rule
(``fixture_slabs_m`` / ``fixture_column_m``: open shelves, closed counters) in fixture cells, the
floor at z = 0. It models objects as full prisms, so the renderers compared with it draw
``object_shapes="prisms"``; the part shapes are checked against the prisms (tests/world/
test_appearance.py) and against the object cells (the label test here).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy import ndimage

from lrognav.categories import LABEL_NONE, LABEL_OFFSET, object_index
from lrognav.world import procedural
from lrognav.world.house import NO_INSTANCE, House, ObjectInstance, Room
from lrognav.world.render import (
    DepthNoise,
    RenderedFrame,
    Renderer,
    RenderError,
    habitat_normalized_depth,
    metric_depth_from_habitat,
)
from lrognav.world.scene import (
    MIN_SUPPORT_HEIGHT_M,
    CameraSpec,
    build_scene,
    fixture_column_m,
    fixture_slabs_m,
    mask_surface,
    merge_rectangles,
    parse_fixtures,
)

RES = 0.05
ORIGIN_X, ORIGIN_Y = -1.0, -2.0  # not zero, so the grid-to-world rule is exercised
WALL_H = 2.5
CAMERA_H = 0.88
SIZES = [(160, 120), (640, 480)]


def make_house() -> House:
    """8 m x 6 m, two rooms joined by a door, furniture of every kind the scene builder knows.

    Rows 0-119 (y = -2 .. 4 m), columns 0-159 (x = -1 .. 7 m). Outer walls 2 cells thick; an
    inner wall at columns 80-81 with a door at rows 50-69.
    """
    h, w = 120, 160
    obstacle = np.zeros((h, w), bool)
    obstacle[:2, :] = obstacle[-2:, :] = obstacle[:, :2] = obstacle[:, -2:] = True
    obstacle[:, 80:82] = True
    obstacle[50:70, 80:82] = False
    room_map = np.full((h, w), NO_INSTANCE, np.int32)
    room_map[2:-2, 2:80] = 0
    room_map[2:-2, 82:-2] = 1
    room_map[50:70, 80:82] = 0
    object_map = np.full((h, w), NO_INSTANCE, np.int32)
    objects = []

    def add(
        category: str, rows: slice, cols: slice, z0: float, z1: float, room: int, *, solid=True
    ):
        i = len(objects)
        object_map[rows, cols] = i
        if solid:
            obstacle[rows, cols] = True
        objects.append(ObjectInstance(i, category, z0, z1, room))

    add("bed", slice(20, 60), slice(20, 50), 0.0, 0.55, 0)
    add("chair", slice(90, 100), slice(60, 70), 0.0, 0.9, 0)
    add("tv", slice(30, 40), slice(120, 126), 0.5, 1.1, 1)  # on a generic support
    add("couch", slice(80, 100), slice(100, 140), 0.0, 0.8, 1)
    add("potted plant", slice(100, 108), slice(140, 148), 0.0, 1.2, 1)
    add("cup", slice(12, 15), slice(135, 138), 0.9, 1.0, 1)  # on the counter
    add("book", slice(112, 115), slice(95, 99), 1.0, 1.25, 1)  # inside the shelf
    add("clock", slice(70, 80), slice(2, 3), 1.5, 1.8, 0, solid=False)  # on the wall, no floor
    fixtures = [["counter", 10, 20, 130, 150, 0.9], ["shelf", 110, 117, 90, 110, 1.8]]
    for _, r0, r1, c0, c1, _ in fixtures:
        obstacle[r0:r1, c0:c1] = True
    navigable = ~obstacle & (object_map == NO_INSTANCE)
    return House(
        name="render-test",
        resolution_m=RES,
        origin_x_m=ORIGIN_X,
        origin_y_m=ORIGIN_Y,
        navigable=navigable,
        obstacle=obstacle,
        room_map=room_map,
        rooms=(Room(0, "bedroom"), Room(1, "kitchen")),
        object_map=object_map,
        objects=tuple(objects),
        wall_height_m=WALL_H,
        meta={"fixtures": fixtures},
    )


HOUSE = make_house()
# Poses in free space: (x_m, y_m, yaw_rad), looking at walls, furniture, the door, the shelf.
POSES = [
    (-0.3, -1.5, 0.6),
    (5.0, 1.0, 2.6),
    (2.0, -1.2, 1.2),
    (4.5, 1.5, -0.5),
    (3.6, 1.5, 1.5),
    (1.0, 2.5, 3.0),
    (6.0, 0.5, 1.9),
    (5.8, -0.5, -1.4),
]


# ---- independent ray caster -----------------------------------------------------------------
def solid_intervals(house: House) -> tuple[np.ndarray, np.ndarray]:
    """Per cell the solid height intervals ``[lo, hi]``, padded with empty ones (lo = +inf)."""
    h, w = house.shape
    columns: dict[tuple[int, int], list[tuple[float, float]]] = {}
    fixture_of: dict[tuple[int, int], tuple[str, float]] = {}
    for fx in parse_fixtures(house):
        for r in range(fx.row0, fx.row1):
            for c in range(fx.col0, fx.col1):
                if house.obstacle[r, c]:
                    fixture_of[r, c] = (fx.kind, fx.top_m)
    for r, c in zip(*np.nonzero(house.obstacle | (house.object_map != NO_INSTANCE)), strict=True):
        r, c = int(r), int(c)
        inst = house.object_map[r, c]
        fixture = fixture_of.get((r, c))
        if inst == NO_INSTANCE:
            if fixture is None:
                columns[r, c] = [(0.0, house.wall_height_m)]
            else:
                columns[r, c] = fixture_slabs_m(*fixture)
            continue
        obj = house.object(int(inst))
        col = [(obj.z_min_m, obj.z_max_m)]
        if house.obstacle[r, c]:
            if fixture is not None:
                col += fixture_column_m(*fixture, obj.z_min_m, obj.z_max_m)
            elif obj.z_min_m >= MIN_SUPPORT_HEIGHT_M:
                col.append((0.0, obj.z_min_m))
        columns[r, c] = col
    k = max(len(v) for v in columns.values())
    lo = np.full((h, w, k), np.inf)
    hi = np.full((h, w, k), -np.inf)
    for (r, c), col in columns.items():
        for i, (a, b) in enumerate(col):
            lo[r, c, i], hi[r, c, i] = a, b
    return lo, hi


LO, HI = solid_intervals(HOUSE)


def pixel_rays(renderer: Renderer, yaw_rad: float, rows: np.ndarray, cols: np.ndarray):
    """World directions of pixel centres, scaled so the forward component is 1 (t = axis depth)."""
    k = renderer.intrinsics
    a = (cols - k.cx_px) / k.fx_px  # right
    b = (rows - k.cy_px) / k.fy_px  # down
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    # forward (c, s, 0), right (s, -c, 0), down (0, 0, -1)
    return c + a * s, s - a * c, -b


def raycast_depth(
    house: House, pose: tuple[float, float, float], renderer: Renderer, rows, cols
) -> np.ndarray:
    """Depth along the optical axis of the first solid or floor hit; inf when none."""
    x, y, yaw = pose
    dx, dy, dz = pixel_rays(renderer, yaw, rows.astype(float), cols.astype(float))
    z0 = renderer.camera_height_m
    n = len(dx)
    gx, gy = (x - house.origin_x_m) / RES, (y - house.origin_y_m) / RES
    col = np.full(n, int(np.floor(gx)))
    row = np.full(n, int(np.floor(gy)))
    with np.errstate(divide="ignore", invalid="ignore"):
        vx, vy = dx / RES, dy / RES
        step_c, step_r = np.sign(vx).astype(int), np.sign(vy).astype(int)
        t_max_c = np.where(vx != 0, (col + (step_c > 0) - gx) / vx, np.inf)
        t_max_r = np.where(vy != 0, (row + (step_r > 0) - gy) / vy, np.inf)
        t_dc = np.where(vx != 0, 1.0 / np.abs(vx), np.inf)
        t_dr = np.where(vy != 0, 1.0 / np.abs(vy), np.inf)
        t_floor = np.where(dz < 0, z0 / -dz, np.inf)
    t_enter = np.zeros(n)
    out = np.full(n, np.inf)
    active = np.ones(n, bool)
    hgt, wid = house.shape
    for _ in range(4 * (hgt + wid)):
        idx = np.flatnonzero(active)
        if len(idx) == 0:
            break
        r, c = row[idx], col[idx]
        inside = (r >= 0) & (r < hgt) & (c >= 0) & (c < wid)
        # Off the grid only the ground plane remains.
        gone = idx[~inside]
        out[gone] = t_floor[gone]
        active[gone] = False
        idx, r, c = idx[inside], r[inside], c[inside]
        te = t_enter[idx]
        tx = np.minimum(t_max_c[idx], t_max_r[idx])
        z_en = z0 + dz[idx] * te
        z_ex = z0 + dz[idx] * tx
        zl, zh = np.minimum(z_en, z_ex)[:, None], np.maximum(z_en, z_ex)[:, None]
        lo, hi = LO[r, c] if house is HOUSE else None, HI[r, c] if house is HOUSE else None
        overlap = (zh >= lo) & (zl <= hi)
        with np.errstate(divide="ignore", invalid="ignore"):
            d = dz[idx][:, None]
            t_hit = np.where(
                (z_en[:, None] >= lo) & (z_en[:, None] <= hi),
                te[:, None],
                np.where(z_en[:, None] < lo, (lo - z0) / d, (hi - z0) / d),
            )
        t_solid = np.where(overlap, t_hit, np.inf).min(axis=1)
        tf = t_floor[idx]
        t = np.minimum(t_solid, np.where(tf <= tx, tf, np.inf))
        hit = np.isfinite(t)
        out[idx[hit]] = t[hit]
        active[idx[hit]] = False
        # Advance the rays still flying to their next cell.
        go = ~hit
        idx, tx = idx[go], tx[go]
        along_c = t_max_c[idx] <= t_max_r[idx]
        ic, ir = idx[along_c], idx[~along_c]
        col[ic] += step_c[ic]
        t_max_c[ic] += t_dc[ic]
        row[ir] += step_r[ir]
        t_max_r[ir] += t_dr[ir]
        t_enter[idx] = tx
    return out


# ---- fixtures -------------------------------------------------------------------------------
@pytest.fixture(scope="module", params=SIZES, ids=lambda s: f"{s[0]}x{s[1]}")
def renderer(request: pytest.FixtureRequest):
    width, height = request.param
    with Renderer(HOUSE, width=width, height=height, object_shapes="prisms") as r:
        yield r


@pytest.fixture(scope="module", params=SIZES, ids=lambda s: f"{s[0]}x{s[1]}")
def parts_renderer(request: pytest.FixtureRequest):
    width, height = request.param
    with Renderer(HOUSE, width=width, height=height) as r:
        yield r


def sample_pixels(r: Renderer, n_max: int = 20000) -> tuple[np.ndarray, np.ndarray]:
    stride = max(1, int(np.ceil(np.sqrt(r.width * r.height / n_max))))
    rows, cols = np.mgrid[0 : r.height : stride, 0 : r.width : stride]
    return rows.ravel(), cols.ravel()


# ---- tests ----------------------------------------------------------------------------------
def test_poses_are_free() -> None:
    for x, y, _ in POSES:
        assert HOUSE.navigable[HOUSE.world_to_cell(x, y)], (x, y)


def test_frame_types(renderer: Renderer) -> None:
    f = renderer.render(*POSES[0])
    assert isinstance(f, RenderedFrame)
    h, w = renderer.height, renderer.width
    assert f.rgb.shape == (h, w, 3) and f.rgb.dtype == np.uint8
    assert f.depth_m.shape == (h, w) and f.depth_m.dtype == np.float32
    assert f.labels.shape == (h, w) and f.labels.dtype == np.uint8
    assert f.rgb.std() > 10, "RGB should show shaded, textured rooms, not a flat colour"


@pytest.mark.parametrize("pose", POSES)
def test_depth_matches_grid_raycast(renderer: Renderer, pose) -> None:
    f = renderer.render(*pose)
    rows, cols = sample_pixels(renderer)
    truth = raycast_depth(HOUSE, pose, renderer, rows, cols)
    got = f.depth_m[rows, cols].astype(float)
    # Stay clear of the range limits, where a millimetre decides between a reading and none.
    inside = (truth > renderer.depth_min_m + 0.02) & (truth < renderer.depth_max_m - 0.02)
    assert inside.sum() > 0.3 * len(rows)
    err = np.abs(got[inside] - truth[inside])
    # Only silhouette pixels, where the pixel centre grazes an edge, may disagree by more (a few
    # pixels in a 640x480 frame); everywhere else the depth is exact to float precision.
    assert np.mean(err > RES) < 1e-3, f"{np.mean(err > RES):.4f} of pixels off by > 5 cm"
    assert np.percentile(err, 99) < 1e-3
    outside = (truth < renderer.depth_min_m - 0.02) | (truth > renderer.depth_max_m + 0.02)
    if outside.any():
        assert np.mean(got[outside] != 0.0) < 0.003, "out-of-range depth must read 0"


@pytest.mark.parametrize("pose", POSES)
def test_labels_land_on_their_object_cells(parts_renderer: Renderer, pose) -> None:
    renderer = parts_renderer
    f = renderer.render(*pose)
    x, y, yaw = pose
    v, u = np.nonzero((f.labels != LABEL_NONE) & (f.depth_m > 0))
    if len(v) == 0:
        pytest.skip("no labelled pixel in range from this pose")
    d = f.depth_m[v, u].astype(float)
    dx, dy, dz = pixel_rays(renderer, yaw, v.astype(float), u.astype(float))
    px, py, pz = x + d * dx, y + d * dy, renderer.camera_height_m + d * dz
    col = np.floor((px - HOUSE.origin_x_m) / RES).astype(int)
    row = np.floor((py - HOUSE.origin_y_m) / RES).astype(int)
    cat_of = np.array([o.category_index for o in HOUSE.objects])
    zmin = np.array([o.z_min_m for o in HOUSE.objects])
    zmax = np.array([o.z_max_m for o in HOUSE.objects])
    want = f.labels[v, u].astype(int) - LABEL_OFFSET
    ok = np.zeros(len(v), bool)
    # A surface point lies on the border of its cell: accept the cell or a neighbour (one cell).
    for dr in (-1, 0, 1):
        for dc in (-1, 0, 1):
            rr = np.clip(row + dr, 0, HOUSE.shape[0] - 1)
            cc = np.clip(col + dc, 0, HOUSE.shape[1] - 1)
            inst = HOUSE.object_map[rr, cc]
            has = inst != NO_INSTANCE
            i = np.where(has, inst, 0)
            ok |= has & (cat_of[i] == want) & (pz >= zmin[i] - RES) & (pz <= zmax[i] + RES)
    assert ok.mean() > 0.995, f"{(~ok).sum()} of {len(ok)} labelled pixels off their object"


def test_every_object_category_gets_its_label() -> None:
    with Renderer(HOUSE, 160, 120) as r:
        seen = set()
        for yaw in np.linspace(-np.pi, np.pi, 12, endpoint=False):
            for x, y, _ in POSES:
                seen |= set(np.unique(r.render(x, y, yaw).labels).tolist())
    expected = {LABEL_OFFSET + o.category_index for o in HOUSE.objects} | {LABEL_NONE}
    assert seen == expected


@pytest.mark.parametrize("hfov_deg", [79.0, 60.0])
@pytest.mark.parametrize("size", SIZES, ids=lambda s: f"{s[0]}x{s[1]}")
def test_hfov_object_column_and_wall_top_row(hfov_deg: float, size) -> None:
    """A thin pole at a known bearing lands at u = cx - fx tan(bearing); a wall top at height H,
    distance D lands at v = cy - fy (H - camera height) / D."""
    h, w = 60, 100
    obstacle = np.zeros((h, w), bool)
    obstacle[:, -2:] = True  # the far wall, at x = 4.9 m
    object_map = np.full((h, w), NO_INSTANCE, np.int32)
    object_map[40, 60] = 0  # a 5 cm pole
    obstacle[40, 60] = True
    house = House(
        "fov",
        RES,
        0.0,
        0.0,
        ~obstacle,
        obstacle,
        np.full((h, w), NO_INSTANCE, np.int32),
        (),
        object_map,
        (ObjectInstance(0, "bottle", 0.0, 2.0),),
        wall_height_m=WALL_H,
    )
    cam_x, cam_y = 0.5, 1.0
    pole_x, pole_y = house.cell_to_world(40, 60)
    bearing = np.arctan2(pole_y - cam_y, pole_x - cam_x)  # CCW: to the left of the image centre
    width, height = size
    with Renderer(house, width, height, hfov_deg=hfov_deg, depth_max_m=10.0) as r:
        k = r.intrinsics
        f = r.render(cam_x, cam_y, 0.0)
        cols = np.nonzero((f.labels == LABEL_OFFSET + object_index("bottle")).any(axis=0))[0]
        assert len(cols) > 0
        expected_u = k.cx_px - k.fx_px * np.tan(bearing)
        assert abs(cols.mean() - expected_u) <= max(1.0, 0.01 * width)
        # Wall top straight ahead: the top row where depth reads the wall.
        wall_d = 4.9 - cam_x
        column = f.depth_m[:, int(round(k.cx_px))]
        top_row = np.nonzero(column > 0)[0].min()
        expected_v = k.cy_px - k.fy_px * (WALL_H - CAMERA_H) / wall_d
        assert abs(top_row - expected_v) <= 1.0
    assert k.fx_px == pytest.approx((width / 2) / np.tan(np.deg2rad(hfov_deg) / 2))
    assert np.tan(np.deg2rad(r.vfov_deg) / 2) == pytest.approx(
        np.tan(np.deg2rad(hfov_deg) / 2) * height / width
    )


def test_out_of_range_reads_zero() -> None:
    with Renderer(HOUSE, 160, 120) as r:
        # 0.3 m from the west wall's face (x = -0.9 m): every wall pixel is too near.
        f = r.render(-0.6, 1.0, np.pi)
        centre = f.depth_m[40:80, 60:100]
        assert np.all(centre == 0.0)
        # Sky (there is no ceiling) reads 0, however wide the range.
        valid = f.depth_m[f.depth_m > 0]
        assert len(valid) == 0 or valid.min() >= r.depth_min_m
        f = r.render(*POSES[0])
        valid = f.depth_m[f.depth_m > 0]
        assert valid.min() >= r.depth_min_m and valid.max() <= r.depth_max_m
    with Renderer(HOUSE, 160, 120, depth_min_m=0.05, depth_max_m=50.0, object_shapes="prisms") as r:
        f = r.render(*POSES[0])
        rows, cols = np.mgrid[0:120, 0:160]
        truth = raycast_depth(HOUSE, POSES[0], r, rows.ravel(), cols.ravel()).reshape(120, 160)
        sky = ~np.isfinite(truth)
        assert sky[0].mean() > 0.5
        assert np.all(f.depth_m[sky] == 0.0)
    with Renderer(HOUSE, 160, 120, depth_min_m=0.1, depth_max_m=20.0) as r:
        f = r.render(-0.6, 1.0, np.pi)
        assert np.all(np.abs(f.depth_m[40:80, 60:100] - 0.3) < 0.01)


def test_habitat_normalised_depth_round_trip() -> None:
    d = np.array([[0.0, 0.5, 2.75, 5.0]], np.float32)
    n = habitat_normalized_depth(d, 0.5, 5.0)
    np.testing.assert_allclose(n, [[1.0, 0.0, 0.5, 1.0]])
    back = metric_depth_from_habitat(np.array([[1.0, 0.0, 0.5, 0.999]], np.float32), 0.5, 5.0)
    np.testing.assert_allclose(back, [[0.0, 0.0, 2.75, 0.5 + 0.999 * 4.5]], rtol=1e-6)
    with pytest.raises(ValueError):
        habitat_normalized_depth(d, 5.0, 0.5)


def test_noise_is_seeded_and_deterministic() -> None:
    noise = DepthNoise(multiplicative_std=0.02, additive_std_m=0.01, dropout_prob=0.1, seed=7)
    pose = POSES[0]
    with Renderer(HOUSE, 160, 120) as clean_r:
        clean = clean_r.render(*pose).depth_m
    frames = []
    for seed in (7, 7, 8):
        with Renderer(HOUSE, 160, 120, depth_noise=DepthNoise(0.02, 0.01, 0.1, seed)) as r:
            frames.append([r.render(*pose).depth_m for _ in range(2)])
    np.testing.assert_array_equal(frames[0][0], frames[1][0])
    np.testing.assert_array_equal(frames[0][1], frames[1][1])
    assert not np.array_equal(frames[0][0], frames[0][1]), "successive frames draw new noise"
    assert not np.array_equal(frames[0][0], frames[2][0]), "another seed, other noise"
    noisy = frames[0][0]
    both = (clean > 1.0) & (clean < 4.0) & (noisy > 0)
    rel = (noisy[both] - clean[both]) / clean[both]
    assert 0.01 < rel.std() < 0.04
    dropped = (clean > 1.0) & (clean < 4.0) & (noisy == 0)
    frac = dropped.sum() / ((clean > 1.0) & (clean < 4.0)).sum()
    assert 0.06 < frac < 0.14
    assert noisy[noisy > 0].min() >= 0.5 and noisy.max() <= 5.0
    assert noise.seed == 7
    with pytest.raises(ValueError):
        DepthNoise(dropout_prob=1.5)


def test_labels_off_skips_second_pass() -> None:
    with Renderer(HOUSE, 160, 120) as r:
        full = r.render(*POSES[1])
        fast = r.render(*POSES[1], labels=False)
        assert r.last_timings_ms["segmentation_pass"] < 1.0  # skipped: two clock reads apart
    np.testing.assert_array_equal(full.rgb, fast.rgb)
    np.testing.assert_array_equal(full.depth_m, fast.depth_m)
    assert not fast.labels.any()


def test_close_is_final() -> None:
    r = Renderer(HOUSE, 160, 120)
    r.render(*POSES[0])
    r.close()
    r.close()
    with pytest.raises(RenderError, match="after close"):
        r.render(*POSES[0])


def test_bad_arguments() -> None:
    with pytest.raises(ValueError, match="depth range"):
        Renderer(HOUSE, 160, 120, depth_min_m=5.0, depth_max_m=1.0)
    with pytest.raises(ValueError, match="hfov"):
        Renderer(HOUSE, 160, 120, hfov_deg=180.0)
    bad = House(
        "bad-fixture",
        RES,
        0.0,
        0.0,
        np.ones((4, 4), bool),
        np.zeros((4, 4), bool),
        np.full((4, 4), NO_INSTANCE, np.int32),
        (),
        np.full((4, 4), NO_INSTANCE, np.int32),
        (),
        meta={"fixtures": [["counter", 0, 9, 0, 2, 0.9]]},
    )
    with pytest.raises(ValueError, match="fixture 0"):
        Renderer(bad, 160, 120)


def test_merge_rectangles_exact_cover() -> None:
    rng = np.random.default_rng(0)
    for p in (0.05, 0.5, 0.95):
        mask = rng.random((37, 53)) < p
        rects = merge_rectangles(mask)
        cover = np.zeros(mask.shape, int)
        for r0, c0, r1, c1 in rects:
            cover[r0:r1, c0:c1] += 1
        np.testing.assert_array_equal(cover, mask.astype(int))
    walls = np.zeros((200, 300), bool)
    walls[:3], walls[-3:], walls[:, :3], walls[:, -3:] = True, True, True, True
    walls[50:150, 100:104] = True
    assert len(merge_rectangles(walls)) <= 5
    assert len(merge_rectangles(np.zeros((5, 5), bool))) == 0


def test_merged_scene_is_a_few_geoms() -> None:
    with Renderer(HOUSE, 160, 120, appearance="category") as r:
        # ground + 2 floors + walls + 8 object categories + support + 2 fixture kinds
        assert r.model.ngeom == len(r.scene.geom_labels) <= 16
        assert r.scene.n_wall_boxes < 20
    with Renderer(HOUSE, 160, 120, appearance="random") as r:
        # One geom per instance and material (at most 5 part materials an instance) instead.
        assert r.model.ngeom == len(r.scene.geom_labels) <= 8 + 5 * len(HOUSE.objects)


def test_procedural_house_renders() -> None:
    """Smoke test on a generated house (rooms, fixtures, objects on supports)."""
    house = procedural.generate_house(1)
    # The middle of the most open room, looking all round.
    clearance = ndimage.distance_transform_edt(np.pad(house.navigable, 1))[1:-1, 1:-1]
    row, col = np.unravel_index(int(np.argmax(clearance)), clearance.shape)
    x, y = house.cell_to_world(row, col)
    with Renderer(house, 160, 120) as r:
        frames = [r.render(x, y, yaw) for yaw in np.linspace(0, 2 * np.pi, 8, endpoint=False)]
    labels = set(np.unique(np.concatenate([f.labels.ravel() for f in frames])).tolist())
    present = {LABEL_OFFSET + o.category_index for o in house.objects} | {LABEL_NONE}
    assert labels <= present
    assert len(labels) > 1, "a room's middle should see some object"
    assert np.mean([(f.depth_m > 0).mean() for f in frames]) > 0.3


def test_mask_surface_emits_only_outer_faces() -> None:
    square = np.ones((3, 3), bool)
    verts, tris, uv = mask_surface(square, 0.0, 1.0, RES, 0.0, 0.0)
    assert len(tris) == 2 + 4 * 2  # one top quad, one quad per side
    assert verts.min(axis=0) == pytest.approx([0.0, 0.0, 0.0])
    assert verts.max(axis=0) == pytest.approx([3 * RES, 3 * RES, 1.0])
    assert uv.shape == (len(verts), 2)
    # Every neighbour unseeable: only the cap is left.
    _, tris, _ = mask_surface(square, 0.0, 1.0, RES, 0.0, 0.0, seen_from=np.zeros((5, 5), bool))
    assert len(tris) == 2


def test_faces_towards_sealed_pockets_are_dropped() -> None:
    h, w = 60, 80
    obstacle = np.zeros((h, w), bool)
    obstacle[:2], obstacle[-2:], obstacle[:, :2], obstacle[:, -2:] = True, True, True, True
    obstacle[20:40, 30:50] = True
    pocket = np.zeros((h, w), bool)
    pocket[24:36, 34:46] = True  # walled in on every side: no camera can look into it
    obstacle &= ~pocket
    house = House(
        "pocket",
        RES,
        0.0,
        0.0,
        ~obstacle & ~pocket,
        obstacle,
        np.full((h, w), NO_INSTANCE, np.int32),
        (),
        np.full((h, w), NO_INSTANCE, np.int32),
        (),
    )
    camera = CameraSpec(160, 120, 79.0)
    every_face = build_scene(house, camera).n_triangles
    seen_faces = build_scene(house, camera, camera_height_m=CAMERA_H).n_triangles
    # Gone: the pocket's 4 inner wall faces, the outer wall's 4 outward faces, and wall tops.
    assert seen_faces < every_face
    with Renderer(house, 160, 120) as r:
        f = r.render(0.5, 0.5, np.pi / 4)
        assert (f.depth_m > 0).mean() > 0.5
        assert not f.labels.any()
        assert r.last_timings_ms["segmentation_pass"] < 1.0  # no objects: no second pass


def test_bad_gl_backend_is_a_clear_error() -> None:
    code = (
        "from tests.world.test_render import HOUSE\n"
        "from lrognav.world.render import Renderer, RenderError\n"
        "try:\n"
        "    Renderer(HOUSE, 160, 120)\n"
        "except RenderError as exc:\n"
        "    print(exc)\n"
    )
    env = {**os.environ, "MUJOCO_GL": "no-such-backend"}
    root = Path(__file__).resolve().parents[2]
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, cwd=root, capture_output=True, text=True, timeout=60
    )
    assert "MUJOCO_GL=egl" in out.stdout, out.stdout + out.stderr


def test_cli_render_writes_the_mosaic(tmp_path: Path) -> None:
    from matplotlib.image import imread

    from lrognav.cli import main

    out = tmp_path / "frame.png"
    argv = ["sim", "render", "--house", "procedural:1", "--width", "160", "--height", "120"]
    assert main([*argv, "--out", str(out)]) == 0
    image = imread(out)
    assert image.shape[:2] == (120, 3 * 160)
    with pytest.raises(SystemExit):
        main([*argv, "--pose", "1,2", "--out", str(out)])
    assert main([*argv, "--pose", "900,0,0", "--out", str(out)]) == 2
