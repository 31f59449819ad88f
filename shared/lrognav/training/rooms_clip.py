"""Export an open_clip checkpoint as the ``clip`` room model (torch + open_clip, export time only).

Consumes a local open_clip checkpoint file (any form ``open_clip.create_model_and_transforms``
takes as ``pretrained=PATH``: a plain state dict ``.pt``, a wrapped ``{"state_dict": ...}``, or
``.safetensors``) and a model name (``ViT-B-32``, the paper's, by default; ``--model-config``
registers a config file of one's own first); produces beside ``MODEL.onnx``:

- ``MODEL.onnx``: the image encoder, ``rgb`` (N, 3, S, S) float32 in [0, 1] -> ``image_features``
  (N, D), the model's own normalisation inside the graph, with the room model card
  (:mod:`lrognav.perception.rooms_onnx`) in its metadata;
- ``MODEL.text.npz``: ``features`` (19, D), the text encoder's output for the prompts
  "a photo of a {room}" over ``GIBSON_ROOMS`` (the authors' prompts, room names as the 3D Scene
  Graph spells them, underscores included), unnormalised, and ``logit_scale`` (exp'd), so that
  the runtime needs neither the text encoder nor a tokenizer.

The export fails unless onnxruntime and torch agree to ``tolerance`` (1e-4) on the image
features of test images.
"""

from __future__ import annotations

import hashlib
import json
import warnings
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from lrognav.categories import GIBSON_ROOMS
from lrognav.inference.onnx_model import MODEL_CARD_KEY
from lrognav.perception.rooms_onnx import CARD_FORMAT, InputSpec, image_input

PROMPT_TEMPLATE = "a photo of a {room}"
DEFAULT_MODEL = "ViT-B-32"
OPSET = 17
_RESIZE_OF_MODE = {"shortest": "shorter_side_crop", "squash": "stretch"}


class ClipExportError(RuntimeError):
    """A checkpoint that cannot be loaded or exported, or an export that disagrees with torch."""


def prompts() -> list[str]:
    return [PROMPT_TEMPLATE.format(room=room) for room in GIBSON_ROOMS]


class _ImageEncoder(nn.Module):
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
    except Exception as exc:  # noqa: BLE001 - open_clip/torch raise many kinds for a bad file
        raise ClipExportError(
            f"open_clip checkpoint {checkpoint} is not a {model_name} checkpoint "
            f"({type(exc).__name__}: {str(exc).splitlines()[0][:300]})"
        ) from None
    return model.eval(), preprocess, open_clip.get_tokenizer(model_name)


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def export_clip(
    checkpoint: str | Path,
    out: str | Path,
    model_name: str = DEFAULT_MODEL,
    model_config: str | Path | None = None,
    tolerance: float = 1e-4,
    parity_images: list[np.ndarray] | None = None,
) -> dict[str, Any]:
    """Write ``out`` (.onnx) and ``out``'s ``.text.npz``; returns the card (with the measured
    parity). :class:`ClipExportError` for a bad checkpoint or a parity failure."""
    import onnx
    import open_clip

    out = Path(out)
    if out.suffix != ".onnx":
        raise ClipExportError(f"--out {out}: expected a .onnx file name")
    out.parent.mkdir(parents=True, exist_ok=True)
    model, _preprocess, tokenizer = load_open_clip(checkpoint, model_name, model_config)
    cfg = open_clip.get_model_preprocess_cfg(model)
    size = cfg["size"]
    size = int(size if isinstance(size, int) else size[0])
    resize = _RESIZE_OF_MODE.get(cfg.get("resize_mode", "shortest"))
    if resize is None:
        raise ClipExportError(f"{model_name}: resize mode {cfg.get('resize_mode')!r} not supported")
    kernel = cfg.get("interpolation", "bicubic")
    if kernel not in ("bicubic", "bilinear"):
        raise ClipExportError(f"{model_name}: interpolation {kernel!r} not supported")
    spec = InputSpec("rgb", size, size, resize, kernel)

    with torch.no_grad():
        text = model.encode_text(tokenizer(prompts())).float().numpy()
        logit_scale = float(model.logit_scale.exp())
    text_path = out.with_suffix(".text.npz")
    np.savez(
        text_path,
        features=text.astype(np.float32),
        logit_scale=np.float32(logit_scale),
        prompts=np.array(prompts()),
        rooms=np.array(GIBSON_ROOMS),
    )

    encoder = _ImageEncoder(model, tuple(cfg["mean"]), tuple(cfg["std"])).eval()
    example = torch.rand(1, 3, size, size)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(
            encoder,
            (example,),
            str(out),
            input_names=["rgb"],
            output_names=["image_features"],
            dynamic_axes={"rgb": {0: "batch"}, "image_features": {0: "batch"}},
            dynamo=False,
            opset_version=OPSET,
        )
    card = {
        "format": CARD_FORMAT,
        "kind": "clip",
        "rooms": list(GIBSON_ROOMS),
        "input": asdict(spec),
        "output": "image_features",
        "model_name": model_name,
        "checkpoint": Path(checkpoint).name,
        "checkpoint_sha256": _sha256(Path(checkpoint)),
        "prompt_template": PROMPT_TEMPLATE,
        "prompts": prompts(),
        "text_features": text_path.name,
        "text_features_sha256": _sha256(text_path),
        "embed_dim": int(text.shape[1]),
        "logit_scale": logit_scale,
        "open_clip_version": open_clip.__version__,
        "torch_version": torch.__version__,
    }
    proto = onnx.load(str(out))
    del proto.metadata_props[:]
    entry = proto.metadata_props.add()
    entry.key, entry.value = MODEL_CARD_KEY, json.dumps(card, sort_keys=True)
    onnx.save(proto, str(out))
    card["parity_max_abs"] = image_parity(encoder, out, parity_images, tolerance)
    return card


def _test_images(seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    noise = rng.integers(0, 256, (120, 160, 3), dtype=np.uint8)
    ramp = np.broadcast_to(np.linspace(0, 255, 640, dtype=np.float32), (480, 640))
    gradient = np.stack([ramp, ramp[::-1], np.full_like(ramp, 90.0)], -1).astype(np.uint8)
    return [noise, gradient]


def image_parity(
    encoder: nn.Module, path: Path, images: list[np.ndarray] | None, tolerance: float
) -> float:
    """Largest |onnxruntime - torch| over the image features of ``images`` (each through the
    runtime's preprocessing); :class:`ClipExportError` above ``tolerance``."""
    from lrognav.perception.rooms_onnx import OnnxRoomModel

    runtime = OnnxRoomModel.load(path, "clip", threads=1)
    worst = 0.0
    for rgb in images if images is not None else _test_images():
        x = image_input(rgb, runtime.spec)
        with torch.no_grad():
            want = encoder(torch.from_numpy(x)).numpy()[0]
        got = runtime.raw_output(rgb)
        worst = max(worst, float(np.abs(got - want).max()))
    if not worst <= tolerance:
        raise ClipExportError(f"{path}: onnxruntime and torch differ by {worst:.3g} > {tolerance}")
    return worst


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
