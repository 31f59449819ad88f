"""Ground-truth segmentation with an optional detector-error model.

Consumes the simulator's label image (0 none, k + 1 for Gibson object k); produces a label image
of the same convention, after the errors a real detector makes, so that results with ``gt``
perception are not mistaken for results with a detector:
- misses: each connected segment is dropped with ``miss_probability`` (more often when small:
  segments under ``min_area_px`` are always dropped, as Mask R-CNN misses tiny objects);
- confusions: a kept segment is relabelled to a random other category with
  ``confusion_probability``;
- boundary erosion by ``erode_px`` pixels (masks that hug objects less tightly).
With every parameter at zero it is the identity, which is what SemExp's "GT segmentation"
numbers use. Seeded, so a run is reproducible.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lrognav.categories import GIBSON_OBJECTS, LABEL_NONE, LABEL_OFFSET
from lrognav.stages import Frame, GroundTruthSegmenterSettings


@dataclass(frozen=True)
class DetectorErrorModel:
    miss_probability: float = 0.0
    confusion_probability: float = 0.0
    min_area_px: int = 0
    erode_px: int = 0

    def __post_init__(self) -> None:
        for name in ("miss_probability", "confusion_probability"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {v}")
        if self.min_area_px < 0 or self.erode_px < 0:
            raise ValueError("min_area_px and erode_px must be >= 0")

    @property
    def is_identity(self) -> bool:
        return self == DetectorErrorModel()


class GroundTruthSegmenter:
    """The ``gt`` segmenter backend: the frame's simulator labels with the error model applied
    (identity by default). ``seed + episode_seed`` seeds each episode's errors."""

    def __init__(self, errors: DetectorErrorModel | None = None, seed: int = 0) -> None:
        self.errors = errors or DetectorErrorModel()
        self.seed = seed
        self._rng = np.random.default_rng(seed)

    def reset(self, episode_seed: int = 0) -> None:
        self._rng = np.random.default_rng(self.seed + episode_seed)

    def segment(self, frame: Frame) -> np.ndarray:
        if frame.truth_labels is None:
            raise ValueError(
                f"frame {frame.seq} has no simulator labels: the gt segmenter reads sim/semantic, "
                "which only a simulator (or the virtual camera) publishes"
            )
        return self.corrupt(frame.truth_labels)

    def corrupt(self, labels: np.ndarray) -> np.ndarray:
        """``labels`` after the detector errors (the same array when there are none)."""
        if labels.ndim != 2 or labels.dtype != np.uint8:
            raise ValueError(
                f"labels must be an HxW uint8 image, got {labels.dtype} {labels.shape}"
            )
        if self.errors.is_identity:
            return labels
        import cv2

        e = self.errors
        out = np.zeros_like(labels)
        n_categories = len(GIBSON_OBJECTS)
        for value in np.unique(labels):
            if value == LABEL_NONE:
                continue
            mask = (labels == value).astype(np.uint8)
            if e.erode_px:
                k = 2 * e.erode_px + 1
                mask = cv2.erode(mask, np.ones((k, k), np.uint8))
            count, comp, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
            for i in range(1, count):
                if stats[i, cv2.CC_STAT_AREA] < e.min_area_px:
                    continue
                if self._rng.random() < e.miss_probability:
                    continue
                new_value = int(value)
                if (
                    value - LABEL_OFFSET < n_categories
                    and self._rng.random() < e.confusion_probability
                ):
                    others = [k for k in range(n_categories) if k != value - LABEL_OFFSET]
                    new_value = int(self._rng.choice(others)) + LABEL_OFFSET
                out[comp == i] = new_value
        return out


def build_segmenter(settings: GroundTruthSegmenterSettings) -> GroundTruthSegmenter:
    """The :data:`lrognav.stages.BACKENDS` factory of ``gt``."""
    errors = DetectorErrorModel(
        settings.miss_probability,
        settings.confusion_probability,
        settings.min_area_px,
        settings.erode_px,
    )
    return GroundTruthSegmenter(errors, settings.seed)
