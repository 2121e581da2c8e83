"""The thesis's validity-aware body + left hand + right hand rule (Algorithm 1).

A hand network takes part only where its hand was valid (enough complete frames), and a hand that
its own network calls resting leaves the decision to the others. Each of the rule's branches fuses
one combination of networks (:data:`CASES`, :data:`COMBINATIONS`) with weights of its own, found by
the same grid search as :func:`jaxshift.fusion.grid_search` (:func:`hand_rule_search`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Sequence

import jax.numpy as jnp
import numpy as np

from jaxshift.evaluate import Scores, format_ids
from jaxshift.fusion import (
    FusionError,
    SearchResult,
    check_compatible,
    check_labels,
    check_weights,
    search_stacked,
    weighted_sum,
)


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
    check_compatible(named)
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
        check_labels([body.select(ids[left_valid]), left.select(ids[left_valid])])
    if right_valid.any():
        stacked[2, right_valid] = right.select(ids[right_valid]).scores
        check_labels([body.select(ids[right_valid]), right.select(ids[right_valid])])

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
        fused[chosen] = np.asarray(weighted_sum(jnp.asarray([values], jnp.float32), jnp.asarray(stacked)))[0]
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


