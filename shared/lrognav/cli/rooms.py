"""Room-classifier subcommands: ``room-frames``, ``train-rooms``, ``eval-rooms``,
``fit-rooms-objects``, ``export-clip-rooms``.

- ``room-frames``: render labelled frames (the room under the view centre) of houses to one
  ``.npz`` (:mod:`lrognav.learning.rooms_frames`);
- ``train-rooms``: train the ``trained`` classifier on such frames, export it to ONNX with its
  card, score it on development frames (:mod:`lrognav.training.rooms`; torch);
- ``eval-rooms``: top-1 / top-3 and the confusion matrix of any rooms backend on frames;
- ``fit-rooms-objects``: the ``cooccurrence`` backend's statistics (Matterport3D counts, fitted on
  training frames; :mod:`lrognav.perception.rooms_objects`);
- ``export-clip-rooms``: an open_clip checkpoint to the ``clip`` room model (torch + open_clip).

Heavy imports (mujoco, torch, open_clip) stay inside the handlers.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
from pathlib import Path

from lrognav import stages
from lrognav.cli import CliError, frame_size, key_values
from lrognav.stages import StageKind


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "room-frames",
        help="render labelled room frames (the room under the view centre) of houses",
        description="Render frames from random navigable cells and headings of each house, "
        "labelled with the room under the camera's view centre, to one .npz for train-rooms "
        "and eval-rooms. Houses: procedural:SEED, procedural:A-B, gibson:NAME, gibson-training "
        "(the 20 training floors), gibson-development (the 5 development floors).",
    )
    p.add_argument("--houses", nargs="+", required=True, metavar="SPEC")
    p.add_argument("--frames-per-house", type=int, default=200, metavar="N")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--size", default="160x120", help="camera WxH (default 160x120)")
    p.add_argument(
        "--render-option",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a keyword argument of the renderer (JSON value or plain string), e.g. "
        "appearance=random where the renderer has it; repeatable",
    )
    p.add_argument(
        "--with-labels",
        action="store_true",
        help="keep each frame's depth and ground-truth object labels too (what the objects "
        "backend reads: its gt segmenter the labels, rednet the RGB-D); same frames, same seed",
    )
    p.add_argument("--data-dir", type=Path, default=None, help="research data (gibson houses)")
    p.add_argument("--out", type=Path, required=True, metavar="FILE.npz")
    p.set_defaults(func=cmd_room_frames)

    p = sub.add_parser(
        "train-rooms",
        help="train the `trained` room classifier on room frames, export it to ONNX",
        description="Train RoomNet on --train frames for a fixed number of steps (CPU), export "
        "MODEL.onnx with its card (parity with torch checked to 1e-4), score it on --dev frames "
        "and write MODEL.md (data, steps, losses, evaluation, sha256).",
    )
    p.add_argument("--train", type=Path, required=True, metavar="FRAMES.npz")
    p.add_argument("--dev", type=Path, default=None, metavar="FRAMES.npz", help="scored at the end")
    p.add_argument("--out", type=Path, required=True, metavar="MODEL.onnx")
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--batch-size", type=int, default=64)
    p.add_argument("--lr", type=float, default=3e-3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--input-size", default="80x60", help="network input WxH (default 80x60)")
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1)")
    p.set_defaults(func=cmd_train_rooms)

    p = sub.add_parser(
        "eval-rooms",
        help="top-1 / top-3 and the confusion matrix of a rooms backend on room frames",
    )
    p.add_argument("--frames", type=Path, required=True, metavar="FRAMES.npz")
    p.add_argument(
        "--rooms",
        default="trained",
        choices=stages.backend_names(StageKind.ROOMS),
        help="; ".join(f"{b.name}: {b.help}" for b in stages.backends(StageKind.ROOMS)),
    )
    p.add_argument("--rooms-model", default="", metavar="MODEL.onnx", help="trained/clip model")
    p.add_argument(
        "--truth",
        choices=("view", "agent"),
        default="view",
        help="gt only: feed it the view-centre room (the confusion model alone) or the room of "
        "the camera's own cell (what the simulator gives it)",
    )
    p.add_argument(
        "--rooms-set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="another setting of the rooms backend, e.g. confusion_accuracy=0.7, similarity=dot",
    )
    p.add_argument("--json", type=Path, default=None, help="also write the scores as JSON")
    p.set_defaults(func=cmd_eval_rooms)

    p = sub.add_parser(
        "fit-rooms-objects",
        help="the cooccurrence rooms backend's statistics: Matterport3D counts, fitted on frames",
        description="Write the room-objects statistics of the `cooccurrence` rooms backend: mean "
        "instances of each object class per room from the Matterport3D co-occurrence counts "
        "(DATA_DIR/mp3d_cooccurrence), the room prior from --train frames, and the visibility, "
        "evidence weight and pixel threshold that give the best top-1 on --train frames (made "
        "with `lrognav room-frames --with-labels`; their ground-truth labels). Frames of the "
        "development floors are refused.",
    )
    p.add_argument("--train", type=Path, required=True, metavar="FRAMES.npz")
    p.add_argument(
        "--segmenter",
        default="gt",
        choices=stages.backend_names(StageKind.SEGMENTER),
        help="fit the parameters for this segmenter's labels (gt: the frames' own labels); "
        "an existing --out file keeps the other segmenters' parameters",
    )
    p.add_argument("--segmenter-model", default="", metavar="MODEL.onnx", help="rednet/maskrcnn")
    p.add_argument(
        "--segmenter-min-score",
        type=float,
        default=stages.ObjectRoomSettings.segmenter_min_score,
        help="rednet: a pixel below this top probability is none (the backend's default)",
    )
    p.add_argument("--data-dir", type=Path, default=None, help="research data (mp3d_cooccurrence)")
    p.add_argument("--out", type=Path, required=True, metavar="ROOMS_OBJECTS.json")
    p.set_defaults(func=cmd_fit_rooms_objects)

    p = sub.add_parser(
        "export-clip-rooms",
        help="an open_clip checkpoint to the `clip` room model (ONNX + prompt features)",
        description="Export the image encoder of a local open_clip checkpoint to ONNX and "
        "precompute the text features of the 19 room prompts 'a photo of a {room}' beside it "
        "(MODEL.text.npz). Needs torch, torchvision and open_clip_torch (pip install "
        '"lrognav[export]").',
    )
    p.add_argument("checkpoint", type=Path, help="open_clip checkpoint (.pt, .bin, .safetensors)")
    p.add_argument("--model-name", default="ViT-B-32", help="open_clip model name (ViT-B-32)")
    p.add_argument(
        "--model-config", type=Path, default=None, help="register this open_clip config JSON first"
    )
    p.add_argument("--out", type=Path, required=True, metavar="MODEL.onnx")
    p.set_defaults(func=cmd_export_clip)


def cmd_room_frames(args: argparse.Namespace) -> int:
    from lrognav.learning.dataset import DatasetBuildError, HousePaths, expand_house_specs
    from lrognav.learning.rooms_frames import RoomFrameSettings, render_frames
    from lrognav.world.procedural import GenerationError
    from lrognav.world.sources import HouseSpecError, load_house

    os.environ.setdefault("MUJOCO_GL", "egl")
    width, height = frame_size(args.size)
    if args.frames_per_house < 1:
        raise CliError("--frames-per-house must be >= 1")
    from lrognav.cli.house_args import data_dir_from_args

    data_dir = data_dir_from_args(args)
    try:
        specs = expand_house_specs(args.houses, HousePaths(data_dir=data_dir))
    except DatasetBuildError as exc:
        raise CliError(str(exc)) from None

    def houses():
        for spec in specs:
            try:
                yield load_house(spec, data_dir=data_dir)
            except (HouseSpecError, GenerationError) as exc:
                raise CliError(str(exc)) from None

    settings = RoomFrameSettings(
        width=width,
        height=height,
        renderer_options=tuple(key_values(args.render_option, "--render-option")),
        with_labels=args.with_labels,
    )

    def progress(name: str, n: int) -> None:
        print(f"{name}: {n} frames", file=sys.stderr)

    try:
        frames = render_frames(
            houses(), args.frames_per_house, args.seed, settings, progress=progress
        )
    except TypeError as exc:  # a render option the renderer does not take
        raise CliError(f"--render-option: {exc}") from None
    command = "lrognav room-frames " + " ".join(sys.argv[2:])
    frames = dataclasses.replace(frames, meta={**frames.meta, "command": command})
    args.out.parent.mkdir(parents=True, exist_ok=True)
    frames.save(args.out)
    counts = frames.counts()
    from lrognav.categories import GIBSON_ROOMS

    print(
        f"wrote {args.out}: {len(frames)} frames from {len(specs)} houses; per room: "
        + ", ".join(f"{GIBSON_ROOMS[i]} {c}" for i, c in enumerate(counts) if c)
    )
    return 0


def _houses_summary(names: list[str]) -> list[str]:
    gibson = [n for n in names if not n.startswith("procedural")]
    procedural = [n for n in names if n.startswith("procedural")]
    out = []
    if gibson:
        out.append(f"{len(gibson)} Gibson floors: {' '.join(gibson)}")
    if procedural:
        out.append(f"{len(procedural)} procedural houses ({procedural[0]} .. {procedural[-1]})")
    return out


def cmd_train_rooms(args: argparse.Namespace) -> int:
    import torch

    from lrognav.learning.rooms_frames import RoomFrames, RoomFramesError
    from lrognav.training import rooms as tr
    from lrognav.training.export import export_room_net

    torch.set_num_threads(max(1, args.threads))
    w, h = frame_size(args.input_size, "--input-size")
    try:
        train_frames = RoomFrames.load(args.train)
        dev_frames = RoomFrames.load(args.dev) if args.dev else None
        config = tr.RoomTrainConfig(
            height=h,
            width=w,
            steps=args.steps,
            batch_size=args.batch_size,
            lr=args.lr,
            seed=args.seed,
        )
    except (RoomFramesError, ValueError) as exc:
        raise CliError(str(exc)) from None
    if dev_frames is not None:
        overlap = set(map(str, train_frames.house)) & set(map(str, dev_frames.house))
        if overlap:
            raise CliError(f"--train and --dev share houses: {', '.join(sorted(overlap))}")
    try:
        result = tr.train(train_frames, config, log=lambda s: print(s, file=sys.stderr))
    except tr.TrainRoomsError as exc:
        raise CliError(str(exc)) from None
    names = list(dict.fromkeys(map(str, train_frames.house)))
    record = {
        "command": "lrognav train-rooms " + " ".join(sys.argv[2:]) if len(sys.argv) > 2 else "",
        "train_frames": len(train_frames),
        "train_houses": names,
        "train_houses_summary": _houses_summary(names),
        "frames_meta": dict(train_frames.meta),
        "renderer_options": dict(train_frames.meta.get("renderer_options", {})),
        "losses": result.losses,
        "train_top1": result.train_accuracy,
        "train_wall_s": result.wall_s,
        "device": f"CPU, {torch.get_num_threads()} torch thread(s)",
        "caveat": "",
    }
    parity_source = dev_frames if dev_frames is not None and len(dev_frames) else train_frames
    try:
        card = export_room_net(result, args.out, parity_source, record)
    except tr.TrainRoomsError as exc:
        raise CliError(str(exc)) from None
    md, evaluation_md = tr.finish_card(args.out, card, dev_frames, result.losses)
    print(evaluation_md)
    print(f"wrote {args.out} (parity {card['parity_max_abs']:.2e}) and {md}")
    return 0


def cmd_eval_rooms(args: argparse.Namespace) -> int:
    from lrognav.inference.onnx_model import ModelLoadError
    from lrognav.learning.rooms_eval import score_backend
    from lrognav.learning.rooms_frames import RoomFrames, RoomFramesError

    try:
        frames = RoomFrames.load(args.frames)
    except RoomFramesError as exc:
        raise CliError(str(exc)) from None
    settings = dict(tuple(key_values(args.rooms_set, "--rooms-set")))
    if args.rooms_model:
        settings["model_path"] = args.rooms_model
    try:
        classifier = stages.build(StageKind.ROOMS, args.rooms, settings)
    except (ModelLoadError, ImportError, ValueError, TypeError) as exc:
        raise CliError(str(exc)) from None
    # --truth matters only to a backend that reads the simulator's true room
    reads_truth = stages.backend(StageKind.ROOMS, args.rooms).inputs == ("sim/semantic",)
    if getattr(classifier, "input_topic", None) and frames.labels is None:
        raise CliError(
            f"{args.frames} has no depth or labels, which the {args.rooms} backend reads: make "
            "it with `lrognav room-frames --with-labels`"
        )
    name = f"{args.rooms} (truth: {args.truth})" if reads_truth else args.rooms
    scores = score_backend(name, classifier, frames, truth=args.truth if reads_truth else "view")
    print(scores.markdown())
    if args.json:
        args.json.write_text(json.dumps(scores.to_dict(), indent=1))
        print(f"wrote {args.json}")
    return 0


def cmd_fit_rooms_objects(args: argparse.Namespace) -> int:
    import numpy as np

    from lrognav.cli.house_args import data_dir_from_args
    from lrognav.inference.onnx_model import ModelLoadError
    from lrognav.learning.rooms_frames import RoomFrames, RoomFramesError
    from lrognav.perception import rooms_objects as ro
    from lrognav.world.gibson import DEVELOPMENT_FLOORS

    data_dir = data_dir_from_args(args)
    if data_dir is None:
        raise CliError("fit-rooms-objects needs --data-dir or $LROGNAV_DATA_DIR")
    try:
        frames = RoomFrames.load(args.train)
    except RoomFramesError as exc:
        raise CliError(str(exc)) from None
    if frames.labels is None or frames.depth_m is None:
        raise CliError(
            f"{args.train} has no labels: make it with `lrognav room-frames --with-labels`"
        )
    houses = sorted(set(map(str, frames.house)))
    dev = sorted(set(houses) & set(DEVELOPMENT_FLOORS))
    if dev:
        raise CliError(f"--train holds development floors ({', '.join(dev)}): fit on training ones")
    previous: dict = {}
    if args.out.is_file():
        try:
            previous = dict(ro.RoomObjectModel.read(args.out).get("params") or {})
        except ro.RoomObjectsError as exc:
            raise CliError(f"{exc} (remove it to start a new file)") from None
    try:
        rate, provenance = ro.mp3d_rates(data_dir)
        settings = stages.check_settings(
            StageKind.ROOMS,
            "cooccurrence",
            [
                ("segmenter", args.segmenter),
                ("segmenter_model_path", args.segmenter_model),
                ("segmenter_min_score", args.segmenter_min_score),
            ],
        )
        segmenter = ro.build_segmenter(settings)
    except (ro.RoomObjectsError, ModelLoadError, ImportError, ValueError) as exc:
        raise CliError(str(exc)) from None
    frame_args = frames.frame_args()
    labels = np.stack(
        [segmenter.segment(stages.Frame(seq=i, **frame_args(i))) for i in range(len(frames))]
    )
    provenance = {
        **provenance,
        "fit_frames": len(frames),
        "fit_houses": houses,
        "fit_frames_meta": dict(frames.meta),
        "prior": "share of each room among the fit frames, plus one frame each",
    }
    model, grid = ro.fit(rate, provenance, frames.room, labels)
    best = max(g["top1"] for g in grid)
    command = "lrognav fit-rooms-objects " + " ".join(sys.argv[2:]) if len(sys.argv) > 2 else ""
    params = {
        **previous,
        args.segmenter: {
            **model.params(),
            "fit_top1": round(best, 4),
            "segmenter_model": args.segmenter_model,
            "segmenter_min_score": args.segmenter_min_score,
            "command": command,
        },
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(model.to_dict(params), indent=1) + "\n")
    print(
        f"wrote {args.out} ({args.segmenter}): visibility {model.visibility}, evidence_weight "
        f"{model.evidence_weight}, min_fraction {model.min_fraction}: top-1 {best:.3f} on "
        f"{len(frames)} frames of {len(houses)} houses"
    )
    return 0


def cmd_export_clip(args: argparse.Namespace) -> int:
    try:
        import open_clip  # noqa: F401 - fail here, with the extra to install, not mid-export
        import torchvision  # noqa: F401

        from lrognav.models.clip import ClipExportError
        from lrognav.training.export import export_clip
    except ImportError as exc:
        raise CliError(
            f"export-clip-rooms needs torch, torchvision and open_clip_torch ({exc}); "
            'pip install "lrognav[export]"'
        ) from None
    os.environ.setdefault("HF_HUB_OFFLINE", "1")  # a local file only: never wait on a download
    try:
        card = export_clip(args.checkpoint, args.out, args.model_name, args.model_config)
    except ClipExportError as exc:
        raise CliError(str(exc)) from None
    print(
        f"wrote {args.out} and {Path(args.out).with_suffix('.text.npz')} ({card['model_name']}, "
        f"D={card['embed_dim']}, parity {card['parity_max_abs']:.2e})"
    )
    return 0
