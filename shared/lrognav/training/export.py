"""Every network's export to ONNX: the goal predictor, RedNet, Mask R-CNN, the room CNN, CLIP.

Each export writes an ONNX file (opset :data:`ONNX_OPSET`, the TorchScript exporter, through
:func:`torch_onnx_export`) with a JSON model card in metadata key :data:`CARD_KEY`
(:func:`write_card`), and fails unless onnxruntime agrees with torch to a tolerance (1e-4) on
the exported outputs. The networks are in :mod:`lrognav.models`; the runtime that reads each
file is in :mod:`lrognav.perception` (and :mod:`lrognav.inference.onnx_model` for the goal predictor).

- Goal predictor (:func:`export_checkpoint`: a checkpoint of :mod:`lrognav.training.trainer`,
  with :func:`export_goal_predictor` writing the graph); produces beside ``MODEL.onnx``:

  - ``MODEL.onnx``: dynamic batch axis, inputs named as
    :data:`~lrognav.inference.inputs.INPUT_NAMES` (an input the network never reads, e.g. the
    tokens of a UNet, may be dropped by the exporter: the runtime feeds only declared inputs),
    outputs named ``model.output_names``; the model card JSON in metadata key :data:`CARD_KEY`;
  - ``MODEL.embeddings.npz``: ``rooms`` ``(20, D)`` and ``objects`` ``(15, D)`` as the model
    holds them (only for models with embedding tables);
  - ``MODEL.md``: the card for people: data, steps, validation losses, parity, size, sha256 of
    the ``.onnx`` (which cannot be inside it) and an "Evaluation" section a later evaluation
    fills (between :data:`EVALUATION_BEGIN` and :data:`EVALUATION_END`).

  Parity on real examples of a training cache.
- RedNet (:func:`export_rednet`): :class:`~lrognav.models.rednet.RedNetSegmenter`, ``rgb`` and
  ``depth_m`` in, ``logits`` out, the class map in the card; parity on random frames.
- Mask R-CNN (:func:`export_maskrcnn`): :class:`~lrognav.models.maskrcnn.ExportableMaskRcnn`
  from a torchvision COCO checkpoint; the card records the score floor, the checkpoint's
  sha256, the versions and the measured parity: class scores, boxes (relative to the image) and
  mask probabilities, with the same detections, for a fixed input (:func:`maskrcnn_parity` says
  why each is measured as it is).
- Room CNN (:func:`export_room_net`): a trained :class:`~lrognav.models.rooms.RoomNet`, ``rgb``
  in, 19 ``logits`` out; parity on real frames through the runtime's preprocessing.
- CLIP (:func:`export_clip`): the image encoder of an open_clip checkpoint, ``rgb`` (N, 3, S, S)
  float32 in [0, 1] -> ``image_features`` (N, D), with ``MODEL.text.npz`` beside it:
  ``features`` (19, D), the text encoder's output for the prompts of
  :func:`lrognav.models.clip.prompts`, unnormalised, and ``logit_scale`` (exp'd), so that the
  runtime needs neither the text encoder nor a tokenizer; parity on test images.

torchvision and open_clip are imported only by the exports that need them.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from lrognav.categories import GIBSON_OBJECTS, GIBSON_ROOMS, OBJECT_MAP_CHANNELS
from lrognav.errors import LrognavError
from lrognav.inference.inputs import INPUT_NAMES, N_OBJECTS, N_ROOMS, InputSpec, stack_inputs
from lrognav.learning.rooms_frames import RoomFrames
from lrognav.models.clip import (
    DEFAULT_MODEL,
    PROMPT_TEMPLATE,
    ClipExportError,
    ClipImageEncoder,
    load_open_clip,
    prompts,
)
from lrognav.models.maskrcnn import (
    ARCHITECTURE,
    DetectorLimits,
    ExportableMaskRcnn,
    MaskRcnnExportError,
    build_network,
    load_checkpoint,
)
from lrognav.models.rednet import LABEL_NAMES, RedNet, RedNetSegmenter
from lrognav.perception import maskrcnn as maskrcnn_runtime
from lrognav.perception import rooms_onnx
from lrognav.training.cards import CARD_KEY, sha256_file, write_card
from lrognav.training.rooms import TrainResult, TrainRoomsError, input_spec
from lrognav.training.trainer import TrainError, models_api, open_cache
from lrognav.training.trainer import load_checkpoint as load_training_checkpoint

ONNX_OPSET = 17

CARD_FORMAT = "lrognav.model_card/1"  # the goal predictor's
PARITY_EPOCH = 2**31 - 2  # rng stream of the goal predictor's parity examples
EVALUATION_PLACEHOLDER = "_Not evaluated yet: `lrognav eval` fills this section._"
# A later evaluation replaces what lies between these markers of MODEL.md.
EVALUATION_BEGIN = "<!-- evaluation:begin -->"
EVALUATION_END = "<!-- evaluation:end -->"


# ---- shared ------------------------------------------------------------------------------------


def torch_onnx_export(
    module: nn.Module,
    args: tuple[torch.Tensor, ...],
    path: str | Path,
    input_names: tuple[str, ...] | list[str],
    output_names: tuple[str, ...] | list[str],
    dynamic_axes: dict[str, dict[int, str]] | None = None,
    quiet: type[Warning] = DeprecationWarning,
) -> None:
    """``torch.onnx.export`` as every export here calls it: the legacy TorchScript exporter
    (``dynamo=False``, the one this project pins and torchvision's detection models support),
    opset :data:`ONNX_OPSET`; ``dynamic_axes`` by default a batch axis (0) on every input and
    output. Warnings of class ``quiet`` are silenced: the exporter's deprecation notice is
    noise (``Warning``: also the tracer's, for graphs with shape arithmetic)."""
    if dynamic_axes is None:
        dynamic_axes = {n: {0: "batch"} for n in (*input_names, *output_names)}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", quiet)
        torch.onnx.export(
            module,
            args,
            str(path),
            input_names=list(input_names),
            output_names=list(output_names),
            dynamic_axes=dynamic_axes,
            dynamo=False,
            opset_version=ONNX_OPSET,
        )


def _finite(value: object) -> bool:
    return isinstance(value, (int, float)) and math.isfinite(value)


# ---- goal predictor ----------------------------------------------------------------------------


def export_goal_predictor(
    model: nn.Module, path: str | Path, example: dict[str, torch.Tensor]
) -> Path:
    """Write ``model`` (in eval mode) to ONNX the way the runtime reads it: inputs named
    ``INPUT_NAMES``, outputs ``model.output_names``, a dynamic batch axis. ``example``: a batch
    keyed by input name. Inputs the graph does not read (a UNet's tokens, switched-off tokens)
    are dropped by the exporter: feed a session by its ``get_inputs()`` names
    (``ModelInputs.feed(names)``)."""
    missing = [n for n in INPUT_NAMES if n not in example]
    if missing:
        raise ValueError(f"example batch lacks inputs {missing}; it needs {list(INPUT_NAMES)}")
    path = Path(path)
    outputs = list(model.output_names)
    was_training = model.training
    model.eval()
    try:
        torch_onnx_export(model, tuple(example[n] for n in INPUT_NAMES), path, INPUT_NAMES, outputs)
    finally:
        model.train(was_training)
    return path


class ExportError(LrognavError, RuntimeError):
    """A checkpoint that cannot be exported, or an export that disagrees with torch."""


def method_of(config) -> str:
    """The runtime goal backend that reads exactly this model's heads
    (:data:`lrognav.inference.onnx_model.HEADS_OF_METHOD`): object + area is PONI's fusion, object + area +
    O2R LROGNav's. A model with other heads (the object-only ablation) has none."""
    from lrognav.inference.onnx_model import HEADS_OF_METHOD

    decoders = tuple(config.decoders)
    for method, heads in HEADS_OF_METHOD.items():
        if tuple(heads) == decoders:
            return method
    raise ExportError(
        f"no goal backend reads a model with heads {decoders}; known: "
        + "; ".join(f"{m}: {', '.join(h)}" for m, h in HEADS_OF_METHOD.items())
    )


def embedding_tables(model: torch.nn.Module) -> dict[str, np.ndarray]:
    """The room ``(20, D)`` and object ``(15, D)`` tables the model holds ({} without them)."""
    getter = getattr(model, "embedding_tables", None)
    if callable(getter):
        tables = getter() or {}
        return {k: v.detach().float().cpu().numpy() for k, v in tables.items() if v is not None}
    tokens = getattr(model, "token_embed", None)  # lrognav.models.swin_unet.TokenEmbedding
    if tokens is not None:
        # A table exists only when a token that reads it is switched on (rows: learned; table:
        # frozen CLIP buffers).
        clip = getattr(tokens, "clip", False)
        found = {
            "rooms": getattr(tokens, "room_table" if clip else "room_rows", None),
            "objects": getattr(tokens, "object_table" if clip else "object_rows", None),
        }
        return {k: v.detach().float().cpu().numpy() for k, v in found.items() if v is not None}
    rooms = objects = None
    tensors = list(model.named_parameters()) + list(model.named_buffers())
    for name, t in tensors:
        if t.dim() != 2:
            continue
        low = name.lower()
        if rooms is None and "room" in low and t.shape[0] == N_ROOMS + 1:
            rooms = t
        elif objects is None and ("object" in low or "target" in low) and t.shape[0] == N_OBJECTS:
            objects = t
    out = {}
    if rooms is not None:
        out["rooms"] = rooms.detach().float().cpu().numpy()
    if objects is not None:
        out["objects"] = objects.detach().float().cpu().numpy()
    return out


def _examples(cache, n: int, seed: int) -> dict[str, np.ndarray]:
    n = min(int(n), len(cache))
    idx = np.linspace(0, len(cache) - 1, n).round().astype(int) if n > 1 else np.array([0])
    items = [
        cache.example(int(i), np.random.default_rng([seed, PARITY_EPOCH, int(i)]))[0] for i in idx
    ]
    return stack_inputs(items)


def export_checkpoint(
    checkpoint: Path,
    out: Path,
    *,
    val_data: Path | None = None,
    parity_samples: int = 8,
    tolerance: float = 1e-4,
    log=print,
) -> dict:
    """Export the goal-predictor ``checkpoint`` (of :mod:`lrognav.training.trainer`) to ``out``
    and beside it (see the module doc); returns the model card. Fails unless onnxruntime and
    torch agree to ``tolerance`` on every output for real examples of a cache (``val_data``,
    else the run's validation cache, else its training cache)."""
    import onnxruntime as ort

    checkpoint, out = Path(checkpoint), Path(out)
    if not checkpoint.is_file():
        raise ExportError(f"no checkpoint {checkpoint}")
    if parity_samples <= 0:
        raise ExportError(f"--parity-samples must be positive, got {parity_samples}")
    try:
        ckpt = load_training_checkpoint(checkpoint)
    except TrainError as exc:
        raise ExportError(str(exc)) from None
    api = models_api()
    try:
        config = api.ModelConfig.from_dict(ckpt["config"])
    except (TypeError, ValueError, KeyError) as exc:
        raise ExportError(
            f"{checkpoint}: its config is not one this lrognav builds ({exc})"
        ) from None
    name = getattr(config, "name", None) or ckpt.get("config_name")  # "tiny+tokens-target"
    model = api.build_model(config)
    try:
        model.load_state_dict(ckpt["model"])
    except RuntimeError as exc:
        first = str(exc).strip().splitlines()[0]
        raise ExportError(f"{checkpoint}: weights do not fit config {name!r}: {first}") from None
    model.eval()
    spec = InputSpec.from_dict(ckpt["input_spec"])

    # Parity data: the given cache, else the run's validation cache, else its training cache.
    candidates = (
        [val_data]
        if val_data is not None
        else [
            (ckpt.get("val_dataset_meta") or {}).get("path"),
            (ckpt.get("dataset_meta") or {}).get("path"),
        ]
    )
    paths = [Path(p) for p in candidates if p]
    if val_data is not None and not Path(val_data).is_dir():
        raise ExportError(f"parity cache {val_data} is not a folder")
    paths = [p for p in paths if p.is_dir()]
    if not paths:
        raise ExportError(
            "no cache for the parity check: give --val-data CACHE_DIR (the run's caches "
            "are not here)"
        )
    try:
        cache = open_cache(paths[0], "parity cache")
    except TrainError as exc:
        raise ExportError(str(exc)) from None
    if cache.spec.to_dict() != spec.to_dict():
        raise ExportError(
            f"parity cache {paths[0]} holds inputs {cache.spec.to_dict()}, the model was trained "
            f"on {spec.to_dict()}"
        )
    feed_all = _examples(cache, parity_samples, int(ckpt.get("seed", 0)))

    output_names = tuple(model.output_names)
    example = {n: torch.from_numpy(feed_all[n][:2]) for n in INPUT_NAMES}
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp")
    try:
        export_goal_predictor(model, tmp, example)
    except Exception as exc:
        tmp.unlink(missing_ok=True)
        raise ExportError(f"ONNX export failed: {type(exc).__name__}: {exc}") from None
    model.eval()

    # Parity on every example at once (batch of N: the dynamic axis is exercised too).
    session = ort.InferenceSession(str(tmp), providers=["CPUExecutionProvider"])
    declared = [i.name for i in session.get_inputs()]
    got = session.run(list(output_names), {n: feed_all[n] for n in declared})
    with torch.no_grad():
        ref = model(**{n: torch.from_numpy(feed_all[n]) for n in INPUT_NAMES})
    diffs = {
        n: float(np.max(np.abs(ref[n].float().numpy() - g))) if g.size else 0.0
        for n, g in zip(output_names, got, strict=True)
    }
    max_diff = max(diffs.values())
    n_parity = int(feed_all["map"].shape[0])
    if not (max_diff <= tolerance):  # also catches NaN
        tmp.unlink(missing_ok=True)
        worst = max(diffs, key=lambda k: diffs[k] if not math.isnan(diffs[k]) else math.inf)
        raise ExportError(
            f"onnxruntime and torch disagree: max abs diff {max_diff:.3g} (output {worst!r}) "
            f"over {n_parity} examples of {paths[0]}, tolerance {tolerance:g}"
        )
    log(f"parity: max abs diff {max_diff:.3g} over {n_parity} examples ({', '.join(declared)})")

    val_losses = ckpt.get("val_losses")
    data_meta = ckpt.get("dataset_meta") or {}
    hashes = data_meta.get("config_hashes") or [
        s.get("config_hash") for s in data_meta.get("sources", [])
    ]
    card = {
        "format": CARD_FORMAT,
        "method": method_of(config),
        "architecture": getattr(config, "architecture", None),
        "config_name": name,
        "ablation": ckpt.get("ablation"),
        "config": ckpt["config"],
        "config_hash": ckpt.get("config_hash"),
        "input_spec": spec.to_dict(),
        "inputs": declared,
        "outputs": list(output_names),
        "objects": list(GIBSON_OBJECTS),
        "rooms": list(GIBSON_ROOMS),
        "channel_names": list(OBJECT_MAP_CHANNELS),
        "o2r_negative": getattr(config, "o2r_negative", None),
        "dataset_config_hash": hashes[0] if len(hashes) == 1 else hashes,
        "training_samples": data_meta.get("examples"),
        "training_commit": ckpt.get("training_commit", "unknown"),
        "steps": int(ckpt.get("step", 0)),
        "val_losses": val_losses,
        "best_val": ckpt.get("best_val") if _finite(ckpt.get("best_val")) else None,
        "parity": {"max_abs_diff": max_diff, "examples": n_parity, "tolerance": tolerance},
        "opset": ONNX_OPSET,
    }
    if data_meta.get("o2r_score") is not None:
        card["o2r_score"] = data_meta["o2r_score"]  # what the llm_room tokens were built from
    write_card(tmp, card)
    tmp.replace(out)
    digest = sha256_file(out)
    size = out.stat().st_size

    tables = embedding_tables(model)
    npz = out.with_suffix(".embeddings.npz")
    if tables:
        np.savez(npz, **tables)
    else:
        npz.unlink(missing_ok=True)
    md = out.with_suffix(".md")
    md.write_text(model_card_markdown(card, out, digest, size, npz if tables else None, tables))
    log(
        f"wrote {out} ({size / 1e6:.1f} MB, sha256 {digest[:12]}), {md.name}"
        + (f", {npz.name}" if tables else "")
    )
    return {**card, "sha256": digest, "size_bytes": size}


def model_card_markdown(
    card: dict, onnx_path: Path, digest: str, size: int, npz: Path | None, tables: dict
) -> str:
    def losses(values: dict | None) -> str:
        if not values:
            return "none (the run had no validation cache)"
        return ", ".join(f"{k} {v:.5g}" for k, v in values.items())

    hashes = card["dataset_config_hash"]
    hashes = ", ".join(hashes) if isinstance(hashes, list) else str(hashes)
    lines = [
        f"# {onnx_path.name}",
        "",
        f"Goal predictor, method **{card['method']}**, config `{card['config_name']}`"
        + (f" (ablation `{card['ablation']}`)" if card.get("ablation") else "")
        + f", architecture {card['architecture']}.",
        "",
        "## File",
        "",
        f"- size: {size} bytes ({size / 1e6:.2f} MB)",
        f"- sha256: `{digest}`",
        f"- ONNX opset {card['opset']}, dynamic batch axis",
        f"- inputs: {', '.join(card['inputs'])}",
        f"- outputs: {', '.join(card['outputs'])}",
        f"- model card JSON in metadata key `{CARD_KEY}`",
        "- embeddings: "
        + (
            f"`{npz.name}` ({', '.join(f'{k} {v.shape}' for k, v in tables.items())})"
            if npz
            else "none (the model has no embedding tables)"
        ),
        "",
        "## Training",
        "",
        f"- config hash: `{card['config_hash']}`",
        f"- input: {card['input_spec']['input_size_cells']} cells over "
        f"{card['input_spec']['crop_size_cells']} x {card['input_spec']['resolution_m']} m, "
        f"top-{card['input_spec']['top_k_rooms']} LLM rooms",
        f"- data: {card['training_samples']} examples, dataset config hash {hashes}",
        f"- steps: {card['steps']}",
        f"- training commit: `{card['training_commit']}`",
        f"- validation losses (last): {losses(card['val_losses'])}",
        f"- best total validation loss: {card['best_val']}",
        "",
        "## Parity",
        "",
        f"onnxruntime vs torch: max abs diff {card['parity']['max_abs_diff']:.3g} over "
        f"{card['parity']['examples']} real examples (tolerance {card['parity']['tolerance']:g}).",
        "",
        "## Evaluation",
        "",
        EVALUATION_BEGIN,
        EVALUATION_PLACEHOLDER,
        EVALUATION_END,
        "",
    ]
    return "\n".join(lines)


# ---- RedNet ------------------------------------------------------------------------------------

SEGMENTER_CARD_FORMAT = "lrognav.segmenter_card/1"
REDNET_INPUTS = ("rgb", "depth_m")
REDNET_OUTPUTS = ("logits",)


class ExportParityError(LrognavError, RuntimeError):
    """onnxruntime and torch disagree on the exported RedNet logits beyond the tolerance."""


def export_rednet(
    net: RedNet,
    path: str | Path,
    card: dict[str, Any] | None = None,
    *,
    parity_inputs: tuple[torch.Tensor, torch.Tensor] | None = None,
    tolerance: float = 1e-4,
) -> dict[str, Any]:
    """Write ``net`` (wrapped in :class:`~lrognav.models.rednet.RedNetSegmenter`) to ONNX with
    the model card (``card`` added to what the export records) in its metadata, after checking
    that onnxruntime's logits match torch's to ``tolerance`` on ``parity_inputs`` (default: two
    random frames, batch 2, so the dynamic batch axis is exercised). Returns the card as
    written."""
    import onnxruntime as ort

    path = Path(path)
    cfg = net.config
    model = RedNetSegmenter(net).eval()
    if parity_inputs is None:
        g = torch.Generator().manual_seed(0)
        h, w = cfg.input_height, cfg.input_width
        rgb = torch.rand(2, 3, h, w, generator=g) * 255
        depth = torch.rand(2, 1, h, w, generator=g) * cfg.depth_max_m
        depth[:, :, : h // 8] = 0.0  # some "no reading" pixels
        parity_inputs = (rgb, depth)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    was_training = net.training
    try:
        with torch.no_grad():
            torch_onnx_export(model, parity_inputs, tmp, REDNET_INPUTS, REDNET_OUTPUTS)
        with torch.no_grad():
            ref = model(*parity_inputs).numpy()
        session = ort.InferenceSession(str(tmp), providers=["CPUExecutionProvider"])
        got = session.run(
            list(REDNET_OUTPUTS),
            {n: t.numpy() for n, t in zip(REDNET_INPUTS, parity_inputs, strict=True)},
        )[0]
        diff = float(abs(ref - got).max())
        if not diff <= tolerance:  # also NaN
            raise ExportParityError(
                f"onnxruntime and torch logits differ by {diff:.3g} (tolerance {tolerance:g})"
            )
        full = {
            "format": SEGMENTER_CARD_FORMAT,
            "task": "segmentation",
            "architecture": "rednet",
            "config_name": cfg.name,
            "config": cfg.to_dict(),
            "config_hash": cfg.config_hash(),
            "inputs": list(REDNET_INPUTS),
            "outputs": list(REDNET_OUTPUTS),
            "input_width": cfg.input_width,
            "input_height": cfg.input_height,
            "labels": cfg.labels(),
            "label_names": list(LABEL_NAMES),
            "opset": ONNX_OPSET,
            "parity": {
                "max_abs_diff": diff,
                "examples": int(parity_inputs[0].shape[0]),
                "tolerance": tolerance,
            },
            **dict(card or {}),
        }
        write_card(tmp, full)
        tmp.replace(path)
    finally:
        tmp.unlink(missing_ok=True)
        net.train(was_training)
    return full


# ---- Mask R-CNN --------------------------------------------------------------------------------

MASKRCNN_INPUT = maskrcnn_runtime.INPUT_NAME
MASKRCNN_OUTPUTS = maskrcnn_runtime.OUTPUT_NAMES


def maskrcnn_example_image(height: int = 240, width: int = 320, seed: int = 0) -> torch.Tensor:
    """A fixed input for the parity check: smooth random shapes, not noise, so that the RPN's
    proposals spread like they do on a photograph."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
    image = np.zeros((3, height, width), np.float32) + rng.random((3, 1, 1), dtype=np.float32)
    for _ in range(8):
        cy, cx = rng.random(2) * (height, width)
        r = (0.1 + 0.25 * rng.random()) * min(height, width)
        blob = ((yy - cy) ** 2 + (xx - cx) ** 2) < r**2
        image[:, blob] = rng.random((3, 1), dtype=np.float32)
    return torch.from_numpy(image)[None]


def maskrcnn_eager_outputs(
    module: ExportableMaskRcnn, image: torch.Tensor
) -> dict[str, np.ndarray]:
    with torch.inference_mode():
        values = module(image)
    return {name: v.numpy() for name, v in zip(MASKRCNN_OUTPUTS, values, strict=True)}


def maskrcnn_eager_masks(
    module: ExportableMaskRcnn, image: torch.Tensor, boxes: np.ndarray, labels: np.ndarray
) -> np.ndarray:
    """torch's mask probabilities (N, 1, 28, 28) for given detections (network pixels)."""
    from torchvision.models.detection.roi_heads import maskrcnn_inference

    model = module.model
    with torch.inference_mode():
        x = model.transform.normalize(image[0])
        padded = model.transform.batch_images([x], size_divisible=model.transform.size_divisible)
        features = model.backbone(padded)
        pooled = model.roi_heads.mask_roi_pool(
            features, [torch.from_numpy(boxes)], [tuple(image.shape[-2:])]
        )
        logits = model.roi_heads.mask_predictor(model.roi_heads.mask_head(pooled))
        return maskrcnn_inference(logits, [torch.from_numpy(labels)])[0].numpy()


def maskrcnn_parity(
    module: ExportableMaskRcnn, image: torch.Tensor, onnx: dict[str, np.ndarray]
) -> dict[str, float | int | bool]:
    """How far onnxruntime's outputs ``onnx`` are from torch eager's for ``image``.

    - ``labels_equal``: the same detections in the same order;
    - ``scores_max_abs``: class probabilities (the softmax of the box head's logits);
    - ``boxes_max_abs_px`` and ``boxes_max_abs_rel`` (over the image's long side): a float32
      pixel coordinate near 1000 px resolves only ~6e-5 px, and the box regression's exp()
      amplifies the backbone's rounding, so the gate is on the relative figure;
    - ``masks_max_abs``: mask probabilities, torch's computed on onnxruntime's boxes, so that
      the number measures the mask head rather than the box difference fed through it (with
      random weights mask logits reach ~100 and a 1e-3 px box shift moves them by ~1e-3);
      ``masks_end_to_end_max_abs``: the plain difference, for the record.
    """
    eager = maskrcnn_eager_outputs(module, image)
    out: dict[str, float | int | bool] = {"detections": int(eager["scores"].shape[0])}
    if any(eager[k].shape != onnx[k].shape for k in MASKRCNN_OUTPUTS):
        shapes = {k: (eager[k].shape, onnx[k].shape) for k in MASKRCNN_OUTPUTS}
        raise MaskRcnnExportError(f"onnxruntime and torch disagree on output shapes: {shapes}")
    out["labels_equal"] = bool(np.array_equal(eager["labels"], onnx["labels"]))

    def max_abs(a: np.ndarray, b: np.ndarray) -> float:
        return float(np.abs(a.astype(np.float64) - b).max()) if a.size else 0.0

    out["scores_max_abs"] = max_abs(eager["scores"], onnx["scores"])
    out["boxes_max_abs_px"] = max_abs(eager["boxes"], onnx["boxes"])
    out["boxes_max_abs_rel"] = out["boxes_max_abs_px"] / max(image.shape[-2:])
    masks = maskrcnn_eager_masks(module, image, onnx["boxes"], onnx["labels"])
    out["masks_max_abs"] = max_abs(masks, onnx["masks"])
    out["masks_end_to_end_max_abs"] = max_abs(eager["masks"], onnx["masks"])
    return out


MASKRCNN_GATED: tuple[str, ...] = ("scores_max_abs", "boxes_max_abs_rel", "masks_max_abs")


def run_maskrcnn_onnx(path: Path, image: torch.Tensor) -> dict[str, np.ndarray]:
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.intra_op_num_threads = 1
    options.log_severity_level = 3
    session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
    values = session.run(list(MASKRCNN_OUTPUTS), {MASKRCNN_INPUT: image.numpy()})
    return dict(zip(MASKRCNN_OUTPUTS, values, strict=True))


def _trace(module: ExportableMaskRcnn, image: torch.Tensor, path: Path) -> None:
    # The tracer's warnings (shape arithmetic in torchvision) are noise here too.
    torch_onnx_export(
        module,
        (image,),
        path,
        [MASKRCNN_INPUT],
        MASKRCNN_OUTPUTS,
        dynamic_axes={
            MASKRCNN_INPUT: {2: "height", 3: "width"},
            **{name: {0: "detections"} for name in MASKRCNN_OUTPUTS},
        },
        quiet=Warning,
    )


# The parity graph keeps every detection (score floor 0) of this many proposals: enough rows to
# compare whatever the weights (random ones score ~1/91 everywhere), few enough for a fast NMS.
MASKRCNN_PARITY_PROPOSALS = 100


def export_maskrcnn(
    checkpoint: str | Path,
    out: str | Path,
    limits: DetectorLimits | None = None,
    tolerance: float = 1e-4,
    parity_size: tuple[int, int] = (240, 320),
) -> dict[str, Any]:
    """Export ``checkpoint`` to ``out``; returns the card (with the measured ``parity``).

    The parity gate runs on a second export of the same weights with score floor 0 and
    :data:`MASKRCNN_PARITY_PROPOSALS` proposals, so that it compares many detections for any
    checkpoint (the exported graph itself may keep none of the parity image's at its floor). The
    exported graph's own agreement is recorded beside it (``parity_exported``), not gated: with
    random weights and a floor near 0 its thousands of candidates score ~1/91 each, and where
    two nearly tie the two runtimes may keep different boxes of one class.
    :class:`MaskRcnnExportError` for a bad checkpoint or a parity worse than ``tolerance``."""
    import torchvision

    checkpoint, out = Path(checkpoint), Path(out)
    limits = limits or DetectorLimits()
    model = load_checkpoint(checkpoint, limits)
    probe = build_network(
        DetectorLimits(
            score_floor=0.0,
            proposals=min(limits.proposals, MASKRCNN_PARITY_PROPOSALS),
            detections_per_image=limits.detections_per_image,
            nms_iou=limits.nms_iou,
        )
    )
    probe.load_state_dict(model.state_dict())
    image = maskrcnn_example_image(*parity_size)
    out.parent.mkdir(parents=True, exist_ok=True)
    probe_path = out.with_name(out.name + ".parity.onnx")
    try:
        _trace(ExportableMaskRcnn(probe).eval(), image, probe_path)
        measured = maskrcnn_parity(
            ExportableMaskRcnn(probe).eval(), image, run_maskrcnn_onnx(probe_path, image)
        )
    finally:
        probe_path.unlink(missing_ok=True)
    module = ExportableMaskRcnn(model).eval()
    _trace(module, image, out)
    exported = maskrcnn_parity(module, image, run_maskrcnn_onnx(out, image))
    worst = max(float(measured[k]) for k in MASKRCNN_GATED)
    if measured["detections"] == 0 or not measured["labels_equal"] or worst > tolerance:
        out.unlink(missing_ok=True)
        raise MaskRcnnExportError(
            f"onnxruntime disagrees with torch beyond {tolerance} ({', '.join(MASKRCNN_GATED)}) or "
            f"compared nothing: {measured}"
        )
    card = {
        "format": maskrcnn_runtime.CARD_FORMAT,
        "architecture": ARCHITECTURE,
        "num_classes": maskrcnn_runtime.NUM_CLASSES,
        "labels": "coco_category_id",
        "mask_size_px": maskrcnn_runtime.MASK_SIZE_PX,
        "score_floor": limits.score_floor,
        "proposals": limits.proposals,
        "detections_per_image": limits.detections_per_image,
        "nms_iou": limits.nms_iou,
        "size_divisible": int(model.transform.size_divisible),
        "trained_min_size": int(model.transform.min_size[-1]),
        "trained_max_size": int(model.transform.max_size),
        "checkpoint": checkpoint.name,
        "checkpoint_sha256": sha256_file(checkpoint),
        "torch": torch.__version__,
        "torchvision": torchvision.__version__,
        "parity": {
            "input_hw": list(parity_size),
            "tolerance": tolerance,
            "proposals": probe.rpn.post_nms_top_n(),
            **measured,
        },
        "parity_exported": exported,
    }
    write_card(out, card)
    return card


# ---- room CNN ----------------------------------------------------------------------------------


def export_room_net(
    result: TrainResult,
    path: str | Path,
    parity_frames: RoomFrames,
    record: dict[str, Any],
    tolerance: float = 1e-4,
    n_parity: int = 32,
) -> dict[str, Any]:
    """Write the trained :class:`~lrognav.models.rooms.RoomNet` of ``result`` to ``path`` (.onnx
    with the room model card, ``record`` added) and check it against torch on up to
    ``n_parity`` real frames; returns the card. :class:`~lrognav.training.rooms.TrainRoomsError`
    when they differ by more than ``tolerance`` on any logit."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    config = result.config
    model = result.model.eval()
    example = torch.zeros(1, 3, config.height, config.width)
    torch_onnx_export(model, (example,), path, ["rgb"], ["logits"])
    spec = input_spec(config)
    card: dict[str, Any] = {
        "format": rooms_onnx.CARD_FORMAT,
        "kind": "trained",
        "rooms": list(GIBSON_ROOMS),
        "input": asdict(spec),
        "output": "logits",
        "network": "RoomNet (lrognav.models.rooms)",
        "config": {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(config).items()},
        "parameters": int(sum(p.numel() for p in model.parameters())),
        **record,
    }
    write_card(path, card)
    card["parity_max_abs"] = room_net_parity(model, path, parity_frames, n_parity, tolerance)
    return card


def room_net_parity(
    model: nn.Module, path: Path, frames: RoomFrames, n: int, tolerance: float
) -> float:
    """Largest |onnxruntime - torch| over the logits of the first ``n`` frames, each through the
    runtime's own preprocessing; :class:`TrainRoomsError` above ``tolerance``."""
    runtime = rooms_onnx.OnnxRoomModel.load(path, "trained", threads=1)
    worst = 0.0
    for rgb in frames.rgb[:n]:
        x = rooms_onnx.image_input(rgb, runtime.spec)
        with torch.no_grad():
            want = model(torch.from_numpy(x)).numpy()[0]
        got = runtime.raw_output(rgb)
        worst = max(worst, float(np.abs(got - want).max()))
    if not worst <= tolerance:
        raise TrainRoomsError(f"{path}: onnxruntime and torch differ by {worst:.3g} > {tolerance}")
    return worst


# ---- CLIP --------------------------------------------------------------------------------------

# open_clip's resize modes -> the runtime's (lrognav.perception.rooms_onnx.ImageInputSpec.resize)
_RESIZE_OF_MODE = {"shortest": "shorter_side_crop", "squash": "stretch"}


def export_clip(
    checkpoint: str | Path,
    out: str | Path,
    model_name: str = DEFAULT_MODEL,
    model_config: str | Path | None = None,
    tolerance: float = 1e-4,
    parity_images: list[np.ndarray] | None = None,
) -> dict[str, Any]:
    """Write the image encoder of open_clip ``checkpoint`` to ``out`` (.onnx, the room model
    card in its metadata) and the prompts' text features to ``out``'s ``.text.npz``; returns the
    card (with the measured parity). :class:`~lrognav.models.clip.ClipExportError` for a bad
    checkpoint or a parity failure."""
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
    spec = rooms_onnx.ImageInputSpec("rgb", size, size, resize, kernel)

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

    encoder = ClipImageEncoder(model, tuple(cfg["mean"]), tuple(cfg["std"])).eval()
    example = torch.rand(1, 3, size, size)
    torch_onnx_export(encoder, (example,), out, ["rgb"], ["image_features"], quiet=Warning)
    card = {
        "format": rooms_onnx.CARD_FORMAT,
        "kind": "clip",
        "rooms": list(GIBSON_ROOMS),
        "input": asdict(spec),
        "output": "image_features",
        "model_name": model_name,
        "checkpoint": Path(checkpoint).name,
        "checkpoint_sha256": sha256_file(Path(checkpoint)),
        "prompt_template": PROMPT_TEMPLATE,
        "prompts": prompts(),
        "text_features": text_path.name,
        "text_features_sha256": sha256_file(text_path),
        "embed_dim": int(text.shape[1]),
        "logit_scale": logit_scale,
        "open_clip_version": open_clip.__version__,
        "torch_version": torch.__version__,
    }
    write_card(out, card)
    card["parity_max_abs"] = clip_parity(encoder, out, parity_images, tolerance)
    return card


def _clip_test_images(seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    noise = rng.integers(0, 256, (120, 160, 3), dtype=np.uint8)
    ramp = np.broadcast_to(np.linspace(0, 255, 640, dtype=np.float32), (480, 640))
    gradient = np.stack([ramp, ramp[::-1], np.full_like(ramp, 90.0)], -1).astype(np.uint8)
    return [noise, gradient]


def clip_parity(
    encoder: nn.Module, path: Path, images: list[np.ndarray] | None, tolerance: float
) -> float:
    """Largest |onnxruntime - torch| over the image features of ``images`` (each through the
    runtime's preprocessing); :class:`ClipExportError` above ``tolerance``."""
    runtime = rooms_onnx.OnnxRoomModel.load(path, "clip", threads=1)
    worst = 0.0
    for rgb in images if images is not None else _clip_test_images():
        x = rooms_onnx.image_input(rgb, runtime.spec)
        with torch.no_grad():
            want = encoder(torch.from_numpy(x)).numpy()[0]
        got = runtime.raw_output(rgb)
        worst = max(worst, float(np.abs(got - want).max()))
    if not worst <= tolerance:
        raise ClipExportError(f"{path}: onnxruntime and torch differ by {worst:.3g} > {tolerance}")
    return worst
