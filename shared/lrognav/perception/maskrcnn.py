"""The ``maskrcnn`` segmenter: torchvision's COCO Mask R-CNN, exported, run in onnxruntime.

Consumes an RGB frame (H, W, 3) uint8 and an ONNX file written by ``lrognav export-segmenter
maskrcnn`` (:mod:`lrognav.models.maskrcnn`; its card in metadata key :data:`CARD_KEY`);
produces the frame's label image (H, W) uint8 in the :mod:`lrognav.categories` convention
(0 = none, Gibson object k -> k + 1).

Per frame: the frame is resized so that its short side is ``min_size`` (its long side at most
``max_size``: torchvision's rule; the COCO checkpoint was trained at 800), the network returns
detections in network pixels with 28 x 28 mask probabilities, and each detection scoring above
``score_threshold`` whose COCO class is one of SemExp's 15 (``COCO_CATEGORY_ID_TO_GIBSON``) has
its mask pasted into the frame the way torchvision pastes it (box grown by one mask cell,
bilinear), kept where the probability is at least ``mask_threshold``. Where instances overlap
the higher score wins (SemExp lets the higher category index win; a score is the better
arbiter). Classes outside the 15 label nothing, as in SemExp.

Imports onnxruntime (through :func:`lrognav.inference.onnx_model.open_session`) and OpenCV, never torch.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from lrognav.categories import COCO_CATEGORY_ID_TO_GIBSON, LABEL_NONE, LABEL_OFFSET
from lrognav.inference.onnx_model import MODEL_CARD_KEY, ModelLoadError, ModelRunError, open_session
from lrognav.stages import Frame, MaskRcnnSettings

CARD_KEY = MODEL_CARD_KEY
CARD_FORMAT = "lrognav.maskrcnn/1"
INPUT_NAME = "image"
OUTPUT_NAMES: tuple[str, ...] = ("boxes", "labels", "scores", "masks")
OUTPUT_RANKS: dict[str, int] = {"boxes": 2, "labels": 1, "scores": 1, "masks": 4}
NUM_CLASSES = 91  # COCO category ids 1..90 and background 0, torchvision's label space
MASK_SIZE_PX = 28
ROLE = "maskrcnn segmenter model"

# COCO category id -> our label value; 0 for the classes SemExp ignores.
_LABEL_OF_COCO_ID = np.zeros(NUM_CLASSES, np.uint8)
for _coco_id, _gibson in COCO_CATEGORY_ID_TO_GIBSON.items():
    _LABEL_OF_COCO_ID[_coco_id] = _gibson + LABEL_OFFSET


def network_size(height: int, width: int, min_size: int, max_size: int) -> tuple[int, int]:
    """The (height, width) torchvision resizes a ``height`` x ``width`` image to: the short side
    to ``min_size`` unless the long side would pass ``max_size``; floor, as its interpolate."""
    scale = min(min_size / min(height, width), max_size / max(height, width))
    return max(1, math.floor(height * scale)), max(1, math.floor(width * scale))


def paste_mask(mask: np.ndarray, box: np.ndarray, height: int, width: int) -> np.ndarray:
    """One ``(M, M)`` mask probability map in an ``height`` x ``width`` image, inside ``box``
    (x0, y0, x1, y1 in that image's pixels), zero outside: torchvision's ``paste_masks_in_image``
    geometry (the mask padded by one zero cell and its box grown to match, integer box corners,
    bilinear resize with half-pixel centres)."""
    import cv2

    m = mask.shape[0]
    padded = np.zeros((m + 2, m + 2), np.float32)
    padded[1:-1, 1:-1] = mask
    scale = (m + 2) / m
    cx, cy = (box[0] + box[2]) * 0.5, (box[1] + box[3]) * 0.5
    half_w, half_h = (box[2] - box[0]) * 0.5 * scale, (box[3] - box[1]) * 0.5 * scale
    # torchvision truncates the grown box toward zero (a cast to int64)
    x0, x1 = int(np.float32(cx - half_w)), int(np.float32(cx + half_w))
    y0, y1 = int(np.float32(cy - half_h)), int(np.float32(cy + half_h))
    w, h = max(x1 - x0 + 1, 1), max(y1 - y0 + 1, 1)
    resized = cv2.resize(padded, (w, h), interpolation=cv2.INTER_LINEAR)
    out = np.zeros((height, width), np.float32)
    ix0, ix1 = max(x0, 0), min(x1 + 1, width)
    iy0, iy1 = max(y0, 0), min(y1 + 1, height)
    if ix1 > ix0 and iy1 > iy0:
        out[iy0:iy1, ix0:ix1] = resized[iy0 - y0 : iy1 - y0, ix0 - x0 : ix1 - x0]
    return out


@dataclass(frozen=True)
class Detections:
    """The network's detections for one frame, best first: ``boxes_px`` (N, 4) x0 y0 x1 y1 in
    frame pixels, ``coco_ids`` (N,) COCO category ids, ``scores`` (N,), ``masks`` (N, M, M)
    mask probabilities inside each box."""

    boxes_px: np.ndarray
    coco_ids: np.ndarray
    scores: np.ndarray
    masks: np.ndarray


def _check_card(path: Path, meta: dict[str, str]) -> dict[str, Any]:
    def fail(problem: str) -> ModelLoadError:
        return ModelLoadError(f"{ROLE} {path}: {problem}")

    if CARD_KEY not in meta:
        raise fail(
            f"no model card (metadata key {CARD_KEY!r}); export one with "
            "`lrognav export-segmenter maskrcnn --checkpoint FILE --out MODEL.onnx`"
        )
    try:
        card = json.loads(meta[CARD_KEY])
    except json.JSONDecodeError as exc:
        raise fail(f"the model card is not JSON ({exc})") from None
    if not isinstance(card, dict) or card.get("format") != CARD_FORMAT:
        got = card.get("format") if isinstance(card, dict) else type(card).__name__
        raise fail(f"model card format {got!r} is not {CARD_FORMAT!r} (not a Mask R-CNN export)")
    for key, want in (("num_classes", NUM_CLASSES), ("labels", "coco_category_id")):
        if card.get(key) != want:
            raise fail(f"model card {key} is {card.get(key)!r}, expected {want!r}")
    floor = card.get("score_floor")
    if not isinstance(floor, int | float) or not 0.0 <= floor < 1.0:
        raise fail(f"model card score_floor {floor!r} is not a number in [0, 1)")
    return card


def _check_graph(path: Path, session: Any) -> None:
    def fail(problem: str) -> ModelLoadError:
        return ModelLoadError(f"{ROLE} {path}: {problem}")

    inputs = session.get_inputs()
    if [i.name for i in inputs] != [INPUT_NAME] or len(inputs[0].shape) != 4:
        got = [(i.name, i.shape) for i in inputs]
        raise fail(f"inputs {got}, expected one {INPUT_NAME!r} (1, 3, H, W)")
    if "float" not in inputs[0].type or "16" in inputs[0].type:
        raise fail(f"input {INPUT_NAME!r} is {inputs[0].type}, expected float32")
    outputs = {o.name: o for o in session.get_outputs()}
    if set(outputs) != set(OUTPUT_NAMES):
        raise fail(f"outputs {sorted(outputs)}, expected {list(OUTPUT_NAMES)}")
    for name, rank in OUTPUT_RANKS.items():
        if len(outputs[name].shape) != rank:
            raise fail(f"output {name!r} has rank {len(outputs[name].shape)}, expected {rank}")


class MaskRcnnModel:
    """A loaded Mask R-CNN export (build it with :meth:`load`)."""

    def __init__(self, path: Path, session: Any, card: dict[str, Any]) -> None:
        self.path = path
        self.session = session
        self.card = card
        self.score_floor = float(card["score_floor"])
        self.providers: tuple[str, ...] = tuple(session.get_providers())

    @classmethod
    def load(cls, path: str | Path, device: str = "cpu", threads: int = 1) -> MaskRcnnModel:
        """:class:`ModelLoadError` naming the file for anything that makes it unusable."""
        path = Path(path)
        session, _ = open_session(path, device, threads, what=ROLE)
        card = _check_card(path, dict(session.get_modelmeta().custom_metadata_map))
        _check_graph(path, session)
        return cls(path, session, card)

    def run(self, image: np.ndarray) -> dict[str, np.ndarray]:
        """The raw outputs for ``image`` (1, 3, h, w) float32 in [0, 1] at network size;
        :class:`ModelRunError` if onnxruntime fails or the outputs do not fit together."""
        try:
            values = self.session.run(list(OUTPUT_NAMES), {INPUT_NAME: image})
        except Exception as exc:
            raise ModelRunError(f"{self.path}: run failed ({type(exc).__name__}: {exc})") from exc
        out = dict(zip(OUTPUT_NAMES, (np.asarray(v) for v in values), strict=True))
        n = out["scores"].shape[0]
        shapes_ok = (
            out["boxes"].shape == (n, 4)
            and out["labels"].shape == (n,)
            and out["masks"].ndim == 4
            and out["masks"].shape[:2] == (n, 1)
            and out["masks"].shape[2] == out["masks"].shape[3]
        )
        if not shapes_ok:
            shapes = {k: v.shape for k, v in out.items()}
            raise ModelRunError(f"{self.path}: outputs do not fit together: {shapes}")
        return out

    def __repr__(self) -> str:
        return f"MaskRcnnModel({str(self.path)!r}, providers={self.providers})"


class MaskRcnnSegmenter:
    """The ``maskrcnn`` segmenter backend (see the module docstring)."""

    def __init__(
        self,
        model: MaskRcnnModel,
        score_threshold: float = 0.9,
        mask_threshold: float = 0.5,
        min_size: int = 800,
        max_size: int = 1333,
    ) -> None:
        if score_threshold < model.score_floor:
            raise ModelLoadError(
                f"{ROLE} {model.path}: score threshold {score_threshold} is below the graph's "
                f"score floor {model.score_floor} (it never returns detections scoring less); "
                "re-export with a lower --score-floor"
            )
        self.model = model
        self.score_threshold = score_threshold
        self.mask_threshold = mask_threshold
        self.min_size = min_size
        self.max_size = max_size

    def reset(self, episode_seed: int = 0) -> None:
        """Nothing to reset: the network is deterministic."""

    def detect(self, rgb: np.ndarray) -> Detections:
        """All the graph's detections for ``rgb`` (H, W, 3) uint8, boxes in frame pixels."""
        import cv2

        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise ValueError(f"rgb must be an HxWx3 uint8 image, got {rgb.dtype} {rgb.shape}")
        height, width = rgb.shape[:2]
        net_h, net_w = network_size(height, width, self.min_size, self.max_size)
        if (net_h, net_w) != (height, width):
            rgb = cv2.resize(rgb, (net_w, net_h), interpolation=cv2.INTER_LINEAR)
        image = (rgb.astype(np.float32) * np.float32(1 / 255)).transpose(2, 0, 1)[None]
        out = self.model.run(np.ascontiguousarray(image))
        ratio = np.array([width / net_w, height / net_h] * 2, np.float32)
        return Detections(
            boxes_px=out["boxes"].astype(np.float32) * ratio,
            coco_ids=out["labels"].astype(np.int64),
            scores=out["scores"].astype(np.float32),
            masks=out["masks"][:, 0].astype(np.float32),
        )

    def labels(self, detections: Detections, height: int, width: int) -> np.ndarray:
        """The label image of ``detections`` (see the module docstring for the rules)."""
        labels = np.full((height, width), LABEL_NONE, np.uint8)
        ids = detections.coco_ids
        known = (ids >= 0) & (ids < NUM_CLASSES)
        values = np.where(known, _LABEL_OF_COCO_ID[np.clip(ids, 0, NUM_CLASSES - 1)], LABEL_NONE)
        keep = np.flatnonzero((detections.scores > self.score_threshold) & (values != LABEL_NONE))
        # lowest score first, so that a higher score paints over it
        for i in keep[np.argsort(detections.scores[keep], kind="stable")]:
            prob = paste_mask(detections.masks[i], detections.boxes_px[i], height, width)
            labels[prob >= self.mask_threshold] = values[i]
        return labels

    def segment(self, frame: Frame) -> np.ndarray:
        if frame.rgb is None:
            raise ValueError(f"frame {frame.seq} has no rgb: the maskrcnn segmenter reads rgb")
        height, width = frame.rgb.shape[:2]
        return self.labels(self.detect(frame.rgb), height, width)


def build_segmenter(settings: MaskRcnnSettings) -> MaskRcnnSegmenter:
    """The :data:`lrognav.stages.BACKENDS` factory of ``maskrcnn``; :class:`ModelLoadError` for
    a missing, unreadable or wrong-format model file."""
    if not settings.maskrcnn_model_path:
        raise ModelLoadError(
            f"{ROLE}: no maskrcnn_model_path given; export one from the torchvision COCO "
            "checkpoint with `lrognav export-segmenter maskrcnn --checkpoint FILE --out "
            "MODEL.onnx`"
        )
    model = MaskRcnnModel.load(settings.maskrcnn_model_path, settings.device, settings.threads)
    return MaskRcnnSegmenter(
        model,
        score_threshold=settings.maskrcnn_score_threshold,
        mask_threshold=settings.maskrcnn_mask_threshold,
        min_size=settings.maskrcnn_min_size,
        max_size=settings.maskrcnn_max_size,
    )
