"""``lrognav train-segmenter``: render frames, train the small RedNet, evaluate, export to ONNX.

See :mod:`lrognav.training.segmenter` for what lands in ``--out``. torch is imported inside the
handler, so ``lrognav --help`` works without it.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from lrognav.cli import CliError, frame_size, key_values


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "train-segmenter",
        help="train the RedNet segmenter on rendered frames, evaluate it, export it to ONNX",
        description="Render RGB-D frames with ground-truth labels from the training houses "
        "(cached in --cache-dir), train the small RedNet (Adam, cross-entropy with deep "
        "supervision), report per-class IoU and mIoU on frames of the evaluation houses, and "
        "export the ONNX model with its model card. Rerunning the same command resumes "
        "OUT/last.pt.",
    )
    p.add_argument(
        "--houses",
        nargs="+",
        default=["gibson-training", "procedural:0-99"],
        metavar="SPEC",
        help="training houses: procedural:SEED, procedural:A-B, gibson:NAME, gibson-training "
        "(default: gibson-training procedural:0-99)",
    )
    p.add_argument(
        "--eval-houses",
        nargs="+",
        default=["gibson-development"],
        metavar="SPEC",
        help="evaluation houses (default gibson-development, the 5 floors no model trains on)",
    )
    p.add_argument("--out", type=Path, required=True, metavar="RUN_DIR", help="run folder")
    p.add_argument(
        "--cache-dir", type=Path, default=None, metavar="DIR", help="frames (default OUT/frames)"
    )
    p.add_argument("--frames-per-house", type=int, default=60, metavar="N", help="default 60")
    p.add_argument("--eval-frames-per-house", type=int, default=40, metavar="N", help="default 40")
    p.add_argument(
        "--gibson-frames-per-house",
        type=int,
        metavar="N",
        help="frames per gibson: training house (default: --frames-per-house); the development "
        "floors are Gibson floors, so their training floors may weigh more than procedural houses",
    )
    p.add_argument(
        "--object-fraction",
        type=float,
        default=0.5,
        help="share of frames facing an object instance (default 0.5; the rest random)",
    )
    p.add_argument(
        "--goal-fraction",
        type=float,
        default=0.0,
        help="share of the object frames aimed at a goal category drawn uniformly (default 0)",
    )
    p.add_argument(
        "--object-distance",
        type=float,
        nargs=2,
        default=(0.6, 3.0),
        metavar=("MIN_M", "MAX_M"),
        help="distance range of object frames (default 0.6 3.0)",
    )
    p.add_argument(
        "--uniform-distance",
        action="store_true",
        help="draw object-frame distances uniformly over the range (far views as common as near)",
    )
    p.add_argument(
        "--visible-retries",
        type=int,
        default=0,
        metavar="N",
        help="re-draw an object frame that shows none of its object up to N times (default 0)",
    )
    p.add_argument(
        "--val-houses",
        nargs="+",
        default=[],
        metavar="SPEC",
        help="validation houses for the learning curves (neither training nor evaluation "
        "houses; e.g. procedural:9000-9019)",
    )
    p.add_argument("--val-frames-per-house", type=int, default=20, metavar="N", help="default 20")
    p.add_argument(
        "--val-every", type=int, default=500, metavar="N", help="validate every N steps (500)"
    )
    p.add_argument(
        "--lovasz-weight",
        type=float,
        default=0.0,
        help="weight of the Lovasz-softmax (IoU) term beside cross-entropy (default 0)",
    )
    p.add_argument(
        "--augment",
        action="store_true",
        help="light, colour, noise and depth noise / dropout augmentation",
    )
    p.add_argument(
        "--init-from",
        type=Path,
        default=None,
        metavar="PT",
        help="start from these RedNet weights (e.g. the shipped rednet-small.pt)",
    )
    p.add_argument("--size", default="160x120", help="camera WxH the frames are rendered at")
    p.add_argument(
        "--render-set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a renderer option (JSON value or plain string), passed to lrognav.world.render."
        "Renderer; repeatable",
    )
    p.add_argument("--config", default="small", help="RedNet config (default small)")
    p.add_argument("--steps", type=int, default=6000, metavar="N", help="optimiser steps")
    p.add_argument("--batch-size", type=int, default=8, metavar="B", help="default 8")
    p.add_argument("--lr", type=float, default=1e-3, help="initial learning rate (1e-3)")
    p.add_argument("--seed", type=int, default=0, help="frames and training seed (default 0)")
    p.add_argument("--threads", type=int, default=1, metavar="T", help="torch threads (1)")
    p.add_argument(
        "--max-minutes", type=float, default=None, metavar="M", help="stop (checkpointed) after M"
    )
    p.add_argument("--log-every", type=int, default=25, metavar="N", help="CSV row every N steps")
    p.add_argument(
        "--export",
        type=Path,
        default=None,
        metavar="ONNX",
        help="where the model goes (default OUT/rednet-small.onnx)",
    )
    p.add_argument("--maps", type=Path, default=None, help="SemExp maps for gibson: houses")
    p.add_argument("--rooms-dir", type=Path, default=None, help="3D Scene Graph .scn folder")
    p.add_argument(
        "--data-dir", type=Path, default=None, help="research data (default $LROGNAV_DATA_DIR)"
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.set_defaults(func=_train_segmenter)


def _train_segmenter(args: argparse.Namespace) -> int:
    import os

    os.environ.setdefault("MUJOCO_GL", "egl")
    from lrognav.cli.house_args import data_dir_from_args
    from lrognav.learning.dataset import DatasetBuildError, HousePaths, expand_house_specs
    from lrognav.learning.segmenter_frames import SegmenterFramesError, SegmenterFrameSettings
    from lrognav.models.rednet import RedNetCheckpointError, rednet_config
    from lrognav.training.segmenter import (
        SegmenterTrainError,
        SegmenterTrainOptions,
        train_segmenter,
    )

    width, height = frame_size(args.size)
    paths = HousePaths(maps=args.maps, rooms_dir=args.rooms_dir, data_dir=data_dir_from_args(args))
    try:
        cfg = rednet_config(args.config)
        train = expand_house_specs(args.houses, paths)
        evaluation = expand_house_specs(args.eval_houses, paths)
        validation = expand_house_specs(args.val_houses, paths) if args.val_houses else []
        opts = SegmenterTrainOptions(
            out_dir=args.out,
            train_houses=tuple(train),
            eval_houses=tuple(evaluation),
            frames=SegmenterFrameSettings(
                frames_per_house=args.frames_per_house,
                seed=args.seed,
                camera_width=width,
                camera_height=height,
                input_width=cfg.input_width,
                input_height=cfg.input_height,
                object_fraction=args.object_fraction,
                render_options=tuple(key_values(args.render_set, "--render-set")),
                min_object_distance_m=args.object_distance[0],
                max_object_distance_m=args.object_distance[1],
                goal_fraction=args.goal_fraction,
                uniform_distance=args.uniform_distance,
                visible_retries=args.visible_retries,
            ),
            eval_frames_per_house=args.eval_frames_per_house,
            cache_dir=args.cache_dir,
            config=args.config,
            steps=args.steps,
            batch_size=args.batch_size,
            lr=args.lr,
            seed=args.seed,
            threads=args.threads,
            max_minutes=args.max_minutes,
            log_every=args.log_every,
            progress=not args.no_progress,
            export_path=args.export,
            paths=paths,
            lovasz_weight=args.lovasz_weight,
            augment=args.augment,
            val_houses=tuple(validation),
            val_frames_per_house=args.val_frames_per_house,
            val_every=args.val_every,
            init_from=args.init_from,
            gibson_frames_per_house=args.gibson_frames_per_house,
        )
    except (DatasetBuildError, ValueError) as exc:
        raise CliError(str(exc)) from None
    print(
        f"train-segmenter: config {args.config}, {len(train)} training houses, "
        f"{len(evaluation)} evaluation houses, {args.frames_per_house} frames per house, "
        f"{args.steps} steps of batch {args.batch_size}, into {args.out}",
        flush=True,
    )
    try:
        report = train_segmenter(opts, log=lambda msg: print(msg, file=sys.stderr, flush=True))
    except (SegmenterFramesError, SegmenterTrainError, RedNetCheckpointError) as exc:
        raise CliError(str(exc)) from None
    except TypeError as exc:
        if "Renderer" in str(exc) or "unexpected keyword" in str(exc):
            raise CliError(f"--render-set: {exc}") from None
        raise
    onnx = report["onnx"]
    print(f"evaluation on {report['eval_frames']} frames of {', '.join(report['eval_houses'])}:")
    for name, value in onnx["iou"].items():
        if value is not None:
            print(f"  {name:<14} IoU {value:.3f}  ({onnx['truth_pixels'].get(name, 0)} px)")
    miou = onnx["miou_objects"]
    goals = onnx.get("miou_goals")
    print(
        f"  mIoU (goal categories) {'-' if goals is None else f'{goals:.3f}'}, "
        f"(objects present) {'-' if miou is None else f'{miou:.3f}'}, with none "
        f"{onnx['miou_with_none']:.3f}, pixel accuracy {onnx['pixel_accuracy']:.3f}"
    )
    print(f"model: {report['model']}")
    return 0
