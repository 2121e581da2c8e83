"""Score a trained checkpoint on a dataset and write what a user reads and what fusion reads.

    python -m experiments.evaluate runs/nw_ucla_joint/best.ckpt data/nw_ucla.h5 --split xview_val --subset test
    python -m experiments.evaluate CHECKPOINT DATASET [--split S --subset X] [--out DIR] [--batch-size B]

Without --split/--subset every sample of the dataset is scored. The dataset is read in the input
stream the checkpoint was trained on (``meta["stream"]``). Writes to ``--out`` (default
``<checkpoint folder>/evaluate/<dataset>[-<split>-<subset>]``):

- ``scores.npz``: the scores file :mod:`experiments.fusion_search` reads (``scores: FILE`` sources),
  and ``scores.csv``, one row per sample;
- ``metrics.json``: top-1/top-3/top-5 (``jaxshift.evaluate.TOPK``), mean class accuracy, per-class precision/recall/F1, confusion;
- ``per_class.csv`` and ``per_class.md``: per-class support, precision, recall, F1;
- ``confusion.csv`` and ``confusion.png`` (the PNG with the plots extra; otherwise one line says why).

Exit status 2 for a bad checkpoint, dataset or split (the message says which).
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

from jaxshift import plots
from jaxshift.checkpoint import CheckpointError
from jaxshift.dataset import DatasetError
from jaxshift.evaluate import (
    TOPK,
    Metrics,
    Scores,
    ScoresError,
    compute_metrics,
    per_class_markdown,
    save_scores,
    write_metrics_json,
    write_per_class_csv,
    write_scores_csv,
)
from jaxshift.scoring import checkpoint_stream, score_checkpoint


@dataclass(frozen=True)
class EvaluationFiles:
    """What :func:`write_evaluation` wrote; ``confusion_png`` is None without matplotlib."""

    scores: Path
    scores_csv: Path
    metrics: Path
    per_class_csv: Path
    per_class_md: Path
    confusion_csv: Path
    confusion_png: Path | None


def default_out_dir(checkpoint: Path, dataset: Path, split: str | None, subset: str | None) -> Path:
    """``<checkpoint folder>/evaluate/<dataset stem>[-<split>-<subset>]``."""
    name = dataset.stem if split is None else f"{dataset.stem}-{split}-{subset}"
    return checkpoint.parent / "evaluate" / name


def write_evaluation(scores: Scores, metrics: Metrics, out_dir: Path, *, title: str, stream: str) -> EvaluationFiles:
    """Every output file of one evaluation under ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    confusion = plots.save_confusion(metrics.confusion, scores.class_names, out_dir / "confusion", title=title)
    lines = [
        f"# {title}",
        "",
        f"Input stream `{stream}`, {metrics.num_samples} samples: "
        + ", ".join(f"top-{k} {100.0 * metrics.top(k):.2f} %" for k in TOPK)
        + f", mean class accuracy {100.0 * metrics.mean_class_accuracy:.2f} %.",
        "",
        *per_class_markdown(metrics),
        "",
    ]
    per_class_md = out_dir / "per_class.md"
    per_class_md.write_text("\n".join(lines))
    return EvaluationFiles(
        scores=save_scores(scores, out_dir / "scores.npz"),
        scores_csv=write_scores_csv(scores, out_dir / "scores.csv"),
        metrics=write_metrics_json(metrics, out_dir / "metrics.json"),
        per_class_csv=write_per_class_csv(metrics, out_dir / "per_class.csv"),
        per_class_md=per_class_md,
        confusion_csv=confusion.csv,
        confusion_png=confusion.png,
    )


def summary_lines(metrics: Metrics, files: EvaluationFiles, *, title: str, stream: str) -> list[str]:
    """The short summary the command prints."""
    worst = sorted(
        (f1, name) for name, f1, support in zip(metrics.class_names, metrics.f1, metrics.support) if support > 0
    )[:3]
    return [
        f"{title} [{stream}]: {metrics.num_samples} samples, "
        + ", ".join(f"top-{k} {100.0 * metrics.top(k):.2f}%" for k in TOPK)
        + f", mean class accuracy {100.0 * metrics.mean_class_accuracy:.2f}%",
        "lowest F1: " + ", ".join(f"{name} {100.0 * f1:.1f}%" for f1, name in worst),
        f"wrote {files.scores.parent}/ (scores.npz for fusion, metrics.json, per_class.csv/.md, confusion.csv"
        + (", confusion.png)" if files.confusion_png is not None else ")"),
    ]


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m experiments.evaluate", description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint", type=Path, help="a checkpoint written by training (best.ckpt, last.ckpt)")
    parser.add_argument("dataset", type=Path, help="a dataset built by data_tools.build (.h5)")
    parser.add_argument("--split", default=None, help="the splits/<name> to take the subset from (with --subset)")
    parser.add_argument("--subset", default=None, help="the subset of --split to score, e.g. test or val")
    parser.add_argument("--out", type=Path, default=None, help="output folder (default: next to the checkpoint)")
    parser.add_argument("--batch-size", type=int, default=64, help="samples per compiled call (default 64)")
    parser.add_argument("--name", default=None, help="the network's name in the scores file (default: run folder)")
    args = parser.parse_args(argv)
    if (args.split is None) != (args.subset is None):
        parser.error("give --split and --subset together (e.g. --split xview --subset test), or neither")
    out_dir = args.out or default_out_dir(args.checkpoint, args.dataset, args.split, args.subset)
    try:
        from jaxshift import checkpoint

        stream = checkpoint_stream(checkpoint.load(args.checkpoint).meta)
        scores = score_checkpoint(args.checkpoint, args.dataset, split=args.split, subset=args.subset,
                                  batch_size=args.batch_size, name=args.name)
    except (CheckpointError, DatasetError, ScoresError, ValueError, OSError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    metrics = compute_metrics(scores, topk=TOPK)
    where = "all samples" if args.split is None else f"{args.split}/{args.subset}"
    title = f"{scores.name} on {args.dataset.name} ({where})"
    files = write_evaluation(scores, metrics, out_dir, title=title, stream=stream)
    print("\n".join(summary_lines(metrics, files, title=title, stream=stream)))
    return 0


if __name__ == "__main__":
    from experiments import cli

    sys.exit(cli.run(main))
