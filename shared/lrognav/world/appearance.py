"""How a house looks: materials of floors, walls, fixtures and objects, and the lighting.

Consumes a :class:`~lrognav.world.house.House`, an appearance name and a seed; produces a
:class:`HouseLook` that :func:`lrognav.world.scene.build_scene` asks for the material of every
surface it builds. Geometry, labels and depth never depend on it: only the RGB image does.

Appearances (:data:`APPEARANCES`; the one default, :data:`DEFAULT_APPEARANCE`, is ``random``):
- ``random``: drawn per house and per instance from a seeded generator. Every object part takes
  a colour from one pool shared by all categories (:data:`OBJECT_COLOURS`: a white toilet, a
  white sink and a white fridge are all possible; a couch may be any colour) and a finish from
  one list (matte, gloss, fabric, wood grain, check pattern, metal); floors take a kind (tiles,
  planks, carpet, concrete) and colours per room instance from one pool whatever the room's
  type; walls one plaster colour per house; fixture kinds and supports one material per house
  from the objects' pool; the lights vary in brightness, colour temperature and direction.
  Two leaf-like parts keep their nature: plant foliage is drawn from leaf colours (greens, a few
  reds and yellows) and a TV's screen is dark glass or, when on, a lit picture.
- ``category``: the look of earlier versions, for pictures: one fixed material per object
  category, floors per room type, one wall colour, fixed lights. Colour alone tells the
  category here; a learned segmenter must not be trained on it.

Seeding: every draw has its own generator, from the appearance seed, the house name and what is
drawn (``("object", instance_id, part)``, ``("floor", room_id)``, ...), so a look does not
depend on the order the scene builder asks in, and two houses (or two seeds) differ.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lrognav.categories import GIBSON_OBJECTS, GIBSON_ROOMS
from lrognav.world.house import House, ObjectInstance, Room

APPEARANCES: tuple[str, ...] = ("random", "category")
DEFAULT_APPEARANCE = "random"


def check_appearance(appearance: str) -> str:
    """``appearance`` itself, or one ValueError naming the choices."""
    if appearance not in APPEARANCES:
        raise ValueError(
            f"unknown appearance {appearance!r}; expected one of {', '.join(APPEARANCES)}"
        )
    return appearance


@dataclass(frozen=True)
class TextureStyle:
    """A MuJoCo procedural 2-D texture and how often it repeats per metre (``texuniform``)."""

    builtin: str  # "checker" | "gradient" | "flat"
    rgb1: tuple[float, float, float]
    rgb2: tuple[float, float, float]
    repeat_per_m: tuple[float, float] = (1.0, 1.0)
    mark: str = "none"  # "none" | "edge" | "cross" | "random"
    markrgb: tuple[float, float, float] = (0.0, 0.0, 0.0)
    random: float = 0.0
    size_px: int = 64


@dataclass(frozen=True)
class MaterialStyle:
    rgba: tuple[float, float, float, float]
    texture: TextureStyle | None = None
    specular: float = 0.1
    shininess: float = 0.1
    # Light the surface gives off itself, as a fraction of its colour (a TV that is on).
    emission: float = 0.0


def _tiles(light, dark, per_m=2.5, grout=(0.55, 0.55, 0.55)) -> MaterialStyle:
    # Checker with edge marks reads as tiles with grout; specular for a glazed look.
    return MaterialStyle(
        (1, 1, 1, 1),
        TextureStyle("checker", light, dark, (per_m, per_m), "edge", grout),
        specular=0.4,
        shininess=0.5,
    )


def _wood(light, dark) -> MaterialStyle:
    # A checker stretched 1:6 gives staggered planks; random marks add grain.
    return MaterialStyle(
        (1, 1, 1, 1),
        TextureStyle("checker", light, dark, (0.6, 4.0), "random", dark, random=0.08),
        specular=0.2,
        shininess=0.3,
    )


def _carpet(rgb, speck) -> MaterialStyle:
    return MaterialStyle(
        (1, 1, 1, 1),
        TextureStyle("flat", rgb, rgb, (2.0, 2.0), "random", speck, random=0.15),
        specular=0.0,
        shininess=0.0,
    )


def _concrete(rgb) -> MaterialStyle:
    speck = tuple(max(0.0, c - 0.12) for c in rgb)
    return MaterialStyle(
        (1, 1, 1, 1),
        TextureStyle("flat", rgb, rgb, (1.0, 1.0), "random", speck, random=0.1),
        specular=0.05,
    )


ROOM_FLOOR_STYLES: dict[str, MaterialStyle] = {
    "bathroom": _tiles((0.92, 0.94, 0.96), (0.70, 0.80, 0.88), per_m=4.0),
    "bedroom": _wood((0.72, 0.52, 0.34), (0.62, 0.43, 0.27)),
    "childs_room": _carpet((0.55, 0.70, 0.85), (0.95, 0.85, 0.40)),
    "closet": _wood((0.80, 0.66, 0.48), (0.70, 0.56, 0.40)),
    "corridor": _wood((0.78, 0.62, 0.42), (0.68, 0.52, 0.34)),
    "dining_room": _wood((0.55, 0.36, 0.22), (0.46, 0.29, 0.17)),
    "empty_room": _concrete((0.70, 0.68, 0.64)),
    "exercise_room": _carpet((0.22, 0.24, 0.26), (0.35, 0.37, 0.40)),
    "garage": _concrete((0.55, 0.55, 0.55)),
    "home_office": _carpet((0.45, 0.47, 0.50), (0.35, 0.36, 0.38)),
    "kitchen": _tiles((0.86, 0.78, 0.64), (0.72, 0.50, 0.36), per_m=2.5),
    "living_room": _wood((0.66, 0.46, 0.30), (0.56, 0.38, 0.24)),
    "lobby": _tiles((0.90, 0.90, 0.88), (0.30, 0.30, 0.32), per_m=1.5),
    "pantry_room": _tiles((0.80, 0.74, 0.62), (0.66, 0.58, 0.46), per_m=3.0),
    "playroom": _carpet((0.85, 0.55, 0.45), (0.40, 0.65, 0.85)),
    "staircase": _concrete((0.62, 0.60, 0.58)),
    "storage_room": _concrete((0.60, 0.58, 0.55)),
    "television_room": _carpet((0.60, 0.30, 0.28), (0.45, 0.22, 0.20)),
    "utility_room": _tiles((0.82, 0.84, 0.86), (0.62, 0.66, 0.70), per_m=3.0),
}

# Navigable floor outside any room, and the ground under the whole grid.
DEFAULT_FLOOR_STYLE = _wood((0.70, 0.58, 0.44), (0.62, 0.50, 0.37))
# Plain plaster: MuJoCo maps 2-D textures onto a box's side faces with one coordinate constant,
# which smears any pattern into streaks.
WALL_STYLE = MaterialStyle((0.88, 0.86, 0.82, 1.0), specular=0.05)
SUPPORT_STYLE = MaterialStyle((0.45, 0.33, 0.24, 1.0), specular=0.2, shininess=0.3)


def _plain(rgb, specular=0.2, shininess=0.3) -> MaterialStyle:
    return MaterialStyle((*rgb, 1.0), specular=specular, shininess=shininess)


# Uncategorised furniture that procedural houses list in ``meta["fixtures"]``; unknown kinds
# fall back to SUPPORT_STYLE.
FIXTURE_STYLES: dict[str, MaterialStyle] = {
    "counter": MaterialStyle(
        (1, 1, 1, 1),
        TextureStyle(
            "flat",
            (0.80, 0.78, 0.74),
            (0.80, 0.78, 0.74),
            (3.0, 3.0),
            "random",
            (0.55, 0.53, 0.50),
            random=0.12,
        ),
        specular=0.4,
        shininess=0.6,
    ),
    "vanity": _plain((0.92, 0.92, 0.90), 0.4, 0.5),
    "bathtub": _plain((0.96, 0.96, 0.97), 0.7, 0.8),
    "wardrobe": _plain((0.58, 0.42, 0.29)),
    "desk": _plain((0.62, 0.47, 0.32)),
    "shelf": _plain((0.46, 0.33, 0.23)),
    "sideboard": _plain((0.50, 0.36, 0.25)),
    "console": _plain((0.40, 0.30, 0.22)),
    "coffee_table": _plain((0.48, 0.34, 0.22), 0.4, 0.5),
    "nightstand": _plain((0.64, 0.50, 0.36)),
    "tv_stand": _plain((0.24, 0.21, 0.19), 0.3, 0.4),
}


OBJECT_STYLES: dict[str, MaterialStyle] = {
    "chair": MaterialStyle((0.52, 0.34, 0.20, 1), specular=0.3, shininess=0.4),
    "couch": MaterialStyle(
        (1, 1, 1, 1),
        TextureStyle(
            "flat",
            (0.30, 0.38, 0.52),
            (0.30, 0.38, 0.52),
            (4.0, 4.0),
            "random",
            (0.22, 0.28, 0.40),
            random=0.2,
        ),
        specular=0.0,
    ),
    "potted plant": MaterialStyle(
        (1, 1, 1, 1),
        TextureStyle(
            "flat",
            (0.20, 0.50, 0.18),
            (0.20, 0.50, 0.18),
            (6.0, 6.0),
            "random",
            (0.10, 0.32, 0.10),
            random=0.35,
        ),
        specular=0.1,
    ),
    "bed": MaterialStyle(
        (1, 1, 1, 1),
        TextureStyle("checker", (0.95, 0.94, 0.90), (0.90, 0.90, 0.93), (3.0, 3.0)),
        specular=0.0,
    ),
    "toilet": MaterialStyle((0.96, 0.96, 0.97, 1), specular=0.6, shininess=0.8),
    "tv": MaterialStyle((0.05, 0.05, 0.07, 1), specular=0.8, shininess=0.9),
    "dining-table": MaterialStyle(
        (1, 1, 1, 1),
        TextureStyle("checker", (0.50, 0.32, 0.18), (0.44, 0.28, 0.15), (0.8, 5.0)),
        specular=0.3,
        shininess=0.4,
    ),
    "oven": MaterialStyle((0.20, 0.20, 0.22, 1), specular=0.6, shininess=0.7),
    "sink": MaterialStyle((0.78, 0.80, 0.82, 1), specular=0.8, shininess=0.8),
    "refrigerator": MaterialStyle((0.86, 0.87, 0.88, 1), specular=0.6, shininess=0.6),
    "book": MaterialStyle((0.65, 0.15, 0.12, 1), specular=0.1),
    "clock": MaterialStyle((0.95, 0.95, 0.90, 1), specular=0.3),
    "vase": MaterialStyle((0.20, 0.35, 0.70, 1), specular=0.7, shininess=0.8),
    "cup": MaterialStyle((0.97, 0.97, 0.95, 1), specular=0.5, shininess=0.6),
    "bottle": MaterialStyle((0.15, 0.45, 0.25, 1), specular=0.8, shininess=0.9),
}

assert set(ROOM_FLOOR_STYLES) == set(GIBSON_ROOMS)
assert set(OBJECT_STYLES) == set(GIBSON_OBJECTS)


# ---- lighting -------------------------------------------------------------------------------
RGB = tuple[float, float, float]


@dataclass(frozen=True)
class Lighting:
    """MuJoCo's headlight (ambient + diffuse, follows the camera) and two directional lights."""

    ambient: RGB
    headlight_diffuse: RGB
    key_dir: RGB
    key_diffuse: RGB
    fill_dir: RGB
    fill_diffuse: RGB


CATEGORY_LIGHTING = Lighting(
    ambient=(0.38, 0.38, 0.38),
    headlight_diffuse=(0.40, 0.40, 0.40),
    key_dir=(0.3, 0.5, -1.0),
    key_diffuse=(0.40, 0.40, 0.38),
    fill_dir=(-0.5, -0.3, -1.0),
    fill_diffuse=(0.20, 0.20, 0.21),
)


# ---- random pools ---------------------------------------------------------------------------
# Any object part, any fixture: neutrals, woods, fabrics and paints.
OBJECT_COLOURS: tuple[RGB, ...] = (
    (0.93, 0.93, 0.92),  # white
    (0.92, 0.89, 0.80),  # ivory
    (0.74, 0.75, 0.76),  # light grey
    (0.50, 0.50, 0.52),  # grey
    (0.24, 0.24, 0.26),  # charcoal
    (0.08, 0.08, 0.09),  # black
    (0.80, 0.72, 0.58),  # beige
    (0.70, 0.55, 0.38),  # tan
    (0.66, 0.50, 0.32),  # oak
    (0.45, 0.30, 0.18),  # brown
    (0.28, 0.18, 0.11),  # dark brown
    (0.15, 0.20, 0.38),  # navy
    (0.25, 0.42, 0.70),  # blue
    (0.55, 0.72, 0.86),  # sky blue
    (0.15, 0.48, 0.50),  # teal
    (0.28, 0.50, 0.25),  # green
    (0.45, 0.46, 0.22),  # olive
    (0.58, 0.66, 0.52),  # sage
    (0.70, 0.16, 0.14),  # red
    (0.42, 0.10, 0.14),  # burgundy
    (0.85, 0.48, 0.18),  # orange
    (0.82, 0.66, 0.22),  # mustard
    (0.88, 0.60, 0.65),  # pink
    (0.42, 0.28, 0.55),  # purple
)
FINISHES: tuple[str, ...] = ("matte", "gloss", "fabric", "wood", "check", "metal")
FOLIAGE_COLOURS: tuple[RGB, ...] = (
    (0.20, 0.50, 0.18),
    (0.12, 0.34, 0.12),
    (0.40, 0.60, 0.20),
    (0.25, 0.45, 0.35),
    (0.55, 0.62, 0.30),
    (0.45, 0.15, 0.20),  # red-leaved
    (0.70, 0.65, 0.25),  # yellowing
)
WALL_COLOURS: tuple[RGB, ...] = (
    (0.88, 0.86, 0.82),
    (0.94, 0.94, 0.92),
    (0.92, 0.88, 0.78),
    (0.80, 0.80, 0.80),
    (0.78, 0.74, 0.68),
    (0.76, 0.84, 0.90),
    (0.80, 0.88, 0.80),
    (0.92, 0.82, 0.82),
    (0.93, 0.90, 0.70),
    (0.62, 0.70, 0.60),
    (0.52, 0.60, 0.72),
    (0.78, 0.55, 0.45),
)
FLOOR_KINDS: tuple[str, ...] = ("tiles", "wood", "carpet", "concrete")
TILE_COLOURS: tuple[RGB, ...] = (
    (0.92, 0.94, 0.96),
    (0.86, 0.78, 0.64),
    (0.70, 0.80, 0.88),
    (0.60, 0.60, 0.62),
    (0.30, 0.30, 0.32),
    (0.72, 0.44, 0.30),
    (0.55, 0.70, 0.60),
)
WOOD_COLOURS: tuple[RGB, ...] = (
    (0.80, 0.66, 0.48),
    (0.72, 0.52, 0.34),
    (0.55, 0.36, 0.22),
    (0.40, 0.26, 0.16),
    (0.62, 0.58, 0.52),
    (0.86, 0.78, 0.66),
)


def _jitter(rng: np.random.Generator, rgb: RGB, amount: float = 0.05) -> RGB:
    # Brightness and a little hue per instance, so no two parts share an exact colour.
    c = np.asarray(rgb) * rng.uniform(0.85, 1.12) + rng.uniform(-amount, amount, 3)
    return tuple(float(v) for v in np.clip(c, 0.02, 0.98))


def _pick(rng: np.random.Generator, pool: tuple[RGB, ...]) -> RGB:
    return pool[int(rng.integers(len(pool)))]


def _shade(rgb: RGB, k: float) -> RGB:
    return tuple(float(np.clip(v * k, 0.0, 1.0)) for v in rgb)


def random_material(
    rng: np.random.Generator, finishes: tuple[str, ...] = FINISHES
) -> MaterialStyle:
    """A colour from :data:`OBJECT_COLOURS` in a finish from ``finishes``."""
    c = _jitter(rng, _pick(rng, OBJECT_COLOURS))
    finish = finishes[int(rng.integers(len(finishes)))]
    if finish == "gloss":
        return MaterialStyle((*c, 1.0), specular=0.6, shininess=0.8)
    if finish == "fabric":
        tex = TextureStyle("flat", c, c, (4.0, 4.0), "random", _shade(c, 0.75), random=0.2)
        return MaterialStyle((1, 1, 1, 1), tex, specular=0.0, shininess=0.0)
    if finish == "wood":
        tex = TextureStyle("checker", c, _shade(c, 0.88), (0.6, 4.0), "random", _shade(c, 0.75))
        return MaterialStyle((1, 1, 1, 1), tex, specular=0.2, shininess=0.3)
    if finish == "check":
        other = _jitter(rng, _pick(rng, OBJECT_COLOURS))
        per_m = float(rng.uniform(5.0, 12.0))
        tex = TextureStyle("checker", c, other, (per_m, per_m))
        return MaterialStyle((1, 1, 1, 1), tex, specular=0.05, shininess=0.1)
    if finish == "metal":
        grey = tuple(float(0.5 * v + 0.25) for v in c)
        return MaterialStyle((*grey, 1.0), specular=0.9, shininess=0.9)
    return MaterialStyle((*c, 1.0), specular=0.1, shininess=0.2)


def _foliage(rng: np.random.Generator) -> MaterialStyle:
    c = _jitter(rng, _pick(rng, FOLIAGE_COLOURS))
    tex = TextureStyle("flat", c, c, (6.0, 6.0), "random", _shade(c, 0.6), random=0.35)
    return MaterialStyle((1, 1, 1, 1), tex, specular=0.1, shininess=0.2)


def _screen(rng: np.random.Generator) -> MaterialStyle:
    if rng.random() < 0.6:  # off: dark glass
        c = _jitter(rng, (0.06, 0.06, 0.08), 0.03)
        return MaterialStyle((*c, 1.0), specular=0.9, shininess=0.95)
    top = _jitter(rng, _pick(rng, OBJECT_COLOURS))
    bottom = _jitter(rng, _pick(rng, OBJECT_COLOURS))
    tex = TextureStyle("gradient", top, bottom, (1.0, 1.0))
    return MaterialStyle((1, 1, 1, 1), tex, specular=0.5, shininess=0.8, emission=0.4)


def _floor(rng: np.random.Generator) -> MaterialStyle:
    kind = FLOOR_KINDS[int(rng.integers(len(FLOOR_KINDS)))]
    if kind == "tiles":
        light = _jitter(rng, _pick(rng, TILE_COLOURS), 0.03)
        dark = _shade(light, float(rng.uniform(0.8, 0.95)))
        return _tiles(light, dark, per_m=float(rng.choice([1.5, 2.5, 3.0, 4.0])))
    if kind == "wood":
        light = _jitter(rng, _pick(rng, WOOD_COLOURS), 0.03)
        return _wood(light, _shade(light, 0.86))
    if kind == "carpet":
        c = _jitter(rng, _pick(rng, OBJECT_COLOURS))
        muted = tuple(float(0.7 * v + 0.15) for v in c)
        return _carpet(muted, _shade(muted, 0.8))
    return _concrete(_jitter(rng, (0.62, 0.60, 0.57), 0.06))


def _random_lighting(rng: np.random.Generator) -> Lighting:
    level = rng.uniform(0.8, 1.15)
    warm = rng.uniform(-1.0, 1.0)
    tint = np.array([1.0 + 0.06 * warm, 1.0, 1.0 - 0.08 * warm])

    def rgb(base: float) -> RGB:
        return tuple(float(v) for v in np.clip(base * level * tint, 0.0, 1.0))

    az = rng.uniform(0.0, 2.0 * np.pi)
    key = (float(0.6 * np.cos(az)), float(0.6 * np.sin(az)), -1.0)
    fill = (float(-0.5 * np.cos(az + 0.4)), float(-0.5 * np.sin(az + 0.4)), -1.0)
    return Lighting(
        ambient=rgb(0.38 * rng.uniform(0.85, 1.15)),
        headlight_diffuse=rgb(0.40),
        key_dir=key,
        key_diffuse=rgb(0.40 * rng.uniform(0.7, 1.3)),
        fill_dir=fill,
        fill_diffuse=rgb(0.20 * rng.uniform(0.6, 1.4)),
    )


# ---- the look of one house ------------------------------------------------------------------
class HouseLook:
    """Materials and lights of one house under one appearance.

    Every method returns ``(key, style)``: surfaces whose key and label agree merge into one
    mesh geom (the renderer pays per geom), so ``category`` keys are per category and ``random``
    ones per instance and part.
    """

    def __init__(self, house: House, appearance: str = DEFAULT_APPEARANCE, seed: int = 0) -> None:
        self.appearance = check_appearance(appearance)
        self.random = appearance == "random"
        self._entropy = [int(seed) & 0xFFFFFFFF, *house.name.encode()]
        self.lighting = (
            _random_lighting(self._rng("lighting")) if self.random else CATEGORY_LIGHTING
        )

    def _rng(self, *what: object) -> np.random.Generator:
        tag = "/".join(str(w) for w in what).encode()
        # 256 separates the name's bytes from the tag's (both are < 256).
        return np.random.default_rng(np.random.SeedSequence([*self._entropy, 256, *tag]))

    def default_floor(self) -> tuple[str, MaterialStyle]:
        if not self.random:
            return "floor:default", DEFAULT_FLOOR_STYLE
        return "floor:default", _floor(self._rng("floor", "default"))

    def room_floor(self, room: Room) -> tuple[str, MaterialStyle]:
        if not self.random:
            return f"room:{room.category}", ROOM_FLOOR_STYLES[room.category]
        return f"room:{room.instance_id}", _floor(self._rng("floor", room.instance_id))

    def wall(self) -> tuple[str, MaterialStyle]:
        if not self.random:
            return "wall", WALL_STYLE
        rng = self._rng("wall")
        return "wall", MaterialStyle(
            (*_jitter(rng, _pick(rng, WALL_COLOURS), 0.02), 1.0), specular=0.05
        )

    def support(self) -> tuple[str, MaterialStyle]:
        if not self.random:
            return "support", SUPPORT_STYLE
        return "support", random_material(self._rng("support"), ("matte", "gloss", "wood"))

    def fixture(self, kind: str) -> tuple[str, MaterialStyle]:
        if not self.random:
            return f"fixture:{kind}", FIXTURE_STYLES.get(kind, SUPPORT_STYLE)
        rng = self._rng("fixture", kind)
        return f"fixture:{kind}", random_material(rng, ("matte", "gloss", "wood", "fabric"))

    def object_part(self, obj: ObjectInstance, part: str) -> tuple[str, MaterialStyle]:
        """Material of one part (``lrognav.world.shapes`` names them) of one object instance."""
        if not self.random:
            return f"object:{obj.category}", OBJECT_STYLES[obj.category]
        rng = self._rng("object", obj.instance_id, part)
        if part == "foliage":
            style = _foliage(rng)
        elif part == "screen":
            style = _screen(rng)
        else:
            style = random_material(rng)
        return f"object:{obj.instance_id}:{part}", style
