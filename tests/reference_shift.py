"""An independent formulation of the temporal shift, for tests only: per-channel windowed reads.

``jaxshift.shift.temporal_shift`` computes the frame pass as a matmul with an interpolation matrix
and the joint pass as row gathers, with a hand-written VJP. This module samples the same positions
by dynamic slices of a zero-padded input and has no custom VJP, so ``jax.grad`` through it is the
true (autodiff) gradient: the tests compare the two, forward and backward.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax


def _window_length(length_out: int, stride: int) -> int:
    # Output t reads input positions k + t*stride and k + t*stride + 1.
    return stride * (length_out - 1) + 2


def _start_and_fraction(position: jax.Array, length_in: int, window: int) -> tuple[jax.Array, jax.Array]:
    """floor and fraction per channel, the floor clamped to where every tap is padding anyway."""
    limited = jnp.clip(position, -window - 1.0, length_in + 1.0)
    low = jnp.floor(limited)
    return jnp.clip(low.astype(jnp.int32), -window, length_in), limited - low


def _windows(x: jax.Array, start: jax.Array, axis: int, window: int) -> jax.Array:
    """Per channel c (axis 0), ``x[c]`` along ``axis`` read at ``start[c] + j`` for j < window, zero outside."""
    pad = [(0, 0)] * x.ndim
    pad[axis] = (window, window)
    padded = jnp.pad(x, pad)
    inner_axis = axis - 1  # the channel axis is mapped away by vmap
    return jax.vmap(lambda row, s: lax.dynamic_slice_in_dim(row, s + window, window, axis=inner_axis))(padded, start)


def _taps(window_values: jax.Array, axis: int, length_out: int, stride: int) -> tuple[jax.Array, jax.Array]:
    """The low and high interpolation taps of every output position from the read windows."""
    if stride == 1:
        low = lax.slice_in_dim(window_values, 0, length_out, axis=axis)
        high = lax.slice_in_dim(window_values, 1, length_out + 1, axis=axis)
        return low, high
    # stride 2: the window is exactly 2*L_out long, pairs (2t, 2t+1) are the two taps of output t.
    shape = window_values.shape[:axis] + (length_out, 2) + window_values.shape[axis + 1:]
    paired = window_values.reshape(shape)
    return lax.index_in_dim(paired, 0, axis + 1, keepdims=False), lax.index_in_dim(paired, 1, axis + 1, keepdims=False)


def _shift_axis(x: jax.Array, position: jax.Array, axis: int, stride: int) -> jax.Array:
    """Interpolate ``x`` along ``axis`` at ``t*stride + position[c]`` by per-channel windowed reads."""
    length_in = x.shape[axis]
    length_out = length_in // stride
    window = _window_length(length_out, stride)
    start, fraction = _start_and_fraction(position, length_in, window)
    low, high = _taps(_windows(x, start, axis, window), axis, length_out, stride)
    weight = fraction.astype(x.dtype).reshape((-1,) + (1,) * (x.ndim - 1))
    return low * (1 - weight) + high * weight


def temporal_shift_windowed(x: jax.Array, xpos: jax.Array, ypos: jax.Array, *, stride: int = 1) -> jax.Array:
    """The temporal shift's forward on ``x: (C, V, B, T)``: frames at ``t*stride + ypos (+0.5 if
    strided)``, then joints at ``v + xpos``, both bilinear with zero padding."""
    frame_position = ypos + 0.5 if stride != 1 else ypos
    frames = _shift_axis(x, frame_position, axis=3, stride=stride)
    return _shift_axis(frames, xpos, axis=1, stride=1)
