"""Coverage-weighted fusion: every network that saw part of its joint group takes part.

The thesis's rule (:mod:`jaxshift.hand_rule`) drops a hand network whose hand was not seen in
enough complete frames. Here each network's scores are weighted by how much of its group it saw in
the sample (:func:`sample_coverage`), so a partly seen hand still counts, less; the weights are found
by the same grid search as :func:`jaxshift.fusion.grid_search`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import jax.numpy as jnp
import numpy as np

from jaxshift.evaluate import Scores, format_ids
from jaxshift.fusion import FusionError, SearchResult, check_compatible, check_weights, search_stacked, weighted_sum
from jaxshift.hand_rule import renormalised


@dataclass(frozen=True)
class CoverageRule:
    """Which networks a coverage-weighted fusion weighs, and with what: the ``coverage_fusion``
    section of ``experiments.fusion_search`` and the ``coverage`` combine of live recognition.

    networks: names, in the order the weights follow; weights: one per network, >= 0, summing to 1
    (default equal).
    """

    networks: tuple[str, ...] = ("body", "left_hand", "right_hand")
    weights: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        if len(self.networks) < 1 or len(set(self.networks)) != len(self.networks):
            raise ValueError(f"networks: give distinct networks, got {list(self.networks)}")
        if self.weights is not None:
            check_weights(self.weights, len(self.networks), what="weights")

    def fixed_weights(self) -> tuple[float, ...]:
        """The configured weights, else equal ones summing to exactly 1."""
        count = len(self.networks)
        return self.weights if self.weights is not None else renormalised((1.0 / count,) * count)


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
    check_compatible(scores_list)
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
    fused = np.asarray(weighted_sum(jnp.asarray(array[None]), jnp.asarray(terms)))[0]
    return Scores(cases.sample_ids[decided], cases.labels[decided], fused, cases.class_names, name)


def coverage_search(cases: CoverageCases, *, step: float = 0.01, secondary_k: int = 3) -> SearchResult:
    """Grid search of the coverage fusion's weights on its decided samples (the same simplex grid and
    choice as :func:`grid_search`)."""
    decided = np.flatnonzero(cases.decided)
    return search_stacked(cases.names, cases.weighted()[:, decided], cases.labels[decided], step=step,
                          secondary_k=secondary_k)
