"""The thesis's depth-of-learning experiment: the same fine-tune with 2..10 learnable blocks.

    python -m experiments.depth_sweep experiments/configs/finetune_body.yaml --run-dir runs/depth_sweep_body
    python -m experiments.depth_sweep experiments/configs/finetune_body.yaml --depths 2,4,6 --set epochs=10

Depth d trains the last d of the blocks l1..l10 plus the new classifier (d = 2: l9, l10, fc), i.e.
the config's ``transfer`` section with ``train_last: d``; everything else is the config's. Each depth
is one run folder ``RUN_DIR/depth_<d>``; the table of validation accuracy per depth is written to
``RUN_DIR/depth_sweep.json`` and ``RUN_DIR/depth_sweep.md``. ``--resume`` keeps finished depths and
continues an interrupted one.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any, Sequence

from jaxshift.checkpoint import CheckpointError
from jaxshift.config import ConfigError, parse_override
from jaxshift.dataset import DatasetError
from jaxshift.run_folder import read_metrics
from jaxshift.train import fit
from jaxshift.train_config import NETWORK_BLOCKS, TrainingError, load_train_config


def parse_depths(text: str) -> list[int]:
    try:
        depths = [int(part) for part in text.split(",") if part.strip()]
    except ValueError:
        raise ConfigError(f"--depths {text!r}: expected comma-separated integers, e.g. 2,3,4") from None
    bad = [depth for depth in depths if not 1 <= depth <= len(NETWORK_BLOCKS)]
    if bad or not depths:
        raise ConfigError(f"--depths {text!r}: each depth must be 1..{len(NETWORK_BLOCKS)}")
    return depths


def markdown(rows: list[dict[str, Any]], title: str) -> str:
    lines = [f"# {title}", "", "| learnable blocks | depth | best val top-1 % | best epoch | last val top-1 % | val top-3 % (best) |",
             "|---|---|---|---|---|---|"]
    for row in rows:
        top3 = f"{row['best_val_top3']:.2f}" if row.get("best_val_top3") is not None else "-"
        lines.append(f"| {', '.join(row['learnable_blocks'])} | {row['depth']} | {row['best_val_top1']:.2f} | "
                     f"{row['best_epoch']} | {row['last_val_top1']:.2f} | {top3} |")
    return "\n".join(lines) + "\n"


def sweep(config_path: str, overrides: list[str], depths: list[int], run_root: Path, resume: bool) -> list[dict[str, Any]]:
    rows = []
    for depth in depths:
        run_dir = run_root / f"depth_{depth}"
        extra = [parse_override(text) for text in overrides]
        extra.append({"transfer": {"learnable": None, "train_last": depth}})
        config = load_train_config(config_path, extra)
        if config.transfer is None:
            raise ConfigError(f"{config_path}: a depth sweep fine-tunes; the config needs a 'transfer' section")
        summary_path = run_dir / "summary.json"
        finished = summary_path.exists() and json.loads(summary_path.read_text()).get("status") == "completed"
        if not (resume and finished):
            fit(config, run_dir, resume=resume and (run_dir / "last.ckpt").exists())
        summary = json.loads(summary_path.read_text())
        best_val = _best_val(run_dir / "metrics.jsonl")
        rows.append({
            "depth": depth,
            "learnable_blocks": list(config.transfer.learnable_blocks()),
            "best_val_top1": summary["best_val_top1"],
            "best_epoch": summary["best_epoch"],
            "best_val_top3": best_val.get("val_top3"),
            "last_val_top1": summary["last_val"].get("top1"),
            "epochs": config.epochs,
            "trainable_parameters": summary["trainable_parameters"],
            "train_samples_per_s": summary["train_samples_per_s"],
            "run_dir": str(run_dir),
        })
    return rows


def _best_val(metrics_path: Path) -> dict[str, Any]:
    records, _ = read_metrics(metrics_path)
    best = [record for record in records if record.get("is_best")]
    return best[-1] if best else {}


def main(argv: Sequence[str] | None = None) -> int:
    cli = argparse.ArgumentParser(description="Fine-tune with 2..10 learnable blocks and tabulate val accuracy.")
    cli.add_argument("config", help="a fine-tuning TrainConfig YAML (with a transfer section)")
    cli.add_argument("--depths", default="2,3,4,5,6,7,8,9,10", help="learnable block counts (default 2..10)")
    cli.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY.PATH=VALUE")
    cli.add_argument("--run-dir", type=Path, default=None, help="root of the per-depth runs (default runs/depth_sweep_<config>)")
    cli.add_argument("--resume", action="store_true", help="keep finished depths, continue an interrupted one")
    args = cli.parse_args(argv)
    run_root = args.run_dir or Path("runs") / f"depth_sweep_{Path(args.config).stem}"
    try:
        rows = sweep(args.config, args.overrides, parse_depths(args.depths), run_root, args.resume)
    except (ConfigError, DatasetError, CheckpointError, TrainingError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"\ninterrupted; continue with: --run-dir {run_root} --resume", file=sys.stderr)
        return 130
    run_root.mkdir(parents=True, exist_ok=True)
    title = f"Depth sweep: {Path(args.config).name}" + (f" ({', '.join(args.overrides)})" if args.overrides else "")
    (run_root / "depth_sweep.json").write_text(json.dumps({"config": args.config, "overrides": args.overrides,
                                                            "rows": rows}, indent=2) + "\n")
    table = markdown(rows, title)
    (run_root / "depth_sweep.md").write_text(table)
    print(table)
    return 0


if __name__ == "__main__":
    from experiments import cli

    sys.exit(cli.run(main))
