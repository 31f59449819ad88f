"""The command-line glue every house-taking command shares: ``--house``, ``--maps``,
``--rooms-dir``, ``--data-dir`` (default ``$LROGNAV_DATA_DIR``, read only here and at the service
entry points), turned into the paths :func:`lrognav.world.sources.load_house` takes."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from lrognav.cli import CliError
from lrognav.world.house import House
from lrognav.world.sources import (
    DEFAULT_HOUSE,
    MAPS_RELATIVE,
    ROOMS_RELATIVE,
    HouseSpecError,
    load_house,
)

DATA_DIR_ENV = "LROGNAV_DATA_DIR"


def add_house_arguments(parser: argparse.ArgumentParser) -> None:
    """``--house``, ``--maps``, ``--rooms-dir``, ``--data-dir`` for a house-taking command."""
    group = parser.add_argument_group("house")
    group.add_argument(
        "--house",
        default=DEFAULT_HOUSE,
        metavar="SPEC",
        help=f"procedural:SEED or gibson:NAME (default {DEFAULT_HOUSE})",
    )
    group.add_argument(
        "--maps",
        type=Path,
        default=None,
        metavar="FILE",
        help=f"SemExp train_info.pbz2 for gibson: houses (default DATA/{MAPS_RELATIVE})",
    )
    group.add_argument(
        "--rooms-dir",
        type=Path,
        default=None,
        metavar="DIR",
        help=f"folder of 3D Scene Graph NAME.scn files (default DATA/{ROOMS_RELATIVE} if present)",
    )
    group.add_argument(
        "--data-dir",
        type=Path,
        default=None,
        metavar="DIR",
        help=f"research-data root (default ${DATA_DIR_ENV})",
    )


def data_dir_from_args(args: argparse.Namespace) -> Path | None:
    """``--data-dir``, else ``$LROGNAV_DATA_DIR``, else None."""
    if getattr(args, "data_dir", None) is not None:
        return Path(args.data_dir)
    env = os.environ.get(DATA_DIR_ENV)
    return Path(env) if env else None


def house_from_args(args: argparse.Namespace) -> House:
    """The house the arguments added by :func:`add_house_arguments` name.

    Raises :class:`lrognav.cli.CliError` (one line, no traceback) for a wrong spec or path.
    """
    from lrognav.world.procedural import GenerationError

    try:
        return load_house(
            args.house,
            maps=getattr(args, "maps", None),
            rooms_dir=getattr(args, "rooms_dir", None),
            data_dir=data_dir_from_args(args),
        )
    except (HouseSpecError, GenerationError) as exc:
        raise CliError(str(exc)) from None
