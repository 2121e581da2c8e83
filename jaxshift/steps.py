"""The jitted steps of training and evaluation, and evaluation of a whole subset.

    step = make_train_step(model_config, sgd, augment_config)
    params, state, opt_state, metrics = step(params, state, opt_state, x, labels, lr, key)
    val = evaluate_arrays(model_config, params, state, subset, batch_size, parallel)   # {"loss", "top1", ...}

x is (N, M, T, V, C) as :func:`jaxshift.model.apply` takes it, labels (N,) class indices. The builders are
cached on their (hashable) arguments, so every run with the same shapes reuses one compilation.
"""

from __future__ import annotations

import functools
from typing import Any

import jax
import jax.numpy as jnp

from jaxshift import inference, model, tree
from jaxshift.augment import AugmentConfig, augment
from jaxshift.data import ArraySubset, eval_batch_indices, iterate
from jaxshift.evaluate import TOPK
from jaxshift.optim import SGD
from jaxshift.parallel import DataParallel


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
