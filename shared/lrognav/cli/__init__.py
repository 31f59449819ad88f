"""The ``lrognav`` command line: one entry point, one module per group of subcommands.

Each module in ``_COMMAND_MODULES`` exposes ``register(subparsers)``, which adds its subcommands
with ``set_defaults(func=...)``. Modules keep heavy imports (zenoh, mujoco, torch) inside their
handlers so that ``lrognav --help`` stays fast and works on a minimal install.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from lrognav.errors import LrognavError

_COMMAND_MODULES: tuple[str, ...] = (
    "lrognav.cli.bus_tools",
    "lrognav.cli.nav",
    "lrognav.cli.o2r",
    "lrognav.cli.house",
    "lrognav.cli.episodes",
    "lrognav.cli.sim",
    "lrognav.cli.dataset",
    "lrognav.cli.certs",
    "lrognav.cli.train",
    "lrognav.cli.segmenter",
    "lrognav.cli.export_segmenter",
    "lrognav.cli.rooms",
)


def frame_size(text: str, flag: str = "--size") -> tuple[int, int]:
    """A ``WxH`` option as (width, height), at least 16 x 16; one CliError naming ``flag``."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise CliError(f"{flag} {text!r}: expected WxH, e.g. 160x120") from None
    if w < 16 or h < 16:
        raise CliError(f"{flag} must be at least 16x16")
    return w, h


def key_values(items: list[str], flag: str) -> list[tuple[str, object]]:
    """``KEY=VALUE`` options (a JSON value, else the plain string), in order; one CliError
    naming ``flag`` for an item without ``=``."""
    import json

    out = []
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or not key.strip():
            raise CliError(f"{flag} {item!r}: expected KEY=VALUE")
        try:
            value = json.loads(text)
        except json.JSONDecodeError:
            value = text
        out.append((key.strip(), value))
    return out


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="lrognav",
        description="LROGNav object-goal navigation over Zenoh: run, inspect and evaluate the stack.",
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for module_name in _COMMAND_MODULES:
        importlib.import_module(module_name).register(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return 130
    except CliError as exc:
        print(f"lrognav {args.command}: error: {exc}", file=sys.stderr)
        return 2


class CliError(LrognavError):
    """A user-facing error: printed as one line, exit status 2, no traceback."""


if __name__ == "__main__":
    sys.exit(main())
