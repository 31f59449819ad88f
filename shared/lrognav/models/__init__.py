"""Goal-predictor networks: the paper's multi-channel Swin-Unet, PONI's UNet, their losses.

Consumes the inputs of :mod:`lrognav.inference.inputs` and a :class:`ModelConfig`; produces
``torch.nn.Module`` s (:func:`build_model`) whose ``forward`` takes ``INPUT_NAMES`` in order and
returns a dict of potentials (``model.output_names``), and the matching loss (:func:`loss_for`).
Importing this package needs no torch (the config is plain Python); building a model does.

Typical use (trainer)::

    config = model_config("tiny", "tokens-none")  # preset + paper ablation (+ field overrides)
    model = build_model(config)
    outputs = model(**batch)  # batch: INPUT_NAMES -> tensors (stack_inputs, torch.from_numpy)
    total, terms = loss_for(config)(outputs, labels, config)  # terms: per-head scalars to log
    export_onnx(model, "goal.onnx", batch)  # the runtime feeds session.get_inputs() names

Checkpoints should store ``config.to_dict()`` with the ``state_dict``; ``config_hash()`` names
what a config builds.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from lrognav.models.config import ABLATIONS, CONFIGS, ModelConfig, model_config

if TYPE_CHECKING:
    import torch
    from torch import nn

    from lrognav.models.losses import LossFn


def build_model(config: ModelConfig) -> nn.Module:
    """The network ``config`` describes (Swin-Unet or UNet), freshly initialised."""
    if not isinstance(config, ModelConfig):
        raise TypeError(f"build_model needs a ModelConfig, got {type(config).__name__}")
    if config.architecture == "swin":
        from lrognav.models.swin_unet import SwinUnet

        return SwinUnet(config)
    from lrognav.models.unet import PoniUNet

    return PoniUNet(config)


def loss_for(config: ModelConfig) -> LossFn:
    """The training loss for ``config`` (see :func:`lrognav.models.losses.loss_for`)."""
    from lrognav.models.losses import loss_for as _loss_for

    return _loss_for(config)


ONNX_OPSET = 17


def export_onnx(model: nn.Module, path: str | Path, example: dict[str, torch.Tensor]) -> Path:
    """Write ``model`` (in eval mode) to ONNX the way the runtime reads it: inputs named
    ``INPUT_NAMES``, outputs ``model.output_names``, a dynamic batch axis, opset 17, the
    TorchScript exporter (``dynamo=False``). ``example``: a batch keyed by input name. Inputs the
    graph does not read (a UNet's tokens, switched-off tokens) are dropped by the exporter:
    feed a session by its ``get_inputs()`` names (``ModelInputs.feed(names)``).
    """
    import warnings

    import torch

    from lrognav.inference.inputs import INPUT_NAMES

    missing = [n for n in INPUT_NAMES if n not in example]
    if missing:
        raise ValueError(f"example batch lacks inputs {missing}; it needs {list(INPUT_NAMES)}")
    path = Path(path)
    outputs = list(model.output_names)
    was_training = model.training
    model.eval()
    try:
        with warnings.catch_warnings():
            # The legacy exporter is the one this project pins; its deprecation notice is noise.
            warnings.simplefilter("ignore", DeprecationWarning)
            torch.onnx.export(
                model,
                tuple(example[n] for n in INPUT_NAMES),
                str(path),
                input_names=list(INPUT_NAMES),
                output_names=outputs,
                dynamic_axes={n: {0: "batch"} for n in [*INPUT_NAMES, *outputs]},
                dynamo=False,
                opset_version=ONNX_OPSET,
            )
    finally:
        model.train(was_training)
    return path


__all__ = [
    "ABLATIONS",
    "CONFIGS",
    "ModelConfig",
    "build_model",
    "export_onnx",
    "loss_for",
    "model_config",
]
