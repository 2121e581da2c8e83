"""Does the synthetic world have the structure it was built with? Per-class and within-subset accuracy
of trained group networks (the closing-note check of docs/synthetic.md).

    python -m experiments.learnability --groups body hands left_hand right_hand \\
        --checkpoint 'runs/synth_learn_{group}/best.ckpt' --dataset 'data/synthetic_seed1/hrc_{group}.h5'

For each group it scores the checkpoint on the dataset (all samples, or ``--split``/``--subset``)
and prints top-1, the per-class accuracy, and the accuracy *within* class subsets: the samples of
the subset's classes, classified by the argmax over those classes only — e.g. OK/CONFIRM vs STOP
vs POINT, which differ only in the fingers (chance 1/3), and WALK vs REST, which differ only in the
body (chance 1/2).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from jaxshift.evaluate import Scores
from jaxshift.scoring import score_checkpoint

SUBSETS: dict[str, tuple[str, ...]] = {
    "fingers_only": ("OK/CONFIRM", "STOP", "POINT"),
    "body_only": ("WALK", "REST"),
}


def within_accuracy(scores: Scores, classes: tuple[str, ...]) -> tuple[float, int]:
    """Accuracy among ``classes``: their samples, argmax over their scores only. Returns (accuracy, samples)."""
    missing = [name for name in classes if name not in scores.class_names]
    if missing:
        raise ValueError(f"classes {missing} are not among the scores' classes {list(scores.class_names)}")
    index = np.array([scores.class_names.index(name) for name in classes])
    keep = np.isin(scores.labels, index)
    if not keep.any():
        return float("nan"), 0
    predicted = index[np.asarray(scores.scores)[keep][:, index].argmax(axis=1)]
    return float(np.mean(predicted == scores.labels[keep])), int(keep.sum())


def per_class_accuracy(scores: Scores) -> dict[str, float]:
    """Class name -> top-1 accuracy of its samples (classes without samples are left out)."""
    predicted = np.asarray(scores.scores).argmax(axis=1)
    return {
        name: float(np.mean(predicted[scores.labels == k] == k))
        for k, name in enumerate(scores.class_names)
        if np.any(scores.labels == k)
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m experiments.learnability", description=__doc__.split("\n")[0])
    parser.add_argument("--groups", nargs="+", required=True, help="joint groups, substituted for {group}")
    parser.add_argument("--checkpoint", required=True, help="checkpoint path template, e.g. 'runs/x_{group}/best.ckpt'")
    parser.add_argument("--dataset", required=True, help="group dataset path template, e.g. 'data/hrc_{group}.h5'")
    parser.add_argument("--split", default=None, help="score only one subset of this split (default: all samples)")
    parser.add_argument("--subset", default=None, help="the subset of --split, e.g. val")
    parser.add_argument("--json", type=Path, default=None, help="also write the figures as JSON")
    args = parser.parse_args(argv)
    figures = {}
    for group in args.groups:
        scores = score_checkpoint(args.checkpoint.format(group=group), args.dataset.format(group=group),
                                  split=args.split, subset=args.subset)
        top1 = float(np.mean(np.asarray(scores.scores).argmax(axis=1) == scores.labels))
        within = {name: within_accuracy(scores, classes) for name, classes in SUBSETS.items()}
        classes = per_class_accuracy(scores)
        figures[group] = {"samples": len(scores.labels), "top1": top1, "within": within, "per_class": classes}
        subsets = " | ".join(f"{'/'.join(SUBSETS[name])} {100 * acc:.1f} % (n={n})" for name, (acc, n) in within.items())
        print(f"{group:10s} n={len(scores.labels):3d} top1 {100 * top1:5.1f} % | {subsets}")
        print("    per class %: " + ", ".join(f"{name} {100 * acc:.0f}" for name, acc in classes.items()))
    if args.json is not None:
        args.json.write_text(json.dumps(figures, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
