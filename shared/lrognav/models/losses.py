"""Goal-predictor training losses: the paper's uncertainty-weighted L1 + SSIM, and PONI's MSE.

Consumes a model's output dict (:mod:`.swin_unet` / :mod:`.unet`), a labels dict of tensors
(``"object"`` ``(B, 15, S, S)`` in [0, 1], ``"area"`` ``(B, 1, S, S)`` in [0, 1], ``"o2r"``
``(B, 15, S, S)`` in [-1, 1], ``"loss_mask"`` ``(B, S, S)`` bool: mapped cells, PONI's
``loss_masks``; ``"support"`` ``(B, S, S)`` bool: the label-support blocks; ``"o2r_support"``
``(B, S, S)`` bool: those with an O2R label) and the
:class:`~.config.ModelConfig`; produces ``(total, terms)``, ``terms`` one scalar per head and
kind (``"object_pho"``, ``"object_ssim"``, ... or ``"object_mse"``, ...) for logging.

Paper (eqs. pho, ssim, total): per decoder ``d`` and pixel, a photometric term
``|m - m_hat| / sigma_p + log sigma_p`` and an SSIM term ``((1 - SSIM) / 2) / sigma_s +
log sigma_s``, each with its own learned per-pixel uncertainty (the network's
``"<d>_log_sigma"``: photometric channels, then SSIM channels), averaged over the loss pixels and
summed over terms and decoders without hand-tuned weights. The paper's text calls the
photometric term MSE-based while its equation is L1; the equation is what is implemented.

The photometric error (``config.photometric_loss``): ``"l1"`` is the equation's ``|m - m_hat|``;
``"l2"`` its square, the text's "MSE-based" reading and PONI's error. The two differ in what the
network converges to where the inputs leave the label uncertain: the conditional median (L1) or
the mean (L2), whatever the learned sigma. A frontier's object label is 0 unless an instance of
that category lies within 10 m, so across the training set it is 0 more often than not, and the
L1 optimum is then 0 on most frontiers: the first tiny model (L1, stop 9) predicted flat zeros
there and its argmax had nothing to rank. The mean keeps "this frontier is likelier" as a larger
value, which is what the policy's argmax needs; the tiny and base presets use it.

Which pixels (``config.loss_pixels``):
- ``"mapped"``: as released, object and O2R average over ``loss_mask`` (mapped cells of the
  complete map), area over all pixels. Labels are non-zero only on the frontier blocks, a few
  percent of those cells, so the L1 optimum (a conditional median) is zero almost everywhere and
  a per-pixel sigma can grow on the frontiers to discount them: the first tiny model trained this
  way predicted flat potentials on the frontiers (stop 9), where the policy needs them.
- ``"frontier"``: the paper's valid pixels V: only the label-support cells; the rest of the map
  is left free, which the policy's argmax over unexplored cells then reads as noise.
- ``"balanced"`` (the Swin presets): half the weight on the support cells, half on the other
  cells of the ``"mapped"`` set, each half a mean over its cells in the batch, so the frontiers
  count as much as the zeros elsewhere whatever their share.
The O2R head alone (``config.o2r_loss_pixels``): ``"same"`` as above, or ``"room-support"``: only
the support blocks with an O2R label (``o2r_support``), the frontiers whose room is known. O2R
says which rooms hold the target, which means nothing away from a frontier; zeros there (every
other mapped cell, and the release's 0 outside room boxes) taught the first models an O2R map
that was nearly constant (std 0.045 against the labels' 0.463 on development frontiers).
Because ``log sigma`` is free, the total goes negative once errors are small: compare models by
:func:`head_errors`, not by this loss.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
import torch.nn.functional as F

from lrognav.models.config import ModelConfig

SSIM_C1 = 0.01**2  # (K1 L)^2 with L = 1: data in [0, 1]
SSIM_C2 = 0.03**2
SSIM_SIGMA = 1.5  # Wang et al. 2004's Gaussian, truncated to the window
MSE_EPS = 1e-16  # PONI's denominator guard

LossFn = Callable[[dict, dict, ModelConfig], tuple[torch.Tensor, dict[str, torch.Tensor]]]


def gaussian_window(window: int, sigma: float = SSIM_SIGMA) -> torch.Tensor:
    """``(window,)`` normalised 1-D Gaussian weights (the 2-D window is their outer product)."""
    if window < 1 or window % 2 == 0:
        raise ValueError(f"SSIM window must be an odd positive size, got {window}")
    x = torch.arange(window, dtype=torch.float64) - (window - 1) / 2
    g = torch.exp(-(x**2) / (2 * sigma**2))
    return (g / g.sum()).float()


def ssim_map(x: torch.Tensor, y: torch.Tensor, window: int = 7) -> torch.Tensor:
    """Per-pixel SSIM of ``(B, C, H, W)`` images with values in [0, 1] (rescale others first).

    Local statistics use a Gaussian window (sigma 1.5, ``window`` x ``window``) per channel,
    truncated at the image border and renormalised there (a zero-padded blur divided by the
    blurred ones), so the output has the input's shape and a constant image has constant
    statistics everywhere; C1 = 0.01^2, C2 = 0.03^2. ``y`` is the label: no gradient flows to it
    (its statistics are computed without autograd, which saves a third of the backward pass).
    """
    if x.shape != y.shape or x.dim() != 4:
        raise ValueError(
            f"ssim_map needs two (B, C, H, W) tensors of one shape, got {x.shape}, {y.shape}"
        )
    c, h, w = x.shape[1], x.shape[2], x.shape[3]
    g = gaussian_window(window).to(dtype=x.dtype, device=x.device)
    kernel = (g[:, None] * g[None, :]).expand(c, 1, window, window).contiguous()
    pad = window // 2
    # A plain 2-D depthwise conv: on CPU it is far faster than replicate padding or a separable
    # pair of 1-D convs (both measured), and its backward is too.
    ones = torch.ones(1, 1, h, w, dtype=x.dtype, device=x.device)
    inv_weight = 1.0 / F.conv2d(ones, kernel[:1], padding=pad)

    def blur(t: torch.Tensor) -> torch.Tensor:
        return F.conv2d(t, kernel, padding=pad, groups=c) * inv_weight

    with torch.no_grad():
        y = y.detach()
        mu_y = blur(y)
        var_y = blur(y * y) - mu_y * mu_y
    mu_x = blur(x)
    var_x = blur(x * x) - mu_x * mu_x
    cov = blur(x * y) - mu_x * mu_y
    num = (2 * mu_x * mu_y + SSIM_C1) * (2 * cov + SSIM_C2)
    den = (mu_x * mu_x + mu_y * mu_y + SSIM_C1) * (var_x + var_y + SSIM_C2)
    return num / den


def _expand_mask(mask: torch.Tensor | None, like: torch.Tensor) -> torch.Tensor | None:
    if mask is None:
        return None
    if mask.dim() == like.dim() - 1:
        mask = mask.unsqueeze(1)
    if (
        mask.dim() != like.dim()
        or mask.shape[0] != like.shape[0]
        or mask.shape[-2:] != like.shape[-2:]
    ):
        raise ValueError(f"mask {tuple(mask.shape)} does not fit {tuple(like.shape)}")
    return mask.to(like.dtype).expand_as(like)


def uncertainty_term(
    error: torch.Tensor, log_sigma: torch.Tensor, mask: torch.Tensor | None = None
) -> torch.Tensor:
    """Masked (or weighted) mean of ``error * exp(-log_sigma) + log_sigma`` (paper eqs. pho,
    ssim).

    ``error`` and ``log_sigma`` ``(B, C, H, W)``; ``mask`` ``(B, H, W)`` (or ``(B, 1, H, W)``),
    bool or non-negative float weights, shared by the channels, or None for every pixel. The
    result is ``sum(w * term) / sum(w)``; no weight gives 0.
    """
    if error.shape != log_sigma.shape:
        raise ValueError(
            f"error {tuple(error.shape)} and log_sigma {tuple(log_sigma.shape)} differ"
        )
    per_pixel = error * torch.exp(-log_sigma) + log_sigma
    m = _expand_mask(mask, per_pixel)
    if m is None:
        return per_pixel.mean()
    return (per_pixel * m).sum() / m.sum().clamp(min=1e-12)


def pixel_weights(name: str, labels: dict, config: ModelConfig) -> torch.Tensor | None:
    """``(B, H, W)`` weights of decoder ``name``'s loss pixels under ``config.loss_pixels``
    (module doc), or None for a plain mean over every pixel."""
    if name == "o2r" and config.o2r_loss_pixels == "room-support":
        if "o2r_support" not in labels:
            raise KeyError("o2r_loss_pixels 'room-support' needs the labels' 'o2r_support' cells")
        return labels["o2r_support"].bool()
    base = _mask(name, labels)
    if config.loss_pixels == "mapped":
        return base
    if "support" not in labels:
        raise KeyError(f"loss_pixels {config.loss_pixels!r} needs the labels' 'support' cells")
    support = labels["support"].bool()
    if config.loss_pixels == "frontier":
        return support
    rest = ~support if base is None else base.bool() & ~support
    s, r = support.float(), rest.float()
    # Each half normalised by its own count: a batch without one kind gives the other all.
    n_s, n_r = s.sum(), r.sum()
    w = torch.zeros_like(s)
    if n_s > 0:
        w = w + s / n_s
    if n_r > 0:
        w = w + r / n_r
    return w


def _label(name: str, labels: dict, config: ModelConfig) -> torch.Tensor:
    if name not in labels:
        raise KeyError(f"labels have no {name!r} entry (have {sorted(labels)})")
    y = labels[name]
    if name == "o2r" and not config.o2r_negative:
        # A sigmoid O2R head cannot reach negative scores: the o2r-clamped ablation clamps the
        # release's labels; the positive prompt's (o2r-pos, config.o2r_labels) are >= 0 already.
        y = y.clamp(min=0.0)
    return y


def _mask(name: str, labels: dict) -> torch.Tensor | None:
    return None if name == "area" else labels["loss_mask"]


def _unit_range(name: str, t: torch.Tensor, config: ModelConfig) -> torch.Tensor:
    # SSIM's constants assume [0, 1]; signed O2R maps are rescaled to it.
    return (t + 1.0) / 2.0 if name == "o2r" and config.o2r_negative else t


def lrognav_loss(
    outputs: dict, labels: dict, config: ModelConfig, window: int = 7
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """The paper's total loss: per decoder an uncertainty-weighted L1 and SSIM term (module doc)."""
    terms: dict[str, torch.Tensor] = {}
    for name in config.decoders:
        pred = outputs[name]
        y = _label(name, labels, config)
        key = f"{name}_log_sigma"
        if key not in outputs:
            raise KeyError(f"lrognav_loss needs the uncertainty head {key!r} (a Swin-Unet output)")
        log_sigma = outputs[key]
        c = pred.shape[1]
        if log_sigma.shape[1] != 2 * c:
            raise ValueError(
                f"{key} must have {2 * c} channels (pho, ssim), got {log_sigma.shape[1]}"
            )
        mask = pixel_weights(name, labels, config)
        pho = (pred - y).abs() if config.photometric_loss == "l1" else (pred - y) ** 2
        ssim = ssim_map(_unit_range(name, pred, config), _unit_range(name, y, config), window)
        ssim_err = ((1.0 - ssim) / 2.0).clamp(0.0, 1.0)
        # split, not slicing: a slice's backward zero-fills the whole tensor once per slice.
        if config.loss_sigma_floor > 0:
            log_sigma = log_sigma.clamp(min=math.log(config.loss_sigma_floor))
        sigma_pho, sigma_ssim = log_sigma.split(c, dim=1)
        terms[f"{name}_pho"] = uncertainty_term(pho, sigma_pho, mask)
        terms[f"{name}_ssim"] = uncertainty_term(ssim_err, sigma_ssim, mask)
    return torch.stack(list(terms.values())).sum(), terms


def masked_mse(pred: torch.Tensor, y: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """PONI's object loss: per (b, c) ``sum mask (pred - y)^2 / (sum mask + 1e-16)``, then the
    mean over b and c."""
    m = _expand_mask(mask, pred)
    return (((pred - y) ** 2 * m).sum((-2, -1)) / (m.sum((-2, -1)) + MSE_EPS)).mean()


def poni_loss(
    outputs: dict, labels: dict, config: ModelConfig
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """PONI / release loss: masked MSE for object (and O2R), plain MSE for area, unweighted sum."""
    terms: dict[str, torch.Tensor] = {}
    for name in config.decoders:
        pred, y = outputs[name], _label(name, labels, config)
        mask = _mask(name, labels)
        if name == "o2r" and config.o2r_loss_pixels == "room-support":
            mask = pixel_weights(name, labels, config)
        terms[f"{name}_mse"] = F.mse_loss(pred, y) if mask is None else masked_mse(pred, y, mask)
    return torch.stack(list(terms.values())).sum(), terms


def head_errors(outputs: dict, labels: dict, config: ModelConfig) -> dict[str, torch.Tensor]:
    """Mean absolute error of each head over the release's loss pixels (``"<d>_l1"``) and, when
    the labels carry ``support``, over the frontier cells alone (``"<d>_l1_frontier"``, where the
    policy reads the potentials): loss-free metrics to compare the Swin-Unet and the UNets, and to
    see progress once ``log sigma`` goes negative."""
    out = {}
    for name in config.decoders:
        err = (outputs[name] - _label(name, labels, config)).abs()
        m = _expand_mask(_mask(name, labels), err)
        out[f"{name}_l1"] = err.mean() if m is None else (err * m).sum() / m.sum().clamp(min=1.0)
        if "support" in labels:
            f = _expand_mask(labels["support"].bool(), err)
            out[f"{name}_l1_frontier"] = (err * f).sum() / f.sum().clamp(min=1.0)
        if name == "o2r" and "o2r_support" in labels:
            f = _expand_mask(labels["o2r_support"].bool(), err)
            out["o2r_l1_room"] = (err * f).sum() / f.sum().clamp(min=1.0)
    return out


def loss_for(config: ModelConfig) -> LossFn:
    """The training loss of ``config``'s architecture: Swin-Unet -> :func:`lrognav_loss`,
    UNet -> :func:`poni_loss`."""
    return lrognav_loss if config.architecture == "swin" else poni_loss


__all__ = [
    "SSIM_C1",
    "SSIM_C2",
    "head_errors",
    "loss_for",
    "lrognav_loss",
    "masked_mse",
    "pixel_weights",
    "poni_loss",
    "ssim_map",
    "uncertainty_term",
]
