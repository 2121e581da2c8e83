"""Training: one jitted SGD step, evaluation, and :func:`fit` (pre-training and transfer learning).

    config = load_train_config("experiments/configs/finetune_body.yaml")
    result = fit(config, Path("runs/finetune_body"))          # resume=True continues an interrupted run

A run folder holds ``config.yaml`` (the resolved config), ``metrics.jsonl`` (one JSON line per epoch),
``best.ckpt`` (the epoch with the best validation top-1), ``last.ckpt`` (the last finished epoch, with
optimiser state: what ``resume`` continues from) and ``summary.json``.

Everything the run needs is checked before the first step (the config's fields and types, the data
file, the split, T, the pre-trained checkpoint's layout and class count, the run folder), so a bad
run fails in seconds, not after the first epoch.

Reproducibility: parameter init, classifier replacement, shuffling and augmentation all derive from
``seed`` (shuffling and augmentation per epoch and batch index), and ``last.ckpt`` holds everything
else, so a resumed run computes bit for bit what an uninterrupted one computes.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import jax
import jax.numpy as jnp
import numpy as np
import yaml

from jaxshift import checkpoint, inference, model, state_dict, tree
from jaxshift.augment import AugmentConfig, augment, drop_missing_joints, missing_patterns
from jaxshift.config import load_yaml, merge, parse_override, to_dict
from jaxshift.data import (
    ArraySubset,
    DataConfig,
    eval_batch_indices,
    iterate,
    load_training_data,
    num_train_batches,
    train_batch_indices,
)
from jaxshift.evaluate import TOPK
from jaxshift.files import append_line, atomic_write, pause_for_test, remove_stale_temporaries
from jaxshift.optim import SGD, OptimConfig, learning_rate, make_sgd, trainable_names
from jaxshift.parallel import DataParallel, ParallelConfig, make_data_parallel, to_host
from jaxshift.progress import Progress
from jaxshift.scoring import fit_problems
from jaxshift.skeleton import get_layout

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


# Fields a resumed run may change (how long and how loud), unlike anything that shapes the result.
RESUMABLE_CHANGES: tuple[str, ...] = ("epochs", "progress")


@dataclass(frozen=True)
class RunResult:
    best_checkpoint: Path
    last_checkpoint: Path
    best_val_top1: float
    best_epoch: int
    last_val_top1: float
    metrics_path: Path
    summary_path: Path
    step_losses: tuple[float, ...]
    """Train loss of every step this call ran (not the resumed-over ones), for trajectory checks."""


def load_train_config(path: str | Path, overrides: list[dict] | None = None) -> TrainConfig:
    """A TrainConfig from YAML, with ``--set`` overrides (``jaxshift.config.parse_override`` dicts) applied."""
    merged: dict = {}
    for override in overrides or []:
        merged = merge(merged, override)
    return load_yaml(TrainConfig, path, merged)


# ---------------------------------------------------------------------------------------------
# steps
# ---------------------------------------------------------------------------------------------

def cross_entropy(logits: jax.Array, labels: jax.Array) -> jax.Array:
    """Per-sample cross-entropy, logits (N, K), labels (N,) -> (N,) (PyTorch's CrossEntropyLoss terms)."""
    log_probs = jax.nn.log_softmax(logits, axis=-1)
    return -jnp.take_along_axis(log_probs, labels[:, None].astype(jnp.int32), axis=-1)[:, 0]


def keep_state_blocks(new_state: dict, old_state: dict, blocks: tuple[str, ...]) -> dict:
    """``new_state`` with the top-level ``blocks`` taken from ``old_state`` (frozen_bn: freeze). Done
    outside the jitted step, so freezing statistics or not shares one compilation."""
    if not blocks:
        return new_state
    return {name: (old_state[name] if name in blocks else value) for name, value in new_state.items()}


@functools.lru_cache(maxsize=None)
def make_train_step(
    model_config: model.ModelConfig,
    sgd: SGD,
    augment_config: AugmentConfig = AugmentConfig(),
    donate: bool = True,
):
    """The jitted step ``(params, state, opt_state, x, labels, lr, key) -> (params, state, opt_state, metrics)``.

    Forward in train mode, mean cross-entropy, gradients of the trainable parameters only (frozen
    ones are constants, so XLA never computes their gradients), SGD update, new BN state.
    metrics: ``loss`` () and ``correct`` () top-1 count. params and opt_state are donated; the BN
    state is not, so a caller may keep some blocks' old statistics (:func:`keep_state_blocks`).
    Cached on its (hashable) arguments so every run with the same shapes reuses one compilation.
    """
    trainable = frozenset(sgd.names)

    def step(params, state, opt_state, x, labels, lr, key):
        x = augment(key, x, augment_config)
        flat = tree.flatten(params)
        learnable = tree.unflatten({name: value for name, value in flat.items() if name in trainable})
        fixed = {name: value for name, value in flat.items() if name not in trainable}

        def loss_fn(learnable_params):
            full = tree.unflatten({**fixed, **tree.flatten(learnable_params)})
            full = {block: full[block] for block in params}  # keep the network's block order
            logits, new_state = model.apply(model_config, full, state, x, train=True)
            return jnp.mean(cross_entropy(logits, labels)), (logits, new_state)

        (loss, (logits, new_state)), grads = jax.value_and_grad(loss_fn, has_aux=True)(learnable)
        new_params, new_opt_state = sgd.update(params, grads, opt_state, lr)
        new_params = {block: new_params[block] for block in params}
        correct = jnp.sum(jnp.argmax(logits, axis=-1) == labels)
        return new_params, new_state, new_opt_state, {"loss": loss, "correct": correct}

    return jax.jit(step, donate_argnums=(0, 2) if donate else ())


@functools.lru_cache(maxsize=None)
def make_eval_step(model_config: model.ModelConfig):
    """Jitted ``(params, state, x, labels, valid) -> sums`` of loss and top-k hits over the valid rows."""
    ks = tuple(k for k in TOPK if k <= model_config.num_classes)

    def step(params, state, x, labels, valid):
        logits = inference.apply(model_config, params, state, x)
        weight = valid.astype(jnp.float32)
        # Rank of the true class: how many classes score higher (ties go to the lower index, like argmax).
        true_score = jnp.take_along_axis(logits, labels[:, None], axis=-1)
        index = jnp.arange(logits.shape[-1])[None, :]
        ahead = (logits > true_score) | ((logits == true_score) & (index < labels[:, None]))
        rank = jnp.sum(ahead, axis=-1)
        sums = {"loss": jnp.sum(cross_entropy(logits, labels) * weight), "count": jnp.sum(weight)}
        for k in ks:
            sums[f"top{k}"] = jnp.sum((rank < k) * weight)
        return sums

    return jax.jit(step)


def evaluate_arrays(model_config: model.ModelConfig, params: Any, state: Any, subset: ArraySubset,
                    batch_size: int, parallel: DataParallel, prefetch: int = 2) -> dict[str, float]:
    """Mean loss and top-k accuracy (%) of ``subset`` in eval mode."""
    step = make_eval_step(model_config)
    totals: dict[str, Any] = {}
    for batch in iterate(subset, eval_batch_indices(len(subset), batch_size), batch_size,
                         prefetch=prefetch, place=parallel.place_batch):
        sums = step(params, state, batch.x, batch.labels, batch.valid)
        totals = sums if not totals else jax.tree.map(jnp.add, totals, sums)
    totals = {name: float(value) for name, value in totals.items()}
    count = totals.pop("count")
    result = {"loss": totals.pop("loss") / count}
    result.update({name: 100.0 * value / count for name, value in totals.items()})
    return result


# ---------------------------------------------------------------------------------------------
# preparing a run: everything that can be wrong is found here
# ---------------------------------------------------------------------------------------------

@dataclass
class _Prepared:
    config: TrainConfig
    run_dir: Path
    info: Any
    train: ArraySubset
    val: ArraySubset
    model_config: model.ModelConfig
    parallel: DataParallel
    learnable_blocks: tuple[str, ...] | None
    params: Any = None
    state: Any = None
    opt_state: Any = None
    start_epoch: int = 0
    step: int = 0
    best_val_top1: float = -1.0
    best_epoch: int = 0


def _config_differences(saved: TrainConfig, current: TrainConfig) -> list[str]:
    old, new = tree_flat_config(saved), tree_flat_config(current)
    keys = sorted(set(old) | set(new))
    return [f"{key}: {old.get(key)!r} -> {new.get(key)!r}" for key in keys
            if old.get(key) != new.get(key) and key.split(".")[0] not in RESUMABLE_CHANGES]


def tree_flat_config(config: TrainConfig) -> dict[str, Any]:
    flat: dict[str, Any] = {}

    def walk(value: Any, prefix: str) -> None:
        if isinstance(value, dict) and value and not prefix.endswith("weight_decay"):
            for key, item in value.items():
                walk(item, f"{prefix}.{key}" if prefix else key)
        else:
            flat[prefix] = value

    walk(to_dict(config), "")
    return flat


def _check_checkpoint_fits(ckpt_path: Path, meta: dict, info: Any, model_config: model.ModelConfig,
                           *, require_classes: bool, what: str, stream: str) -> None:
    problems = fit_problems(meta, info, model_config, classes=require_classes, stream=stream)
    if problems:
        hint = ""
        if any(" classes " in problem for problem in problems):
            hint = ("; set transfer.new_classifier: true to replace the classifier" if what.startswith("the pre-trained")
                    else "; use a new --run-dir for a different dataset")
        raise TrainingError(f"{ckpt_path}: {what} " + "; ".join(problems) + hint)


def _prepare(config: TrainConfig, run_dir: Path, resume: bool) -> _Prepared:
    run_dir = Path(run_dir)
    last = run_dir / "last.ckpt"
    # A run killed before its first last.ckpt has a config.yaml: resuming it starts it again.
    if resume and not last.exists() and not (run_dir / "config.yaml").exists():
        raise TrainingError(f"{run_dir}: nothing to resume (no last.ckpt); start the run without --resume")
    if not resume and (last.exists() or (run_dir / "metrics.jsonl").exists()):
        raise TrainingError(
            f"{run_dir}: already holds a run; continue it with --resume or choose another --run-dir"
        )
    if resume and (run_dir / "config.yaml").exists():
        saved = load_yaml(TrainConfig, run_dir / "config.yaml")
        differences = _config_differences(saved, config)
        if differences:
            raise TrainingError(
                f"{run_dir}: --resume with a config that differs from the run's config.yaml in: "
                + "; ".join(differences) + f" (only {', '.join(RESUMABLE_CHANGES)} may change)"
            )

    info, train, val = load_training_data(config.data)
    _, persons, frames, joints, channels = train.x.shape
    layout = get_layout(info.layout)
    if joints != layout.num_joints:
        raise TrainingError(f"{config.data.path}: V={joints} but layout '{info.layout}' has {layout.num_joints} joints")
    if frames % model.TEMPORAL_DOWNSAMPLING:
        raise TrainingError(
            f"{config.data.path}: T={frames} frames, not a multiple of {model.TEMPORAL_DOWNSAMPLING} (Shift-GCN halves "
            f"T twice); rebuild the dataset with a frame count such as {max(4, frames // 4 * 4)}"
        )
    if config.augment.enabled and (channels - int(config.data.validity_channel) != 3 or info.channels != "xyz"):
        raise TrainingError(f"augmentation rotates 3-D coordinates but the dataset has C={channels} "
                            f"(channels '{info.channels}')")
    model_config = model.ModelConfig(
        num_classes=len(info.class_names), num_joints=joints, num_persons=persons, in_channels=channels,
        shift_gradient=config.model.shift_gradient,
    )
    parallel = make_data_parallel(config.parallel)
    parallel.check_batch_size(config.data.batch_size, "data.batch_size")
    parallel.check_batch_size(config.data.val_batch_size, "data.val_batch_size")
    if not config.data.drop_last and len(train) % config.data.batch_size % parallel.num_devices:
        raise TrainingError(
            f"the last training batch ({len(train) % config.data.batch_size} samples) does not split over "
            f"{parallel.num_devices} devices; use drop_last: true"
        )
    learnable = config.transfer.learnable_blocks() if config.transfer else None
    prepared = _Prepared(config, run_dir, info, train, val, model_config, parallel, learnable)

    if resume and last.exists():
        ckpt = checkpoint.load(last)
        _check_checkpoint_fits(last, ckpt.meta, info, model_config, require_classes=True, what="the run's last.ckpt",
                               stream=config.data.stream)
        if ckpt.opt_state is None:
            raise TrainingError(f"{last}: has no optimiser state; it cannot be resumed")
        missing = [key for key in ("epoch", "step", "best_val_top1", "best_epoch") if key not in ckpt.meta]
        if missing:
            raise TrainingError(f"{last}: its meta lacks {missing}: not written by fit, it cannot be resumed")
        prepared.params, prepared.state, prepared.opt_state = ckpt.params, ckpt.state, ckpt.opt_state
        prepared.start_epoch = int(ckpt.meta["epoch"])
        prepared.step = int(ckpt.meta["step"])
        prepared.best_val_top1 = float(ckpt.meta["best_val_top1"])
        prepared.best_epoch = int(ckpt.meta["best_epoch"])
        return prepared
    if resume:
        print(f"{run_dir}: no last.ckpt (the run stopped before its first epoch ended); starting it again at epoch 1",
              file=sys.stderr)

    init_key, classifier_key = jax.random.split(jax.random.key(config.seed))
    if config.transfer is None:
        prepared.params, prepared.state = model.init(init_key, model_config)
        return prepared
    source = Path(config.transfer.checkpoint)
    if not source.exists():
        raise TrainingError(f"transfer.checkpoint {source}: no such file")
    ckpt = checkpoint.load(source)
    _check_checkpoint_fits(source, ckpt.meta, info, model_config, require_classes=not config.transfer.new_classifier,
                           what="the pre-trained checkpoint", stream=config.data.stream)
    params = {block: value for block, value in ckpt.params.items()}
    if config.transfer.new_classifier:
        fresh, _ = model.init(classifier_key, model_config)
        params[CLASSIFIER] = fresh[CLASSIFIER]
    prepared.params, prepared.state = params, ckpt.state
    return prepared


# ---------------------------------------------------------------------------------------------
# the run
# ---------------------------------------------------------------------------------------------

def _meta(prepared: _Prepared, *, epoch: int, step: int, val: dict, extra: dict | None = None) -> dict:
    config = prepared.config
    return {
        "model_config": dataclasses.asdict(prepared.model_config),
        "layout": prepared.info.layout,
        "class_names": list(prepared.info.class_names),
        "epoch": epoch,
        "step": step,
        "best_val_top1": prepared.best_val_top1,
        "best_epoch": prepared.best_epoch,
        "val": val,
        "seed": config.seed,
        "learnable_blocks": list(prepared.learnable_blocks) if prepared.learnable_blocks else None,
        "dataset": config.data.path,
        "split": config.data.split,
        "stream": config.data.stream,
        "train_config": to_dict(config),
        **(extra or {}),
    }


def _write_json(path: Path, data: dict) -> None:
    with atomic_write(path) as partial:
        partial.write_text(json.dumps(data, indent=2) + "\n")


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


def _trim_metrics(path: Path, keep_epochs: int) -> None:
    """On resume: drop the lines of epochs that will be run again, and an incomplete last line (said
    on stderr); the file is replaced atomically."""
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


def fit(config: TrainConfig, run_dir: Path, *, resume: bool = False) -> RunResult:
    """Train ``config`` into ``run_dir`` (or continue its last.ckpt with ``resume``) and return the outcome.

    Raises ConfigError / DataError / TrainingError before training when something does not fit, and
    TrainingDiverged (naming the step) when the loss stops being finite. summary.json says
    ``running`` while it trains and ``interrupted`` after Ctrl-C (resume from last.ckpt).
    """
    try:
        return _fit(config, Path(run_dir), resume)
    except KeyboardInterrupt:
        summary_path, last_path = Path(run_dir) / "summary.json", Path(run_dir) / "last.ckpt"
        if summary_path.exists() and jax.process_index() == 0:
            done = checkpoint.load(last_path).meta["epoch"] if last_path.exists() else 0
            _write_json(summary_path, {"status": "interrupted", "epochs": config.epochs, "epochs_done": done,
                                       "last_checkpoint": str(last_path) if last_path.exists() else None})
        raise


def _fit(config: TrainConfig, run_dir: Path, resume: bool) -> RunResult:
    run_dir = Path(run_dir)
    prepared = _prepare(config, run_dir, resume)
    # With several hosts every process trains (its share of each batch); only process 0 writes files.
    writer = jax.process_index() == 0
    run_dir.mkdir(parents=True, exist_ok=True)
    if writer:
        for temporary, size in remove_stale_temporaries(run_dir):
            print(f"{run_dir}: removed {temporary.name} ({size / 2**20:.1f} MiB), left by a write that was interrupted",
                  file=sys.stderr)
        with atomic_write(run_dir / "config.yaml") as partial:
            partial.write_text(yaml.safe_dump(to_dict(config), sort_keys=False))
    metrics_path, summary_path = run_dir / "metrics.jsonl", run_dir / "summary.json"
    last_path, best_path = run_dir / "last.ckpt", run_dir / "best.ckpt"
    if writer:
        _trim_metrics(metrics_path, prepared.start_epoch)

    parallel = prepared.parallel
    trainable = trainable_names(prepared.params, prepared.learnable_blocks)
    sgd = make_sgd(config.optim, prepared.params, trainable)
    if prepared.opt_state is None:
        prepared.opt_state = sgd.init(prepared.params)
    frozen_state = ()
    if config.transfer is not None and config.transfer.frozen_bn == "freeze":
        frozen_state = tuple(sorted(block for block in prepared.state if block not in prepared.learnable_blocks))
    train_step = make_train_step(prepared.model_config, sgd, config.augment)
    dropout = config.augment.enabled and config.augment.missing_joints > 0
    patterns = missing_patterns(prepared.train.mask) if dropout else None
    if dropout and len(patterns) == 0:
        raise TrainingError(f"{config.data.path}: augment.missing_joints draws from the training set's incomplete "
                            "samples, and it has none (build it with preprocess.partial: true)")
    params = parallel.replicate(prepared.params)
    state = parallel.replicate(prepared.state)
    opt_state = parallel.replicate(prepared.opt_state)

    data = config.data
    steps_per_epoch = num_train_batches(len(prepared.train), data.batch_size, data.drop_last)
    base_key = jax.random.key(config.seed)
    step = prepared.step
    step_losses: list[float] = []
    last_val: dict[str, float] = {}
    rates: list[float] = []
    started = time.perf_counter()

    def diverged(value: float, at_step: int, epoch: int, batch: int) -> TrainingDiverged:
        kept = (f"the last good checkpoint is {last_path} (epoch {epochs_done})"
                if last_path.exists() else "no checkpoint had been written yet")
        if writer:
            _write_json(summary_path, {"status": "diverged", "step": at_step, "epoch": epoch + 1, "loss": value,
                                       "last_checkpoint": str(last_path) if last_path.exists() else None})
        return TrainingDiverged(
            f"loss is {value} at step {at_step} (epoch {epoch + 1}, batch {batch + 1} of {steps_per_epoch}); "
            f"training stopped; {kept}"
        )

    epochs_done = prepared.start_epoch
    if writer:
        _write_json(summary_path, {"status": "running", "epochs": config.epochs, "epochs_done": epochs_done})
    for epoch in range(prepared.start_epoch, config.epochs):
        lr_value = learning_rate(config.optim, epoch)
        lr = jnp.float32(lr_value)
        epoch_key = jax.random.fold_in(base_key, epoch)
        order = train_batch_indices(len(prepared.train), data.batch_size, seed=config.seed, epoch=epoch,
                                    drop_last=data.drop_last)
        loss_sum = correct_sum = seen = 0.0
        pending = None
        first_step_done = None
        with Progress(steps_per_epoch * data.batch_size, f"epoch {epoch + 1}/{config.epochs}", unit="samples",
                      enabled=config.progress) as bar:
            epoch_train = prepared.train if not dropout else drop_missing_joints(
                prepared.train, patterns, config.augment.missing_joints, seed=config.seed, epoch=epoch)
            batches = iterate(epoch_train, order, data.batch_size, prefetch=data.prefetch,
                              place=parallel.place_batch, pad=False)
            for batch_index, batch in enumerate(batches):
                key = jax.random.fold_in(epoch_key, batch_index)
                params, new_state, opt_state, metrics = train_step(params, state, opt_state, batch.x, batch.labels, lr, key)
                state = keep_state_blocks(new_state, state, frozen_state)
                # Read the previous step's loss only now, so the host never stalls the device pipeline.
                if pending is not None:
                    loss_sum, correct_sum, seen = _account(pending, loss_sum, correct_sum, seen, step_losses, bar)
                    if not math.isfinite(step_losses[-1]):
                        batches.close()
                        raise diverged(step_losses[-1], step, epoch, batch_index - 1)
                    if first_step_done is None:
                        first_step_done = (time.perf_counter(), seen)
                step += 1
                pending = (metrics, int(batch.labels.shape[0]))
                pause_for_test(f"step {step}")
            loss_sum, correct_sum, seen = _account(pending, loss_sum, correct_sum, seen, step_losses, bar)
            if not math.isfinite(step_losses[-1]):
                raise diverged(step_losses[-1], step, epoch, steps_per_epoch - 1)
        elapsed = time.perf_counter() - (first_step_done[0] if first_step_done else bar.start)
        rate = (seen - (first_step_done[1] if first_step_done else 0)) / max(elapsed, 1e-9)
        rates.append(rate)

        last_val = evaluate_arrays(prepared.model_config, params, state, prepared.val, data.val_batch_size,
                                   parallel, data.prefetch)
        is_best = last_val["top1"] > prepared.best_val_top1
        if is_best:
            prepared.best_val_top1, prepared.best_epoch = last_val["top1"], epoch + 1
        record = {
            "epoch": epoch + 1, "step": step, "lr": lr_value,
            "train_loss": loss_sum / seen, "train_top1": 100.0 * correct_sum / seen,
            **{f"val_{name}": value for name, value in last_val.items()},
            "best_val_top1": prepared.best_val_top1, "is_best": is_best,
            "train_samples_per_s": rate, "epoch_s": time.perf_counter() - bar.start,
        }
        if writer:
            append_line(metrics_path, json.dumps(record), test_point=f"metrics epoch {epoch + 1}")
        if config.progress:
            print(f"epoch {epoch + 1}: train loss {record['train_loss']:.4f} top1 {record['train_top1']:.2f}% | "
                  f"val loss {last_val['loss']:.4f} top1 {last_val['top1']:.2f}% | "
                  f"{rate:.1f} samples/s", flush=True)
        host_params, host_state = to_host(params), to_host(state)
        if writer and is_best:
            checkpoint.save(best_path, params=host_params, state=host_state,
                            meta=_meta(prepared, epoch=epoch + 1, step=step, val=last_val))
        if writer:
            checkpoint.save(last_path, params=host_params, state=host_state, opt_state=to_host(opt_state),
                            meta=_meta(prepared, epoch=epoch + 1, step=step, val=last_val))
        epochs_done = epoch + 1

    if not last_val:  # resumed a run that had already reached config.epochs
        last_val = checkpoint.load(last_path).meta.get("val", {})
    summary = {
        "status": "completed",
        "epochs": config.epochs,
        "steps": step,
        "best_val_top1": prepared.best_val_top1,
        "best_epoch": prepared.best_epoch,
        "last_val": last_val,
        "train_samples_per_s": float(np.median(rates)) if rates else None,
        "devices": parallel.num_devices,
        "parameters": state_dict.parameter_count(prepared.model_config),
        "trainable_parameters": int(sum(np.size(leaf) for name, leaf in tree.flatten(prepared.params).items()
                                        if name in trainable)),
        "learnable_blocks": list(prepared.learnable_blocks) if prepared.learnable_blocks else "all",
        "dataset": config.data.path,
        "layout": prepared.info.layout,
        "num_classes": prepared.model_config.num_classes,
        "train_samples": len(prepared.train),
        "val_samples": len(prepared.val),
        "wall_s": time.perf_counter() - started,
        "best_checkpoint": str(best_path),
        "last_checkpoint": str(last_path),
    }
    if writer:
        _write_json(summary_path, summary)
    return RunResult(
        best_checkpoint=best_path,
        last_checkpoint=last_path,
        best_val_top1=prepared.best_val_top1,
        best_epoch=prepared.best_epoch,
        last_val_top1=float(last_val.get("top1", float("nan"))),
        metrics_path=metrics_path,
        summary_path=summary_path,
        step_losses=tuple(step_losses),
    )


def _account(pending, loss_sum, correct_sum, seen, step_losses, bar):
    metrics, count = pending
    loss, correct = float(metrics["loss"]), float(metrics["correct"])
    step_losses.append(loss)
    loss_sum += loss * count
    correct_sum += correct
    seen += count
    bar.update(count, loss=loss_sum / seen, acc=100.0 * correct_sum / seen)
    return loss_sum, correct_sum, seen


def cli_config(path: str, overrides: list[str]) -> TrainConfig:
    """The CLIs' config: YAML plus ``--set key.path=value`` overrides."""
    return load_train_config(path, [parse_override(text) for text in overrides])
