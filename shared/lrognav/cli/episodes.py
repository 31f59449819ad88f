"""``lrognav episodes``: sample and inspect ObjectNav episode files (SemExp format).

- ``sample``: draw episodes on a house (``--house procedural:SEED | gibson:NAME``) and write
  ``<OUT>/<house>_episodes.json.gz``: starts where the 0.18 m agent fits, goal reachable, at
  least ``--min-geodesic-m`` from the goal region, balanced over the goal categories present.
- ``show``: summarise an episode file and list its episodes (or print them as JSON).
- ``check``: before a run, how the simulator would place an episode set's starts on a house
  (how many fit the body, how many move and how far, how many cannot be placed) and how many
  goals are reachable from there; exit status 1 when any episode could not run.
"""

from __future__ import annotations

import argparse
import json
import math
from collections import Counter
from pathlib import Path

from lrognav.cli import CliError


def register(subparsers: argparse._SubParsersAction) -> None:
    from lrognav.cli.house_args import add_house_arguments

    parser = subparsers.add_parser(
        "episodes",
        help="sample and inspect ObjectNav episode files (SemExp format)",
        description=__doc__.split("\n\n")[0] if __doc__ else None,
    )
    commands = parser.add_subparsers(dest="episodes_command", metavar="SUBCOMMAND")
    parser.set_defaults(func=lambda args: _missing_subcommand(parser))

    sample = commands.add_parser(
        "sample",
        help="sample episodes on a house and write <house>_episodes.json.gz",
        description="Sample ObjectNav episodes on a house and write them in the SemExp format.",
    )
    add_house_arguments(sample)
    sample.add_argument("--n", type=int, default=20, help="number of episodes (default 20)")
    sample.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder")
    sample.add_argument("--seed", type=int, default=0, help="sampler seed (default 0)")
    sample.add_argument(
        "--min-geodesic-m",
        type=float,
        default=1.0,
        help="minimum geodesic start distance to the goal region (default 1.0, as SemExp)",
    )
    sample.add_argument(
        "--max-geodesic-m",
        type=float,
        default=14.8,
        help="maximum (default 14.8, the longest SemExp Gibson val episode)",
    )
    sample.add_argument(
        "--distance-profile",
        choices=("semexp", "uniform"),
        default="semexp",
        help="start distances: SemExp's Gibson val distribution (default) or uniform over cells",
    )
    sample.add_argument(
        "--clearance-m",
        type=float,
        default=None,
        help="how far start positions keep from non-navigable cells, ignoring rendered geometry "
        "(default: the body, 0.18 m from everything drawn; lrognav.world.body)",
    )
    sample.add_argument(
        "--any-visibility",
        action="store_true",
        help="also offer goal categories no instance of which shows inside the mapper's height "
        "band from a pose the body reaches (default: leave them out, as Habitat's view points do)",
    )
    sample.set_defaults(func=_sample)

    show = commands.add_parser(
        "show",
        help="summarise and list an episode file",
        description="Summarise an episode file: scenes, goal categories, start poses.",
    )
    show.add_argument("file", type=Path, metavar="FILE")
    show.add_argument("--json", action="store_true", help="print the episodes as JSON lines")
    show.add_argument(
        "--limit", type=int, default=50, help="list at most this many episodes (default 50)"
    )
    show.set_defaults(func=_show)

    from lrognav.world.episodes import START_SNAP_M

    check = commands.add_parser(
        "check",
        help="how an episode set's starts fit the body on a house, and whether goals are reachable",
        description="Place each start as the simulator would (a start the body does not fit "
        "moves to the nearest cell where it fits, within --start-snap-m) and report how many fit, "
        "move (max and median distance) or cannot be placed, and how many goals are reachable "
        "from the placed start. Exit status 1 when any episode could not run.",
    )
    check.add_argument(
        "path",
        type=Path,
        metavar="FILE|DIR",
        help="an episode file, or a folder holding <house>_episodes.json.gz",
    )
    add_house_arguments(check)
    check.add_argument(
        "--start-snap-m",
        type=float,
        default=START_SNAP_M,
        help=f"how far a start may move to where the body fits, m (default {START_SNAP_M:g}, "
        "as lrognav eval)",
    )
    check.add_argument(
        "--list", type=int, default=20, help="list at most this many problem episodes (default 20)"
    )
    check.set_defaults(func=_check)


def _missing_subcommand(parser: argparse.ArgumentParser) -> int:
    parser.print_help()
    return 2


def _sample(args: argparse.Namespace) -> int:
    import os

    # The visible-goal sampler renders views; offscreen EGL is what a headless machine has.
    os.environ.setdefault("MUJOCO_GL", "egl")
    from lrognav.cli.house_args import house_from_args
    from lrognav.world.episodes import (
        SamplerConfig,
        episodes_filename,
        sample_episodes,
        write_episodes,
    )
    from lrognav.world.metrics import UnreachableGoalError

    if args.n <= 0:
        raise CliError(f"--n must be positive, got {args.n}")
    try:
        config = SamplerConfig(
            min_geodesic_m=args.min_geodesic_m,
            max_geodesic_m=args.max_geodesic_m,
            clearance_m=args.clearance_m,
            distance_profile=args.distance_profile,
        )
    except ValueError as exc:
        raise CliError(str(exc)) from None
    house = house_from_args(args)
    if not args.any_visibility:
        from lrognav.world.render import RenderError
        from lrognav.world.visibility import with_visible_goals

        present = [c for c in config.categories if house.category_mask(c).any()]
        try:
            config = with_visible_goals(house, config)
        except RenderError as exc:
            raise CliError(f"{exc} (or pass --any-visibility, which renders nothing)") from None
        hidden = sorted(set(present) - set(config.categories))
        if hidden:
            print(f"house {house.name}: no visible instance of {', '.join(hidden)}; left out")
        if not config.categories:
            raise CliError(f"house {house.name}: no goal category is visible")
    try:
        episodes = sample_episodes(house, args.n, seed=args.seed, config=config)
    except UnreachableGoalError as exc:
        raise CliError(str(exc)) from None
    path = write_episodes(Path(args.out) / episodes_filename(house.name), episodes)
    counts = Counter(e.goal_category for e in episodes)
    per_cat = ", ".join(f"{c} {n}" for c, n in sorted(counts.items()))
    print(f"wrote {len(episodes)} episodes of house {house.name} to {path} ({per_cat})")
    return 0


def _show(args: argparse.Namespace) -> int:
    from lrognav.world.episodes import EpisodeFormatError, load_episodes

    try:
        episodes = load_episodes(args.file)
    except (FileNotFoundError, EpisodeFormatError) as exc:
        raise CliError(str(exc)) from None
    if args.json:
        for e in episodes:
            record = e.to_semexp()
            record["start_pose"] = {
                "x_m": e.start.x_m,
                "y_m": e.start.y_m,
                "yaw_rad": e.start.yaw_rad,
            }
            print(json.dumps(record))
        return 0
    scenes = Counter(e.house_name for e in episodes)
    categories = Counter(e.goal_category for e in episodes)
    print(f"{args.file}: {len(episodes)} episodes")
    print("  scenes:     " + ", ".join(f"{s} ({n})" for s, n in sorted(scenes.items())))
    print("  categories: " + ", ".join(f"{c} ({n})" for c, n in sorted(categories.items())))
    geo = [e.info["geodesic_distance"] for e in episodes if "geodesic_distance" in e.info]
    if geo:
        print(
            f"  geodesic distance: min {min(geo):.2f} m, mean {sum(geo) / len(geo):.2f} m, "
            f"max {max(geo):.2f} m"
        )
    if not episodes or args.limit <= 0:
        return 0
    print(
        f"{'id':>6}  {'scene':<16} {'category':<13} {'x_m':>8} {'y_m':>8} {'yaw_deg':>8} {'geo_m':>6}"
    )
    for e in episodes[: args.limit]:
        g = e.info.get("geodesic_distance")
        g_text = f"{g:6.2f}" if isinstance(g, (int, float)) else "     -"
        print(
            f"{e.episode_id!s:>6}  {e.house_name:<16} {e.goal_category:<13} "
            f"{e.start.x_m:8.3f} {e.start.y_m:8.3f} {math.degrees(e.start.yaw_rad):8.1f} {g_text}"
        )
    if len(episodes) > args.limit:
        print(f"  ... {len(episodes) - args.limit} more (--limit)")
    return 0


def _check(args: argparse.Namespace) -> int:
    import statistics

    from lrognav.cli.house_args import house_from_args
    from lrognav.world.episodes import (
        EpisodeFormatError,
        check_starts,
        episodes_filename,
        load_episodes,
    )

    if not args.start_snap_m >= 0:
        raise CliError(f"--start-snap-m must be >= 0, got {args.start_snap_m}")
    house = house_from_args(args)
    path = Path(args.path)
    if path.is_dir():
        path = path / episodes_filename(house.name)
    try:
        episodes = load_episodes(path)
    except (FileNotFoundError, EpisodeFormatError) as exc:
        raise CliError(str(exc)) from None
    # As the sim takes a file: its episodes of this house, else all of them.
    episodes = [e for e in episodes if e.house_name == house.name] or episodes
    checks = check_starts(house, episodes, snap_m=args.start_snap_m)
    fit = [c for c in checks if c.moved_m == 0.0]
    moved = [c.moved_m for c in checks if c.moved_m]
    unplaced = [c for c in checks if c.moved_m is None]
    reachable = [
        c for c in checks if c.goal_distance_m is not None and math.isfinite(c.goal_distance_m)
    ]
    print(f"{path}: {len(checks)} episodes on house {house.name}")
    print(f"  starts where the body fits:  {len(fit)}")
    print(
        f"  starts that would move:      {len(moved)}"
        + (
            f" (max {max(moved):.3f} m, median {statistics.median(moved):.3f} m; at most "
            f"{args.start_snap_m:g} m)"
            if moved
            else ""
        )
    )
    print(f"  starts that cannot be placed: {len(unplaced)} (invalid_start rows in a run)")
    print(f"  goals reachable from the start: {len(reachable)} of {len(checks)}")
    problems = [c for c in checks if c.problem]
    for c in problems[: max(args.list, 0)]:
        print(f"    episode {c.episode_id} ({c.goal_category}): {c.problem}")
    if len(problems) > args.list > 0:
        print(f"    ... {len(problems) - args.list} more (--list)")
    return 1 if problems else 0
