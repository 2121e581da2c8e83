"""Score the fine-tuned networks, fuse them both ways of the thesis, search the weights, report.

    python -m experiments.fusion_search experiments/configs/fusion_hrc.yaml [--set out_dir=results/x]

Writes to ``out_dir``: ``report.json``, ``report.md`` (the thesis's Tables 6.6-6.8 with our numbers
next to the thesis's), ``scores/<network>.npz|.csv`` and ``confusion/<model>.csv|.png``.

Every row of a table says on how many samples it was measured. Weights found by the search are
tuned on the same validation samples they are reported on (as the thesis's "trial and error" was),
so those rows are optimistic; the rows with the configured (thesis) weights are not tuned.

``coverage_fusion`` fuses networks that need not hold the same samples (e.g. body, left hand, right
hand of partial builds): each network's scores weighted by the share of its joint group seen in the
sample (``jaxshift.coverage_fusion.coverage_cases``), weights from the same grid search; a sample is decided
when any network saw part of its group.

``ensembles`` (e.g. the 4-stream ensemble of ``experiments/configs/fusion_nw_ucla.yaml``) fuse named
networks with fixed weightings and a grid search. With ``search_split``/``search_subset`` set, an
ensemble's weights are searched on those samples (a held-out part of the training set) and only
then applied to the reported samples; the report names the samples the weights came from.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from experiments import thesis
from jaxshift import coverage_fusion, fusion, hand_rule, plots
from jaxshift.coverage_fusion import CoverageRule
from jaxshift.config import ConfigError, load_yaml, parse_overrides, to_dict
from jaxshift.dataset import open_dataset
from jaxshift.evaluate import Scores, compute_metrics, load_scores, save_scores, write_scores_csv
from jaxshift.scoring import score_checkpoint
# Table 6.8's rule (Algorithm 1 on body, left hand, right hand): one config with live recognition.
from jaxshift.stream import HandRule as BodyLeftRightConfig


@dataclass(frozen=True)
class NetworkSource:
    """Where a network's validation scores come from: a checkpoint scored on a group dataset, or a
    scores file written earlier (:func:`jaxshift.evaluate.save_scores`)."""

    checkpoint: str | None = None
    dataset: str | None = None
    scores: str | None = None
    search_scores: str | None = None
    """With ``scores``: the same network's scores on the search samples (``search_split``)."""

    def __post_init__(self) -> None:
        from_checkpoint = self.checkpoint is not None or self.dataset is not None
        if from_checkpoint == (self.scores is not None):
            raise ValueError("give either checkpoint and dataset, or scores (a .npz file), not both or neither")
        if from_checkpoint and (self.checkpoint is None or self.dataset is None):
            raise ValueError("a checkpoint needs its dataset, and a dataset its checkpoint")
        if from_checkpoint and self.search_scores is not None:
            raise ValueError("search_scores goes with scores; a checkpoint is scored on the search samples itself")


@dataclass(frozen=True)
class BodyHandsConfig:
    """Table 6.7: body + hands on the intersection of their valid samples."""

    body: str = "body"
    hands: str = "hands"
    weights: tuple[float, float] = thesis.BODY_HANDS_WEIGHTS

    def __post_init__(self) -> None:
        fusion.check_weights(self.weights, 2, what="body_hands.weights")


@dataclass(frozen=True)
class EnsembleConfig:
    """A weighted fusion of ``networks`` (which must hold the same samples: aligned by id).

    weights: named fixed weightings, one weight per network, each summing to 1 (e.g. ``equal``).
    """

    networks: tuple[str, ...]
    weights: dict[str, tuple[float, ...]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if len(self.networks) < 2:
            raise ValueError(f"networks: an ensemble needs at least two networks, got {list(self.networks)}")
        if len(set(self.networks)) != len(self.networks):
            raise ValueError(f"networks: {list(self.networks)} names a network twice")
        for name, weights in self.weights.items():
            fusion.check_weights(weights, len(self.networks), what=f"weights.{name}")


@dataclass(frozen=True)
class SearchConfig:
    enabled: bool = True
    step: float = 0.01
    secondary_k: int = 3


@dataclass(frozen=True)
class FusionSearchConfig:
    """networks: name -> source, in the order the tables list them (thesis names: wholebody, body,
    hands, left_hand, right_hand get the thesis's numbers beside ours). split/subset: the samples to score
    (null/null = all). report_k: the second accuracy column (Top3 in the thesis)."""

    networks: dict[str, NetworkSource]
    split: str | None = "subjects"
    subset: str | None = "val"
    batch_size: int = 64
    report_k: int = 3
    body_hands: BodyHandsConfig | None = field(default_factory=BodyHandsConfig)
    body_left_right: BodyLeftRightConfig | None = field(default_factory=BodyLeftRightConfig)
    ensembles: dict[str, EnsembleConfig] = field(default_factory=dict)
    coverage_fusion: CoverageRule | None = None
    search: SearchConfig = field(default_factory=SearchConfig)
    search_split: str | None = None
    search_subset: str | None = None
    out_dir: str = "results/fusion"
    title: str = "Score-level fusion"

    def __post_init__(self) -> None:
        if not self.networks:
            raise ValueError("networks: at least one network is needed")
        if (self.search_split is None) != (self.search_subset is None):
            raise ValueError("give search_split and search_subset together (the held-out samples), or neither")
        if self.search_split is not None and (self.search_split, self.search_subset) == (self.split, self.subset):
            raise ValueError(
                f"search_split/search_subset are the reported samples ({self.split}/{self.subset}); the weights "
                f"must come from other samples (a held-out part of the training set), or leave them unset"
            )
        if self.search_split is not None:
            lacking = [name for name, source in self.networks.items()
                       if source.scores is not None and source.search_scores is None]
            if lacking:
                raise ValueError(f"networks {lacking} come from scores files: give each its search_scores file too")
        wanted = []
        for ensemble, spec in self.ensembles.items():
            wanted += [(f"ensembles.{ensemble}.networks", name) for name in spec.networks]
        if self.body_hands is not None:
            wanted += [("body_hands.body", self.body_hands.body), ("body_hands.hands", self.body_hands.hands)]
        if self.body_left_right is not None:
            rule = self.body_left_right
            wanted += [("body_left_right.body", rule.body), ("body_left_right.left", rule.left),
                       ("body_left_right.right", rule.right)]
        if self.coverage_fusion is not None:
            wanted += [("coverage_fusion.networks", name) for name in self.coverage_fusion.networks]
            lacking = [name for name in self.coverage_fusion.networks
                       if name in self.networks and self.networks[name].dataset is None]
            if lacking:
                raise ValueError(f"coverage_fusion.networks {lacking} come from scores files; coverage is read from "
                                 "a network's dataset, so give each a checkpoint and its dataset")
        for where, name in wanted:
            if name not in self.networks:
                raise ValueError(f"{where} names network '{name}', which is not in networks: {sorted(self.networks)}")
        if self.search.secondary_k != self.report_k:
            raise ValueError(
                f"search.secondary_k ({self.search.secondary_k}) should equal report_k ({self.report_k}): the "
                f"search breaks top-1 ties by the accuracy the tables report"
            )


# ----------------------------------------------------------------------------------------------
# Scoring


def load_network_scores(config: FusionSearchConfig, *, base: Path = Path("."), search: bool = False) -> dict[str, Scores]:
    """Every configured network's scores, named by its config key: on the reported samples
    (split/subset), or with ``search`` on the search samples (search_split/search_subset)."""
    split, subset = (config.search_split, config.search_subset) if search else (config.split, config.subset)
    scores: dict[str, Scores] = {}
    for name, source in config.networks.items():
        if source.scores is not None:
            scores[name] = load_scores(base / (source.search_scores if search else source.scores)).renamed(name)
        else:
            scores[name] = score_checkpoint(
                base / source.checkpoint, base / source.dataset, split=split, subset=subset,
                batch_size=config.batch_size, name=name,
            )
    return scores


def dataset_coverage(path: Path, split: str | None, subset: str | None) -> dict[str, float]:
    """Sample id -> :func:`jaxshift.coverage_fusion.sample_coverage` for the samples of a group dataset
    (those that ``split`` assigns to ``subset``; all with split None)."""
    with open_dataset(path) as dataset:
        indices = range(len(dataset)) if split is None else dataset.split_indices(split, subset)
        coverage = {}
        for index in indices:
            sample = dataset.sequence(int(index))
            coverage[sample.sample_id] = coverage_fusion.sample_coverage(sample.mask, sample.filled)
    return coverage


def network_coverage(config: FusionSearchConfig, *, base: Path = Path(".")) -> dict[str, dict[str, float]]:
    """The coverage maps of the networks ``coverage_fusion`` uses, on the reported samples."""
    if config.coverage_fusion is None:
        return {}
    return {name: dataset_coverage(base / config.networks[name].dataset, config.split, config.subset)
            for name in config.coverage_fusion.networks}


def coverage_section(scores: dict[str, Scores], coverage: dict[str, dict[str, float]], config: FusionSearchConfig,
                     fused: dict[str, Scores]) -> dict[str, Any]:
    """Coverage-weighted fusion on the union of its networks' samples: the fixed and the searched
    weighting, with how many samples got a decision."""
    spec, k = config.coverage_fusion, config.report_k
    cases = coverage_fusion.coverage_cases([scores[n] for n in spec.networks], [coverage[n] for n in spec.networks])
    decided = int(cases.decided.sum())
    where = f"samples any of {list(spec.networks)} saw ({decided})"
    weights = spec.fixed_weights()
    fused["coverage fusion"] = coverage_fusion.coverage_fuse(cases, weights)
    rows = [_row("coverage fusion", fused["coverage fusion"], k, weights=_weights_label(spec.networks, weights),
                 samples=where)]
    section: dict[str, Any] = {"networks": list(spec.networks), "num_samples": len(cases), "decided": decided,
                               "rows": rows}
    if config.search.enabled and decided:
        started = time.perf_counter()
        result = coverage_fusion.coverage_search(cases, step=config.search.step, secondary_k=config.search.secondary_k)
        best = hand_rule.renormalised(result.best_weights)
        fused["coverage fusion (searched)"] = coverage_fusion.coverage_fuse(cases, best, name="coverage fusion (searched)")
        rows.append(_row("coverage fusion", fused["coverage fusion (searched)"], k,
                         weights=_weights_label(spec.networks, best), samples=where, tuned=True))
        section["search"] = result.to_dict() | {"seconds": time.perf_counter() - started}
    return section


# ----------------------------------------------------------------------------------------------
# The report's content


def _display(name: str) -> str:
    return thesis.DISPLAY.get(name, name)


def _row(model: str, scores: Scores, k: int, *, weights: dict[str, float] | None = None,
         samples: str = "", thesis_numbers: tuple[float, float] | None = None, tuned: bool = False) -> dict[str, Any]:
    metrics = compute_metrics(scores, topk=(1, k))
    return {
        "model": model,
        "weights": weights,
        "tuned_on_these_samples": tuned,
        "top1": 100.0 * metrics.top(1),
        f"top{k}": 100.0 * metrics.top(k),
        "num_samples": metrics.num_samples,
        "samples": samples,
        "thesis": list(thesis_numbers) if thesis_numbers is not None else None,
    }


def _weights_label(names: Sequence[str], weights: Sequence[float]) -> dict[str, float]:
    return {name: round(float(w), 6) for name, w in zip(names, weights)}


def _timed_search(stacked_names: Sequence[str], stacked: np.ndarray, labels: np.ndarray,
                  search: SearchConfig) -> tuple[fusion.SearchResult, float]:
    """The search, plus the wall time of a second, already-compiled evaluation of the whole grid."""
    result = fusion.search_stacked(stacked_names, stacked, labels, step=search.step, secondary_k=search.secondary_k)
    started = time.perf_counter()
    fusion.evaluate_grid(stacked, labels, result.grid, secondary_k=search.secondary_k)
    return result, time.perf_counter() - started


def ensemble_section(name: str, spec: EnsembleConfig, scores: dict[str, Scores], config: FusionSearchConfig,
                     search_scores: dict[str, Scores] | None, fused: dict[str, Scores]) -> dict[str, Any]:
    """One configured ensemble: its networks alone, each fixed weighting, and the searched weights,
    all on the same reported samples. ``search_scores`` (the held-out samples) is where the search
    runs when given; otherwise it runs on the reported samples and its row says it was tuned there."""
    k = config.report_k
    aligned = fusion.align([scores[network] for network in spec.networks])
    where = f"{config.split}/{config.subset} ({len(aligned[0])})"
    rows = [_row(network, s, k, samples=where) for network, s in zip(spec.networks, aligned)]
    for label, weights in spec.weights.items():
        fused[f"{name} ({label})"] = fusion.fuse(aligned, weights, name=f"{name} ({label})")
        rows.append(_row(f"{name} ({label})", fused[f"{name} ({label})"], k,
                         weights=_weights_label(spec.networks, weights), samples=where))
    section: dict[str, Any] = {"networks": list(spec.networks), "num_samples": len(aligned[0]), "rows": rows}
    if config.search.enabled and len(aligned[0]):
        held_out = search_scores is not None
        source = fusion.align([search_scores[network] for network in spec.networks]) if held_out else aligned
        stacked = np.stack([s.scores for s in source])
        result, warm = _timed_search(spec.networks, stacked, source[0].labels, config.search)
        label = f"{name} (searched)"
        fused[label] = fusion.fuse(aligned, hand_rule.renormalised(result.best_weights), name=label)
        searched_on = f"{config.search_split}/{config.search_subset}" if held_out else f"{config.split}/{config.subset}"
        rows.append(_row(label, fused[label], k, weights=_weights_label(spec.networks, result.best_weights),
                         samples=where, tuned=not held_out) | {"weights_from": f"{searched_on} ({len(source[0])})"})
        section["search"] = result.to_dict() | {"seconds_compiled": warm, "samples": searched_on,
                                                "held_out": held_out}
    return section


def fusion_report(scores: dict[str, Scores], config: FusionSearchConfig,
                  search_scores: dict[str, Scores] | None = None,
                  coverage: dict[str, dict[str, float]] | None = None) -> dict[str, Any]:
    """Tables 6.6-6.8 and the configured ensembles as data (plus the fused Scores under the private
    key ``_fused``). ``search_scores``: the networks on the search samples, for the ensembles;
    ``coverage``: :func:`network_coverage`, for ``coverage_fusion``."""
    k = config.report_k
    report: dict[str, Any] = {
        "title": config.title,
        "samples": {"split": config.split, "subset": config.subset},
        "report_k": k,
        "search": to_dict(config.search),
    }
    fused: dict[str, Scores] = {}

    report["table_6_6"] = [
        _row(_display(name), s, k, samples=f"valid {_display(name)} samples", thesis_numbers=thesis.TABLE_6_6.get(name))
        for name, s in scores.items()
    ]
    table_6_8 = [dict(row) | {"thesis": list(thesis.TABLE_6_8[n]) if n in thesis.TABLE_6_8 else None}
                 for row, n in zip(report["table_6_6"], scores)]

    if config.body_hands is not None:
        spec = config.body_hands
        body, hands = fusion.intersect([scores[spec.body], scores[spec.hands]])
        where = f"valid body ∩ valid hands ({len(body)})"
        names = (spec.body, spec.hands)
        fixed = fusion.fuse([body, hands], spec.weights, name="body+hands")
        fused["body+hands"] = fixed
        rows = [
            _row(_display(spec.body), body, k, samples=where, thesis_numbers=thesis.TABLE_6_7.get("body")),
            _row(_display(spec.hands), hands, k, samples=where, thesis_numbers=thesis.TABLE_6_7.get("hands")),
            _row("body+hands", fixed, k, weights=_weights_label(names, spec.weights), samples=where,
                 thesis_numbers=thesis.TABLE_6_7["body+hands"]),
        ]
        section: dict[str, Any] = {"num_samples": len(body), "rows": rows}
        if config.search.enabled and len(body):
            stacked = np.stack([body.scores, hands.scores])
            result, warm = _timed_search(names, stacked, body.labels, config.search)
            searched = fusion.fuse([body, hands], hand_rule.renormalised(result.best_weights), name="body+hands (searched)")
            fused["body+hands (searched)"] = searched
            rows.append(_row("body+hands", searched, k, weights=_weights_label(names, result.best_weights),
                             samples=where, tuned=True))
            section["search"] = result.to_dict() | {"seconds_compiled": warm}
        report["table_6_7"] = section
        table_6_8.append(dict(rows[2]) | {"thesis": list(thesis.TABLE_6_8["body+hands"])})

    if config.body_left_right is not None:
        spec = config.body_left_right
        cases = hand_rule.hand_rule_cases(
            scores[spec.body], scores[spec.left], scores[spec.right],
            rest_class=spec.rest_class, no_hand_valid=spec.no_hand_valid,
        )
        where = f"body valid and a hand valid ({len(cases)})" if spec.no_hand_valid == "exclude" else f"body valid ({len(cases)})"
        fixed = hand_rule.hand_rule_fuse(cases, spec.weights)
        fused["body+left+right"] = fixed
        weights_label = {name: list(values) for name, values in spec.weights.to_dict().items()}
        section = {
            "num_samples": len(cases),
            "cases": cases.counts(),
            "excluded": dict(cases.excluded),
            "weights": weights_label,
            "rows": [
                _row("body+left+right", fixed, k, weights=weights_label, samples=where,
                     thesis_numbers=thesis.TABLE_6_8["body+left+right"]),
                _row(_display(spec.body), scores[spec.body].select(cases.sample_ids), k, samples=where),
            ],
        }
        if config.search.enabled and len(cases):
            started = time.perf_counter()
            best, results = hand_rule.hand_rule_search(cases, step=config.search.step, secondary_k=config.search.secondary_k)
            seconds = time.perf_counter() - started
            searched = hand_rule.hand_rule_fuse(cases, best, name="body+left+right (searched)")
            fused["body+left+right (searched)"] = searched
            section["rows"].append(_row("body+left+right", searched, k, weights=best.to_dict(), samples=where, tuned=True))
            section["search"] = {
                "seconds": seconds,
                "per_combination": {name: result.to_dict() for name, result in results.items()},
                "best_weights": best.to_dict(),
            }
        if config.body_hands is not None:
            # Figure 6.10b: the rule on the body+hands samples, for a same-samples comparison.
            shared_ids = [s for s in fused["body+hands"].sample_ids if s in set(cases.sample_ids.tolist())]
            on_body_hands = hand_rule.hand_rule_fuse(cases.select(shared_ids), spec.weights,
                                                  name="body+left+right (body+hands set)")
            fused["body+left+right (body+hands set)"] = on_body_hands
            section["rows"].append(
                _row("body+left+right", on_body_hands, k, weights=weights_label,
                     samples=f"the body+hands samples ({len(shared_ids)})")
            )
        report["table_6_8_rule"] = section
        table_6_8.append(dict(section["rows"][0]))
    report["table_6_8"] = table_6_8
    if config.ensembles:
        report["ensembles"] = {name: ensemble_section(name, spec, scores, config, search_scores, fused)
                               for name, spec in config.ensembles.items()}
    if config.coverage_fusion is not None:
        if coverage is None:
            raise ValueError("coverage_fusion needs the networks' coverage (network_coverage)")
        report["coverage_fusion"] = coverage_section(scores, coverage, config, fused)
    report["_fused"] = fused
    return report


# ----------------------------------------------------------------------------------------------
# Writing


def percent_text(value: float | None) -> str:
    """A percentage for a Markdown table: two decimals, or a dash when there is none (None or NaN)."""
    return "–" if value is None or (isinstance(value, float) and np.isnan(value)) else f"{value:.2f}"


def _weights_text(weights: Any) -> str:
    if not weights:
        return ""
    parts = []
    for name, value in weights.items():
        if isinstance(value, (list, tuple)):
            parts.append(f"{name} " + "/".join(f"{v:g}" for v in value))
        else:
            parts.append(f"w_{name}={value:g}")
    return ", ".join(parts)


def markdown_table(rows: Sequence[dict[str, Any]], k: int) -> list[str]:
    """Model | weights | Top1 % | TopK % | N | samples | thesis Top1 % | thesis TopK %."""
    lines = [
        f"| Model | weights | Top1 % | Top{k} % | N | samples | thesis Top1 % | thesis Top{k} % |",
        "|---|---|---:|---:|---:|---|---:|---:|",
    ]
    for row in rows:
        thesis_numbers = row.get("thesis") or [None, None]
        model = row["model"] + (" (weights tuned here)" if row.get("tuned_on_these_samples") else "")
        lines.append(
            f"| {model} | {_weights_text(row.get('weights'))} | {percent_text(row['top1'])} | {percent_text(row[f'top{k}'])} | "
            f"{row['num_samples']} | {row.get('samples', '')} | {percent_text(thesis_numbers[0])} | {percent_text(thesis_numbers[1])} |"
        )
    return lines


def ensemble_table(rows: Sequence[dict[str, Any]], k: int) -> list[str]:
    """Model | weights | weights from | Top1 % | TopK % | N | samples."""
    lines = [f"| Model | weights | weights from | Top1 % | Top{k} % | N | samples |", "|---|---|---|---:|---:|---:|---|"]
    for row in rows:
        origin = row.get("weights_from") or ("configured" if row.get("weights") else "")
        model = row["model"] + (" (weights tuned here)" if row.get("tuned_on_these_samples") else "")
        lines.append(
            f"| {model} | {_weights_text(row.get('weights'))} | {origin} | {percent_text(row['top1'])} | "
            f"{percent_text(row[f'top{k}'])} | {row['num_samples']} | {row.get('samples', '')} |"
        )
    return lines


def report_markdown(report: dict[str, Any], *, heading_level: int = 2, confusion: dict[str, Any] | None = None) -> list[str]:
    """The fusion part of a report (Tables 6.6-6.8) as Markdown lines."""
    k = report["report_k"]
    h = "#" * heading_level
    thesis_networks = any(row.get("thesis") for row in report["table_6_6"])
    lines = [f"{h} " + ("Table 6.6: single networks after fine-tuning" if thesis_networks else "Single networks"), "",
             *markdown_table(report["table_6_6"], k), ""]
    if "table_6_7" in report:
        section = report["table_6_7"]
        lines += [f"{h} Table 6.7: body+hands ensemble", "",
                  f"All rows on the same {section['num_samples']} samples: valid body ∩ valid hands.", "",
                  *markdown_table(section["rows"], k), ""]
        if "search" in section:
            search = section["search"]
            lines += [
                f"Grid search (step {report['search']['step']}): {search['grid_points']} weightings in "
                f"{search['seconds']:.3f} s including compilation, {search['seconds_compiled']:.4f} s compiled; "
                f"best {_weights_text(search['best_weights'])}, {_sharing(search)}.", "",
            ]
    if "table_6_8_rule" in report:
        section = report["table_6_8_rule"]
        counts = ", ".join(f"{name} {count}" for name, count in section["cases"].items() if count)
        excluded = ", ".join(f"{name.replace('_', ' ')} {count}" for name, count in section["excluded"].items())
        lines += [
            f"{h} Table 6.8: body+left hand+right hand ensemble (Algorithm 1)", "",
            "Single networks and body+hands on their own samples, as in the thesis's table:", "",
            *markdown_table(report["table_6_8"], k), "",
            "Algorithm 1 in detail (same-samples comparisons below the first row):", "",
            *markdown_table(section["rows"], k), "",
            f"Cases of Algorithm 1 on the {section['num_samples']} samples: {counts}. Left out: {excluded}.", "",
        ]
        if "search" in section:
            per = section["search"]["per_combination"]
            detail = "; ".join(
                f"{name}: {r['grid_points']} weightings, {r['seconds']:.3f} s, best {_weights_text(r['best_weights'])} "
                f"({r['num_samples']} samples)" for name, r in per.items()
            )
            lines += [f"Per-combination search ({section['search']['seconds']:.3f} s in all): {detail}.", ""]
    for name, section in report.get("ensembles", {}).items():
        lines += [f"{h} Ensemble {name}: {' + '.join(section['networks'])}", "",
                  f"All rows on the same {section['num_samples']} samples.", "",
                  *ensemble_table(section["rows"], k), ""]
        if "search" in section:
            search = section["search"]
            lines += [
                f"Grid search (step {report['search']['step']}) on {search['samples']} ({search['num_samples']} samples"
                + (", held out from the reported ones" if search["held_out"] else ", the reported samples themselves")
                + f"): {search['grid_points']} weightings, best {_weights_text(search['best_weights'])} with top-1 "
                f"{100.0 * search['top1']:.2f} % there, {_sharing(search)}.", "",
            ]
    if "coverage_fusion" in report:
        section = report["coverage_fusion"]
        lines += [f"{h} Coverage-weighted fusion: {' + '.join(section['networks'])}", "",
                  f"{section['decided']} of {section['num_samples']} samples decided (a network saw part of its "
                  "group); each network's scores weighted by the share of its group it saw.", "",
                  *ensemble_table(section["rows"], k), ""]
    if confusion:
        lines += [f"{h} Confusion matrices", ""]
        for name, files in confusion.items():
            png = f" · ![{name}]({files['png']})" if files.get("png") else ""
            lines.append(f"- {name}: [{files['csv']}]({files['csv']}){png}")
        lines.append("")
    return lines


def _sharing(search: dict[str, Any]) -> str:
    """How many weightings reach the best top-1: a search whose best is shared is flat there."""
    count = search["grid_points_with_best_top1"]
    return "the only grid point with that top-1" if count == 1 else f"top-1 shared by {count} grid points"


def write_outputs(report: dict[str, Any], scores: dict[str, Scores], out_dir: Path) -> dict[str, Any]:
    """Scores, confusion matrices, report.json and report.md under ``out_dir``; returns the JSON data."""
    out_dir.mkdir(parents=True, exist_ok=True)
    for name, network_scores in scores.items():
        save_scores(network_scores, out_dir / "scores" / f"{name}.npz")
        write_scores_csv(network_scores, out_dir / "scores" / f"{name}.csv")
    confusion: dict[str, dict[str, str | None]] = {}
    missing_png = False
    matrices = {_display(name): s for name, s in scores.items()} | report["_fused"]
    for name, model_scores in matrices.items():
        stem = out_dir / "confusion" / name.replace(" ", "_").replace("(", "").replace(")", "").replace("+", "_")
        metrics = compute_metrics(model_scores, topk=(1,))
        files = plots.save_confusion(metrics.confusion, model_scores.class_names, stem, title=name, quiet=True)
        missing_png |= files.png is None
        confusion[name] = {
            "csv": str(files.csv.relative_to(out_dir)),
            "png": str(files.png.relative_to(out_dir)) if files.png else None,
        }
    if missing_png:
        print(plots.MATPLOTLIB_NOTICE, file=sys.stderr)
    data = {key: value for key, value in report.items() if not key.startswith("_")} | {"confusion": confusion}
    (out_dir / "report.json").write_text(json.dumps(data, indent=2, ensure_ascii=False) + "\n")
    lines = [f"# {report['title']}", "",
             f"Samples: split `{report['samples']['split']}`, subset `{report['samples']['subset']}`. "
             "Rows marked *weights tuned here* report weights searched on the very samples they are "
             "measured on (as the thesis's trial-and-error weights were): optimistic.", ""]
    lines += report_markdown(data, confusion=confusion)
    (out_dir / "report.md").write_text("\n".join(lines))
    return data


def recognition_config(config: FusionSearchConfig, report: dict[str, Any], *, base: Path = Path(".")) -> tuple[dict[str, Any] | None, str]:
    """(the live recognition config of this run's ensembles, a note): ``jaxshift.stream.RecognitionConfig``
    data with the checkpoints, the preprocessing their group datasets record, a window as long as the
    body samples' median time span, and the searched weights (else the configured ones). None, with
    the reason in the note, when the networks lack checkpoints or their datasets a recorded preprocessing."""
    # (combine kind, its networks, its config section, the report section whose search gives its weights)
    rules: list[tuple[str, tuple[str, ...], Any, str]] = []
    if config.body_left_right is not None:
        rule = config.body_left_right
        rules.append(("body_left_right", (rule.body, rule.left, rule.right), rule, "table_6_8_rule"))
    if config.body_hands is not None:
        rules.append(("body_hands", (config.body_hands.body, config.body_hands.hands), config.body_hands, "table_6_7"))
    if config.coverage_fusion is not None:
        rules.append(("coverage", config.coverage_fusion.networks, config.coverage_fusion, "coverage_fusion"))
    usable = [rule for rule in rules if all(config.networks[n].checkpoint for n in rule[1])]
    if not usable:
        return None, "no recognition.yaml: the fused networks come from scores files, not checkpoints"
    names = list(dict.fromkeys(name for _, members, _, _ in usable for name in members))
    recorded, window = {}, {}
    for name in names:
        with open_dataset(base / config.networks[name].dataset) as dataset:
            recorded[name] = dataset.info.preprocess
            if name == usable[0][1][0]:
                window = median_span_window(dataset)
    lacking = [name for name, value in recorded.items() if value is None]
    if lacking:
        return None, (f"no recognition.yaml: the datasets of {lacking} record no preprocessing (rebuild them "
                      f"with data_tools.build)")
    if len({json.dumps(value, sort_keys=True) for value in recorded.values()}) > 1:
        return None, f"no recognition.yaml: the networks' datasets were preprocessed differently: {recorded}"
    data: dict[str, Any] = {
        "networks": {name: str(base / config.networks[name].checkpoint) for name in names},
        "preprocess": recorded[names[0]],
        "window": window,
        "combine": usable[0][0],
    }
    for kind, members, section, table in usable:
        spec = to_dict(section)
        search = report.get(table, {}).get("search")
        if search is not None:
            best = search["best_weights"]
            spec["weights"] = best if kind == "body_left_right" else list(hand_rule.renormalised(tuple(best[n] for n in members)))
        data[kind] = spec
    return data, "weights searched on the reported samples" if config.search.enabled else "the configured weights"


def write_recognition_config(config: FusionSearchConfig, report: dict[str, Any], *, base: Path = Path(".")) -> Path | None:
    """``out_dir/recognition.yaml`` for ``python -m experiments.recognize`` (see :func:`recognition_config`)."""
    data, note = recognition_config(config, report, base=base)
    if data is None:
        print(note, file=sys.stderr)
        return None
    path = base / config.out_dir / "recognition.yaml"
    save_recognition_config(path, data, (
        f"With this run's networks, written by experiments.fusion_search ({note}); preprocess: as the group datasets record it;\n"
        "window: the body samples' median time span. combine: the first rule whose networks have checkpoints\n"
        "(body_left_right, body_hands, coverage); the others are kept to switch to."))
    print(f"wrote {path}", file=sys.stderr)
    return path


def median_span_window(dataset: Any) -> dict[str, float]:
    """A live window (``RecognitionConfig.window``) as long as the median time span of the samples of
    an open dataset; 1 s when they span no time."""
    spans = [sample.frame_time[-1] - sample.frame_time[0] for sample in dataset]
    median = float(np.median(spans)) if spans else 0.0
    return {"seconds": round(median, 3) if median > 0 else 1.0}


def save_recognition_config(path: Path, data: dict[str, Any], note: str) -> Path:
    """Write ``data`` as a live recognition config at ``path`` (checked to load first), headed by the
    command that runs it and ``note`` (lines, each written as a comment)."""
    import yaml

    from jaxshift.config import build
    from jaxshift.files import atomic_write
    from jaxshift.stream import RecognitionConfig

    build(RecognitionConfig, data, source=str(path))  # what recognize will load must load
    header = f"# Live recognition: python -m experiments.recognize {path} --stdin\n"
    header += "".join(f"# {line}\n" for line in note.splitlines())
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(path) as partial_file:
        partial_file.write_text(header + yaml.safe_dump(data, sort_keys=False))
    return path


def run(config: FusionSearchConfig, *, base: Path = Path(".")) -> dict[str, Any]:
    scores = load_network_scores(config, base=base)
    search_scores = None
    if config.search_split is not None and config.ensembles:
        search_scores = load_network_scores(config, base=base, search=True)
    report = fusion_report(scores, config, search_scores, network_coverage(config, base=base))
    data = write_outputs(report, scores, base / config.out_dir)
    write_recognition_config(config, data, base=base)
    return data


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m experiments.fusion_search", description=__doc__.splitlines()[0])
    parser.add_argument("config", type=Path, help="fusion config YAML (see experiments/configs/fusion_*.yaml)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a config value, e.g. --set search.step=0.05 (repeatable)")
    args = parser.parse_args(argv)
    try:
        overrides = parse_overrides(args.set)
        config = load_yaml(FusionSearchConfig, args.config, overrides)
        data = run(config)
    except (ConfigError, ValueError, OSError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    out_dir = Path(config.out_dir)
    print("\n".join(report_markdown(data)))
    print(f"wrote {out_dir / 'report.md'} and {out_dir / 'report.json'}")
    return 0


if __name__ == "__main__":
    from experiments import cli

    raise SystemExit(cli.run(main))
