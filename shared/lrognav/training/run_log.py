"""The goal predictor's run logs: ``train_log.csv`` rows, the loss curves, the loss window.

Consumes per-step loss terms and per-validation losses of :mod:`lrognav.training.trainer`;
produces ``train_log.csv`` (step, epoch, lr, train and validation totals and terms, samples/s,
wall s; resumable at a step) and ``loss_curves.png`` (train and validation curve per term).
"""

from __future__ import annotations

import csv
import os
import time
from pathlib import Path


class LossWindow:
    """Sums of the training loss terms since the last log row, and the steps they cover."""

    def __init__(self) -> None:
        self.sums: dict[str, float] = {}
        self.steps = 0
        self.t = time.perf_counter()

    def add(self, values: dict[str, float]) -> None:
        for k, v in values.items():
            self.sums[k] = self.sums.get(k, 0.0) + v
        self.steps += 1

    def samples_per_s(self, batch_size: int, world: int, now: float) -> float:
        return self.steps * batch_size * world / max(now - self.t, 1e-9)

    def means(self) -> dict[str, float]:
        """``train_<term>``: each term's mean over the window."""
        return {f"train_{k}": v / max(self.steps, 1) for k, v in self.sums.items()}

    def reset(self) -> None:
        self.sums, self.steps = {}, 0
        self.t = time.perf_counter()


class RunLog:
    """``train_log.csv`` rows (kept in memory too, for the curves), resumable at a step."""

    def __init__(self, path: Path, resume_step: int | None) -> None:
        self.path = path
        self.rows: list[dict] = []
        self.fields: list[str] | None = None
        if resume_step is not None and path.is_file():
            with path.open(newline="") as f:
                reader = csv.DictReader(f)
                self.fields = list(reader.fieldnames or []) or None
                for row in reader:
                    try:
                        if int(row["step"]) <= resume_step:
                            self.rows.append(row)
                    except (KeyError, ValueError):
                        continue
            self._rewrite()
        elif path.exists():
            path.unlink()

    @staticmethod
    def fields_for(terms: list[str]) -> list[str]:
        head = ["step", "epoch", "lr", "train_total", *(f"train_{t}" for t in terms)]
        return [*head, "val_total", *(f"val_{t}" for t in terms), "samples_per_s", "wall_s"]

    def _rewrite(self) -> None:
        if self.fields is None:
            return
        tmp = self.path.with_name(self.path.name + ".tmp")
        with tmp.open("w", newline="") as f:
            writer = csv.DictWriter(f, self.fields, extrasaction="ignore")
            writer.writeheader()
            writer.writerows(self.rows)
        os.replace(tmp, self.path)

    def append(self, row: dict, terms: list[str]) -> None:
        fields = self.fields_for(terms)
        # Validation metrics beyond the loss terms (head errors) get columns the first time
        # they appear; rows without them leave those cells empty.
        known = set(fields) | set(self.fields or ())
        extra = [k for k in row if k.startswith("val_") and k not in known]
        previous = [k for k in (self.fields or ()) if k not in fields]
        fields = [*fields[:-2], *previous, *extra, *fields[-2:]]
        row = {k: _fmt(v) for k, v in row.items()}
        self.rows.append(row)
        if self.fields != fields:
            self.fields = fields
            self._rewrite()
            return
        with self.path.open("a", newline="") as f:
            csv.DictWriter(f, self.fields, extrasaction="ignore").writerow(row)

    def plot(self, path: Path) -> None:
        plot_curves(self.rows, path)


def _fmt(value: object) -> object:
    if isinstance(value, float):
        return f"{value:.6g}"
    return value


def plot_curves(rows: list[dict], path: Path) -> None:
    """Train (lines) and validation (dots) losses against the step: the total in one panel,
    then one panel per head holding its terms (``object_pho`` and ``object_ssim`` together)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    if not rows:
        return
    names = [k[len("train_") :] for k in rows[0] if k.startswith("train_")]
    if not names:
        return
    panels: dict[str, list[str]] = {}
    for name in names:
        panels.setdefault("total" if name == "total" else name.split("_")[0], []).append(name)
    fig = Figure(figsize=(4.0 * len(panels), 3.2))
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, len(panels), squeeze=False)[0]
    for ax, (panel, terms) in zip(axes, panels.items(), strict=True):
        values: list[float] = []
        for i, term in enumerate(terms):
            color = f"C{i}"
            for split, style in (("train", "-"), ("val", "o--")):
                pts = [
                    (float(r["step"]), float(r[f"{split}_{term}"]))
                    for r in rows
                    if r.get(f"{split}_{term}") not in (None, "")
                ]
                if pts:
                    xs, ys = zip(*pts, strict=True)
                    values += ys
                    ax.plot(xs, ys, style, color=color, markersize=3, label=f"{split} {term}")
        ax.set_title(panel)
        ax.set_xlabel("step")
        ax.grid(alpha=0.3)
        if values and min(values) > 0:
            ax.set_yscale("log")
        ax.legend(fontsize=7)
    fig.subplots_adjust(left=0.07, right=0.98, bottom=0.16, top=0.9, wspace=0.35)
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp, dpi=80)
    os.replace(tmp, path)
