"""Data quality report of a dataset (thesis Tables 6.1, 6.2, 6.4), per joint group.

``python -m data_tools.stats DATASET [--split NAME] [--out DIR]`` prints a table and writes
``<stem>_quality.json`` and ``<stem>_quality.md``; :func:`quality_report` returns the same numbers.

Definitions (thesis Section 6.3; a *skeleton* is one person detected in one frame, i.e. with at
least one joint of the layout observed; a frame is *complete* for a group when every joint of the
group is observed for every person the sample keeps, as in jaxshift.preprocess: person 0, and
another person only when complete in at least ``min_person_share`` of person 0's complete frames):

MSPS   mean skeletons per sample: skeletons in the dataset / samples (group independent).
MZJ    mean zero joints, %: over all skeletons of the dataset, the share of the group's joints that
       are missing (undetected), i.e. 100 * missing group joints / (skeletons * group size).
MFSF   mean full skeleton frames, %: the mean over samples of 100 * complete frames / frames.
valid  sequences with at least ``min_complete_frames`` (default 3) complete frames, per subset of
       ``split`` (Table 6.4's training / validation) and in total.
missing joints: per joint of the group, % of skeletons where it is missing, most missing first.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

import h5py
import numpy as np

from jaxshift.preprocess import complete_frames, group_indices, main_persons
from jaxshift.dataset import Dataset, DatasetError, open_dataset
from jaxshift.progress import Progress
from jaxshift.skeleton import JOINT_GROUPS, Layout, get_layout

# Rows of the mask read at once: large sets stream in blocks instead of one read per sample.
_BLOCK_ROWS = 1 << 20


@dataclass(frozen=True)
class GroupQuality:
    """Quality figures of one joint group; percentages are 0-100."""

    group: str
    num_joints: int
    mzj: float
    mfsf: float
    valid: dict[str, int]
    missing_joints: tuple[tuple[str, float], ...]


@dataclass(frozen=True)
class QualityReport:
    """valid[subset] per group uses the subsets of ``split`` ("unused" for samples it leaves out)
    plus "total" (all samples)."""

    path: str
    layout: str
    num_sequences: int
    msps: float
    min_complete_frames: int
    split: str | None
    groups: dict[str, GroupQuality]

    def to_dict(self) -> dict:
        data = asdict(self)
        for group in data["groups"].values():
            group["missing_joints"] = [{"joint": name, "missing_percent": rate} for name, rate in group["missing_joints"]]
        return data

    def subsets(self) -> list[str]:
        names: list[str] = []
        for quality in self.groups.values():
            names.extend(name for name in quality.valid if name not in names)
        return [name for name in names if name != "total"] + ["total"]

    def _rows(self, listed: int) -> tuple[list[str], list[list[str]]]:
        subsets = self.subsets()
        header = ["group", "joints", "MZJ %", "MFSF %"] + [f"valid {name}" for name in subsets] + ["most often missing"]
        rows = []
        for quality in self.groups.values():
            missing = ", ".join(f"{name} {_percent(rate)}%" for name, rate in quality.missing_joints[:listed] if rate > 0)
            rows.append(
                [quality.group, str(quality.num_joints), _percent(quality.mzj), _percent(quality.mfsf)]
                + [str(quality.valid.get(name, 0)) for name in subsets]
                + [missing or "-"]
            )
        return header, rows

    def title(self) -> str:
        split = f", valid counts by split '{self.split}'" if self.split else ""
        return (
            f"{self.path}: layout {self.layout}, {self.num_sequences} sequences, MSPS {self.msps:.2f}; "
            f"valid = at least {self.min_complete_frames} complete frames{split}"
        )

    def format_table(self, listed: int = 3) -> str:
        header, rows = self._rows(listed)
        widths = [max(len(row[i]) for row in [header] + rows) for i in range(len(header))]
        lines = [self.title()]
        for row in [header] + rows:
            lines.append("  ".join(cell.ljust(width) for cell, width in zip(row, widths)).rstrip())
        return "\n".join(lines)

    def to_markdown(self, listed: int = 10) -> str:
        header, rows = self._rows(3)
        lines = [f"# Data quality: {Path(self.path).name}", "", self.title(), ""]
        lines.append("| " + " | ".join(header) + " |")
        lines.append("|" + "|".join("---" for _ in header) + "|")
        lines.extend("| " + " | ".join(row) + " |" for row in rows)
        lines += ["", "## Most often missing joints (% of skeletons)", ""]
        for quality in self.groups.values():
            missing = ", ".join(f"{name} {_percent(rate)}" for name, rate in quality.missing_joints[:listed] if rate > 0)
            lines.append(f"- **{quality.group}**: {missing or 'none missing'}")
        return "\n".join(lines) + "\n"


def _percent(value: float) -> str:
    """Two decimals, but rare events (a few missing joints in a large set) stay visible."""
    return f"{value:.2f}" if value == 0 or value >= 0.01 else f"{value:.1e}"


def report_groups(layout: Layout) -> list[str]:
    """The groups a report covers by default: the thesis groups the layout has, else its own
    joints and its named groups."""
    names = [name for name in JOINT_GROUPS if name == layout.name or name in layout.groups]
    if layout.name not in names:
        names.insert(0, layout.name)
    names += [name for name in layout.groups if name not in names]
    return names


def quality_report(
    dataset: str | Path | Dataset,
    *,
    split: str | None = None,
    groups: list[str] | tuple[str, ...] | None = None,
    min_complete_frames: int = 3,
    min_person_share: float = 0.5,
    show_progress: bool = False,
) -> QualityReport:
    """The quality figures of ``dataset`` (a path or an open Dataset); see the module docstring.

    Example: ``quality_report("data/synthetic/hrc_wholebody.h5", split="subjects")
    .groups["left_hand"].valid["total"]``.
    """
    opened = open_dataset(dataset) if not isinstance(dataset, Dataset) else dataset
    try:
        return _report(opened, split, groups, min_complete_frames, min_person_share, show_progress)
    finally:
        if opened is not dataset:
            opened.close()


def _report(
    dataset: Dataset,
    split: str | None,
    groups: list[str] | tuple[str, ...] | None,
    min_frames: int,
    min_person_share: float,
    show_progress: bool,
) -> QualityReport:
    layout = get_layout(dataset.info.layout)
    names = list(groups) if groups else report_groups(layout)
    indices = {}
    for name in names:
        try:
            indices[name] = list(group_indices(layout, name))
        except KeyError as error:
            raise DatasetError(f"{dataset.path}: {error.args[0]}") from None
    if split is not None and split not in dataset.splits:
        known = ", ".join(sorted(dataset.splits)) or "none"
        raise DatasetError(f"{dataset.path}: no split '{split}'; the file has: {known}")
    subsets = dataset.splits[split] if split is not None else None
    count = len(dataset)
    skeletons = 0
    missing = {name: np.zeros(len(index), dtype=np.int64) for name, index in indices.items()}
    full_share = {name: 0.0 for name in names}
    valid = {name: np.zeros(count, dtype=bool) for name in names}
    offsets = dataset.offsets
    with h5py.File(dataset.path, "r") as handle, Progress(count, "stats", unit="seq", enabled=show_progress) as bar:
        masks = handle["mask"]
        start = 0
        while start < count:
            stop = start + 1
            while stop < count and offsets[stop + 1] - offsets[start] <= _BLOCK_ROWS:
                stop += 1
            block = masks[offsets[start] : offsets[stop]]
            for sample in range(start, stop):
                mask = block[offsets[sample] - offsets[start] : offsets[sample + 1] - offsets[start]]
                detected = mask.any(axis=-1)
                skeletons += int(detected.sum())
                frames = mask.shape[0]
                for name, index in indices.items():
                    missing[name] += (~mask[:, :, index])[detected].sum(axis=0)
                    persons = main_persons(mask, index, min_person_share) if mask.shape[1] > 1 else slice(None)
                    complete = int(complete_frames(mask[:, persons], index).sum())
                    full_share[name] += complete / frames if frames else 0.0
                    valid[name][sample] = complete >= min_frames
            bar.update(stop - start)
            start = stop
    report_groups_: dict[str, GroupQuality] = {}
    for name, index in indices.items():
        per_joint = 100.0 * missing[name] / skeletons if skeletons else np.zeros(len(index))
        order = np.argsort(-per_joint, kind="stable")
        counts: dict[str, int] = {}
        if subsets is not None:
            for subset in sorted(set(subsets.tolist())):
                counts[subset or "unused"] = int(valid[name][subsets == subset].sum())
        counts["total"] = int(valid[name].sum())
        report_groups_[name] = GroupQuality(
            group=name,
            num_joints=len(index),
            mzj=float(per_joint.mean()) if skeletons else 0.0,
            mfsf=100.0 * full_share[name] / count if count else 0.0,
            valid=counts,
            missing_joints=tuple((layout.joint_names[index[i]], float(per_joint[i])) for i in order),
        )
    return QualityReport(
        path=str(dataset.path),
        layout=layout.name,
        num_sequences=count,
        msps=skeletons / count if count else 0.0,
        min_complete_frames=min_frames,
        split=split,
        groups=report_groups_,
    )


def write_report(report: QualityReport, folder: str | Path) -> tuple[Path, Path]:
    """Write ``<stem>_quality.json`` and ``<stem>_quality.md`` into ``folder``."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    stem = Path(report.path).stem
    json_path = folder / f"{stem}_quality.json"
    markdown_path = folder / f"{stem}_quality.md"
    json_path.write_text(json.dumps(report.to_dict(), indent=2) + "\n")
    markdown_path.write_text(report.to_markdown())
    return json_path, markdown_path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m data_tools.stats",
        description="Data quality report per joint group: MSPS, MZJ, MFSF, valid sequences per split, "
        "most often missing joints (thesis Tables 6.1, 6.2, 6.4).",
    )
    parser.add_argument("dataset", help="a jaxshift dataset file (.h5)")
    parser.add_argument("--split", help="count valid sequences per subset of this stored split (e.g. subjects)")
    parser.add_argument("--groups", nargs="+", help="joint groups (default: the thesis groups the layout has)")
    parser.add_argument("--min-frames", type=int, default=3, help="complete frames a valid sequence needs (default 3)")
    parser.add_argument("--out", default="results/data_quality", help="folder for the JSON and Markdown (default %(default)s)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    try:
        report = quality_report(
            args.dataset, split=args.split, groups=args.groups, min_complete_frames=args.min_frames,
            show_progress=not args.quiet,
        )
    except DatasetError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    print(report.format_table())
    json_path, markdown_path = write_report(report, args.out)
    print(f"wrote {json_path} and {markdown_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
