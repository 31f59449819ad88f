"""A training checkpoint -> ONNX model, model card, embedding tables, parity check.

Consumes a checkpoint of :mod:`lrognav.training.trainer` and (for the parity check) a training
cache; produces beside ``MODEL.onnx``:

- ``MODEL.onnx``: opset 17, dynamic batch axis, inputs named as
  :data:`~lrognav.inference.inputs.INPUT_NAMES` (an input the network never reads, e.g. the
  tokens of a UNet, may be dropped by the exporter: the runtime feeds only declared inputs),
  outputs named ``model.output_names``; the model card JSON in metadata key
  :data:`CARD_KEY`;
- ``MODEL.embeddings.npz``: ``rooms`` ``(20, D)`` and ``objects`` ``(15, D)`` as the model holds
  them (only for models with embedding tables);
- ``MODEL.md``: the card for people: data, steps, validation losses, parity, size, sha256 of the
  ``.onnx`` (which cannot be inside it) and an "Evaluation" section a later evaluation fills
  (between :data:`EVALUATION_BEGIN` and :data:`EVALUATION_END`).

The export fails unless onnxruntime and torch agree to ``tolerance`` (1e-4) on every output for
real examples of a cache.
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import numpy as np
import torch

from lrognav.categories import GIBSON_OBJECTS, GIBSON_ROOMS, OBJECT_MAP_CHANNELS
from lrognav.inference.inputs import INPUT_NAMES, N_OBJECTS, N_ROOMS, InputSpec, stack_inputs
from lrognav.training.trainer import TrainError, load_checkpoint, models_api, open_cache

CARD_KEY = "lrognav.model_card"
CARD_FORMAT = "lrognav.model_card/1"
OPSET = 17  # lrognav.models.ONNX_OPSET
PARITY_EPOCH = 2**31 - 2  # rng stream of the parity examples
EVALUATION_PLACEHOLDER = "_Not evaluated yet: `lrognav eval` fills this section._"
# A later evaluation replaces what lies between these markers of MODEL.md.
EVALUATION_BEGIN = "<!-- evaluation:begin -->"
EVALUATION_END = "<!-- evaluation:end -->"


class ExportError(RuntimeError):
    """A checkpoint that cannot be exported, or an export that disagrees with torch."""


def method_of(config) -> str:  # noqa: ANN001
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


def _examples(cache, n: int, seed: int) -> dict[str, np.ndarray]:  # noqa: ANN001
    n = min(int(n), len(cache))
    idx = np.linspace(0, len(cache) - 1, n).round().astype(int) if n > 1 else np.array([0])
    items = [
        cache.example(int(i), np.random.default_rng([seed, PARITY_EPOCH, int(i)]))[0] for i in idx
    ]
    return stack_inputs(items)


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with Path(path).open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def export_checkpoint(  # noqa: C901, PLR0912, PLR0915
    checkpoint: Path,
    out: Path,
    *,
    val_data: Path | None = None,
    parity_samples: int = 8,
    tolerance: float = 1e-4,
    log=print,  # noqa: ANN001
) -> dict:
    """Export ``checkpoint`` to ``out`` (see the module doc); returns the model card."""
    import onnx
    import onnxruntime as ort

    checkpoint, out = Path(checkpoint), Path(out)
    if not checkpoint.is_file():
        raise ExportError(f"no checkpoint {checkpoint}")
    if parity_samples <= 0:
        raise ExportError(f"--parity-samples must be positive, got {parity_samples}")
    try:
        ckpt = load_checkpoint(checkpoint)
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
        api.export_onnx(model, tmp, example)  # the one export: lrognav.models.export_onnx
    except Exception as exc:  # noqa: BLE001 - the exporter raises many kinds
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
        "opset": OPSET,
    }
    if data_meta.get("o2r_score") is not None:
        card["o2r_score"] = data_meta["o2r_score"]  # what the llm_room tokens were built from
    proto = onnx.load(str(tmp))
    del proto.metadata_props[:]
    entry = proto.metadata_props.add()
    entry.key, entry.value = CARD_KEY, json.dumps(card, sort_keys=True)
    onnx.save(proto, str(tmp))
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


def _finite(value: object) -> bool:
    return isinstance(value, (int, float)) and math.isfinite(value)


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
