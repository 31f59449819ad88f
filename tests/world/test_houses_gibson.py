"""Gibson floors (SemExp maps + 3D Scene Graph rooms), house specs, the CLI and the pictures."""

from __future__ import annotations

import argparse
import bz2
import json
import pickle
from pathlib import Path

import numpy as np
import pytest
from scipy import ndimage

from lrognav.categories import GIBSON_OBJECTS, OBJECT_CHANNEL_OFFSET
from lrognav.cli import CliError, main
from lrognav.cli.house_args import add_house_arguments, house_from_args
from lrognav.world.draw import OBJECT_RGB, WALL_RGB, draw_house, house_raster
from lrognav.world.gibson import (
    GibsonError,
    disk,
    gibson_scene_names,
    house_from_semexp_floor,
    load_gibson_house,
    load_gibson_houses,
)
from lrognav.world.house import NO_INSTANCE, House
from lrognav.world.sources import MAPS_RELATIVE, HouseSpecError, load_house, parse_house_spec

CHAIR, COUCH, TV = (GIBSON_OBJECTS.index(c) + 1 for c in ("chair", "couch", "tv"))
ORIGIN_CM = (-150, 200)  # [for columns (world x), for rows (world y)]


def _floor() -> dict:
    """A 60 x 80 floor: two rooms of speckled navigable floor, a chair, a couch with a tv on it."""
    sem = np.zeros((16, 60, 80))
    sem[0, 10:50:2, 10:70:2] = 1  # speckled, as the navmesh sampling leaves it
    sem[0, 28:32, :] = 0  # a wall between the two rooms ...
    sem[0, 28:32, 38:44:2] = 1  # ... with a door
    sem[0, 20:24, 20:24] = 0
    sem[CHAIR, 20:24, 20:24] = 1
    sem[COUCH, 40:44, 50:62] = 1
    sem[0, 40:44, 50:62] = 0
    sem[TV, 41:43, 55:66] = 1  # overlaps the couch: the smaller tv wins
    return {"floor_height": 0.0, "sem_map": sem, "origin": np.array(ORIGIN_CM)}


def _mesh_box(x0: float, x1: float, y0: float, y1: float, z0: float = 0.0) -> dict:
    """location/size in the mesh frame of a world box (world x = -mesh y, world y = mesh x)."""
    return {"location": [(y0 + y1) / 2, -(x0 + x1) / 2, z0 + 1.25], "size": [y1 - y0, x1 - x0, 2.5]}


def _scn() -> dict:
    ox, oy = ORIGIN_CM[0] / 100, ORIGIN_CM[1] / 100
    lower = _mesh_box(ox, ox + 4.0, oy, oy + 1.5)  # rows 0..30
    upper = _mesh_box(ox, ox + 4.0, oy + 1.5, oy + 3.0)  # rows 30..60
    closet = _mesh_box(ox + 0.5, ox + 1.5, oy + 0.5, oy + 1.5)  # inside the lower box
    elsewhere = _mesh_box(ox, ox + 4.0, oy, oy + 3.0, z0=3.0)
    chair = _mesh_box(ox + 1.0, ox + 1.2, oy + 1.0, oy + 1.2)
    chair.update({"size": [0.2, 0.2, 0.9], "location": [*chair["location"][:2], 0.45]})
    return {
        "rooms": [
            {"id": 1, "scene_category": "kitchen", "floor_number": "A", **lower},
            {"id": 2, "scene_category": "living_room", "floor_number": "A", **upper},
            {"id": 3, "scene_category": "closet", "floor_number": "A", **closet},
            {"id": 4, "scene_category": "bedroom", "floor_number": "B", **elsewhere},
        ],
        "objects": [{"id": 1, "class_": "chair", "parent_room": 1, **chair}],
    }


@pytest.fixture
def maps_file(tmp_path: Path) -> Path:
    path = tmp_path / "data/gibson_semexp_v1.1/train/train_info.pbz2"
    path.parent.mkdir(parents=True)
    with bz2.open(path, "wb") as f:
        pickle.dump({"Tiny": {0: _floor()}, "Empty": {0: _floor()}}, f)
    rooms = tmp_path / "data/gibson_3dsg/tiny_verified"
    rooms.mkdir(parents=True)
    (rooms / "Tiny.scn").write_text(json.dumps(_scn()))
    return path


def test_navigable_is_the_semexp_dilation_and_obstacles_stay_inside(maps_file: Path) -> None:
    h = load_gibson_house("Tiny", maps_file)
    sem = _floor()["sem_map"] > 0
    assert np.array_equal(h.navigable, ndimage.binary_dilation(sem[0], disk(2)))
    assert np.array_equal(
        disk(2),
        np.array(
            [[0, 0, 1, 0, 0], [0, 1, 1, 1, 0], [1, 1, 1, 1, 1], [0, 1, 1, 1, 0], [0, 0, 1, 0, 0]],
            bool,
        ),
    )
    assert not (h.navigable & h.obstacle).any()
    outside = ~h.navigable & ~h.obstacle
    assert outside[0].all() and outside[:, 0].all()  # far from the building
    assert h.obstacle[29, 12:36].all()  # the wall between the rooms
    # A closed shell, the body radius beyond navigable floor: open floor lies between, and no
    # navigable cell touches the void that reaches the grid's border.
    labels, _ = ndimage.label(outside)
    border = np.setdiff1d(np.unique(np.r_[labels[0], labels[-1], labels[:, 0], labels[:, -1]]), [0])
    void = np.isin(labels, border)
    assert not (ndimage.binary_dilation(void) & h.navigable).any()
    d_nav_m = ndimage.distance_transform_edt(~h.navigable) * 0.05
    assert (h.obstacle & (d_nav_m > 0.3)).any()
    assert (outside & (d_nav_m > 0) & (d_nav_m < 0.18)).any()
    assert (h.origin_x_m, h.origin_y_m) == (-1.5, 2.0)
    assert h.world_to_cell(-1.5 + 0.05 * 12.5, 2.0 + 0.05 * 7.5) == (7, 12)
    assert h.source == "gibson" and h.meta["navigable_rule"].startswith("binary_dilation")


def test_objects_are_channel_components_and_small_wins_overlaps(maps_file: Path) -> None:
    h = load_gibson_house("Tiny", maps_file)
    cats = sorted(o.category for o in h.objects)
    assert cats == ["chair", "couch", "tv"]
    channels = h.object_channels()
    sem = _floor()["sem_map"] > 0
    overlap = sem[1:].sum(axis=0) > 1
    for k in range(len(GIBSON_OBJECTS)):
        mine = channels[OBJECT_CHANNEL_OFFSET + k]
        assert not (mine & ~sem[k + 1]).any()
        assert not (sem[k + 1] & ~overlap & ~mine).any()
    assert channels[OBJECT_CHANNEL_OFFSET + TV - 1][overlap].all()
    assert h.meta["overlap_cells"] == int(overlap.sum())
    for o in h.objects:
        assert 0.0 <= o.z_min_m < o.z_max_m


def test_goal_masks_are_the_raw_channels_overlaps_included(maps_file: Path, tmp_path: Path) -> None:
    """SemExp's goal is sem_map[object_id + 1] itself: a cell shared by two objects counts for both."""
    h = load_gibson_house("Tiny", maps_file)
    sem = _floor()["sem_map"] > 0
    for k, category in enumerate(GIBSON_OBJECTS):
        assert np.array_equal(h.category_mask(category), sem[k + 1]), category
    h.save(tmp_path / "tiny.npz")
    again = House.load(tmp_path / "tiny.npz")
    for k, category in enumerate(GIBSON_OBJECTS):
        assert np.array_equal(again.category_mask(category), sem[k + 1]), category


def test_rooms_smallest_box_wins_on_the_chosen_floor(maps_file: Path) -> None:
    rooms_dir = maps_file.parents[2] / "gibson_3dsg/tiny_verified"
    h = load_gibson_house("Tiny", maps_file, rooms_dir)
    assert h.meta["scn_floor"] == "A"
    by_cat = {r.category: r.instance_id for r in h.rooms}
    assert set(by_cat) == {"kitchen", "living_room", "closet"}  # no bedroom from floor B
    assert h.room_map[15, 20] == by_cat["closet"]  # inside both the closet and kitchen boxes
    assert h.room_map[12, 60] == by_cat["kitchen"]
    assert h.room_map[45, 20] == by_cat["living_room"]
    # Rooms cover navigable and object cells only, never walls or the outside.
    in_room = h.room_map != NO_INSTANCE
    assert not (in_room & ~h.navigable & (h.object_map == NO_INSTANCE)).any()
    assert in_room[h.navigable].mean() > 0.95
    chair = next(o for o in h.objects if o.category == "chair")
    assert h.room(chair.room_id).category == "closet"
    # The chair's height comes from its 3D Scene Graph box (0.9 m tall).
    assert (chair.z_min_m, chair.z_max_m) == (0.0, 0.9)


def test_loader_errors(maps_file: Path, tmp_path: Path) -> None:
    with pytest.raises(GibsonError, match="available: Empty, Tiny"):
        load_gibson_house("Nope", maps_file)
    with pytest.raises(GibsonError, match="not found"):
        load_gibson_house("Tiny", tmp_path / "missing.pbz2")
    with pytest.raises(GibsonError, match="floors"):
        load_gibson_house("Tiny", maps_file, floor=3)
    with pytest.raises(GibsonError, match="scn"):
        load_gibson_house("Tiny", maps_file, tmp_path)
    bad = tmp_path / "bad.pbz2"
    bad.write_bytes(b"not bz2 at all")
    with pytest.raises(GibsonError, match="bz2"):
        load_gibson_house("Tiny", bad)
    with pytest.raises(GibsonError, match="shape"):
        house_from_semexp_floor("X", {"sem_map": np.zeros((3, 4, 4)), "origin": [0, 0]})
    assert gibson_scene_names(maps_file) == ["Empty", "Tiny"]
    houses = load_gibson_houses(maps_file, maps_file.parents[2] / "gibson_3dsg/tiny_verified")
    assert [h.name for h in houses] == ["Empty", "Tiny"]
    assert not houses[0].rooms and houses[1].rooms


def test_house_specs(maps_file: Path, tmp_path: Path) -> None:
    data = maps_file.parents[2]
    assert parse_house_spec("procedural:12") == ("procedural", "12")
    assert parse_house_spec("gibson:Tiny") == ("gibson", "Tiny")
    for bad in ("procedural", "procedural:x", "mp3d:1", "gibson:", ""):
        with pytest.raises(HouseSpecError, match="procedural:SEED"):
            parse_house_spec(bad)
    assert load_house("procedural:2").name == "procedural-2"
    h = load_house("gibson:Tiny", data_dir=data)
    assert h.rooms  # the default rooms file exists
    assert not load_house("gibson:Tiny", maps=maps_file).rooms
    assert not load_house("gibson:Empty", data_dir=data).rooms  # no Empty.scn: no rooms
    with pytest.raises(HouseSpecError, match="available scenes: Empty, Tiny"):
        load_house("gibson:Other", data_dir=data)
    with pytest.raises(HouseSpecError, match="--data-dir"):
        load_house("gibson:Tiny")
    with pytest.raises(HouseSpecError, match="not found"):
        load_house("gibson:Tiny", data_dir=tmp_path / "nowhere")
    with pytest.raises(HouseSpecError, match="rooms file not found"):
        load_house("gibson:Tiny", maps=maps_file, rooms_dir=tmp_path)


def test_house_arguments(maps_file: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    parser = argparse.ArgumentParser()
    add_house_arguments(parser)
    args = parser.parse_args([])
    assert args.house == "procedural:0" and args.maps is None and args.rooms_dir is None
    monkeypatch.setenv("LROGNAV_DATA_DIR", str(maps_file.parents[2]))
    assert house_from_args(parser.parse_args(["--house", "gibson:Tiny"])).rooms
    monkeypatch.delenv("LROGNAV_DATA_DIR")
    with pytest.raises(CliError, match="needs the SemExp maps"):
        house_from_args(parser.parse_args(["--house", "gibson:Tiny"]))
    h = house_from_args(parser.parse_args(["--house", "gibson:Tiny", "--maps", str(maps_file)]))
    assert h.name == "Tiny"


def test_cli_house_commands(
    maps_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = str(maps_file.parents[2])
    assert main(["house", "stats", "--house", "procedural:2", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["name"] == "procedural-2" and summary["agent_components"] == 1
    assert 20 <= summary["navigable_m2"] <= 150
    assert main(["house", "stats", "--house", "gibson:Tiny", "--data-dir", data]) == 0
    out = capsys.readouterr().out
    assert "Tiny (gibson)" in out and "closet" in out
    png = tmp_path / "pics/map.png"
    assert (
        main(["house", "show", "--house", "gibson:Tiny", "--data-dir", data, "--out", str(png)])
        == 0
    )
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    npz = tmp_path / "h.npz"
    assert main(["house", "save", "--house", "procedural:2", "--out", str(npz)]) == 0
    assert House.load(npz).name == "procedural-2"
    capsys.readouterr()
    assert main(["house", "stats", "--house", "nope:1"]) == 2
    assert "unknown house spec" in capsys.readouterr().err
    assert main(["house", "show", "--house", "procedural:1", "--out", str(tmp_path / "x.jpg")]) == 2
    assert main(["house", "derive-stats", "--data-dir", str(tmp_path / "none")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_pictures(maps_file: Path) -> None:
    from lrognav.world.procedural import generate_house

    h = load_gibson_house("Tiny", maps_file, maps_file.parents[2] / "gibson_3dsg/tiny_verified")
    raster = house_raster(h)
    assert raster.shape == (*h.shape, 3) and raster.dtype == np.uint8
    wall = np.argwhere(h.obstacle & (h.room_map == NO_INSTANCE) & (h.object_map == NO_INSTANCE))
    assert tuple(raster[tuple(wall[0])]) == WALL_RGB
    assert tuple(raster[21, 21]) == OBJECT_RGB["chair"]
    for house in (h, generate_house(0)):
        img = draw_house(house)
        assert img.ndim == 3 and img.shape[2] == 3 and img.dtype == np.uint8
        assert img.shape[0] > 300 and img.shape[1] > 400
        assert (img.reshape(-1, 3).std(axis=0) > 10).all()


# ---- the 25 Gibson training floors (research data) -----------------------------------------
@pytest.fixture(scope="module")
def gibson_houses(request: pytest.FixtureRequest) -> list[House]:
    data_dir: Path = request.getfixturevalue("data_dir")
    return load_gibson_houses(
        data_dir / "gibson_semexp_v1.1/train/train_info.pbz2",
        data_dir / "gibson_3dsg/tiny_verified",
    )


@pytest.mark.shared_data
def test_all_training_floors_load(gibson_houses: list[House]) -> None:
    assert len(gibson_houses) == 25
    areas = [h.navigable_area_m2 for h in gibson_houses]
    assert min(areas) > 15 and max(areas) < 200
    for h in gibson_houses:
        assert h.resolution_m == 0.05 and h.objects and h.rooms
        assert h.obstacle.any() and (~h.navigable & ~h.obstacle).any()


@pytest.mark.shared_data
def test_room_boxes_cover_the_floor(gibson_houses: list[House]) -> None:
    cover = []
    for h in gibson_houses:
        share = float((h.room_map[h.navigable] != NO_INSTANCE).mean())
        cover.append(share)
        assert share > 0.6, f"{h.name}: rooms cover {share:.0%} of the floor"
    assert np.mean(cover) > 0.85
    floors = {h.name: h.meta["scn_floor"] for h in gibson_houses}
    assert floors["Pinesdale"] == "A" and floors["Cosmos"] == "B" and floors["Coffeen"] == "C"


@pytest.mark.shared_data
def test_objects_match_the_map_channels(data_dir: Path, gibson_houses: list[House]) -> None:
    with bz2.open(data_dir / "gibson_semexp_v1.1/train/train_info.pbz2", "rb") as f:
        maps = pickle.load(f)
    for h in gibson_houses:
        sem = maps[h.name][0]["sem_map"] > 0
        overlap = sem[1:].sum(axis=0) > 1
        channels = h.object_channels()
        for k in range(len(GIBSON_OBJECTS)):
            mine = channels[OBJECT_CHANNEL_OFFSET + k]
            assert not (mine & ~sem[k + 1]).any()
            assert not (sem[k + 1] & ~overlap & ~mine).any(), f"{h.name}: {GIBSON_OBJECTS[k]}"
            assert np.array_equal(h.category_mask(GIBSON_OBJECTS[k]), sem[k + 1]), h.name
        for o in h.objects:
            assert 0.0 <= o.z_min_m < o.z_max_m <= 3.0


def test_development_floors_are_five_held_out_training_floors() -> None:
    from lrognav.world.gibson import DEVELOPMENT_FLOORS, GIBSON_TRAIN_SCENES, TRAINING_FLOORS

    assert len(GIBSON_TRAIN_SCENES) == len(set(GIBSON_TRAIN_SCENES)) == 25
    assert len(DEVELOPMENT_FLOORS) == 5 and set(DEVELOPMENT_FLOORS) <= set(GIBSON_TRAIN_SCENES)
    assert len(TRAINING_FLOORS) == 20 and not set(TRAINING_FLOORS) & set(DEVELOPMENT_FLOORS)


@pytest.mark.shared_data
def test_scene_table_is_the_maps_file_and_development_floors_hold_every_goal(
    data_dir: Path,
) -> None:
    from lrognav.categories import GOAL_CATEGORIES
    from lrognav.world.gibson import DEVELOPMENT_FLOORS, GIBSON_TRAIN_SCENES

    maps = data_dir / MAPS_RELATIVE
    assert sorted(gibson_scene_names(maps)) == sorted(GIBSON_TRAIN_SCENES)
    present: set[str] = set()
    for scene in DEVELOPMENT_FLOORS:
        present |= {
            g for g in GOAL_CATEGORIES if load_gibson_house(scene, maps).category_mask(g).any()
        }
    assert present == set(GOAL_CATEGORIES)
