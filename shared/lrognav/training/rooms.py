"""Train the ``trained`` room classifier on labelled frames and finish its model card (torch only).

Consumes :class:`~lrognav.learning.rooms_frames.RoomFrames` (rendered training houses, and
optionally development frames for the report); produces a trained
:class:`~lrognav.models.rooms.RoomNet` (:func:`train`), exported by
:func:`lrognav.training.export.export_room_net` to ``MODEL.onnx`` (the room model card of
:mod:`lrognav.perception.rooms_onnx` in its metadata, the training record included), and
``MODEL.md`` (:func:`finish_card`: the card for people: data, steps, losses, evaluation,
sha256 of the ``.onnx``).

The network reads RGB in [0, 1] at ``height`` x ``width`` (the frames resized as the runtime
resizes them, :func:`lrognav.perception.rooms_onnx.image_input`). Cross-entropy with weights
1 / sqrt(frequency) per room (the rooms are far from balanced: corridors and bedrooms
dominate), AdamW, cosine learning rate, horizontal flips and brightness jitter. The steps are
fixed in advance; the development frames never choose anything, they are only scored at the
end.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from lrognav.errors import LrognavError
from lrognav.learning.rooms_frames import RoomFrames
from lrognav.models.rooms import N_ROOMS, RoomNet
from lrognav.perception.rooms_onnx import ImageInputSpec, image_input


class TrainRoomsError(LrognavError, RuntimeError):
    """Frames or settings that cannot train, or an export that disagrees with torch."""


@dataclass(frozen=True)
class RoomTrainConfig:
    height: int = 60
    width: int = 80
    channels: tuple[int, ...] = (24, 48, 96, 128, 160)
    dropout: float = 0.2
    steps: int = 3000
    batch_size: int = 64
    lr: float = 3e-3
    weight_decay: float = 1e-4
    seed: int = 0
    log_every_steps: int = 100

    def __post_init__(self) -> None:
        if self.steps < 1 or self.batch_size < 1:
            raise ValueError("steps and batch_size must be >= 1")
        if self.height < 16 or self.width < 16:
            raise ValueError("the input must be at least 16x16")


def input_spec(config: RoomTrainConfig) -> ImageInputSpec:
    return ImageInputSpec("rgb", config.height, config.width, "stretch", "bilinear")


def prepare(frames: RoomFrames, config: RoomTrainConfig) -> np.ndarray:
    """The frames resized as the runtime resizes them, (N, 3, H, W) uint8 (exact: the runtime's
    resampling rounds to 8 bits)."""
    spec = input_spec(config)
    out = np.empty((len(frames), 3, config.height, config.width), np.uint8)
    for i, rgb in enumerate(frames.rgb):
        out[i] = np.rint(image_input(rgb, spec)[0] * 255.0).astype(np.uint8)
    return out


def class_weights(labels: np.ndarray) -> np.ndarray:
    counts = np.bincount(labels, minlength=N_ROOMS).astype(np.float64)
    w = np.where(counts > 0, 1.0 / np.sqrt(np.maximum(counts, 1.0)), 0.0)
    return (w / (w[counts > 0].mean() if (counts > 0).any() else 1.0)).astype(np.float32)


def _augment(x: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
    n = x.shape[0]
    flip = torch.rand(n, generator=gen) < 0.5
    x = torch.where(flip.view(n, 1, 1, 1), x.flip(3), x)
    gain = 1.0 + 0.2 * (torch.rand(n, 1, 1, 1, generator=gen) - 0.5)
    return (x * gain).clamp(0.0, 1.0)


@dataclass
class TrainResult:
    model: RoomNet
    config: RoomTrainConfig
    losses: list[tuple[int, float]]  # (step, mean training loss since the last entry)
    train_accuracy: float  # top-1 on the training frames, eval mode
    wall_s: float


def train(frames: RoomFrames, config: RoomTrainConfig, log: Any = print) -> TrainResult:
    """Train a :class:`RoomNet` on ``frames`` for ``config.steps`` steps (CPU, this process's
    torch threads)."""
    if len(frames) < config.batch_size:
        raise TrainRoomsError(f"{len(frames)} frames is fewer than one batch ({config.batch_size})")
    torch.manual_seed(config.seed)
    gen = torch.Generator().manual_seed(config.seed)
    t0 = time.time()
    x_all = torch.from_numpy(prepare(frames, config))
    y_all = torch.from_numpy(frames.room.astype(np.int64))
    model = RoomNet(config.channels, config.dropout)
    loss_fn = nn.CrossEntropyLoss(weight=torch.from_numpy(class_weights(frames.room)))
    opt = torch.optim.AdamW(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda s: 0.5 * (1.0 + math.cos(math.pi * min(s, config.steps) / config.steps))
    )
    losses: list[tuple[int, float]] = []
    running, count = 0.0, 0
    model.train()
    for step in range(1, config.steps + 1):
        idx = torch.randint(len(x_all), (config.batch_size,), generator=gen)
        x = _augment(x_all[idx].float() / 255.0, gen)
        loss = loss_fn(model(x), y_all[idx])
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        running += float(loss.detach())
        count += 1
        if step % config.log_every_steps == 0 or step == config.steps:
            losses.append((step, running / count))
            log(f"step {step}/{config.steps} loss {running / count:.4f} ({time.time() - t0:.0f} s)")
            running, count = 0.0, 0
    model.eval()
    with torch.no_grad():
        correct = 0
        for i in range(0, len(x_all), 256):
            logits = model(x_all[i : i + 256].float() / 255.0)
            correct += int((logits.argmax(1) == y_all[i : i + 256]).sum())
    return TrainResult(model, config, losses, correct / len(x_all), time.time() - t0)


def caveat(card: dict[str, Any]) -> str:
    """What the numbers mean given how the frames looked."""
    if card.get("renderer_options"):
        return (
            "Trained and scored on frames rendered with "
            f"{card['renderer_options']}; see the renderer for what those options vary."
        )
    from lrognav.world.appearance import DEFAULT_APPEARANCE

    return (
        f"The frames were rendered with the renderer's default look (appearance "
        f"{DEFAULT_APPEARANCE!r}: lrognav.world.appearance draws floors, walls and furniture "
        "colours per house from pools shared by every room and object type), so no colour "
        "names the room; compare the accuracies above with the most-frequent-room guess."
    )


def finish_card(
    path: str | Path,
    card: dict[str, Any],
    dev_frames: RoomFrames | None,
    loss_rows: list[tuple[int, float]],
) -> tuple[Path, str]:
    """Score the exported model on ``dev_frames`` (and the ``gt`` backend on the same frames
    for reference), store the card with its evaluation in the model, write ``MODEL.md``;
    returns that path and the evaluation's Markdown."""
    from lrognav import stages
    from lrognav.learning.rooms_eval import score_backend
    from lrognav.perception.rooms_onnx import OnnxRoomClassifier, OnnxRoomModel
    from lrognav.stages import StageKind
    from lrognav.training.cards import write_card

    path = Path(path)
    evaluation_md = "_No development frames given._"
    if dev_frames is not None:
        model = OnnxRoomModel.load(path, "trained", threads=1)
        scores = score_backend("trained", OnnxRoomClassifier(model), dev_frames)
        dev_names = list(dict.fromkeys(map(str, dev_frames.house)))
        card["evaluation"] = {
            "frames": len(dev_frames),
            "houses": dev_names,
            "frames_command": dev_frames.meta.get("command", ""),
            "top1": scores.top1,
            "top3": scores.top3,
            "chance_top1": scores.chance_top1,
            "confusion": scores.confusion,
        }
        references = []
        for truth in ("view", "agent"):
            gt = stages.build(StageKind.ROOMS, "gt", {"seed": 0})
            ref = score_backend(f"gt (truth: {truth})", gt, dev_frames, truth=truth)
            references.append(ref)
            card["evaluation"][f"gt_{truth}"] = {"top1": ref.top1, "top3": ref.top3}
        evaluation_md = (
            f"{len(dev_frames)} frames of {', '.join(dev_names)}, made by "
            f"`{dev_frames.meta.get('command', '?')}`; scored by `lrognav eval-rooms --frames "
            f"DEV.npz --rooms trained --rooms-model {path.name}`.\n\n"
            + scores.markdown()
            + "\n\nFor reference, the `gt` backend (the simulator's true room through the seeded "
            "confusion model at its default confusion_accuracy 0.7, which is the mean probability "
            "its Dirichlet draws give the true room, so its top room is right more often than "
            "that; `lrognav eval-rooms --rooms gt --truth view|agent`): fed the view-centre room "
            "it scores the confusion model itself; fed "
            "the room of the camera's own cell, as the simulator gives it in an episode, it also "
            "pays for every frame that looks into another room.\n\n"
            + "\n".join(
                f"- {r.backend}: top-1 {r.top1:.3f}, top-3 {r.top3:.3f}" for r in references
            )
        )
    card["caveat"] = caveat(card)
    write_card(path, card)
    return write_card_markdown(path, card, evaluation_md, loss_rows), evaluation_md


def write_card_markdown(
    path: Path, card: dict[str, Any], evaluation_md: str, loss_rows: list[tuple[int, float]]
) -> Path:
    """``MODEL.md`` beside ``MODEL.onnx``."""
    from lrognav.training.cards import sha256_file

    onnx_path = Path(path)
    md = onnx_path.with_suffix(".md")
    cfg = card["config"]
    loss_table = "\n".join(f"| {s} | {v:.4f} |" for s, v in loss_rows)
    text = f"""# {onnx_path.stem}: the `trained` room classifier

A small CNN (`RoomNet`, {card["parameters"]:,} parameters) that reads one RGB frame and scores the
19 Gibson room types; the `trained` backend of the `rooms` stage (`lrognav.perception.rooms_onnx`)
publishes its top 3. Trained here on CPU by `lrognav train-rooms` ({card["command"]}).

- **File**: `{onnx_path.name}`, {onnx_path.stat().st_size / 1e6:.2f} MB, sha256 `{sha256_file(onnx_path)}`
- **Input**: RGB resized (PIL-style bilinear) to {cfg["width"]}x{cfg["height"]}, in [0, 1]; output 19 logits
- **Labels**: the room under the camera's view centre (`lrognav.learning.rooms_frames`)
- **Training data**: {card["train_frames"]} frames from {len(card["train_houses"])} houses
  ({", ".join(card["train_houses_summary"])}), made by `{card["frames_meta"].get("command", "?")}`;
  renderer options: {card["renderer_options"] or "none (the default look)"}
- **Steps**: {cfg["steps"]} x batch {cfg["batch_size"]}, AdamW lr {cfg["lr"]} cosine, weight decay
  {cfg["weight_decay"]}, seed {cfg["seed"]}, {card["train_wall_s"]:.0f} s on {card["device"]}
- **Training top-1** (eval mode, training frames): {card["train_top1"]:.3f}
- **ONNX parity**: max |onnxruntime - torch| = {card["parity_max_abs"]:.2e} on the logits of real frames

## Training loss (mean over each logging interval)

| step | loss |
|---|---|
{loss_table}

## Evaluation on the development floors

{evaluation_md}

## Caveat

{card["caveat"]}
"""
    md.write_text(text)
    return md
