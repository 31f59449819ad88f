"""A small RedNet with random weights (and BatchNorm statistics), exported as the runtime reads
it: what the tests of the ``rednet`` backend run, since no trained model is shipped yet."""

from __future__ import annotations

from pathlib import Path


def small_rednet(seed: int = 4):  # noqa: ANN201 - lrognav.models.rednet.RedNet (torch)
    import torch

    from lrognav.models.rednet import RedNet, rednet_config

    net = RedNet(rednet_config("small"))
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, t in net.state_dict().items():
            if name.endswith("running_var"):
                t.copy_(torch.rand(t.shape, generator=g) + 0.5)
            elif name.endswith("running_mean"):
                t.copy_(torch.randn(t.shape, generator=g) * 0.1)
    return net.eval()


def export_small_rednet(path: Path, seed: int = 4):  # noqa: ANN201 - (path, card, net)
    from lrognav.models.rednet import export_onnx

    net = small_rednet(seed)
    card = export_onnx(net, path, {"note": "random weights"})
    return path, card, net
