"""Training: preparing a run and :func:`fit`, the loop of pre-training and transfer learning.

    config = load_train_config("experiments/configs/finetune_body.yaml")    # jaxshift.train_config
    result = fit(config, Path("runs/finetune_body"))          # resume=True continues an interrupted run

The config and the run's errors are :mod:`jaxshift.train_config`, the jitted steps :mod:`jaxshift.steps`,
the run folder's files (``config.yaml``, ``metrics.jsonl``, ``best.ckpt``, ``last.ckpt``,
``summary.json``) :mod:`jaxshift.run_folder`.

Everything the run needs is checked before the first step (the config's fields and types, the data
file, the split, T, the pre-trained checkpoint's layout and class count, the run folder), so a bad
run fails in seconds, not after the first epoch.

Reproducibility: parameter init, classifier replacement, shuffling and augmentation all derive from
``seed`` (shuffling and augmentation per epoch and batch index), and ``last.ckpt`` holds everything
else, so a resumed run computes bit for bit what an uninterrupted one computes.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxshift import checkpoint, model, state_dict, tree
from jaxshift.augment import drop_missing_joints, missing_patterns
from jaxshift.config import to_dict
from jaxshift.data import ArraySubset, iterate, load_training_data, num_train_batches, train_batch_indices
from jaxshift.files import pause_for_test
from jaxshift.optim import learning_rate, make_sgd, trainable_names
from jaxshift.parallel import DataParallel, initialize, make_data_parallel
from jaxshift.progress import Progress
from jaxshift.run_folder import RunFolder
from jaxshift.scoring import fit_problems
from jaxshift.skeleton import get_layout
from jaxshift.steps import evaluate_arrays, keep_state_blocks, make_train_step
from jaxshift.train_config import CLASSIFIER, TrainConfig, TrainingDiverged, TrainingError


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
    epoch_val: tuple[dict[str, float], ...] = ()
    """The validation metrics of every epoch this call ran (the same on every process of a multi-process run)."""


# ---------------------------------------------------------------------------------------------
# preparing a run: everything that can be wrong is found here, before anything is written
# ---------------------------------------------------------------------------------------------

@dataclass
class Prepared:
    """A run ready to train: its data (x: (N, M, T, V, C)), model, devices, and where it starts
    (epoch 0 with fresh or pre-trained weights, or last.ckpt's epoch with its optimiser state)."""

    config: TrainConfig
    folder: RunFolder
    info: Any
    train: ArraySubset
    val: ArraySubset
    model_config: model.ModelConfig
    parallel: DataParallel
    learnable_blocks: tuple[str, ...] | None
    patterns: np.ndarray | None
    """The training set's missing-joint patterns that augment.missing_joints draws from (None: off)."""
    params: Any = None
    state: Any = None
    opt_state: Any = None
    start_epoch: int = 0
    step: int = 0
    best_val_top1: float = -1.0
    best_epoch: int = 0


def prepare(config: TrainConfig, run_dir: str | Path, resume: bool) -> Prepared:
    """Check ``config`` against its data, checkpoints and run folder (TrainingError naming what does
    not fit) and load what the run starts from; nothing is written. Joins the multi-process job
    first (``parallel.distributed``), before anything starts JAX's backend."""
    initialize(config.parallel)
    folder = RunFolder(run_dir)
    folder.check(config, resume)
    info, train, val = load_training_data(config.data)
    model_config = _model_config(config, info, train)
    parallel = _data_parallel(config, len(train))
    learnable = config.transfer.learnable_blocks() if config.transfer else None
    prepared = Prepared(config, folder, info, train, val, model_config, parallel, learnable,
                        _missing_patterns(config, train))
    if resume and folder.last_path.exists():
        _resume_from(prepared, folder.load_last())
        _check_processes_agree(prepared)
        return prepared
    if resume:
        print(f"{folder.path}: no last.ckpt (the run stopped before its first epoch ended); starting it again at epoch 1",
              file=sys.stderr)
    _initial_weights(prepared)
    return prepared


def _check_processes_agree(prepared: Prepared) -> None:
    """A resumed multi-process run: TrainingError unless every process read the same last.ckpt
    counters (each needs the run folder: a shared file system, or last.ckpt copied to every host)."""
    if jax.process_count() == 1:
        return
    from jax.experimental import multihost_utils

    mine = np.array([prepared.start_epoch, prepared.step], np.int64)
    everyone = np.asarray(multihost_utils.process_allgather(mine))
    if not (everyone == mine).all():
        raise TrainingError(f"{prepared.folder.last_path}: the processes resume from different checkpoints "
                            f"(epoch, step per process: {everyone.tolist()}); give every host the same run folder")


def _model_config(config: TrainConfig, info: Any, train: ArraySubset) -> model.ModelConfig:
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
    return model.ModelConfig(
        num_classes=len(info.class_names), num_joints=joints, num_persons=persons, in_channels=channels,
        shift_gradient=config.model.shift_gradient,
    )


def _data_parallel(config: TrainConfig, train_samples: int) -> DataParallel:
    parallel = make_data_parallel(config.parallel)
    parallel.check_batch_size(config.data.batch_size, "data.batch_size")
    parallel.check_batch_size(config.data.val_batch_size, "data.val_batch_size")
    if not config.data.drop_last and train_samples % config.data.batch_size % parallel.num_devices:
        raise TrainingError(
            f"the last training batch ({train_samples % config.data.batch_size} samples) does not split over "
            f"{parallel.num_devices} devices; use drop_last: true"
        )
    return parallel


def _missing_patterns(config: TrainConfig, train: ArraySubset) -> np.ndarray | None:
    if not (config.augment.enabled and config.augment.missing_joints > 0):
        return None
    patterns = missing_patterns(train.mask)
    if len(patterns) == 0:
        raise TrainingError(f"{config.data.path}: augment.missing_joints draws from the training set's incomplete "
                            "samples, and it has none (build it with preprocess.partial: true)")
    return patterns


def _check_checkpoint_fits(ckpt_path: Path, meta: dict, info: Any, model_config: model.ModelConfig,
                           *, require_classes: bool, what: str, stream: str) -> None:
    problems = fit_problems(meta, info.layout, model_config,
                            class_names=info.class_names if require_classes else None, stream=stream)
    if problems:
        hint = ""
        if any(" classes " in problem for problem in problems):
            hint = ("; set transfer.new_classifier: true to replace the classifier" if what.startswith("the pre-trained")
                    else "; use a new --run-dir for a different dataset")
        raise TrainingError(f"{ckpt_path}: {what} " + "; ".join(problems) + hint)


def _resume_from(prepared: Prepared, ckpt: checkpoint.Checkpoint) -> None:
    """Continue from the run's last.ckpt: its weights, optimiser state, counters and best epoch."""
    last = prepared.folder.last_path
    _check_checkpoint_fits(last, ckpt.meta, prepared.info, prepared.model_config, require_classes=True,
                           what="the run's last.ckpt", stream=prepared.config.data.stream)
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


def _initial_weights(prepared: Prepared) -> None:
    """A fresh init from ``seed`` (pre-training), or the pre-trained checkpoint with, when asked, a
    fresh classifier from the same seed (transfer)."""
    config = prepared.config
    init_key, classifier_key = jax.random.split(jax.random.key(config.seed))
    if config.transfer is None:
        prepared.params, prepared.state = model.init(init_key, prepared.model_config)
        return
    source = Path(config.transfer.checkpoint)
    if not source.exists():
        raise TrainingError(f"transfer.checkpoint {source}: no such file")
    ckpt = checkpoint.load(source)
    _check_checkpoint_fits(source, ckpt.meta, prepared.info, prepared.model_config,
                           require_classes=not config.transfer.new_classifier,
                           what="the pre-trained checkpoint", stream=config.data.stream)
    params = {block: value for block, value in ckpt.params.items()}
    if config.transfer.new_classifier:
        fresh, _ = model.init(classifier_key, prepared.model_config)
        params[CLASSIFIER] = fresh[CLASSIFIER]
    prepared.params, prepared.state = params, ckpt.state


def checkpoint_meta(prepared: Prepared, *, epoch: int, step: int, val: dict) -> dict:
    """The meta of the run's checkpoints after ``epoch`` (counted from 1) and ``step``: what scoring,
    live use and resume read back (model config, layout, classes, stream, the resolved config)."""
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
    }


# ---------------------------------------------------------------------------------------------
# the run
# ---------------------------------------------------------------------------------------------

@dataclass
class _Loop:
    """What the loop carries from epoch to epoch: the (replicated) trees and the counters."""

    params: Any
    state: Any
    opt_state: Any
    step: int
    epochs_done: int
    steps_per_epoch: int
    frozen_state: tuple[str, ...]
    """Blocks whose BN statistics stay as they were (transfer.frozen_bn: freeze)."""
    step_losses: list[float] = field(default_factory=list)
    rates: list[float] = field(default_factory=list)
    last_val: dict[str, float] = field(default_factory=dict)
    epoch_val: list[dict[str, float]] = field(default_factory=list)


@dataclass
class _Epoch:
    """One epoch's training: its learning rate, running sums and throughput."""

    lr: float
    started: float = 0.0
    loss_sum: float = 0.0
    correct_sum: float = 0.0
    seen: float = 0.0
    rate: float = 0.0

    def account(self, pending: tuple[dict, int], step_losses: list[float], bar: Progress) -> float:
        """Add a finished step's ``(metrics, batch size)``; returns its loss (also appended to ``step_losses``)."""
        metrics, count = pending
        loss, correct = float(metrics["loss"]), float(metrics["correct"])
        step_losses.append(loss)
        self.loss_sum += loss * count
        self.correct_sum += correct
        self.seen += count
        bar.update(count, loss=self.loss_sum / self.seen, acc=100.0 * self.correct_sum / self.seen)
        return loss


def fit(config: TrainConfig, run_dir: Path, *, resume: bool = False) -> RunResult:
    """Train ``config`` into ``run_dir`` (or continue its last.ckpt with ``resume``) and return the outcome.

    Raises ConfigError / DataError / TrainingError before training when something does not fit, and
    TrainingDiverged (naming the step) when the loss stops being finite. summary.json says
    ``running`` while it trains and ``interrupted`` after Ctrl-C (resume from last.ckpt).
    """
    try:
        return _fit(config, Path(run_dir), resume)
    except KeyboardInterrupt:
        RunFolder(run_dir).write_interrupted(config.epochs)
        raise


def _fit(config: TrainConfig, run_dir: Path, resume: bool) -> RunResult:
    prepared = prepare(config, run_dir, resume)
    folder = prepared.folder
    folder.start(config, keep_epochs=prepared.start_epoch)
    trainable = trainable_names(prepared.params, prepared.learnable_blocks)
    sgd = make_sgd(config.optim, prepared.params, trainable)
    if prepared.opt_state is None:
        prepared.opt_state = sgd.init(prepared.params)
    frozen_state = ()
    if config.transfer is not None and config.transfer.frozen_bn == "freeze":
        frozen_state = tuple(sorted(block for block in prepared.state if block not in prepared.learnable_blocks))
    replicate = prepared.parallel.replicate
    loop = _Loop(replicate(prepared.params), replicate(prepared.state), replicate(prepared.opt_state),
                 step=prepared.step, epochs_done=prepared.start_epoch, frozen_state=frozen_state,
                 steps_per_epoch=num_train_batches(len(prepared.train), config.data.batch_size, config.data.drop_last))
    train_step = make_train_step(prepared.model_config, sgd, config.augment)
    started = time.perf_counter()
    folder.write_summary({"status": "running", "epochs": config.epochs, "epochs_done": loop.epochs_done})
    for epoch in range(prepared.start_epoch, config.epochs):
        trained = _train_epoch(prepared, loop, train_step, epoch)
        _finish_epoch(prepared, loop, epoch, trained)
    if not loop.last_val:  # resumed a run that had already reached config.epochs
        loop.last_val = folder.load_last().meta.get("val", {})
    folder.write_summary(_summary(prepared, loop, trainable, started))
    return RunResult(
        best_checkpoint=folder.best_path,
        last_checkpoint=folder.last_path,
        best_val_top1=prepared.best_val_top1,
        best_epoch=prepared.best_epoch,
        last_val_top1=float(loop.last_val.get("top1", float("nan"))),
        metrics_path=folder.metrics_path,
        summary_path=folder.summary_path,
        step_losses=tuple(loop.step_losses),
        epoch_val=tuple(loop.epoch_val),
    )


def _train_epoch(prepared: Prepared, loop: _Loop, train_step: Any, epoch: int) -> _Epoch:
    """Epoch ``epoch`` (from 0) of SGD steps on ``loop``'s trees; TrainingDiverged on a non-finite loss."""
    config, data = prepared.config, prepared.config.data
    trained = _Epoch(lr=learning_rate(config.optim, epoch))
    lr = jnp.float32(trained.lr)
    epoch_key = jax.random.fold_in(jax.random.key(config.seed), epoch)
    order = train_batch_indices(len(prepared.train), data.batch_size, seed=config.seed, epoch=epoch,
                                drop_last=data.drop_last)
    pending = None
    first_step_done = None
    with Progress(loop.steps_per_epoch * data.batch_size, f"epoch {epoch + 1}/{config.epochs}", unit="samples",
                  enabled=config.progress) as bar:
        epoch_train = prepared.train if prepared.patterns is None else drop_missing_joints(
            prepared.train, prepared.patterns, config.augment.missing_joints, seed=config.seed, epoch=epoch)
        batches = iterate(epoch_train, order, data.batch_size, prefetch=data.prefetch,
                          place=prepared.parallel.place_batch, pad=False)
        for batch_index, batch in enumerate(batches):
            key = jax.random.fold_in(epoch_key, batch_index)
            loop.params, new_state, loop.opt_state, metrics = train_step(
                loop.params, loop.state, loop.opt_state, batch.x, batch.labels, lr, key)
            loop.state = keep_state_blocks(new_state, loop.state, loop.frozen_state)
            # Read the previous step's loss only now, so the host never stalls the device pipeline.
            if pending is not None:
                if not math.isfinite(trained.account(pending, loop.step_losses, bar)):
                    batches.close()
                    raise _diverged(prepared, loop, epoch, batch_index - 1)
                if first_step_done is None:
                    first_step_done = (time.perf_counter(), trained.seen)
            loop.step += 1
            pending = (metrics, int(batch.labels.shape[0]))
            pause_for_test(f"step {loop.step}")
        if not math.isfinite(trained.account(pending, loop.step_losses, bar)):
            raise _diverged(prepared, loop, epoch, loop.steps_per_epoch - 1)
    # The throughput leaves out the first step, which waits for compilation in a fresh process.
    elapsed = time.perf_counter() - (first_step_done[0] if first_step_done else bar.start)
    trained.rate = (trained.seen - (first_step_done[1] if first_step_done else 0)) / max(elapsed, 1e-9)
    trained.started = bar.start
    return trained


def _diverged(prepared: Prepared, loop: _Loop, epoch: int, batch: int) -> TrainingDiverged:
    """The error for the last step's non-finite loss (batch ``batch`` of ``epoch``, both from 0),
    after summary.json says so."""
    folder, value = prepared.folder, loop.step_losses[-1]
    kept = (f"the last good checkpoint is {folder.last_path} (epoch {loop.epochs_done})"
            if folder.last_path.exists() else "no checkpoint had been written yet")
    folder.write_diverged(step=loop.step, epoch=epoch + 1, loss=value)
    return TrainingDiverged(
        f"loss is {value} at step {loop.step} (epoch {epoch + 1}, batch {batch + 1} of {loop.steps_per_epoch}); "
        f"training stopped; {kept}"
    )


def _finish_epoch(prepared: Prepared, loop: _Loop, epoch: int, trained: _Epoch) -> None:
    """Validate, then write the epoch's metrics line and checkpoints (best.ckpt when top-1 improved)."""
    config, data = prepared.config, prepared.config.data
    loop.rates.append(trained.rate)
    val = evaluate_arrays(prepared.model_config, loop.params, loop.state, prepared.val, data.val_batch_size,
                          prepared.parallel, data.prefetch)
    loop.last_val = val
    loop.epoch_val.append(val)
    is_best = val["top1"] > prepared.best_val_top1
    if is_best:
        prepared.best_val_top1, prepared.best_epoch = val["top1"], epoch + 1
    record = {
        "epoch": epoch + 1, "step": loop.step, "lr": trained.lr,
        "train_loss": trained.loss_sum / trained.seen, "train_top1": 100.0 * trained.correct_sum / trained.seen,
        **{f"val_{name}": value for name, value in val.items()},
        "best_val_top1": prepared.best_val_top1, "is_best": is_best,
        "train_samples_per_s": trained.rate, "epoch_s": time.perf_counter() - trained.started,
    }
    prepared.folder.append_metrics(record)
    if config.progress:
        print(f"epoch {epoch + 1}: train loss {record['train_loss']:.4f} top1 {record['train_top1']:.2f}% | "
              f"val loss {val['loss']:.4f} top1 {val['top1']:.2f}% | "
              f"{trained.rate:.1f} samples/s", flush=True)
    prepared.folder.save_checkpoints(params=loop.params, state=loop.state, opt_state=loop.opt_state, best=is_best,
                                     meta=checkpoint_meta(prepared, epoch=epoch + 1, step=loop.step, val=val))
    loop.epochs_done = epoch + 1


def _summary(prepared: Prepared, loop: _Loop, trainable: Any, started: float) -> dict[str, Any]:
    """summary.json of a completed run."""
    config, folder = prepared.config, prepared.folder
    return {
        "status": "completed",
        "epochs": config.epochs,
        "steps": loop.step,
        "best_val_top1": prepared.best_val_top1,
        "best_epoch": prepared.best_epoch,
        "last_val": loop.last_val,
        "train_samples_per_s": float(np.median(loop.rates)) if loop.rates else None,
        "devices": prepared.parallel.num_devices,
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
        "best_checkpoint": str(folder.best_path),
        "last_checkpoint": str(folder.last_path),
    }
