"""How a potential network's heads become the one potential a goal policy takes the argmax of.

Consumes one run's outputs of :class:`~lrognav.inference.onnx_model.OnnxPotentialModel` (heads
``(C, S, S)`` in model-input space, ``*_log_sigma`` planes when the model has them) and a target
index; produces the target's fused plane. The goal stage
(:class:`~lrognav.planning.potential_policy.PotentialPolicyStage`) fuses this way at run time, and
``lrognav dataset predict`` scores the same fusions offline (``pick_quality_<name>``), so a
fusion is chosen on validation samples with the function the robot runs.

- :class:`Fusion`: weights per head, by weight or by the paper's uncertainty
  (``w_t * exp(-log_sigma_t)`` per pixel, normalised to sum 1);
- :func:`target_planes`: the target's object and O2R planes and the area plane, O2R mapped from
  [-1, 1] to [0, 1] when the model's card says the head is signed (``o2r_negative``), and the
  matching log-sigma planes;
- :data:`NAMED_FUSIONS`: the fusions the policies use (``poni``; ``lrognav`` by weight and by
  uncertainty) plus the object head alone.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lrognav.inference.inputs import HEAD_CHANNELS
from lrognav.inference.onnx_model import LOG_SIGMA_SUFFIX


@dataclass(frozen=True)
class Fusion:
    """Weights of the object, area and O2R planes; ``uncertainty`` weighs each pixel by
    ``exp(-log_sigma)`` too (heads without log-sigma outputs are fused by weight)."""

    object_weight: float
    area_weight: float
    o2r_weight: float = 0.0
    uncertainty: bool = False
    o2r_negative: bool = True

    def weights(self) -> dict[str, float]:
        w = {"object": self.object_weight, "area": self.area_weight, "o2r": self.o2r_weight}
        return {k: v for k, v in w.items() if v > 0}

    def fuse(
        self, planes: dict[str, np.ndarray], log_sigma: dict[str, np.ndarray] | None = None
    ) -> np.ndarray:
        weights = self.weights()
        if self.uncertainty and log_sigma is not None:
            raw = {k: w * np.exp(-log_sigma[k].astype(np.float64)) for k, w in weights.items()}
        else:
            raw = {k: np.full(planes[k].shape, w, np.float64) for k, w in weights.items()}
        total = sum(raw.values())
        fused = sum(raw[k] * planes[k] for k in raw) / np.maximum(total, 1e-12)
        return np.asarray(fused, np.float32)


# PONI's Gibson eval (area_weight_coef 0.5), the LROG code's equal mean, the paper's uncertainty
# weighting of that mean, and the object head alone (what pick_quality has always scored).
NAMED_FUSIONS: dict[str, Fusion] = {
    "object": Fusion(1.0, 0.0),
    "poni": Fusion(0.5, 0.5),
    "weighted": Fusion(1.0, 1.0, 1.0),
    "uncertainty": Fusion(1.0, 1.0, 1.0, uncertainty=True),
}


def fusion_applies(fusion: Fusion, outputs: tuple[str, ...] | list[str]) -> bool:
    """Whether a model with ``outputs`` has every head ``fusion`` weighs (and, for an
    uncertainty fusion, their log-sigma planes)."""
    heads = fusion.weights()
    if any(h not in outputs for h in heads):
        return False
    return not fusion.uncertainty or all(h + LOG_SIGMA_SUFFIX in outputs for h in heads)


def target_planes(
    out: dict[str, np.ndarray], target: int, fusion: Fusion
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray] | None]:
    """``(planes, log_sigma)`` of one model run for ``target``: the planes ``fusion`` weighs
    (object and O2R: channel ``target``; area: its one plane), O2R in [0, 1]; ``log_sigma`` None
    unless ``fusion.uncertainty``."""
    planes = {"object": out["object"][target], "area": out["area"][0]}
    if "o2r" in out:
        o2r = out["o2r"][target]
        planes["o2r"] = (o2r + 1.0) * 0.5 if fusion.o2r_negative else o2r
    if not fusion.uncertainty:
        return planes, None
    log_sigma = {}
    for head in fusion.weights():
        sigma = out[head + LOG_SIGMA_SUFFIX]
        # the photometric term's plane of the target: channel t of the first (or only)
        # HEAD_CHANNELS block; one-plane heads (area) and shared planes use plane 0
        per_category = HEAD_CHANNELS[head] > 1 and sigma.shape[0] >= HEAD_CHANNELS[head]
        log_sigma[head] = sigma[target] if per_category else sigma[0]
    return planes, log_sigma
