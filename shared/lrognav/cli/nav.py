"""Navigation subcommands: ``demo`` (one episode through the services) and ``eval``."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from lrognav.cli import CliError
from lrognav.config import DEFAULT_ROUTER_ENDPOINT


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="run one 'find a <category>' episode through the whole stack")
    p.add_argument(
        "--house", default=None, help="procedural:SEED or gibson:NAME (default procedural:<seed>)"
    )
    p.add_argument("--seed", type=int, default=0, help="procedural house seed (default 0)")
    p.add_argument(
        "--target", default=None, help="goal category: chair, couch, potted plant, bed, toilet, tv"
    )
    p.add_argument(
        "--episode-index", type=int, default=0, help="which of the house's episodes (default 0)"
    )
    p.add_argument(
        "--method", default="fbe", choices=("fbe", "random"), help="long-term goal policy"
    )
    p.add_argument(
        "--size", default="160x120", help="camera WxH (default 160x120, what the mapper consumes)"
    )
    p.add_argument("--max-steps", type=int, default=500)
    p.add_argument("--listen", default=DEFAULT_ROUTER_ENDPOINT, help="router endpoint")
    p.add_argument("--robot", default="robot0")
    p.add_argument("--out", type=Path, default=None, help="output folder (default runs/<time>)")
    p.add_argument("--monitor", action="store_true", help="also run the bus monitor")
    p.add_argument("--no-video", action="store_true", help="skip episode.mp4")
    p.add_argument("--data-dir", type=Path, default=None, help="research data (gibson houses)")
    p.set_defaults(func=cmd_demo)


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise CliError(f"--size {text!r}: expected WxH, e.g. 160x120") from None
    if w < 16 or h < 16:
        raise CliError("--size must be at least 16x16")
    return w, h


def cmd_demo(args: argparse.Namespace) -> int:
    from lrognav.categories import GOAL_CATEGORIES
    from lrognav.tools.demo import DemoConfig, run_demo
    from lrognav.transport.bus import BusError

    if args.target is not None and args.target not in GOAL_CATEGORIES:
        raise CliError(
            f"unknown target {args.target!r}; expected one of {', '.join(GOAL_CATEGORIES)}"
        )
    width, height = _size(args.size)
    os.environ.setdefault("MUJOCO_GL", "egl")
    cfg = DemoConfig(
        house=args.house or f"procedural:{args.seed}",
        target=args.target,
        episode_index=args.episode_index,
        method=args.method,
        width=width,
        height=height,
        max_steps=args.max_steps,
        listen=args.listen,
        robot=args.robot,
        out_dir=args.out,
        monitor=args.monitor,
        video=not args.no_video,
        data_dir=args.data_dir,
    )
    try:
        return run_demo(cfg)
    except (BusError, RuntimeError) as exc:
        raise CliError(str(exc)) from None
