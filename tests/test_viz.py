"""The one trajectory plotter: the demo's trajectory picture and eval's failure picture."""

from __future__ import annotations

import numpy as np

from lrognav import viz
from tests.mapping.test_tour import small_house

PATH = [(0.0 + 0.1 * i, 0.0 + 0.05 * i) for i in range(40)]


def test_the_demo_and_failure_pictures_are_one_plotter_in_two_styles() -> None:
    house = small_house()
    plain = viz.trajectory_picture(house, PATH, "bed", "find a bed")
    failure = viz.failure_picture(house, PATH, "bed", "find a bed", [3, 10, 99])
    assert plain.dtype == failure.dtype == np.uint8
    assert plain.shape == (575, 700, 3) and failure.shape == (660, 800, 3)  # 7 in / 8 in wide
    # the collision crosses and their legend key are drawn only where collisions were given
    without = viz.failure_picture(house, PATH, "bed", "find a bed")
    assert not np.array_equal(without, failure)
    # no path, no target on the map: still a picture
    assert viz.failure_picture(house, [], "clock", "none").shape == failure.shape


def _map_with_a_room() -> np.ndarray:
    from lrognav.categories import ONLINE_EXPLORED, ONLINE_OBSTACLE

    channels = np.zeros((20, 200, 200), np.float32)
    channels[ONLINE_EXPLORED, 80:120, 80:120] = 1.0
    channels[ONLINE_OBSTACLE, 80, 80:120] = 1.0
    return channels


def test_potential_panels_line_up_with_the_map_view() -> None:
    channels = _map_with_a_room()
    values = np.zeros((4, 200, 200), np.float32)
    values[1, 120:125, 90:100] = 0.8  # object potential just outside the explored room
    maps = viz.PotentialMaps(("fused", "object", "area", "o2r"), values, goal_cell=(122, 95))
    view = viz.map_view(channels, "bed", [(100.0, 100.0)], (122, 95))
    panels = viz.potential_panels(channels, maps, [(100.0, 100.0)], size_px=view.shape[0])
    assert len(panels) == 4
    assert all(p.shape == (view.shape[0] + viz.CAPTION_PX, view.shape[1], 3) for p in panels)
    assert not np.array_equal(panels[0], panels[1])  # the object plane has a peak, fused none
    both = viz.with_potentials(view, channels, maps)
    side = view.shape[0] - viz.CAPTION_PX
    assert both.shape == (view.shape[0], view.shape[1] + 4 * side, 3)
    assert viz.with_potentials(view, channels, None) is view
    with np.testing.assert_raises(ValueError):
        viz.PotentialMaps(("fused", "object"), values)


def test_a_failure_picture_with_potentials_has_the_panel_row() -> None:
    house = small_house()
    channels = _map_with_a_room()
    names = ("fused", "object", "area", "o2r")
    maps = viz.PotentialMaps(names, np.zeros((4, 200, 200), np.float32), goal_cell=(122, 95))
    alone = viz.failure_picture(house, PATH, "bed", "find a bed")
    full = viz.failure_picture(
        house, PATH, "bed", "find a bed", channels=channels, path_cells=[(100, 100)],
        potentials=maps,
    )  # fmt: skip
    size = alone.shape[1] // 5  # the agent's map and four potentials across the picture's width
    assert full.shape == (alone.shape[0] + size + viz.CAPTION_PX, alone.shape[1], 3)
    assert np.array_equal(full[: alone.shape[0]], alone)
