"""Score-level fusion: weighted sums of softmax scores and a weight-simplex grid search.

The validity-aware rules built on these are :mod:`jaxshift.hand_rule` (the thesis's body + left
hand + right hand rule, Algorithm 1) and :mod:`jaxshift.coverage_fusion` (every network weighted by
how much of its joint group it saw).

Scores of different networks are aligned by sample id, never by position. Two sets with different
ids are refused (:func:`align`) unless the caller asks for their common part on purpose
(:func:`intersect`): silently fusing row i of one file with row i of another is the classic way
to publish a wrong ensemble number.

Fusion: ``o = sum_i a_i * softmax_i`` with ``a_i >= 0`` and ``sum_i a_i = 1``; the prediction is
``argmax(o)`` (ties towards the lower class index, as everywhere in :mod:`jaxshift.evaluate`).
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from jaxshift.evaluate import Scores, format_ids, label_ranks

WEIGHT_TOLERANCE = 1e-6
# Elements (grid points x samples x classes) evaluated per compiled call; bounds memory to ~64 MiB.
_CHUNK_ELEMENTS = 1 << 24


class FusionError(ValueError):
    """Scores or weights that cannot be fused; the message says which network and what is wrong."""


# ----------------------------------------------------------------------------------------------
# Alignment


def check_compatible(scores_list: Sequence[Scores]) -> None:
    if not scores_list:
        raise FusionError("nothing to fuse: no scores given")
    reference = scores_list[0]
    for other in scores_list[1:]:
        if other.class_names != reference.class_names:
            raise FusionError(
                f"class names differ between '{reference.name}' ({reference.num_classes} classes) and "
                f"'{other.name}' ({other.num_classes} classes); fused networks must share one label space"
            )
    names = [scores.name for scores in scores_list]
    if len(set(names)) != len(names):
        raise FusionError(f"networks to fuse need distinct names, got {names}")


def align(scores_list: Sequence[Scores]) -> list[Scores]:
    """The scores reordered to one common sample order (the first network's).

    Every network must hold exactly the same sample ids, with the same labels; otherwise a
    FusionError says how many ids each network lacks and shows a few.
    """
    check_compatible(scores_list)
    id_sets = [set(scores.sample_ids.tolist()) for scores in scores_list]
    union = set().union(*id_sets)
    if any(len(ids) != len(union) for ids in id_sets):
        lines = []
        for scores, ids in zip(scores_list, id_sets):
            missing = sorted(union - ids)
            if missing:
                lines.append(f"'{scores.name}' lacks {len(missing)} of them: {format_ids(missing)}")
        raise FusionError(
            f"cannot fuse {', '.join(repr(s.name) for s in scores_list)}: their sample ids differ "
            f"({len(union)} ids in all); " + "; ".join(lines)
            + ". Scores must come from the same samples; use fusion.intersect() to fuse only the common ones."
        )
    order = scores_list[0].sample_ids
    aligned = [scores_list[0]] + [scores.select(order) for scores in scores_list[1:]]
    check_labels(aligned)
    return aligned


def intersect(scores_list: Sequence[Scores]) -> list[Scores]:
    """The scores restricted to the ids all of them hold, in the first network's order (on purpose:
    the thesis evaluates body+hands on the intersection of the valid body and hands samples)."""
    check_compatible(scores_list)
    common = set(scores_list[0].sample_ids.tolist())
    for scores in scores_list[1:]:
        common &= set(scores.sample_ids.tolist())
    order = [sample_id for sample_id in scores_list[0].sample_ids if sample_id in common]
    aligned = [scores.select(order) for scores in scores_list]
    check_labels(aligned)
    return aligned


def check_labels(aligned: Sequence[Scores]) -> None:
    reference = aligned[0]
    for other in aligned[1:]:
        differ = np.flatnonzero(other.labels != reference.labels)
        if len(differ):
            first = differ[0]
            raise FusionError(
                f"labels disagree between '{reference.name}' and '{other.name}' for {len(differ)} samples, e.g. "
                f"{str(reference.sample_ids[first])!r}: {reference.class_names[reference.labels[first]]} vs "
                f"{other.class_names[other.labels[first]]}"
            )


# ----------------------------------------------------------------------------------------------
# Weighted fusion


def check_weights(weights: Sequence[float], count: int, *, what: str = "fusion") -> np.ndarray:
    """(count,) float32 weights, each >= 0, summing to 1 (within 1e-6)."""
    array = np.asarray(weights, dtype=np.float64)
    if array.shape != (count,):
        raise FusionError(f"{what}: expected {count} weights, got {len(array)}: {list(array)}")
    if np.any(array < 0) or not np.all(np.isfinite(array)):
        raise FusionError(f"{what}: weights must be finite and >= 0, got {list(array)}")
    if abs(array.sum() - 1.0) > WEIGHT_TOLERANCE:
        raise FusionError(f"{what}: weights must sum to 1, got {list(array)} (sum {array.sum():.6g})")
    return array.astype(np.float32)


@jax.jit
def weighted_sum(weights: jax.Array, stacked: jax.Array) -> jax.Array:
    """weights: (G, n), stacked: (n, N, K) -> (G, N, K).

    Written as an explicit left-to-right sum rather than a matmul: every element then goes through
    the same float operations whatever G is, so the accuracy the grid search reports for a
    weighting is bit-for-bit what fuse() reproduces with it (a matmul may round differently for G=1).
    """
    fused = weights[:, 0, None, None] * stacked[0][None]
    for network in range(1, stacked.shape[0]):
        fused = fused + weights[:, network, None, None] * stacked[network][None]
    return fused


def fuse(scores_list: Sequence[Scores], weights: Sequence[float], *, name: str | None = None) -> Scores:
    """o = sum_i weights[i] * scores_list[i].scores, on aligned samples (see :func:`align`)."""
    aligned = align(scores_list)
    array = check_weights(weights, len(aligned), what=f"fusing {[s.name for s in aligned]}")
    stacked = np.stack([scores.scores for scores in aligned])
    fused = np.asarray(weighted_sum(jnp.asarray(array[None]), jnp.asarray(stacked)))[0]
    label = name or "+".join(scores.name for scores in aligned)
    reference = aligned[0]
    return Scores(reference.sample_ids, reference.labels, fused, reference.class_names, label)


# ----------------------------------------------------------------------------------------------
# Grid search over the weight simplex


def simplex_grid(count: int, step: float, *, max_points: int = 2_000_000) -> np.ndarray:
    """All weightings of ``count`` networks with entries in multiples of ``step`` summing to 1.

    Returns (G, count) float32, G = C(1/step + count - 1, count - 1), in lexicographic order of the
    integer counts. ``1/step`` must be an integer (0.01, 0.05, 0.1, 0.25 ...).
    """
    if count < 1:
        raise FusionError(f"simplex grid needs at least one network, got {count}")
    if not 0 < step <= 1:
        raise FusionError(f"grid step must be in (0, 1], got {step}")
    divisions = round(1.0 / step)
    if abs(divisions * step - 1.0) > 1e-9:
        raise FusionError(f"grid step {step} does not divide 1 evenly; use e.g. 0.01, 0.02, 0.05, 0.1")
    points = math.comb(divisions + count - 1, count - 1)
    if points > max_points:
        raise FusionError(
            f"a step of {step} over {count} networks gives {points} grid points (limit {max_points}); use a larger step"
        )
    # Stars and bars: choose count-1 bar positions among divisions+count-1 slots.
    rows = np.zeros((points, count), dtype=np.int64)
    _fill_compositions(rows, divisions, count)
    return (rows / divisions).astype(np.float32)


def _fill_compositions(rows: np.ndarray, total: int, count: int) -> None:
    """rows: (C(total+count-1, count-1), count); written with every composition of ``total`` into
    ``count`` non-negative parts, lexicographically."""
    if count == 1:
        rows[:, 0] = total
        return
    start = 0
    for first in range(total + 1):
        size = math.comb(total - first + count - 2, count - 2)
        rows[start:start + size, 0] = first
        _fill_compositions(rows[start:start + size, 1:], total - first, count - 1)
        start += size


@functools.partial(jax.jit, static_argnames=("secondary_k",))
def _grid_counts(weights: jax.Array, stacked: jax.Array, labels: jax.Array, secondary_k: int) -> tuple[jax.Array, jax.Array]:
    """weights: (G, n), stacked: (n, N, K), labels: (N,) -> (correct top-1, correct top-k), each (G,)."""
    ranks = label_ranks(weighted_sum(weights, stacked), labels)
    return jnp.sum(ranks < 1, axis=-1), jnp.sum(ranks < secondary_k, axis=-1)


@dataclass(frozen=True, eq=False)
class SearchResult:
    """A grid search over the weight simplex.

    grid: (G, n) weightings; correct: (G,) top-1 hits; correct_secondary: (G,) top-k hits.
    best: the chosen weighting (most top-1 hits, then most top-k hits, then nearest equal weights).
    num_best: how many grid points share the best top-1 (a large plateau means a weak preference).
    seconds: wall time of the evaluation of all grid points (including compilation on first use).
    """

    names: tuple[str, ...]
    grid: np.ndarray
    correct: np.ndarray
    correct_secondary: np.ndarray
    secondary_k: int
    num_samples: int
    best_index: int
    num_best: int
    seconds: float

    @property
    def best_weights(self) -> tuple[float, ...]:
        return tuple(round(float(w), 6) for w in self.grid[self.best_index])

    @property
    def best_top1(self) -> float:
        return float(self.correct[self.best_index]) / self.num_samples if self.num_samples else float("nan")

    @property
    def best_secondary(self) -> float:
        return float(self.correct_secondary[self.best_index]) / self.num_samples if self.num_samples else float("nan")

    def to_dict(self) -> dict:
        return {
            "networks": list(self.names),
            "best_weights": dict(zip(self.names, self.best_weights)),
            "top1": self.best_top1,
            f"top{self.secondary_k}": self.best_secondary,
            "num_samples": self.num_samples,
            "grid_points": int(len(self.grid)),
            "grid_points_with_best_top1": self.num_best,
            "seconds": self.seconds,
        }


def evaluate_grid(
    stacked: np.ndarray, labels: np.ndarray, grid: np.ndarray, *, secondary_k: int = 3
) -> tuple[np.ndarray, np.ndarray]:
    """Top-1 and top-k hit counts of every weighting in ``grid`` at once.

    stacked: (n, N, K) scores of n networks on the same N samples; labels: (N,); grid: (G, n).
    Returns two (G,) int64 arrays. Grid points are evaluated in fixed-size chunks (one compilation,
    bounded memory); each chunk is a single contraction over the networks.
    """
    count, num_samples, num_classes = stacked.shape
    if num_samples == 0:
        return np.zeros(len(grid), np.int64), np.zeros(len(grid), np.int64)
    chunk = int(max(1, min(len(grid), _CHUNK_ELEMENTS // (num_samples * num_classes))))
    stacked_device = jnp.asarray(stacked, jnp.float32)
    labels_device = jnp.asarray(labels)
    top1_parts, topk_parts = [], []
    for start in range(0, len(grid), chunk):
        block = grid[start:start + chunk]
        # Pad the last chunk to the chunk size so every call reuses the same compiled function.
        padded = np.concatenate([block, np.repeat(block[-1:], chunk - len(block), axis=0)]) if len(block) < chunk else block
        top1, topk = _grid_counts(jnp.asarray(padded, jnp.float32), stacked_device, labels_device, secondary_k)
        top1_parts.append(np.asarray(top1)[: len(block)])
        topk_parts.append(np.asarray(topk)[: len(block)])
    return np.concatenate(top1_parts).astype(np.int64), np.concatenate(topk_parts).astype(np.int64)


def _choose(grid: np.ndarray, correct: np.ndarray, correct_secondary: np.ndarray) -> tuple[int, int]:
    best_top1 = correct.max()
    candidates = np.flatnonzero(correct == best_top1)
    best_secondary = correct_secondary[candidates].max()
    candidates = candidates[correct_secondary[candidates] == best_secondary]
    # Among equally good weightings prefer the most even one: it assumes the least about the networks.
    distance = np.sum((grid[candidates] - 1.0 / grid.shape[1]) ** 2, axis=1)
    return int(candidates[np.argmin(distance)]), int(np.sum(correct == best_top1))


def search_stacked(
    names: Sequence[str],
    stacked: np.ndarray,
    labels: np.ndarray,
    *,
    step: float = 0.01,
    secondary_k: int = 3,
) -> SearchResult:
    """Grid search on pre-aligned scores. stacked: (n, N, K), labels: (N,)."""
    grid = simplex_grid(len(names), step)
    started = time.perf_counter()
    correct, correct_secondary = evaluate_grid(stacked, labels, grid, secondary_k=secondary_k)
    seconds = time.perf_counter() - started
    best_index, num_best = _choose(grid, correct, correct_secondary)
    return SearchResult(
        names=tuple(names),
        grid=grid,
        correct=correct,
        correct_secondary=correct_secondary,
        secondary_k=secondary_k,
        num_samples=int(stacked.shape[1]),
        best_index=best_index,
        num_best=num_best,
        seconds=seconds,
    )


def grid_search(scores_list: Sequence[Scores], *, step: float = 0.01, secondary_k: int = 3) -> SearchResult:
    """Best fusion weights of ``scores_list`` (aligned by id, see :func:`align`) over the simplex grid."""
    aligned = align(scores_list)
    stacked = np.stack([scores.scores for scores in aligned])
    return search_stacked([s.name for s in aligned], stacked, aligned[0].labels, step=step, secondary_k=secondary_k)
