"""Remove joints from a dataset in the missing patterns of another: ``python -m data_tools.corrupt CONFIG.yaml``.

A clean dataset (e.g. NW-UCLA, whose Kinect tracks every joint) says nothing about how a method
copes with the losses of a real work cell. This tool gives it realistic losses: the missing
patterns of a reference dataset (e.g. the built-in HRC world), applied with a seeded generator.

Each sequence of ``source`` (each present person) draws one sequence of ``patterns`` (its person
0's mask), chosen by ``(seed, sample id)`` alone, so a sequence is corrupted the same way whatever
else the file holds. The pattern is stretched over the sequence's frames (nearest frame) and its
joints are mapped by name (``joint_map`` names the target joints whose names differ); a target
joint becomes missing where its mapped joint is missing in the pattern. Temporal runs, whole lost
skeletons and joints lost together (a hand) therefore keep their structure.

The summary (``<output stem>_corrupt.json``) holds the quality reports (:mod:`data_tools.stats`)
of the patterns, the source and the output, so the removal rates can be checked against the
patterns' per joint.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from data_tools.stats import quality_report
from jaxshift.config import ConfigError, load_yaml, parse_overrides
from jaxshift.dataset import Dataset, DatasetError, Sequence, open_dataset, write_dataset
from jaxshift.files import atomic_write
from jaxshift.progress import Progress
from jaxshift.skeleton import Layout, get_layout


@dataclass(frozen=True)
class CorruptConfig:
    """source: the dataset to corrupt (raw, any layout); patterns: the dataset whose missing
    patterns are applied; output: the corrupted copy. joint_map: target joint -> patterns joint
    for the target joints whose name the patterns' layout lacks. seed: the generator's seed."""

    source: str
    patterns: str
    output: str
    joint_map: dict[str, str] = field(default_factory=dict)
    seed: int = 0


def joint_mapping(target: Layout, source: Layout, joint_map: dict[str, str]) -> np.ndarray:
    """(V_target,) index into ``source`` of the joint whose pattern each target joint takes."""
    unknown = sorted(set(joint_map) - set(target.joint_names))
    if unknown:
        raise ValueError(f"joint_map: {unknown} are not joints of layout '{target.name}'")
    mapping, lacking = [], []
    for name in target.joint_names:
        partner = joint_map.get(name, name)
        if partner not in source.joint_names:
            lacking.append(name)
            continue
        mapping.append(source.index(partner))
    if lacking:
        raise ValueError(f"joint_map: layout '{source.name}' has no joint for {lacking} of layout '{target.name}'; "
                         f"map each to one of {list(source.joint_names)}")
    return np.array(mapping, np.int64)


def pattern_bank(dataset: Dataset) -> list[np.ndarray]:
    """Person 0's (T, V) observation mask of every sequence of ``dataset``."""
    bank = [sequence.mask[:, 0] for sequence in dataset]
    if not bank:
        raise DatasetError(f"{dataset.path}: no sequence to take missing patterns from")
    return bank


def stretch(pattern: np.ndarray, frames: int) -> np.ndarray:
    """pattern: (T_p, V) -> (frames, V), nearest frame of the pattern at each evenly spaced instant."""
    picks = np.rint(np.linspace(0, pattern.shape[0] - 1, frames)).astype(np.int64)
    return pattern[picks]


def draw(sample_id: str, person: int, seed: int, count: int) -> int:
    """The bank index a sequence's person draws: a function of (seed, sample id, person) alone."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, zlib.crc32(sample_id.encode("utf-8")), person]))
    return int(rng.integers(0, count))


def corrupt_sequence(sequence: Sequence, bank: list[np.ndarray], mapping: np.ndarray, seed: int) -> Sequence:
    """``sequence`` with every present person's joints removed where its drawn pattern misses them."""
    mask = sequence.mask.copy()
    for person in np.flatnonzero(sequence.mask.any(axis=(0, 2))):
        pattern = bank[draw(sequence.sample_id, int(person), seed, len(bank))]
        mask[:, person] &= stretch(pattern, sequence.num_frames)[:, mapping]
    joints = np.where(mask[..., None], sequence.joints, np.float32(np.nan)).astype(np.float32)
    return dataclasses.replace(sequence, joints=joints, mask=mask)


def corrupt(config: CorruptConfig, *, show_progress: bool = True) -> dict:
    """Write the corrupted copy and its summary; returns the summary."""
    output = Path(config.output)
    with open_dataset(config.patterns) as patterns, open_dataset(config.source) as source:
        mapping = joint_mapping(get_layout(source.info.layout), get_layout(patterns.info.layout), config.joint_map)
        bank = pattern_bank(patterns)
        corrupted = []
        with Progress(len(source), "corrupt", unit="seq", enabled=show_progress) as bar:
            for sequence in source:
                corrupted.append(corrupt_sequence(sequence, bank, mapping, config.seed))
                bar.update(1)
        info = dataclasses.replace(
            source.info, source=f"data_tools.corrupt of {config.source} with the missing patterns of "
                                f"{config.patterns} (seed {config.seed}); upstream: {source.info.source}")
        splits = {name: list(values) for name, values in source.splits.items()}
    write_dataset(output, corrupted, info, splits)
    source_layout = get_layout(info.layout).name
    reports = {
        "patterns": quality_report(config.patterns, groups=[patterns.info.layout]).to_dict(),
        "source": quality_report(config.source, groups=[source_layout]).to_dict(),
        "output": quality_report(output, groups=[source_layout]).to_dict(),
    }
    names = get_layout(patterns.info.layout).joint_names
    pattern_rates = {row["joint"]: row["missing_percent"]
                     for row in reports["patterns"]["groups"][patterns.info.layout]["missing_joints"]}
    output_rates = {row["joint"]: row["missing_percent"] for row in reports["output"]["groups"][source_layout]["missing_joints"]}
    summary = {
        "config": dataclasses.asdict(config),
        "num_sequences": len(corrupted),
        "bank_size": len(bank),
        "missing_percent_per_joint": {
            name: {"from": names[index], "patterns": pattern_rates[names[index]], "output": output_rates[name]}
            for name, index in zip(get_layout(source_layout).joint_names, mapping.tolist())
        },
        "quality": reports,
    }
    with atomic_write(summary_path(output)) as partial:
        partial.write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def summary_path(output: str | Path) -> Path:
    output = Path(output)
    return output.with_name(f"{output.stem}_corrupt.json")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m data_tools.corrupt", description=__doc__.splitlines()[0])
    parser.add_argument("config", type=Path, help="corrupt config YAML (source, patterns, output, joint_map, seed)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a config value")
    args = parser.parse_args(argv)
    try:
        config = load_yaml(CorruptConfig, args.config, parse_overrides(args.set) or None)
        summary = corrupt(config)
    except (ConfigError, ValueError, OSError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    for name, rates in summary["missing_percent_per_joint"].items():
        print(f"{name:>16} <- {rates['from']:<20} patterns {rates['patterns']:6.2f} %  output {rates['output']:6.2f} %")
    print(f"wrote {config.output} and {summary_path(config.output)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
