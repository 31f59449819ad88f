"""Frontier labels on hand-made maps with known answers: frontiers, object, area, O2R."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from lrognav.categories import GIBSON_OBJECTS, OBJECT_CHANNEL_OFFSET, room_index
from lrognav.inference.rooms import NO_ROOM
from lrognav.knowledge.o2r import load_authors_gibson
from lrognav.learning.complete import fmm_distances, house_maps
from lrognav.learning.config import DatasetConfig
from lrognav.learning.labels import frontier_labels, frontiers, object_potential
from lrognav.learning.sample import make_sample

from .maps import SMALL, bedroom_bathroom_house, box, planes

CHAIR = OBJECT_CHANNEL_OFFSET + GIBSON_OBJECTS.index("chair")
BED = GIBSON_OBJECTS.index("bed")
TOILET = GIBSON_OBJECTS.index("toilet")


def poni_frontiers(input_objects: np.ndarray) -> np.ndarray:
    """PONI's get_masks_and_labels frontier step, transcribed (torch max_pool2d -> max filter)."""
    free = ndimage.maximum_filter(input_objects[0].astype(np.uint8), size=7, mode="constant") > 0
    unk = ~(input_objects.any(axis=0) | free)
    up = np.pad(unk, ((0, 1), (0, 0)))[1:, :]
    down = np.pad(unk, ((1, 0), (0, 0)))[:-1, :]
    left = np.pad(unk, ((0, 0), (0, 1)))[:, 1:]
    right = np.pad(unk, ((0, 0), (1, 0)))[:, :-1]
    return (up | down | left | right) & free


def test_frontier_of_a_visible_square_is_its_dilated_border():
    shape = (40, 40)
    floor = box(shape, 10, 20, 10, 20)
    got = frontiers(floor, floor, DatasetConfig())
    dilated = box(shape, 7, 23, 7, 23)
    expected = dilated & ~box(shape, 8, 22, 8, 22)
    assert np.array_equal(got, expected)


def test_frontier_ignores_the_crop_edge_and_explored_walls():
    shape = (40, 40)
    cfg = DatasetConfig()
    # Floor reaching the crop edge: the zero padding counts beyond-the-edge cells as known.
    floor = box(shape, 0, 40, 0, 10)
    got = frontiers(floor, floor, cfg)
    assert got[:, 12].all() and got.sum() == 40  # only the east side, not the crop's border
    # A visible wall ring thicker than the 3-cell free dilation: nothing unknown next to free.
    wall = box(shape, 2, 30, 2, 30) & ~box(shape, 8, 24, 8, 24)
    inner = box(shape, 8, 24, 8, 24)
    assert not frontiers(inner, inner | wall, cfg).any()


def test_frontiers_match_ponis_rule_on_random_maps():
    rng = np.random.default_rng(0)
    cfg = DatasetConfig()
    for _ in range(5):
        full = rng.random((17, 64, 64)) < 0.05
        full[0] = ndimage.binary_dilation(rng.random((64, 64)) < 0.02, iterations=3)
        vis = ndimage.binary_dilation(rng.random((64, 64)) < 0.01, iterations=6)
        inp = full & vis
        assert np.array_equal(frontiers(inp[0], inp.any(axis=0), cfg), poni_frontiers(inp))


def corridor():
    """A 20 x 0.9 m corridor (rows 21-38) with a chair at its east end (cols 400-409)."""
    shape = (60, 420)
    floor = box(shape, 21, 39, 10, 400)
    chair = box(shape, 21, 39, 400, 410)
    wall = box(shape, 0, 60, 0, 420) & ~floor & ~chair
    full = planes(floor, wall, {CHAIR: chair})
    vis = np.zeros(shape, bool)
    vis[:, 60:121] = True
    vis[:, 260:321] = True
    return full, full & vis


def frontier_columns(labels, rows: slice) -> list[int]:
    """Columns where the frontier crosses the whole corridor (rows ``rows``)."""
    return [int(c) for c in np.nonzero(labels.frontier[rows].all(axis=0))[0]]


@pytest.mark.parametrize("d_max_m", [10.0, 15.0])
def test_object_potential_grows_towards_the_object_and_stops_at_d_max(d_max_m):
    full, inp = corridor()
    cfg = DatasetConfig(d_max_m=d_max_m)
    dist_m = fmm_distances(full, cfg) * 0.05
    room = np.full(full.shape[1:], NO_ROOM, np.int8)
    labels = frontier_labels(inp, full, dist_m, room, load_authors_gibson().score, cfg)
    # Four frontier lines across the corridor, 3 cells outside each visible window (the free
    # dilation also pokes into the unseen walls next to them, as in PONI).
    assert frontier_columns(labels, slice(21, 39)) == [57, 123, 257, 323]
    pf = {c: labels.object_pf[CHAIR][21:39, c] for c in (57, 123, 257, 323)}
    d = {c: dist_m[CHAIR][21:39, c].mean() for c in pf}
    assert d[323] < d[257] < d[123] < d[57]
    assert pf[323].min() > pf[257].max() > 0  # closer frontier, higher potential
    # Exactly clip((d_max - d) / d_max) on the frontier mask, zero beyond d_max and elsewhere.
    on = labels.pf_mask
    expected = np.clip((d_max_m - dist_m[CHAIR]) / d_max_m, 0, 1)
    np.testing.assert_allclose(labels.object_pf[CHAIR][on], expected[on], atol=1e-6)
    assert not labels.object_pf[:, ~labels.pf_mask].any()
    if d_max_m == 10.0:
        assert d[123] > 10.0 and not pf[123].any() and not pf[57].any()
    else:
        assert pf[123].min() > 0 and not pf[57].any()  # 13.9 m < 15 m < 17.2 m


def test_object_potential_function():
    d = np.array([0.0, 2.5, 5.0, 9.99, 10.0, 12.0, np.inf])
    pf = object_potential(d, 10.0)
    np.testing.assert_allclose(pf, [1.0, 0.75, 0.5, 0.001, 0.0, 0.0, 0.0], atol=1e-6)
    assert np.all(np.diff(pf) <= 0)
    np.testing.assert_allclose(object_potential(d, 5.0)[:3], [1.0, 0.5, 0.0])


def two_rooms():
    """A 3 x 3 m room (west) and a 6 x 8 m room (east) joined by a corridor seen in its middle."""
    shape = (140, 400)
    small = box(shape, 40, 100, 10, 70)
    hall = box(shape, 64, 76, 70, 170)
    big = box(shape, 10, 130, 170, 330)
    floor = small | hall | big
    wall = ~floor
    full = planes(floor, wall)
    vis = box(shape, 40, 101, 100, 141)
    return full, full & vis, small, hall, big


def test_area_potential_prefers_the_frontier_facing_the_big_room():
    full, inp, small, hall, big = two_rooms()
    cfg = DatasetConfig()
    dist_m = fmm_distances(full, cfg) * 0.05
    room = np.full(full.shape[1:], NO_ROOM, np.int8)
    labels = frontier_labels(inp, full, dist_m, room, load_authors_gibson().score, cfg)
    assert frontier_columns(labels, slice(64, 76)) == [97, 143]
    west = labels.area_pf[0][64:76, 97]
    east = labels.area_pf[0][64:76, 143]
    assert east.min() > west.max() > 0
    # PONI's score: unexplored floor area (counted before the 5 x 5 dilation) / (floor area / 2).
    unexplored = full[0] & ~inp.any(axis=0)
    west_area = (unexplored[:, :100]).sum() * 0.05**2
    norm = full[0].sum() * 0.05**2 / 2
    np.testing.assert_allclose(west, west_area / norm, rtol=1e-6)
    np.testing.assert_allclose(east, 1.0)  # 48 m2 of big room exceeds half the floor area
    # Painted on the contour and max-pooled 7 x 7: zero away from the frontiers.
    assert not labels.area_pf[0][:, 110:130].any()


def test_area_potential_by_a_constant_normaliser():
    full, inp, *_ = two_rooms()
    cfg = DatasetConfig(area_norm_m2=200.0)
    dist_m = fmm_distances(full, cfg) * 0.05
    room = np.full(full.shape[1:], NO_ROOM, np.int8)
    labels = frontier_labels(inp, full, dist_m, room, load_authors_gibson().score, cfg)
    unexplored = full[0] & ~inp.any(axis=0)
    east_area = unexplored[:, 141:].sum() * 0.05**2
    np.testing.assert_allclose(labels.area_pf[0][64:76, 143], east_area / 200.0, rtol=1e-6)


def test_o2r_label_sign_follows_the_frontier_room():
    """A frontier into the bedroom scores bed positive, into the bathroom negative."""
    house = bedroom_bathroom_house()
    maps = house_maps(house, SMALL)
    o2r = load_authors_gibson()
    # Walk through the door: the visible squares cover part of each room.
    path = np.array([[60, c] for c in range(80, 125, 5)])
    sample = make_sample(maps, path, (60, 101), 0.0, o2r.score, SMALL)
    rooms = sample.rooms
    bedroom = rooms[2 + room_index("bedroom")]
    bathroom = rooms[2 + room_index("bathroom")]
    bed = sample.o2r_pf[OBJECT_CHANNEL_OFFSET + BED]
    toilet = sample.o2r_pf[OBJECT_CHANNEL_OFFSET + TOILET]
    on = sample.support & (sample.object_pf[0] > 0)
    in_bed, in_bath = on & bedroom, on & bathroom
    assert in_bed.sum() > 50 and in_bath.sum() > 50
    np.testing.assert_allclose(bed[in_bed], o2r.value("bed", "bedroom"), atol=1e-3)
    np.testing.assert_allclose(bed[in_bath], o2r.value("bed", "bathroom"), atol=1e-3)
    assert o2r.value("bed", "bedroom") > 0 > o2r.value("bed", "bathroom")
    np.testing.assert_allclose(toilet[in_bath], o2r.value("toilet", "bathroom"), atol=1e-3)
    assert (toilet[in_bed] < 0).all()
    # Nothing off the frontier region, and channels 0-1 are the object potential's floor/wall.
    assert not sample.o2r_pf[2:, ~sample.support].any()
    np.testing.assert_array_equal(sample.o2r_pf[:2], sample.object_pf[:2])
    # The loss mask is every mapped cell, the PF mask its frontier part (PONI's two masks).
    assert np.array_equal(sample.loss_mask, sample.objects.any(axis=0))
    assert np.array_equal(sample.pf_mask, sample.support & sample.loss_mask)


def poni_area_potential(
    input_objects: np.ndarray, objects: np.ndarray, frontier: np.ndarray
) -> np.ndarray:
    """PONI's enable_unexp_area branch, transcribed loop for loop (max_pool2d -> max filter)."""
    import cv2

    contours, _ = cv2.findContours(
        frontier.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE
    )
    contours = [contour[:, 0].tolist() for contour in contours]
    unexp_floor = (objects[0] & ~input_objects.any(axis=0)).astype(np.uint8) * 255
    ncomps, comp_labs, _, _ = cv2.connectedComponentsWithStats(unexp_floor, 4, cv2.CV_32S)
    largest = sorted(contours, key=lambda cnt: len(cnt), reverse=True)[:5]
    stats = [0.0 for _ in largest]
    for i in range(1, ncomps):
        comp = (comp_labs == i).astype(np.float32)
        comp_area = comp.sum().item() * 0.05**2
        comp = cv2.dilate(comp, np.ones((5, 5)), iterations=1)
        for j, contour in enumerate(largest):
            if sum(comp[y, x] for x, y in contour) > 0:
                stats[j] += comp_area
    out = np.zeros(frontier.shape, np.float32)
    total_area = objects[0].sum() * 0.05**2 / 2.0
    for stat, contour in zip(stats, largest, strict=True):
        score = np.clip(stat / (total_area + 1e-10), 0.0, 1.0)
        for x, y in contour:
            out[y, x] = score
    return ndimage.maximum_filter(out, size=7, mode="constant")


def test_area_potential_matches_ponis_loop_on_real_samples():
    from lrognav.learning.sample import generate_sample
    from lrognav.world.procedural import generate_house

    cfg = DatasetConfig()
    maps = house_maps(generate_house(5), cfg)
    checked = 0
    for i in range(4):
        s = generate_sample(maps, load_authors_gibson().score, cfg, seed=2, sample_index=i)
        expected = poni_area_potential(s.input_objects, s.objects, s.frontier)
        np.testing.assert_allclose(s.area_pf[0], expected, atol=1e-3)  # stored x 1000
        checked += int(expected.any())
    assert checked >= 2
