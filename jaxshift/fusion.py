"""Score-level fusion: weighted sums of softmax scores, a weight-simplex grid search, and the
validity-aware body + left hand + right hand rule of the thesis (Algorithm 1).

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
from typing import Literal, Sequence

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


def _check_compatible(scores_list: Sequence[Scores]) -> None:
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
    _check_compatible(scores_list)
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
    _check_labels(aligned)
    return aligned


def intersect(scores_list: Sequence[Scores]) -> list[Scores]:
    """The scores restricted to the ids all of them hold, in the first network's order (on purpose:
    the thesis evaluates body+hands on the intersection of the valid body and hands samples)."""
    _check_compatible(scores_list)
    common = set(scores_list[0].sample_ids.tolist())
    for scores in scores_list[1:]:
        common &= set(scores.sample_ids.tolist())
    order = [sample_id for sample_id in scores_list[0].sample_ids if sample_id in common]
    aligned = [scores.select(order) for scores in scores_list]
    _check_labels(aligned)
    return aligned


def _check_labels(aligned: Sequence[Scores]) -> None:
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
def _weighted_sum(weights: jax.Array, stacked: jax.Array) -> jax.Array:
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
    fused = np.asarray(_weighted_sum(jnp.asarray(array[None]), jnp.asarray(stacked)))[0]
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
    ranks = label_ranks(_weighted_sum(weights, stacked), labels)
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


# ----------------------------------------------------------------------------------------------
# Algorithm 1: body + left hand + right hand, validity-aware


# The networks each case fuses; the weights of a combination are shared by every case that uses it.
COMBINATIONS: dict[str, tuple[str, ...]] = {
    "body": ("body",),
    "body_left": ("body", "left"),
    "body_right": ("body", "right"),
    "body_left_right": ("body", "left", "right"),
}

# Algorithm 1's branches, in pseudocode order, with the networks each one fuses.
CASES: dict[str, str] = {
    "both_valid/left_resting": "body_right",  # lines 3-5
    "both_valid/right_resting": "body_left",  # lines 6-8
    "both_valid/active": "body_left_right",  # lines 9-11
    "left_valid/left_resting": "body",  # lines 13-14
    "left_valid/active": "body_left",  # lines 15-17
    "right_valid/right_resting": "body",  # lines 19-20
    "right_valid/active": "body_right",  # lines 21-23
    "no_hand_valid": "body",  # not in Algorithm 1; only kept with no_hand_valid="body"
}
_CASE_NAMES = tuple(CASES)
_NETWORK_ROW = {"body": 0, "left": 1, "right": 2}


@dataclass(frozen=True)
class HandRuleWeights:
    """Weights per combination, in (body, left, right) order of the networks the combination uses.
    Defaults: the thesis's Algorithm 1 values."""

    body_left: tuple[float, float] = (0.6, 0.4)
    body_right: tuple[float, float] = (0.5, 0.5)
    body_left_right: tuple[float, float, float] = (0.358, 0.284, 0.358)

    def __post_init__(self) -> None:
        for combination in ("body_left", "body_right", "body_left_right"):
            check_weights(getattr(self, combination), len(COMBINATIONS[combination]), what=f"weights.{combination}")

    def to_dict(self) -> dict[str, list[float]]:
        return {name: list(getattr(self, name)) for name in ("body_left", "body_right", "body_left_right")}


@dataclass(frozen=True, eq=False)
class HandRuleCases:
    """Samples sorted into Algorithm 1's cases; the weights are applied later (and can be searched).

    sample_ids, labels: (N,); stacked: (3, N, K) scores of body, left, right (zeros where the hand
    is not valid); left_valid, right_valid: (N,) bool; case: (N,) int index into ``CASES``.
    excluded: why samples of the body set were left out (case name -> count).
    """

    sample_ids: np.ndarray
    labels: np.ndarray
    stacked: np.ndarray
    left_valid: np.ndarray
    right_valid: np.ndarray
    case: np.ndarray
    class_names: tuple[str, ...]
    rest_class: str
    excluded: dict[str, int]

    def __len__(self) -> int:
        return len(self.sample_ids)

    def case_names(self) -> np.ndarray:
        return np.array(_CASE_NAMES, dtype=object)[self.case].astype(str)

    def combination(self) -> np.ndarray:
        """(N,) int index into COMBINATIONS of the networks fused for each sample."""
        combination_index = {name: row for row, name in enumerate(COMBINATIONS)}
        lookup = np.array([combination_index[CASES[name]] for name in _CASE_NAMES], dtype=np.int64)
        return lookup[self.case]

    def counts(self) -> dict[str, int]:
        return {name: int(np.sum(self.case == row)) for row, name in enumerate(_CASE_NAMES)}

    def select(self, sample_ids: Sequence[str]) -> "HandRuleCases":
        """The same cases restricted to ``sample_ids`` (all must be present), in that order."""
        index = {sample_id: row for row, sample_id in enumerate(self.sample_ids)}
        missing = [str(s) for s in sample_ids if str(s) not in index]
        if missing:
            raise FusionError(f"body+left+right: {len(missing)} requested samples are not in its set: {format_ids(missing)}")
        rows = np.array([index[str(s)] for s in sample_ids], dtype=np.int64)
        return HandRuleCases(
            self.sample_ids[rows], self.labels[rows], self.stacked[:, rows], self.left_valid[rows],
            self.right_valid[rows], self.case[rows], self.class_names, self.rest_class, dict(self.excluded),
        )


def algorithm1_cases(stacked: np.ndarray, left_valid: np.ndarray, right_valid: np.ndarray, rest: int) -> np.ndarray:
    """(N,) index into ``CASES`` of each sample, from ``stacked: (3, N, K)`` (body, left, right)
    scores and the hands' validity (N,): Algorithm 1's branches, one place for batch and live use."""
    left_valid, right_valid = np.asarray(left_valid, bool), np.asarray(right_valid, bool)
    num_samples = stacked.shape[1]
    predicted = np.argmax(stacked, axis=-1) if num_samples else np.zeros((3, 0), np.int64)
    body_rest, left_rest, right_rest = (predicted[row] == rest for row in range(3))
    both = left_valid & right_valid
    only_left = left_valid & ~right_valid
    only_right = right_valid & ~left_valid
    case_of = {name: row for row, name in enumerate(_CASE_NAMES)}
    case = np.full(num_samples, case_of["no_hand_valid"], np.int64)
    case[both] = case_of["both_valid/active"]
    case[both & left_rest & ~right_rest] = case_of["both_valid/left_resting"]
    case[both & ~left_rest & right_rest] = case_of["both_valid/right_resting"]
    case[only_left] = case_of["left_valid/active"]
    case[only_left & left_rest & ~body_rest] = case_of["left_valid/left_resting"]
    case[only_right] = case_of["right_valid/active"]
    case[only_right & right_rest & ~body_rest] = case_of["right_valid/right_resting"]
    return case


def combination_weights(combination: str, weights: HandRuleWeights) -> tuple[float, ...]:
    """The weights ``combination`` (a key of ``COMBINATIONS``) applies, in its networks' order."""
    return (1.0,) if combination == "body" else getattr(weights, combination)


def hand_rule_cases(
    body: Scores,
    left: Scores,
    right: Scores,
    *,
    rest_class: str = "REST",
    no_hand_valid: Literal["exclude", "body"] = "exclude",
) -> HandRuleCases:
    """Sort the body network's samples into Algorithm 1's cases.

    Validity comes from which score sets hold a sample (each group dataset only contains the samples
    whose joints of that group were estimated): both hands present = the thesis's wholebody-valid,
    one present = left-/right-hand-valid. A sample without valid body joints cannot be fused and is
    left out; one with no valid hand is left out too (``no_hand_valid="exclude"``, the thesis's
    extended set) or kept with the body scores alone (``"body"``).

    A hand network predicting REST is a resting hand and is dropped: with both hands valid, when the
    other hand does not predict REST (Algorithm 1, lines 3 and 6); with one valid hand, when the body
    does not predict REST (lines 13 and 19).
    """
    named = [body, left, right]
    _check_compatible(named)
    class_names = body.class_names
    if rest_class not in class_names:
        raise FusionError(f"rest class {rest_class!r} is not a class of '{body.name}': {list(class_names)}")
    if no_hand_valid not in ("exclude", "body"):
        raise FusionError(f"no_hand_valid must be 'exclude' or 'body', got {no_hand_valid!r}")
    rest = class_names.index(rest_class)

    body_ids = body.sample_ids
    left_valid = left.contains(body_ids)
    right_valid = right.contains(body_ids)
    body_set = set(body_ids.tolist())
    excluded = {
        "hand_valid_without_body": len((set(left.sample_ids.tolist()) | set(right.sample_ids.tolist())) - body_set),
        "no_hand_valid": 0,
    }
    keep = left_valid | right_valid
    if no_hand_valid == "exclude":
        excluded["no_hand_valid"] = int(np.sum(~keep))
    else:
        keep = np.ones_like(keep)
    ids = body_ids[keep]
    left_valid, right_valid = left_valid[keep], right_valid[keep]
    num_samples, num_classes = len(ids), body.num_classes

    stacked = np.zeros((3, num_samples, num_classes), np.float32)
    stacked[0] = body.scores[keep]
    if left_valid.any():
        stacked[1, left_valid] = left.select(ids[left_valid]).scores
        _check_labels([body.select(ids[left_valid]), left.select(ids[left_valid])])
    if right_valid.any():
        stacked[2, right_valid] = right.select(ids[right_valid]).scores
        _check_labels([body.select(ids[right_valid]), right.select(ids[right_valid])])

    return HandRuleCases(
        sample_ids=ids,
        labels=body.labels[keep],
        stacked=stacked,
        left_valid=left_valid,
        right_valid=right_valid,
        case=algorithm1_cases(stacked, left_valid, right_valid, rest),
        class_names=class_names,
        rest_class=rest_class,
        excluded=excluded,
    )


def hand_rule_fuse(cases: HandRuleCases, weights: HandRuleWeights = HandRuleWeights(), *, name: str = "body+left+right") -> Scores:
    """Fused scores of Algorithm 1: each sample gets its case's weighted sum of (body, left, right)."""
    combination = cases.combination()
    fused = np.zeros(cases.stacked.shape[1:], np.float32)
    # Only the combination's own networks enter its sum, exactly as in hand_rule_search, so the
    # searched per-combination accuracies add up to the fused result.
    for row, (combination_name, members) in enumerate(COMBINATIONS.items()):
        chosen = np.flatnonzero(combination == row)
        if len(chosen) == 0:
            continue
        values = combination_weights(combination_name, weights)
        stacked = cases.stacked[[_NETWORK_ROW[m] for m in members]][:, chosen]
        fused[chosen] = np.asarray(_weighted_sum(jnp.asarray([values], jnp.float32), jnp.asarray(stacked)))[0]
    return Scores(cases.sample_ids, cases.labels, fused, cases.class_names, name)


def hand_rule_search(
    cases: HandRuleCases, *, step: float = 0.01, secondary_k: int = 3
) -> tuple[HandRuleWeights, dict[str, SearchResult]]:
    """Best weights per combination, each searched on the samples Algorithm 1 sends to it.

    The cases depend only on validity and the single networks' predictions, never on the weights,
    so the per-combination optima together maximise the ensemble's top-1 (then top-k). A
    combination with no sample keeps the thesis's weights.
    """
    combination = cases.combination()
    defaults = HandRuleWeights()
    chosen: dict[str, tuple[float, ...]] = {}
    results: dict[str, SearchResult] = {}
    for row, (name, members) in enumerate(COMBINATIONS.items()):
        if name == "body":
            continue
        samples = np.flatnonzero(combination == row)
        if len(samples) == 0:
            chosen[name] = getattr(defaults, name)
            continue
        stacked = cases.stacked[[_NETWORK_ROW[m] for m in members]][:, samples]
        result = search_stacked(members, stacked, cases.labels[samples], step=step, secondary_k=secondary_k)
        results[name] = result
        chosen[name] = renormalised(result.best_weights)
    return HandRuleWeights(**chosen), results


def renormalised(weights: tuple[float, ...]) -> tuple[float, ...]:
    """Rounded grid weights re-summed to exactly 1 in float64 (the last one absorbs the rounding)."""
    head = [float(w) for w in weights[:-1]]
    return tuple(head + [1.0 - sum(head)])


# ----------------------------------------------------------------------------------------------
# Coverage-weighted fusion: every network that saw part of its joint group takes part


def sample_coverage(mask: np.ndarray, filled: np.ndarray | None = None) -> float:
    """How much of its joint group a network saw in one sample, in [0, 1].

    mask: (T, M, V) bool of the group sample; filled: same, values inferred by gap filling (not
    seen). The share of person 0's joint-frames that were measured; 0 for an empty sample.
    """
    seen = mask[:, 0] if filled is None else mask[:, 0] & ~filled[:, 0]
    return float(seen.mean()) if seen.size else 0.0


@dataclass(frozen=True, eq=False)
class CoverageCases:
    """The samples of a coverage-weighted fusion, weights not applied yet (they can be searched).

    sample_ids, labels: (N,); stacked: (n, N, K) scores of the n networks, zeros where a network has
    no score; coverage: (n, N) in [0, 1], 0 where it has none. A sample is decided when any network
    covers it (coverage > 0).
    """

    names: tuple[str, ...]
    sample_ids: np.ndarray
    labels: np.ndarray
    stacked: np.ndarray
    coverage: np.ndarray
    class_names: tuple[str, ...]

    def __len__(self) -> int:
        return len(self.sample_ids)

    @property
    def decided(self) -> np.ndarray:
        """(N,) bool: at least one network saw part of its group."""
        return np.any(self.coverage > 0, axis=0)

    def weighted(self) -> np.ndarray:
        """(n, N, K): each network's scores times its coverage, the terms the weights multiply."""
        return self.stacked * self.coverage[..., None].astype(np.float32)

    def select(self, sample_ids: Sequence[str]) -> "CoverageCases":
        """The same samples restricted to ``sample_ids`` (all must be present), in that order."""
        index = {sample_id: row for row, sample_id in enumerate(self.sample_ids.tolist())}
        missing = [str(s) for s in sample_ids if str(s) not in index]
        if missing:
            raise FusionError(f"coverage fusion: {len(missing)} requested samples are not in its set: {format_ids(missing)}")
        rows = np.array([index[str(s)] for s in sample_ids], dtype=np.int64)
        return CoverageCases(self.names, self.sample_ids[rows], self.labels[rows], self.stacked[:, rows],
                             self.coverage[:, rows], self.class_names)


def coverage_cases(
    scores_list: Sequence[Scores],
    coverage: Sequence[dict[str, float]],
    *,
    sample_ids: Sequence[str] | None = None,
    labels: np.ndarray | None = None,
) -> CoverageCases:
    """Collect the networks' scores and coverages per sample.

    coverage[i]: sample id -> network i's coverage (:func:`sample_coverage`) for every id it scored.
    sample_ids / labels: the samples to decide (e.g. every sequence of a split, including those no
    network saw); default the union of the networks' ids, labels from the scores.
    """
    _check_compatible(scores_list)
    if len(coverage) != len(scores_list):
        raise FusionError(f"coverage fusion: {len(scores_list)} networks but {len(coverage)} coverage maps")
    if sample_ids is None:
        union = dict.fromkeys(s for scores in scores_list for s in scores.sample_ids.tolist())
        sample_ids = list(union)
        known = {}
        for scores in scores_list:
            known.update(zip(scores.sample_ids.tolist(), scores.labels.tolist()))
        labels = np.array([known[s] for s in sample_ids], np.int64)
    elif labels is None or len(labels) != len(sample_ids):
        raise FusionError("coverage fusion: give one label per sample id")
    ids = np.asarray(list(sample_ids), dtype=str)
    labels = np.asarray(labels, np.int64)
    count, classes = len(ids), scores_list[0].num_classes
    stacked = np.zeros((len(scores_list), count, classes), np.float32)
    covered = np.zeros((len(scores_list), count), np.float32)
    row_of = {sample_id: row for row, sample_id in enumerate(ids.tolist())}
    for network, (scores, seen) in enumerate(zip(scores_list, coverage)):
        lacking = [s for s in scores.sample_ids.tolist() if s not in seen]
        if lacking:
            raise FusionError(f"coverage fusion: '{scores.name}' has no coverage for {len(lacking)} of its samples: "
                              f"{format_ids(lacking)}")
        rows = np.array([row_of.get(s, -1) for s in scores.sample_ids.tolist()], np.int64)
        inside = rows >= 0
        wrong = np.flatnonzero(labels[rows[inside]] != scores.labels[inside])
        if len(wrong):
            raise FusionError(f"coverage fusion: labels of '{scores.name}' disagree with the samples' for {len(wrong)} "
                              f"samples, e.g. {scores.sample_ids[inside][wrong[0]]!r}")
        stacked[network, rows[inside]] = scores.scores[inside]
        values = np.array([seen[s] for s in scores.sample_ids[inside].tolist()], np.float32)
        if np.any((values < 0) | (values > 1)) or not np.all(np.isfinite(values)):
            raise FusionError(f"coverage fusion: coverage of '{scores.name}' must be within [0, 1]")
        covered[network, rows[inside]] = values
    return CoverageCases(tuple(s.name for s in scores_list), ids, labels, stacked, covered,
                         scores_list[0].class_names)


def coverage_fuse(cases: CoverageCases, weights: Sequence[float], *, name: str = "coverage fusion") -> Scores:
    """``o = sum_i weights[i] * coverage_i * scores_i`` on the decided samples (the others get no
    decision and are not in the result)."""
    array = check_weights(weights, len(cases.names), what=f"coverage fusion of {list(cases.names)}")
    decided = np.flatnonzero(cases.decided)
    terms = cases.weighted()[:, decided]
    fused = np.asarray(_weighted_sum(jnp.asarray(array[None]), jnp.asarray(terms)))[0]
    return Scores(cases.sample_ids[decided], cases.labels[decided], fused, cases.class_names, name)


def coverage_search(cases: CoverageCases, *, step: float = 0.01, secondary_k: int = 3) -> SearchResult:
    """Grid search of the coverage fusion's weights on its decided samples (the same simplex grid and
    choice as :func:`grid_search`)."""
    decided = np.flatnonzero(cases.decided)
    return search_stacked(cases.names, cases.weighted()[:, decided], cases.labels[decided], step=step,
                          secondary_k=secondary_k)
