"""Train a Shift-GCN from scratch on one group dataset (thesis Section 6.5; also NW-UCLA, NTU).

    python -m experiments.pretrain experiments/configs/pretrain_body.yaml --run-dir runs/pretrain_body
    python -m experiments.pretrain CONFIG.yaml --set epochs=5 --set data.batch_size=16
    python -m experiments.pretrain CONFIG.yaml --run-dir runs/pretrain_body --resume   # after Ctrl-C / a crash
    python -m experiments.pretrain CONFIG.yaml --set parallel.distributed=true \
        --set parallel.coordinator_address=HOST0:PORT --set parallel.num_processes=N --set parallel.process_id=I
        # one process per host (docs/training.md "Several devices and hosts")

The run folder gets config.yaml, metrics.jsonl, best.ckpt, last.ckpt and summary.json
(jaxshift.train.fit), and learning_curves.png (loss and top-1 per epoch) when matplotlib is installed,
also after a divergence or an interruption. Exit status 2 for a config/data problem found before training, 3 when the
loss diverged, 130 when interrupted (resume with --resume).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Sequence

from jaxshift import plots
from jaxshift.checkpoint import CheckpointError
from jaxshift.config import ConfigError
from jaxshift.dataset import DatasetError
from jaxshift.train import fit
from jaxshift.train_config import TrainConfig, TrainingDiverged, TrainingError, cli_config


def parser(description: str) -> argparse.ArgumentParser:
    cli = argparse.ArgumentParser(description=description)
    cli.add_argument("config", help="TrainConfig YAML (experiments/configs/*.yaml)")
    cli.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY.PATH=VALUE",
                     help="override a config value, e.g. --set epochs=5 --set optim.lr=0.05 (repeatable)")
    cli.add_argument("--run-dir", type=Path, default=None, help="run folder (default: runs/<config name>)")
    cli.add_argument("--resume", action="store_true", help="continue the run in --run-dir from its last.ckpt")
    return cli


def _learning_curves(run_dir: Path) -> Path | None:
    """The run's learning_curves.png, written by the process that writes the run's files (process 0)."""
    import jax

    return plots.save_learning_curves(run_dir) if jax.process_index() == 0 else None


def run(argv: Sequence[str] | None, *, description: str, require_transfer: bool) -> int:
    args = parser(description).parse_args(argv)
    run_dir = args.run_dir or Path("runs") / Path(args.config).stem
    try:
        config: TrainConfig = cli_config(args.config, args.overrides)
        if require_transfer and config.transfer is None:
            raise ConfigError(f"{args.config}: fine-tuning needs a 'transfer' section (checkpoint, learnable)")
        result = fit(config, run_dir, resume=args.resume)
    except (ConfigError, DatasetError, CheckpointError, TrainingError) as error:
        if isinstance(error, TrainingDiverged):
            print(f"error: {error}", file=sys.stderr)
            _learning_curves(run_dir)
            return 3
        print(f"error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"\ninterrupted; continue with: --run-dir {run_dir} --resume", file=sys.stderr)
        _learning_curves(run_dir)
        return 130
    curves = _learning_curves(run_dir)
    import jax

    if jax.process_index() != 0:  # its run folder is process 0's, perhaps on another host
        print(f"process {jax.process_index()} of {jax.process_count()}: best val top1 {result.best_val_top1:.2f}% "
              f"(epoch {result.best_epoch}), last {result.last_val_top1:.2f}%; process 0 writes the run folder")
        return 0
    summary = json.loads(result.summary_path.read_text())
    rate = summary.get("train_samples_per_s")
    print(f"best val top1 {result.best_val_top1:.2f}% (epoch {result.best_epoch}), last {result.last_val_top1:.2f}%"
          + (f", {rate:.1f} train samples/s" if rate is not None else "") + f"; {run_dir}"
          + (f" (curves: {curves.name})" if curves is not None else ""))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    return run(argv, description="Train a Shift-GCN from scratch on a group dataset.", require_transfer=False)


if __name__ == "__main__":
    from experiments import cli

    sys.exit(cli.run(main))
