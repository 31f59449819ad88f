"""How well an exported goal predictor predicts its labels, in numbers and in pictures.

Consumes an :class:`~lrognav.inference.onnx_model.OnnxPotentialModel` (onnxruntime, no torch) and a
:class:`~lrognav.learning.cache.TrainingCache` (typically of development-floor samples no model
trained on); produces per-head errors (:func:`head_errors`) and a figure of the predicted
potentials beside their labels (:func:`draw_predictions`).

Metrics, over the label-support cells (the frontier blocks, where labels are defined) of each
example, for the example's target category:

- ``<head>_mae``: mean absolute error of the object, area and O2R potentials (O2R in [-1, 1]);
- ``pick_quality``: the object label at the support cell where the model's object potential is
  highest, divided by the best object label of that example (1 = it picks the best frontier);
  ``pick_quality_random`` is the same for a uniformly random support cell (the mean label over
  the maximum), the level a model that knows nothing reaches;
- ``o2r_corr``: Pearson correlation of the predicted and label O2R of the target over the
  support blocks with an O2R label (``labels.o2r_support``), pooled over the examples after
  each target's mean is taken out of both (``o2r_pred_std`` / ``o2r_label_std``: the spread
  left): whether the O2R head tells the rooms of one target's frontiers apart, which is what
  the policy's argmax reads (issue 24.1; a head that knows only each target's average room
  score scores about 0). ``o2r_corr_pooled`` keeps the targets' means in, so it also credits
  knowing that, say, toilets are rare in most rooms.

Examples draw their target and room belief with a generator seeded by the example index, so
two models are scored on identical inputs.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from lrognav.categories import GIBSON_OBJECTS
from lrognav.inference.fusion import NAMED_FUSIONS, fusion_applies, target_planes


def _example(cache, i: int, room_map: bool = True):
    inputs, labels = cache.example(i, np.random.default_rng([7, i]))
    if not room_map:
        # the same draws, then no room evidence: what the network gets from the rest alone
        inputs = dataclasses.replace(inputs, room_map=np.zeros_like(inputs.room_map))
    return inputs, labels


def head_errors(model, cache, indices: list[int], room_map: bool = True) -> dict[str, float]:
    """Mean per-example errors of ``model`` on ``cache`` examples ``indices`` (module doc);
    ``room_map`` False feeds every example's room map as zeros (an ablation at inference)."""
    sums: dict[str, list[float]] = {}
    o2r_pred: list[np.ndarray] = []
    o2r_label: list[np.ndarray] = []
    o2r_target: list[np.ndarray] = []
    fusions = {
        name: dataclasses.replace(f, o2r_negative=model.o2r_negative)
        for name, f in NAMED_FUSIONS.items()
        if name != "object" and fusion_applies(f, model.outputs)
    }
    for i in indices:
        inputs, labels = _example(cache, i, room_map)
        support = labels.support
        if not support.any():
            continue
        t = int(inputs.target_index)
        out = model.run(inputs)
        values = {
            "object_mae": np.abs(out["object"][t] - labels.object[t])[support].mean(),
            "area_mae": np.abs(out["area"][0] - labels.area[0])[support].mean(),
        }
        if "o2r" in out:
            values["o2r_mae"] = np.abs(out["o2r"][t] - labels.o2r[t])[support].mean()
            o2r_pred.append(out["o2r"][t][labels.o2r_support])
            o2r_label.append(labels.o2r[t][labels.o2r_support])
            o2r_target.append(np.full(o2r_label[-1].size, t))
        label = labels.object[t][support]
        if label.max() > 0:
            pick = label[int(np.argmax(out["object"][t][support]))]
            values["pick_quality"] = pick / label.max()
            values["pick_quality_random"] = label.mean() / label.max()
            for name, fusion in fusions.items():
                fused = fusion.fuse(*target_planes(out, t, fusion))[support]
                values[f"pick_quality_{name}"] = label[int(np.argmax(fused))] / label.max()
        for k, v in values.items():
            sums.setdefault(k, []).append(float(v))
    if not sums:
        raise ValueError("none of the examples has label support")
    out = {k: float(np.mean(v)) for k, v in sums.items()}
    out["examples"] = len(sums["object_mae"])
    if o2r_pred:
        out.update(
            o2r_correlation(
                np.concatenate(o2r_pred), np.concatenate(o2r_label), np.concatenate(o2r_target)
            )
        )
    return out


def _pearson(a: np.ndarray, b: np.ndarray) -> float:
    if a.size < 2 or not a.std() > 0 or not b.std() > 0:
        return float("nan")
    return float(np.corrcoef(a, b)[0, 1])


def o2r_correlation(
    predicted: np.ndarray, label: np.ndarray, target: np.ndarray | None = None
) -> dict[str, float]:
    """Of pooled O2R values and their targets (module doc): ``o2r_corr`` (within targets;
    Pearson, NaN when a side is constant or empty), ``o2r_corr_pooled``, the spreads
    ``o2r_pred_std`` / ``o2r_label_std`` within targets and ``o2r_cells``."""
    predicted = np.asarray(predicted, np.float64).ravel()
    label = np.asarray(label, np.float64).ravel()
    target = np.zeros(label.size, int) if target is None else np.asarray(target).ravel()
    centred_p, centred_l = predicted.copy(), label.copy()
    for t in np.unique(target):
        k = target == t
        centred_p[k] -= predicted[k].mean()
        centred_l[k] -= label[k].mean()
    return {
        "o2r_corr": _pearson(centred_p, centred_l),
        "o2r_corr_pooled": _pearson(predicted, label),
        "o2r_pred_std": float(centred_p.std()) if predicted.size else float("nan"),
        "o2r_label_std": float(centred_l.std()) if label.size else float("nan"),
        "o2r_cells": int(label.size),
    }


def draw_predictions(model, cache, indices: list[int], path: str | Path, title: str = "") -> Path:
    """One row per example: the partial map, then label and prediction of the target's object
    potential, the area potential and the target's O2R potential (support cells only)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    heads = [("object", "object"), ("area", "area")]
    has_o2r = "o2r" in model.outputs
    if has_o2r:
        heads.append(("o2r", "O2R"))
    cols = 1 + 2 * len(heads)
    fig, axes = plt.subplots(
        len(indices), cols, figsize=(2.2 * cols, 2.3 * len(indices)), squeeze=False
    )
    for row, i in enumerate(indices):
        inputs, labels = _example(cache, i)
        t = int(inputs.target_index)
        out = model.run(inputs)
        m = inputs.map
        picture = np.ones((*m.shape[1:], 3))
        picture[m[0] > 0] = (0.85, 0.85, 0.85)  # free
        picture[m[1] > 0] = (0.3, 0.3, 0.3)  # walls
        picture[m[2:].any(axis=0)] = (0.2, 0.5, 0.9)  # objects
        picture[m[2 + t] > 0] = (0.9, 0.2, 0.2)  # the target
        # zoom every panel of the row on what is mapped or labelled (the crop is mostly empty)
        seen = m.any(axis=0) | labels.support
        rows_, cols_ = np.nonzero(seen)
        margin = 3
        view = (
            (max(rows_.min() - margin, 0), min(rows_.max() + margin, seen.shape[0] - 1))
            if rows_.size
            else (0, seen.shape[0] - 1),
            (max(cols_.min() - margin, 0), min(cols_.max() + margin, seen.shape[1] - 1))
            if cols_.size
            else (0, seen.shape[1] - 1),
        )
        axes[row, 0].imshow(picture)
        axes[row, 0].set_title(f"#{i}: {GIBSON_OBJECTS[t]}", fontsize=8)
        for k, (head, name) in enumerate(heads):
            plane = 0 if head == "area" else t
            lo = -1.0 if head == "o2r" else 0.0
            # O2R labels exist on the support blocks with a room only
            cells = labels.o2r_support if head == "o2r" else labels.support
            label = np.where(cells, getattr(labels, head)[plane], np.nan)
            pred = np.where(cells, out[head][plane], np.nan)
            for j, (img, what) in enumerate(((label, "label"), (pred, "predicted"))):
                ax = axes[row, 1 + 2 * k + j]
                ax.imshow(picture * 0.35 + 0.65)
                ax.imshow(img, cmap="viridis", vmin=lo, vmax=1.0, interpolation="nearest")
                ax.set_title(f"{name} {what}", fontsize=8)
        for ax in axes[row]:
            ax.set_ylim(view[0][1] + 0.5, view[0][0] - 0.5)
            ax.set_xlim(view[1][0] - 0.5, view[1][1] + 0.5)
    for ax in axes.ravel():
        ax.set_xticks([])
        ax.set_yticks([])
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
