"""A small RedNet with random weights (and BatchNorm statistics), exported as the runtime reads
it: what the tests of the ``rednet`` backend run, so they test the backend and not the shipped
weights (``test_rednet_shipped.py`` tests those)."""

from __future__ import annotations

from pathlib import Path


def small_rednet(seed: int = 4):
    import torch

    from lrognav.models.rednet import RedNet, rednet_config

    torch.manual_seed(seed)  # the same network every run: parity is a property of one model
    net = RedNet(rednet_config("small"))
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        # Logits of a trained model's scale (units, not the hundreds a random deep stack gives),
        # so the 1e-4 parity bound means what it means for a real model.
        net.final_deconv.weight.mul_(0.1)
        for name, t in net.state_dict().items():
            if name.endswith("running_var"):
                t.copy_(torch.rand(t.shape, generator=g) + 0.5)
            elif name.endswith("running_mean"):
                t.copy_(torch.randn(t.shape, generator=g) * 0.1)
    return net.eval()


def export_small_rednet(path: Path, seed: int = 4):
    from lrognav.training.export import export_rednet

    net = small_rednet(seed)
    card = export_rednet(net, path, {"note": "random weights"})
    return path, card, net
