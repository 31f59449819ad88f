"""``lrognav export-segmenter``: a segmenter backend's published checkpoint to the ONNX file its
runtime backend reads. One subcommand per backend (``maskrcnn`` today).

torch and torchvision are imported inside the handlers (the ``export`` extra), so ``lrognav
--help`` works without them.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from lrognav.cli import CliError


def register(subparsers: argparse._SubParsersAction) -> None:
    export = subparsers.add_parser(
        "export-segmenter",
        help="export a segmenter checkpoint to ONNX (maskrcnn)",
        description="Export a segmenter backend's checkpoint to the ONNX file its runtime "
        "backend loads; needs torch and torchvision: pip install 'lrognav[export]'.",
    )
    backends = export.add_subparsers(dest="segmenter", metavar="BACKEND")
    maskrcnn = backends.add_parser(
        "maskrcnn",
        help="torchvision's COCO Mask R-CNN (R50-FPN) checkpoint to ONNX",
        description="Export torchvision's COCO Mask R-CNN checkpoint (the state-dict file "
        "maskrcnn_resnet50_fpn_coco-bf2d0c1e.pth) to ONNX (opset 17) for the maskrcnn segmenter "
        "(LROGNAV_PERCEPTION_MASKRCNN_MODEL_PATH); fails unless onnxruntime agrees with torch "
        "to --tolerance on a fixed image.",
    )
    maskrcnn.add_argument("--checkpoint", type=Path, required=True, metavar="FILE.pth")
    maskrcnn.add_argument("--out", type=Path, required=True, metavar="MODEL.onnx")
    maskrcnn.add_argument(
        "--score-floor",
        type=float,
        default=0.05,
        help="the graph drops detections scoring below this (torchvision's default 0.05); the "
        "runtime's maskrcnn_score_threshold must not be lower",
    )
    maskrcnn.add_argument(
        "--proposals", type=int, default=1000, help="RPN proposals kept after NMS (1000)"
    )
    maskrcnn.add_argument(
        "--detections", type=int, default=100, help="detections per image at most (100)"
    )
    maskrcnn.add_argument(
        "--tolerance", type=float, default=1e-4, help="max abs difference allowed (1e-4)"
    )
    maskrcnn.set_defaults(func=_export_maskrcnn)
    export.set_defaults(func=lambda _args: export.print_help() or 2)


def _export_maskrcnn(args: argparse.Namespace) -> int:
    try:
        import torch  # noqa: F401
        import torchvision  # noqa: F401
    except ImportError as exc:
        raise CliError(
            f"export needs torch and torchvision ({exc.name} is missing): "
            "pip install 'lrognav[export]'"
        ) from None
    from lrognav.models.maskrcnn import DetectorLimits, MaskRcnnExportError
    from lrognav.training.export import export_maskrcnn

    try:
        limits = DetectorLimits(
            score_floor=args.score_floor,
            proposals=args.proposals,
            detections_per_image=args.detections,
        )
        card = export_maskrcnn(args.checkpoint, args.out, limits, tolerance=args.tolerance)
    except MaskRcnnExportError as exc:
        raise CliError(str(exc)) from None
    print(f"wrote {args.out}")
    print("parity (onnxruntime vs torch): " + json.dumps(card["parity"], sort_keys=True))
    return 0
