"""SemanticMapper on analytic scenes: walls, labels, height band, invalid depth, pose algebra."""

from __future__ import annotations

import numpy as np
import pytest

from lrognav.categories import (
    LABEL_OFFSET,
    LABEL_OTHER,
    ONLINE_CATEGORY_OFFSET,
    ONLINE_CURRENT_LOCATION,
    ONLINE_EXPLORED,
    ONLINE_OBSTACLE,
    ONLINE_PAST_LOCATIONS,
    object_index,
)
from lrognav.mapping import MapperConfig, SemanticMapper, model_input
from tests.mapping.scenes import Panel, render, rotate_panel

CFG = MapperConfig()
RES = CFG.resolution_m
INTR = CFG.intrinsics(160, 120)
CHAIR = LABEL_OFFSET + object_index("chair")
CLOCK = LABEL_OFFSET + object_index("clock")
GEOMETRIC = [ONLINE_OBSTACLE, ONLINE_EXPLORED]
MAPPED = [ONLINE_OBSTACLE, ONLINE_EXPLORED, *range(ONLINE_CATEGORY_OFFSET, 20)]


def mapper_at(x_m: float, y_m: float, config: MapperConfig = CFG) -> SemanticMapper:
    m = SemanticMapper(config)
    m.reset(x_m, y_m)
    return m


def observe(m: SemanticMapper, panels: list[Panel], pose: tuple[float, float, float]) -> None:
    depth, labels = render(panels, *pose, INTR, CFG.camera_height_m)
    m.update(depth, labels, *pose)


def cell_centres(m: SemanticMapper, mask: np.ndarray) -> np.ndarray:
    rows, cols = np.nonzero(mask)
    return np.stack([m.origin_x_m + (cols + 0.5) * RES, m.origin_y_m + (rows + 0.5) * RES], axis=1)


def distance_to_line(p: np.ndarray, panel: Panel) -> np.ndarray:
    a = np.array([panel.x0_m, panel.y0_m])
    e = np.array([panel.x1_m, panel.y1_m]) - a
    n = np.array([-e[1], e[0]]) / np.linalg.norm(e)
    return np.abs((p - a) @ n)


def wall_ahead(pose: tuple[float, float, float], distance_m: float, tilt_rad: float) -> Panel:
    """A 12 m wall whose nearest point is ``distance_m`` straight ahead, turned by ``tilt``."""
    x, y, yaw = pose
    cx, cy = x + distance_m * np.cos(yaw), y + distance_m * np.sin(yaw)
    d = yaw + np.pi / 2 + tilt_rad
    return Panel(cx - 6 * np.cos(d), cy - 6 * np.sin(d), cx + 6 * np.cos(d), cy + 6 * np.sin(d))


def to_agent(m_pts: np.ndarray, pose: tuple[float, float, float]) -> tuple[np.ndarray, np.ndarray]:
    x, y, yaw = pose
    dx, dy = m_pts[:, 0] - x, m_pts[:, 1] - y
    return dx * np.cos(yaw) + dy * np.sin(yaw), -dx * np.sin(yaw) + dy * np.cos(yaw)


POSES = [(0.0, 0.0, 0.0), (1.3, -0.7, 0.4), (-2.1, 3.3, 2.0), (0.4, 0.2, -1.9), (5.0, 5.0, np.pi)]


@pytest.mark.parametrize("pose", POSES)
@pytest.mark.parametrize("tilt_deg", [0.0, 25.0])
def test_a_wall_lands_on_its_line_and_the_floor_before_it_is_free(pose, tilt_deg) -> None:
    wall = wall_ahead(pose, 3.02, np.deg2rad(tilt_deg))
    m = mapper_at(pose[0] + 0.3, pose[1] - 0.2)  # the map origin need not be the camera
    observe(m, [wall], pose)
    obstacle = m.map[ONLINE_OBSTACLE] > 0.5
    centres = cell_centres(m, obstacle)
    assert len(centres) > 60
    assert distance_to_line(centres, wall).max() <= RES

    # Every cell of the wall that the camera sees in its vision window is marked.
    s = np.linspace(0.0, 1.0, 12001)[:, None]
    line = np.array([wall.x0_m, wall.y0_m]) + s * np.array(
        [wall.x1_m - wall.x0_m, wall.y1_m - wall.y0_m]
    )
    fwd, left = to_agent(line, pose)
    # Where neighbouring pixel rays hit the wall more than a cell apart (far, oblique), cells
    # between them stay empty, in SemExp too: ask for cells only where the rays are dense.
    # Columns are uniform in tan(angle); the spacing along the wall grows with 1 / cos(incidence).
    ray = np.arctan2(left, fwd)
    spacing = np.hypot(fwd, left) * np.cos(ray) ** 2 / INTR.fx_px
    normal = np.array([wall.y0_m - wall.y1_m, wall.x1_m - wall.x0_m]) / 12.0
    incidence = np.abs(np.cos(ray + pose[2]) * normal[0] + np.sin(ray + pose[2]) * normal[1])
    seen = (
        (fwd > 0.5)
        & (fwd < CFG.vision_range_m - RES)
        & (np.abs(left) < CFG.vision_range_m / 2 - RES)
        & (np.abs(left) < fwd * np.tan(np.deg2rad(CFG.hfov_deg) / 2) - RES)
        & (spacing / incidence < RES)
    )
    # By length of wall: each image column gives one wall point, about 3 cm apart at 3 m, so a
    # cell that a slanted wall only clips at a corner (a chord of 1-3 cm) can lie between two;
    # that is a few per cent of the length.
    cells = np.array([m.world_to_cell(*p) for p in line[seen]])
    assert len(cells) > 1000
    assert obstacle[cells[:, 0], cells[:, 1]].mean() >= 0.9

    # Floor in the central view cone from 1.6 m (nearer floor is below the image) to 2.1 m
    # (beyond, 160x120 pixels land more than a cell apart on the floor) is explored, not obstacle.
    centres_all = cell_centres(m, np.ones_like(obstacle))
    fwd, left = to_agent(centres_all, pose)
    floor = (fwd > 1.6) & (fwd < 2.1) & (np.abs(left) < 0.5 * fwd)
    floor = floor.reshape(obstacle.shape)
    assert floor.sum() > 200
    assert m.map[ONLINE_EXPLORED][floor].min() == 1.0
    assert not obstacle[floor].any()
    assert not (m.map[ONLINE_OBSTACLE] > 0)[~obstacle].any()  # thresholds 1: values are 0 or 1


def test_a_labelled_patch_lands_in_its_category_channel() -> None:
    pose = (0.0, 0.0, 0.3)
    wall = wall_ahead(pose, 2.5, 0.0)
    # Chair patch 0.4 m wide at 0.3-0.8 m, 1 mm in front of the wall, left of centre; a
    # clock above the obstacle band; an "other" patch on the right.
    dx, dy = wall.x1_m - wall.x0_m, wall.y1_m - wall.y0_m
    nx, ny = np.cos(pose[2]) * 0.001, np.sin(pose[2]) * 0.001

    def patch(s0: float, s1: float, z0: float, z1: float, label: int) -> Panel:
        return Panel(
            wall.x0_m + s0 * dx - nx,
            wall.y0_m + s0 * dy - ny,
            wall.x0_m + s1 * dx - nx,
            wall.y0_m + s1 * dy - ny,
            z0,
            z1,
            label,
        )

    # s runs along the wall from its right end (seen from the camera) to its left end.
    chair = patch(0.55, 0.5833, 0.3, 0.8, CHAIR)
    clock = patch(0.40, 0.45, 1.2, 1.5, CLOCK)
    other = patch(0.42, 0.45, 0.3, 0.6, LABEL_OTHER)
    m = mapper_at(0.0, 0.0)
    observe(m, [wall, chair, clock, other], pose)

    chair_ch = m.map[ONLINE_CATEGORY_OFFSET + object_index("chair")]
    cells = cell_centres(m, chair_ch > 0)
    assert len(cells) >= 6
    assert distance_to_line(cells, chair).max() <= RES
    a = np.array([chair.x0_m, chair.y0_m])
    e = np.array([chair.x1_m, chair.y1_m]) - a
    along = (cells - a) @ e / (e @ e)
    assert along.min() >= -RES / np.linalg.norm(e) and along.max() <= 1 + RES / np.linalg.norm(e)
    assert chair_ch.max() == 1.0  # many band points per cell at 2.5 m: count / 5 clamps to 1
    assert np.all(m.map[ONLINE_OBSTACLE][chair_ch > 0] == 1.0)

    other_ch = m.map[ONLINE_CATEGORY_OFFSET + LABEL_OTHER - LABEL_OFFSET]
    assert distance_to_line(cell_centres(m, other_ch > 0), other).max() <= RES
    assert (other_ch > 0).sum() >= 3
    # The clock hangs above the obstacle band, so SemExp's band rule leaves it off the map.
    assert not m.map[ONLINE_CATEGORY_OFFSET + object_index("clock")].any()
    used = {ONLINE_CATEGORY_OFFSET + object_index("chair"), 19}
    for ch in set(range(ONLINE_CATEGORY_OFFSET, 20)) - used:
        assert not m.map[ch].any(), ch


def single_pixel_depth(heights_m: list[float], col: int) -> tuple[np.ndarray, list[int]]:
    """Depth image with one pixel per requested point height in column ``col``, else 0.

    Each pixel's depth is chosen so that its point sits at the height asked for; the rows are
    picked so that the depth stays within the 5 m range.
    """
    depth = np.zeros(INTR.shape, np.float32)
    rows = []
    for z in heights_m:
        dz = z - CFG.camera_height_m
        for v in range(INTR.height) if dz > 0 else range(INTR.height - 1, -1, -1):
            up = -(v - INTR.cy_px) / INTR.fy_px
            if up * dz > 0 and 0.6 < dz / up < 4.5 and v not in rows:
                depth[v, col] = dz / up
                rows.append(v)
                break
        else:
            raise AssertionError(f"no pixel reaches {z} m")
    return depth, rows


@pytest.mark.parametrize(
    ("height_m", "is_obstacle"),
    [(0.245, False), (0.255, True), (0.5, True), (0.885, True), (0.895, False), (2.0, False)],
)
def test_only_the_obstacle_band_marks_obstacles(height_m, is_obstacle) -> None:
    depth, _ = single_pixel_depth([height_m], col=80)
    m = mapper_at(0.0, 0.0)
    m.update(depth, None, 0.0, 0.0, 0.0)
    assert m.map[ONLINE_EXPLORED].sum() == 1.0  # every height in [-0.4, 3.6) explores
    assert bool(m.map[ONLINE_OBSTACLE].sum() == 1.0) is is_obstacle


def test_low_and_high_panels_are_explored_but_not_obstacles() -> None:
    pose = (0.0, 0.0, 0.0)
    low = Panel(2.0, -3.0, 2.0, 3.0, 0.0, 0.24)  # a kerb
    high = Panel(3.0, -3.0, 3.0, 3.0, 0.90, 2.5)  # a cabinet hanging above the camera
    m = mapper_at(0.0, 0.0)
    observe(m, [low, high], pose)
    assert not m.map[ONLINE_OBSTACLE].any()
    for panel in (low, high):
        near = distance_to_line(cell_centres(m, np.ones(m.map.shape[1:], bool)), panel) < RES
        assert m.map[ONLINE_EXPLORED].ravel()[near].sum() > 40
    band = Panel(2.5, -3.0, 2.5, 3.0, 0.30, 0.80)
    observe(m, [band], pose)
    assert m.map[ONLINE_OBSTACLE].sum() > 40


def test_category_counts_are_divided_by_the_category_threshold() -> None:
    heights = [0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.85]
    for n, expected in ((3, 0.6), (7, 1.0)):
        depth, rows = single_pixel_depth(heights[:n], col=40)
        # Same column and same depth: one point per pixel, all in one cell.
        depth[rows] = depth[rows[0], 40]
        labels = np.zeros(INTR.shape, np.uint8)
        labels[rows, 40] = CHAIR
        m = mapper_at(0.0, 0.0)
        m.update(depth, labels, 0.0, 0.0, 0.0)
        chair = m.map[ONLINE_CATEGORY_OFFSET + object_index("chair")]
        assert np.count_nonzero(chair) == 1
        assert chair.max() == pytest.approx(expected)
        assert m.map[ONLINE_OBSTACLE].max() == 1.0


@pytest.mark.parametrize("fill", [0.0, 6.0, np.nan])
def test_no_reading_or_out_of_range_depth_marks_nothing(fill) -> None:
    m = mapper_at(1.0, 2.0)
    depth = np.full(INTR.shape, fill, np.float32)
    labels = np.full(INTR.shape, CHAIR, np.uint8)
    m.update(depth, labels, 1.0, 2.0, 0.7)
    assert not m.map[MAPPED].any()
    assert m.map[ONLINE_CURRENT_LOCATION].sum() == 25


def test_frames_fuse_by_elementwise_max() -> None:
    wall = Panel(3.0, -4.0, 3.0, 4.0, label=CHAIR)
    pose_a, pose_b = (0.0, 0.0, 0.2), (0.5, 1.0, -0.5)
    both, only_a, only_b = mapper_at(0, 0), mapper_at(0, 0), mapper_at(0, 0)
    observe(both, [wall], pose_a)
    observe(both, [wall], pose_b)
    observe(only_a, [wall], pose_a)
    observe(only_b, [wall], pose_b)
    np.testing.assert_array_equal(
        both.map[MAPPED], np.maximum(only_a.map[MAPPED], only_b.map[MAPPED])
    )
    # Both views put the wall on the same line; together they see more of it than either.
    wall_cells = both.map[ONLINE_OBSTACLE] > 0
    assert distance_to_line(cell_centres(both, wall_cells), wall).max() <= RES
    assert wall_cells.sum() > max((only_a.map[0] > 0).sum(), (only_b.map[0] > 0).sum())


def cells_agree(a: np.ndarray, b: np.ndarray) -> None:
    """Two boolean maps agree up to points that sit exactly on a cell edge (float rounding)."""
    assert a.sum() > 50
    assert np.logical_xor(a, b).sum() <= 0.01 * max(a.sum(), b.sum())


def test_the_same_scene_from_another_map_origin_gives_the_same_world_cells() -> None:
    panels = [Panel(3.0, -4.0, 3.0, 4.0), Panel(-1.0, 2.2, 4.0, 2.6)]
    pose = (0.2, 0.1, 0.6)
    m1, m2 = mapper_at(0.0, 0.0), mapper_at(-0.35, 0.6)  # origins 7 and 12 cells apart
    observe(m1, panels, pose)
    observe(m2, panels, pose)
    dr = round((m2.origin_y_m - m1.origin_y_m) / RES)
    dc = round((m2.origin_x_m - m1.origin_x_m) / RES)
    shifted = np.roll(m1.map, (-dr, -dc), axis=(1, 2))
    for ch in GEOMETRIC:
        cells_agree(shifted[ch] > 0, m2.map[ch] > 0)


@pytest.mark.parametrize("quarter_turns", [1, 2, 3])
def test_turning_scene_and_pose_by_90_deg_turns_the_map(quarter_turns) -> None:
    start = (0.7, -0.4)
    panels = [Panel(3.0, -4.0, 3.5, 4.0, label=CHAIR), Panel(-1.0, 2.2, 4.0, 2.6)]
    poses = [(0.7, -0.4, 0.3), (1.2, 0.5, -0.8)]
    turned_panels = [rotate_panel(p, *start, quarter_turns) for p in panels]

    def turn(pose: tuple[float, float, float]) -> tuple[float, float, float]:
        p = rotate_panel(Panel(pose[0], pose[1], 0.0, 0.0), *start, quarter_turns)
        return p.x0_m, p.y0_m, pose[2] + quarter_turns * np.pi / 2

    m, mt = mapper_at(*start), mapper_at(*start)
    for pose in poses:
        observe(m, panels, pose)
        observe(mt, turned_panels, turn(pose))
    # The start is the centre of cell (c, c): a quarter turn about it takes the cell at offset
    # (dr, dc) to (dc, -dr); the map array itself is not symmetric about c (480 is even).
    c = CFG.map_size_cells // 2
    for ch in (ONLINE_OBSTACLE, ONLINE_EXPLORED, ONLINE_CATEGORY_OFFSET + object_index("chair")):
        rows, cols = np.nonzero(m.map[ch])
        dr, dc = rows - c, cols - c
        for _ in range(quarter_turns):
            dr, dc = dc, -dr
        expected = np.zeros_like(m.map[ch], bool)
        expected[c + dr, c + dc] = True
        cells_agree(expected, mt.map[ch] > 0)


def test_reset_centres_the_map_on_the_start() -> None:
    m = mapper_at(3.21, -7.5)
    assert m.agent_cell() == (240, 240)
    assert m.cell_to_world(240, 240) == pytest.approx((3.21, -7.5))
    assert m.origin_x_m == pytest.approx(3.21 - 240.5 * RES)
    assert m.origin_y_m == pytest.approx(-7.5 - 240.5 * RES)
    assert m.world_to_cell(3.21 + 0.051, -7.5 - 0.026) == (239, 241)
    big = mapper_at(0.0, 0.0, MapperConfig(map_size_cells=960))
    assert big.map.shape == (20, 960, 960) and big.agent_cell() == (480, 480)
    observe(big, [Panel(3.0, -4.0, 3.0, 4.0)], (0.0, 0.0, 0.0))
    assert distance_to_line(cell_centres(big, big.map[0] > 0), Panel(3, -4, 3, 4)).max() <= RES
    # A second episode starts from a blank map.
    big.reset(10.0, 10.0)
    assert not big.map[MAPPED].any() and big.map[ONLINE_PAST_LOCATIONS].sum() == 25


def test_location_channels() -> None:
    m = mapper_at(0.0, 0.0)
    empty = np.zeros(INTR.shape, np.float32)
    m.update(empty, None, 1.0, 0.0, 0.0)
    current = m.map[ONLINE_CURRENT_LOCATION]
    assert current.sum() == 25 and m.agent_cell() == (240, 260)
    assert current[238:243, 258:263].all()
    assert m.map[ONLINE_PAST_LOCATIONS].sum() == 50  # start and here
    m.update(empty, None, 1.0, 1.0, 0.0)
    assert m.map[ONLINE_CURRENT_LOCATION].sum() == 25
    assert m.map[ONLINE_PAST_LOCATIONS].sum() == 75
    assert m.pose == (1.0, 1.0, 0.0)
    # At the edge the stamp is clipped; off the map nothing is stamped and nothing fails.
    m.update(empty, None, 11.95, 0.0, 0.0)  # the map ends at 11.975 m
    assert m.agent_cell() == (240, 479) and m.map[ONLINE_CURRENT_LOCATION].sum() == 5 * 3
    wall = Panel(14.0, -4.0, 14.0, 4.0)
    observe(m, [wall], (13.0, 0.0, 0.0))
    assert m.agent_cell()[1] > 479 and m.map[ONLINE_CURRENT_LOCATION].sum() == 0
    assert not m.map[ONLINE_OBSTACLE].any()


def test_errors_name_the_problem() -> None:
    m = SemanticMapper()
    depth = np.zeros(INTR.shape, np.float32)
    with pytest.raises(RuntimeError, match="reset"):
        m.update(depth, None, 0.0, 0.0, 0.0)
    m.reset(0.0, 0.0)
    with pytest.raises(ValueError, match=r"labels have shape \(10, 10\)"):
        m.update(depth, np.zeros((10, 10), np.uint8), 0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match=r"\[0, 16\].*got \[17, 17\]"):
        m.update(depth, np.full(INTR.shape, 17, np.uint8), 0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="integer image"):
        m.update(depth, np.zeros(INTR.shape, np.float32), 0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match=r"\(H, W\)"):
        m.update(depth[..., None], None, 0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="pose_yaw_rad must be finite"):
        m.update(depth, None, 0.0, 0.0, float("nan"))
    with pytest.raises(ValueError, match="map_size_cells"):
        MapperConfig(map_size_cells=0)
    with pytest.raises(ValueError, match="cat_pred_threshold"):
        MapperConfig(cat_pred_threshold=0.0)
    with pytest.raises(ValueError, match="obstacle band"):
        MapperConfig(obstacle_min_height_m=1.0)
    with pytest.raises(ValueError, match="fx_px"):
        MapperConfig(fx_px=100.0)


def test_calibrated_intrinsics_are_used() -> None:
    cfg = MapperConfig(fx_px=50.0, fy_px=50.0, cx_px=79.5, cy_px=59.5)
    assert cfg.intrinsics(160, 120).fx_px == 50.0
    m = mapper_at(0.0, 0.0, cfg)
    depth = np.zeros(INTR.shape, np.float32)
    depth[59, 0] = 2.0  # 79.5 px left of centre at f = 50 px: 3.18 m left
    m.update(depth, None, 0.0, 0.0, 0.0)
    rows, cols = np.nonzero(m.map[ONLINE_EXPLORED])
    assert len(rows) == 0  # beyond the 2.5 m half-window: dropped as SemExp's grid drops it
    depth[59, 0], depth[59, 40] = 0.0, 2.0  # 39.5 px: 1.58 m left
    m.update(depth, None, 0.0, 0.0, 0.0)
    assert m.world_to_cell(2.0, 1.58) in set(zip(*np.nonzero(m.map[ONLINE_EXPLORED]), strict=True))


def test_model_input_is_poni_do_proc() -> None:
    semantic = np.zeros((20, 4, 5), np.float32)
    semantic[ONLINE_OBSTACLE, 0, 0] = 1.0
    semantic[ONLINE_EXPLORED, 0, :2] = 1.0
    semantic[ONLINE_EXPLORED, 1, 1] = 0.4
    semantic[ONLINE_CATEGORY_OFFSET + 3, 2, 2] = 0.6
    semantic[19, 3, 3] = 1.0  # "other" is not a model input
    x = model_input(semantic)
    assert x.shape == (17, 4, 5) and x.dtype == np.float32
    assert x[0].tolist()[0] == [0.0, 1.0, 0.0, 0.0, 0.0] and x[0].sum() == 1.0
    np.testing.assert_array_equal(x[1], semantic[ONLINE_OBSTACLE])
    assert x[2 + 3, 2, 2] == pytest.approx(0.6) and x[2:].sum() == pytest.approx(0.6)
    batch = model_input(np.stack([semantic, semantic]))
    assert batch.shape == (2, 17, 4, 5)
    np.testing.assert_array_equal(batch[1], x)
    with pytest.raises(ValueError, match=r"\(20, H, W\)"):
        model_input(np.zeros((17, 4, 5), np.float32))


def test_height_band_profiles() -> None:
    """SemExp's band in effect, [0.225, 0.825) m, maps a 0.83-0.88 m shelf edge as free and a
    0.23 m kerb as obstacle; ours, [0.25, 0.89), the other way round."""
    import dataclasses

    assert (CFG.obstacle_low_m, CFG.obstacle_max_height_m) == pytest.approx((0.25, 0.89))
    semexp = dataclasses.replace(CFG, height_band="semexp")
    assert (semexp.obstacle_low_m, semexp.obstacle_max_height_m) == pytest.approx((0.225, 0.825))
    shelf = Panel(2.5, -3.0, 2.5, 3.0, 0.83, 0.88)
    kerb = Panel(2.0, -3.0, 2.0, 3.0, 0.0, 0.235)
    for cfg, shelf_seen, kerb_seen in ((CFG, True, False), (semexp, False, True)):
        for panel, expected in ((shelf, shelf_seen), (kerb, kerb_seen)):
            m = mapper_at(0.0, 0.0, cfg)
            observe(m, [panel], (0.0, 0.0, 0.0))
            assert bool(m.map[ONLINE_OBSTACLE].any()) is expected, (cfg.height_band, panel)
    with pytest.raises(ValueError, match="height_band"):
        MapperConfig(height_band="habitat")
    assert MapperConfig(height_band="semexp", obstacle_min_height_m=0.3).obstacle_low_m == 0.3
