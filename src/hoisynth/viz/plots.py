"""Figures for training and evaluation: loss curves, metric bar charts, value distributions.

All figures use matplotlib's Agg canvas directly (no pyplot state, no display) and are written
atomically as PNG. Each function returns the ``matplotlib.figure.Figure`` it saved, so callers
and tests can inspect or restyle it.
"""

from __future__ import annotations

import csv
import io
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hoisynth._io import atomic_write_bytes
from hoisynth.errors import HoisynthError

__all__ = [
    "PlotError",
    "ema_smooth",
    "plot_distribution",
    "plot_loss_curves",
    "plot_metric_bars",
    "read_loss_csv",
]

#: Column names recognised as the x axis of a loss CSV, in order of preference.
X_COLUMNS: tuple[str, ...] = ("step", "iteration", "iter", "epoch")


class PlotError(HoisynthError):
    """Plot input is malformed (missing file, no numeric series, bad option)."""


# ----------------------------------------------------------------------------- helpers
def _figure(width: float, height: float) -> Any:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=100)
    FigureCanvasAgg(fig)
    return fig


def _check_png(out_png: str | os.PathLike[str]) -> Path:
    path = Path(out_png)
    if path.suffix.lower() != ".png":
        raise PlotError(f"plot output {str(path)!r} must end in .png; rename it")
    if path.is_dir():
        raise PlotError(f"plot output {str(path)!r} is a folder; give a file name like plot.png")
    return path


def _save(fig: Any, out_png: str | os.PathLike[str]) -> None:
    path = _check_png(out_png)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", bbox_inches="tight")
    atomic_write_bytes(path, buf.getvalue())


def ema_smooth(values: np.ndarray, weight: float) -> np.ndarray:
    """Debiased exponential moving average (TensorBoard-style) of a 1-D series.

    ``s_t = weight * s_{t-1} + (1 - weight) * y_t`` from ``s_{-1} = 0``, divided by
    ``1 - weight**(t+1)`` so early values are not pulled toward zero. NaNs are skipped
    (they stay NaN and do not advance the average). ``weight`` in [0, 1); 0 returns a copy.
    """
    if not 0.0 <= weight < 1.0:
        raise PlotError(f"smoothing must be in [0, 1); got {weight}")
    y = np.asarray(values, dtype=np.float64)
    out = np.full_like(y, np.nan)
    acc, n = 0.0, 0
    for i, v in enumerate(y):
        if not np.isfinite(v):
            continue
        acc = weight * acc + (1.0 - weight) * v
        n += 1
        out[i] = acc / (1.0 - weight**n)
    return out


def read_loss_csv(path: str | os.PathLike[str]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Series of a loss log CSV: header row, an optional x column (``step``/``epoch``/...).

    Every other column with at least one numeric cell becomes a series; empty or non-numeric
    cells are skipped (a validation loss logged every k steps has gaps).

    Returns:
        name -> (x (N,), y (N,)) float64 arrays.
    """
    p = Path(path)
    if not p.is_file():
        raise PlotError(f"loss log {str(p)!r} does not exist; check the path")
    with open(p, newline="", encoding="utf-8") as handle:
        rows = list(csv.reader(handle))
    if len(rows) < 2:
        raise PlotError(f"loss log {str(p)!r} has no data rows; it needs a header and values")
    header = [h.strip() for h in rows[0]]

    def num(cell: str) -> float:
        try:
            return float(cell)
        except ValueError:
            return math.nan

    table = np.array(
        [[num(c) for c in (r + [""] * len(header))[: len(header)]] for r in rows[1:] if r],
        dtype=np.float64,
    )
    x_col = next((header.index(c) for c in X_COLUMNS if c in header), None)
    x_all = table[:, x_col] if x_col is not None else np.arange(len(table), dtype=np.float64)
    series = {}
    for j, name in enumerate(header):
        if j == x_col:
            continue
        y = table[:, j]
        ok = np.isfinite(y) & np.isfinite(x_all)
        if ok.any():
            series[name] = (x_all[ok], y[ok])
    if not series:
        raise PlotError(f"loss log {str(p)!r} has no numeric columns besides the step; check it")
    return series


def _series_from(
    source: str | os.PathLike[str] | Mapping[str, Any],
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    if isinstance(source, str | os.PathLike):
        return read_loss_csv(source)
    if not isinstance(source, Mapping) or not source:
        raise PlotError("loss curves need a CSV path or a non-empty dict name -> values")
    out = {}
    for name, value in source.items():
        if isinstance(value, tuple) and len(value) == 2:
            x, y = (np.asarray(v, dtype=np.float64).ravel() for v in value)
        else:
            y = np.asarray(value, dtype=np.float64).ravel()
            x = np.arange(len(y), dtype=np.float64)
        if len(x) != len(y) or len(y) == 0:
            raise PlotError(
                f"series {name!r} has {len(x)} x values and {len(y)} y values; give equal, "
                "non-zero lengths"
            )
        out[str(name)] = (x, y)
    return out


# ----------------------------------------------------------------------------- plots
def plot_loss_curves(
    source: str | os.PathLike[str] | Mapping[str, Any],
    out_png: str | os.PathLike[str],
    *,
    log_y: bool = False,
    smoothing: float = 0.0,
    columns: Sequence[str] | None = None,
    title: str | None = None,
    xlabel: str = "step",
    ylabel: str = "loss",
) -> Any:
    """Training curves, one line per series.

    Args:
        source: a loss-log CSV path (see :func:`read_loss_csv`) or a dict name -> y values
            (x = 0..N-1) or name -> ``(x, y)``.
        out_png: output ``.png``.
        log_y: logarithmic y axis (all plotted values must then be positive).
        smoothing: EMA weight in [0, 1) per step of the most densely logged series
            (:func:`ema_smooth`; sparser series get ``weight ** spacing_ratio``, the same time
            constant in steps); when > 0 the raw curve is drawn faintly behind the smoothed one.
        columns: only these series (default all).
        title, xlabel, ylabel: labels.

    Returns:
        The saved figure.
    """
    _check_png(out_png)
    series = _series_from(source)
    if columns is not None:
        missing = [c for c in columns if c not in series]
        if missing:
            raise PlotError(f"series {missing} not found; available: {', '.join(series)}")
        series = {c: series[c] for c in columns}
    if log_y:
        for name, (_, y) in series.items():
            finite = y[np.isfinite(y)]
            if finite.size and finite.min() <= 0:
                raise PlotError(
                    f"log_y needs positive values but {name!r} reaches {finite.min():g}; "
                    "plot it with log_y=False"
                )
    if not 0.0 <= smoothing < 1.0:
        raise PlotError(f"smoothing must be in [0, 1); got {smoothing}")
    # Same smoothing time constant in x units for every series: a validation loss logged
    # every 20 steps gets weight w**20 per point, not w (which would lag 20 times as much).
    spacing = {
        n: float(np.median(np.diff(x))) if len(x) > 1 else 1.0 for n, (x, _) in series.items()
    }
    ref = min((d for d in spacing.values() if d > 0), default=1.0)
    fig = _figure(7.0, 4.2)
    ax = fig.add_subplot(1, 1, 1)
    for k, (name, (x, y)) in enumerate(series.items()):
        colour = f"C{k % 10}"
        if smoothing > 0:
            w = smoothing ** max(spacing[name] / ref, 1.0)
            ax.plot(x, y, color=colour, alpha=0.25, linewidth=1.0)
            ax.plot(x, ema_smooth(y, w), color=colour, linewidth=1.8, label=name)
        else:
            ax.plot(x, y, color=colour, linewidth=1.5, label=name)
    if log_y:
        ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3, which="both")
    ax.legend(loc="best", fontsize=9)
    if title:
        ax.set_title(title)
    _save(fig, out_png)
    return fig


def _mean_ci(value: Any, method: str, metric: str) -> tuple[float, float]:
    if isinstance(value, int | float | np.floating | np.integer):
        return float(value), 0.0
    try:
        mean, ci = (float(v) for v in value)
    except (TypeError, ValueError):
        raise PlotError(
            f"table[{method!r}][{metric!r}] is {value!r}; give a number or (mean, ci)"
        ) from None
    return mean, ci


def plot_metric_bars(
    table: Mapping[str, Mapping[str, Any]],
    out_png: str | os.PathLike[str],
    *,
    metrics: Sequence[str] | None = None,
    title: str | None = None,
    lower_is_better: Mapping[str, bool] | None = None,
    cols: int = 4,
) -> Any:
    """Bar charts of a metric table: one panel per metric, one bar per method, CI error bars.

    Args:
        table: method -> metric -> ``(mean, ci)`` (ci = half-width of the interval, drawn as
            the error bar) or a bare mean. A method may lack some metrics (no bar).
        out_png: output ``.png``.
        metrics: panel order (default: first-seen order over the table).
        title: figure title.
        lower_is_better: metric -> True/False, shown as an arrow in the panel title.
        cols: panels per row.

    Returns:
        The saved figure.
    """
    _check_png(out_png)
    if not isinstance(table, Mapping) or not table:
        raise PlotError("metric table is empty; pass method -> metric -> (mean, ci)")
    methods = [str(m) for m in table]
    if metrics is None:
        metrics = list(dict.fromkeys(k for row in table.values() for k in row))
    if not metrics:
        raise PlotError("metric table has no metrics; pass method -> metric -> (mean, ci)")
    cols = max(1, min(int(cols), len(metrics)))
    rows = math.ceil(len(metrics) / cols)
    fig = _figure(2.2 + 2.6 * cols, 0.6 + 2.8 * rows)
    x = np.arange(len(methods))
    colours = [f"C{k % 10}" for k in range(len(methods))]
    for i, metric in enumerate(metrics):
        ax = fig.add_subplot(rows, cols, i + 1)
        means, cis = [], []
        for method, row in table.items():
            if metric in row:
                mean, ci = _mean_ci(row[metric], str(method), metric)
            else:
                mean, ci = math.nan, 0.0
            means.append(mean)
            cis.append(abs(ci))
        ax.bar(x, means, yerr=cis, color=colours, capsize=4, edgecolor="black", linewidth=0.5)
        ax.set_xticks(x)
        ax.set_xticklabels(methods, rotation=30, ha="right", fontsize=8)
        arrow = ""
        if lower_is_better and metric in lower_is_better:
            arrow = " (lower better)" if lower_is_better[metric] else " (higher better)"
        ax.set_title(metric + arrow, fontsize=10)
        ax.grid(True, axis="y", alpha=0.3)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    _save(fig, out_png)
    return fig


def plot_distribution(
    values: Mapping[str, Sequence[float] | np.ndarray],
    out_png: str | os.PathLike[str],
    *,
    kind: str = "hist",
    bins: int = 30,
    xlabel: str = "value",
    title: str | None = None,
) -> Any:
    """Distribution of a per-sample quantity for each method.

    Args:
        values: method -> 1-D values (non-finite ones are dropped).
        out_png: output ``.png``.
        kind: ``"hist"`` (overlaid density step-histograms on shared bins) or ``"box"``.
        bins: number of histogram bins.
        xlabel: name of the quantity; title: figure title.

    Returns:
        The saved figure.
    """
    _check_png(out_png)
    if kind not in ("hist", "box"):
        raise PlotError(f"unknown distribution plot kind {kind!r}; use 'hist' or 'box'")
    if not isinstance(values, Mapping) or not values:
        raise PlotError("distribution plot needs a non-empty dict method -> values")
    data = {}
    for name, v in values.items():
        arr = np.asarray(v, dtype=np.float64).ravel()
        arr = arr[np.isfinite(arr)]
        if arr.size == 0:
            raise PlotError(f"method {name!r} has no finite values; drop it or fix the data")
        data[str(name)] = arr
    fig = _figure(7.0, 4.2)
    ax = fig.add_subplot(1, 1, 1)
    if kind == "hist":
        allv = np.concatenate(list(data.values()))
        lo, hi = float(allv.min()), float(allv.max())
        if hi <= lo:
            lo, hi = lo - 0.5, hi + 0.5
        edges = np.linspace(lo, hi, max(1, int(bins)) + 1)
        for k, (name, arr) in enumerate(data.items()):
            ax.hist(
                arr, bins=edges, density=True, histtype="stepfilled", alpha=0.25, color=f"C{k % 10}"
            )
            ax.hist(
                arr,
                bins=edges,
                density=True,
                histtype="step",
                linewidth=1.5,
                color=f"C{k % 10}",
                label=f"{name} (n={arr.size})",
            )
        ax.set_xlabel(xlabel)
        ax.set_ylabel("density")
        ax.legend(loc="best", fontsize=9)
    else:
        ax.boxplot(list(data.values()), showmeans=True)
        ax.set_xticks(np.arange(1, len(data) + 1))
        ax.set_xticklabels(list(data), rotation=30, ha="right")
        ax.set_ylabel(xlabel)
    ax.grid(True, alpha=0.3)
    if title:
        ax.set_title(title)
    _save(fig, out_png)
    return fig
