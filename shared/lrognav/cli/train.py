"""``lrognav train`` and ``lrognav export``: train the goal predictor, export it to ONNX.

- ``train``: Adam with step decay on a training cache (``lrognav dataset cache``), validation,
  checkpoints, CSV log and loss curves in ``--out RUN_DIR``; a rerun resumes ``RUN_DIR/last.pt``.
  ``torchrun --nproc-per-node N -m lrognav train ...`` trains with DDP.
- ``export``: a checkpoint to ONNX with its model card (metadata and a Markdown sidecar), the
  embedding tables beside it, and a torch/onnxruntime parity check on real samples.

torch is imported inside the handlers, so ``lrognav --help`` works without it.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

from lrognav.cli import CliError


def register(subparsers: argparse._SubParsersAction) -> None:
    train = subparsers.add_parser(
        "train",
        help="train the goal predictor on a training cache (resumable)",
        description="Train the goal predictor (Adam, lr x0.1 at 1/3 and 2/3 of the steps) on a "
        "training cache; validation, checkpoints (last.pt, best.pt), train_log.csv, "
        "loss_curves.png and run.json in --out. Rerunning the same command resumes last.pt.",
    )
    train.add_argument(
        "--config", required=True, help="model config: tiny, base, poni or lrog-unet"
    )
    train.add_argument(
        "--ablation",
        default=None,
        metavar="NAME",
        help="a paper ablation of the config (lrognav.models.config.ABLATIONS): decoders-o, "
        "decoders-oa, decoders-oar; O2R prompts o2r-pos, o2r-neg (caches from `lrognav dataset "
        "cache --o2r-labels positive|negative`), o2r-posneg (pos - neg, the default); "
        "o2r-clamped (pos - neg clamped >= 0; once named o2r-positive); tokens-*, pe-*",
    )
    train.add_argument(
        "--data", type=Path, required=True, metavar="CACHE_DIR", help="training cache"
    )
    train.add_argument(
        "--val-data", type=Path, default=None, metavar="CACHE_DIR", help="validation cache"
    )
    train.add_argument("--out", type=Path, required=True, metavar="RUN_DIR", help="run folder")
    length = train.add_mutually_exclusive_group()
    length.add_argument("--steps", type=int, default=None, metavar="N", help="optimiser steps")
    length.add_argument(
        "--epochs", type=int, default=None, metavar="E", help="epochs (default 30, the paper's)"
    )
    train.add_argument("--batch-size", type=int, default=16, metavar="B", help="per process")
    train.add_argument("--lr", type=float, default=1e-3, help="initial learning rate (1e-3)")
    train.add_argument("--seed", type=int, default=0, metavar="S", help="default 0")
    train.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    train.add_argument("--threads", type=int, default=None, metavar="T", help="torch CPU threads")
    train.add_argument("--amp", action="store_true", help="mixed precision (CUDA only)")
    train.add_argument("--val-every", type=int, default=1000, metavar="N", help="steps (1000)")
    train.add_argument(
        "--val-samples", type=int, default=256, metavar="N", help="validation examples (256)"
    )
    train.add_argument("--ckpt-every", type=int, default=1000, metavar="N", help="steps (1000)")
    train.add_argument("--log-every", type=int, default=50, metavar="N", help="CSV row every N")
    train.add_argument(
        "--max-minutes", type=float, default=None, metavar="M", help="stop (checkpointed) after M"
    )
    train.add_argument(
        "--num-workers", type=int, default=0, metavar="K", help="data-loader workers (0)"
    )
    train.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a model-config field (JSON value), e.g. --set tokens=false",
    )
    train.add_argument(
        "--text-embeddings",
        type=Path,
        default=None,
        metavar="NPZ",
        help="frozen CLIP text features (rooms (20, D), objects (15, D)) for configs with "
        "embedding_table clip",
    )
    train.add_argument(
        "--init",
        type=Path,
        default=None,
        metavar="CKPT",
        help="start from this checkpoint's weights (same network; fresh optimizer and schedule)",
    )
    train.add_argument(
        "--room-confusion",
        type=Path,
        default=None,
        metavar="FILE.json",
        help="draw the room beliefs from a room classifier's measured confusion (`lrognav "
        "eval-rooms --json`) instead of the default 0.7-accuracy model",
    )
    train.add_argument("--no-progress", action="store_true", help="no progress bar")
    train.set_defaults(func=_train)

    export = subparsers.add_parser(
        "export",
        help="export a checkpoint to ONNX with its model card",
        description="Export a training checkpoint to ONNX (opset 17, dynamic batch) with the "
        "model card in its metadata, MODEL.embeddings.npz and MODEL.md beside it; fails unless "
        "onnxruntime agrees with torch to 1e-4 on real samples.",
    )
    export.add_argument("checkpoint", type=Path, metavar="CKPT")
    export.add_argument("--out", type=Path, required=True, metavar="MODEL.onnx")
    export.add_argument(
        "--val-data",
        type=Path,
        default=None,
        metavar="CACHE_DIR",
        help="cache for the parity samples (default: the run's validation, else training cache)",
    )
    export.add_argument("--parity-samples", type=int, default=8, metavar="N", help="default 8")
    export.add_argument(
        "--tolerance", type=float, default=1e-4, help="max abs difference allowed (1e-4)"
    )
    export.set_defaults(func=_export)


def _overrides(items: list[str]) -> dict:
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise CliError(f"--set wants KEY=VALUE, got {item!r}")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
    return out


def _train(args: argparse.Namespace) -> int:
    try:
        import torch  # noqa: F401
    except ImportError:
        raise CliError("training needs torch: pip install 'lrognav[train]'") from None
    from lrognav.training.trainer import TrainError, TrainOptions, dist_from_env, train

    opts = TrainOptions(
        config=args.config,
        ablation=args.ablation,
        data=args.data,
        val_data=args.val_data,
        out=args.out,
        steps=args.steps,
        epochs=args.epochs,
        batch_size=args.batch_size,
        lr=args.lr,
        seed=args.seed,
        device=args.device,
        threads=args.threads,
        amp=args.amp,
        val_every=args.val_every,
        val_samples=args.val_samples,
        ckpt_every=args.ckpt_every,
        log_every=args.log_every,
        max_minutes=args.max_minutes,
        num_workers=args.num_workers,
        text_embeddings=args.text_embeddings,
        init=args.init,
        room_confusion=args.room_confusion,
        progress=not args.no_progress,
        overrides=_overrides(args.set),
    )
    try:
        info = train(opts, dist=dist_from_env(dict(os.environ)))
    except TrainError as exc:
        raise CliError(str(exc)) from None
    if info.get("signal"):
        return 128 + int(info["signal"])  # stopped by SIGTERM / SIGINT, checkpoint written
    return 0 if info["status"] == "finished" or info["status"].startswith("stopped") else 1


def _export(args: argparse.Namespace) -> int:
    try:
        import torch  # noqa: F401
    except ImportError:
        raise CliError("export needs torch: pip install 'lrognav[train]'") from None
    from lrognav.training.export import ExportError, export_checkpoint

    try:
        export_checkpoint(
            args.checkpoint,
            args.out,
            val_data=args.val_data,
            parity_samples=args.parity_samples,
            tolerance=args.tolerance,
        )
    except ExportError as exc:
        raise CliError(str(exc)) from None
    return 0
