"""Evaluation-mode forward passes, prepared for speed; the same logits as ``model.apply(train=False)``.

Training never goes through this module. Three preparations, none of which changes a result:

* **Temporal-shift plans** (:func:`prepare`): the operands each temporal shift derives from its
  positions (interpolation matrix, joint rows and weights, :func:`jaxshift.shift.temporal_plan`)
  built once per checkpoint and window length instead of on every call.
* **Materialised block outputs** (:func:`materialise`): each block's output divided by a runtime 1,
  so that XLA computes it once instead of copying the block's tail into every consumer
  (docs/performance.md explains what it saves).
* **Head/tail splits** (:func:`apply_head`, :func:`apply_tail`): one forward as two programs, for
  running them on two devices (:mod:`jaxshift.realtime`).

    plans = prepare(config, params, frames=32)
    logits = apply(config, params, state, x, plans=plans)     # x: (N, M, 32, V, C)

    forward = jax.jit(bind(config, params, state, frames=32))  # the same, weights as constants
    logits = forward(x)
"""

from __future__ import annotations

import functools
from typing import Callable, Sequence

import jax
import jax.numpy as jnp
from jax import lax

from jaxshift import model, shift
from jaxshift.model import ModelConfig, Params, State, TemporalShift

# block name -> {"shift_in": TemporalPlan, "shift_out": TemporalPlan}
Plans = dict[str, dict[str, shift.TemporalPlan]]


# --- materialised activations ---------------------------------------------------------------------
#
# XLA's CPU fusion copies a cheap elementwise producer into every consumer. A Shift-GCN block ends in
# batch norm, the residual add and ReLU, and its output has three consumers in the next block (the
# spatial shift's gather, the gcn's and the block's residual adds), so the tails of several blocks
# were recomputed inside each gather fusion, per gathered element. `lax.optimization_barrier` does not
# survive to XLA's fusion pass. A division does: XLA does not copy an op it counts as expensive into
# several consumers. Dividing by a 1 that XLA cannot prove is 1 makes the block output one buffer.

def runtime_one(anchor: jax.Array) -> jax.Array:
    """A float scalar exactly 1, computed from ``anchor``'s first element so that XLA cannot fold it
    while ``anchor`` is a runtime value (a compile-time constant anchor folds away, and
    :func:`materialise` with it). 1 for every anchor value, NaN and infinities included."""
    value = lax.stop_gradient(anchor.reshape(-1)[0])
    return jnp.where(jnp.isfinite(value), jnp.sign(jnp.abs(value) + 1), 1).astype(anchor.dtype)


def materialise(x: jax.Array, one: jax.Array) -> jax.Array:
    """``x`` itself (``x / 1`` is exact for every float, -0, NaN and infinities included), as one
    buffer that XLA computes once instead of fusing its producers into each consumer. ``one`` comes
    from :func:`runtime_one`. Inference only: in a training step the division's gradient is a second
    division, which made the step slower."""
    return x / one


# --- temporal-shift plans -------------------------------------------------------------------------

def prepare(config: ModelConfig, params: Params, *, frames: int) -> Plans:
    """Every temporal shift's plan for windows of ``frames`` frames (``frames`` a positive multiple of 4).

    Pure and jittable with ``config`` and ``frames`` static; :func:`apply` with these plans gives the
    logits of the plain forward up to how XLA fuses the same operations (~1e-7 relative).
    """
    if frames <= 0 or frames % model.TEMPORAL_DOWNSAMPLING:
        raise ValueError(f"prepare: frames must be a positive multiple of {model.TEMPORAL_DOWNSAMPLING}, got {frames}")
    plans: Plans = {}
    length = frames
    for spec in model.block_specs(config.in_channels):
        tcn = params[spec.name]["tcn1"]
        plans[spec.name] = {
            name: shift.temporal_plan(tcn[name]["xpos"], tcn[name]["ypos"], num_joints=config.num_joints,
                                      frames=length, stride=stride, dtype=tcn[name]["ypos"].dtype)
            for name, stride in (("shift_in", 1), ("shift_out", spec.stride))
        }
        length //= spec.stride
    return plans


def _planned_shift(config: ModelConfig, plans: dict[str, shift.TemporalPlan] | None) -> TemporalShift:
    if plans is None:
        return model.learned_temporal_shift(config)

    def temporal_shift(name: str, positions: Params, x: jax.Array, stride: int) -> jax.Array:
        return shift.apply_temporal_plan(x, plans[name])
    return temporal_shift


def _blocks(config: ModelConfig, params: Params, state: State, h: jax.Array, specs: Sequence[model.BlockSpec],
            plans: Plans | None, one: jax.Array) -> jax.Array:
    for spec in specs:
        shift_of_block = _planned_shift(config, None if plans is None else plans[spec.name])
        h, _ = model.block(config, spec, params[spec.name], state[spec.name], h, train=False,
                           temporal_shift=shift_of_block)
        h = materialise(h, one)
    return h


def apply(config: ModelConfig, params: Params, state: State, x: jax.Array, *,
          plans: Plans | None = None) -> jax.Array:
    """Eval-mode logits ``(N, K)`` for ``x: (N, M, T, V, C)``, the same as
    ``model.apply(config, params, state, x, train=False)[0]``; with ``plans`` from :func:`prepare`
    (for this T) the temporal shifts reuse them. Pure and jittable with ``config`` static."""
    h, _ = model.stem(config, params, state, x, False)
    # Anchored on the input, so the 1 stays a runtime value even where params are compile-time constants.
    h = _blocks(config, params, state, h, model.block_specs(config.in_channels), plans, runtime_one(x))
    return model.classify(config, params, h)[1]


def prepare_jit(config: ModelConfig, params: Params, *, frames: int) -> Plans:
    """:func:`prepare` run as one compiled program (eagerly it dispatches hundreds of small ops), on
    the device that holds ``params``."""
    return _jitted_prepare(config, frames)(params)


@functools.lru_cache(maxsize=None)
def _jitted_prepare(config: ModelConfig, frames: int):
    return jax.jit(functools.partial(prepare, config, frames=frames))


def bind(config: ModelConfig, params: Params, state: State, *, frames: int) -> Callable[[jax.Array], jax.Array]:
    """``x: (N, M, frames, V, C) -> logits (N, K)``: :func:`apply` with ``params``, ``state`` and their
    plans closed over. Jitted, XLA takes them as constants and folds what depends on them alone (the
    eval batch norms' scales); the form the live paths compile (:mod:`jaxshift.stream`,
    :mod:`jaxshift.realtime`). Each new set of weights is a new program to compile."""
    plans = prepare_jit(config, params, frames=frames)

    def forward(x: jax.Array) -> jax.Array:
        return apply(config, params, state, x, plans=plans)
    return forward


def _check_split(blocks: int) -> None:
    count = len(model.block_specs())
    if isinstance(blocks, bool) or not isinstance(blocks, int) or not 0 <= blocks <= count:
        raise ValueError(f"blocks must be an int from 0 to {count}, got {blocks!r}")


def apply_head(config: ModelConfig, params: Params, state: State, x: jax.Array, *, blocks: int,
               plans: Plans | None = None) -> jax.Array:
    """``x: (N, M, T, V, C)`` through data_bn and the first ``blocks`` blocks: the activations
    ``(C', V, N*M, T')`` in the internal layout. ``apply_tail(..., apply_head(..., x, blocks=k),
    blocks=k)`` is :func:`apply` up to float rounding."""
    _check_split(blocks)
    h, _ = model.stem(config, params, state, x, False)
    return _blocks(config, params, state, h, model.block_specs(config.in_channels)[:blocks], plans, runtime_one(x))


def apply_tail(config: ModelConfig, params: Params, state: State, h: jax.Array, *, blocks: int,
               plans: Plans | None = None) -> jax.Array:
    """The rest of :func:`apply_head`: blocks ``blocks + 1`` to 10, pooling and fc on
    ``h: (C', V, N*M, T')`` -> logits ``(N, K)``."""
    _check_split(blocks)
    h = _blocks(config, params, state, h, model.block_specs(config.in_channels)[blocks:], plans, runtime_one(h))
    return model.classify(config, params, h)[1]
