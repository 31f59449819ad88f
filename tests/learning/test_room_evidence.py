"""Room evidence where O2R is predicted (issue 24.1): first-view rooms of a sample, the runtime
room view map, nearest-room O2R labels and the O2R loss over labelled frontier blocks."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from lrognav.categories import GIBSON_OBJECTS, GIBSON_ROOMS
from lrognav.inference.inputs import (
    CropWindow,
    InputSpec,
    RoomViewMap,
    belief_vector,
    block_view_ids,
    pack_channels,
)
from lrognav.inference.rooms import NO_ROOM
from lrognav.knowledge.o2r import load_authors_gibson
from lrognav.learning.complete import house_maps, room_index_map
from lrognav.learning.examples import labels_from_sample, view_rooms
from lrognav.learning.o2r_labels import nearest_rooms, room_labelled_o2r
from lrognav.learning.sample import PF_SCALE, make_sample

from .maps import SMALL, bedroom_bathroom_house

BEDROOM, BATHROOM = GIBSON_ROOMS.index("bedroom"), GIBSON_ROOMS.index("bathroom")
SPEC = InputSpec(input_size_cells=48, crop_size_cells=240)  # blocks of 5 cells


@pytest.fixture(scope="module")
def walk(tmp_path_factory):
    """A walk along row 60 from the bedroom (col 20) through the door into the bathroom (col
    180), cropped at the door, unrotated."""
    maps = house_maps(bedroom_bathroom_house(), SMALL, tmp_path_factory.mktemp("cache"))
    path = np.array([(60, c) for c in range(20, 181, 5)], np.int32)
    score = np.asarray(load_authors_gibson().score, np.float32)
    return make_sample(maps, path, (60, 100), 0.0, score, SMALL), score


def _block_of(house_row: int, house_col: int) -> tuple[int, int]:
    # unrotated crop centred on (60, 100): crop cell = house cell + (120 - 60, 120 - 100)
    return (house_row + 60) // 5, (house_col + 20) // 5


def test_a_block_takes_the_room_of_the_view_that_first_saw_it(walk):
    sample, _ = walk
    views = view_rooms(sample, SPEC, SMALL.visibility_half_cells)
    assert views.shape == (48, 48)
    # bedroom cells are first seen from the bedroom
    assert views[_block_of(60, 50)] == BEDROOM
    # bathroom cells just past the door were first seen through it, from the bedroom side
    # (waypoint col 85 sees up to col 115): a classifier was asked about the bedroom then
    row, col = (5 * v + 2 for v in _block_of(60, 112))
    assert room_index_map(sample.rooms)[row, col] == BATHROOM
    assert views[_block_of(60, 112)] == BEDROOM
    # deeper in the bathroom, the first view stood in the bathroom
    assert views[_block_of(60, 160)] == BATHROOM
    # nothing saw beyond 3 m of the path
    assert views[_block_of(100, 60)] == NO_ROOM
    assert (views != NO_ROOM).sum() == (
        np.maximum.reduceat(
            np.maximum.reduceat(sample.visible.astype(np.uint8), np.arange(0, 240, 5), 0),
            np.arange(0, 240, 5),
            1,
        )
        > 0
    ).sum()


def test_first_view_rooms_turn_with_the_crop(walk, tmp_path):
    sample, score = walk
    maps = house_maps(bedroom_bathroom_house(), SMALL, tmp_path)
    turned = make_sample(maps, sample.path_cells, (60, 100), math.pi / 2, score, SMALL)
    a = view_rooms(sample, SPEC, SMALL.visibility_half_cells)
    b = view_rooms(turned, SPEC, SMALL.visibility_half_cells)
    # a quarter turn of the crop is a quarter turn of the blocks (the 240-cell crop has 5-cell
    # blocks, so block edges map onto block edges up to the one-cell centre offset)
    counts_a = {r: int((a == r).sum()) for r in (BEDROOM, BATHROOM)}
    counts_b = {r: int((b == r).sum()) for r in (BEDROOM, BATHROOM)}
    for r in counts_a:
        assert abs(counts_a[r] - counts_b[r]) <= 0.05 * counts_a[r]


def test_nearest_rooms_fill_only_within_the_distance():
    rooms = np.full((20, 20), NO_ROOM, np.int8)
    rooms[:, :5] = 3
    rooms[:, 15:] = 7
    cells = np.array([2 * 20 + 2, 2 * 20 + 7, 2 * 20 + 13, 2 * 20 + 10])
    got = nearest_rooms(rooms, cells, max_cells=3.0)
    assert got.tolist() == [3, 3, 7, NO_ROOM]  # inside, 3 from room 3, 2 from room 7, 6 from both
    assert nearest_rooms(rooms, cells, 0.0).tolist() == [3, NO_ROOM, NO_ROOM, NO_ROOM]
    empty = np.full((4, 4), NO_ROOM, np.int8)
    assert nearest_rooms(empty, np.arange(3), 5.0).tolist() == [NO_ROOM] * 3


def test_room_labelled_o2r_gives_frontiers_outside_rooms_their_nearest_room(walk):
    sample, score = walk
    # carve a strip out of the room boxes, as 3D Scene Graph boxes leave corridors unlabelled
    rooms = sample.rooms.copy()
    rooms[2:, :, 150:170] = False
    cut = dataclasses.replace(sample, room_code=pack_channels(rooms))
    support = np.flatnonzero(cut.support.reshape(-1))
    assert (room_index_map(cut.rooms).reshape(-1)[support] == NO_ROOM).any()
    o2r_q, labelled = room_labelled_o2r(cut, score, fill_cells=40.0)
    assert o2r_q.shape == (len(GIBSON_OBJECTS), len(support)) and labelled.shape == (len(support),)
    index = room_index_map(cut.rooms).reshape(-1)[support]
    floor = cut.object_pf_q[0] > 0
    outside = (index == NO_ROOM) & floor
    assert outside.any() and labelled[outside].all()  # all within 40 cells of a room
    toilet = GIBSON_OBJECTS.index("toilet")
    # the strip lies in the bathroom's box: its nearest room is the bathroom (other cells outside
    # every room are the wall cells, nearest to either room)
    was = room_index_map(sample.rooms).reshape(-1)[support]
    strip = outside & (was != NO_ROOM) & np.isin(support % 240, np.arange(150, 170))
    assert strip.sum() > 10
    assert np.allclose(o2r_q[toilet, strip] / PF_SCALE, score[toilet, BATHROOM], atol=1e-3)
    assert np.array_equal(o2r_q[:, strip], sample.o2r_q[:, strip])  # as before the cut
    _, none_near = room_labelled_o2r(cut, score, fill_cells=0.0)
    assert not none_near[outside].any()
    labels = labels_from_sample(cut, SPEC, (o2r_q, none_near))
    release = labels_from_sample(cut, SPEC)
    assert labels.o2r_support.sum() < release.o2r_support.sum()
    assert np.array_equal(release.o2r_support, release.support)


def test_room_view_map_keeps_the_belief_of_each_cells_first_view():
    views = RoomViewMap()
    explored = np.zeros((40, 40), bool)
    explored[:, :10] = True
    views.update(explored, [(BEDROOM, 0.8), (BATHROOM, 0.1)])
    explored[:, :20] = True
    views.update(explored, [(BATHROOM, 0.9)])
    views.update(explored, [(BEDROOM, 1.0)])  # nothing new: no view recorded
    assert views.views == 2
    window = CropWindow(top=0, left=0, crop_size_cells=40, input_size_cells=8)
    planes = views.planes(window)
    assert planes.shape == (len(GIBSON_ROOMS), 8, 8)
    assert np.allclose(planes[:, 0, 0], belief_vector([(BEDROOM, 0.8), (BATHROOM, 0.1)]))
    assert np.allclose(planes[:, 0, 3], belief_vector([(BATHROOM, 0.9)]))
    assert not planes[:, :, 4:].any()
    # beyond the map: zeros; a new map shape forgets the old one
    shifted = views.planes(CropWindow(top=0, left=-20, crop_size_cells=40, input_size_cells=8))
    assert not shifted[:, :, :4].any() and shifted[BEDROOM, 0, 4] == pytest.approx(0.8)
    views.update(np.ones((30, 30), bool), [])
    assert views.views == 1 and not views.planes(window).any()


def test_a_block_reads_its_centre_view_or_its_latest():
    ids = np.zeros((10, 10), np.uint16)
    ids[:5, :5] = 1
    ids[2, 2] = 4  # the centre of block (0, 0)
    ids[5:, 5:7] = 2
    ids[6, 5] = 3
    got = block_view_ids(ids, 2)
    assert got.tolist() == [[4, 0], [0, 3]]  # block (1, 1): centre (7, 7) unseen -> latest 3


def test_o2r_loss_room_support_reads_only_labelled_blocks():
    torch = pytest.importorskip("torch")
    from lrognav.models.config import model_config
    from lrognav.models.losses import pixel_weights

    support = torch.zeros(1, 6, 6, dtype=torch.bool)
    support[0, 2:4] = True
    o2r_support = torch.zeros_like(support)
    o2r_support[0, 2] = True
    labels = {"support": support, "o2r_support": o2r_support, "loss_mask": torch.ones(1, 6, 6)}
    rooms = model_config("tiny-rooms")
    assert torch.equal(pixel_weights("o2r", labels, rooms).bool(), o2r_support)
    # the other heads keep the balanced cells
    assert pixel_weights("object", labels, rooms)[0, 0, 0] > 0
    tiny = model_config("tiny")
    assert pixel_weights("o2r", labels, tiny)[0, 0, 0] > 0
    with pytest.raises(KeyError, match="o2r_support"):
        pixel_weights("o2r", {"support": support, "loss_mask": labels["loss_mask"]}, rooms)


def test_room_index_from_code_is_the_unpacked_maps_lowest_room(walk):
    from lrognav.learning.complete import room_index_from_code

    sample, _ = walk
    assert np.array_equal(room_index_from_code(sample.room_code), room_index_map(sample.rooms))
    rng = np.random.default_rng(0)
    planes = rng.random((21, 30, 30)) < 0.1  # several rooms on a cell: the lowest wins
    assert np.array_equal(room_index_from_code(pack_channels(planes)), room_index_map(planes))
