"""One table of finished training runs: how they trained, and how their best checkpoint scored.

    python -m experiments.runs_table --run joint runs/nw_ucla_joint results/nw_ucla_joint/test \\
        --run bone runs/nw_ucla_bone results/nw_ucla_bone/test --out results/nw_ucla/streams.md

Each ``--run NAME RUN_DIR EVAL_DIR`` names a run folder (its ``metrics.jsonl`` and ``summary.json``,
written by :mod:`experiments.pretrain` or :mod:`experiments.finetune`) and the folder that
:mod:`experiments.evaluate` wrote for its ``best.ckpt`` (``metrics.json``; ``-`` for none). Prints a
Markdown table and, with ``--out X.md``, writes it there and the same rows to ``X.csv``.

Columns (accuracies in percent): epochs done, the best validation top-1 and its epoch, the evaluated
top-1/top-5 and mean class accuracy, the median seconds per epoch (the first epoch, which compiles,
counts in the total only), the median training samples per second, and the sum of the epochs' wall
times.
"""

from __future__ import annotations

import argparse
import csv
import json
import statistics
import sys
from pathlib import Path
from typing import Any, Sequence

from jaxshift.run_folder import read_metrics

COLUMNS: tuple[str, ...] = (
    "network", "status", "epochs", "best_val_top1", "best_epoch", "top1", "top5", "mean_class_accuracy",
    "epoch_s_median", "samples_per_s_median", "train_hours",
)


class TableError(RuntimeError):
    """A run or evaluation folder that lacks what the table reads; the message names the file."""


def _read_json(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise TableError(f"{path}: not found")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as error:
        raise TableError(f"{path}: not JSON ({error})") from None


def run_row(name: str, run_dir: str | Path, eval_dir: str | Path | None) -> dict[str, Any]:
    """One table row (the keys of :data:`COLUMNS`, accuracies in percent) for the run in ``run_dir``
    and, unless None, the evaluation in ``eval_dir``; evaluated columns are None without one."""
    run_dir = Path(run_dir)
    metrics_path = run_dir / "metrics.jsonl"
    if not metrics_path.is_file():
        raise TableError(f"{metrics_path}: not found (is {run_dir} a run folder?)")
    records, _ = read_metrics(metrics_path)
    if not records:
        raise TableError(f"{metrics_path}: no finished epoch")
    summary = _read_json(run_dir / "summary.json")
    best = max(records, key=lambda record: (record["val_top1"], -record["epoch"]))
    later_epochs = [record["epoch_s"] for record in records[1:]] or [records[0]["epoch_s"]]
    row: dict[str, Any] = {
        "network": name,
        "status": summary.get("status", "unknown"),
        "epochs": records[-1]["epoch"],
        "best_val_top1": best["val_top1"],
        "best_epoch": best["epoch"],
        "top1": None, "top5": None, "mean_class_accuracy": None,
        "epoch_s_median": statistics.median(later_epochs),
        "samples_per_s_median": statistics.median(record["train_samples_per_s"] for record in records),
        "train_hours": sum(record["epoch_s"] for record in records) / 3600.0,
    }
    if eval_dir is not None:
        evaluation = _read_json(Path(eval_dir) / "metrics.json")
        try:
            # metrics.json holds fractions; the row holds every accuracy in percent, as metrics.jsonl does
            row["top1"], row["top5"] = 100.0 * evaluation["topk"]["1"], 100.0 * evaluation["topk"]["5"]
            row["mean_class_accuracy"] = 100.0 * evaluation["mean_class_accuracy"]
        except (KeyError, TypeError):
            raise TableError(f"{Path(eval_dir) / 'metrics.json'}: no topk 1/5 and mean_class_accuracy "
                             "(not written by experiments.evaluate?)") from None
    return row


def _cell(value: Any, digits: int) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.{digits}f}"
    return str(value)


def markdown(rows: Sequence[dict[str, Any]]) -> str:
    """The rows as a Markdown table, accuracies with 2 decimals."""
    header = ("network | status | epochs | best val top-1 (epoch) | top-1 | top-5 | mean class acc. "
              "| s/epoch (median) | samples/s (median) | training h")
    lines = [f"| {header} |", "|" + "---|" * 10]
    for row in rows:
        cells = [row["network"], row["status"], str(row["epochs"]),
                 f"{row['best_val_top1']:.2f} ({row['best_epoch']})",
                 _cell(row["top1"], 2), _cell(row["top5"], 2),
                 _cell(row["mean_class_accuracy"], 2),
                 _cell(row["epoch_s_median"], 1), _cell(row["samples_per_s_median"], 1), _cell(row["train_hours"], 2)]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_table(rows: Sequence[dict[str, Any]], out: Path) -> tuple[Path, Path]:
    """``out`` (Markdown) and ``out`` with suffix .csv (the raw values, one row per run)."""
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(markdown(rows))
    csv_path = out.with_suffix(".csv")
    with csv_path.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=COLUMNS)
        writer.writeheader()
        writer.writerows(rows)
    return out, csv_path


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m experiments.runs_table", description=__doc__.split("\n")[0])
    parser.add_argument("--run", nargs=3, action="append", required=True, metavar=("NAME", "RUN_DIR", "EVAL_DIR"),
                        help="a network's name, its run folder and its evaluation folder (- for none)")
    parser.add_argument("--out", type=Path, help="write the Markdown table here and the rows to the .csv beside it")
    args = parser.parse_args(argv)
    try:
        rows = [run_row(name, run_dir, None if eval_dir == "-" else eval_dir) for name, run_dir, eval_dir in args.run]
    except TableError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    print(markdown(rows), end="")
    if args.out is not None:
        md, csv_path = write_table(rows, args.out)
        print(f"wrote {md} and {csv_path}")
    return 0


if __name__ == "__main__":
    from experiments.cli import run

    raise SystemExit(run(main))
