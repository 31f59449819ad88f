"""``lrognav house``: build, inspect, draw and save houses; derive the furniture statistics.

- ``show``: draw a house top-down (``--house procedural:SEED | gibson:NAME``) to a PNG.
- ``stats``: navigable area, rooms, objects per category, agent connectivity (text or JSON).
- ``save``: write a house as an ``.npz`` that ``House.load`` reads back.
- ``derive-stats``: derive the furniture statistics table from the research data
  (``--data-dir`` or ``$LROGNAV_DATA_DIR``) and write it as JSON.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

from lrognav.cli import CliError


def register(subparsers: argparse._SubParsersAction) -> None:
    from lrognav.cli.house_args import add_house_arguments

    parser = subparsers.add_parser(
        "house",
        help="build, inspect, draw and save houses; derive furniture statistics",
        description=__doc__.split("\n\n")[0] if __doc__ else None,
    )
    commands = parser.add_subparsers(dest="house_command", metavar="SUBCOMMAND")
    parser.set_defaults(func=lambda args: _missing_subcommand(parser))

    show = commands.add_parser(
        "show",
        help="draw a house top-down to a PNG",
        description="Draw a house top-down, north up.",
    )
    add_house_arguments(show)
    show.add_argument("--out", type=Path, required=True, metavar="PNG", help="picture to write")
    show.add_argument("--title", default=None, help="title above the map (default: a summary)")
    show.set_defaults(func=_show)

    stats = commands.add_parser(
        "stats",
        help="print area, rooms, objects per category and connectivity",
        description="Summarise a house: area, rooms, objects per category, agent connectivity.",
    )
    add_house_arguments(stats)
    stats.add_argument("--json", action="store_true", help="print one JSON object")
    stats.add_argument(
        "--agent-radius-m", type=float, default=0.18, help="agent radius (default 0.18)"
    )
    stats.set_defaults(func=_stats)

    save = commands.add_parser(
        "save", help="write a house as .npz", description="Write a house as .npz (House.load)."
    )
    add_house_arguments(save)
    save.add_argument("--out", type=Path, required=True, metavar="NPZ", help="file to write")
    save.set_defaults(func=_save)

    derive = commands.add_parser(
        "derive-stats",
        help="derive the furniture statistics table from the research data",
        description="Derive per-room object counts and object sizes from the 3D Scene Graph "
        "annotations (plus the Matterport co-occurrence counts as a second opinion).",
    )
    derive.add_argument(
        "--data-dir",
        type=Path,
        default=None,
        metavar="DIR",
        help="research-data root (default $LROGNAV_DATA_DIR)",
    )
    derive.add_argument(
        "--out",
        type=Path,
        default=None,
        metavar="FILE",
        help="JSON to write (default: the table shipped in the package, lrognav/data/"
        "furniture_stats.json)",
    )
    derive.set_defaults(func=_derive_stats)


def _missing_subcommand(parser: argparse.ArgumentParser) -> int:
    parser.print_help()
    return 2


def _show(args: argparse.Namespace) -> int:
    from lrognav.cli.house_args import house_from_args
    from lrognav.world.draw import draw_house, save_picture

    house = house_from_args(args)
    image = draw_house(house, title=args.title)
    out = Path(args.out)
    if out.suffix.lower() != ".png":
        raise CliError(f"--out must end in .png, got {out}")
    out.parent.mkdir(parents=True, exist_ok=True)
    save_picture(image, str(out))
    print(f"wrote {out} ({image.shape[1]}x{image.shape[0]} px) for house {house.name}")
    return 0


def house_summary(house, agent_radius_m: float = 0.18) -> dict:
    """The numbers ``lrognav house stats`` prints, as a JSON-ready dict."""
    import numpy as np

    from lrognav.categories import GIBSON_OBJECTS, GOAL_CATEGORIES
    from lrognav.world.house import NO_INSTANCE
    from lrognav.world.procedural import agent_components

    res2 = house.resolution_m**2
    rooms = []
    for r in house.rooms:
        cells = house.room_map == r.instance_id
        rooms.append(
            {
                "id": r.instance_id,
                "category": r.category,
                "navigable_m2": round(float((cells & house.navigable).sum()) * res2, 2),
            }
        )
    per_category = {c: 0 for c in GIBSON_OBJECTS}
    for o in house.objects:
        per_category[o.category] += 1
    labels, n = agent_components(house, agent_radius_m)
    sizes = np.bincount(labels.ravel())[1:] if n else np.zeros(0, int)
    in_rooms = house.navigable & (house.room_map != NO_INSTANCE)
    return {
        "name": house.name,
        "source": house.source,
        "grid_cells": list(house.shape),
        "size_m": [round(v, 2) for v in house.size_m],
        "navigable_m2": round(house.navigable_area_m2, 2),
        "obstacle_m2": round(float(house.obstacle.sum()) * res2, 2),
        "navigable_in_rooms": round(float(in_rooms.sum()) / max(1, int(house.navigable.sum())), 4),
        "rooms": rooms,
        "objects_per_category": {c: k for c, k in per_category.items() if k},
        "goal_categories_present": [c for c in GOAL_CATEGORIES if per_category[c]],
        "agent_radius_m": agent_radius_m,
        "agent_components": n,
        "agent_largest_component_share": round(float(sizes.max() / sizes.sum()), 4) if n else 0.0,
    }


def _stats(args: argparse.Namespace) -> int:
    from lrognav.cli.house_args import house_from_args

    if args.agent_radius_m < 0:
        raise CliError(f"--agent-radius-m must be non-negative, got {args.agent_radius_m}")
    summary = house_summary(house_from_args(args), args.agent_radius_m)
    if args.json:
        print(json.dumps(summary))
        return 0
    print(
        f"{summary['name']} ({summary['source']}): {summary['navigable_m2']} m2 navigable, "
        f"{summary['obstacle_m2']} m2 obstacle, grid {summary['grid_cells'][0]}x"
        f"{summary['grid_cells'][1]} cells ({summary['size_m'][0]} x {summary['size_m'][1]} m)"
    )
    print(f"rooms ({len(summary['rooms'])}):")
    for r in summary["rooms"]:
        print(f"  {r['id']:3d} {r['category']:16s} {r['navigable_m2']:7.2f} m2")
    print(f"objects ({sum(summary['objects_per_category'].values())}):")
    for c, k in summary["objects_per_category"].items():
        print(f"  {c:14s} {k}")
    print(f"goal categories present: {', '.join(summary['goal_categories_present']) or 'none'}")
    print(
        f"agent ({summary['agent_radius_m']} m): {summary['agent_components']} connected "
        f"component(s), largest {summary['agent_largest_component_share']:.1%} of free cells"
    )
    return 0


def _save(args: argparse.Namespace) -> int:
    from lrognav.cli.house_args import house_from_args

    house = house_from_args(args)
    out = Path(args.out)
    if out.suffix != ".npz":
        raise CliError(f"--out must end in .npz, got {out}")
    out.parent.mkdir(parents=True, exist_ok=True)
    house.save(out)
    print(f"wrote {out} for house {house.name}")
    return 0


def _derive_stats(args: argparse.Namespace) -> int:
    from lrognav.world.furniture_stats import (
        DEFAULT_STATS_PATH,
        StatsError,
        derive_furniture_stats,
        write_furniture_stats,
    )

    data_dir = args.data_dir or (
        Path(os.environ["LROGNAV_DATA_DIR"]) if os.environ.get("LROGNAV_DATA_DIR") else None
    )
    if data_dir is None:
        raise CliError("need the research data: pass --data-dir DIR or set LROGNAV_DATA_DIR")
    try:
        stats = derive_furniture_stats(Path(data_dir))
    except StatsError as exc:
        raise CliError(str(exc)) from None
    out = Path(args.out) if args.out else DEFAULT_STATS_PATH
    write_furniture_stats(stats, out)
    counts = stats["provenance"]["counts"]
    print(
        f"wrote {out}: {counts['buildings']} buildings, {counts['rooms']} rooms, "
        f"{counts['objects_in_rooms']} objects in rooms"
    )
    return 0
