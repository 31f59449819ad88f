"""Each loss term on tiny tensors against values worked out by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from lrognav.models import loss_for, model_config  # noqa: E402
from lrognav.models.losses import (  # noqa: E402
    SSIM_C1,
    SSIM_C2,
    head_errors,
    lrognav_loss,
    masked_mse,
    pixel_weights,
    poni_loss,
    ssim_map,
    uncertainty_term,
)

torch.set_num_threads(1)
LN2 = math.log(2.0)
TINY = model_config("tiny")


def grid(values) -> torch.Tensor:
    """A (1, 1, 3, 3) image."""
    return torch.tensor(values, dtype=torch.float32).reshape(1, 1, 3, 3)


def const(value: float, channels: int = 1) -> torch.Tensor:
    return torch.full((1, channels, 3, 3), value)


def ssim_of_constants(a: float, b: float) -> float:
    # Both variances and the covariance are 0: SSIM = (2ab + C1) / (a^2 + b^2 + C1).
    return (2 * a * b + SSIM_C1) / (a * a + b * b + SSIM_C1)


ERR = grid([[1, 2, 3], [4, 5, 6], [7, 8, 9]]) / 10
TOP_ROW = torch.tensor([[True, True, True], [False, False, False], [False, False, False]])[None]


# ---- uncertainty_term -----------------------------------------------------------------------
def test_uncertainty_term_at_sigma_one_is_the_mean_error():
    assert uncertainty_term(ERR, torch.zeros_like(ERR)).item() == pytest.approx(0.5)


def test_uncertainty_term_divides_by_sigma_and_adds_log_sigma():
    # sigma = 2: mean(e) / 2 + ln 2
    value = uncertainty_term(ERR, torch.full_like(ERR, LN2)).item()
    assert value == pytest.approx(0.25 + LN2, rel=1e-6)


def test_uncertainty_term_per_pixel_sigma_and_mask():
    # Top row only: errors 0.1, 0.2, 0.3 with log sigma 0, ln 2, ln 4.
    log_sigma = grid([[0, LN2, 2 * LN2], [9, 9, 9], [9, 9, 9]])
    expected = (0.1 + 0.2 / 2 + 0.3 / 4 + 0 + LN2 + 2 * LN2) / 3
    assert uncertainty_term(ERR, log_sigma, TOP_ROW).item() == pytest.approx(expected, rel=1e-6)


def test_uncertainty_term_mask_is_shared_by_channels_and_empty_is_zero():
    err = torch.cat([ERR, 2 * ERR], dim=1)
    value = uncertainty_term(err, torch.zeros_like(err), TOP_ROW).item()
    assert value == pytest.approx((0.1 + 0.2 + 0.3 + 0.2 + 0.4 + 0.6) / 6)
    assert uncertainty_term(err, torch.zeros_like(err), torch.zeros_like(TOP_ROW)).item() == 0.0
    with pytest.raises(ValueError, match="differ"):
        uncertainty_term(err, torch.zeros_like(ERR))


# ---- ssim_map -------------------------------------------------------------------------------
def test_ssim_of_an_image_with_itself_is_one():
    x = torch.rand(2, 3, 9, 9, generator=torch.Generator().manual_seed(0))
    assert torch.allclose(ssim_map(x, x), torch.ones_like(x), atol=1e-5)


def test_ssim_of_constant_images():
    s = ssim_map(const(0.5), const(0.25))
    assert torch.allclose(s, torch.full_like(s, ssim_of_constants(0.5, 0.25)), atol=1e-6)


def test_ssim_centre_pixel_by_hand():
    # Window 3 on a 3x3 image: the centre pixel sees the whole image with Gaussian weights.
    x = np.array([[0.0, 0.2, 0.4], [0.6, 0.8, 1.0], [0.1, 0.3, 0.5]])
    y = np.array([[0.9, 0.1, 0.4], [0.2, 0.7, 0.3], [0.0, 0.5, 1.0]])
    g = np.exp(-np.array([1.0, 0.0, 1.0]) / (2 * 1.5**2))
    w = np.outer(g, g) / np.outer(g, g).sum()
    mx, my = (w * x).sum(), (w * y).sum()
    vx, vy = (w * x * x).sum() - mx**2, (w * y * y).sum() - my**2
    cxy = (w * x * y).sum() - mx * my
    expected = ((2 * mx * my + SSIM_C1) * (2 * cxy + SSIM_C2)) / (
        (mx**2 + my**2 + SSIM_C1) * (vx + vy + SSIM_C2)
    )
    got = ssim_map(grid(x.tolist()), grid(y.tolist()), window=3)[0, 0, 1, 1].item()
    assert got == pytest.approx(expected, rel=1e-5)


def test_ssim_rejects_bad_input():
    with pytest.raises(ValueError, match="one shape"):
        ssim_map(const(0.1), const(0.1, channels=2))
    with pytest.raises(ValueError, match="odd"):
        ssim_map(const(0.1), const(0.1), window=4)


def test_ssim_gives_no_gradient_to_the_label():
    x = const(0.5).requires_grad_()
    y = const(0.25).requires_grad_()
    ssim_map(x, y).sum().backward()
    assert x.grad is not None and y.grad is None


# ---- lrognav_loss ---------------------------------------------------------------------------
def outputs_for(pred: dict[str, torch.Tensor], log_sigma: float = 0.0) -> dict[str, torch.Tensor]:
    out = dict(pred)
    for name, t in pred.items():
        out[f"{name}_log_sigma"] = torch.full((1, 2 * t.shape[1], 3, 3), log_sigma)
    return out


def test_lrognav_loss_object_terms_by_hand():
    cfg = model_config("tiny", "decoders-o", loss_pixels="mapped", photometric_loss="l1")
    labels = {"object": const(0.25), "loss_mask": TOP_ROW}
    total, terms = lrognav_loss(outputs_for({"object": const(0.5)}), labels, cfg)
    ssim_err = (1 - ssim_of_constants(0.5, 0.25)) / 2
    assert set(terms) == {"object_pho", "object_ssim"}
    assert terms["object_pho"].item() == pytest.approx(0.25, rel=1e-6)
    assert terms["object_ssim"].item() == pytest.approx(ssim_err, rel=1e-4)
    assert total.item() == pytest.approx(0.25 + ssim_err, rel=1e-4)
    # sigma = 2 for both: each term halves and gains ln 2.
    _, terms = lrognav_loss(outputs_for({"object": const(0.5)}, LN2), labels, cfg)
    assert terms["object_pho"].item() == pytest.approx(0.125 + LN2, rel=1e-6)
    assert terms["object_ssim"].item() == pytest.approx(ssim_err / 2 + LN2, rel=1e-4)


def test_lrognav_loss_uses_separate_sigmas_for_pho_and_ssim():
    cfg = model_config("tiny", "decoders-o", loss_pixels="mapped", photometric_loss="l1")
    out = outputs_for({"object": const(0.5)})
    out["object_log_sigma"][:, 0] = LN2  # photometric channel only
    _, terms = lrognav_loss(out, {"object": const(0.25), "loss_mask": TOP_ROW}, cfg)
    assert terms["object_pho"].item() == pytest.approx(0.125 + LN2, rel=1e-6)
    assert terms["object_ssim"].item() == pytest.approx(
        (1 - ssim_of_constants(0.5, 0.25)) / 2, rel=1e-4
    )


def test_lrognav_loss_area_ignores_the_mask_object_uses_it():
    cfg = model_config("tiny", "decoders-oa", loss_pixels="mapped", photometric_loss="l1")
    none = torch.zeros_like(TOP_ROW)
    out = outputs_for({"object": const(0.5), "area": const(0.5)})
    labels = {"object": const(0.25), "area": const(0.0), "loss_mask": none}
    total, terms = lrognav_loss(out, labels, cfg)
    assert terms["object_pho"].item() == 0.0 and terms["object_ssim"].item() == 0.0
    assert terms["area_pho"].item() == pytest.approx(0.5)
    assert terms["area_ssim"].item() == pytest.approx(
        (1 - ssim_of_constants(0.5, 0.0)) / 2, rel=1e-4
    )
    assert total.item() == pytest.approx(sum(t.item() for t in terms.values()), rel=1e-6)


def test_lrognav_loss_o2r_signed_is_rescaled_for_ssim():
    cfg = model_config("tiny", loss_pixels="mapped", photometric_loss="l1")
    out = outputs_for({"object": const(0.25), "area": const(0.0), "o2r": const(-0.5)})
    labels = {"object": const(0.25), "area": const(0.0), "o2r": const(0.5), "loss_mask": TOP_ROW}
    _, terms = lrognav_loss(out, labels, cfg)
    assert terms["object_pho"].item() == 0.0
    assert terms["o2r_pho"].item() == pytest.approx(1.0)
    # [-1, 1] -> [0, 1]: -0.5 -> 0.25, 0.5 -> 0.75
    expected = (1 - ssim_of_constants(0.25, 0.75)) / 2
    assert terms["o2r_ssim"].item() == pytest.approx(expected, rel=1e-4)


def test_lrognav_loss_o2r_positive_clamps_the_label():
    cfg = model_config(
        "tiny",
        "o2r-positive",
        decoders=("object", "o2r"),
        loss_pixels="mapped",
        photometric_loss="l1",
    )
    out = outputs_for({"object": const(0.25), "o2r": const(0.25)})
    labels = {"object": const(0.25), "o2r": const(-0.5), "loss_mask": TOP_ROW}
    _, terms = lrognav_loss(out, labels, cfg)
    assert terms["o2r_pho"].item() == pytest.approx(0.25)  # label -0.5 -> 0
    expected = (1 - ssim_of_constants(0.25, 0.0)) / 2
    assert terms["o2r_ssim"].item() == pytest.approx(expected, rel=1e-4)


def test_lrognav_loss_needs_the_uncertainty_heads():
    cfg = model_config("tiny", "decoders-o", loss_pixels="mapped", photometric_loss="l1")
    with pytest.raises(KeyError, match="object_log_sigma"):
        lrognav_loss({"object": const(0.5)}, {"object": const(0.5), "loss_mask": TOP_ROW}, cfg)


# ---- poni_loss ------------------------------------------------------------------------------
def test_masked_mse_by_hand():
    pred = torch.cat([const(0.5), const(1.0)], dim=1)
    y = torch.cat([ERR, ERR], dim=1)
    # channel 0: (0.4^2 + 0.3^2 + 0.2^2) / 3; channel 1: (0.9^2 + 0.8^2 + 0.7^2) / 3; mean.
    expected = ((0.16 + 0.09 + 0.04) / 3 + (0.81 + 0.64 + 0.49) / 3) / 2
    assert masked_mse(pred, y, TOP_ROW).item() == pytest.approx(expected, rel=1e-6)
    assert masked_mse(pred, y, torch.zeros_like(TOP_ROW)).item() == 0.0


def test_poni_loss_terms():
    cfg = model_config("lrog-unet")
    out = {"object": const(0.5), "area": const(0.5), "o2r": const(0.0)}
    labels = {"object": ERR, "area": const(0.0), "o2r": const(-0.5), "loss_mask": TOP_ROW}
    total, terms = poni_loss(out, labels, cfg)
    assert set(terms) == {"object_mse", "area_mse", "o2r_mse"}
    assert terms["object_mse"].item() == pytest.approx((0.16 + 0.09 + 0.04) / 3, rel=1e-6)
    assert terms["area_mse"].item() == pytest.approx(0.25)  # every pixel, no mask
    assert terms["o2r_mse"].item() == pytest.approx(0.25)
    assert total.item() == pytest.approx(sum(t.item() for t in terms.values()), rel=1e-6)
    positive = model_config("lrog-unet", "o2r-positive")
    _, terms = poni_loss(out, labels, positive)
    assert terms["o2r_mse"].item() == 0.0  # -0.5 clamps to the prediction, 0


def test_head_errors_and_loss_for():
    cfg = model_config("tiny", "decoders-oa")
    out = {"object": const(0.5), "area": const(0.5)}
    labels = {"object": ERR, "area": const(0.0), "loss_mask": TOP_ROW}
    errors = head_errors(out, labels, cfg)
    assert errors["object_l1"].item() == pytest.approx((0.4 + 0.3 + 0.2) / 3, rel=1e-6)
    assert errors["area_l1"].item() == pytest.approx(0.5)
    assert loss_for(model_config("tiny")) is lrognav_loss
    assert loss_for(model_config("poni")) is poni_loss


def test_log_sigma_is_optimal_at_the_log_error():
    # d/ds (e exp(-s) + s) = 1 - e exp(-s) = 0 at s = ln e: the uncertainty learns its error.
    error = grid([[0.1, 0.2, 0.4], [0.8, 0.1, 0.2], [0.4, 0.8, 0.5]])
    at_optimum = error.log().requires_grad_()
    uncertainty_term(error, at_optimum).backward()
    assert at_optimum.grad.abs().max() < 1e-7
    below = torch.zeros_like(error).requires_grad_()  # sigma = 1 > every error: shrink it
    uncertainty_term(error, below).backward()
    assert (below.grad > 0).all()


def test_lrognav_loss_trains_the_uncertainty_heads():
    from lrognav.models import build_model

    from .helpers import learnable_labels, random_inputs

    config = model_config("tiny", "decoders-oa", input_size_cells=32, window_size=4)
    torch.manual_seed(0)
    model = build_model(config)
    inputs = random_inputs(config, 2)
    loss, _ = lrognav_loss(model(**inputs), learnable_labels(inputs), config)
    loss.backward()
    for name in config.decoders:
        head = model.decoders[name].sigma_head
        assert head.weight.grad.abs().sum() > 0 and head.bias.grad.abs().sum() > 0, name


# ---- loss pixels ------------------------------------------------------------------------------
def _support_labels():
    # 4 x 4 maps, batch 1: the top row is mapped (loss_mask), its first cell is frontier support.
    loss_mask = torch.zeros(1, 4, 4, dtype=torch.bool)
    loss_mask[0, 0] = True
    support = torch.zeros(1, 4, 4, dtype=torch.bool)
    support[0, 0, 0] = True
    return loss_mask, support


def test_pixel_weights_by_loss_pixels():
    loss_mask, support = _support_labels()
    labels = {"loss_mask": loss_mask, "support": support}
    mapped = pixel_weights(
        "object", labels, model_config("tiny", loss_pixels="mapped", photometric_loss="l1")
    )
    assert torch.equal(mapped, loss_mask)
    assert (
        pixel_weights(
            "area", labels, model_config("tiny", loss_pixels="mapped", photometric_loss="l1")
        )
        is None
    )
    assert torch.equal(
        pixel_weights("object", labels, model_config("tiny", loss_pixels="frontier")), support
    )
    balanced = pixel_weights("object", labels, model_config("tiny", loss_pixels="balanced"))
    # Half on the one support cell, half spread over the 3 other mapped cells.
    assert balanced[0, 0, 0].item() == pytest.approx(1.0)
    assert balanced[0, 0, 1:].tolist() == pytest.approx([1 / 3] * 3)
    assert balanced[0, 1:].sum().item() == 0.0
    area = pixel_weights("area", labels, model_config("tiny", loss_pixels="balanced"))
    # The area decoder's "rest" is every non-support pixel (its release mask is all pixels).
    assert area[0, 0, 0].item() == pytest.approx(1.0)
    assert area.sum().item() == pytest.approx(2.0)
    with pytest.raises(KeyError, match="support"):
        pixel_weights("object", {"loss_mask": loss_mask}, model_config("tiny"))


def test_balanced_loss_weighs_the_frontier_as_much_as_the_rest():
    loss_mask, support = _support_labels()
    cfg = model_config("tiny", "decoders-o")
    assert cfg.loss_pixels == "balanced"
    y = torch.zeros(1, 15, 4, 4)
    y[0, :, 0, 0] = 0.8  # the frontier cell's label
    pred = torch.zeros(1, 15, 4, 4)  # a flat-zero prediction: right on 3 cells, 0.8 off on one
    out = {"object": pred, "object_log_sigma": torch.zeros(1, 30, 4, 4)}
    labels = {"object": y, "loss_mask": loss_mask, "support": support}
    _, balanced = lrognav_loss(out, labels, cfg)
    _, mapped = lrognav_loss(
        out, labels, model_config("tiny", "decoders-o", loss_pixels="mapped", photometric_loss="l1")
    )
    # The tiny preset's squared error: 0.8^2 on half the weight, against a quarter of it.
    assert balanced["object_pho"].item() == pytest.approx(0.64 / 2, rel=1e-6)
    assert mapped["object_pho"].item() == pytest.approx(0.8 / 4, rel=1e-6)


def test_head_errors_on_the_frontier():
    loss_mask, support = _support_labels()
    cfg = model_config("tiny", "decoders-o")
    y = torch.zeros(1, 15, 4, 4)
    y[0, :, 0, 0] = 0.8
    errors = head_errors(
        {"object": torch.zeros(1, 15, 4, 4)},
        {"object": y, "loss_mask": loss_mask, "support": support},
        cfg,
    )
    assert errors["object_l1"].item() == pytest.approx(0.2)
    assert errors["object_l1_frontier"].item() == pytest.approx(0.8)


def test_loss_pixels_is_checked_and_not_hashed():
    with pytest.raises(ValueError, match="loss_pixels"):
        model_config("tiny", loss_pixels="everywhere")
    assert (
        model_config("tiny", loss_pixels="mapped", photometric_loss="l1").config_hash()
        == model_config("tiny").config_hash()
    )


def test_photometric_l2_and_sigma_floor():
    loss_mask, support = _support_labels()
    y = torch.zeros(1, 15, 4, 4)
    y[0, :, 0, 0] = 0.8
    out = {"object": torch.zeros(1, 15, 4, 4), "object_log_sigma": torch.zeros(1, 30, 4, 4)}
    labels = {"object": y, "loss_mask": loss_mask, "support": support}
    l2 = model_config("tiny", "decoders-o", loss_pixels="mapped", photometric_loss="l2")
    _, terms = lrognav_loss(out, labels, l2)
    assert terms["object_pho"].item() == pytest.approx(0.64 / 4, rel=1e-6)
    # log sigma -10 (sigma 4.5e-5) is read as the floor 0.01: 0.64 / 0.01 + ln 0.01 on one cell.
    out["object_log_sigma"] = torch.full((1, 30, 4, 4), -10.0)
    floored = model_config(
        "tiny", "decoders-o", loss_pixels="mapped", photometric_loss="l2", loss_sigma_floor=0.01
    )
    _, terms = lrognav_loss(out, labels, floored)
    expected = (0.64 / 0.01 + 4 * math.log(0.01)) / 4
    assert terms["object_pho"].item() == pytest.approx(expected, rel=1e-5)
    with pytest.raises(ValueError, match="photometric_loss"):
        model_config("tiny", photometric_loss="huber")
    with pytest.raises(ValueError, match="loss_sigma_floor"):
        model_config("tiny", loss_sigma_floor=-1.0)
