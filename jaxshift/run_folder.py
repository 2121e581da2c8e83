"""A training run's folder and its files, written so that a run killed at any instant can be resumed.

    folder = RunFolder("runs/finetune_body")
    records, incomplete = read_metrics(folder.metrics_path)

| file | written | by |
|---|---|---|
| ``config.yaml`` | the resolved config, replaced atomically when the run starts | :meth:`RunFolder.start` |
| ``metrics.jsonl`` | one JSON line per epoch, appended and fsynced | :meth:`RunFolder.append_metrics` |
| ``summary.json`` | ``running``, then ``completed`` / ``interrupted`` / ``diverged`` | :meth:`RunFolder.write_summary` |
| ``best.ckpt`` | the epoch with the best validation top-1 | :meth:`RunFolder.save_checkpoints` |
| ``last.ckpt`` | the last finished epoch, with optimiser state (what resume continues) | :meth:`RunFolder.save_checkpoints` |

With several hosts every process trains (its share of each batch); only process 0 writes files, so
every writing method does nothing on the others.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import jax
import yaml

from jaxshift import checkpoint
from jaxshift.config import load_yaml, to_dict
from jaxshift.files import append_line, atomic_write, remove_stale_temporaries
from jaxshift.parallel import to_host
from jaxshift.train_config import RESUMABLE_CHANGES, TrainConfig, TrainingError, config_differences


def read_metrics(path: str | Path) -> tuple[list[dict[str, Any]], bytes]:
    """The epoch records of a run's ``metrics.jsonl``, and its incomplete last line (``b""`` when the
    file ends with a newline): what a process killed while appending leaves. Any other line that is
    not a record (a JSON object with an integer ``epoch``) is a TrainingError naming the file and line."""
    path = Path(path)
    *complete, incomplete = path.read_bytes().split(b"\n")
    records = []
    for number, raw in enumerate(complete, start=1):
        if not raw.strip():
            continue
        try:
            record = json.loads(raw.decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as error:
            raise TrainingError(f"{path}:{number}: not a JSON line ({error}); fix or remove the line, then resume") from None
        if not isinstance(record, dict) or not isinstance(record.get("epoch"), int):
            raise TrainingError(f"{path}:{number}: not a metrics record (a JSON object with an integer 'epoch')")
        records.append(record)
    return records, incomplete


def _write_json(path: Path, data: dict) -> None:
    with atomic_write(path) as partial:
        partial.write_text(json.dumps(data, indent=2) + "\n")


class RunFolder:
    """The files of one run folder (see the module's table); ``writer``: whether this process writes them."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.config_path = self.path / "config.yaml"
        self.metrics_path = self.path / "metrics.jsonl"
        self.summary_path = self.path / "summary.json"
        self.best_path = self.path / "best.ckpt"
        self.last_path = self.path / "last.ckpt"
        self.writer = jax.process_index() == 0

    def check(self, config: TrainConfig, resume: bool) -> None:
        """TrainingError unless the folder can take this run: empty for a new run; for ``resume`` one
        that holds a run (a last.ckpt, or a config.yaml: killed before its first last.ckpt) with the
        same config up to :data:`RESUMABLE_CHANGES`."""
        if resume and not self.last_path.exists() and not self.config_path.exists():
            raise TrainingError(f"{self.path}: nothing to resume (no last.ckpt); start the run without --resume")
        if not resume and (self.last_path.exists() or self.metrics_path.exists()):
            raise TrainingError(
                f"{self.path}: already holds a run; continue it with --resume or choose another --run-dir"
            )
        if resume and self.config_path.exists():
            differences = config_differences(load_yaml(TrainConfig, self.config_path), config)
            if differences:
                raise TrainingError(
                    f"{self.path}: --resume with a config that differs from the run's config.yaml in: "
                    + "; ".join(differences) + f" (only {', '.join(RESUMABLE_CHANGES)} may change)"
                )

    def load_last(self) -> checkpoint.Checkpoint:
        return checkpoint.load(self.last_path)

    def start(self, config: TrainConfig, keep_epochs: int) -> None:
        """Create the folder, remove what an interrupted write left (said on stderr), write config.yaml
        and keep the metrics lines of the first ``keep_epochs`` epochs (the ones not run again)."""
        if not self.writer:
            return
        self.path.mkdir(parents=True, exist_ok=True)
        for temporary, size in remove_stale_temporaries(self.path):
            print(f"{self.path}: removed {temporary.name} ({size / 2**20:.1f} MiB), left by a write that was interrupted",
                  file=sys.stderr)
        with atomic_write(self.config_path) as partial:
            partial.write_text(yaml.safe_dump(to_dict(config), sort_keys=False))
        self._trim_metrics(keep_epochs)

    def _trim_metrics(self, keep_epochs: int) -> None:
        """Drop the lines of epochs that will be run again, and an incomplete last line (said on
        stderr); the file is replaced atomically."""
        path = self.metrics_path
        if not path.exists():
            return
        records, incomplete = read_metrics(path)
        if incomplete:
            line = path.read_bytes().count(b"\n") + 1
            print(f"{path}:{line}: dropped an incomplete last line ({len(incomplete)} bytes, written when "
                  "the run was stopped)", file=sys.stderr)
        kept = [record for record in records if record["epoch"] <= keep_epochs]
        if incomplete or len(kept) != len(records):
            with atomic_write(path) as partial:
                partial.write_text("".join(json.dumps(record) + "\n" for record in kept))

    def append_metrics(self, record: dict[str, Any]) -> None:
        """One epoch's line; ``metrics epoch N`` is its :func:`jaxshift.files.pause_for_test` point."""
        if self.writer:
            append_line(self.metrics_path, json.dumps(record), test_point=f"metrics epoch {record['epoch']}")

    def write_summary(self, summary: dict[str, Any]) -> None:
        if self.writer:
            _write_json(self.summary_path, summary)

    def write_diverged(self, *, step: int, epoch: int, loss: float) -> None:
        """summary.json of a run whose loss at ``step`` (of ``epoch``, counted from 1) is not finite."""
        self.write_summary({"status": "diverged", "step": step, "epoch": epoch, "loss": loss,
                            "last_checkpoint": self._last_or_none()})

    def write_interrupted(self, epochs: int) -> None:
        """summary.json after Ctrl-C, when the run had got as far as writing one; resume continues
        from last.ckpt (epochs_done: its epoch)."""
        if self.summary_path.exists() and self.writer:
            done = self.load_last().meta["epoch"] if self.last_path.exists() else 0
            _write_json(self.summary_path, {"status": "interrupted", "epochs": epochs, "epochs_done": done,
                                            "last_checkpoint": self._last_or_none()})

    def _last_or_none(self) -> str | None:
        return str(self.last_path) if self.last_path.exists() else None

    def save_checkpoints(self, *, params: Any, state: Any, opt_state: Any, meta: dict, best: bool) -> None:
        """last.ckpt (with the optimiser state) and, when ``best``, first best.ckpt (without it), from
        device trees; each write pauses at ``checkpoint NAME epoch N`` for the kill test."""
        if not self.writer:
            return
        host_params, host_state = to_host(params), to_host(state)
        if best:
            checkpoint.save(self.best_path, params=host_params, state=host_state, meta=meta)
        checkpoint.save(self.last_path, params=host_params, state=host_state, opt_state=to_host(opt_state), meta=meta)
