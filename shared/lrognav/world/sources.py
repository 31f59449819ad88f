"""One way to name a house everywhere: ``procedural:SEED`` or ``gibson:NAME``.

Consumes a house spec string and optional paths (SemExp maps file, 3D Scene Graph folder,
research-data root); produces a :class:`~lrognav.world.house.House`. :func:`load_house` takes
every path explicitly and reads no environment; the command-line glue that fills them from
flags and ``LROGNAV_DATA_DIR`` is :mod:`lrognav.cli.house_args`.

Defaults under the data root (``--data-dir`` / ``LROGNAV_DATA_DIR``):
- maps: ``gibson_semexp_v1.1/train/train_info.pbz2``
- rooms: ``gibson_3dsg/tiny_verified/NAME.scn`` when that file exists (no rooms otherwise).
"""

from __future__ import annotations

from pathlib import Path

from lrognav.errors import LrognavError
from lrognav.world.house import House

DEFAULT_HOUSE = "procedural:0"
MAPS_RELATIVE = Path("gibson_semexp_v1.1/train/train_info.pbz2")
ROOMS_RELATIVE = Path("gibson_3dsg/tiny_verified")
SPEC_KINDS = ("procedural", "gibson")


class HouseSpecError(LrognavError, ValueError):
    """A house spec, or a path it needs, is wrong; the message says what was expected."""


def parse_house_spec(spec: str) -> tuple[str, str]:
    """``(kind, argument)`` of ``procedural:SEED`` or ``gibson:NAME``."""
    kind, sep, arg = spec.partition(":")
    kind = kind.strip().lower()
    arg = arg.strip()
    if not sep or kind not in SPEC_KINDS or not arg:
        raise HouseSpecError(
            f"unknown house spec {spec!r}; expected procedural:SEED (e.g. procedural:0) "
            "or gibson:NAME (e.g. gibson:Allensville)"
        )
    if kind == "procedural" and not (arg.isdigit()):
        raise HouseSpecError(
            f"house spec {spec!r}: in procedural:SEED, SEED must be a non-negative integer"
        )
    return kind, arg


def load_house(
    spec: str,
    maps: Path | None = None,
    rooms_dir: Path | None = None,
    data_dir: Path | None = None,
) -> House:
    """Build or load the house a spec names.

    For ``gibson:NAME``, ``maps`` defaults to ``data_dir/gibson_semexp_v1.1/train/
    train_info.pbz2`` and ``rooms_dir`` to ``data_dir/gibson_3dsg/tiny_verified`` when
    ``NAME.scn`` exists there; an explicit ``rooms_dir`` must hold ``NAME.scn``.
    """
    kind, arg = parse_house_spec(spec)
    if kind == "procedural":
        from lrognav.world.procedural import generate_house

        return generate_house(int(arg))

    from lrognav.world.gibson import GibsonError, gibson_scene_names, load_gibson_house

    if maps is None:
        if data_dir is None:
            raise HouseSpecError(
                f"house {spec!r} needs the SemExp maps: pass --maps FILE, or --data-dir DIR "
                f"(or set LROGNAV_DATA_DIR) holding {MAPS_RELATIVE}"
            )
        maps = Path(data_dir) / MAPS_RELATIVE
    maps = Path(maps)
    if not maps.is_file():
        raise HouseSpecError(f"SemExp maps file not found: {maps}")
    if rooms_dir is None and data_dir is not None:
        candidate = Path(data_dir) / ROOMS_RELATIVE
        if (candidate / f"{arg}.scn").is_file():
            rooms_dir = candidate
    elif rooms_dir is not None:
        rooms_dir = Path(rooms_dir)
        if not (rooms_dir / f"{arg}.scn").is_file():
            raise HouseSpecError(f"rooms file not found: {rooms_dir / f'{arg}.scn'}")
    try:
        names = gibson_scene_names(maps)
        if arg not in names:
            raise HouseSpecError(
                f"scene {arg!r} is not in {maps}; available scenes: {', '.join(names)}"
            )
        return load_gibson_house(arg, maps, rooms_dir)
    except GibsonError as exc:
        raise HouseSpecError(str(exc)) from exc
