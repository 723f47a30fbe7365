"""Run logging: CSV metrics, optional TensorBoard, loss-curve PNG (main process only).

``metrics.csv`` has one row per ``log_every`` steps (window means of the losses). On resume, rows
after the resumed step (written by the interrupted run after its last checkpoint) are dropped so
the file reads like an uninterrupted run.
"""

from __future__ import annotations

import csv
import importlib.util
import io
import math
from pathlib import Path
from typing import Any

from hoisynth._io import atomic_write_bytes, atomic_write_text

METRICS_FILE = "metrics.csv"
PLOT_FILE = "loss.png"


def tensorboard_available() -> bool:
    return importlib.util.find_spec("tensorboard") is not None


def read_metrics(path: str | Path) -> list[dict[str, float]]:
    """Rows of a ``metrics.csv`` as floats (empty cells are skipped)."""
    p = Path(path)
    if not p.is_file():
        return []
    with p.open(newline="") as handle:
        return [
            {k: float(v) for k, v in row.items() if v not in (None, "")}
            for row in csv.DictReader(handle)
        ]


class MetricsLogger:
    """Append-style CSV logger whose header grows with new keys.

    Args:
        out_dir: run folder (``metrics.csv`` goes there).
        resume_step: keep existing rows up to this step (None = start a fresh file).
        tensorboard: also write TensorBoard scalars (if the package is installed).
    """

    def __init__(
        self, out_dir: str | Path, resume_step: int | None = None, tensorboard: bool = False
    ) -> None:
        self.dir = Path(out_dir)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.path = self.dir / METRICS_FILE
        self.rows: list[dict[str, float]] = []
        if resume_step is not None:
            self.rows = [r for r in read_metrics(self.path) if r.get("step", 0) <= resume_step]
        self.columns: list[str] = ["step"]
        for row in self.rows:
            self._add_columns(row)
        self._rewrite()
        self.writer = None
        if tensorboard and tensorboard_available():
            from torch.utils.tensorboard import SummaryWriter

            self.writer = SummaryWriter(log_dir=str(self.dir / "tensorboard"))

    def _add_columns(self, row: dict[str, Any]) -> bool:
        new = [k for k in row if k not in self.columns]
        self.columns.extend(new)
        return bool(new)

    def _format(self, row: dict[str, Any]) -> list[str]:
        out = []
        for c in self.columns:
            v = row.get(c)
            if v is None:
                out.append("")
            elif c == "step":
                out.append(str(int(v)))
            else:
                out.append(repr(float(v)))  # repr: exact round trip
        return out

    def _rewrite(self) -> None:
        buf = io.StringIO()
        w = csv.writer(buf)
        w.writerow(self.columns)
        for row in self.rows:
            w.writerow(self._format(row))
        atomic_write_text(self.path, buf.getvalue())

    def log(self, step: int, values: dict[str, float]) -> None:
        """Add one row (``step`` plus float values)."""
        row = {"step": float(step), **{k: float(v) for k, v in values.items()}}
        self.rows.append(row)
        if self._add_columns(row):
            self._rewrite()
        else:
            with self.path.open("a", newline="") as handle:
                csv.writer(handle).writerow(self._format(row))
        if self.writer is not None:
            for k, v in values.items():
                self.writer.add_scalar(f"train/{k}", float(v), int(step))

    def plot(self) -> Path | None:
        """Write ``loss.png`` from the rows so far (None when there is nothing to plot)."""
        return plot_loss_curve(self.rows, self.dir / PLOT_FILE)

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
            self.writer = None


def plot_loss_curve(rows: list[dict[str, float]], path: str | Path) -> Path | None:
    """Loss (log scale) against step for every ``loss*`` column, written atomically as PNG."""
    rows = [r for r in rows if "step" in r]
    keys = sorted({k for r in rows for k in r if k.startswith("loss")})
    if not rows or not keys:
        return None
    from matplotlib.figure import Figure  # no pyplot: no global state, no GUI backend

    fig = Figure(figsize=(6, 3.5), dpi=100)
    ax = fig.subplots()
    positive = True
    for k in keys:
        pts = [(r["step"], r[k]) for r in rows if k in r and math.isfinite(r[k])]
        if pts:
            ax.plot([p[0] for p in pts], [p[1] for p in pts], label=k, linewidth=1.2)
            positive &= all(p[1] > 0 for p in pts)
    if positive:
        ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_ylabel("loss")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    atomic_write_bytes(path, buf.getvalue())
    return Path(path)
