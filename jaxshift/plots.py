"""Confusion matrices as CSV (always) and PNG with class names (when matplotlib, the optional
``plots`` extra, is installed; otherwise one notice line and no PNG)."""

from __future__ import annotations

import csv
import importlib
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Sequence

import numpy as np

MATPLOTLIB_NOTICE = "matplotlib is not installed: confusion-matrix PNGs skipped, CSVs written (pip install 'jaxshift[plots]')"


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


def _pyplot():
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
    plt = _pyplot()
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
