"""Scoring trained networks: a checkpoint's softmax scores on a dataset, and whether it fits one.

:mod:`jaxshift.evaluate` holds the scores and their metrics and imports no model; this module runs
the model (:func:`jaxshift.inference.apply`, its temporal-shift plans prepared once per checkpoint:
training's validation logits up to float rounding) and holds the one check that a checkpoint fits
what it is fed (:func:`fit_problems`), used by training (resume, fine-tuning), by scoring and by live
recognition (:mod:`jaxshift.stream`).
"""

from __future__ import annotations

import dataclasses
import functools
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from jaxshift import checkpoint, inference, model
from jaxshift.data import load_subset
from jaxshift.dataset import open_dataset
from jaxshift.evaluate import Scores, ScoresError
from jaxshift.model import ModelConfig
from jaxshift.skeleton import INPUT_STREAMS


@functools.lru_cache(maxsize=None)
def softmax_step(model_config: Any) -> Callable:
    """Jitted ``(params, state, plans, x: (B, M, T, V, C)) -> (B, K)`` softmax scores, ``plans`` from
    :func:`jaxshift.inference.prepare_jit` for T frames; one per model config (hashable), so every
    batch, checkpoint and dataset of that shape reuses one compiled function."""
    def step(params: Any, state: Any, plans: inference.Plans, x: jax.Array) -> jax.Array:
        logits = inference.apply(model_config, params, state, x, plans=plans)
        return jax.nn.softmax(logits.astype(jnp.float32), axis=-1)

    return jax.jit(step)


def score_arrays(
    model_config: Any,
    params: Any,
    state: Any,
    x: np.ndarray,
    labels: np.ndarray,
    sample_ids: np.ndarray,
    class_names: Sequence[str],
    *,
    batch_size: int = 64,
    name: str = "",
) -> Scores:
    """Softmax scores of ``x: (N, M, T, V, C)`` in eval mode, in batches of ``batch_size`` (the last
    one zero-padded, so one compiled function serves all batches; padding rows are dropped)."""
    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    step = softmax_step(model_config)
    model.check_input(model_config, x)  # before the plans, whose frames it checks with the model's message
    # The temporal shifts' operands depend on the weights alone: built once, not once per batch.
    plans = inference.prepare_jit(model_config, params, frames=x.shape[2])
    num_samples = len(x)
    rows = []
    for start in range(0, num_samples, batch_size):
        batch = x[start:start + batch_size]
        count = len(batch)
        if count < batch_size:
            batch = np.concatenate([batch, np.zeros((batch_size - count,) + batch.shape[1:], batch.dtype)])
        rows.append(np.asarray(step(params, state, plans, jnp.asarray(batch)))[:count])
    scores = np.concatenate(rows) if rows else np.zeros((0, len(class_names)), np.float32)
    return Scores(sample_ids, labels, scores, tuple(class_names), name)


def score_checkpoint(
    checkpoint_path: str | Path,
    dataset_path: str | Path,
    *,
    split: str | None = None,
    subset: str | None = None,
    batch_size: int = 64,
    name: str | None = None,
    stream: str | None = None,
) -> Scores:
    """Scores of a checkpoint on a group dataset: all samples (``split=None``) or the samples that
    ``splits/<split>`` assigns to ``subset`` (e.g. split="subjects", subset="val").

    The checkpoint's class names (``meta["class_names"]``) and joint layout (``meta["layout"]``),
    when recorded, must match the dataset's: scores in a different label space would fuse silently
    into nonsense. The dataset is read in the input stream the checkpoint was trained on
    (:func:`checkpoint_stream`); ``stream``, when given, states what the caller means to feed and is
    refused unless it is that stream.
    """
    checkpoint_path, dataset_path = Path(checkpoint_path), Path(dataset_path)
    if (split is None) != (subset is None):
        raise ValueError(
            f"score_checkpoint({checkpoint_path}, {dataset_path}): give both split and subset (e.g. "
            f"split='subjects', subset='val') or neither (all samples); got split={split!r}, subset={subset!r}"
        )
    loaded = checkpoint.load(checkpoint_path)
    model_config = checkpoint.model_config(loaded)
    trained_on = checkpoint_stream(loaded.meta)
    validity = checkpoint_validity_channel(loaded.meta)
    if stream is not None and stream != trained_on:
        raise ScoresError(
            f"{checkpoint_path}: the network was trained on the '{trained_on}' input stream and cannot score "
            f"'{stream}' input; score it with stream='{trained_on}' (or leave stream unset)"
        )
    with open_dataset(dataset_path) as dataset:
        info = dataset.info
        if split is None:
            # The loader selects by split; every sample is the subset "all" of a split made here.
            everything = dataclasses.replace(dataset, splits={"all": np.full(len(dataset), "all")})
            arrays = load_subset(everything, "all", "all", trained_on, validity_channel=validity)
        else:
            arrays = load_subset(dataset, split, subset, trained_on, validity_channel=validity)
    _, persons, _, joints, channels = arrays.x.shape
    wanted = ModelConfig(num_classes=len(info.class_names), num_joints=joints, num_persons=persons, in_channels=channels)
    problems = fit_problems(loaded.meta, info.layout, wanted, class_names=info.class_names)
    if problems:
        raise ScoresError(f"{checkpoint_path} on {dataset_path}: the checkpoint " + "; ".join(problems))
    return score_arrays(
        model_config, loaded.params, loaded.state, arrays.x, arrays.labels, arrays.sample_ids, info.class_names,
        batch_size=batch_size, name=name if name is not None else checkpoint_path.parent.name or checkpoint_path.stem,
    )


def checkpoint_stream(meta: dict) -> str:
    """The input stream a checkpoint was trained on (``meta["stream"]``). A checkpoint written before
    streams were recorded has none; every network then trained on joints, so that is its stream."""
    stream = meta.get("stream", "joint")
    if stream not in INPUT_STREAMS:
        raise ScoresError(f"checkpoint meta names input stream {stream!r}; known streams: {', '.join(INPUT_STREAMS)}")
    return str(stream)


def checkpoint_validity_channel(meta: dict) -> bool:
    """Whether a checkpoint's network was fed the validity mask as a last channel
    (``data.validity_channel`` of its training config; off for checkpoints that record none)."""
    return bool(meta.get("train_config", {}).get("data", {}).get("validity_channel", False))


def fit_problems(meta: Mapping[str, Any], layout: str, wanted: ModelConfig, *,
                 class_names: Sequence[str] | None = None, stream: str | None = None,
                 fed: str = "the dataset") -> list[str]:
    """What keeps a checkpoint from being fed as its user means to feed it, as phrases that follow
    "the checkpoint" (empty when it fits). Training, evaluation and live recognition share it.

    meta: the checkpoint's meta (``layout`` and ``model_config`` are read; ``class_names`` and
    ``stream`` when those are checked). layout: the joint layout of what is fed. wanted: the model
    what is fed needs (V, M and C of its arrays; K when classes are checked). ``class_names``: the
    class names the checkpoint's must match, count and names (None: not checked, e.g. when a new
    classifier replaces the checkpoint's, or live). ``stream``: the input stream the caller feeds,
    when it must be the one the checkpoint was trained on. ``fed`` names what is fed in the phrases.
    """
    problems = []
    trained_on = meta.get("layout")
    if trained_on is not None and trained_on != layout:
        problems.append(f"was trained on layout '{trained_on}' but {fed} has layout '{layout}'")
    # Read as checkpoint.model_config reads it: a field the meta leaves out has its default.
    defaults = {f.name: f.default for f in dataclasses.fields(ModelConfig) if f.default is not dataclasses.MISSING}
    saved = defaults | dict(meta.get("model_config", {}))
    for name in ("num_joints", "num_persons", "in_channels"):
        if saved.get(name) != getattr(wanted, name):
            problems.append(f"has {name}={saved.get(name)} but {fed} needs {getattr(wanted, name)}")
    names = meta.get("class_names")
    if class_names is not None and (saved.get("num_classes") != wanted.num_classes
                                    or (names is not None and list(names) != list(class_names))):
        problems.append(f"has {saved.get('num_classes')} classes {list(names or [])[:5]}... but {fed} has "
                        f"{wanted.num_classes} {list(class_names)[:5]}...")
    if stream is not None and checkpoint_stream(meta) != stream:
        problems.append(f"was trained on the '{checkpoint_stream(meta)}' input stream, not '{stream}'")
    return problems
