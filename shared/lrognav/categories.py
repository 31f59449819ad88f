"""The one place that names object and room categories and their map channels.

Consumes nothing; produces the vocabularies (Gibson as SemExp/PONI/LROGNav use it, Matterport3D),
the channel layouts of the learning pipeline's maps, the online SemExp map layout, the label-image
convention, and the COCO -> Gibson mapping that the Mask R-CNN backend uses.
Sources: the reference specs/lrog_spec.md sections 1.1, 1.2 and 2.2.
"""

from __future__ import annotations

from collections.abc import Sequence

# Gibson objects in SemExp / PONI order; map channel = index + 2 in the 17-channel maps.
GIBSON_OBJECTS: tuple[str, ...] = (
    "chair",
    "couch",
    "potted plant",
    "bed",
    "toilet",
    "tv",
    "dining-table",
    "oven",
    "sink",
    "refrigerator",
    "book",
    "clock",
    "vase",
    "cup",
    "bottle",
)

# ObjectNav goals on Gibson v1.1 are the first six objects; goal id = index here = object index.
GOAL_CATEGORIES: tuple[str, ...] = GIBSON_OBJECTS[:6]

# 3D Scene Graph scene_category strings in LROGNav order; room index r is used by the O2R matrix.
GIBSON_ROOMS: tuple[str, ...] = (
    "bathroom",
    "bedroom",
    "childs_room",
    "closet",
    "corridor",
    "dining_room",
    "empty_room",
    "exercise_room",
    "garage",
    "home_office",
    "kitchen",
    "living_room",
    "lobby",
    "pantry_room",
    "playroom",
    "staircase",
    "storage_room",
    "television_room",
    "utility_room",
)

# Matterport3D room labels (the co-occurrence data's ``rooms``) -> Gibson (3DSG) rooms, only where
# the two name the same kind of room: MP3D's lounge and family room are everyday living rooms,
# its laundry room what the 3DSG calls a utility room. Gibson's child's room, empty room, pantry
# and storage room have no Matterport3D counterpart. The one table for every reader (the O2R
# statistics and the derived furniture statistics).
MP3D_ROOM_TO_GIBSON: dict[str, str] = {
    "bathroom": "bathroom",
    "bedroom": "bedroom",
    "closet": "closet",
    "dining room": "dining_room",
    "family room": "living_room",
    "living room": "living_room",
    "lounge": "living_room",
    "game room": "playroom",
    "garage": "garage",
    "gym": "exercise_room",
    "hallway": "corridor",
    "kitchen": "kitchen",
    "laundry room": "utility_room",
    "utility room": "utility_room",
    "lobby": "lobby",
    "office": "home_office",
    "staircase": "staircase",
    "television room": "television_room",
}

MP3D_OBJECTS: tuple[str, ...] = (
    "chair",
    "table",
    "picture",
    "cabinet",
    "cushion",
    "sofa",
    "bed",
    "chest_of_drawers",
    "plant",
    "sink",
    "toilet",
    "stool",
    "towel",
    "tv_monitor",
    "shower",
    "bathtub",
    "counter",
    "fireplace",
    "gym_equipment",
    "seating",
    "clothes",  # PONI spells it "clothes " with a trailing space; we do not copy that.
)

# Matterport3D (mpcat40) objects -> Gibson objects, only where the class is the same thing, for
# every reader (the O2R statistics, the derived furniture statistics). "appliances" mixes ovens and
# fridges, so it is left out; book, clock, vase, cup and bottle have no mpcat40 class. mpcat40
# "table" is every table: Gibson's dining-table is the closest class but not the same thing, and
# the readers differ on it, each on purpose: the derived furniture statistics
# (:mod:`lrognav.world.furniture_stats`) count it as dining-table (this table, as is), the O2R
# statistics (:mod:`lrognav.knowledge.stats`) leave it out (:func:`mp3d_objects_to_gibson`).
MP3D_OBJECT_TO_GIBSON: dict[str, str] = {
    "chair": "chair",
    "sofa": "couch",
    "plant": "potted plant",
    "bed": "bed",
    "toilet": "toilet",
    "tv_monitor": "tv",
    "table": "dining-table",
    "sink": "sink",
}


def mp3d_objects_to_gibson(*, tables_as_dining_tables: bool) -> dict[str, str]:
    """:data:`MP3D_OBJECT_TO_GIBSON`, with mpcat40 "table" (every table) counted as Gibson's
    dining-table or left out."""
    return {
        mp3d: gibson
        for mp3d, gibson in MP3D_OBJECT_TO_GIBSON.items()
        if tables_as_dining_tables or mp3d != "table"
    }


MP3D_ROOMS: tuple[str, ...] = (
    "bathroom",
    "bedroom",
    "closet",
    "dining room",
    "entryway",
    "family room",
    "garage",
    "hallway",
    "library",
    "laundry room",
    "kitchen",
    "living room",
    "meeting room",
    "lounge",
    "office",
    "porch",
    "recroom",
    "stairs",
    "toilet",
    "utility room",
    "gym",
    "outdoor",
    "other room",
    "bar",
    "classroom",
    "dining booth",
    "spa",
    "junk",
)

# Complete (training) maps: 17 object-map channels and 21 room-map channels.
FLOOR_CHANNEL = 0
WALL_CHANNEL = 1
OBJECT_CHANNEL_OFFSET = 2
ROOM_CHANNEL_OFFSET = 2
OBJECT_MAP_CHANNELS: tuple[str, ...] = ("floor", "wall", *GIBSON_OBJECTS)
ROOM_MAP_CHANNELS: tuple[str, ...] = ("floor", "wall", *GIBSON_ROOMS)

# Online SemExp map (lrog_spec 2.2): 4 geometric channels, then 15 objects and "other".
ONLINE_OBSTACLE = 0
ONLINE_EXPLORED = 1
ONLINE_CURRENT_LOCATION = 2
ONLINE_PAST_LOCATIONS = 3
ONLINE_CATEGORY_OFFSET = 4
ONLINE_MAP_CHANNELS: tuple[str, ...] = (
    "obstacle",
    "explored",
    "current_location",
    "past_locations",
    *GIBSON_OBJECTS,
    "other",
)

# Label images (sim ground truth, perception output): 0 = no category, object index + 1 otherwise.
LABEL_NONE = 0
LABEL_OFFSET = 1
LABEL_OTHER = len(GIBSON_OBJECTS) + LABEL_OFFSET  # 16: a segment that is none of the 15

# Mask R-CNN class -> Gibson object index (lrog_spec 1.1), keyed as SemExp keys it: by
# detectron2's contiguous 0-based index over the 80 COCO classes (56 = chair).
COCO_TO_GIBSON: dict[int, int] = {
    56: 0,
    57: 1,
    58: 2,
    59: 3,
    61: 4,
    62: 5,
    60: 6,
    69: 7,
    71: 8,
    72: 9,
    73: 10,
    74: 11,
    75: 12,
    41: 13,
    39: 14,
}

# The 80 COCO category ids (the ids of the COCO annotation files, 1..90 with gaps, which
# torchvision's detection models output as ``labels``) in contiguous order: the contiguous index
# of category id ``COCO_CATEGORY_IDS[k]`` is ``k``.
COCO_CATEGORY_IDS: tuple[int, ...] = (
    *range(1, 12),
    *range(13, 26),
    27,
    28,
    *range(31, 45),
    *range(46, 66),
    67,
    70,
    *range(72, 83),
    *range(84, 91),
)

# The same mapping keyed by COCO category id (torchvision's labels: 62 = chair).
COCO_CATEGORY_ID_TO_GIBSON: dict[int, int] = {
    COCO_CATEGORY_IDS[k]: gibson for k, gibson in COCO_TO_GIBSON.items()
}

# 3D Scene Graph objects carry COCO class names: those of the 15 Gibson objects (the classes of
# COCO_TO_GIBSON, by name).
COCO_NAME_TO_GIBSON: dict[str, str] = {
    "chair": "chair",
    "couch": "couch",
    "potted plant": "potted plant",
    "bed": "bed",
    "toilet": "toilet",
    "tv": "tv",
    "dining table": "dining-table",
    "oven": "oven",
    "sink": "sink",
    "refrigerator": "refrigerator",
    "book": "book",
    "clock": "clock",
    "vase": "vase",
    "cup": "cup",
    "bottle": "bottle",
}

VOCABULARIES: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "gibson": (GIBSON_OBJECTS, GIBSON_ROOMS),
    "mp3d": (MP3D_OBJECTS, MP3D_ROOMS),
}


def _index(name: str, names: Sequence[str], what: str) -> int:
    try:
        return names.index(name)
    except ValueError:
        raise ValueError(f"unknown {what} {name!r}; expected one of {', '.join(names)}") from None


def object_index(name: str) -> int:
    """Index of a Gibson object category (0..14)."""
    return _index(name, GIBSON_OBJECTS, "object category")


def goal_index(name: str) -> int:
    """Index of an ObjectNav goal category (0..5), equal to its object index."""
    return _index(name, GOAL_CATEGORIES, "goal category")


def room_index(name: str) -> int:
    """Index of a Gibson room category (0..18), the O2R matrix column."""
    return _index(name, GIBSON_ROOMS, "room category")


def vocabulary(name: str) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(objects, rooms) of a named vocabulary: ``gibson`` or ``mp3d``."""
    try:
        return VOCABULARIES[name]
    except KeyError:
        raise ValueError(f"unknown vocabulary {name!r}; expected one of gibson, mp3d") from None
