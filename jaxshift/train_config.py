"""What a training run is: its config dataclasses, how a config is read, which changes a resumed run
may make, and the errors a run raises.

    config = load_train_config("experiments/configs/finetune_body.yaml")
    config = cli_config("experiments/configs/finetune_body.yaml", ["optim.lr=0.01"])   # --set overrides

The loop itself is :mod:`jaxshift.train`; the run folder's files are :mod:`jaxshift.run_folder`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from jaxshift import model
from jaxshift.augment import AugmentConfig
from jaxshift.config import load_yaml, merge, parse_override, to_dict
from jaxshift.data import DataConfig
from jaxshift.optim import OptimConfig
from jaxshift.parallel import ParallelConfig

CLASSIFIER = "fc"
# The ten Shift-GCN blocks a transfer config may name or count (train_last), in network order.
NETWORK_BLOCKS: tuple[str, ...] = tuple(block for block in model.BLOCKS if block not in ("data_bn", CLASSIFIER))


class TrainingError(RuntimeError):
    """A run that cannot start or cannot go on (bad run folder, mismatched checkpoint, diverged loss)."""


class TrainingDiverged(TrainingError):
    """The loss became NaN or infinite; the message names the step, and the last good checkpoint is kept."""


@dataclass(frozen=True)
class ModelOptions:
    """Model settings not implied by the data (V, M, C and the class count come from the dataset)."""

    shift_gradient: Literal["reference", "autodiff"] = "reference"


@dataclass(frozen=True)
class TransferConfig:
    """Fine-tuning from a pre-trained checkpoint (thesis Section 6.6).

    learnable: blocks whose parameters train, e.g. [l9, l10, fc]; or train_last: N = the last N of
    l1..l10 plus fc. Every other block (data_bn included) is frozen: its parameters get no update.
    frozen_bn: ``freeze`` keeps the frozen blocks' batch-norm running statistics exactly as
    pre-trained; ``update`` lets them keep moving with the new data, as PyTorch does for a block whose
    parameters merely have requires_grad off. Either way every BN normalises with batch statistics
    in training (train mode), as in the original.
    new_classifier: replace fc with a fresh init sized for the dataset's classes (thesis: 50 -> 18).
    """

    checkpoint: str
    learnable: tuple[str, ...] | None = None
    train_last: int | None = None
    frozen_bn: Literal["freeze", "update"] = "freeze"
    new_classifier: bool = True

    def __post_init__(self) -> None:
        if (self.learnable is None) == (self.train_last is None):
            raise ValueError("give exactly one of 'learnable' (block names) and 'train_last' (a count)")
        if self.train_last is not None and not 1 <= self.train_last <= len(NETWORK_BLOCKS):
            raise ValueError(f"train_last must be 1..{len(NETWORK_BLOCKS)}, got {self.train_last}")
        if self.learnable is not None:
            unknown = [name for name in self.learnable if name not in model.BLOCKS]
            if unknown:
                raise ValueError(f"learnable names unknown block(s) {unknown}; blocks are {', '.join(model.BLOCKS)}")
            if not self.learnable:
                raise ValueError("learnable is empty: nothing would train")
            if self.new_classifier and CLASSIFIER not in self.learnable:
                raise ValueError("the classifier 'fc' is freshly initialised (new_classifier) and must be learnable")

    def learnable_blocks(self) -> tuple[str, ...]:
        if self.learnable is not None:
            return tuple(block for block in model.BLOCKS if block in self.learnable)
        return NETWORK_BLOCKS[len(NETWORK_BLOCKS) - self.train_last:] + (CLASSIFIER,)


@dataclass(frozen=True)
class TrainConfig:
    """One training run. ``transfer`` set = fine-tuning; unset = training from scratch (pre-training)."""

    data: DataConfig
    epochs: int = 140
    seed: int = 1
    optim: OptimConfig = field(default_factory=OptimConfig)
    model: ModelOptions = field(default_factory=ModelOptions)
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    transfer: TransferConfig | None = None
    parallel: ParallelConfig = field(default_factory=ParallelConfig)
    progress: bool = True

    def __post_init__(self) -> None:
        if self.epochs < 1:
            raise ValueError(f"epochs must be >= 1, got {self.epochs}")


# Fields a resumed run may change (how long, how loud, and on which devices and processes: these
# split the same global batch, so they change float summation order only), unlike anything that
# shapes the result.
RESUMABLE_CHANGES: tuple[str, ...] = ("epochs", "progress", "parallel")


def load_train_config(path: str | Path, overrides: list[dict] | None = None) -> TrainConfig:
    """A TrainConfig from YAML, with ``--set`` overrides (``jaxshift.config.parse_override`` dicts) applied."""
    merged: dict = {}
    for override in overrides or []:
        merged = merge(merged, override)
    return load_yaml(TrainConfig, path, merged)


def cli_config(path: str, overrides: list[str]) -> TrainConfig:
    """The CLIs' config: YAML plus ``--set key.path=value`` overrides."""
    return load_train_config(path, [parse_override(text) for text in overrides])


def tree_flat_config(config: TrainConfig) -> dict[str, Any]:
    """``config`` as ``{"optim.lr": 0.1, ...}``: one dotted key per leaf (a weight_decay mapping is one leaf)."""
    flat: dict[str, Any] = {}

    def walk(value: Any, prefix: str) -> None:
        if isinstance(value, dict) and value and not prefix.endswith("weight_decay"):
            for key, item in value.items():
                walk(item, f"{prefix}.{key}" if prefix else key)
        else:
            flat[prefix] = value

    walk(to_dict(config), "")
    return flat


def config_differences(saved: TrainConfig, current: TrainConfig) -> list[str]:
    """The fields a resumed run would change, as ``"optim.lr: 0.05 -> 0.1"``, leaving out
    :data:`RESUMABLE_CHANGES` (empty: ``current`` may continue ``saved``'s run)."""
    old, new = tree_flat_config(saved), tree_flat_config(current)
    keys = sorted(set(old) | set(new))
    return [f"{key}: {old.get(key)!r} -> {new.get(key)!r}" for key in keys
            if old.get(key) != new.get(key) and key.split(".")[0] not in RESUMABLE_CHANGES]
