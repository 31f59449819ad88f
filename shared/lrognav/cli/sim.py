"""``lrognav sim``: the embedded world from the command line.

- ``render``: render one camera frame of a house (``--house procedural:SEED | gibson:NAME``) at a
  pose and write RGB, depth (colour-mapped, black = no reading) and labels (palette of
  ``lrognav house show``) side by side to a PNG.

MuJoCo is imported only inside the handlers; ``MUJOCO_GL`` defaults to ``egl`` here (offscreen,
works without a display) unless the environment already sets it.
"""

from __future__ import annotations

import argparse
import math
import os
from pathlib import Path

from lrognav.cli import CliError


def register(subparsers: argparse._SubParsersAction) -> None:
    from lrognav.cli.house_args import add_house_arguments

    parser = subparsers.add_parser(
        "sim",
        help="the embedded world: render frames of a house",
        description=__doc__.split("\n\n")[0] if __doc__ else None,
    )
    commands = parser.add_subparsers(dest="sim_command", metavar="SUBCOMMAND")
    parser.set_defaults(func=lambda args: _missing_subcommand(parser))

    render = commands.add_parser(
        "render",
        help="render RGB, depth and labels of one pose to a PNG",
        description="Render one frame with MuJoCo and write RGB | depth | labels side by side.",
    )
    add_house_arguments(render)
    render.add_argument(
        "--pose",
        type=_parse_pose,
        default=None,
        metavar="X,Y,YAW",
        help="camera pose: x and y in metres (world frame), yaw in radians counter-clockwise "
        "from +x; append 'deg' to the yaw for degrees (default: the most open navigable cell, "
        "facing its longest line of sight)",
    )
    render.add_argument("--out", type=Path, required=True, metavar="PNG", help="picture to write")
    render.add_argument("--width", type=int, default=640, help="image width (default 640)")
    render.add_argument("--height", type=int, default=480, help="image height (default 480)")
    render.add_argument(
        "--hfov-deg", type=float, default=79.0, help="horizontal field of view (default 79)"
    )
    render.add_argument(
        "--camera-height-m", type=float, default=0.88, help="camera height (default 0.88)"
    )
    render.add_argument(
        "--depth-max-m", type=float, default=5.0, help="depth sensor range (default 5.0)"
    )
    from lrognav.world.appearance import APPEARANCES, DEFAULT_APPEARANCE

    render.add_argument(
        "--appearance",
        choices=APPEARANCES,
        default=DEFAULT_APPEARANCE,
        help="materials and lights: random per house (seeded by --appearance-seed and the house "
        f"name) or fixed per category (default {DEFAULT_APPEARANCE})",
    )
    render.add_argument(
        "--appearance-seed", type=int, default=0, help="seed of the random appearance (default 0)"
    )
    render.set_defaults(func=_render)


def _missing_subcommand(parser: argparse.ArgumentParser) -> int:
    parser.print_help()
    return 2


def _parse_pose(text: str) -> tuple[float, float, float]:
    parts = [p.strip() for p in text.split(",")]
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(f"pose {text!r}: expected X,Y,YAW (e.g. 1.5,-0.2,1.57)")
    yaw_text = parts[2].lower()
    degrees = yaw_text.endswith("deg")
    try:
        x, y = float(parts[0]), float(parts[1])
        yaw = float(yaw_text[:-3] if degrees else yaw_text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"pose {text!r}: X, Y and YAW must be numbers (YAW in radians, or e.g. 90deg)"
        ) from None
    return x, y, math.radians(yaw) if degrees else yaw


def _default_pose(house) -> tuple[float, float, float]:
    """The navigable cell farthest from anything else (a room's middle), facing the longest free
    line of sight among 16 headings: a view that shows a room rather than a wall."""
    import numpy as np
    from scipy import ndimage

    if not house.navigable.any():
        raise CliError(f"house {house.name} has no navigable cell to put the camera on")
    clearance = ndimage.distance_transform_edt(np.pad(house.navigable, 1))[1:-1, 1:-1]
    row, col = np.unravel_index(int(np.argmax(clearance)), clearance.shape)
    x, y = house.cell_to_world(row, col)
    see_through = ~house.obstacle
    best_yaw, best_m = 0.0, -1.0
    for yaw in np.linspace(0.0, 2.0 * np.pi, 16, endpoint=False):
        d = 0.0
        while d < 20.0:
            r, c = house.world_to_cell(x + d * np.cos(yaw), y + d * np.sin(yaw))
            if not house.in_bounds(r, c) or not see_through[r, c]:
                break
            d += 0.5 * house.resolution_m
        if d > best_m:
            best_yaw, best_m = float(yaw), d
    return x, y, best_yaw


def _render(args: argparse.Namespace) -> int:
    os.environ.setdefault("MUJOCO_GL", "egl")
    from lrognav.categories import GIBSON_OBJECTS, LABEL_OFFSET
    from lrognav.cli.house_args import house_from_args
    from lrognav.world.draw import save_picture
    from lrognav.world.render import Renderer, RenderError, frame_mosaic

    out = Path(args.out)
    if out.suffix.lower() != ".png":
        raise CliError(f"--out must end in .png, got {out}")
    if args.width <= 0 or args.height <= 0:
        raise CliError(f"--width and --height must be positive, got {args.width}x{args.height}")
    house = house_from_args(args)
    x, y, yaw = args.pose if args.pose is not None else _default_pose(house)
    row, col = house.world_to_cell(x, y)
    if not house.in_bounds(row, col):
        w_m, h_m = house.size_m
        raise CliError(
            f"pose ({x:.2f}, {y:.2f}) is outside house {house.name}: x in "
            f"[{house.origin_x_m:.2f}, {house.origin_x_m + w_m:.2f}], y in "
            f"[{house.origin_y_m:.2f}, {house.origin_y_m + h_m:.2f}] m"
        )
    if not house.navigable[row, col]:
        print(f"note: ({x:.2f}, {y:.2f}) is not a navigable cell; rendering anyway")
    try:
        with Renderer(
            house,
            width=args.width,
            height=args.height,
            hfov_deg=args.hfov_deg,
            camera_height_m=args.camera_height_m,
            depth_max_m=args.depth_max_m,
            appearance=args.appearance,
            appearance_seed=args.appearance_seed,
        ) as renderer:
            frame = renderer.render(x, y, yaw)
            timings = renderer.last_timings_ms
    except (RenderError, ValueError) as exc:
        raise CliError(str(exc)) from None
    out.parent.mkdir(parents=True, exist_ok=True)
    save_picture(frame_mosaic(frame, args.depth_max_m), str(out))
    seen = sorted(int(v) for v in set(frame.labels.ravel().tolist()) if v >= LABEL_OFFSET)
    names = [
        GIBSON_OBJECTS[v - LABEL_OFFSET] if v - LABEL_OFFSET < len(GIBSON_OBJECTS) else "other"
        for v in seen
    ]
    valid = frame.depth_m[frame.depth_m > 0]
    depth_text = (
        f"depth {valid.min():.2f}-{valid.max():.2f} m on {valid.size / frame.depth_m.size:.0%}"
        if valid.size
        else "no depth reading"
    )
    print(
        f"wrote {out} ({3 * args.width}x{args.height} px: rgb | depth | labels) for house "
        f"{house.name} at x={x:.2f} y={y:.2f} yaw={yaw:.3f} rad; {depth_text}; "
        f"objects: {', '.join(names) or 'none'}; render {timings['total']:.1f} ms"
    )
    return 0
