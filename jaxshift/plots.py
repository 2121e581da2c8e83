"""Confusion matrices as CSV (always) and PNG with class names, and a training run's learning
curves as PNG (when matplotlib, the optional ``plots`` extra, is installed; otherwise one notice
line and no PNG)."""

from __future__ import annotations

import csv
import importlib
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Sequence

import numpy as np

from jaxshift.run_folder import read_metrics

MATPLOTLIB_NOTICE = "matplotlib is not installed: confusion-matrix PNGs skipped, CSVs written (pip install 'jaxshift[plots]')"
CURVES_NOTICE = "matplotlib is not installed: learning-curve PNG skipped, metrics.jsonl has the numbers (pip install 'jaxshift[plots]')"


@dataclass(frozen=True)
class ConfusionFiles:
    csv: Path
    png: Path | None


def write_confusion_csv(confusion: np.ndarray, class_names: Sequence[str], path: str | Path) -> Path:
    """Rows = true class, columns = predicted class; first row and column hold the class names."""
    confusion = _checked(confusion, class_names)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["true \\ predicted"] + list(class_names))
        for name, row in zip(class_names, confusion):
            writer.writerow([name] + [int(value) for value in row])
    return path


def _checked(confusion: np.ndarray, class_names: Sequence[str]) -> np.ndarray:
    confusion = np.asarray(confusion)
    if confusion.shape != (len(class_names), len(class_names)):
        raise ValueError(f"confusion matrix must be ({len(class_names)}, {len(class_names)}), got {confusion.shape}")
    return confusion


def pyplot():
    """matplotlib.pyplot with a file-only backend, or None when matplotlib is missing."""
    try:
        matplotlib = importlib.import_module("matplotlib")
    except ImportError:
        return None
    matplotlib.use("Agg", force=True)
    return importlib.import_module("matplotlib.pyplot")


def plot_confusion_png(
    confusion: np.ndarray, class_names: Sequence[str], path: str | Path, *, title: str = ""
) -> Path | None:
    """Row-normalised confusion matrix with counts in the cells; None when matplotlib is missing."""
    confusion = _checked(confusion, class_names)
    plt = pyplot()
    if plt is None:
        return None
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    totals = confusion.sum(axis=1, keepdims=True)
    # Row-normalised colours: a class with few samples is as readable as a frequent one.
    fractions = np.divide(confusion, np.maximum(totals, 1), dtype=np.float64)
    size = max(4.0, 0.45 * len(class_names) + 2.0)
    figure, axes = plt.subplots(figsize=(size, size))
    try:
        axes.imshow(fractions, cmap="Blues", vmin=0.0, vmax=1.0)
        ticks = np.arange(len(class_names))
        axes.set_xticks(ticks, labels=list(class_names), rotation=90)
        axes.set_yticks(ticks, labels=list(class_names))
        axes.set_xlabel("predicted")
        axes.set_ylabel("true")
        if title:
            axes.set_title(title)
        for row in range(len(class_names)):
            for column in range(len(class_names)):
                if confusion[row, column]:
                    colour = "white" if fractions[row, column] > 0.5 else "black"
                    axes.text(column, row, str(int(confusion[row, column])), ha="center", va="center",
                              color=colour, fontsize=7)
        figure.tight_layout()
        figure.savefig(path, dpi=120)
    finally:
        plt.close(figure)
    return path


def save_confusion(
    confusion: np.ndarray,
    class_names: Sequence[str],
    stem: str | Path,
    *,
    title: str = "",
    notice_stream: IO[str] | None = None,
    quiet: bool = False,
) -> ConfusionFiles:
    """``stem``.csv always, ``stem``.png when matplotlib is there (else one notice line on stderr,
    unless ``quiet``: a caller saving many matrices says it once itself)."""
    stem = Path(stem)
    csv_path = write_confusion_csv(confusion, class_names, stem.with_suffix(".csv"))
    png_path = plot_confusion_png(confusion, class_names, stem.with_suffix(".png"), title=title)
    if png_path is None and not quiet:
        stream = notice_stream if notice_stream is not None else sys.stderr
        stream.write(MATPLOTLIB_NOTICE + "\n")
    return ConfusionFiles(csv_path, png_path)


# ---------------------------------------------------------------------------------- learning curves

# (metric key in metrics.jsonl, legend label), per panel: loss, then top-1.
_CURVES: tuple[tuple[str, tuple[tuple[str, str], ...]], ...] = (
    ("loss", (("train_loss", "train"), ("val_loss", "validation"))),
    ("top-1 %", (("train_top1", "train"), ("val_top1", "validation"))),
)


def plot_learning_curves(metrics_path: str | Path, path: str | Path, *, title: str = "") -> Path | None:
    """Loss and top-1 per epoch (train and validation) from ``metrics_path`` (a run's metrics.jsonl)
    as a two-panel PNG at ``path``; None when matplotlib is missing. The records are read by
    :func:`jaxshift.run_folder.read_metrics` (an incomplete last line, left by a kill, is left out)."""
    records, _ = read_metrics(metrics_path)
    if not records:
        raise ValueError(f"{metrics_path}: no epoch records to plot")
    plt = pyplot()
    if plt is None:
        return None
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    epochs = [record["epoch"] for record in records]
    figure, panels = plt.subplots(1, 2, figsize=(10.0, 4.0))
    try:
        for axes, (ylabel, series) in zip(panels, _CURVES):
            for key, label in series:
                values = [record.get(key, np.nan) for record in records]
                axes.plot(epochs, values, marker="o" if len(epochs) < 30 else None, label=label)
            axes.set_xlabel("epoch")
            axes.set_ylabel(ylabel)
            axes.grid(True, alpha=0.3)
            axes.legend()
        if title:
            figure.suptitle(title)
        figure.tight_layout()
        figure.savefig(path, dpi=120)
    finally:
        plt.close(figure)
    return path


def save_learning_curves(run_dir: str | Path, *, notice_stream: IO[str] | None = None) -> Path | None:
    """``run_dir``/learning_curves.png from ``run_dir``/metrics.jsonl, or one notice line (stderr)
    when matplotlib is missing. None as well when the run has no epoch records yet."""
    run_dir = Path(run_dir)
    metrics_path = run_dir / "metrics.jsonl"
    if not metrics_path.exists() or not read_metrics(metrics_path)[0]:
        return None
    png = plot_learning_curves(metrics_path, run_dir / "learning_curves.png", title=run_dir.name)
    if png is None:
        (notice_stream if notice_stream is not None else sys.stderr).write(CURVES_NOTICE + "\n")
    return png
