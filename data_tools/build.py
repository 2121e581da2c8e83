"""Build training datasets, one per joint group, from a raw dataset or a reader source.

``python -m data_tools.build CONFIG.yaml [--set key=value ...]`` (or :func:`build_datasets` /
:func:`build_from_yaml` from Python). The YAML describes::

    source:                    # a jaxshift dataset file (format: dataset, the default) ...
      path: data/synthetic/hrc_wholebody.h5
    # source: {format: nw_ucla, path: ../shared/data/nw_ucla/all_sqe, options: {...}}  ... or a reader
    output: data/hrc_{group}.h5   # {group} is replaced by each group name
    groups: [wholebody, body, hands, left_hand, right_hand]
    preprocess: {num_frames: 32, min_complete_frames: 3, normalize: body_frame}
    # project: {intrinsics: [319.5, 239.5, 525.0, 525.0], y_up: true}  # 3D source -> 2D pixels (channels xy)
    splits:
      subjects: {kind: leave_subjects_out}
    exclude_classes: []        # e.g. [A051, ..., A060] for the 50 single-person NTU classes

Every output sample has ``num_frames`` frames, is complete and in the body frame (see
jaxshift.preprocess). Sequences that cannot be used are dropped and counted per group and
reason; bad source files (any file a reader cannot read, for whatever reason) are skipped and listed,
and the good ones are still written. The summary at the end lists both.

Exit status of ``python -m data_tools.build``: 0 every source file was read (dropped sequences and
files left out on purpose do not count); 3 the datasets were written without the bad files the summary
lists; 2 the build could not start, or nothing was written because (``--strict``) some file was bad or
every file was.
"""

from __future__ import annotations

import argparse
import inspect
import json
import re
import sys
from collections import Counter
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from jaxshift.preprocess import (
    InvalidSequence,
    PreprocessConfig,
    PreprocessError,
    group_layout,
    preprocess,
    project_to_image,
    reference_joints,
    select_group,
)
from data_tools.splits import SplitConfig, apply_split, single_person_classes, summarize
from data_tools.readers.common import shown, unexpected_failure
from jaxshift.config import ConfigError, load_yaml, parse_overrides, to_dict
from jaxshift.dataset import META_FIELDS, DatasetError, DatasetInfo, Sequence, open_dataset, write_dataset
from jaxshift.progress import Progress
from jaxshift.skeleton import get_layout

EXIT_OK = 0
EXIT_ERROR = 2
EXIT_PARTIAL = 3

# Messages of PreprocessError start "sample 'id': frame N: "; without that prefix they count as one reason.
_SAMPLE_PREFIX = re.compile(r"^sample '.*?': (frame \d+: )?")


class BuildError(ValueError):
    """A build that cannot start or finish; the message names the config field or file."""


@dataclass(frozen=True)
class SourceConfig:
    """Where the raw sequences come from.

    format: ``dataset`` for a jaxshift dataset file, else a name in ``data_tools.readers.READERS``.
    options: keyword arguments of that reader.
    """

    path: str
    format: str = "dataset"
    options: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class ProjectConfig:
    """Turn a 3D source into 2D keypoints before preprocessing: the pixels a pinhole camera at the
    source's camera would see (``jaxshift.preprocess.project_to_image``); the datasets get channels ``xy``.

    intrinsics: (cx, cy, fx, fy) in pixels of that camera. y_up: the source's y axis points up (Kinect
    camera space), so it is flipped into image rows, which grow downwards.
    """

    intrinsics: tuple[float, ...] = (319.5, 239.5, 525.0, 525.0)
    y_up: bool = True

    def __post_init__(self) -> None:
        if len(self.intrinsics) != 4:
            raise ValueError(f"project.intrinsics: expected (cx, cy, fx, fy), got {len(self.intrinsics)} values")
        if not all(np.isfinite(self.intrinsics)) or self.intrinsics[2] <= 0 or self.intrinsics[3] <= 0:
            raise ValueError(f"project.intrinsics: expected finite values with fx, fy > 0, got {list(self.intrinsics)}")


@dataclass(frozen=True)
class BuildConfig:
    """A build: one source, one output file per joint group.

    output: path of the output; ``{group}`` is replaced by the group name (required for > 1 group).
    groups: joint groups of the source layout (its own name = all joints), e.g. wholebody, body.
    splits: split name -> how to compute it from the samples' subject / camera / setup.
    exclude_classes: classes removed before anything else, by name or NTU action id (``A051``);
        the remaining labels are renumbered in order.
    raw: convert without preprocessing (``preprocess`` is ignored): the group's joints as read,
        variable T and missing joints kept, e.g. to run data_tools.stats on a reader source.
    keep_source_splits: also store the splits a source defines itself (e.g. PYSKL pickles).
    limit: read at most this many source sequences (quick trials).
    project: project a 3D source to 2D pixels first (``ProjectConfig``); None keeps the source's channels.
    """

    source: SourceConfig
    output: str
    groups: tuple[str, ...] = ("wholebody",)
    preprocess: PreprocessConfig = field(default_factory=PreprocessConfig)
    splits: dict[str, SplitConfig] = field(default_factory=dict)
    exclude_classes: tuple[str, ...] = ()
    keep_source_splits: bool = True
    raw: bool = False
    limit: int | None = None
    project: ProjectConfig | None = None

    def __post_init__(self) -> None:
        if not self.groups:
            raise ValueError("groups: give at least one joint group")
        if len(set(self.groups)) != len(self.groups):
            raise ValueError(f"groups: {list(self.groups)} names a group twice")
        if len(self.groups) > 1 and "{group}" not in self.output:
            raise ValueError(f"output '{self.output}' must contain {{group}} when building {len(self.groups)} groups")
        if self.limit is not None and self.limit < 1:
            raise ValueError(f"limit must be >= 1, got {self.limit}")

    def output_path(self, group: str) -> Path:
        return Path(self.output.replace("{group}", group))


@dataclass
class GroupResult:
    """What one group's build produced."""

    group: str
    layout: str
    path: Path
    kept: int = 0
    dropped: Counter = field(default_factory=Counter)
    split_counts: dict[str, dict[str, int]] = field(default_factory=dict)


@dataclass
class BuildResult:
    """The outcome of :func:`build_datasets`.

    read: sequences the source delivered; excluded: those removed by ``exclude_classes``.
    failures: (file, message) of bad source files skipped; skipped: (file, reason) left out on purpose.
    written: False when nothing was written, for the reason ``not_written``: a strict build found bad
    files, or every sequence the source delivered was bad.
    """

    groups: dict[str, GroupResult]
    read: int = 0
    excluded: int = 0
    failures: list[tuple[str, str]] = field(default_factory=list)
    skipped: list[tuple[str, str]] = field(default_factory=list)
    written: bool = True
    not_written: str = ""

    @property
    def exit_status(self) -> int:
        """EXIT_OK, EXIT_PARTIAL (written without bad files) or EXIT_ERROR (strict: nothing written)."""
        if not self.written:
            return EXIT_ERROR
        return EXIT_PARTIAL if self.failures else EXIT_OK

    def to_dict(self) -> dict:
        """The result as JSON-ready data (``--summary-json``)."""
        return {
            "written": self.written,
            "exit_status": self.exit_status,
            "read": self.read,
            "excluded": self.excluded,
            "groups": {
                name: {
                    "layout": group.layout,
                    "path": str(group.path),
                    "kept": group.kept,
                    "dropped": dict(group.dropped.most_common()),
                    "splits": group.split_counts,
                }
                for name, group in self.groups.items()
            },
            "bad_files": [{"file": path, "error": message} for path, message in self.failures],
            "left_out": [{"file": path, "reason": reason} for path, reason in self.skipped],
        }

    def summary(self, *, max_listed: int = 20) -> str:
        lines = [f"read {self.read} sequences" + (f", {self.excluded} removed by exclude_classes" if self.excluded else "")]
        for result in self.groups.values():
            dropped = sum(result.dropped.values())
            target = f"-> {result.path}" if self.written else f"(not written: {result.path})"
            lines.append(f"  {result.group:<11} {result.kept:>6} kept  {dropped:>6} dropped  {target}")
            for reason, count in result.dropped.most_common():
                lines.append(f"      dropped {count:>6}: {reason}")
            for split, counts in result.split_counts.items():
                parts = ", ".join(f"{subset or 'unused'} {count}" for subset, count in sorted(counts.items()))
                lines.append(f"      split {split}: {parts}")
        if not self.written:
            lines.append(f"bad files: {len(self.failures)}; {self.not_written}: nothing written (existing outputs left as they were)")
        elif self.failures:
            lines.append(f"bad files skipped: {len(self.failures)}; the datasets were written without them "
                         f"(exit status {EXIT_PARTIAL}; --strict writes nothing instead)")
        else:
            lines.append("bad files skipped: 0")
        for path, message in self.failures[:max_listed]:
            lines.append(f"  {message}" if path in message else f"  {path}: {message}")
        if len(self.failures) > max_listed:
            lines.append(f"  ... and {len(self.failures) - max_listed} more")
        if self.skipped:
            reasons = Counter(reason for _, reason in self.skipped)
            lines.append(f"files left out on purpose: {len(self.skipped)}")
            for reason, count in reasons.most_common():
                lines.append(f"  {count:>6}: {reason}")
        return "\n".join(lines)


@dataclass
class _Source:
    info: DatasetInfo
    sequences: Iterator[Sequence]
    total: int | None
    failures: list[tuple[str, str]]
    skipped: list[tuple[str, str]]
    splits: dict[str, dict[str, str]]


def _open_source(config: SourceConfig) -> _Source:
    if config.format == "dataset":
        if config.options:
            raise BuildError(f"source.options: a dataset source takes no options, got {sorted(config.options)}")
        dataset = open_dataset(config.path)

        def stream() -> Iterator[Sequence]:
            with dataset:
                yield from dataset

        return _Source(dataset.info, stream(), len(dataset), [], [], dict(_stored_splits(dataset)))
    try:
        from data_tools.readers import get_reader
        from data_tools.readers.common import OptionError, refuse_retired
    except ImportError as error:  # the readers package is a sibling module; say so instead of a traceback
        raise BuildError(f"source.format '{config.format}': data_tools.readers cannot be imported ({error})") from None
    try:
        reader = get_reader(config.format)
    except KeyError as error:
        raise BuildError(f"source.format: {error.args[0]}; or 'dataset' for a jaxshift dataset file") from None
    function = reader.resolve() if hasattr(reader, "resolve") else reader
    try:
        refuse_retired(function, config.options)  # before the signature check: say the new spelling
        inspect.signature(function).bind(config.path, **config.options)
    except OptionError as error:
        raise _option_error(error, config.format) from None
    except TypeError as error:
        accepted = [
            name for name, parameter in list(inspect.signature(function).parameters.items())[1:]
            if parameter.kind in (parameter.KEYWORD_ONLY, parameter.POSITIONAL_OR_KEYWORD)
        ]
        raise BuildError(
            f"source.options: {error} for reader '{config.format}'; it accepts: {', '.join(accepted) or 'no options'}"
        ) from None
    try:
        source = reader(config.path, **config.options)
    except OptionError as error:
        raise _option_error(error, config.format) from None
    return _Source(
        source.info,
        iter(source.sequences),
        None,
        source.failures,
        getattr(source, "skipped", []),
        dict(getattr(source, "splits", {}) or {}),
    )


def _option_error(error: Any, reader: str) -> BuildError:
    """A reader's OptionError as the config field it came from (``source.options.depth.intrinsics``)."""
    return BuildError(f"source.options.{error.name}: got {shown(error.value, 80)}; expected {error.expected} (reader '{reader}')")


def _stored_splits(dataset: Any) -> Iterator[tuple[str, dict[str, str]]]:
    for name, values in dataset.splits.items():
        yield name, dict(zip(dataset.sample_ids.tolist(), values.tolist()))


def build_datasets(
    config: BuildConfig, *, strict: bool = False, show_progress: bool = True, stream: Any = None
) -> BuildResult:
    """Run the build ``config`` describes and write one dataset per group; returns what happened.

    Raises BuildError (or the reader's / schema's error) when the build cannot start; sequences
    that cannot be used never raise, they are counted in the result, and a source file that cannot be
    read (whatever the exception) is listed in ``failures``. strict: with any failure, write nothing
    (``written`` False) after reading everything, so the summary lists every bad file. A source of which
    every sequence was bad writes nothing either (an empty dataset would pass for a build that worked).
    """
    source = _open_source(config.source)
    layout = get_layout(source.info.layout)
    targets = {}
    for group in config.groups:
        try:
            targets[group] = group_layout(layout, group)
        except KeyError as error:
            raise BuildError(f"groups: {error.args[0]}") from None
    channels = source.info.channels
    if config.project is not None:
        if channels != "xyz":
            raise BuildError(f"project: the source holds channels '{channels}'; only 3D joints (xyz) can be projected")
        channels = "xy"
    if not config.raw:
        try:
            reference_joints(layout, config.preprocess.normalize, channels)
        except PreprocessError as error:
            raise BuildError(f"preprocess.normalize: {error}") from None
    class_names = source.info.class_names
    relabel: dict[int, int] | None = None
    if config.exclude_classes:
        try:
            kept_labels = single_person_classes(class_names, config.exclude_classes)
        except ValueError as error:
            raise BuildError(f"exclude_classes: {error}") from None
        relabel = {old: new for new, old in enumerate(kept_labels)}
        class_names = tuple(class_names[old] for old in kept_labels)

    result = BuildResult(
        groups={
            group: GroupResult(group, targets[group].name, config.output_path(group)) for group in config.groups
        },
        failures=source.failures,
        skipped=source.skipped,
    )
    samples: dict[str, list[Sequence]] = {group: [] for group in config.groups}
    usable = 0  # sequences that reached the groups, dropped or not
    total = source.total if config.limit is None or source.total is None else min(source.total, config.limit)
    with Progress(total, "build", unit="seq", stream=stream, enabled=show_progress) as bar:
        for sequence in source.sequences:
            if config.limit is not None and result.read >= config.limit:
                break
            result.read += 1
            problem = _shape_problem(sequence, source.info, layout)
            if problem:
                result.failures.append((sequence.source_file or sequence.sample_id, problem))
                bar.update(1, bad_files=len(source.failures))
                continue
            if relabel is not None:
                if sequence.label not in relabel:
                    result.excluded += 1
                    bar.update(1, bad_files=len(source.failures))
                    continue
                sequence = _with_label(sequence, relabel[sequence.label])
            name = sequence.source_file or sequence.sample_id
            try:
                outcomes = {group: _group_sample(sequence, layout, group, config) for group in config.groups}
            except Exception as error:  # noqa: BLE001 - listed with its type, so a bug shows, and the rest is built
                result.failures.append((name, unexpected_failure(f"{name} (sample '{sequence.sample_id}')", error)))
                bar.update(1, bad_files=len(source.failures))
                continue
            usable += 1
            for group, outcome in outcomes.items():
                if isinstance(outcome, str):
                    result.groups[group].dropped[outcome] += 1
                else:
                    samples[group].append(outcome)
            bar.update(1, bad_files=len(source.failures))

    if result.failures and (strict or usable == 0):
        # An empty dataset from a source of bad files would look like a build that worked.
        result.written = False
        result.not_written = "--strict" if strict else "no source file could be read"
        for group, group_samples in samples.items():
            result.groups[group].kept = len(group_samples)
        return result

    for group, group_samples in samples.items():
        group_result = result.groups[group]
        group_result.kept = len(group_samples)
        splits = _splits_for(config, group_samples, source.splits)
        group_result.split_counts = {name: summarize(values) for name, values in splits.items()}
        info = DatasetInfo(
            layout=targets[group].name,
            num_persons=source.info.num_persons,
            class_names=class_names,
            source=(
                f"data_tools.build group '{group}' of {source.info.layout} from "
                f"{config.source.format} {config.source.path}; {_describe(config)}; "
                f"upstream: {source.info.source}"
            ),
            preprocess=None if config.raw else to_dict(config.preprocess),
            channels=channels,
        )
        write_dataset(group_result.path, group_samples, info, {name: list(values) for name, values in splits.items()})
    return result


def _group_sample(sequence: Sequence, layout: Any, group: str, config: BuildConfig) -> Sequence | str:
    """The sample of ``group`` made from ``sequence``, or the reason it is dropped."""
    try:
        if config.project is not None:
            sequence = project_to_image(sequence, config.project.intrinsics, y_up=config.project.y_up)
        if config.raw:
            return select_group(sequence, layout, group)
        return preprocess(sequence, layout, group, config.preprocess)
    except InvalidSequence as error:
        return error.reason
    except PreprocessError as error:
        return _SAMPLE_PREFIX.sub("", str(error))


def _shape_problem(sequence: Sequence, info: DatasetInfo, layout: Any) -> str:
    """Why ``sequence`` does not fit the source's declared layout, persons and classes ("" if it does)."""
    _, persons, joints, _ = sequence.joints.shape
    where = f"sample '{sequence.sample_id}'"
    if joints != layout.num_joints or persons != info.num_persons:
        return (
            f"{where}: has M={persons}, V={joints}; the source declares M={info.num_persons}, "
            f"V={layout.num_joints} (layout '{layout.name}')"
        )
    if not -1 <= sequence.label < len(info.class_names):
        return f"{where}: label {sequence.label} outside 0..{len(info.class_names) - 1}"
    if sequence.channels != info.channels:
        return f"{where}: holds channels '{sequence.channels}'; the source declares '{info.channels}'"
    return ""


def _describe(build_config: BuildConfig) -> str:
    projected = ""
    if build_config.project is not None:
        projected = f"projected to 2D (pinhole {list(build_config.project.intrinsics)}, y_up={build_config.project.y_up}); "
    if build_config.raw:
        return projected + "raw (no preprocessing)"
    config = build_config.preprocess
    return projected + (
        f"T={config.num_frames}, min_complete_frames={config.min_complete_frames}, "
        f"normalize={config.normalize}, reference={config.reference}, resample_over={config.resample_over}"
    )


def _with_label(sequence: Sequence, label: int) -> Sequence:
    return replace(sequence, label=label)


def _splits_for(
    config: BuildConfig, samples: list[Sequence], source_splits: dict[str, dict[str, str]]
) -> dict[str, np.ndarray]:
    meta = {name: np.array([getattr(s, name) for s in samples], dtype=np.int64) for name in META_FIELDS}
    splits: dict[str, np.ndarray] = {}
    if config.keep_source_splits:
        for name, assignment in source_splits.items():
            splits[name] = np.array([assignment.get(s.sample_id, "") for s in samples], dtype=str)
    for name, split in config.splits.items():
        splits[name] = apply_split(split, meta)
    return splits


CONFIG_DIR = Path(__file__).resolve().parent / "configs"


def shipped_config(name: str) -> Path:
    """The path of a config shipped in data_tools/configs, e.g. ``shipped_config("hrc_groups")``."""
    path = CONFIG_DIR / (name if name.endswith(".yaml") else f"{name}.yaml")
    if not path.exists():
        known = ", ".join(sorted(p.stem for p in CONFIG_DIR.glob("*.yaml") if not p.stem.startswith("synth_")))
        raise BuildError(f"no shipped build config '{name}'; known: {known}")
    return path


def load_config(path: str | Path, overrides: list[str] | None = None) -> BuildConfig:
    """Load and validate a build config; ``overrides`` are ``key=value`` strings (``--set``)."""
    return load_yaml(BuildConfig, path, parse_overrides(overrides or []) or None)


def build_from_yaml(
    path: str | Path, overrides: list[str] | None = None, *, strict: bool = False, show_progress: bool = True
) -> BuildResult:
    """``python -m data_tools.build`` as a function (used by experiments.reproduce)."""
    return build_datasets(load_config(path, overrides), strict=strict, show_progress=show_progress)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m data_tools.build",
        description="Build fixed-length, complete, body-frame datasets (one per joint group) from a raw "
        "jaxshift dataset or a reader source, as a YAML config describes (see docs/data.md).",
        epilog=f"exit status: {EXIT_OK} every source file was read; {EXIT_PARTIAL} written, but the bad files "
        f"the summary lists were skipped; {EXIT_ERROR} the build could not start, or nothing was written "
        "because --strict found a bad file or every file was bad. Sequences dropped by preprocessing and files left out on purpose (e.g. an NTU "
        "missing-skeleton list) do not count as bad.",
    )
    parser.add_argument("config", help="build config YAML, e.g. data_tools/configs/hrc_groups.yaml")
    parser.add_argument(
        "--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
        help="override a config value, e.g. --set source.path=../shared/data/nw_ucla/all_sqe (repeatable)",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.add_argument(
        "--strict", action="store_true",
        help=f"fail on any bad source file: read everything, list every bad file, write nothing, exit {EXIT_ERROR}",
    )
    parser.add_argument("--summary-json", metavar="PATH", help="also write the summary as JSON to PATH")
    args = parser.parse_args(argv)
    try:
        result = build_from_yaml(args.config, args.overrides, strict=args.strict, show_progress=not args.quiet)
    except (ConfigError, BuildError, DatasetError) as error:
        print(f"error: {error}", file=sys.stderr)
        return EXIT_ERROR
    except ValueError as error:  # a reader's ReadError for the source as a whole (e.g. no such folder)
        print(f"error: {error}", file=sys.stderr)
        return EXIT_ERROR
    print(result.summary())
    if args.summary_json:
        summary_path = Path(args.summary_json)
        summary_path.parent.mkdir(parents=True, exist_ok=True)
        summary_path.write_text(json.dumps(result.to_dict(), indent=2) + "\n")
        print(f"wrote {summary_path}")
    if not result.written:
        print(f"error: {result.not_written}: {len(result.failures)} bad source files (listed above); nothing written", file=sys.stderr)
    return result.exit_status


if __name__ == "__main__":
    sys.exit(main())
