"""Train the RedNet segmenter on rendered frames: training, evaluation, export.

Consumes house specs (``procedural:A-B``, ``gibson-training``, ``gibson:NAME``, as
``lrognav dataset build`` reads them) and produces, in ``out_dir``:

- ``frames/`` (or ``cache_dir``): the frame cache of :mod:`lrognav.learning.segmenter_frames`
  (one ``.npz`` per house and frame setting, rendered once, reused by a rerun);
- ``last.pt``: our RedNet checkpoint (:func:`lrognav.models.rednet.save_checkpoint`) with the
  optimiser, the step and the options; a rerun of the same command resumes it;
- ``train_log.csv``: step, epoch, lr, loss, frames/s, wall seconds;
- ``val_log.csv`` and ``learning_curves.png`` (also beside the ONNX file): mIoU over the goal
  categories and over the objects on the validation houses' frames every ``val_every`` steps
  (validation houses are neither training nor evaluation houses: nothing is chosen on the
  evaluation floors);
- ``eval.json``: per-class IoU and mIoU on the evaluation houses' frames (torch and the exported
  ONNX through the runtime backend);
- the ONNX model (``rednet-small.onnx`` unless told), its card in the metadata, and ``.md``
  beside it: data, steps, losses, evaluation, sha256.

Training: Adam, cosine learning-rate decay, RedNet's deep-supervision cross-entropy with class
weights ``min(10, sqrt(f_none / f_c))`` from the training labels, plus ``lovasz_weight`` times
the Lovasz-softmax of the full-resolution head (an IoU surrogate, so small classes count as much
as large ones), horizontal flips, and with ``augment`` light, colour, sensor-noise and depth
noise and dropout (the simulator renders clean frames; a camera does not). ``init_from`` starts
from another run's weights (the shipped ``rednet-small.pt``), so training goes on across
sessions.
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

from lrognav.categories import GOAL_CATEGORIES, LABEL_NONE
from lrognav.errors import LrognavError
from lrognav.learning.dataset import HousePaths
from lrognav.learning.segmenter_frames import (
    SegmenterFrames,
    SegmenterFrameSettings,
    concat_frames,
    load_frames,
)

LOG_CSV = "train_log.csv"
VAL_CSV = "val_log.csv"
CURVES_PNG = "learning_curves.png"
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
    goals = [c for c in objects if names[c] in GOAL_CATEGORIES]
    return {
        "iou": iou,
        "miou_goals": float(np.mean([tp[c] / union[c] for c in goals])) if goals else None,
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
    lovasz_weight: float = 0.0
    augment: bool = False
    val_houses: tuple[str, ...] = ()
    val_frames_per_house: int = 20
    val_every: int = 500
    init_from: Path | None = None
    # frames per gibson: training house (None: as every house); the development floors are
    # Gibson floors, and 20 floors among 200 procedural houses are too few to learn them from
    gibson_frames_per_house: int | None = None

    def __post_init__(self) -> None:
        if self.gibson_frames_per_house is not None and self.gibson_frames_per_house < 1:
            raise ValueError(
                f"gibson-frames-per-house must be >= 1, got {self.gibson_frames_per_house}"
            )
        if self.lovasz_weight < 0:
            raise ValueError(f"lovasz-weight must be >= 0, got {self.lovasz_weight}")
        for name in (
            "steps",
            "batch_size",
            "log_every",
            "eval_frames_per_house",
            "val_frames_per_house",
            "val_every",
        ):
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
        values = {
            "config": self.config,
            "batch_size": self.batch_size,
            "lr": self.lr,
            "seed": self.seed,
            "train_houses": list(self.train_houses),
            "frames": json.loads(json.dumps(dataclasses.asdict(self.frames), default=str)),
        }
        if self.lovasz_weight or self.augment or self.init_from:
            values.update(
                lovasz_weight=self.lovasz_weight,
                augment=self.augment,
                init_from=str(self.init_from) if self.init_from else None,
            )
        if self.gibson_frames_per_house is not None:
            values["gibson_frames_per_house"] = self.gibson_frames_per_house
        return values

    def loss_text(self) -> str:
        text = "deep-supervision cross-entropy (5 heads), sqrt inverse-frequency weights"
        if self.lovasz_weight:
            text += f", + {self.lovasz_weight:g} x Lovasz-softmax (full-resolution head)"
        return text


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


def augment_batch(
    rgb: np.ndarray, depth_m: np.ndarray, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Light, colour and sensor noise on RGB (N, h, w, 3) uint8, and depth (N, h, w) metres
    scaled, jittered and with pixels dropped to 0 ("no reading"), as a real RGB-D camera
    gives; a new array each, uint8 / float32."""
    n = len(rgb)
    x = rgb.astype(np.float32)
    mean = x.mean(axis=(1, 2, 3), keepdims=True)
    contrast = rng.uniform(0.7, 1.3, (n, 1, 1, 1)).astype(np.float32)
    brightness = rng.uniform(0.65, 1.35, (n, 1, 1, 1)).astype(np.float32)
    gain = rng.uniform(0.88, 1.12, (n, 1, 1, 3)).astype(np.float32)
    x = ((x - mean) * contrast + mean) * brightness * gain
    sigma = rng.uniform(0.0, 6.0, (n, 1, 1, 1)).astype(np.float32)
    x += rng.standard_normal(x.shape, dtype=np.float32) * sigma
    d = depth_m.astype(np.float32)
    scale = rng.uniform(0.97, 1.03, (n, 1, 1)).astype(np.float32)
    jitter = 1.0 + 0.01 * rng.standard_normal(d.shape, dtype=np.float32)
    dropout = rng.random(d.shape, dtype=np.float32) < rng.uniform(0.0, 0.05, (n, 1, 1))
    d = np.where(dropout | (d <= 0), 0.0, d * scale * jitter).astype(np.float32)
    return np.clip(x, 0, 255).astype(np.uint8), d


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
    train, evaluation, validation = _train_and_eval_frames(opts, out, log)
    net, optimiser, step, wall_before = _network(opts, cfg, out / LAST, log)
    model = RedNetSegmenter(net)
    weights = torch.from_numpy(class_weights(train.labels, N_LABELS))
    csv_log = _Log(out / LOG_CSV, step)
    val_log = _ValLog(out / VAL_CSV, step, validation)
    step, stopped, wall_s = _train_steps(
        opts, model, optimiser, train, weights, csv_log, step, wall_before, out / LAST, val_log
    )
    val_log.validate(model, step)
    log(
        f"trained to step {step} of {opts.steps} ({stopped or 'done'}), {wall_s / 60:.1f} min "
        f"in all"
    )
    return _evaluate_and_export(
        opts, out, model, train, evaluation, csv_log, step, stopped, wall_s, log, val_log.rows
    )


def _train_and_eval_frames(
    opts: SegmenterTrainOptions, out: Path, log: Callable[[str], None]
) -> tuple[SegmenterFrames, SegmenterFrames, SegmenterFrames | None]:
    """The training houses' frames, the evaluation houses' (their own count, seed + 1) and the
    validation houses' (seed + 2), or None without validation houses."""
    sets = {
        "training": set(opts.train_houses),
        "evaluation": set(opts.eval_houses),
        "validation": set(opts.val_houses),
    }
    names = list(sets)
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            overlap = sorted(sets[a] & sets[b])
            if overlap:
                raise SegmenterTrainError(f"houses {overlap} are in both the {a} and {b} sets")
    cache = Path(opts.cache_dir) if opts.cache_dir else out / "frames"
    train = _training_frames(opts, cache, log)
    eval_settings = dataclasses.replace(
        opts.frames, frames_per_house=opts.eval_frames_per_house, seed=opts.frames.seed + 1
    )
    evaluation = load_frames(opts.eval_houses, eval_settings, cache, opts.paths, log, opts.progress)
    validation = None
    if opts.val_houses:
        val_settings = dataclasses.replace(
            opts.frames, frames_per_house=opts.val_frames_per_house, seed=opts.frames.seed + 2
        )
        validation = load_frames(
            opts.val_houses, val_settings, cache, opts.paths, log, opts.progress
        )
    return train, evaluation, validation


def _training_frames(
    opts: SegmenterTrainOptions, cache: Path, log: Callable[[str], None]
) -> SegmenterFrames:
    """The training houses' frames; gibson: houses get ``gibson_frames_per_house`` each."""
    if opts.gibson_frames_per_house is None:
        return load_frames(opts.train_houses, opts.frames, cache, opts.paths, log, opts.progress)
    gibson = [h for h in opts.train_houses if h.startswith("gibson:")]
    other = [h for h in opts.train_houses if not h.startswith("gibson:")]
    gibson_settings = dataclasses.replace(
        opts.frames, frames_per_house=opts.gibson_frames_per_house
    )
    parts = [
        load_frames(specs, settings, cache, opts.paths, log, opts.progress)
        for specs, settings in ((gibson, gibson_settings), (other, opts.frames))
        if specs
    ]
    return concat_frames(parts)


class _ValLog(_Log):
    """mIoU on the validation frames against the step (``val_log.csv``), and the curves."""

    FIELDS = ("step", "miou_goals", "miou_objects", "pixel_accuracy")

    def __init__(self, path: Path, resume_step: int, frames: SegmenterFrames | None) -> None:
        super().__init__(path, resume_step)
        self.frames = frames

    def validate(self, model, step: int) -> None:
        from lrognav.models.rednet import LABEL_NAMES, N_LABELS

        if self.frames is None or (self.rows and int(self.rows[-1]["step"]) == step):
            return
        was_training = model.training
        report = iou_report(
            confusion(predict(model, self.frames), self.frames.labels, N_LABELS), LABEL_NAMES
        )
        model.train(was_training)
        self.add({"step": step, **{k: f"{report[k] or 0.0:.5f}" for k in self.FIELDS[1:]}})


def plot_learning_curves(train_rows: list[dict], val_rows: list[dict], path: Path) -> None:
    """Training loss (left) and validation mIoU (right) against the step."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9.0, 3.2))
    FigureCanvasAgg(fig)
    left, right = fig.subplots(1, 2)
    if train_rows:
        left.plot([int(r["step"]) for r in train_rows], [float(r["loss"]) for r in train_rows])
        left.set_yscale("log")
    left.set_title("training loss")
    for key, label in (("miou_goals", "goal categories"), ("miou_objects", "object classes")):
        if val_rows:
            right.plot(
                [int(r["step"]) for r in val_rows],
                [float(r[key]) for r in val_rows],
                "o-",
                markersize=3,
                label=label,
            )
    right.set_title("validation mIoU (validation houses)")
    right.set_ylim(0, 1)
    right.legend(fontsize=8)
    for ax in (left, right):
        ax.set_xlabel("step")
        ax.grid(alpha=0.3)
    fig.subplots_adjust(left=0.07, right=0.98, bottom=0.16, top=0.9, wspace=0.25)
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp, dpi=80)
    tmp.replace(path)


def _network(
    opts: SegmenterTrainOptions, cfg: Any, last: Path, log: Callable[[str], None]
) -> tuple[Any, Any, int, float]:
    """``(net, optimiser, step, wall s before)``: fresh (seeded), or resumed from ``last``."""
    import torch

    from lrognav.models.rednet import RedNet, load_rednet, same_weights

    torch.manual_seed(opts.seed)
    net = RedNet(cfg)
    if opts.init_from and not last.is_file():
        loaded, _ = load_rednet(opts.init_from)
        if not same_weights(loaded.config, cfg):
            raise SegmenterTrainError(
                f"--init-from {opts.init_from} is a {loaded.config.name!r} RedNet, this run trains "
                f"{cfg.name!r}: they must be the same network (the input size may differ)"
            )
        # a fully convolutional network: the weights do not depend on the input size
        net.load_state_dict(loaded.state_dict())
        log(f"starting from the weights of {opts.init_from} ({loaded.config.name})")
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
    val_log: _ValLog | None = None,
) -> tuple[int, str | None, float]:
    """Train from ``step`` to ``opts.steps`` (or the time limit), logging and checkpointing
    every ``log_every`` steps and at the end; ``(step reached, why it stopped early or None,
    wall s in all)``."""
    import torch

    from lrognav.models.rednet import segmenter_loss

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
        if opts.augment:
            rgb, depth = augment_batch(rgb, depth, np.random.default_rng([opts.seed, epoch, k, 2]))
        lr = opts.lr * 0.5 * (1.0 + math.cos(math.pi * step / opts.steps))
        for group in optimiser.param_groups:
            group["lr"] = lr
        outputs = model.forward_train(
            torch.from_numpy(rgb).permute(0, 3, 1, 2).float(),
            torch.from_numpy(depth)[:, None],
        )
        loss = segmenter_loss(outputs, torch.from_numpy(labels).long(), weights, opts.lovasz_weight)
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
            _save(last, model, optimiser, opts, step, wall_before + now - t0)
            window_loss, window_frames, window_t = [], 0, now
        if val_log is not None and step % opts.val_every == 0:
            val_log.validate(model, step)
            plot_learning_curves(csv_log.rows, val_log.rows, last.parent / CURVES_PNG)
            window_t = time.perf_counter()  # frames/s counts training only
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
    val_rows: list[dict] | None = None,
) -> dict:
    """IoUs of torch on the evaluation frames, the export (card, ``.md``, the learning curves,
    the weights as ``.pt`` for ``--init-from``), the exported file's IoUs through the runtime
    backend, ``eval.json``; returns the report."""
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
            "loss": opts.loss_text(),
            "augment": opts.augment,
            "init_from": str(opts.init_from) if opts.init_from else None,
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
            "gibson_frames_per_house": opts.gibson_frames_per_house,
            "val_houses": list(opts.val_houses),
        },
        "validation": list(val_rows or []),
        "evaluation": {
            "miou_goals": torch_report["miou_goals"],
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
    curves = onnx_path.with_name(onnx_path.stem + "_" + CURVES_PNG)
    plot_learning_curves(csv_log.rows, list(val_rows or []), curves)
    weights = save_weights(onnx_path.with_suffix(".pt"), model.net, step=step)
    md = onnx_path.with_suffix(".md")
    md.write_text(model_card_markdown(card, onnx_path, report, curves, weights))
    log(
        f"wrote {onnx_path} ({onnx_path.stat().st_size / 1e6:.2f} MB), {md.name}, {out / EVAL_JSON}"
    )
    return report


def save_weights(path: Path, net, **extra: Any) -> Path:
    """Our RedNet checkpoint with the weights only, in float16 (half the size; a start for
    ``--init-from``, not an exact resume, which ``last.pt`` is)."""
    from lrognav.models.rednet import save_checkpoint

    half = type(net)(net.config)
    half.load_state_dict(net.state_dict())
    half = half.half()
    return save_checkpoint(path, half, weights="float16", **extra)


def _fmt3(value: float | None) -> str:
    return "-" if value is None else f"{value:.3f}"


def model_card_markdown(
    card: dict,
    onnx_path: Path,
    report: dict,
    curves: Path | None = None,
    weights: Path | None = None,
) -> str:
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
        *(
            [f"- frames per gibson: training house: {d['gibson_frames_per_house']}"]
            if d.get("gibson_frames_per_house")
            else []
        ),
        *(
            [f"- validation (the learning curves): frames of {', '.join(d['val_houses'])}"]
            if d.get("val_houses")
            else []
        ),
        "",
        "## Training",
        "",
        f"- steps: {t['steps']} of {t['target_steps']}"
        + (f" (stopped: {t['stopped']})" if t["stopped"] else ""),
        f"- batch {t['batch_size']}, lr {t['lr']}, {t['optimizer']}; loss: {t['loss']}",
        f"- last logged loss: {t['last_loss']}",
        f"- augmentation: {'light, colour, noise, depth noise and dropout' if t.get('augment') else 'none'}"
        + "; horizontal flips",
        *([f"- started from the weights of `{t['init_from']}`"] if t.get("init_from") else []),
        f"- wall time: {t['wall_s'] / 60:.1f} min on {t['threads']} CPU thread(s)",
        *(
            [
                f"- weights for `--init-from`: `{weights.name}` (float16, sha256 `{sha256_file(weights)}`)"
            ]
            if weights is not None
            else []
        ),
        "",
        *([f"![learning curves]({curves.name})", ""] if curves is not None else []),
        "## Evaluation",
        "",
        f"On the evaluation frames (the exported file through the runtime backend, at the "
        f"network's input size): mIoU over the six goal categories "
        f"{_fmt3(report['onnx'].get('miou_goals'))}, over the object classes present "
        f"{'-' if miou is None else f'{miou:.3f}'}, with none "
        f"{report['onnx']['miou_with_none']:.3f}, pixel accuracy "
        f"{report['onnx']['pixel_accuracy']:.3f}.",
        "",
        *rows,
        "",
    ]
    return "\n".join(lines)
