"""A tiny network overfits 8 fixed samples: the model, the loss and their gradients fit together."""

from __future__ import annotations

import pytest

torch = pytest.importorskip("torch")

from lrognav.models import build_model, loss_for, model_config  # noqa: E402
from lrognav.models.losses import head_errors  # noqa: E402

from .helpers import learnable_labels, random_inputs  # noqa: E402

torch.set_num_threads(1)
MAX_STEPS = 150


def fit(config, measure) -> tuple[float, float, int]:
    """Adam on 8 samples until ``measure`` falls 5x (or MAX_STEPS); (first, last, steps)."""
    torch.manual_seed(0)
    model = build_model(config)
    inputs = random_inputs(config, 8, seed=2)
    labels = learnable_labels(inputs)
    loss_fn = loss_for(config)
    optimiser = torch.optim.Adam(model.parameters(), lr=3e-3)
    first = None
    for step in range(MAX_STEPS + 1):
        outputs = model(**inputs)
        loss, _ = loss_fn(outputs, labels, config)
        value = measure(loss, outputs, labels)
        first = value if first is None else first
        if value < first / 5 or step == MAX_STEPS:
            return first, value, step
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
    raise AssertionError("unreachable")


def test_swin_unet_overfits_eight_samples():
    # tiny's structure on a 32-cell crop (window 4) so that the test takes seconds. The
    # uncertainty-weighted loss goes negative as sigma shrinks, so the 5x is measured on the
    # object head's L1 error over the loss mask, the photometric part of that loss at sigma 1.
    config = model_config("tiny", "decoders-o", input_size_cells=32, window_size=4, drop_path=0.0)

    def object_error(loss, outputs, labels) -> float:
        return head_errors(outputs, labels, config)["object_l1"].item()

    first, last, steps = fit(config, object_error)
    assert last < first / 5, (first, last, steps)


def test_poni_unet_overfits_eight_samples():
    config = model_config("poni", input_size_cells=32)
    first, last, steps = fit(config, lambda loss, outputs, labels: loss.item())
    assert last < first / 5, (first, last, steps)


@pytest.mark.slow
def test_full_tiny_overfits_eight_samples():
    # The shipped tiny preset itself, three decoders at 96 cells (minutes on one core).
    config = model_config("tiny", drop_path=0.0)

    def object_error(loss, outputs, labels) -> float:
        return head_errors(outputs, labels, config)["object_l1"].item()

    first, last, steps = fit(config, object_error)
    assert last < first / 5, (first, last, steps)
