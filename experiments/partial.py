"""Partial skeletons: coverage and accuracy of the discard rule against the methods that keep them.

    python -m experiments.partial experiments/configs/partial_hrc.yaml [--set out_dir=results/x]

One command runs the whole protocol from a raw whole-layout dataset (``raw``; with ``corrupt`` set,
first made from a clean dataset and another's missing patterns by :mod:`data_tools.corrupt`):

1. per method, the group datasets are built (``data_tools.build``) with the method's preprocessing:
   the base ``preprocess`` plus its ``gaps`` and ``partial``;
2. one network per group and input stream is trained (``jaxshift.train.fit``, the ``train``
   template with the method's ``validity_channel`` and ``missing_joints``); a method with
   ``networks_from`` reuses another's networks instead;
3. the networks score the evaluation subset and a method decides a sequence by its ``fusion``:
   ``rule`` (one group: its streams' mean; three groups: the thesis's Algorithm 1) or
   ``coverage`` (every network weighted by the share of its group it saw, weights searched);
4. ``report.json`` / ``report.md``: per method, coverage (the share of the evaluation sequences
   that get a decision) and top-1 on all of them (no decision = wrong), on the decided ones, and on
   the sequences the ``baseline`` method (the discard rule) decides;
5. ``recognition/<method>.yaml`` per method: the live recogniser (``jaxshift.stream``) deciding as
   the method does (its networks, its preprocessing, its fusion and weights), for groups of the
   wholebody layout that live frames carry, one stream per group.

``--coverage-only`` builds and reports coverage alone, training nothing.

Builds and runs are kept in ``out_dir`` (one raw file per ``out_dir``): a build with the same recorded
preprocessing and a finished run (``summary.json`` completed) are reused, an interrupted run is
resumed, so the command can be run again after a crash; runs of a rebuilt method are refused. Fusion weights (Algorithm 1
and coverage alike, with ``search.enabled``) are searched on the reported samples: those rows are
tuned there, both the same way.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal, Sequence

import numpy as np

from data_tools.build import BuildConfig, SourceConfig, build_datasets
from data_tools.corrupt import CorruptConfig, corrupt, summary_path
from data_tools.splits import SplitConfig, apply_split
from experiments.fusion_search import (BodyLeftRightConfig, SearchConfig, dataset_coverage, median_span_window,
                                       percent_text, save_recognition_config)
from jaxshift import coverage_fusion, fusion, hand_rule
from jaxshift.config import ConfigError, build, load_yaml, merge, parse_overrides, read_yaml, to_dict
from jaxshift.skeleton import get_layout
from jaxshift.dataset import META_FIELDS, open_dataset
from jaxshift.evaluate import Scores
from jaxshift.scoring import score_checkpoint
from jaxshift.files import atomic_write
from jaxshift.gaps import GapConfig
from jaxshift.preprocess import PreprocessConfig
from jaxshift.train import fit
from jaxshift.train_config import TrainConfig, TrainingError


@dataclass(frozen=True)
class MethodConfig:
    """One way of handling missing joints.

    gaps / partial: added to the base preprocessing (:class:`jaxshift.preprocess.PreprocessConfig`).
    min_complete_frames: replaces the base's when set (e.g. 1 for a method that should decide a
    sequence from any frame it can normalise, where the thesis's discard rule asks for 3).
    validity_channel / missing_joints: the training options (``data.validity_channel``,
    ``augment.missing_joints``). fusion: ``rule`` or ``coverage`` (see the module text).
    networks_from: use that method's datasets and networks (e.g. the generalised fusion of the
    mask-aware networks); its own preprocessing and training fields must then stay unset.
    """

    gaps: GapConfig = GapConfig()
    partial: bool = False
    validity_channel: bool = False
    missing_joints: float = 0.0
    fusion: Literal["rule", "coverage"] = "rule"
    networks_from: str | None = None
    min_complete_frames: int | None = None

    def __post_init__(self) -> None:
        if self.networks_from is not None and (self.gaps != GapConfig() or self.partial or self.validity_channel
                                               or self.missing_joints or self.min_complete_frames is not None):
            raise ValueError("networks_from reuses another method's networks: leave gaps, partial, validity_channel, "
                             "missing_joints and min_complete_frames unset")
        if self.min_complete_frames is not None and self.min_complete_frames < 1:
            raise ValueError(f"min_complete_frames must be >= 1 (or unset: the base preprocessing's), "
                             f"got {self.min_complete_frames}")
        if not 0.0 <= self.missing_joints <= 1.0:
            raise ValueError(f"missing_joints must be a share in [0, 1], got {self.missing_joints}")


@dataclass(frozen=True)
class PartialConfig:
    """The protocol (see the module text). raw: the raw whole-layout dataset; groups: one network
    per group (and stream); split/splits: how its sequences are split (computed per sample, e.g.
    leave_subjects_out or cross_view); train / train_set: the training template YAML and overrides
    (``{"epochs": 1}``); combine: ``single`` for one group, ``algorithm1`` for body + hands
    (``hand_rule`` names them). train_split / val_subset: where training picks its best epoch
    (default: the evaluation split and subset, as the thesis's validation subject)."""

    raw: str
    groups: tuple[str, ...]
    split: str
    splits: dict[str, SplitConfig]
    train: str
    methods: dict[str, MethodConfig]
    train_subset: str = "train"
    eval_subset: str = "val"
    train_split: str | None = None
    val_subset: str | None = None
    preprocess: PreprocessConfig = field(default_factory=PreprocessConfig)
    train_set: dict[str, Any] = field(default_factory=dict)
    streams: tuple[str, ...] = ("joint",)
    combine: Literal["single", "algorithm1"] = "single"
    hand_rule: BodyLeftRightConfig = field(default_factory=BodyLeftRightConfig)
    baseline: str = "discard"
    search: SearchConfig = field(default_factory=SearchConfig)
    corrupt: CorruptConfig | None = None
    out_dir: str = "results/partial"
    title: str = "Partial skeletons"

    def __post_init__(self) -> None:
        for where, name in (("split", self.split), ("train_split", self.train_split)):
            if name is not None and name not in self.splits:
                raise ValueError(f"{where} '{name}' is not one of splits: {sorted(self.splits)}")
        if self.baseline not in self.methods:
            raise ValueError(f"baseline '{self.baseline}' is not one of methods: {sorted(self.methods)}")
        for name, method in self.methods.items():
            source = method.networks_from
            if source is not None and (source not in self.methods or self.methods[source].networks_from is not None):
                raise ValueError(f"methods.{name}.networks_from: '{source}' must be a method that trains its own networks")
        if self.combine == "single" and len(self.groups) != 1:
            raise ValueError(f"combine 'single' decides with one group, got groups {list(self.groups)}")
        if self.combine == "algorithm1":
            rule = self.hand_rule
            roles = [rule.body, rule.left, rule.right]
            if sorted(roles) != sorted(self.groups):
                raise ValueError(f"combine 'algorithm1': groups {list(self.groups)} must be hand_rule's {roles}")
        if self.corrupt is not None and self.corrupt.output != self.raw:
            raise ValueError(f"corrupt.output ({self.corrupt.output}) must be raw ({self.raw}): the protocol runs on it")


# ----------------------------------------------------------------------------------------------
# Steps


def _out(config: PartialConfig, base: Path) -> Path:
    return base / config.out_dir


def owner(config: PartialConfig, method: str) -> str:
    """The method whose datasets and networks ``method`` uses."""
    return config.methods[method].networks_from or method


def dataset_path(config: PartialConfig, base: Path, method: str, group: str) -> Path:
    return _out(config, base) / "data" / f"{owner(config, method)}_{group}.h5"


def run_dir(config: PartialConfig, base: Path, method: str, group: str, stream: str) -> Path:
    return _out(config, base) / "runs" / owner(config, method) / f"{group}_{stream}"


def method_preprocess(config: PartialConfig, method: MethodConfig) -> PreprocessConfig:
    frames = config.preprocess.min_complete_frames if method.min_complete_frames is None else method.min_complete_frames
    return replace(config.preprocess, gaps=method.gaps, partial=method.partial, min_complete_frames=frames)


def build_method(config: PartialConfig, base: Path, name: str, *, show_progress: bool) -> dict[str, Any]:
    """The method's group datasets (kept when written before with the same preprocessing)."""
    method = config.methods[name]
    wanted = to_dict(method_preprocess(config, method))
    paths = {group: dataset_path(config, base, name, group) for group in config.groups}
    if all(path.exists() for path in paths.values()):
        recorded = []
        for path in paths.values():
            with open_dataset(path) as dataset:
                recorded.append(dataset.info.preprocess)
        if all(value == wanted for value in recorded):
            return {"reused": True}
    build_config = BuildConfig(
        source=SourceConfig(path=str(base / config.raw)),
        output=str(_out(config, base) / "data" / f"{name}_{{group}}.h5"),
        groups=config.groups,
        preprocess=method_preprocess(config, method),
        splits=config.splits,
    )
    result = build_datasets(build_config, show_progress=show_progress)
    if not result.written:
        raise ValueError(f"method '{name}': the build wrote nothing ({result.not_written})")
    return {"reused": False, "kept": {group: r.kept for group, r in result.groups.items()},
            "dropped": {group: dict(r.dropped) for group, r in result.groups.items()}}


def train_config(config: PartialConfig, base: Path, name: str, group: str, stream: str) -> TrainConfig:
    """The template with this network's data, stream and the method's mask-aware options."""
    method = config.methods[name]
    data, _ = read_yaml(base / config.train)
    overrides: dict[str, Any] = {
        "data": {"path": str(dataset_path(config, base, name, group)), "split": config.train_split or config.split,
                 "train_subset": config.train_subset, "val_subset": config.val_subset or config.eval_subset,
                 "stream": stream,
                 "validity_channel": method.validity_channel},
    }
    if method.missing_joints:
        overrides["augment"] = {"enabled": True, "missing_joints": method.missing_joints}
    merged = merge(merge(data, config.train_set), overrides)
    return build(TrainConfig, merged, source=f"{config.train} for {name}/{group}/{stream}")


def train_network(config: PartialConfig, base: Path, name: str, group: str, stream: str) -> Path:
    """best.ckpt of one network: reused when its run completed, resumed when it was interrupted."""
    folder = run_dir(config, base, name, group, stream)
    summary = folder / "summary.json"
    best = folder / "best.ckpt"
    if summary.exists() and json.loads(summary.read_text()).get("status") == "completed" and best.exists():
        return best
    result = fit(train_config(config, base, name, group, stream), folder, resume=(folder / "config.yaml").exists())
    return result.best_checkpoint


def universe(config: PartialConfig, base: Path) -> tuple[np.ndarray, np.ndarray, tuple[str, ...]]:
    """(ids, labels, class names) of every raw sequence the split puts in the evaluation subset."""
    with open_dataset(base / config.raw) as dataset:
        meta = {name: dataset.meta[name] for name in META_FIELDS}
        assigned = apply_split(config.splits[config.split], meta)
        chosen = assigned == config.eval_subset
        return dataset.sample_ids[chosen], dataset.labels[chosen].astype(np.int64), dataset.info.class_names


def group_scores(config: PartialConfig, base: Path, name: str, group: str,
                 checkpoints: dict[str, Path]) -> Scores:
    """One group's scores on the evaluation subset: its streams' mean."""
    dataset = dataset_path(config, base, name, group)
    per_stream = [score_checkpoint(checkpoints[stream], dataset, split=config.split, subset=config.eval_subset,
                                   name=f"{group}_{stream}") for stream in config.streams]
    if len(per_stream) == 1:
        return per_stream[0].renamed(group)
    weights = hand_rule.renormalised((1.0 / len(per_stream),) * len(per_stream))
    return fusion.fuse(per_stream, weights, name=group)


def decide(config: PartialConfig, base: Path, name: str, scores: dict[str, Scores],
           ids: np.ndarray, labels: np.ndarray) -> tuple[Scores, dict[str, Any]]:
    """The method's fused scores on the sequences it decides, and how they were fused."""
    method = config.methods[name]
    step, k = config.search.step, config.search.secondary_k
    if method.fusion == "coverage":
        coverage = [dataset_coverage(dataset_path(config, base, name, group), config.split, config.eval_subset)
                    for group in config.groups]
        cases = coverage_fusion.coverage_cases([scores[group] for group in config.groups], coverage,
                                      sample_ids=ids.tolist(), labels=labels)
        weights = hand_rule.renormalised((1.0 / len(config.groups),) * len(config.groups))
        detail: dict[str, Any] = {"fusion": "coverage", "weights": dict(zip(config.groups, weights))}
        if config.search.enabled and cases.decided.any() and len(config.groups) > 1:
            result = coverage_fusion.coverage_search(cases, step=step, secondary_k=k)
            weights = hand_rule.renormalised(result.best_weights)
            detail |= {"weights": dict(zip(config.groups, weights)), "searched": True}
        return coverage_fusion.coverage_fuse(cases, weights, name=name), detail
    if config.combine == "single":
        return scores[config.groups[0]].renamed(name), {"fusion": "single network"}
    rule = config.hand_rule
    cases = hand_rule.hand_rule_cases(scores[rule.body], scores[rule.left], scores[rule.right],
                                   rest_class=rule.rest_class, no_hand_valid=rule.no_hand_valid)
    weights = rule.weights
    detail = {"fusion": "algorithm1", "cases": cases.counts(), "excluded": dict(cases.excluded)}
    if config.search.enabled and len(cases):
        weights, _ = hand_rule.hand_rule_search(cases, step=step, secondary_k=k)
        detail["searched"] = True
    detail["weights"] = weights.to_dict()
    return hand_rule.hand_rule_fuse(cases, weights, name=name), detail


def recognition_config(config: PartialConfig, base: Path, name: str, detail: dict[str, Any],
                       checkpoints: dict[str, Path]) -> dict[str, Any] | str:
    """``jaxshift.stream.RecognitionConfig`` data deciding live as method ``name`` decided offline
    (``detail``: its entry of the report, with the weights it used), or why there is none.

    checkpoints: group -> best.ckpt. The window spans the median time of the first group's samples."""
    wholebody = get_layout("wholebody")
    known = list(wholebody.groups)  # wholebody itself is one of them
    foreign = [group for group in config.groups if group not in known]
    if foreign:
        return f"not written: live recognition takes wholebody frames, and {foreign} are not its groups ({known})"
    if len(config.streams) != 1:
        return f"not written: live recognition feeds one network per group, this protocol trains {len(config.streams)} streams"
    with open_dataset(dataset_path(config, base, name, config.groups[0])) as dataset:
        window = median_span_window(dataset)
    data: dict[str, Any] = {
        "networks": {group: str(checkpoints[group]) for group in config.groups},
        "preprocess": to_dict(method_preprocess(config, config.methods[owner(config, name)])),
        "window": window,
    }
    if detail["fusion"] == "coverage":
        data |= {"combine": "coverage", "coverage": {"networks": list(config.groups),
                                                     "weights": [detail["weights"][g] for g in config.groups]}}
    elif detail["fusion"] == "algorithm1":
        data |= {"combine": "body_left_right", "body_left_right": to_dict(config.hand_rule) | {"weights": detail["weights"]}}
    else:
        data |= {"combine": "single", "single": config.groups[0]}
    return data


def write_recognition_configs(config: PartialConfig, base: Path, details: dict[str, dict[str, Any]],
                              networks: dict[str, dict[str, dict[str, Path]]]) -> dict[str, str]:
    """``out_dir/recognition/<method>.yaml`` for every method (:func:`recognition_config`);
    method -> the path written, or why none was."""
    written: dict[str, str] = {}
    stream = config.streams[0]
    for name, detail in details.items():
        checkpoints = {group: networks[owner(config, name)][group][stream] for group in config.groups}
        data = recognition_config(config, base, name, detail, checkpoints)
        if isinstance(data, str):
            written[name] = data
            continue
        path = save_recognition_config(_out(config, base) / "recognition" / f"{name}.yaml", data, (
            f"Deciding as method '{name}' of {config.title!r} (experiments.partial). preprocess: the\n"
            "method's; weights: the ones its report row used; window: the median time span of its first\n"
            "group's samples."))
        written[name] = str(path)
    return written


def method_row(name: str, decided: Scores, ids: np.ndarray, kept: set[str]) -> dict[str, Any]:
    """Coverage and top-1 of one method on all evaluation sequences and on the baseline's kept ones."""
    known = set(ids.tolist())
    foreign = sorted(set(decided.sample_ids.tolist()) - known)
    if foreign:
        raise ValueError(f"method '{name}' decided {len(foreign)} sequences outside the evaluation subset, e.g. "
                         f"{foreign[:3]}: the split must be computed per sample (subjects, views), not drawn")
    correct = {str(s) for s, hit in zip(decided.sample_ids, decided.predictions == decided.labels) if hit}
    decided_ids = set(decided.sample_ids.tolist())

    def share(part: int, whole: int) -> float | None:
        return 100.0 * part / whole if whole else None

    return {
        "method": name,
        "sequences": len(known),
        "decided": len(decided_ids),
        "coverage": share(len(decided_ids), len(known)),
        "top1_all": share(len(correct), len(known)),
        "top1_decided": share(len(correct), len(decided_ids)),
        "kept_sequences": len(kept),
        "coverage_kept": share(len(decided_ids & kept), len(kept)),
        "top1_kept": share(len(correct & kept), len(kept)),
    }


def uniform_scores(config: PartialConfig, base: Path, name: str, group: str,
                   class_names: tuple[str, ...]) -> Scores:
    """Uniform scores on the evaluation samples of a group dataset: which sequences a method
    decides depends only on which datasets hold them (and their masks), never on the scores."""
    with open_dataset(dataset_path(config, base, name, group)) as dataset:
        rows = dataset.split_indices(config.split, config.eval_subset)
        ids, labels = dataset.sample_ids[rows], dataset.labels[rows]
    uniform = np.full((len(ids), len(class_names)), 1.0 / len(class_names), np.float32)
    return Scores(ids, labels, uniform, class_names, group)


def run(config: PartialConfig, *, base: Path = Path("."), show_progress: bool = True,
        coverage_only: bool = False) -> dict[str, Any]:
    """The whole protocol; writes report.json and report.md under ``out_dir`` and returns the report.

    coverage_only: build, but train nothing; report coverage alone (``report_coverage.json|md``)."""
    if coverage_only:
        config = replace(config, search=replace(config.search, enabled=False))
    out = _out(config, base)
    out.mkdir(parents=True, exist_ok=True)
    report: dict[str, Any] = {"title": config.title, "config": to_dict(config)}
    if config.corrupt is not None:
        spec = config.corrupt
        resolved = CorruptConfig(str(base / spec.source), str(base / spec.patterns), str(base / spec.output),
                                 dict(spec.joint_map), spec.seed)
        done = summary_path(resolved.output)
        # The corruption is a function of its config: a copy made with the same config is kept.
        if done.exists() and Path(resolved.output).exists() and json.loads(done.read_text())["config"] == to_dict(resolved):
            summary = json.loads(done.read_text())
        else:
            summary = corrupt(resolved, show_progress=show_progress)
        report["corrupt"] = {"missing_percent_per_joint": summary["missing_percent_per_joint"],
                             "bank_size": summary["bank_size"]}
    ids, labels, class_names = universe(config, base)
    report["builds"], report["methods"] = {}, {}
    networks: dict[str, dict[str, dict[str, Path]]] = {}
    for name, method in config.methods.items():
        if method.networks_from is not None:
            continue
        stale = _out(config, base) / "runs" / name
        if stale.exists() and not all(dataset_path(config, base, name, g).exists() for g in config.groups):
            raise ValueError(f"{stale} holds runs but their datasets are gone; remove the folder to train anew")
        report["builds"][name] = build_method(config, base, name, show_progress=show_progress)
        if not report["builds"][name]["reused"] and stale.exists():
            raise ValueError(f"method '{name}': its datasets were rebuilt (the preprocessing changed) but {stale} holds "
                             "runs trained on the previous ones; remove that folder (or use another out_dir) and rerun")
        if not coverage_only:
            networks[name] = {group: {stream: train_network(config, base, name, group, stream)
                                      for stream in config.streams} for group in config.groups}
    decisions: dict[str, Scores] = {}
    for name in config.methods:
        scores = {group: uniform_scores(config, base, name, group, class_names) if coverage_only
                  else group_scores(config, base, name, group, networks[owner(config, name)][group])
                  for group in config.groups}
        decisions[name], report["methods"][name] = decide(config, base, name, scores, ids, labels)
        # Each network's own coverage: the share of the evaluation sequences its dataset holds.
        report["methods"][name]["group_coverage"] = {
            group: 100.0 * len(set(scores[group].sample_ids.tolist()) & set(ids.tolist())) / len(ids) if len(ids) else None
            for group in config.groups}
        # ... and its own top-1 there (Table 6.6's figure: each network on the samples it holds).
        report["methods"][name]["group_top1"] = {
            group: None if coverage_only or not len(scores[group]) else
            100.0 * float(np.mean(scores[group].predictions == scores[group].labels))
            for group in config.groups}
    kept = set(decisions[config.baseline].sample_ids.tolist())
    report["rows"] = [method_row(name, decisions[name], ids, kept) for name in config.methods]
    if coverage_only:
        report["title"] += " (coverage only: nothing trained)"
        for row in report["rows"]:
            row.update(top1_all=None, top1_decided=None, top1_kept=None)
    report["baseline"] = config.baseline
    report["class_names"] = list(class_names)
    if not coverage_only:
        report["recognition"] = write_recognition_configs(config, base, report["methods"], networks)
    stem = "report_coverage" if coverage_only else "report"
    with atomic_write(out / f"{stem}.json") as partial:
        partial.write_text(json.dumps(report, indent=2, default=str) + "\n")
    with atomic_write(out / f"{stem}.md") as partial:
        partial.write_text("\n".join(report_markdown(report)) + "\n")
    return report


# ----------------------------------------------------------------------------------------------
# Writing


def report_markdown(report: dict[str, Any], *, heading_level: int = 2) -> list[str]:
    """The coverage/accuracy table as Markdown lines."""
    h = "#" * heading_level
    rows = report["rows"]
    total, kept = rows[0]["sequences"], rows[0]["kept_sequences"]
    lines = [
        f"{h} {report['title']}", "",
        f"{total} evaluation sequences; the {report['baseline']} rule decides {kept} of them (the kept subset). "
        "Coverage = sequences decided; top-1 over all sequences counts an undecided one as wrong.", "",
        "| Method | fusion | coverage % | top-1 all % | top-1 decided % | coverage kept % | top-1 kept % | decided |",
        "|---|---|---:|---:|---:|---:|---:|---:|",
    ]
    for row in rows:
        detail = report["methods"][row["method"]]
        fused = detail["fusion"] + (" (weights tuned here)" if detail.get("searched") else "")
        lines.append(
            f"| {row['method']} | {fused} | {percent_text(row['coverage'])} | {percent_text(row['top1_all'])} | "
            f"{percent_text(row['top1_decided'])} | {percent_text(row['coverage_kept'])} | {percent_text(row['top1_kept'])} | "
            f"{row['decided']} / {row['sequences']} |"
        )
    lines.append("")
    groups = list(report["methods"][rows[0]["method"]]["group_coverage"])

    def per_network(title: str, key: str) -> list[str]:
        table = [title, "", "| Method | " + " | ".join(groups) + " |", "|---|" + "---:|" * len(groups)]
        for row in rows:
            values = report["methods"][row["method"]][key]
            table.append(f"| {row['method']} | " + " | ".join(percent_text(values[g]) for g in groups) + " |")
        return table + [""]

    lines += per_network("Coverage of each network (evaluation sequences its group dataset holds), %:", "group_coverage")
    if any(value is not None for row in rows for value in report["methods"][row["method"]].get("group_top1", {}).values()):
        lines += per_network("Top-1 of each network on the evaluation sequences its group dataset holds, %:", "group_top1")
    if "corrupt" in report:
        worst = sorted(report["corrupt"]["missing_percent_per_joint"].items(), key=lambda item: -item[1]["output"])[:5]
        text = ", ".join(f"{name} {rates['output']:.1f} % (pattern {rates['from']} {rates['patterns']:.1f} %)"
                         for name, rates in worst)
        lines += [f"Joints removed with the missing patterns of another dataset; most removed: {text}.", ""]
    return lines


def load_config(path: str | Path, overrides: Sequence[str] = ()) -> PartialConfig:
    return load_yaml(PartialConfig, path, parse_overrides(overrides) or None)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m experiments.partial", description=__doc__.splitlines()[0])
    parser.add_argument("config", type=Path, help="protocol config YAML (experiments/configs/partial_*.yaml)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a config value, e.g. --set train_set.epochs=1 (repeatable)")
    parser.add_argument("--coverage-only", action="store_true",
                        help="build and report coverage only, training nothing (report_coverage.md)")
    args = parser.parse_args(argv)
    try:
        config = load_config(args.config, args.set)
        report = run(config, coverage_only=args.coverage_only)
    except (ConfigError, ValueError, OSError, TrainingError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    print("\n".join(report_markdown(report)))
    stem = "report_coverage" if args.coverage_only else "report"
    print(f"wrote {Path(config.out_dir) / f'{stem}.md'} and {Path(config.out_dir) / f'{stem}.json'}")
    for name, written in report.get("recognition", {}).items():
        print(f"live recognition of {name}: {written}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
