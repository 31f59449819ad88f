"""Gibson floors, issue 25: no navigable edge stops the body with nothing drawn in front of it,
and invented furniture rises above the camera only where a 3D Scene Graph box says so.

Synthetic SemExp floors built here (a narrow gap inside a room, an object standing beyond the
wall shell, an unlabelled piece with a tall box over one corner), then the training floors. The
checks measure distances with scipy's Euclidean transform here, not with the loader's code."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy import ndimage

from lrognav.categories import GIBSON_OBJECTS
from lrognav.world.body import BodyFootprint, valid_cell_share
from lrognav.world.gibson import house_from_semexp_floor
from lrognav.world.house import NO_INSTANCE, House

RES_M = 0.05
CAMERA_M = 0.88  # the simulator's camera height (SimulatorConfig.camera_height_m)
COUCH = GIBSON_OBJECTS.index("couch") + 1
ORIGIN_CM = (0, 0)


def _box(x0: float, x1: float, y0: float, y1: float, z0: float, z1: float) -> dict:
    """A 3D Scene Graph box (mesh frame) of a world box: world x = -mesh y, world y = mesh x."""
    return {
        "location": [(y0 + y1) / 2, -(x0 + x1) / 2, (z0 + z1) / 2],
        "size": [y1 - y0, x1 - x0, z1 - z0],
    }


def _room_scn(rows: tuple[int, int], cols: tuple[int, int], objects: list[dict]) -> dict:
    """One living room over the given cells, floor at z = 0, and the given objects in it."""
    y0, y1 = rows[0] * RES_M, rows[1] * RES_M
    x0, x1 = cols[0] * RES_M, cols[1] * RES_M
    room = {"id": 1, "scene_category": "living_room", "floor_number": "A"}
    room.update(_box(x0, x1, y0, y1, 0.0, 2.5))
    return {"rooms": [room], "objects": objects}


def _house(sem: np.ndarray, scn: dict) -> House:
    floor = {"floor_height": 0.0, "sem_map": sem, "origin": np.array(ORIGIN_CM)}
    return house_from_semexp_floor("Synthetic", floor, scn)


def _fixture_tops(house: House) -> tuple[np.ndarray, np.ndarray]:
    """(low-edge cells, top height per fixture cell; 0 elsewhere)."""
    low = np.zeros(house.shape, bool)
    top = np.zeros(house.shape)
    for kind, r0, r1, c0, c1, top_m in house.meta["fixtures"]:
        top[r0:r1, c0:c1] = top_m
        if kind == "low_edge":
            low[r0:r1, c0:c1] = True
    return low, top


def _undrawn_edge_cells(house: House, reach_m: float = 0.30) -> np.ndarray:
    """Non-navigable cells beside navigable floor with nothing drawn within ``reach_m``."""
    drawn = house.obstacle | (house.object_map != NO_INSTANCE)
    edge = ~house.navigable & ~drawn & ndimage.binary_dilation(house.navigable, np.ones((3, 3)))
    return edge & (ndimage.distance_transform_edt(~drawn) * house.resolution_m > reach_m)


def _gap_floor() -> np.ndarray:
    """A 0.6 m non-navigable strip (0.4 m after SemExp's dilation) from the room's wall into it:
    inside the room box, so not a thin wall; touching the outside, so not furniture."""
    sem = np.zeros((16, 60, 80))
    sem[0, 10:50, 10:70] = 1
    sem[0, 10:30, 36:48] = 0
    return sem


def test_a_narrow_gap_inside_a_room_gets_a_low_ridge() -> None:
    house = _house(_gap_floor(), _room_scn((10, 50), (10, 70), []))
    low, top = _fixture_tops(house)
    # Before issue 25 nothing was drawn along the strip: 30-odd edge cells, the body stopped at
    # the navigable edge with floor in view. Now only the strip's tip (a crack under 0.15 m
    # deep) is left undrawn.
    assert _undrawn_edge_cells(house).sum() <= 4
    strip = (slice(13, 24), slice(38, 46))
    assert low[strip].any(axis=1).all()  # every row of the strip has its ridge
    # The ridge is the middle of the gap, not its sides, and lower than the camera.
    cols = np.nonzero(low[strip].any(axis=0))[0] + 38
    assert cols.min() >= 40 and cols.max() <= 43
    assert np.all(top[low] == pytest.approx(0.4)) and top[low].max() < CAMERA_M
    assert (house.obstacle & low).sum() == low.sum()  # the body keeps its radius from it
    # The ridge costs the body little: the strip is 0.4 m wide, its ridge 0.2 m from each side,
    # so the body loses only cells within two of the strip (before, it could stand there
    # with its disc over the undrawn strip).
    bare = BodyFootprint(
        house.navigable, house.obstacle & ~low, RES_M, radius_m=0.18, navigable_clearance_m=0.025
    )
    lost = bare.valid_cells & ~BodyFootprint.for_house(house).valid_cells
    assert lost.any()
    d_strip_m = ndimage.distance_transform_edt(house.navigable) * RES_M
    assert d_strip_m[lost].max() <= 0.1 + 1e-9


def test_an_object_beyond_the_shell_stays_visible_behind_a_low_edge() -> None:
    """The shell is cut away in front of a couch standing 0.4 m beyond the navigable floor (so
    it is not sealed, issue 14); the cut edge gets a low edge the couch shows above."""
    from lrognav.world.render import Renderer
    from lrognav.world.visibility import target_visibility

    sem = np.zeros((16, 70, 80))
    sem[0, 20:60, 10:70] = 1
    sem[COUCH, 8:11, 30:50] = 1
    couch = _box(1.5, 2.5, 0.4, 0.55, 0.0, 0.8)
    couch.update({"id": 1, "class_": "couch", "parent_room": 1})
    house = _house(sem, _room_scn((5, 60), (10, 70), [couch]))
    low, top = _fixture_tops(house)
    d_nav = ndimage.distance_transform_edt(~house.navigable) * RES_M
    front = (slice(11, 18), slice(30, 50))  # between the navigable floor and the couch
    walls = house.obstacle & ~low & (top == 0) & (house.object_map == NO_INSTANCE)
    assert not walls[front].any()  # still no wall in front of the couch
    assert low[front].any(axis=0).all()  # a low edge across the whole cut
    assert np.all((d_nav[low] >= 0.23 - 1e-9) & (d_nav[low] < 0.28))  # the shell's inner face
    assert _undrawn_edge_cells(house).sum() == 0
    fp = BodyFootprint.for_house(house)
    with Renderer(house, 160, 120) as renderer:
        seen = target_visibility(house, "couch", renderer, fp.valid_cells, min_pixels=20)
    assert seen.visible, seen


def test_invented_furniture_is_tall_only_under_a_tall_box() -> None:
    """A tall box over one corner of an unlabelled piece made all of it that tall before."""
    sem = np.zeros((16, 60, 80))
    sem[0, 10:50, 10:70] = 1
    sem[0, 24:36, 26:50] = 0  # an unlabelled piece, well inside the room
    # A 0.1 m x 0.1 m, 1.5 m tall box (a plant's, a lamp's) over the piece's corner cells.
    lamp = _box(28 * RES_M, 30 * RES_M, 26 * RES_M, 28 * RES_M, 0.0, 1.5)
    lamp.update({"id": 1, "class_": "potted plant", "parent_room": 1})
    house = _house(sem, _room_scn((10, 50), (10, 70), [lamp]))
    _, top = _fixture_tops(house)
    piece = top > 0
    assert piece.sum() > 100
    tall = top > CAMERA_M
    under_box = np.zeros(house.shape, bool)
    under_box[26:28, 28:30] = True
    assert tall.any() and not (tall & ~under_box).any()
    assert np.all(top[piece & ~under_box] < CAMERA_M)
    assert top[tall].max() == pytest.approx(1.5)


@pytest.mark.slow  # loads the 20 training floors (about a minute)
@pytest.mark.shared_data
def test_training_floors_have_no_undrawn_edges_and_room_for_the_body(
    training_floors: list[House],
) -> None:
    for h in training_floors:
        drawn = h.obstacle | (h.object_map != NO_INSTANCE)
        edge = ~h.navigable & ~drawn & ndimage.binary_dilation(h.navigable, np.ones((3, 3)))
        # Before issue 25: 2.1-10.4 % of these cells had nothing drawn within 0.30 m (36-587 per
        # floor); after, at most 0.8 % (32), at cracks under 0.15 m deep.
        assert _undrawn_edge_cells(h).sum() <= 0.01 * edge.sum(), h.name
        assert valid_cell_share(h) >= 0.75, h.name
        _, top = _fixture_tops(h)
        assert top.max() <= 2.0 + 1e-9


@pytest.fixture(scope="module")
def training_floors(request: pytest.FixtureRequest) -> list[House]:
    from lrognav.world.gibson import TRAINING_FLOORS, load_gibson_house

    data_dir: Path = request.getfixturevalue("data_dir")
    maps = data_dir / "gibson_semexp_v1.1/train/train_info.pbz2"
    return [
        load_gibson_house(n, maps, data_dir / "gibson_3dsg/tiny_verified") for n in TRAINING_FLOORS
    ]
