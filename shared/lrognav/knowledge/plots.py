"""Heatmaps of O2R matrices and real object-room statistics, and side-by-side comparison figures.

Consumes :class:`~lrognav.knowledge.o2r.O2RMatrix`, :class:`~lrognav.knowledge.stats.CooccurrenceStats`
and :class:`~lrognav.knowledge.stats.Comparison` objects; produces PNG files (matplotlib, Agg
canvas, no pyplot state, so it runs headless and in threads). Real statistics are coloured by
value / row maximum, so that each object's ranking of rooms reads at a glance whatever its
abundance, and annotated with the raw value.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from lrognav.knowledge.o2r import O2RMatrix
from lrognav.knowledge.stats import STATISTICS, Comparison, CooccurrenceStats

_DPI = 150


def _figure(width_in: float, height_in: float):
    from matplotlib.figure import Figure

    return Figure(figsize=(width_in, height_in), dpi=_DPI, layout="constrained")


def _size(n_rows: int, n_cols: int) -> tuple[float, float]:
    return (2.5 + 0.42 * n_cols, 1.8 + 0.3 * n_rows)


def _draw(
    ax,
    colours: np.ndarray,
    labels: np.ndarray,
    rows: Sequence[str],
    cols: Sequence[str],
    cmap: str,
    vmin: float,
    vmax: float,
    fmt: str,
):
    import matplotlib as mpl

    colormap = mpl.colormaps[cmap].with_extremes(bad="#d0d0d0")
    image = ax.imshow(
        np.ma.masked_invalid(colours), cmap=colormap, vmin=vmin, vmax=vmax, aspect="auto"
    )
    ax.set_xticks(range(len(cols)), [c.replace("_", " ") for c in cols], rotation=60, ha="right")
    ax.set_yticks(range(len(rows)), list(rows))
    ax.tick_params(labelsize=7)
    fontsize = 6 if len(cols) <= 20 else 4.5
    span = vmax - vmin
    for r in range(labels.shape[0]):
        for c in range(labels.shape[1]):
            value = labels[r, c]
            if np.isnan(value):
                continue
            shade = colours[r, c]
            # Dark text on light cells, light text on dark ones (both ends of a diverging map).
            mid = (shade - vmin) / span if span else 0.5
            dark = 0.25 < mid < 0.75 if cmap.startswith("RdBu") else mid > 0.6
            ax.text(
                c,
                r,
                fmt.format(value),
                ha="center",
                va="center",
                fontsize=fontsize,
                color="black" if dark else "white",
            )
    return image


def matrix_heatmap(matrix: O2RMatrix, path: str | Path, title: str, kind: str = "score") -> Path:
    """One O2R array (score in [-1, 1], positive or negative in [0, 1]) as an annotated heatmap."""
    values = matrix.matrix(kind)  # type: ignore[arg-type]
    if kind == "score":
        cmap, vmin, vmax = "RdBu", -1.0, 1.0
    else:
        cmap, vmin, vmax = "viridis", 0.0, 1.0
    fig = _figure(*_size(*values.shape))
    ax = fig.add_subplot()
    image = _draw(ax, values, values, matrix.objects, matrix.rooms, cmap, vmin, vmax, "{:.2f}")
    fig.colorbar(image, ax=ax, shrink=0.8, label=f"LLM {kind}")
    ax.set_title(title, fontsize=9)
    return _save(fig, path)


def _row_normalised(values: np.ndarray) -> np.ndarray:
    with np.errstate(invalid="ignore", divide="ignore"):
        peak = np.nanmax(np.where(np.isnan(values), -np.inf, values), axis=1, keepdims=True)
        return np.where(peak > 0, values / peak, 0.0 * values)


def stats_heatmap(stats: CooccurrenceStats, statistic: str, path: str | Path) -> Path:
    """One real statistic, coloured by value / row maximum and annotated with the value."""
    values = stats.statistic(statistic)
    fig = _figure(*_size(*values.shape))
    ax = fig.add_subplot()
    image = _draw(
        ax,
        _row_normalised(values),
        values,
        stats.objects,
        [f"{r} ({int(n)})" for r, n in zip(stats.rooms, stats.room_counts, strict=True)],
        "viridis",
        0.0,
        1.0,
        "{:.2f}",
    )
    fig.colorbar(image, ax=ax, shrink=0.8, label="value / row maximum")
    ax.set_title(
        f"{stats.title}\n{STATISTICS[statistic]} (rooms of each category in brackets)", fontsize=9
    )
    return _save(fig, path)


def comparison_figure(
    matrix: O2RMatrix, stats: CooccurrenceStats, comparison: Comparison, path: str | Path
) -> Path:
    """LLM matrix | real statistic | per-object Spearman rho, on the objects and rooms compared."""
    objects = list(comparison.objects)
    rooms = list(comparison.rooms_used)
    llm = matrix.matrix(comparison.kind)  # type: ignore[arg-type]
    llm_part = llm[
        np.ix_([matrix.object_index(o) for o in objects], [matrix.room_index(r) for r in rooms])
    ]
    real = stats.statistic(comparison.statistic)
    real_part = real[
        np.ix_([stats.objects.index(o) for o in objects], [stats.rooms.index(r) for r in rooms])
    ]
    width, height = _size(len(objects), len(rooms))
    fig = _figure(2 * width + 3.0, height)
    grid = fig.add_gridspec(1, 3, width_ratios=[len(rooms), len(rooms), 6])
    ax_llm, ax_real, ax_rho = (fig.add_subplot(grid[0, i]) for i in range(3))
    score_cmap = ("RdBu", -1.0, 1.0) if comparison.kind == "score" else ("viridis", 0.0, 1.0)
    image = _draw(ax_llm, llm_part, llm_part, objects, rooms, *score_cmap, "{:.2f}")
    fig.colorbar(image, ax=ax_llm, shrink=0.7, location="bottom", label=f"LLM {comparison.kind}")
    ax_llm.set_title(f"{comparison.llm}: {comparison.kind}", fontsize=9)
    image = _draw(
        ax_real,
        _row_normalised(real_part),
        real_part,
        objects,
        rooms,
        "viridis",
        0.0,
        1.0,
        "{:.2f}",
    )
    fig.colorbar(image, ax=ax_real, shrink=0.7, location="bottom", label="value / row maximum")
    ax_real.set_title(f"{stats.title}\n{STATISTICS[comparison.statistic]}", fontsize=8)
    ax_real.set_yticklabels([])
    rho = [row.spearman if row.spearman is not None else 0.0 for row in comparison.rows]
    colours = ["#4c72b0" if row.spearman is not None else "#bbbbbb" for row in comparison.rows]
    positions = np.arange(len(objects))
    ax_rho.barh(positions, rho, color=colours)
    for y, row in zip(positions, comparison.rows, strict=True):
        if row.flag:
            ax_rho.text(0.02, y, row.flag, va="center", fontsize=5.5, color="#555555")
    ax_rho.set_ylim(len(objects) - 0.5, -0.5)
    ax_rho.set_yticks(positions, [""] * len(objects))
    ax_rho.set_xlim(-1.0, 1.0)
    ax_rho.axvline(0.0, color="black", linewidth=0.6)
    mean = comparison.mean("spearman")
    mean_text = "-" if mean is None else f"{mean:+.2f}"
    ax_rho.set_title(f"Spearman rho per object\nmean {mean_text}", fontsize=8)
    ax_rho.tick_params(labelsize=7)
    return _save(fig, path)


def _save(fig, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    return path
