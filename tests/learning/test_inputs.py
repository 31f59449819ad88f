"""The goal predictor's inputs and labels: reductions, training and online builders, the cache."""

from __future__ import annotations

import numpy as np
import pytest

from lrognav.categories import (
    GIBSON_ROOMS,
    ONLINE_CATEGORY_OFFSET,
    ONLINE_EXPLORED,
    ONLINE_MAP_CHANNELS,
    ONLINE_OBSTACLE,
)
from lrognav.cli import main
from lrognav.inference.inputs import (
    UNKNOWN_ROOM,
    CropWindow,
    InputSpec,
    belief_arrays,
    block_edges,
    block_max,
    block_or,
    crop_window,
    inputs_from_online_map,
    pack_channels,
    potential_to_map,
    unpack_channels,
)
from lrognav.inference.rooms import NO_ROOM, RoomConfusion, default_confusion
from lrognav.learning.cache import CacheError, TrainingCache, build_cache
from lrognav.learning.dataset import build_dataset
from lrognav.learning.examples import inputs_from_sample, labels_from_sample, view_rooms
from lrognav.learning.o2r_labels import room_labelled_o2r
from lrognav.learning.storage import DatasetReader

HOUSES = ["procedural:0", "procedural:1"]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("ds")
    build_dataset(out, HOUSES, 8, seed=5, samples_per_shard=4, progress=False)
    return out


def test_block_max_is_the_maximum_of_each_block():
    rng = np.random.default_rng(0)
    planes = rng.random((3, 20, 20)) > 0.97
    got = block_max(planes, 4)
    want = planes.reshape(3, 4, 5, 4, 5).any(axis=(2, 4))
    assert np.array_equal(got.astype(bool), want)
    # uneven blocks still cover every cell exactly once
    uneven = block_max(np.ones((1, 10, 10), bool), 3)
    assert uneven.shape == (1, 3, 3) and uneven.all()


def test_block_or_unpacks_to_the_block_maximum_of_every_channel():
    rng = np.random.default_rng(1)
    planes = rng.random((17, 30, 30)) > 0.9
    code = pack_channels(planes)
    assert np.array_equal(unpack_channels(block_or(code, 6), 17), block_max(planes, 6).astype(bool))


def test_sample_labels_are_block_means_over_support_cells(dataset):
    spec = InputSpec(input_size_cells=96)
    sample = DatasetReader(dataset)[3]
    labels = labels_from_sample(sample, spec)
    # Reference: the dense maps, reduced the slow way.
    support = sample.support & (sample.object_code != 0)
    f = sample.crop_size_cells // 96

    def dense(planes):
        sums = (planes * support).reshape(-1, 96, f, 96, f).sum(axis=(2, 4))
        counts = support.reshape(96, f, 96, f).sum(axis=(1, 3))
        return np.where(counts > 0, sums / np.maximum(counts, 1), 0.0), counts > 0

    obj, has = dense(sample.object_pf[2:])
    assert np.array_equal(labels.support, has)
    assert labels.support.any()
    np.testing.assert_allclose(labels.object, obj, atol=1e-6)
    np.testing.assert_allclose(labels.o2r, dense(sample.o2r_pf[2:])[0], atol=1e-6)
    np.testing.assert_allclose(labels.area, dense(sample.area_pf)[0], atol=1e-6)
    assert labels.o2r.min() >= -1 and labels.object.max() <= 1
    assert np.array_equal(
        labels.loss_mask, (sample.object_code != 0).reshape(96, f, 96, f).any(axis=(1, 3))
    )


def test_sample_inputs_reduce_the_partial_map_only(dataset):
    spec = InputSpec(input_size_cells=96)
    o2r = np.linspace(-1, 1, 15 * 19).reshape(15, 19)
    sample = DatasetReader(dataset)[0]
    inputs = inputs_from_sample(sample, 2, [(1, 0.6), (4, 0.3)], o2r, spec)
    assert inputs.map.shape == (17, 96, 96) and inputs.map.dtype == np.float32
    assert np.array_equal(inputs.map.astype(bool), block_max(sample.input_objects, 96).astype(bool))
    assert not np.array_equal(inputs.map.astype(bool), block_max(sample.objects, 96).astype(bool))
    assert inputs.room_index.tolist() == [1, 4, UNKNOWN_ROOM]
    np.testing.assert_allclose(inputs.room_weight, [0.6, 0.3, 0.0])
    assert inputs.llm_room_index.tolist() == [18, 17, 16]  # o2r rises with the room index
    present = sample.modalities.nearest_present
    assert np.all(inputs.distance[~present] == -1)
    np.testing.assert_allclose(np.linalg.norm(inputs.direction[present], axis=1), 1, atol=1e-6)
    with pytest.raises(ValueError, match="target index"):
        inputs_from_sample(sample, 15, [], o2r, spec)


def test_belief_arrays_pad_and_reject_unknown_rooms():
    index, weight = belief_arrays([])
    assert index.tolist() == [UNKNOWN_ROOM] * 3 and weight.tolist() == [1, 0, 0]
    with pytest.raises(ValueError, match="room index"):
        belief_arrays([(len(GIBSON_ROOMS) + 1, 1.0)])


def _online_map(h=300, w=300):
    channels = np.zeros((len(ONLINE_MAP_CHANNELS), h, w), np.float32)
    channels[ONLINE_EXPLORED, 100:200, 100:200] = 1.0
    channels[ONLINE_OBSTACLE, 100:200, 100] = 1.0
    channels[ONLINE_CATEGORY_OFFSET + 3, 150:155, 180:185] = 1.0  # a bed east of the agent
    return channels


def test_online_inputs_follow_ponis_do_proc_and_centre_the_agent():
    spec = InputSpec(input_size_cells=96)
    channels = _online_map()
    o2r = np.zeros((15, 19))
    inputs, window = inputs_from_online_map(channels, 150.0, 150.0, 3, [], o2r, spec)
    assert (window.top, window.left) == (150 - 240, 150 - 240)
    free, wall, bed = inputs.map[0], inputs.map[1], inputs.map[2 + 3]
    # map cell (r, c) -> crop cell (r + 90, c + 90) -> block // 5
    assert wall[(150 + 90) // 5, (100 + 90) // 5] == 1
    assert free[(150 + 90) // 5, (120 + 90) // 5] == 1 and free.sum() < wall.size
    assert bed.sum() > 0 and inputs.map[2 + 0].sum() == 0
    # the bed's centroid (152, 182) is 32 cells east and 2 south of the agent's cell (150, 150)
    assert inputs.distance[3] == pytest.approx(np.hypot(32, 2) * 0.05 / 12.0, abs=1e-5)
    np.testing.assert_allclose(inputs.direction[3], np.array([32, 2]) / np.hypot(32, 2), atol=1e-5)
    assert inputs.distance[0] == -1


def test_potential_to_map_inverts_the_crop():
    spec = InputSpec(input_size_cells=96)
    window = crop_window(150.0, 150.0, spec)
    potential = np.zeros((96, 96), np.float32)
    potential[50, 60] = 1.0
    grid = potential_to_map(potential, window, (300, 300))
    rows, cols = np.nonzero(grid)
    assert rows.min() == 50 * 5 - 90 and rows.max() == 50 * 5 + 4 - 90
    assert cols.min() == 60 * 5 - 90 and cols.max() == 60 * 5 + 4 - 90
    # a crop sticking out of the map is cut, not wrapped
    corner = crop_window(5.0, 5.0, spec)
    assert potential_to_map(np.ones((96, 96)), corner, (300, 300)).sum() == 245 * 245


def test_potential_to_map_gives_each_cell_its_blocks_value_with_uneven_blocks():
    rng = np.random.default_rng(4)
    potential = rng.random((96, 96)).astype(np.float32)
    for size, top, left in ((250, -30, 120), (480, -200, 10), (480, 5, -7)):
        window = CropWindow(top=top, left=left, crop_size_cells=size, input_size_cells=96)
        grid = potential_to_map(potential, window, (260, 300), fill=-1.0)
        # the block of crop cell k: the last block start <= k
        block = np.searchsorted(block_edges(size, 96), np.arange(size), side="right") - 1
        want = np.full((260, 300), -1.0, np.float32)
        for r in range(260):
            i = r - top
            if 0 <= i < size:
                for c in range(max(left, 0), min(left + size, 300)):
                    want[r, c] = potential[block[i], block[c - left]]
        assert np.array_equal(grid, want), (size, top, left)


def test_room_confusion_reports_the_confusion_row_on_average():
    confusion = RoomConfusion(default_confusion(0.7))
    rng = np.random.default_rng(3)
    top1 = [confusion.belief(4, rng)[0][0] for _ in range(2000)]
    assert 0.6 < np.mean(np.asarray(top1) == 4) < 0.95
    belief = confusion.belief(4, rng)
    assert len(belief) == 3 and [p for _, p in belief] == sorted(
        [p for _, p in belief], reverse=True
    )
    assert confusion.belief(NO_ROOM, rng) == []
    with pytest.raises(ValueError, match="probability"):
        RoomConfusion(np.ones((19, 19)))


@pytest.mark.parametrize("o2r_outside", ["zero", "nearest"])
def test_cache_serves_what_the_builders_make(dataset, tmp_path, o2r_outside):
    spec = InputSpec(input_size_cells=96)
    out = build_cache(
        [dataset], tmp_path / "cache", spec, workers=1, progress=False, o2r_outside=o2r_outside
    )
    cache = TrainingCache(out)
    reader = DatasetReader(dataset)
    assert len(cache) == len(reader) == 8
    assert cache.meta["o2r_outside"] == o2r_outside
    fill_cells = cache.meta["o2r_fill_m"] / spec.resolution_m
    for i in (0, 7):
        sample = reader[i]
        inputs, labels = cache.inputs_labels(i, 1, [(2, 0.9)])
        want_in = inputs_from_sample(sample, 1, [(2, 0.9)], cache.o2r_score, spec)
        o2r = None
        if o2r_outside == "nearest":
            o2r = room_labelled_o2r(sample, cache.o2r_score, fill_cells)
        want = labels_from_sample(sample, spec, o2r)
        for name in ("map", "room_index", "room_weight", "llm_room_index", "distance", "direction"):
            assert np.array_equal(getattr(inputs, name), getattr(want_in, name)), name
        assert not inputs.room_map.any()  # no room beliefs given
        np.testing.assert_allclose(labels.object, want.object, atol=1e-3)  # float16 storage
        np.testing.assert_allclose(labels.o2r, want.o2r, atol=1e-3)
        assert np.array_equal(labels.support, want.support)
        assert np.array_equal(labels.loss_mask, want.loss_mask)
        assert np.array_equal(labels.o2r_support, want.o2r_support)
        if o2r_outside == "zero":
            assert np.array_equal(labels.o2r_support, labels.support)
        # the room map: each seen block carries the belief drawn for its first view's room
        views = cache.view_rooms(i)
        assert np.array_equal(views, view_rooms(sample, spec, 30))
        table = cache.room_beliefs(i, np.random.default_rng(i))
        inputs, _ = cache.inputs_labels(i, 1, [(2, 0.9)], table)
        assert np.array_equal(inputs.room_map, table[views + 1].transpose(2, 0, 1))
        seen = views != NO_ROOM
        assert seen.any() and (inputs.room_map.sum(axis=0)[seen] > 0).all()
        assert not inputs.room_map[:, ~seen].any()
    rng = np.random.default_rng(0)
    targets = {int(cache.example(0, rng)[0].target_index) for _ in range(50)}
    assert targets == set(range(6))
    assert cache.meta["sources"][0]["houses"] == HOUSES


def test_cache_errors_are_clear(tmp_path, dataset, capsys):
    with pytest.raises(CacheError, match="no meta.json"):
        TrainingCache(tmp_path)
    with pytest.raises(CacheError, match="cannot read dataset"):
        build_cache([tmp_path / "nope"], tmp_path / "c", InputSpec(), progress=False)
    assert main(["dataset", "cache", str(tmp_path / "nope"), "--out", str(tmp_path / "c")]) != 0
    assert "dataset folder not found" in capsys.readouterr().err
    assert (
        main(["dataset", "cache", str(dataset), "--out", str(tmp_path / "c"), "--no-progress"]) == 0
    )
    assert "8 examples at 96^2" in capsys.readouterr().out
