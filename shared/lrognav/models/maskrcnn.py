"""torchvision's Mask R-CNN (ResNet-50 FPN, COCO) from its checkpoint file to the ONNX graph the
``maskrcnn`` segmenter runs (torch + torchvision: the ``export`` extra; never imported at run time).

Consumes the standard torchvision COCO checkpoint, ``maskrcnn_resnet50_fpn_coco-bf2d0c1e.pth``:
a ``torch.save`` d state dict of ``maskrcnn_resnet50_fpn`` with 91 classes (COCO category ids,
0 = background). Produces an ONNX file (opset 17) whose graph is the network without
torchvision's resize and mask pasting, so that the runtime picks the input size (``min_size``)
and pastes the masks straight into the camera frame:

- input ``image`` ``(1, 3, H, W)`` float32 RGB in [0, 1], already at network size (H, W dynamic);
  the graph normalises it and pads it to a multiple of 32 as torchvision does;
- outputs, one row per detection, best score first: ``boxes`` ``(N, 4)`` float32 x0 y0 x1 y1 in
  input pixels, ``labels`` ``(N,)`` int64 COCO category ids, ``scores`` ``(N,)`` float32,
  ``masks`` ``(N, 1, 28, 28)`` float32 mask probabilities of the detected class inside its box.

The graph keeps detections scoring above ``score_floor`` (torchvision's ``box_score_thresh``,
baked in); the runtime's score threshold must not be lower. The card in the metadata
(:data:`lrognav.perception.maskrcnn.CARD_KEY`) records that floor, the checkpoint's sha256, the
versions and the measured parity. The export fails unless onnxruntime agrees with torch eager to
``tolerance`` on class scores, boxes (relative to the image) and mask probabilities, with the
same detections, for a fixed input (:func:`parity` says why each is measured as it is).
"""

from __future__ import annotations

import hashlib
import json
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from lrognav.perception.maskrcnn import (
    CARD_FORMAT,
    CARD_KEY,
    INPUT_NAME,
    MASK_SIZE_PX,
    NUM_CLASSES,
    OUTPUT_NAMES,
)

OPSET = 17  # lrognav.models.ONNX_OPSET
ARCHITECTURE = "maskrcnn_resnet50_fpn"
CHECKPOINT_NAME = "maskrcnn_resnet50_fpn_coco-bf2d0c1e.pth"
# A few keys any state dict of the architecture holds (the check before the strict load, whose
# own message lists hundreds of keys).
_PROBE_KEYS: tuple[str, ...] = (
    "backbone.body.conv1.weight",
    "backbone.fpn.inner_blocks.0.0.weight",
    "rpn.head.conv.0.0.weight",
    "roi_heads.box_predictor.cls_score.weight",
    "roi_heads.mask_predictor.mask_fcn_logits.weight",
)


class MaskRcnnExportError(RuntimeError):
    """A checkpoint that cannot be exported, or an export that disagrees with torch."""


@dataclass(frozen=True)
class DetectorLimits:
    """The detection limits the graph bakes in (torchvision's defaults but the score floor,
    which is low so that the runtime's threshold decides)."""

    score_floor: float = 0.05
    proposals: int = 1000  # rpn_post_nms_top_n_test
    detections_per_image: int = 100
    nms_iou: float = 0.5  # box_nms_thresh

    def __post_init__(self) -> None:
        if not 0.0 <= self.score_floor < 1.0:
            raise MaskRcnnExportError(f"score_floor must be in [0, 1), got {self.score_floor}")
        if self.proposals < 1 or self.detections_per_image < 1:
            raise MaskRcnnExportError("proposals and detections_per_image must be >= 1")
        if not 0.0 < self.nms_iou <= 1.0:
            raise MaskRcnnExportError(f"nms_iou must be in (0, 1], got {self.nms_iou}")


def build_network(limits: DetectorLimits | None = None) -> nn.Module:
    """torchvision's ``maskrcnn_resnet50_fpn`` for COCO (91 classes) built the way torchvision
    builds it for its COCO weights, random weights, eval mode: frozen batch norm in the backbone
    (``maskrcnn_resnet50_fpn(weights=None)`` would use trainable batch norm) with eps 0, which
    torchvision sets for this checkpoint (``overwrite_eps``)."""
    from torchvision.models.detection import MaskRCNN
    from torchvision.models.detection.backbone_utils import resnet_fpn_backbone
    from torchvision.ops.misc import FrozenBatchNorm2d

    limits = limits or DetectorLimits()
    backbone = resnet_fpn_backbone(
        backbone_name="resnet50", weights=None, norm_layer=FrozenBatchNorm2d, trainable_layers=3
    )
    model = MaskRCNN(
        backbone,
        num_classes=NUM_CLASSES,
        box_score_thresh=limits.score_floor,
        box_nms_thresh=limits.nms_iou,
        box_detections_per_img=limits.detections_per_image,
        rpn_post_nms_top_n_test=limits.proposals,
    )
    for module in model.modules():
        if isinstance(module, FrozenBatchNorm2d):
            module.eps = 0.0
    return model.eval()


def write_random_checkpoint(path: str | Path, seed: int = 0) -> Path:
    """A checkpoint file in the format of the published one (``torch.save`` of the state dict:
    the same keys, shapes and dtypes) with torchvision's random init, for tests and benchmarks."""
    path = Path(path)
    torch.manual_seed(seed)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save(build_network().state_dict(), path)
    return path


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def load_checkpoint(path: str | Path, limits: DetectorLimits | None = None) -> nn.Module:
    """The network with the weights of a torchvision COCO checkpoint file;
    :class:`MaskRcnnExportError` naming the file for a missing file, a file torch cannot read,
    or a state dict of another network or class count."""
    path = Path(path)
    fail = f"Mask R-CNN checkpoint {path}"
    if not path.is_file():
        raise MaskRcnnExportError(f"{fail}: no such file")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - pickle, zip and torch errors all mean "unreadable"
        # torch's own message runs over many lines of advice on weights_only: keep its first
        detail = (str(exc).strip().splitlines() or [""])[0][:200]
        raise MaskRcnnExportError(
            f"{fail}: not a torch checkpoint ({type(exc).__name__}: {detail})"
        ) from None
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise MaskRcnnExportError(
            f"{fail}: expected a state dict (name -> tensor, the format of {CHECKPOINT_NAME}), "
            f"got {type(state).__name__}"
        )
    missing = [k for k in _PROBE_KEYS if k not in state]
    if missing:
        raise MaskRcnnExportError(
            f"{fail}: not a {ARCHITECTURE} state dict (lacks {', '.join(missing)})"
        )
    classes = state["roi_heads.box_predictor.cls_score.weight"].shape[0]
    if classes != NUM_CLASSES:
        raise MaskRcnnExportError(
            f"{fail}: {classes} classes, expected {NUM_CLASSES} (COCO category ids; the "
            "category mapping reads COCO labels)"
        )
    model = build_network(limits)
    try:
        model.load_state_dict(state, strict=True)
    except RuntimeError as exc:  # missing / unexpected keys, size mismatches: one line each
        problems = [line.strip() for line in str(exc).splitlines()[1:] if line.strip()]
        first = problems[0] if problems else str(exc)
        first = first if len(first) <= 300 else first[:300] + " ..."
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        raise MaskRcnnExportError(
            f"{fail}: the state dict does not match {ARCHITECTURE}: {first}{more}"
        ) from None
    return model.eval()


class ExportableMaskRcnn(nn.Module):
    """torchvision's ``GeneralizedRCNN.forward`` for one image that is already at network
    size: normalise, pad to the size divisor, backbone, RPN, ROI heads; no resize, no paste."""

    def __init__(self, model: nn.Module) -> None:
        super().__init__()
        self.model = model

    def forward(self, image: torch.Tensor) -> tuple[torch.Tensor, ...]:
        from torchvision.models.detection.image_list import ImageList

        transform = self.model.transform
        x = transform.normalize(image[0])
        height, width = x.shape[-2:]
        padded = transform.batch_images([x], size_divisible=transform.size_divisible)
        images = ImageList(padded, [(height, width)])
        features = self.model.backbone(padded)
        proposals, _ = self.model.rpn(images, features)
        detections, _ = self.model.roi_heads(features, proposals, images.image_sizes)
        d = detections[0]
        return d["boxes"], d["labels"], d["scores"], d["masks"]


def example_image(height: int = 240, width: int = 320, seed: int = 0) -> torch.Tensor:
    """A fixed input for the parity check: smooth random shapes, not noise, so that the RPN's
    proposals spread like they do on a photograph."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
    image = np.zeros((3, height, width), np.float32) + rng.random((3, 1, 1), dtype=np.float32)
    for _ in range(8):
        cy, cx = rng.random(2) * (height, width)
        r = (0.1 + 0.25 * rng.random()) * min(height, width)
        blob = ((yy - cy) ** 2 + (xx - cx) ** 2) < r**2
        image[:, blob] = rng.random((3, 1), dtype=np.float32)
    return torch.from_numpy(image)[None]


def eager_outputs(module: ExportableMaskRcnn, image: torch.Tensor) -> dict[str, np.ndarray]:
    with torch.inference_mode():
        values = module(image)
    return {name: v.numpy() for name, v in zip(OUTPUT_NAMES, values, strict=True)}


def eager_masks(
    module: ExportableMaskRcnn, image: torch.Tensor, boxes: np.ndarray, labels: np.ndarray
) -> np.ndarray:
    """torch's mask probabilities (N, 1, 28, 28) for given detections (network pixels)."""
    from torchvision.models.detection.roi_heads import maskrcnn_inference

    model = module.model
    with torch.inference_mode():
        x = model.transform.normalize(image[0])
        padded = model.transform.batch_images([x], size_divisible=model.transform.size_divisible)
        features = model.backbone(padded)
        pooled = model.roi_heads.mask_roi_pool(
            features, [torch.from_numpy(boxes)], [tuple(image.shape[-2:])]
        )
        logits = model.roi_heads.mask_predictor(model.roi_heads.mask_head(pooled))
        return maskrcnn_inference(logits, [torch.from_numpy(labels)])[0].numpy()


def parity(
    module: ExportableMaskRcnn, image: torch.Tensor, onnx: dict[str, np.ndarray]
) -> dict[str, float | int | bool]:
    """How far onnxruntime's outputs ``onnx`` are from torch eager's for ``image``.

    - ``labels_equal``: the same detections in the same order;
    - ``scores_max_abs``: class probabilities (the softmax of the box head's logits);
    - ``boxes_max_abs_px`` and ``boxes_max_abs_rel`` (over the image's long side): a float32
      pixel coordinate near 1000 px resolves only ~6e-5 px, and the box regression's exp()
      amplifies the backbone's rounding, so the gate is on the relative figure;
    - ``masks_max_abs``: mask probabilities, torch's computed on onnxruntime's boxes, so that
      the number measures the mask head rather than the box difference fed through it (with
      random weights mask logits reach ~100 and a 1e-3 px box shift moves them by ~1e-3);
      ``masks_end_to_end_max_abs``: the plain difference, for the record.
    """
    eager = eager_outputs(module, image)
    out: dict[str, float | int | bool] = {"detections": int(eager["scores"].shape[0])}
    if any(eager[k].shape != onnx[k].shape for k in OUTPUT_NAMES):
        shapes = {k: (eager[k].shape, onnx[k].shape) for k in OUTPUT_NAMES}
        raise MaskRcnnExportError(f"onnxruntime and torch disagree on output shapes: {shapes}")
    out["labels_equal"] = bool(np.array_equal(eager["labels"], onnx["labels"]))

    def max_abs(a: np.ndarray, b: np.ndarray) -> float:
        return float(np.abs(a.astype(np.float64) - b).max()) if a.size else 0.0

    out["scores_max_abs"] = max_abs(eager["scores"], onnx["scores"])
    out["boxes_max_abs_px"] = max_abs(eager["boxes"], onnx["boxes"])
    out["boxes_max_abs_rel"] = out["boxes_max_abs_px"] / max(image.shape[-2:])
    masks = eager_masks(module, image, onnx["boxes"], onnx["labels"])
    out["masks_max_abs"] = max_abs(masks, onnx["masks"])
    out["masks_end_to_end_max_abs"] = max_abs(eager["masks"], onnx["masks"])
    return out


GATED: tuple[str, ...] = ("scores_max_abs", "boxes_max_abs_rel", "masks_max_abs")


def run_onnx(path: Path, image: torch.Tensor) -> dict[str, np.ndarray]:
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.intra_op_num_threads = 1
    options.log_severity_level = 3
    session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
    values = session.run(list(OUTPUT_NAMES), {INPUT_NAME: image.numpy()})
    return dict(zip(OUTPUT_NAMES, values, strict=True))


def _trace(module: ExportableMaskRcnn, image: torch.Tensor, path: Path) -> None:
    with warnings.catch_warnings():
        # The legacy (TorchScript) exporter is the one torchvision's detection models support;
        # its deprecation and tracer warnings (shape arithmetic in torchvision) are noise here.
        warnings.simplefilter("ignore")
        torch.onnx.export(
            module,
            (image,),
            str(path),
            input_names=[INPUT_NAME],
            output_names=list(OUTPUT_NAMES),
            dynamic_axes={
                INPUT_NAME: {2: "height", 3: "width"},
                **{name: {0: "detections"} for name in OUTPUT_NAMES},
            },
            opset_version=OPSET,
            dynamo=False,
        )


# The parity graph keeps every detection (score floor 0) of this many proposals: enough rows to
# compare whatever the weights (random ones score ~1/91 everywhere), few enough for a fast NMS.
PARITY_PROPOSALS = 100


def export_maskrcnn(
    checkpoint: str | Path,
    out: str | Path,
    limits: DetectorLimits | None = None,
    tolerance: float = 1e-4,
    parity_size: tuple[int, int] = (240, 320),
) -> dict[str, Any]:
    """Export ``checkpoint`` to ``out``; returns the card (with the measured ``parity``).

    The parity gate runs on a second export of the same weights with score floor 0 and
    :data:`PARITY_PROPOSALS` proposals, so that it compares many detections for any checkpoint
    (the exported graph itself may keep none of the parity image's at its floor). The exported
    graph's own agreement is recorded beside it (``parity_exported``), not gated: with random
    weights and a floor near 0 its thousands of candidates score ~1/91 each, and where two
    nearly tie the two runtimes may keep different boxes of one class.
    :class:`MaskRcnnExportError` for a bad checkpoint or a parity worse than ``tolerance``."""
    import onnx
    import torchvision

    checkpoint, out = Path(checkpoint), Path(out)
    limits = limits or DetectorLimits()
    model = load_checkpoint(checkpoint, limits)
    probe = build_network(
        DetectorLimits(
            score_floor=0.0,
            proposals=min(limits.proposals, PARITY_PROPOSALS),
            detections_per_image=limits.detections_per_image,
            nms_iou=limits.nms_iou,
        )
    )
    probe.load_state_dict(model.state_dict())
    image = example_image(*parity_size)
    out.parent.mkdir(parents=True, exist_ok=True)
    probe_path = out.with_name(out.name + ".parity.onnx")
    try:
        _trace(ExportableMaskRcnn(probe).eval(), image, probe_path)
        measured = parity(ExportableMaskRcnn(probe).eval(), image, run_onnx(probe_path, image))
    finally:
        probe_path.unlink(missing_ok=True)
    module = ExportableMaskRcnn(model).eval()
    _trace(module, image, out)
    exported = parity(module, image, run_onnx(out, image))
    worst = max(float(measured[k]) for k in GATED)
    if measured["detections"] == 0 or not measured["labels_equal"] or worst > tolerance:
        out.unlink(missing_ok=True)
        raise MaskRcnnExportError(
            f"onnxruntime disagrees with torch beyond {tolerance} ({', '.join(GATED)}) or "
            f"compared nothing: {measured}"
        )
    card = {
        "format": CARD_FORMAT,
        "architecture": ARCHITECTURE,
        "num_classes": NUM_CLASSES,
        "labels": "coco_category_id",
        "mask_size_px": MASK_SIZE_PX,
        "score_floor": limits.score_floor,
        "proposals": limits.proposals,
        "detections_per_image": limits.detections_per_image,
        "nms_iou": limits.nms_iou,
        "size_divisible": int(model.transform.size_divisible),
        "trained_min_size": int(model.transform.min_size[-1]),
        "trained_max_size": int(model.transform.max_size),
        "checkpoint": checkpoint.name,
        "checkpoint_sha256": _sha256(checkpoint),
        "torch": torch.__version__,
        "torchvision": torchvision.__version__,
        "parity": {
            "input_hw": list(parity_size),
            "tolerance": tolerance,
            "proposals": probe.rpn.post_nms_top_n(),
            **measured,
        },
        "parity_exported": exported,
    }
    graph = onnx.load(str(out))
    del graph.metadata_props[:]
    graph.metadata_props.add(key=CARD_KEY, value=json.dumps(card, sort_keys=True))
    onnx.save(graph, str(out))
    return card
