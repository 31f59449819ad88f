"""Top-down pictures of houses.

Consumes a :class:`~lrognav.world.house.House`; produces an RGB ``uint8`` image (H, W, 3), north
up, axes in world metres: rooms tinted by category, walls dark, uncategorised furniture grey,
objects coloured by category, one label per room, a legend of what is on the map and a scale
bar. :func:`house_raster` gives the bare per-cell colours (one pixel per cell, rows as in the
grid) for callers that overlay their own drawings.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from lrognav.categories import GIBSON_OBJECTS, GIBSON_ROOMS
from lrognav.world.house import NO_INSTANCE, House

OUTSIDE_RGB = (255, 255, 255)
WALL_RGB = (45, 45, 50)
FURNITURE_RGB = (150, 150, 150)
FLOOR_RGB = (235, 235, 228)  # navigable floor outside every room

# Pale tints, one per Gibson room, so that objects drawn on top stay readable.
ROOM_RGB: dict[str, tuple[int, int, int]] = dict(
    zip(
        GIBSON_ROOMS,
        [
            (190, 225, 240),  # bathroom
            (250, 215, 200),  # bedroom
            (250, 230, 170),  # childs_room
            (215, 205, 230),  # closet
            (225, 225, 210),  # corridor
            (240, 210, 225),  # dining_room
            (230, 230, 230),  # empty_room
            (205, 235, 215),  # exercise_room
            (210, 210, 200),  # garage
            (215, 230, 190),  # home_office
            (255, 240, 190),  # kitchen
            (200, 235, 200),  # living_room
            (230, 215, 195),  # lobby
            (240, 225, 205),  # pantry_room
            (245, 205, 245),  # playroom
            (220, 210, 200),  # staircase
            (210, 220, 230),  # storage_room
            (195, 215, 245),  # television_room
            (220, 235, 235),  # utility_room
        ],
        strict=True,
    )
)
OBJECT_RGB: dict[str, tuple[int, int, int]] = dict(
    zip(
        GIBSON_OBJECTS,
        [
            (214, 39, 40),  # chair
            (31, 119, 180),  # couch
            (44, 160, 44),  # potted plant
            (148, 103, 189),  # bed
            (23, 190, 207),  # toilet
            (255, 127, 14),  # tv
            (140, 86, 75),  # dining-table
            (127, 127, 127),  # oven
            (0, 90, 160),  # sink
            (188, 189, 34),  # refrigerator
            (227, 119, 194),  # book
            (90, 60, 20),  # clock
            (255, 187, 120),  # vase
            (152, 223, 138),  # cup
            (197, 176, 213),  # bottle
        ],
        strict=True,
    )
)


def house_raster(house: House) -> np.ndarray:
    """(H, W, 3) uint8 colours per cell, in grid orientation (row 0 = south)."""
    h, w = house.shape
    img = np.empty((h, w, 3), np.uint8)
    img[:] = OUTSIDE_RGB
    img[house.navigable] = FLOOR_RGB
    room_lut = np.zeros((max((r.instance_id for r in house.rooms), default=-1) + 2, 3), np.uint8)
    room_lut[0] = FLOOR_RGB
    for r in house.rooms:
        room_lut[r.instance_id + 1] = ROOM_RGB[r.category]
    in_room = house.room_map != NO_INSTANCE
    img[in_room] = room_lut[house.room_map[in_room] + 1]
    obstacle = house.obstacle
    img[obstacle & in_room] = FURNITURE_RGB
    img[obstacle & ~in_room] = WALL_RGB
    obj_lut = np.zeros((max((o.instance_id for o in house.objects), default=-1) + 2, 3), np.uint8)
    for o in house.objects:
        obj_lut[o.instance_id + 1] = OBJECT_RGB[o.category]
    has_obj = house.object_map != NO_INSTANCE
    img[has_obj] = obj_lut[house.object_map[has_obj] + 1]
    return img


def _label_points(house: House) -> list[tuple[str, float, float]]:
    """One (text, x, y) per room, at its most interior cell."""
    out = []
    for r in house.rooms:
        mask = house.room_map == r.instance_id
        if not mask.any():
            continue
        rows, cols = np.nonzero(mask)
        r0, r1, c0, c1 = rows.min(), rows.max() + 1, cols.min(), cols.max() + 1
        dist = ndimage.distance_transform_edt(np.pad(mask[r0:r1, c0:c1], 1))[1:-1, 1:-1]
        i, j = np.unravel_index(int(np.argmax(dist)), dist.shape)
        x, y = house.cell_to_world(r0 + i, c0 + j)
        out.append((r.category.replace("_", " "), x, y))
    return out


def draw_house(house: House, title: str | None = None, dpi: int = 110) -> np.ndarray:
    """A labelled top-down picture (RGB uint8), north up, axes in metres."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch

    width_m, height_m = house.size_m
    x0, y0 = house.origin_x_m, house.origin_y_m
    map_w_in = float(np.clip(width_m * 0.45, 4.0, 12.0))
    map_h_in = float(np.clip(map_w_in * height_m / max(width_m, 1e-6), 3.0, 12.0))
    fig = Figure(figsize=(map_w_in + 2.6, map_h_in + 1.0), dpi=dpi, layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    ax.imshow(
        house_raster(house),
        origin="lower",
        extent=(x0, x0 + width_m, y0, y0 + height_m),
        interpolation="nearest",
    )
    ax.set_xlabel("x (m, east)")
    ax.set_ylabel("y (m, north)")
    rooms_here = {r.category for r in house.rooms if (house.room_map == r.instance_id).any()}
    fontsize = float(np.clip(60.0 / max(width_m, height_m, 1.0) * 3.0, 5.5, 9.0))
    for text, x, y in _label_points(house):
        ax.text(
            x,
            y,
            text,
            ha="center",
            va="center",
            fontsize=fontsize,
            color="black",
            bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none", "alpha": 0.65},
        )
    # Scale bar: a round length near a fifth of the map width.
    bar_m = max(0.5, float(np.round(width_m / 5.0)))
    bx, by = x0 + 0.04 * width_m, y0 + 0.04 * height_m
    ax.plot([bx, bx + bar_m], [by, by], color="black", lw=3, solid_capstyle="butt")
    ax.text(
        bx + bar_m / 2, by + 0.03 * height_m, f"{bar_m:g} m", ha="center", va="bottom", fontsize=8
    )
    n_by_cat: dict[str, int] = {}
    for o in house.objects:
        n_by_cat[o.category] = n_by_cat.get(o.category, 0) + 1
    handles = [
        Patch(color=np.array(OBJECT_RGB[c]) / 255, label=f"{c} ({n_by_cat[c]})")
        for c in GIBSON_OBJECTS
        if c in n_by_cat
    ]
    handles += [Patch(color=np.array(WALL_RGB) / 255, label="wall / obstacle")]
    if (house.obstacle & (house.room_map != NO_INSTANCE) & (house.object_map == NO_INSTANCE)).any():
        handles += [Patch(color=np.array(FURNITURE_RGB) / 255, label="other furniture")]
    handles += [
        Patch(color=np.array(ROOM_RGB[c]) / 255, label=c.replace("_", " "))
        for c in GIBSON_ROOMS
        if c in rooms_here
    ]
    fig.legend(handles=handles, loc="outside right center", fontsize=7, frameon=False)
    ax.set_title(
        title
        or f"{house.name}: {house.navigable_area_m2:.1f} m2 navigable, {len(house.rooms)} rooms, "
        f"{len(house.objects)} objects",
        fontsize=9,
    )
    fig.canvas.draw()
    rgba = np.asarray(fig.canvas.buffer_rgba())
    return rgba[..., :3].copy()


def save_picture(image: np.ndarray, path: str) -> None:
    """Write an RGB image as PNG (via matplotlib, which every drawing install has)."""
    from matplotlib.image import imsave

    imsave(path, image)
