"""Evaluation: softmax scores keyed by sample id, top-k accuracy, per-class accuracy, confusion matrix.

Every result is keyed by ``sample_id`` and never by position alone, so that scores of different
networks (which see different subsets of the same recordings) can be fused safely
(:mod:`jaxshift.fusion` aligns them by id and refuses mismatched sets).

Top-k convention: a sample counts as correct at k when its label is among the k highest scores,
ties broken towards the lower class index -- the same tie rule as ``argmax``, so top-1 always agrees
with the confusion matrix.
"""

from __future__ import annotations

import csv
import functools
import json
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from jaxshift.files import atomic_write

# The top-k accuracies every report gives (training's validation, scoring, fusion); k > K counts as 1.
TOPK: tuple[int, ...] = (1, 3, 5)


class ScoresError(ValueError):
    """Scores that are inconsistent (shapes, duplicate ids, missing ids); the message says which."""


def format_ids(ids: Sequence[str], limit: int = 5) -> str:
    """The first few sample ids for an error message, and how many more there are."""
    shown = ", ".join(repr(str(sample_id)) for sample_id in list(ids)[:limit])
    more = len(ids) - limit
    return shown + (f", ... ({more} more)" if more > 0 else "")


@dataclass(frozen=True, eq=False)
class Scores:
    """One network's softmax scores on a set of samples.

    sample_ids: (N,) str, unique.
    labels: (N,) int64 ground-truth class index (into ``class_names``).
    scores: (N, K) float32 softmax probabilities, K = len(class_names).
    class_names: (K,) names.
    name: what produced them (network / ensemble name), for messages and reports.
    """

    sample_ids: np.ndarray
    labels: np.ndarray
    scores: np.ndarray
    class_names: tuple[str, ...]
    name: str = ""
    _index: dict[str, int] = field(default=None, init=False, repr=False, compare=False)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        ids = np.asarray(self.sample_ids).astype(str)
        labels = np.asarray(self.labels).astype(np.int64)
        scores = np.asarray(self.scores, dtype=np.float32)
        object.__setattr__(self, "sample_ids", ids)
        object.__setattr__(self, "labels", labels)
        object.__setattr__(self, "scores", scores)
        object.__setattr__(self, "class_names", tuple(str(name) for name in self.class_names))
        where = f"scores '{self.name}'" if self.name else "scores"
        if ids.ndim != 1:
            raise ScoresError(f"{where}: sample_ids must be (N,), got {ids.shape}")
        num = len(ids)
        if labels.shape != (num,):
            raise ScoresError(f"{where}: labels must be ({num},), got {labels.shape}")
        if scores.shape != (num, len(self.class_names)):
            raise ScoresError(
                f"{where}: scores must be (N, K) = ({num}, {len(self.class_names)}), got {scores.shape}"
            )
        index = {sample_id: position for position, sample_id in enumerate(ids)}
        if len(index) != num:
            counts = Counter(ids.tolist())
            duplicates = sorted(sample_id for sample_id, count in counts.items() if count > 1)
            raise ScoresError(f"{where}: {len(duplicates)} duplicate sample ids: {format_ids(duplicates)}")
        bad = np.flatnonzero((labels < 0) | (labels >= len(self.class_names)))
        if len(bad):
            raise ScoresError(
                f"{where}: sample {str(ids[bad[0]])!r} has label {labels[bad[0]]}; expected 0..{len(self.class_names) - 1}"
            )
        if not np.all(np.isfinite(scores)):
            row = int(np.flatnonzero(~np.all(np.isfinite(scores), axis=1))[0])
            raise ScoresError(f"{where}: sample {str(ids[row])!r} has non-finite scores")
        object.__setattr__(self, "_index", index)

    def __len__(self) -> int:
        return len(self.sample_ids)

    @property
    def num_classes(self) -> int:
        return len(self.class_names)

    @property
    def predictions(self) -> np.ndarray:
        """(N,) int64 argmax class per sample."""
        return np.argmax(self.scores, axis=1).astype(np.int64) if len(self) else np.zeros(0, np.int64)

    def contains(self, sample_ids: Sequence[str]) -> np.ndarray:
        """(len(sample_ids),) bool: which of ``sample_ids`` these scores have."""
        return np.array([str(sample_id) in self._index for sample_id in sample_ids], dtype=bool)

    def select(self, sample_ids: Sequence[str], *, name: str | None = None) -> "Scores":
        """These scores restricted to and reordered as ``sample_ids``; every id must be present."""
        sample_ids = [str(sample_id) for sample_id in sample_ids]
        missing = [sample_id for sample_id in sample_ids if sample_id not in self._index]
        if missing:
            raise ScoresError(
                f"scores '{self.name}': {len(missing)} of {len(sample_ids)} requested sample ids are missing: "
                f"{format_ids(missing)}"
            )
        rows = np.array([self._index[sample_id] for sample_id in sample_ids], dtype=np.int64)
        return Scores(
            self.sample_ids[rows], self.labels[rows], self.scores[rows], self.class_names,
            self.name if name is None else name,
        )

    def renamed(self, name: str) -> "Scores":
        return Scores(self.sample_ids, self.labels, self.scores, self.class_names, name)


# ----------------------------------------------------------------------------------------------
# Metrics


def label_ranks(scores: jax.Array, labels: jax.Array) -> jax.Array:
    """0-based rank of the true label among the classes, ties towards the lower index.

    scores: (..., N, K); labels: (N,) int. Returns (..., N) int32; rank 0 <=> argmax == label.
    Works on any leading batch axes, so the fusion grid search can rank all weightings at once.
    """
    true_score = jnp.take_along_axis(scores, jnp.broadcast_to(labels[:, None], scores.shape[:-1] + (1,)), axis=-1)
    classes = jnp.arange(scores.shape[-1])
    ahead = (scores > true_score) | ((scores == true_score) & (classes < labels[:, None]))
    return jnp.sum(ahead, axis=-1, dtype=jnp.int32)


@functools.partial(jax.jit, static_argnames=("num_classes",))
def _metric_kernel(scores: jax.Array, labels: jax.Array, num_classes: int) -> tuple[jax.Array, jax.Array, jax.Array]:
    """scores: (N, K), labels: (N,). Returns ranks (N,), predictions (N,), confusion (K, K) int32."""
    ranks = label_ranks(scores, labels)
    predictions = jnp.argmax(scores, axis=-1)
    confusion = jnp.zeros((num_classes, num_classes), jnp.int32).at[labels, predictions].add(1)
    return ranks, predictions, confusion


@dataclass(frozen=True, eq=False)
class Metrics:
    """Accuracy figures of one Scores.

    topk: k -> fraction of samples whose label is among the k best (k > K counts every sample).
    confusion: (K, K) int64, rows = true class, columns = predicted class.
    per_class_accuracy: (K,) float64, recall of each class; NaN for a class with no sample.
    mean_class_accuracy: mean of per_class_accuracy over the classes that have samples.

    Per class, from the confusion matrix (:attr:`support`, :attr:`precision`, :attr:`recall`,
    :attr:`f1`): precision is NaN for a class never predicted, recall for a class with no sample;
    F1 = 2 TP / (2 TP + FP + FN), so it is 0 (not NaN) for a class that has samples but is never
    predicted, and NaN only for a class that is neither.
    """

    num_samples: int
    topk: dict[int, float]
    confusion: np.ndarray
    per_class_accuracy: np.ndarray
    mean_class_accuracy: float
    class_names: tuple[str, ...]

    @property
    def top1(self) -> float:
        return self.topk[1]

    def top(self, k: int) -> float:
        if k not in self.topk:
            raise KeyError(f"top-{k} was not computed; computed: {sorted(self.topk)}")
        return self.topk[k]

    @property
    def support(self) -> np.ndarray:
        """(K,) int64 samples per true class."""
        return self.confusion.sum(axis=1)

    @property
    def precision(self) -> np.ndarray:
        """(K,) float64 TP / predicted, NaN for a class never predicted."""
        return _ratio(np.diag(self.confusion), self.confusion.sum(axis=0))

    @property
    def recall(self) -> np.ndarray:
        """(K,) float64 TP / support, NaN for a class with no sample (= per_class_accuracy)."""
        return _ratio(np.diag(self.confusion), self.support)

    @property
    def f1(self) -> np.ndarray:
        """(K,) float64 2 TP / (2 TP + FP + FN), NaN for a class neither present nor predicted."""
        hits = np.diag(self.confusion)
        return _ratio(2 * hits, self.confusion.sum(axis=0) + self.support)

    def to_dict(self) -> dict[str, Any]:
        def clean(value: float) -> float | None:
            return None if np.isnan(value) else float(value)

        return {
            "num_samples": self.num_samples,
            "topk": {str(k): value for k, value in self.topk.items()},
            "mean_class_accuracy": clean(self.mean_class_accuracy),
            "per_class_accuracy": {
                name: clean(value) for name, value in zip(self.class_names, self.per_class_accuracy)
            },
            "per_class": {
                name: {"support": int(support), "precision": clean(precision), "recall": clean(recall), "f1": clean(f1)}
                for name, support, precision, recall, f1 in zip(
                    self.class_names, self.support, self.precision, self.recall, self.f1
                )
            },
            "confusion": self.confusion.tolist(),
            "class_names": list(self.class_names),
        }


def _ratio(numerator: np.ndarray, denominator: np.ndarray) -> np.ndarray:
    """numerator / denominator elementwise, NaN where the denominator is 0."""
    numerator, denominator = np.asarray(numerator, np.float64), np.asarray(denominator, np.float64)
    return np.divide(numerator, denominator, out=np.full(numerator.shape, np.nan), where=denominator > 0)


def compute_metrics(scores: Scores, topk: Sequence[int] = TOPK) -> Metrics:
    """Top-k, per-class accuracy and confusion matrix of ``scores`` (any number of samples, even 0)."""
    num_classes = scores.num_classes
    if len(scores) == 0:
        confusion = np.zeros((num_classes, num_classes), np.int64)
        return Metrics(0, {k: float("nan") for k in topk}, confusion, np.full(num_classes, np.nan), float("nan"),
                       scores.class_names)
    ranks, _, confusion = _metric_kernel(jnp.asarray(scores.scores), jnp.asarray(scores.labels), num_classes)
    ranks = np.asarray(ranks)
    confusion = np.asarray(confusion).astype(np.int64)
    per_class_total = confusion.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        per_class = np.where(per_class_total > 0, np.diag(confusion) / np.maximum(per_class_total, 1), np.nan)
    present = per_class_total > 0
    return Metrics(
        num_samples=len(scores),
        topk={int(k): float(np.mean(ranks < k)) for k in topk},
        confusion=confusion,
        per_class_accuracy=per_class,
        mean_class_accuracy=float(np.mean(per_class[present])),
        class_names=scores.class_names,
    )


# ----------------------------------------------------------------------------------------------
# Saving and loading


def save_scores(scores: Scores, path: str | Path) -> Path:
    """Write ``scores`` as .npz (sample_id, label, scores, class_names, name); atomic."""
    path = Path(path)
    with atomic_write(path) as partial, open(partial, "wb") as handle:
        np.savez(
            handle,
            sample_id=scores.sample_ids.astype(str),
            label=scores.labels,
            scores=scores.scores,
            class_names=np.array(scores.class_names, dtype=str),
            name=np.array(scores.name),
        )
    return path


def load_scores(path: str | Path) -> Scores:
    """Read a .npz written by :func:`save_scores`; errors name the file and the missing key."""
    path = Path(path)
    if not path.exists():
        raise ScoresError(f"{path}: no such scores file")
    with np.load(path, allow_pickle=False) as data:
        missing = [key for key in ("sample_id", "label", "scores", "class_names") if key not in data]
        if missing:
            raise ScoresError(f"{path}: not a jaxshift scores file, missing keys {missing}")
        name = str(data["name"]) if "name" in data else path.stem
        try:
            return Scores(data["sample_id"], data["label"], data["scores"], tuple(data["class_names"].tolist()), name)
        except ScoresError as error:
            raise ScoresError(f"{path}: {error}") from None


def write_scores_csv(scores: Scores, path: str | Path) -> Path:
    """One row per sample: sample_id, label, predicted, correct, then one score column per class."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    predictions = scores.predictions
    with path.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["sample_id", "label", "predicted", "correct"] + [f"score:{n}" for n in scores.class_names])
        for row in range(len(scores)):
            writer.writerow(
                [
                    scores.sample_ids[row],
                    scores.class_names[scores.labels[row]],
                    scores.class_names[predictions[row]],
                    int(predictions[row] == scores.labels[row]),
                ]
                + [f"{value:.6g}" for value in scores.scores[row]]
            )
    return path


def write_metrics_json(metrics: Metrics, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(metrics.to_dict(), indent=2) + "\n")
    return path


PER_CLASS_COLUMNS: tuple[str, ...] = ("class", "support", "precision", "recall", "f1")


def per_class_rows(metrics: Metrics) -> list[tuple[str, int, float, float, float]]:
    """One (class, support, precision, recall, f1) row per class, in label order."""
    return [
        (name, int(support), float(precision), float(recall), float(f1))
        for name, support, precision, recall, f1 in zip(
            metrics.class_names, metrics.support, metrics.precision, metrics.recall, metrics.f1
        )
    ]


def write_per_class_csv(metrics: Metrics, path: str | Path) -> Path:
    """class, support, precision, recall, f1 (fractions, 6 digits; empty where undefined)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(PER_CLASS_COLUMNS)
        for name, support, *values in per_class_rows(metrics):
            writer.writerow([name, support] + ["" if np.isnan(value) else f"{value:.6f}" for value in values])
    return path


def per_class_markdown(metrics: Metrics) -> list[str]:
    """The per-class table as Markdown lines, precision/recall/F1 in percent ("–" where undefined)."""
    lines = ["| class | support | precision % | recall % | F1 % |", "|---|---:|---:|---:|---:|"]
    for name, support, *values in per_class_rows(metrics):
        cells = ["–" if np.isnan(value) else f"{100.0 * value:.2f}" for value in values]
        lines.append(f"| {name} | {support} | " + " | ".join(cells) + " |")
    return lines
