"""Goal-predictor networks: the paper's multi-channel Swin-Unet, PONI's UNet, their losses.

The other networks live beside them: :mod:`.rednet` (segmenter), :mod:`.maskrcnn` (detector),
:mod:`.rooms` and :mod:`.clip` (room classifiers); every export to ONNX is in
:mod:`lrognav.training.export`.

Consumes the inputs of :mod:`lrognav.inference.inputs` and a :class:`ModelConfig`; produces
``torch.nn.Module`` s (:func:`build_model`) whose ``forward`` takes ``INPUT_NAMES`` in order and
returns a dict of potentials (``model.output_names``), and the matching loss (:func:`loss_for`).
Importing this package needs no torch (the config is plain Python); building a model does.

Typical use (trainer)::

    config = model_config("tiny", "tokens-none")  # preset + paper ablation (+ field overrides)
    model = build_model(config)
    outputs = model(**batch)  # batch: INPUT_NAMES -> tensors (stack_inputs, torch.from_numpy)
    total, terms = loss_for(config)(outputs, labels, config)  # terms: per-head scalars to log
    export_goal_predictor(model, "goal.onnx", batch)  # lrognav.training.export

Checkpoints should store ``config.to_dict()`` with the ``state_dict``; ``config_hash()`` names
what a config builds.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from lrognav.models.config import ABLATIONS, CONFIGS, ModelConfig, model_config

if TYPE_CHECKING:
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


__all__ = [
    "ABLATIONS",
    "CONFIGS",
    "ModelConfig",
    "build_model",
    "loss_for",
    "model_config",
]
