"""Train the RedNet segmenter on rendered frames: training, evaluation, export.

Consumes house specs (``procedural:A-B``, ``gibson-training``, ``gibson:NAME``, as
``lrognav dataset build`` reads them) and produces, in ``out_dir``:

- ``frames/`` (or ``cache_dir``): the frame cache of :mod:`lrognav.learning.segmenter_frames`
  (one ``.npz`` per house and frame setting, rendered once, reused by a rerun);
- ``last.pt``: our RedNet checkpoint (:func:`lrognav.models.rednet.save_checkpoint`) with the
  optimiser, the step and the options; a rerun of the same command resumes it;
- ``train_log.csv``: step, epoch, lr, loss, frames/s, wall seconds;
- ``eval.json``: per-class IoU and mIoU on the evaluation houses' frames (torch and the exported
  ONNX through the runtime backend);
- the ONNX model (``rednet-small.onnx`` unless told), its card in the metadata, and ``.md``
  beside it: data, steps, losses, evaluation, sha256.

Training: Adam, cosine learning-rate decay, RedNet's deep-supervision cross-entropy with class
weights ``min(10, sqrt(f_none / f_c))`` from the training labels, horizontal flips.
Evaluation: one confusion matrix over every pixel of the evaluation frames at the network's
input size; IoU_c = TP / (TP + FP + FN); mIoU over the object classes present in the ground
truth (``none`` reported apart, as it dominates).
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from lrognav.categories import LABEL_NONE
from lrognav.errors import LrognavError
from lrognav.learning.dataset import HousePaths
from lrognav.learning.segmenter_frames import (
    SegmenterFrames,
    SegmenterFrameSettings,
    load_frames,
)

LOG_CSV = "train_log.csv"
LAST = "last.pt"
EVAL_JSON = "eval.json"
DEFAULT_MODEL_NAME = "rednet-small.onnx"
MAX_CLASS_WEIGHT = 10.0


class SegmenterTrainError(LrognavError, RuntimeError):
    """Training that cannot start or go on; the message says why."""


# ---- metrics ----------------------------------------------------------------------------------


def confusion(pred: np.ndarray, truth: np.ndarray, n: int) -> np.ndarray:
    """(n, n) int64 counts, rows truth, columns prediction."""
    idx = truth.astype(np.int64).ravel() * n + pred.astype(np.int64).ravel()
    return np.bincount(idx, minlength=n * n).reshape(n, n)


def iou_report(matrix: np.ndarray, names: Sequence[str]) -> dict[str, Any]:
    """Per-class IoU (None where the class is in neither truth nor prediction), the mIoU over
    the object classes present in the truth, and the same with ``none`` included."""
    tp = np.diag(matrix).astype(np.float64)
    fp = matrix.sum(axis=0) - tp
    fn = matrix.sum(axis=1) - tp
    union = tp + fp + fn
    iou = {
        name: (float(tp[c] / union[c]) if union[c] > 0 else None) for c, name in enumerate(names)
    }
    present = [c for c in range(len(names)) if matrix[c].sum() > 0]
    objects = [c for c in present if c != LABEL_NONE]
    return {
        "iou": iou,
        "miou_objects": float(np.mean([tp[c] / union[c] for c in objects])) if objects else None,
        "miou_with_none": float(np.mean([tp[c] / union[c] for c in present])) if present else None,
        "pixel_accuracy": float(tp.sum() / max(1, matrix.sum())),
        "classes_present": [names[c] for c in present],
        "pixels": int(matrix.sum()),
        "truth_pixels": {names[c]: int(matrix[c].sum()) for c in present},
    }


# ---- training ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class SegmenterTrainOptions:
    out_dir: Path
    train_houses: tuple[str, ...]
    eval_houses: tuple[str, ...]
    frames: SegmenterFrameSettings = SegmenterFrameSettings()
    eval_frames_per_house: int = 40
    cache_dir: Path | None = None
    config: str = "small"
    steps: int = 6000
    batch_size: int = 8
    lr: float = 1e-3
    seed: int = 0
    threads: int | None = 1
    max_minutes: float | None = None
    log_every: int = 25
    progress: bool = True
    export_path: Path | None = None
    paths: HousePaths = HousePaths()

    def __post_init__(self) -> None:
        for name in ("steps", "batch_size", "log_every", "eval_frames_per_house"):
            if getattr(self, name) < 1:
                raise ValueError(
                    f"{name.replace('_', '-')} must be >= 1, got {getattr(self, name)}"
                )
        if self.lr <= 0:
            raise ValueError(f"lr must be positive, got {self.lr}")
        if self.max_minutes is not None and self.max_minutes <= 0:
            raise ValueError(f"max-minutes must be positive, got {self.max_minutes}")

    def resumable(self) -> dict[str, Any]:
        """What must not change between a run and its resumption (``steps`` may grow: the
        cosine schedule then follows the new total from the step reached)."""
        return {
            "config": self.config,
            "batch_size": self.batch_size,
            "lr": self.lr,
            "seed": self.seed,
            "train_houses": list(self.train_houses),
            "frames": json.loads(json.dumps(dataclasses.asdict(self.frames), default=str)),
        }


def class_weights(labels: np.ndarray, n: int) -> np.ndarray:
    counts = np.bincount(labels.ravel(), minlength=n).astype(np.float64)
    freq = counts / max(1.0, counts.sum())
    weights = np.ones(n)
    none = max(freq[LABEL_NONE], 1e-12)
    seen = freq > 0
    weights[seen] = np.minimum(MAX_CLASS_WEIGHT, np.sqrt(none / freq[seen]))
    weights[LABEL_NONE] = 1.0
    return weights.astype(np.float32)


class _Log:
    FIELDS = ("step", "epoch", "lr", "loss", "frames_per_s", "wall_s")

    def __init__(self, path: Path, resume_step: int) -> None:
        self.path = path
        rows = []
        if path.is_file() and resume_step > 0:
            with path.open() as f:
                rows = [r for r in csv.DictReader(f) if int(r["step"]) <= resume_step]
        with path.open("w", newline="") as f:
            writer = csv.DictWriter(f, self.FIELDS)
            writer.writeheader()
            writer.writerows(rows)
        self.rows = rows

    def add(self, row: dict[str, Any]) -> None:
        self.rows.append(row)
        with self.path.open("a", newline="") as f:
            csv.DictWriter(f, self.FIELDS).writerow(row)


def predict(model, frames: SegmenterFrames, batch_size: int = 16) -> np.ndarray:
    """Argmax channels of a torch :class:`RedNetSegmenter` for every frame."""
    import torch

    out = np.empty(frames.labels.shape, np.uint8)
    model.eval()
    with torch.no_grad():
        for i in range(0, len(frames), batch_size):
            rgb = torch.from_numpy(frames.rgb[i : i + batch_size]).permute(0, 3, 1, 2).float()
            depth = torch.from_numpy(frames.depth_m[i : i + batch_size])[:, None]
            out[i : i + batch_size] = model(rgb, depth).argmax(1).numpy().astype(np.uint8)
    return out


def train_segmenter(opts: SegmenterTrainOptions, log: Callable[[str], None] = print) -> dict:
    """Frames, training (resumable), evaluation, export; returns the evaluation report."""
    import torch

    from lrognav.models.rednet import N_LABELS, RedNetSegmenter, rednet_config

    if opts.threads:
        torch.set_num_threads(int(opts.threads))
    out = Path(opts.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    try:
        cfg = rednet_config(opts.config)
    except ValueError as exc:
        raise SegmenterTrainError(str(exc)) from None
    if (cfg.input_width, cfg.input_height) != (opts.frames.input_width, opts.frames.input_height):
        raise SegmenterTrainError(
            f"frames are {opts.frames.input_width}x{opts.frames.input_height}, config "
            f"{cfg.name!r} reads {cfg.input_width}x{cfg.input_height}"
        )
    train, evaluation = _train_and_eval_frames(opts, out, log)
    net, optimiser, step, wall_before = _network(opts, cfg, out / LAST, log)
    model = RedNetSegmenter(net)
    weights = torch.from_numpy(class_weights(train.labels, N_LABELS))
    csv_log = _Log(out / LOG_CSV, step)
    step, stopped, wall_s = _train_steps(
        opts, model, optimiser, train, weights, csv_log, step, wall_before, out / LAST
    )
    log(
        f"trained to step {step} of {opts.steps} ({stopped or 'done'}), {wall_s / 60:.1f} min "
        f"in all"
    )
    return _evaluate_and_export(
        opts, out, model, train, evaluation, csv_log, step, stopped, wall_s, log
    )


def _train_and_eval_frames(
    opts: SegmenterTrainOptions, out: Path, log: Callable[[str], None]
) -> tuple[SegmenterFrames, SegmenterFrames]:
    """The training houses' frames and the evaluation houses' (their own count, seed + 1)."""
    cache = Path(opts.cache_dir) if opts.cache_dir else out / "frames"
    train = load_frames(opts.train_houses, opts.frames, cache, opts.paths, log, opts.progress)
    eval_settings = dataclasses.replace(
        opts.frames, frames_per_house=opts.eval_frames_per_house, seed=opts.frames.seed + 1
    )
    evaluation = load_frames(opts.eval_houses, eval_settings, cache, opts.paths, log, opts.progress)
    overlap = sorted(set(opts.train_houses) & set(opts.eval_houses))
    if overlap:
        raise SegmenterTrainError(f"houses {overlap} are in both the training and evaluation sets")
    return train, evaluation


def _network(
    opts: SegmenterTrainOptions, cfg: Any, last: Path, log: Callable[[str], None]
) -> tuple[Any, Any, int, float]:
    """``(net, optimiser, step, wall s before)``: fresh (seeded), or resumed from ``last``."""
    import torch

    from lrognav.models.rednet import RedNet, load_rednet

    torch.manual_seed(opts.seed)
    net = RedNet(cfg)
    optimiser = torch.optim.Adam(net.parameters(), lr=opts.lr)
    step, wall_before = 0, 0.0
    if last.is_file():
        resumed, info = load_rednet(last)
        meta = info["meta"]
        if meta.get("options") != opts.resumable():
            raise SegmenterTrainError(
                f"{last} was trained with other settings ({meta.get('options')}); use another "
                "--out or the same settings"
            )
        net = resumed
        optimiser = torch.optim.Adam(net.parameters(), lr=opts.lr)
        optimiser.load_state_dict(meta["optimizer"])
        step, wall_before = int(meta["step"]), float(meta.get("wall_s", 0.0))
        log(f"resuming {last} at step {step}")
    return net, optimiser, step, wall_before


def _save(
    last: Path, model, optimiser, opts: SegmenterTrainOptions, step: int, wall_s: float
) -> None:
    from lrognav.models.rednet import save_checkpoint

    save_checkpoint(
        last,
        model.net,
        step=step,
        wall_s=wall_s,
        optimizer=optimiser.state_dict(),
        options=opts.resumable(),
    )


def _train_steps(
    opts: SegmenterTrainOptions,
    model,  # RedNetSegmenter
    optimiser,
    train: SegmenterFrames,
    weights,  # class weights, a tensor
    csv_log: _Log,
    step: int,
    wall_before: float,
    last: Path,
) -> tuple[int, str | None, float]:
    """Train from ``step`` to ``opts.steps`` (or the time limit), logging and checkpointing
    every ``log_every`` steps and at the end; ``(step reached, why it stopped early or None,
    wall s in all)``."""
    import torch

    from lrognav.models.rednet import deep_supervision_loss

    n = len(train)
    per_epoch = max(1, n // opts.batch_size)
    t0 = time.perf_counter()
    deadline = t0 + opts.max_minutes * 60 if opts.max_minutes else None
    bar = None
    if opts.progress:
        from tqdm import tqdm

        bar = tqdm(total=opts.steps, initial=step, unit="step", desc="train", dynamic_ncols=True)
    stopped = None
    window_loss, window_frames, window_t = [], 0, time.perf_counter()
    model.train()
    while step < opts.steps:
        if deadline is not None and time.perf_counter() > deadline:
            stopped = f"--max-minutes {opts.max_minutes}"
            break
        epoch, k = divmod(step, per_epoch)
        order = np.random.default_rng([opts.seed, epoch]).permutation(n)
        idx = np.sort(order[k * opts.batch_size : (k + 1) * opts.batch_size])
        rng = np.random.default_rng([opts.seed, epoch, k, 1])
        flip = rng.random(len(idx)) < 0.5
        rgb = train.rgb[idx].copy()
        depth = train.depth_m[idx].copy()
        labels = train.labels[idx].copy()
        rgb[flip], depth[flip], labels[flip] = (
            rgb[flip][:, :, ::-1],
            depth[flip][:, :, ::-1],
            labels[flip][:, :, ::-1],
        )
        lr = opts.lr * 0.5 * (1.0 + math.cos(math.pi * step / opts.steps))
        for group in optimiser.param_groups:
            group["lr"] = lr
        outputs = model.forward_train(
            torch.from_numpy(rgb).permute(0, 3, 1, 2).float(),
            torch.from_numpy(depth)[:, None],
        )
        loss = deep_supervision_loss(outputs, torch.from_numpy(labels).long(), weights)
        optimiser.zero_grad(set_to_none=True)
        loss.backward()
        optimiser.step()
        step += 1
        window_loss.append(loss.item())
        window_frames += len(idx)
        if bar is not None:
            bar.update(1)
            bar.set_postfix_str(f"loss {window_loss[-1]:.3f}")
        if step % opts.log_every == 0 or step == opts.steps:
            now = time.perf_counter()
            csv_log.add(
                {
                    "step": step,
                    "epoch": f"{step / per_epoch:.3f}",
                    "lr": f"{lr:.6g}",
                    "loss": f"{np.mean(window_loss):.5f}",
                    "frames_per_s": f"{window_frames / max(1e-9, now - window_t):.2f}",
                    "wall_s": f"{wall_before + now - t0:.1f}",
                }
            )
            window_loss, window_frames, window_t = [], 0, now
            _save(last, model, optimiser, opts, step, wall_before + now - t0)
    if bar is not None:
        bar.close()
    wall_s = wall_before + time.perf_counter() - t0
    _save(last, model, optimiser, opts, step, wall_s)
    return step, stopped, wall_s


def _evaluate_and_export(
    opts: SegmenterTrainOptions,
    out: Path,
    model,  # RedNetSegmenter
    train: SegmenterFrames,
    evaluation: SegmenterFrames,
    csv_log: _Log,
    step: int,
    stopped: str | None,
    wall_s: float,
    log: Callable[[str], None],
) -> dict:
    """IoUs of torch on the evaluation frames, the export (card, ``.md``), the exported file's
    IoUs through the runtime backend, ``eval.json``; returns the report."""
    import torch

    from lrognav.models.rednet import LABEL_NAMES, N_LABELS
    from lrognav.training.export import export_rednet

    model.eval()
    matrix = confusion(predict(model, evaluation), evaluation.labels, N_LABELS)
    torch_report = iou_report(matrix, LABEL_NAMES)
    onnx_path = Path(opts.export_path) if opts.export_path else out / DEFAULT_MODEL_NAME
    last_losses = [float(r["loss"]) for r in csv_log.rows[-4:]]
    card_extra = {
        "training": {
            "steps": step,
            "target_steps": opts.steps,
            "stopped": stopped,
            "batch_size": opts.batch_size,
            "lr": opts.lr,
            "optimizer": "Adam, cosine decay",
            "loss": "deep-supervision cross-entropy (5 heads), sqrt inverse-frequency weights",
            "last_loss": float(np.mean(last_losses)) if last_losses else None,
            "wall_s": wall_s,
            "threads": torch.get_num_threads(),
            "seed": opts.seed,
        },
        "data": {
            "train_houses": list(opts.train_houses),
            "train_frames": len(train),
            "eval_houses": list(opts.eval_houses),
            "eval_frames": len(evaluation),
            "frames": json.loads(json.dumps(dataclasses.asdict(opts.frames), default=str)),
        },
        "evaluation": {
            "miou_objects": torch_report["miou_objects"],
            "miou_with_none": torch_report["miou_with_none"],
            "iou": torch_report["iou"],
        },
    }
    card = export_rednet(model.net, onnx_path, card_extra)
    # The artefact itself, through the runtime backend: the numbers are the shipped file's.
    from lrognav.perception.rednet import OnnxSegmenter

    seg = OnnxSegmenter.load(onnx_path, threads=opts.threads or 1)
    onnx_pred = np.stack(
        [
            seg.labels[seg.logits(r, d).argmax(0)]
            for r, d in zip(evaluation.rgb, evaluation.depth_m, strict=True)
        ]
    )
    onnx_report = iou_report(confusion(onnx_pred, evaluation.labels, N_LABELS), LABEL_NAMES)
    report = {
        "torch": torch_report,
        "onnx": onnx_report,
        "eval_houses": list(opts.eval_houses),
        "eval_frames": len(evaluation),
        "steps": step,
        "model": str(onnx_path),
    }
    (out / EVAL_JSON).write_text(json.dumps(report, indent=2))
    md = onnx_path.with_suffix(".md")
    md.write_text(model_card_markdown(card, onnx_path, report))
    log(
        f"wrote {onnx_path} ({onnx_path.stat().st_size / 1e6:.2f} MB), {md.name}, {out / EVAL_JSON}"
    )
    return report


def model_card_markdown(card: dict, onnx_path: Path, report: dict) -> str:
    from lrognav.training.cards import sha256_file

    t, d = card["training"], card["data"]
    size = onnx_path.stat().st_size
    rows = ["| class | IoU | truth pixels |", "|---|---|---|"]
    for name, value in report["onnx"]["iou"].items():
        pixels = report["onnx"]["truth_pixels"].get(name, 0)
        rows.append(f"| {name} | {'-' if value is None else f'{value:.3f}'} | {pixels} |")
    miou = report["onnx"]["miou_objects"]
    lines = [
        f"# {onnx_path.name}",
        "",
        f"RedNet RGB-D segmenter, config `{card['config_name']}` ({card['input_width']}x"
        f"{card['input_height']} input, {len(card['labels'])} classes: none + the 15 Gibson "
        "objects), for the `rednet` perception backend.",
        "",
        "## File",
        "",
        f"- size: {size} bytes ({size / 1e6:.2f} MB)",
        f"- sha256: `{sha256_file(onnx_path)}`",
        f"- ONNX opset {card['opset']}; inputs rgb (N, 3, H, W) 0-255 and depth_m (N, 1, H, W) "
        "metres (0 = no reading); output logits; normalisation inside the graph",
        "- model card JSON in metadata key `lrognav.model_card`",
        f"- parity onnxruntime vs torch: max abs diff {card['parity']['max_abs_diff']:.3g} on "
        "logits (tolerance 1e-4)",
        "",
        "## Data",
        "",
        f"- training: {d['train_frames']} frames from {len(d['train_houses'])} house specs "
        f"({', '.join(d['train_houses'][:6])}{' ...' if len(d['train_houses']) > 6 else ''})",
        f"- evaluation: {d['eval_frames']} frames from {', '.join(d['eval_houses'])}",
        f"- frames: {json.dumps(d['frames'])}",
        "",
        "## Training",
        "",
        f"- steps: {t['steps']} of {t['target_steps']}"
        + (f" (stopped: {t['stopped']})" if t["stopped"] else ""),
        f"- batch {t['batch_size']}, lr {t['lr']}, {t['optimizer']}; loss: {t['loss']}",
        f"- last logged loss: {t['last_loss']}",
        f"- wall time: {t['wall_s'] / 60:.1f} min on {t['threads']} CPU thread(s)",
        "",
        "## Evaluation",
        "",
        f"On the evaluation frames (the exported file through the runtime backend, at the "
        f"network's input size): mIoU over the object classes present "
        f"{'-' if miou is None else f'{miou:.3f}'}, with none "
        f"{report['onnx']['miou_with_none']:.3f}, pixel accuracy "
        f"{report['onnx']['pixel_accuracy']:.3f}.",
        "",
        *rows,
        "",
    ]
    return "\n".join(lines)
