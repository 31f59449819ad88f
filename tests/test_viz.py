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
