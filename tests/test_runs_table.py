"""experiments.runs_table: the row of a run folder and its evaluation, the files written, the errors."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from experiments import runs_table


def _run_folder(root: Path, val_top1: list[float], epoch_s: list[float], status: str = "completed") -> Path:
    root.mkdir(parents=True)
    lines = [json.dumps({"epoch": epoch, "val_top1": top1, "epoch_s": seconds, "train_samples_per_s": 900.0 / seconds})
             for epoch, (top1, seconds) in enumerate(zip(val_top1, epoch_s), start=1)]
    (root / "metrics.jsonl").write_text("\n".join(lines) + "\n")
    (root / "summary.json").write_text(json.dumps({"status": status}))
    return root


def _evaluation(root: Path, top1: float, top5: float, mean_class: float) -> Path:
    root.mkdir(parents=True)
    (root / "metrics.json").write_text(json.dumps({"topk": {"1": top1, "3": 0.0, "5": top5},
                                                   "mean_class_accuracy": mean_class}))
    return root


def test_a_row_takes_the_first_best_epoch_and_leaves_the_compiling_epoch_out_of_the_median(tmp_path: Path) -> None:
    run = _run_folder(tmp_path / "run", val_top1=[50.0, 80.0, 70.0, 80.0], epoch_s=[60.0, 10.0, 12.0, 30.0])
    evaluation = _evaluation(tmp_path / "test", 0.915, 0.99, 0.9)
    row = runs_table.run_row("joint", run, evaluation)
    assert (row["best_val_top1"], row["best_epoch"], row["epochs"]) == (80.0, 2, 4)
    assert row["epoch_s_median"] == 12.0  # of 10, 12, 30: the 60 s first epoch compiles
    assert row["train_hours"] == pytest.approx(112.0 / 3600.0)
    assert (row["top1"], row["top5"], row["mean_class_accuracy"]) == pytest.approx((91.5, 99.0, 90.0))  # percent
    assert "| joint | completed | 4 | 80.00 (2) | 91.50 | 99.00 | 90.00 | 12.0 |" in runs_table.markdown([row])


def test_the_command_writes_markdown_and_csv_and_allows_a_run_without_evaluation(tmp_path: Path, capsys) -> None:
    _run_folder(tmp_path / "a", [10.0, 20.0], [5.0, 4.0])
    _run_folder(tmp_path / "b", [30.0], [7.0], status="interrupted")
    _evaluation(tmp_path / "a_test", 0.19, 0.6, 0.2)
    out = tmp_path / "table" / "streams.md"
    assert runs_table.main(["--run", "a", str(tmp_path / "a"), str(tmp_path / "a_test"),
                            "--run", "b", str(tmp_path / "b"), "-", "--out", str(out)]) == 0
    assert "| b | interrupted | 1 | 30.00 (1) | - | - | - | 7.0 |" in out.read_text()
    with out.with_suffix(".csv").open() as handle:
        rows = list(csv.DictReader(handle))
    assert [row["network"] for row in rows] == ["a", "b"] and float(rows[0]["top1"]) == pytest.approx(19.0) and rows[1]["top1"] == ""
    assert "| a | completed | 2 |" in capsys.readouterr().out


def test_missing_or_foreign_files_are_named(tmp_path: Path, capsys) -> None:
    assert runs_table.main(["--run", "x", str(tmp_path / "nowhere"), "-"]) == 2
    assert f"{tmp_path / 'nowhere' / 'metrics.jsonl'}: not found" in capsys.readouterr().err
    run = _run_folder(tmp_path / "run", [1.0], [1.0])
    (tmp_path / "eval").mkdir()
    (tmp_path / "eval" / "metrics.json").write_text(json.dumps({"accuracy": 3}))
    with pytest.raises(runs_table.TableError, match=r"eval/metrics.json: no topk 1/5"):
        runs_table.run_row("x", run, tmp_path / "eval")
