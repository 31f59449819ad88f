"""torchvision's Mask R-CNN (ResNet-50 FPN, COCO): the network built as torchvision builds it for
its COCO weights, its checkpoint file, and the graph that is exported (torch + torchvision: the
``export`` extra; never imported at run time).

Consumes the standard torchvision COCO checkpoint, ``maskrcnn_resnet50_fpn_coco-bf2d0c1e.pth``:
a ``torch.save`` d state dict of ``maskrcnn_resnet50_fpn`` with 91 classes (COCO category ids,
0 = background). Produces the network (:func:`load_checkpoint`) and
:class:`ExportableMaskRcnn`, the network without torchvision's resize and mask pasting, so that
the runtime picks the input size (``min_size``) and pastes the masks straight into the camera
frame:

- input ``image`` ``(1, 3, H, W)`` float32 RGB in [0, 1], already at network size (H, W dynamic);
  the graph normalises it and pads it to a multiple of 32 as torchvision does;
- outputs, one row per detection, best score first: ``boxes`` ``(N, 4)`` float32 x0 y0 x1 y1 in
  input pixels, ``labels`` ``(N,)`` int64 COCO category ids, ``scores`` ``(N,)`` float32,
  ``masks`` ``(N, 1, 28, 28)`` float32 mask probabilities of the detected class inside its box.

The graph keeps detections scoring above ``score_floor`` (torchvision's ``box_score_thresh``,
baked in: :class:`DetectorLimits`); the runtime's score threshold must not be lower. The export
and its parity gate are :func:`lrognav.training.export.export_maskrcnn`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch
from torch import nn

from lrognav.errors import LrognavError
from lrognav.perception.maskrcnn import NUM_CLASSES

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


class MaskRcnnExportError(LrognavError, RuntimeError):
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
    except Exception as exc:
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
