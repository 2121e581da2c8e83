"""SGD exactly as the original Shift-GCN recipe runs it, with frozen parameters and step-decay schedule.

PyTorch's SGD (dampening 0), per parameter p with gradient g, weight decay wd, momentum m:

    d   = g + wd * p
    buf = d                      (first step)     buf = m * buf + d   (later steps)
    p   = p - lr * (d + m * buf)  (nesterov)       p = p - lr * buf    (plain momentum)

The buffer starts at zero, so ``m * 0 + d`` gives the first-step rule exactly (0 * m + d == d in
floating point), and no step counter is needed.

Weight decay is chosen per parameter by its '.'-joined name (``l1.gcn1.Linear_weight``), first
matching ``fnmatch`` pattern wins, like the original ``main.py``: 1e-3 for ``*Linear_weight``, 0 for
``*Feature_Mask``, 1e-4 for everything else, biases, batch-norm affine and shift positions included
(reference section 6).

Frozen parameters are not in the optimiser at all: they get no momentum buffer and no weight
decay (a decayed frozen weight would move), so they stay bit-identical, as ``requires_grad=False``
parameters do in PyTorch. ``trainable`` is that gradient mask, a static set of names.
"""

from __future__ import annotations

import fnmatch
from dataclasses import dataclass, field
from typing import Any, Iterable, Mapping

import jax
import jax.numpy as jnp

from jaxshift import tree

DEFAULT_WEIGHT_DECAY: dict[str, float] = {"*Linear_weight": 1e-3, "*Feature_Mask": 0.0}


@dataclass(frozen=True)
class OptimConfig:
    """SGD and its schedule.

    weight_decay: name pattern -> decay, first match wins; names matching none get default_weight_decay.
    steps: epochs (0-based) at which the learning rate is multiplied by ``gamma``; an epoch counts a
    milestone once it has reached it, as in the original (lr = lr0 * gamma ** #{s <= epoch}).
    warmup_epochs: linear warm-up over the first epochs, lr0 * (epoch + 1) / warmup_epochs, as the
    original's ``warm_up_epoch`` (0 = none, the recipe's value).
    """

    lr: float = 0.1
    momentum: float = 0.9
    nesterov: bool = True
    weight_decay: dict[str, float] = field(default_factory=lambda: dict(DEFAULT_WEIGHT_DECAY))
    default_weight_decay: float = 1e-4
    steps: tuple[int, ...] = ()
    gamma: float = 0.1
    warmup_epochs: int = 0

    def __post_init__(self) -> None:
        if self.lr <= 0:
            raise ValueError(f"lr must be > 0, got {self.lr}")
        if not 0.0 <= self.momentum < 1.0:
            raise ValueError(f"momentum must be in [0, 1), got {self.momentum}")
        if self.nesterov and self.momentum == 0.0:
            raise ValueError("nesterov needs momentum > 0 (as in PyTorch)")
        if list(self.steps) != sorted(set(self.steps)) or any(step < 0 for step in self.steps):
            raise ValueError(f"steps must be increasing non-negative epochs, got {list(self.steps)}")
        if self.warmup_epochs < 0:
            raise ValueError(f"warmup_epochs must be >= 0, got {self.warmup_epochs}")
        for pattern, decay in {**self.weight_decay, "<default>": self.default_weight_decay}.items():
            if decay < 0:
                raise ValueError(f"weight decay for '{pattern}' must be >= 0, got {decay}")


def learning_rate(config: OptimConfig, epoch: int) -> float:
    """The learning rate of 0-based ``epoch``, set once at the start of the epoch like the original."""
    if epoch < config.warmup_epochs:
        return config.lr * (epoch + 1) / config.warmup_epochs
    return config.lr * config.gamma ** sum(1 for step in config.steps if epoch >= step)


def weight_decay_for(name: str, config: OptimConfig) -> float:
    for pattern, decay in config.weight_decay.items():
        if fnmatch.fnmatchcase(name, pattern):
            return decay
    return config.default_weight_decay


def trainable_names(params: Mapping[str, Any], learnable_blocks: Iterable[str] | None) -> frozenset[str]:
    """Parameter names under the top-level ``learnable_blocks`` (all names when None): the gradient mask."""
    names = tree.flatten(params)
    if learnable_blocks is None:
        return frozenset(names)
    blocks = tuple(learnable_blocks)
    unknown = [block for block in blocks if block not in params]
    if unknown:
        raise KeyError(f"no parameter block(s) {unknown}; the model has {list(params)}")
    return frozenset(name for name in names if name.split(".", 1)[0] in blocks)


@dataclass(frozen=True)
class SGD:
    """The optimiser for one parameter tree: decays[i] belongs to names[i], the trainable parameters.

    Hashable and static, so a jitted train step can close over it.
    """

    names: tuple[str, ...]
    decays: tuple[float, ...]
    momentum: float = 0.9
    nesterov: bool = True

    def init(self, params: Mapping[str, Any]) -> dict:
        """Optimiser state ``{"momentum": sub-tree of params holding the trainable leaves}``, zeros."""
        flat = tree.flatten(params)
        return {"momentum": tree.unflatten({name: jnp.zeros_like(flat[name]) for name in self.names})}

    def update(self, params: Mapping[str, Any], grads: Mapping[str, Any], opt_state: Mapping[str, Any],
               lr: jax.Array | float) -> tuple[dict, dict]:
        """One SGD step -> (new params, new opt_state); frozen leaves are returned untouched."""
        flat_params = tree.flatten(params)
        flat_grads = tree.flatten(grads)
        flat_buffers = tree.flatten(opt_state["momentum"])
        new_params = dict(flat_params)
        new_buffers = {}
        for name, decay in zip(self.names, self.decays):
            param = flat_params[name]
            direction = flat_grads[name] + decay * param if decay else flat_grads[name]
            buffer = self.momentum * flat_buffers[name] + direction
            step = direction + self.momentum * buffer if self.nesterov else buffer
            new_params[name] = (param - lr * step).astype(param.dtype)
            new_buffers[name] = buffer
        return tree.unflatten(new_params), {"momentum": tree.unflatten(new_buffers)}


def make_sgd(config: OptimConfig, params: Mapping[str, Any], trainable: Iterable[str] | None = None) -> SGD:
    """SGD for ``params``, updating only ``trainable`` names (all when None), per-name decay from config."""
    flat = tree.flatten(params)
    chosen = set(flat) if trainable is None else set(trainable)
    unknown = sorted(chosen - set(flat))
    if unknown:
        raise KeyError(f"trainable names not in the parameters: {unknown[:5]}")
    # Sorted, so the same parameters give an equal (cache-hitting) SGD whatever order the tree came in
    # (jit outputs and loaded checkpoints order dict keys differently).
    names = tuple(sorted(chosen))
    return SGD(
        names=names,
        decays=tuple(weight_decay_for(name, config) for name in names),
        momentum=config.momentum,
        nesterov=config.nesterov,
    )
