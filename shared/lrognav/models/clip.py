"""open_clip for the ``clip`` room model: a local checkpoint, its image encoder as exported, and
the authors' torch reference (torch + open_clip, export and tests only).

Consumes a local open_clip checkpoint file (any form ``open_clip.create_model_and_transforms``
takes as ``pretrained=PATH``: a plain state dict ``.pt``, a wrapped ``{"state_dict": ...}``, or
``.safetensors``) and a model name (``ViT-B-32``, the paper's, by default; a config file of
one's own can be registered first); produces the model, its preprocessing and tokenizer
(:func:`load_open_clip`), :class:`ClipImageEncoder` (RGB in [0, 1] -> image features, the
model's own normalisation inside: the graph :func:`lrognav.training.export.export_clip` writes)
and the prompts "a photo of a {room}" over ``GIBSON_ROOMS`` (the authors' prompts, room names as
the 3D Scene Graph spells them, underscores included).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from lrognav.categories import GIBSON_ROOMS
from lrognav.errors import LrognavError

PROMPT_TEMPLATE = "a photo of a {room}"
DEFAULT_MODEL = "ViT-B-32"


class ClipExportError(LrognavError, RuntimeError):
    """A checkpoint that cannot be loaded or exported, or an export that disagrees with torch."""


def prompts() -> list[str]:
    return [PROMPT_TEMPLATE.format(room=room) for room in GIBSON_ROOMS]


class ClipImageEncoder(nn.Module):
    """RGB in [0, 1] -> ``encode_image`` of the normalised image."""

    def __init__(self, model: nn.Module, mean: tuple[float, ...], std: tuple[float, ...]) -> None:
        super().__init__()
        self.model = model
        self.register_buffer("mean", torch.tensor(mean, dtype=torch.float32).view(1, 3, 1, 1))
        self.register_buffer("std", torch.tensor(std, dtype=torch.float32).view(1, 3, 1, 1))

    def forward(self, rgb: torch.Tensor) -> torch.Tensor:
        return self.model.encode_image((rgb - self.mean) / self.std)


def load_open_clip(
    checkpoint: str | Path, model_name: str = DEFAULT_MODEL, model_config: str | Path | None = None
) -> tuple[nn.Module, Any, Any]:
    """``(model, preprocess, tokenizer)`` of a local checkpoint; one :class:`ClipExportError`
    for a missing or unreadable file or an unknown model name."""
    import open_clip

    checkpoint = Path(checkpoint)
    if model_config is not None:
        config = Path(model_config)
        if not config.is_file():
            raise ClipExportError(f"open_clip model config {config}: no such file")
        open_clip.add_model_config(str(config))
    if model_name not in open_clip.list_models():
        raise ClipExportError(
            f"unknown open_clip model {model_name!r} (open_clip.list_models() names the known ones, "
            "or register a config file with --model-config)"
        )
    if not checkpoint.is_file():
        raise ClipExportError(f"open_clip checkpoint {checkpoint}: no such file")
    try:
        model, _, preprocess = open_clip.create_model_and_transforms(
            model_name, pretrained=str(checkpoint)
        )
    except Exception as exc:
        raise ClipExportError(
            f"open_clip checkpoint {checkpoint} is not a {model_name} checkpoint "
            f"({type(exc).__name__}: {str(exc).splitlines()[0][:300]})"
        ) from None
    return model.eval(), preprocess, open_clip.get_tokenizer(model_name)


def torch_predict_room_types(
    model: nn.Module, preprocess: Any, tokenizer: Any, rgb: np.ndarray
) -> list[tuple[str, float]]:
    """PredictRoomTypes in torch with open_clip's own preprocessing (PIL), as the authors'
    code runs it: ``logits_per_image`` softmax over the 19 prompts, top 3. The reference the
    ONNX runtime is checked against."""
    from PIL import Image

    image = preprocess(Image.fromarray(rgb)).unsqueeze(0)
    with torch.no_grad():
        img = model.encode_image(image)
        txt = model.encode_text(tokenizer(prompts()))
        img = img / img.norm(dim=-1, keepdim=True)
        txt = txt / txt.norm(dim=-1, keepdim=True)
        probs = (model.logit_scale.exp() * img @ txt.T).softmax(dim=-1)
    top_probs, top_labels = probs.topk(3)
    return [
        (GIBSON_ROOMS[int(i)], float(p)) for p, i in zip(top_probs[0], top_labels[0], strict=True)
    ]
