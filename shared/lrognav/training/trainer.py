"""Training loop of the goal predictor: Adam with step decay, validation, checkpoints, logs.

Consumes training caches (:mod:`lrognav.learning.cache`) and a model configuration
(:mod:`lrognav.models`); produces a run folder:

- ``last.pt`` (every ``ckpt_every`` steps, at the end, on SIGTERM / Ctrl-C and when
  ``max_minutes`` runs out) and ``best.pt`` (lowest total validation loss): ``torch.save`` dicts
  with ``model``, ``config``, ``input_spec``, ``optimizer``, ``scheduler``, ``step``, ``best_val``,
  ``dataset_meta``, ``training_commit`` (and the rng states, the AMP scaler, the latest validation
  losses, the run settings);
- ``train_log.csv``: step, epoch, lr, train and validation totals and terms, samples/s, wall s;
- ``loss_curves.png``: train and validation curve per term, redrawn at each validation;
- ``run.json``: configuration, its hash, the caches' meta, git commit, seed, steps, status.

A run folder with ``last.pt`` of the same configuration is resumed: model, optimizer, schedule,
step and rng states come back, and the data order continues where it stopped (the order depends
only on the seed and the step, :mod:`lrognav.training.data`).

Schedule (lrog_spec 6, paper "Implementation details": lr 1e-3, x0.1 after 10 and 20 of 30
epochs): the learning rate is ``lr * 0.1 ** (number of milestones passed)`` with milestones at
1/3 and 2/3 of the total steps. ``torchrun`` (``WORLD_SIZE`` > 1) trains with DDP, one slice of
each epoch per rank; only rank 0 validates and writes. AMP (bf16 where the GPU has it, else fp16
with a gradient scaler) only on CUDA.

Parts: :class:`TrainOptions` (the settings and their checks), :func:`train` and its
``_Trainer`` (the set-up, in the order the rng stream depends on, and the loop),
:mod:`lrognav.training.run_log` (``train_log.csv``, the curves, the loss window).
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from contextlib import nullcontext
from dataclasses import asdict, dataclass, field
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import torch
from torch.utils.data import DataLoader

from lrognav.errors import LrognavError
from lrognav.inference.inputs import InputSpec
from lrognav.training.data import (
    VAL_EPOCH,
    CacheDataset,
    ResumableSampler,
    split_batch,
    val_indices,
)
from lrognav.training.run_log import LossWindow, RunLog

LAST = "last.pt"
BEST = "best.pt"
LOG_CSV = "train_log.csv"
CURVES_PNG = "loss_curves.png"
RUN_JSON = "run.json"
GAMMA = 0.1
MILESTONE_FRACTIONS = (1 / 3, 2 / 3)
CHECKPOINT_FORMAT = "lrognav.checkpoint/1"


class TrainError(LrognavError, RuntimeError):
    """A run that cannot start or go on: bad data, unknown config, another run's checkpoint."""


def models_api() -> SimpleNamespace:
    """The model package's entry points (one place, so tests can stand a small model in)."""
    from lrognav.models import build_model
    from lrognav.models.config import ABLATIONS, CONFIGS, ModelConfig, model_config
    from lrognav.models.losses import head_errors
    from lrognav.models.losses import loss_for as loss_fn_for

    def loss_for(outputs: dict, labels: dict, config: ModelConfig):
        """``(total, terms)`` of the config's loss (the paper's for Swin, PONI's for UNets)."""
        return loss_fn_for(config)(outputs, labels, config)

    return SimpleNamespace(
        build_model=build_model,
        ModelConfig=ModelConfig,
        CONFIGS=CONFIGS,
        ABLATIONS=ABLATIONS,
        model_config=model_config,
        loss_for=loss_for,
        head_errors=head_errors,
    )


@dataclass
class TrainOptions:
    config: str
    data: Path
    out: Path
    ablation: str | None = None
    val_data: Path | None = None
    steps: int | None = None
    epochs: int | None = None
    batch_size: int = 16
    lr: float = 1e-3
    seed: int = 0
    device: str = "cpu"
    threads: int | None = None
    amp: bool = False
    val_every: int = 1000
    val_samples: int = 256
    ckpt_every: int = 1000
    log_every: int = 50
    max_minutes: float | None = None
    num_workers: int = 0
    text_embeddings: Path | None = None
    init: Path | None = None
    # a measured room confusion (lrognav eval-rooms --json) for the beliefs training draws
    room_confusion: Path | None = None
    progress: bool = True
    overrides: dict = field(default_factory=dict)

    def check(self) -> None:
        """One-line errors for settings no run can start with."""
        for flag, value in (
            ("--batch-size", self.batch_size),
            ("--val-every", self.val_every),
            ("--ckpt-every", self.ckpt_every),
            ("--log-every", self.log_every),
        ):
            if value <= 0:
                raise TrainError(f"{flag} must be positive, got {value}")
        if self.steps is not None and self.epochs is not None:
            raise TrainError("give --steps or --epochs, not both")
        if (
            self.steps is not None
            and self.steps <= 0
            or self.epochs is not None
            and self.epochs <= 0
        ):
            raise TrainError("--steps / --epochs must be positive")
        if not self.lr > 0:
            raise TrainError(f"--lr must be positive, got {self.lr}")

    def total_steps(self, steps_per_epoch: int) -> int:
        """``steps``, else ``epochs`` (default 30) epochs of ``steps_per_epoch``."""
        if self.steps is not None:
            return int(self.steps)
        return int(self.epochs if self.epochs is not None else 30) * steps_per_epoch


# ---- small helpers ------------------------------------------------------------------------------
def git_commit() -> str:
    """``git rev-parse HEAD`` of the repository holding this file, ``"unknown"`` without one."""
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            cwd=Path(__file__).resolve().parent,
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        )
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def learning_rate(base_lr: float, step: int, total_steps: int) -> float:
    """Step decay: ``base_lr * GAMMA ** k`` after the k-th milestone (1/3, 2/3 of the run)."""
    passed = sum(step >= milestone for milestone in milestones(total_steps))
    return base_lr * GAMMA**passed


def milestones(total_steps: int) -> list[int]:
    return [max(1, int(round(f * total_steps))) for f in MILESTONE_FRACTIONS]


def save_atomic(obj: object, path: Path) -> None:
    tmp = path.with_name(path.name + ".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def write_json_atomic(path: Path, data: dict) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=1, default=str) + "\n")
    os.replace(tmp, path)


def open_cache(path: Path | None, what: str, room_confusion: Path | None = None):
    from lrognav.inference.rooms import RoomConfusion, load_confusion
    from lrognav.learning.cache import TrainingCache

    confusion = None
    if room_confusion is not None:
        try:
            confusion = RoomConfusion(load_confusion(room_confusion))
        except ValueError as exc:
            raise TrainError(str(exc)) from None

    if path is None:
        raise TrainError(f"no {what} given")
    path = Path(path)
    if not path.is_dir():
        raise TrainError(f"{what} {path} is not a folder (build one with `lrognav dataset cache`)")
    try:
        return TrainingCache(path, confusion)
    except (ValueError, OSError, KeyError) as exc:
        raise TrainError(f"{what} {path}: {exc}") from None


def resolve_config(name: str, ablation: str | None = None, overrides: dict | None = None):
    """``model_config`` with one-line errors for an unknown name or ablation."""
    api = models_api()
    if name not in api.CONFIGS:
        raise TrainError(f"unknown config {name!r}; choose one of {', '.join(sorted(api.CONFIGS))}")
    if ablation is not None and ablation not in api.ABLATIONS:
        raise TrainError(
            f"unknown ablation {ablation!r}; choose one of {', '.join(sorted(api.ABLATIONS))}"
        )
    try:
        return api.model_config(name, ablation, **(overrides or {}))
    except (TypeError, ValueError, KeyError) as exc:
        raise TrainError(f"config {name!r}: {exc}") from None


def check_spec(config, spec: InputSpec, what: str) -> None:
    size = getattr(config, "input_size_cells", spec.input_size_cells)
    if size != spec.input_size_cells:
        raise TrainError(
            f"{what} holds {spec.input_size_cells}-cell inputs, the model wants {size}: build a "
            "cache at the model's input size"
        )
    k = getattr(config, "top_k_rooms", spec.top_k_rooms)
    if k != spec.top_k_rooms:
        raise TrainError(f"{what} has top_k_rooms {spec.top_k_rooms}, the model wants {k}")


def check_o2r_labels(config, cache, what: str) -> None:
    """A model with an O2R head trains only on the prompt's labels its config names (the prompt
    ablations ``o2r-pos`` / ``o2r-neg`` need a cache built for them)."""
    if "o2r" not in getattr(config, "decoders", ()):
        return
    want = getattr(config, "o2r_labels", "score")
    have = getattr(cache, "o2r_labels", "score")
    if want != have:
        raise TrainError(
            f"{what} holds {have} O2R labels, {config.name} trains on {want}: build one with "
            f"`lrognav dataset cache --o2r-labels {want}`"
        )


def dataset_meta(cache, path: Path) -> dict:
    """What a run records of a cache: its folder, size, spec and sources (config hashes, houses)."""
    meta = dict(cache.meta)  # o2r_score included: the llm_room tokens were built from it
    meta["path"] = str(Path(path).resolve())
    meta["examples"] = len(cache)
    meta["config_hashes"] = [s.get("config_hash") for s in cache.meta.get("sources", [])]
    return meta


def terms_to_floats(terms: dict) -> dict[str, float]:
    return {
        k: float(v.detach().float().item() if torch.is_tensor(v) else v) for k, v in terms.items()
    }


class _StopFlag:
    """SIGTERM or a first SIGINT (Ctrl-C) asks the loop to stop after the current step; a
    second SIGINT raises KeyboardInterrupt at once. Read once per step."""

    def __init__(self) -> None:
        self.reason: str | None = None
        self.signum: int | None = None
        self._old: dict[int, object] = {}

    def install(self) -> None:
        if threading_main():
            for sig in (signal.SIGTERM, signal.SIGINT):
                self._old[sig] = signal.signal(sig, self._handler)

    def restore(self) -> None:
        for sig, handler in self._old.items():
            signal.signal(sig, handler)  # type: ignore[arg-type]
        self._old.clear()

    def _handler(self, signum: int, _frame: object) -> None:
        if signum == signal.SIGINT and self.signum == signal.SIGINT:
            raise KeyboardInterrupt
        self.signum = signum
        self.reason = f"signal {signal.Signals(signum).name}"


def threading_main() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()


# ---- the loop -----------------------------------------------------------------------------------
@dataclass
class _Dist:
    world: int = 1
    rank: int = 0
    local_rank: int = 0

    @property
    def main(self) -> bool:
        return self.rank == 0

    @property
    def active(self) -> bool:
        return self.world > 1


def dist_from_env(environ: dict[str, str]) -> _Dist:
    """The ranks torchrun describes in WORLD_SIZE / RANK / LOCAL_RANK (the CLI passes its
    environment: the library reads none)."""
    world = int(environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return _Dist()
    return _Dist(world, int(environ.get("RANK", "0")), int(environ.get("LOCAL_RANK", "0")))


def _device(opts: TrainOptions, dist: _Dist) -> torch.device:
    if opts.device == "cuda":
        if not torch.cuda.is_available():
            raise TrainError("--device cuda but torch sees no CUDA device")
        if dist.active:
            torch.cuda.set_device(dist.local_rank)
            return torch.device("cuda", dist.local_rank)
        return torch.device("cuda")
    if opts.device != "cpu":
        raise TrainError(f"--device must be cpu or cuda, got {opts.device!r}")
    return torch.device("cpu")


def _unwrap(model: torch.nn.Module) -> torch.nn.Module:
    return model.module if hasattr(model, "module") else model


def evaluate(
    model, loader, loss_for, config, device, autocast, head_errors=None
) -> dict[str, float]:
    """The loss terms (and ``total``) averaged over every example of ``loader``, and the
    ``head_errors`` metrics (``"<d>_l1"``, ``"<d>_l1_frontier"``) when that function is given."""
    was_training = model.training
    model.eval()
    sums: dict[str, float] = {}
    count = 0
    with torch.no_grad():
        for batch in loader:
            inputs, labels = split_batch(batch, device)
            with autocast():
                outputs = model(**inputs)
            outputs = {k: v.float() for k, v in outputs.items()}
            total, terms = loss_for(outputs, labels, config)
            n = int(inputs["map"].shape[0])
            values = {"total": float(total.detach().float().item()), **terms_to_floats(terms)}
            if head_errors is not None:
                values.update(terms_to_floats(head_errors(outputs, labels, config)))
            for k, v in values.items():
                sums[k] = sums.get(k, 0.0) + v * n
            count += n
    model.train(was_training)
    return {k: v / max(count, 1) for k, v in sums.items()}


def train(opts: TrainOptions, log=print, dist: _Dist | None = None) -> dict:
    """Train (or resume) the run in ``opts.out``; returns a summary dict (also in run.json).
    ``dist``: this process's ranks under torchrun (:func:`dist_from_env`); one process if None."""
    t_start = time.perf_counter()
    opts.check()
    return _Trainer(opts, log, dist if dist is not None else _Dist(), t_start).run()


class _Trainer:
    """One run. The constructor sets it up in the order the rng stream and the logs depend on
    (caches, device, the checkpoint to resume, model and optimiser, data order, AMP, resumed
    state, DDP, validation loader, ``run.json``); :meth:`run` is the loop."""

    def __init__(self, opts: TrainOptions, log, dist: _Dist, t_start: float) -> None:
        self.opts, self.log, self.dist, self.t_start = opts, log, dist, t_start
        self.api = models_api()
        self.config = resolve_config(opts.config, opts.ablation, opts.overrides)
        self.cache = open_cache(opts.data, "training cache", opts.room_confusion)
        check_spec(self.config, self.cache.spec, f"training cache {opts.data}")
        check_o2r_labels(self.config, self.cache, f"training cache {opts.data}")
        self.val_cache = (
            open_cache(opts.val_data, "validation cache", opts.room_confusion)
            if opts.val_data
            else None
        )
        if self.val_cache is not None:
            check_spec(self.config, self.val_cache.spec, f"validation cache {opts.val_data}")
            check_o2r_labels(self.config, self.val_cache, f"validation cache {opts.val_data}")

        self.device = _device(opts, dist)
        if opts.threads:
            torch.set_num_threads(int(opts.threads))
        if dist.active and not torch.distributed.is_initialized():
            torch.distributed.init_process_group("nccl" if self.device.type == "cuda" else "gloo")

        self.out = Path(opts.out)
        if dist.main:
            self.out.mkdir(parents=True, exist_ok=True)
        self.config_dict = self.config.to_dict()
        self.config_hash = self.config.config_hash()
        self.last_path = self.out / LAST
        self.ckpt = self._checkpoint_to_resume()
        self._build_model()
        self._build_data()
        self._setup_amp()
        self.step = 0
        self.best_val = math.inf
        self.last_val: dict[str, float] | None = None
        if self.ckpt is not None:
            self._restore()
        self.train_model = self._wrap_ddp()
        self.loader_kw = {
            "batch_size": opts.batch_size,
            "num_workers": int(opts.num_workers),
            "pin_memory": self.device.type == "cuda",
            "drop_last": True,
        }
        self.val_loader = self._val_loader()
        self.run_info = self._run_info()
        if dist.main:
            write_json_atomic(self.out / RUN_JSON, self.run_info)
        self.run_log = (
            RunLog(self.out / LOG_CSV, self.step if self.ckpt is not None else None)
            if dist.main
            else None
        )

    # ---- set-up -------------------------------------------------------------------------------
    def _checkpoint_to_resume(self) -> dict | None:
        """``last.pt`` of this run folder, if any; :class:`TrainError` if it is another run's."""
        if not self.last_path.is_file():
            return None
        ckpt = load_checkpoint(self.last_path)
        if ckpt.get("config") != self.config_dict:
            other = ckpt.get("config_name", "?")
            raise TrainError(
                f"{self.last_path} is a checkpoint of config {other!r} "
                f"(hash {ckpt.get('config_hash', '?')}), this run is {self.opts.config!r} "
                f"(hash {self.config_hash}): use another --out or remove it"
            )
        if ckpt.get("input_spec") != self.cache.spec.to_dict():
            raise TrainError(
                f"{self.last_path} was trained on inputs {ckpt.get('input_spec')}, the cache "
                f"holds {self.cache.spec.to_dict()}"
            )
        return ckpt

    def _build_model(self) -> None:
        opts, dist = self.opts, self.dist
        torch.manual_seed(opts.seed)
        model = self.api.build_model(self.config)
        self.text_info = _fill_text_embeddings(
            model, self.config, opts.text_embeddings, resuming=self.ckpt is not None
        )
        self.init_info = None
        if opts.init is not None and self.ckpt is None:
            self.init_info = _init_weights(model, self.config, Path(opts.init))
            if dist.main:
                self.log(f"initialised from {opts.init} (step {self.init_info['step']})")
        self.model = model.to(self.device)
        torch.manual_seed(opts.seed + dist.rank)
        self.optimizer = torch.optim.Adam(self.model.parameters(), lr=opts.lr)

    def _build_data(self) -> None:
        opts, dist = self.opts, self.dist
        self.dataset = CacheDataset(self.cache, opts.seed)
        self.sampler = ResumableSampler(
            self.dataset, opts.batch_size, opts.seed, num_replicas=dist.world, rank=dist.rank
        )
        self.steps_per_epoch = self.sampler.batches_per_epoch
        if self.steps_per_epoch == 0:
            raise TrainError(
                f"the training cache holds {len(self.cache)} examples, fewer than one batch of "
                f"{opts.batch_size} per process: lower --batch-size"
            )
        self.total_steps = opts.total_steps(self.steps_per_epoch)

    def _setup_amp(self) -> None:
        self.use_amp = bool(self.opts.amp) and self.device.type == "cuda"
        if self.opts.amp and not self.use_amp and self.dist.main:
            self.log("--amp is for CUDA; training in float32 on the CPU")
        self.amp_dtype = (
            torch.bfloat16 if self.use_amp and torch.cuda.is_bf16_supported() else torch.float16
        )
        self.scaler = torch.amp.GradScaler(
            "cuda", enabled=self.use_amp and self.amp_dtype == torch.float16
        )

    def autocast(self):
        return torch.autocast("cuda", dtype=self.amp_dtype) if self.use_amp else nullcontext()

    def _restore(self) -> None:
        """Model, optimiser, scaler, step, best and latest validation, rng from ``last.pt``."""
        ckpt, opts, dist = self.ckpt, self.opts, self.dist
        _unwrap(self.model).load_state_dict(ckpt["model"])
        self.optimizer.load_state_dict(ckpt["optimizer"])
        if ckpt.get("scaler") and self.scaler.is_enabled():
            self.scaler.load_state_dict(ckpt["scaler"])
        self.step = int(ckpt["step"])
        self.best_val = float(ckpt.get("best_val", math.inf))
        changed = [
            f"{what} {before} -> {now}"
            for what, before, now in (
                ("seed", ckpt.get("seed"), opts.seed),
                ("batch size", ckpt.get("batch_size"), opts.batch_size),
                ("world size", ckpt.get("world_size"), dist.world),
                ("examples", (ckpt.get("dataset_meta") or {}).get("examples"), len(self.cache)),
            )
            if before is not None and before != now
        ]
        if changed and dist.main:
            self.log(
                f"warning: resuming with {', '.join(changed)}: the data order is not the one "
                "an uninterrupted run would have seen"
            )
        self.last_val = ckpt.get("val_losses")
        _set_rng(ckpt.get("rng"), dist.rank)
        if dist.main:
            self.log(f"resuming {self.last_path} at step {self.step}/{self.total_steps}")

    def _wrap_ddp(self) -> torch.nn.Module:
        if not self.dist.active:
            return self.model
        from torch.nn.parallel import DistributedDataParallel

        return DistributedDataParallel(
            self.model,
            device_ids=[self.device.index] if self.device.type == "cuda" else None,
            find_unused_parameters=_has_unused_parameters(
                self.model,
                self.dataset,
                self.opts.batch_size,
                self.device,
                self.api.loss_for,
                self.config,
            ),
        )

    def _val_loader(self) -> DataLoader | None:
        opts = self.opts
        if self.val_cache is None or not self.dist.main:
            return None
        val_set = CacheDataset(
            self.val_cache, opts.seed, val_indices(len(self.val_cache), opts.val_samples)
        )
        val_set.set_epoch(VAL_EPOCH)
        return DataLoader(
            val_set,
            shuffle=False,
            generator=torch.Generator().manual_seed(opts.seed),
            **{**self.loader_kw, "drop_last": False},
        )

    def _run_info(self) -> dict:
        opts, dist, ckpt = self.opts, self.dist, self.ckpt
        self.meta = dataset_meta(self.cache, opts.data)
        self.val_meta = (
            dataset_meta(self.val_cache, opts.val_data) if self.val_cache is not None else None
        )
        self.commit = git_commit()
        total_steps = self.total_steps
        return {
            "config_name": opts.config,
            "ablation": opts.ablation,
            "config": self.config_dict,
            "config_hash": self.config_hash,
            "input_spec": self.cache.spec.to_dict(),
            "dataset_meta": self.meta,
            "val_dataset_meta": self.val_meta,
            "training_commit": self.commit,
            "seed": opts.seed,
            "steps": total_steps,
            "steps_per_epoch": self.steps_per_epoch,
            "epochs": total_steps / self.steps_per_epoch,
            "batch_size": opts.batch_size,
            "world_size": dist.world,
            "lr": opts.lr,
            "lr_milestones": milestones(total_steps),
            "lr_gamma": GAMMA,
            "device": str(self.device),
            "amp": str(self.amp_dtype).replace("torch.", "") if self.use_amp else None,
            "threads": torch.get_num_threads(),
            "num_workers": opts.num_workers,
            "text_embeddings": self.text_info,
            "init_from": self.init_info if ckpt is None else (ckpt.get("init_from")),
            "torch": torch.__version__,
            "argv": sys.argv,
            "options": {k: str(v) if isinstance(v, Path) else v for k, v in asdict(opts).items()},
            "status": "running",
            "resumed_from_step": self.step if ckpt is not None else None,
        }

    # ---- checkpoints and logs -----------------------------------------------------------------
    def checkpoint(self, path: Path, val_losses: dict | None) -> None:
        if not self.dist.main:
            return
        opts = self.opts
        state = {
            "format": CHECKPOINT_FORMAT,
            "model": _unwrap(self.model).state_dict(),
            "config": self.config_dict,
            "config_name": opts.config,
            "ablation": opts.ablation,
            "config_hash": self.config_hash,
            "input_spec": self.cache.spec.to_dict(),
            "optimizer": self.optimizer.state_dict(),
            "scheduler": {
                "kind": "step_decay",
                "base_lr": opts.lr,
                "gamma": GAMMA,
                "milestones": milestones(self.total_steps),
                "total_steps": self.total_steps,
            },
            "scaler": self.scaler.state_dict() if self.scaler.is_enabled() else None,
            "step": self.step,
            "epoch": self.step / self.steps_per_epoch,
            "best_val": self.best_val,
            "val_losses": val_losses,
            "dataset_meta": self.meta,
            "val_dataset_meta": self.val_meta,
            "training_commit": self.commit,
            "seed": opts.seed,
            "batch_size": opts.batch_size,
            "world_size": self.dist.world,
            "rng": _get_rng(),
            "init_from": self.run_info["init_from"],
        }
        save_atomic(state, path)

    def _validate_and_log(self, epoch_f: float, lr: float) -> None:
        """A ``train_log.csv`` row for the window since the last one; at validation steps (and
        the last) also the validation losses, ``best.pt`` if they are the best, the curves."""
        opts, step = self.opts, self.step
        now = time.perf_counter()
        if self.window.steps:
            self.samples_per_s = self.window.samples_per_s(opts.batch_size, self.dist.world, now)
        row = {"step": step, "epoch": epoch_f, "lr": lr, "samples_per_s": self.samples_per_s}
        row.update(self.window.means())
        val_now = self.val_loader is not None and (
            step % opts.val_every == 0 or step == self.total_steps
        )
        if val_now:
            self.last_val = evaluate(
                _unwrap(self.model),
                self.val_loader,
                self.api.loss_for,
                self.config,
                self.device,
                self.autocast,
                getattr(self.api, "head_errors", None),
            )
            for k, v in self.last_val.items():
                row[f"val_{k}"] = v
            if self.last_val["total"] < self.best_val:
                self.best_val = self.last_val["total"]
                self.checkpoint(self.out / BEST, self.last_val)
            log_line = ", ".join(f"{k} {v:.4g}" for k, v in self.last_val.items())
            (self.bar.write if self.bar else self.log)(f"step {step} val: {log_line}")
        row["wall_s"] = time.perf_counter() - self.t_start
        assert self.run_log is not None and self.terms_names is not None
        self.run_log.append(row, self.terms_names)
        if val_now or step == self.total_steps:
            self.run_log.plot(self.out / CURVES_PNG)
        self.window.reset()

    # ---- the loop -----------------------------------------------------------------------------
    def _epoch_loader(self) -> DataLoader:
        """The rest of the current epoch's batches, from the batch the step is at."""
        epoch = self.step // self.steps_per_epoch
        self.dataset.set_epoch(epoch)
        self.sampler.set_epoch(epoch)
        self.sampler.start_batch = self.step % self.steps_per_epoch
        # Its own generator: iterating a DataLoader draws a worker base seed, which must not
        # come from the global rng (a resumed run would see another dropout stream).
        generator = torch.Generator().manual_seed(self.opts.seed * 1_000_003 + epoch)
        return DataLoader(self.dataset, sampler=self.sampler, generator=generator, **self.loader_kw)

    def _train_step(self, batch: dict) -> tuple[float, dict[str, float]]:
        """One optimiser step on ``batch``; ``(lr, loss terms)``."""
        lr = learning_rate(self.opts.lr, self.step, self.total_steps)
        for group in self.optimizer.param_groups:
            group["lr"] = lr
        inputs, labels = split_batch(batch, self.device)
        with self.autocast():
            outputs = self.train_model(**inputs)
        outputs = {k: v.float() for k, v in outputs.items()}
        total, terms = self.api.loss_for(outputs, labels, self.config)
        if not torch.isfinite(total):
            raise TrainError(f"the loss is {total.item()} at step {self.step}; stopping")
        self.optimizer.zero_grad(set_to_none=True)
        self.scaler.scale(total).backward()
        self.updating = True  # weights and step disagree until step += 1
        self.scaler.step(self.optimizer)
        self.scaler.update()
        self.step += 1
        self.updating = False
        values = {"total": float(total.detach().item()), **terms_to_floats(terms)}
        if self.terms_names is None:
            self.terms_names = [k for k in values if k != "total"]
        self.window.add(values)
        return lr, values

    def _check_stop(self, stop: _StopFlag, deadline: float | None) -> None:
        """The time limit, and under DDP any rank's stop, become this rank's stop reason."""
        if deadline is not None and time.perf_counter() > deadline:
            stop.reason = stop.reason or f"--max-minutes {self.opts.max_minutes}"
        if self.dist.active:
            flag = torch.tensor([1.0 if stop.reason else 0.0], device=self.device)
            torch.distributed.all_reduce(flag, op=torch.distributed.ReduceOp.MAX)
            if flag.item() and not stop.reason:
                stop.reason = "another rank stopped"

    def _show_progress(self, values: dict[str, float]) -> None:
        if self.bar is None:
            return
        rate = self.window.samples_per_s(self.opts.batch_size, self.dist.world, time.perf_counter())
        self.bar.update(1)
        self.bar.set_postfix(loss=f"{values['total']:.4f}", sps=f"{rate:.1f}", refresh=False)

    def run(self) -> dict:
        opts, dist, out, run_info = self.opts, self.dist, self.out, self.run_info
        stop = _StopFlag()
        stop.install()
        deadline = self.t_start + opts.max_minutes * 60 if opts.max_minutes else None
        self.bar = None
        if opts.progress and dist.main:
            from tqdm import tqdm

            self.bar = tqdm(
                total=self.total_steps,
                initial=self.step,
                unit="step",
                dynamic_ncols=True,
                desc="train",
            )

        status = "finished"
        self.window = LossWindow()
        last_ckpt_step = self.step
        self.terms_names: list[str] | None = None
        self.samples_per_s = 0.0
        self.updating = False
        self.train_model.train()
        try:
            while self.step < self.total_steps and stop.reason is None:
                for batch in self._epoch_loader():
                    lr, values = self._train_step(batch)
                    self._check_stop(stop, deadline)
                    self._show_progress(values)
                    step = self.step
                    boundary = (
                        step % opts.log_every == 0
                        or step % opts.val_every == 0
                        or step == self.total_steps
                        or stop.reason is not None
                    )
                    if boundary:
                        if dist.main:
                            self._validate_and_log(step / self.steps_per_epoch, lr)
                        if dist.active and step % opts.val_every == 0:
                            torch.distributed.barrier()
                    if step % opts.ckpt_every == 0:
                        self.checkpoint(out / LAST, self.last_val)
                        last_ckpt_step = step
                    if step >= self.total_steps or stop.reason is not None:
                        break
            if stop.reason is not None:
                status = f"stopped ({stop.reason})"
                if stop.signum is not None:
                    run_info["signal"] = stop.signum
        except KeyboardInterrupt:
            status = "interrupted (KeyboardInterrupt)"
            raise
        finally:
            stop.restore()
            if self.bar is not None:
                self.bar.close()
            if dist.main and self.step > last_ckpt_step and not self.updating:
                self.checkpoint(out / LAST, self.last_val)
            if status == "finished" and self.step < self.total_steps:
                status = "failed"
            run_info.update(
                status=status,
                steps_done=self.step,
                best_val=None if math.isinf(self.best_val) else self.best_val,
                val_losses=self.last_val,
                samples_per_s=self.samples_per_s,
                wall_s=time.perf_counter() - self.t_start,
            )
            if dist.main:
                write_json_atomic(out / RUN_JSON, run_info)
                if self.run_log is not None and self.run_log.rows:
                    self.run_log.plot(out / CURVES_PNG)
            if dist.active and torch.distributed.is_initialized():
                torch.distributed.destroy_process_group()
        if dist.main:
            self.log(
                f"{status} at step {self.step}/{self.total_steps}; checkpoint {self.last_path}"
            )
        return run_info


def _fill_text_embeddings(model, config, path: Path | None, resuming: bool) -> dict | None:
    """Frozen CLIP text tables (``embedding_table == "clip"``) from an npz with ``rooms``
    ``(20, D)`` and ``objects`` ``(15, D)``; a resumed run has them in its checkpoint."""
    text_tokens = {"rooms", "llm", "target"} & set(getattr(config, "tokens", ()))
    clip = getattr(config, "embedding_table", "learned") == "clip" and bool(text_tokens)
    if path is None:
        if clip and not resuming:
            raise TrainError(
                "this config reads frozen CLIP text embeddings: give --text-embeddings NPZ "
                "(arrays rooms (20, D) and objects (15, D))"
            )
        return None
    path = Path(path)
    if not clip:
        raise TrainError(
            "--text-embeddings is for configs with embedding_table 'clip' and a rooms, llm or "
            "target token; this one learns its tables or reads none"
        )
    if not path.is_file():
        raise TrainError(f"no text-embeddings file {path}")
    try:
        with np.load(path) as data:
            rooms, objects = data["rooms"], data["objects"]
        model.set_text_embeddings(
            torch.from_numpy(np.asarray(rooms, np.float32)),
            torch.from_numpy(np.asarray(objects, np.float32)),
        )
    except (OSError, KeyError, ValueError) as exc:
        raise TrainError(f"text embeddings {path}: {exc}") from None
    import hashlib

    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    return {"path": str(path.resolve()), "sha256": digest, "dim": int(rooms.shape[-1])}


def _has_unused_parameters(model, dataset, batch_size, device, loss_for, config) -> bool:
    """Whether a backward pass leaves some trainable parameter without a gradient (DDP must
    then look for them every step). The probe runs in eval mode (no running-statistics update)
    and leaves no gradient and no trace in the rng."""
    from torch.utils.data import default_collate

    n = min(batch_size, len(dataset), 2)
    inputs, labels = split_batch(default_collate([dataset[i] for i in range(n)]), device)
    rng = torch.get_rng_state()
    model.eval()
    try:
        total, _ = loss_for({k: v.float() for k, v in model(**inputs).items()}, labels, config)
        total.backward()
        unused = [n for n, p in model.named_parameters() if p.requires_grad and p.grad is None]
    finally:
        model.zero_grad(set_to_none=True)
        model.train()
        torch.set_rng_state(rng)
    return bool(unused)


def _init_weights(model, config, path: Path) -> dict:
    """Load the weights (only) of checkpoint ``path`` into ``model``: a fine-tuning start. The
    checkpoint must build the same network (its config equal up to the name and the
    training-only fields that :meth:`ModelConfig.config_hash` leaves out)."""
    ckpt = load_checkpoint(path)
    theirs = ckpt.get("config")
    try:
        theirs_hash = type(config).from_dict(theirs).config_hash() if theirs else None
    except (TypeError, ValueError) as err:
        raise TrainError(f"--init {path}: its config cannot be read ({err})") from None
    if theirs_hash != config.config_hash():
        raise TrainError(
            f"--init {path} holds a network of config {ckpt.get('config_name', '?')!r} (hash "
            f"{theirs_hash}), this run builds hash {config.config_hash()}: they differ"
        )
    model.load_state_dict(ckpt["model"])
    return {
        "path": str(path),
        "step": int(ckpt.get("step", 0)),
        "config_hash": theirs_hash,
        "loss_pixels": (theirs or {}).get("loss_pixels", "mapped"),
        "dataset_meta": ckpt.get("dataset_meta"),
    }


def load_checkpoint(path: Path) -> dict:
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:
        raise TrainError(f"cannot read checkpoint {path}: {exc}") from None
    if not isinstance(ckpt, dict) or "model" not in ckpt or "config" not in ckpt:
        raise TrainError(f"{path} is not an lrognav training checkpoint")
    return ckpt


def _get_rng() -> dict:
    state = {"torch": torch.get_rng_state(), "numpy": np.random.get_state()}
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def _set_rng(state: dict | None, rank: int) -> None:
    if not state or rank != 0:
        return  # other ranks keep their seed + rank stream
    torch.set_rng_state(state["torch"])
    np.random.set_state(state["numpy"])
    if "cuda" in state and torch.cuda.is_available():
        try:
            torch.cuda.set_rng_state_all(state["cuda"])
        except (RuntimeError, IndexError):
            pass
