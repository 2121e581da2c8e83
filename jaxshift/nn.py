"""Batch norm and channel matmuls for the ``(C, V, B, T)`` compute layout.

Parameters keep the original PyTorch shapes (a BatchNorm1d over V*D features has a flat ``(V*D,)``
weight indexed ``v*D + d``); a :class:`FeatureLayout` says how such a flat vector lines up with the
compute array, so the state_dict round trip needs no reshuffling of parameters.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import Callable

import jax
import jax.numpy as jnp
from jax import lax

BN_MOMENTUM = 0.1
BN_EPS = 1e-5


@dataclass(frozen=True)
class FeatureLayout:
    """How a flat ``(F,)`` BN vector maps onto the compute array.

    to_compute: ``(F,) -> shape broadcastable against x`` (size-1 on the reduced axes).
    to_flat: the inverse, for writing batch statistics back to the flat running stats.
    reduce_axes: the axes statistics are taken over.
    """

    to_compute: Callable[[jax.Array], jax.Array]
    to_flat: Callable[[jax.Array], jax.Array]
    reduce_axes: tuple[int, ...]


def channel_layout(ndim: int = 4) -> FeatureLayout:
    """BatchNorm2d(C) on ``(C, V, B, T)``: one feature per channel, statistics over V, B, T."""
    return FeatureLayout(
        to_compute=lambda flat: flat.reshape((-1,) + (1,) * (ndim - 1)),
        to_flat=lambda array: array.reshape(-1),
        reduce_axes=tuple(range(1, ndim)),
    )


def joint_channel_layout(num_joints: int) -> FeatureLayout:
    """The spatial BatchNorm1d(V*D) on ``(D, V, B, T)``: feature ``v*D + d``, statistics over B, T."""
    return FeatureLayout(
        to_compute=lambda flat: flat.reshape(num_joints, -1).T[:, :, None, None],
        to_flat=lambda array: array[:, :, 0, 0].T.reshape(-1),
        reduce_axes=(2, 3),
    )


def person_joint_channel_layout(num_persons: int, num_joints: int) -> FeatureLayout:
    """data_bn, BatchNorm1d(M*V*C) on ``(C, V, N, M, T)``: feature ``m*V*C + v*C + c``, statistics over N, T."""
    return FeatureLayout(
        to_compute=lambda flat: flat.reshape(num_persons, num_joints, -1).transpose(2, 1, 0)[:, :, None, :, None],
        to_flat=lambda array: array[:, :, 0, :, 0].transpose(2, 1, 0).reshape(-1),
        reduce_axes=(2, 4),
    )


def batch_norm(
    x: jax.Array,
    params: dict[str, jax.Array],
    state: dict[str, jax.Array],
    layout: FeatureLayout,
    *,
    train: bool,
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """PyTorch BatchNorm semantics: train mode normalises with the biased batch variance and moves
    the running stats (momentum 0.1) with the unbiased one; eval mode uses the running stats.

    params: ``weight``, ``bias`` (F,); state: ``running_mean``, ``running_var`` (F,), ``num_batches_tracked`` ().
    """
    weight = layout.to_compute(params["weight"]).astype(x.dtype)
    bias = layout.to_compute(params["bias"]).astype(x.dtype)
    if not train:
        scale = weight * lax.rsqrt(layout.to_compute(state["running_var"]).astype(x.dtype) + BN_EPS)
        shift = bias - layout.to_compute(state["running_mean"]).astype(x.dtype) * scale
        return x * scale + shift, state
    count = 1
    for axis in layout.reduce_axes:
        count *= x.shape[axis]
    mean = jnp.mean(x, axis=layout.reduce_axes, keepdims=True)
    centred = x - mean
    # Two passes (mean, then centred squares): the one-pass E[x^2] - E[x]^2 loses digits in float32
    # when |mean| >> std, which the raw-coordinate input of data_bn often has.
    variance = jnp.mean(centred * centred, axis=layout.reduce_axes, keepdims=True)
    y = centred * (weight * lax.rsqrt(variance + BN_EPS)) + bias
    unbiased = variance * (count / max(count - 1, 1))
    running_mean = state["running_mean"]
    running_var = state["running_var"]
    new_state = {
        "running_mean": (1 - BN_MOMENTUM) * running_mean
        + BN_MOMENTUM * lax.stop_gradient(layout.to_flat(mean)).astype(running_mean.dtype),
        "running_var": (1 - BN_MOMENTUM) * running_var
        + BN_MOMENTUM * lax.stop_gradient(layout.to_flat(unbiased)).astype(running_var.dtype),
        "num_batches_tracked": state["num_batches_tracked"] + 1,
    }
    return y, new_state


# --- 1x1 convolutions: (D, C) @ (C, N) matmuls in the form XLA's CPU matmul library takes -----------
#
# On CPU, XLA hands a dot to its fast matmul library (YNNPACK) only when no operand is contracted
# over its leading axis; a dot like W^T @ dY (the input gradient of every 1x1 conv, and the forward of
# Shift_gcn's (C, D) Linear_weight) falls back to a slower kernel (docs/performance.md). So
# the (small) weight is transposed explicitly where needed, behind an optimization barrier that keeps
# XLA from folding the transpose back into the dot, and the VJP is written out to stay in that form.

def _product(weight: jax.Array, rows: jax.Array, transposed: bool) -> jax.Array:
    """``weight @ rows``, or ``weight.T @ rows`` with the transpose materialised (``rows: (C, N)``)."""
    factor = lax.optimization_barrier(weight.T) if transposed else weight
    return jnp.dot(factor, rows)


@partial(jax.custom_vjp, nondiff_argnums=(2,))
def _rows_matmul(weight: jax.Array, rows: jax.Array, transposed: bool) -> jax.Array:
    return _product(weight, rows, transposed)


def _rows_matmul_fwd(weight, rows, transposed):
    return _product(weight, rows, transposed), (weight, rows)


def _rows_matmul_bwd(transposed, residuals, grad):
    weight, rows = residuals
    # d rows = W^T @ grad with W = the (D, C) factor: for a (C, D) weight that is the weight itself.
    d_rows = _product(weight, grad, not transposed)
    d_factor = lax.dot_general(grad, rows, (((1,), (1,)), ((), ())))  # (D, C) = grad @ rows^T
    return (d_factor.T if transposed else d_factor), d_rows


_rows_matmul.defvjp(_rows_matmul_fwd, _rows_matmul_bwd)


def channel_matmul(weight: jax.Array, x: jax.Array) -> jax.Array:
    """1x1 convolution in the channels-first layout: ``weight: (D, C)`` (or (D, C, 1, 1)), ``x: (C, ...)`` -> (D, ...)."""
    weight = weight.reshape(weight.shape[0], weight.shape[1])
    out = _rows_matmul(weight, x.reshape(x.shape[0], -1), False)
    return out.reshape((weight.shape[0],) + x.shape[1:])


def channel_matmul_transposed(weight: jax.Array, x: jax.Array) -> jax.Array:
    """``x @ weight`` over the channel axis with ``weight: (C, D)`` (Shift_gcn's Linear_weight), ``x: (C, ...)``."""
    out = _rows_matmul(weight, x.reshape(x.shape[0], -1), True)
    return out.reshape((weight.shape[1],) + x.shape[1:])
