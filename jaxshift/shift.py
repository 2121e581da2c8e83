"""The two shift operators of Shift-GCN, with backward passes that are gathers, never scatter-adds.

Both work in jaxshift's compute layout ``(C, V, B, T)``: channels first, then joints, the batch
(persons folded in, ``b = n*M + m``) and frames innermost. On CPU that layout keeps the spatial
shift a copy of contiguous rows and lets XLA fuse batch norm around it without transposes.

* :func:`spatial_shift` - the non-local spatial shift, a static permutation of the (channel, joint)
  rows. Its VJP applies the inverse permutation (also a gather) instead of autodiff's scatter-add.
* :func:`temporal_shift` - the adaptive temporal shift: per-channel learnable positions, bilinear
  sampling at ``(t*stride + ypos (+0.5 if strided), v + xpos)``, zero padding, floor semantics.
  The frame pass is one batched matmul per shift with a per-channel interpolation matrix; the joint
  pass is two row gathers with per-channel indices (both exact for any position, see
  docs/performance.md). Its VJP is the exact adjoint (matmuls and row gathers; no scatter), and the
  position gradient either by the
  original CUDA extension's rule (``gradient="reference"``: ypos gets ``0.01*sign(raw)``, or
  ``1e-4`` where ``raw == 0``; xpos gets 0) or as the true gradient (``gradient="autodiff"``).
* :func:`temporal_plan` / :func:`apply_temporal_plan` - the same forward split in two: the operands
  derived from the positions (interpolation matrix, joint rows) built once, e.g. per checkpoint for
  inference, then applied to every window.

xpos is computed exactly (a second, joint-axis interpolation), so the op reproduces the original
for any position values, including the op-level fixture's non-trivial xpos. In a model trained with
the reference rule xpos stays about 1e-8 and the joint-axis pass changes outputs by ~1e-8 relative.
"""

from __future__ import annotations

from functools import lru_cache, partial
from typing import Literal, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

ShiftGradient = Literal["reference", "autodiff"]
SHIFT_GRADIENTS: tuple[str, ...] = ("reference", "autodiff")

# The original extension's constraint step (applyShiftConstraint).
REFERENCE_STEP = 0.01
REFERENCE_ZERO_STEP = 1e-4


# ---------------------------------------------------------------------------------------------
# Spatial shift: static permutation of (channel, joint) rows
# ---------------------------------------------------------------------------------------------

def original_shift_in(num_joints: int, channels: int) -> np.ndarray:
    """The original ``shift_in`` buffer: ``[v*C + c] = ((v + c) mod V)*C + c``. Shape (V*C,), int64."""
    v, c = np.meshgrid(np.arange(num_joints), np.arange(channels), indexing="ij")
    return (((v + c) % num_joints) * channels + c).reshape(-1).astype(np.int64)


def original_shift_out(num_joints: int, channels: int) -> np.ndarray:
    """The original ``shift_out`` buffer: ``[v*D + d] = ((v - d) mod V)*D + d``. Shape (V*D,), int64."""
    v, d = np.meshgrid(np.arange(num_joints), np.arange(channels), indexing="ij")
    return (((v - d) % num_joints) * channels + d).reshape(-1).astype(np.int64)


def channel_major_permutation(original_index: np.ndarray, num_joints: int, channels: int) -> np.ndarray:
    """Re-express an original (joint-major, ``v*C + c``) gather index in the channel-major ``c*V + v`` order.

    Returns ``perm`` with ``out_rows = in_rows[perm]`` for rows ordered ``c*V + v``. Raises if the
    index is not a permutation that keeps each channel in place (the only kind Shift-GCN uses).
    """
    index = np.asarray(original_index, dtype=np.int64).reshape(num_joints, channels)
    source_joint, source_channel = np.divmod(index, channels)
    if not np.array_equal(source_channel, np.broadcast_to(np.arange(channels), index.shape)):
        raise ValueError("spatial shift index moves values across channels; Shift-GCN's never does")
    perm = (np.arange(channels)[:, None] * num_joints + source_joint.T).reshape(-1)
    if not np.array_equal(np.sort(perm), np.arange(perm.size)):
        raise ValueError("spatial shift index is not a permutation")
    return perm


@lru_cache(maxsize=None)
def _permutation_op(perm_bytes: bytes, size: int):
    perm = np.frombuffer(perm_bytes, dtype=np.int64)
    inverse = np.empty_like(perm)
    inverse[perm] = np.arange(size)
    perm_i32 = perm.astype(np.int32)
    inverse_i32 = inverse.astype(np.int32)

    def gather(rows: jax.Array, index: np.ndarray) -> jax.Array:
        return jnp.take(rows, index, axis=0, mode="clip", unique_indices=True)

    @jax.custom_vjp
    def permute(rows: jax.Array) -> jax.Array:
        return gather(rows, perm_i32)

    def forward(rows):
        return gather(rows, perm_i32), None

    def backward(_, grad):
        # out[i] = in[perm[i]]  =>  grad_in[j] = grad_out[inverse[j]]: a gather, not a scatter-add.
        return (gather(grad, inverse_i32),)

    permute.defvjp(forward, backward)
    return permute


def spatial_shift(x: jax.Array, perm: np.ndarray) -> jax.Array:
    """Permute the (channel, joint) rows of ``x: (C, V, B, T)``: ``out[c, v] = x[rows][perm[c*V + v]]``.

    ``perm`` is static (numpy, from :func:`channel_major_permutation`); the VJP is the inverse gather.
    """
    channels, joints = x.shape[:2]
    perm = np.asarray(perm, dtype=np.int64)
    if perm.shape != (channels * joints,):
        raise ValueError(f"permutation has shape {perm.shape}, expected ({channels * joints},) for x {x.shape}")
    rows = x.reshape(channels * joints, -1)
    return _permutation_op(perm.tobytes(), perm.size)(rows).reshape(x.shape)


# ---------------------------------------------------------------------------------------------
# Temporal shift: per-channel linear interpolation along one axis, then the other
# ---------------------------------------------------------------------------------------------

def _window_length(length_out: int, stride: int) -> int:
    # Positions read for output 0..L_out-1: k + t*stride and k + t*stride + 1.
    return stride * (length_out - 1) + 2


def _split_position(position: jax.Array, length_in: int, window: int) -> tuple[jax.Array, jax.Array]:
    """floor and fraction of per-channel positions; integer part clamped to where every tap is padding anyway."""
    # Clamping in float first keeps huge positions from overflowing the int cast; a clamped
    # channel reads only zero padding, so its fraction does not matter.
    limited = jnp.clip(position, -window - 1.0, length_in + 1.0)
    low = jnp.floor(limited)
    fraction = limited - low
    start = jnp.clip(low.astype(jnp.int32), -window, length_in)
    return start, fraction


def _broadcast_channel(values: jax.Array, ndim: int) -> jax.Array:
    return values.reshape((-1,) + (1,) * (ndim - 1))


def _sum_per_channel(values: jax.Array) -> jax.Array:
    return values.reshape(values.shape[0], -1).sum(axis=1)


def _effective_ypos(ypos, stride):
    # The original adds 0.5 to ypos for strided shifts, so stride 2 with ypos = 0 averages frames 2t, 2t+1.
    return ypos + 0.5 if stride != 1 else ypos


# --- frame axis: one batched matmul per shift with a per-channel interpolation matrix ----------------
#
# out[c, v, b, t] = sum_s x[c, v, b, s] * A[c, s, t] with A[c] holding (1 - w) at s = t*stride + floor(pos)
# and w at s + 1: exact for any position (rows outside [0, T) simply do not exist, which is the zero
# padding), and on CPU a (V*B, T) @ (T, T_out) matmul per channel beats the per-channel dynamic-slice
# gather by far at Shift-GCN's T <= 64 (docs/performance.md).

def _frame_matrices(position: jax.Array, length_in: int, stride: int, dtype) -> tuple[jax.Array, jax.Array]:
    """(A, D), both ``(C, T_in, T_out)``: the interpolation matrix and d A / d position (the tap difference)."""
    length_out = length_in // stride
    start, fraction = _split_position(position, length_in, _window_length(length_out, stride))
    source = jnp.arange(length_in, dtype=jnp.int32)[None, :, None]
    low_row = jnp.arange(length_out, dtype=jnp.int32)[None, None, :] * stride + start[:, None, None]
    weight = fraction.astype(dtype)[:, None, None]
    is_low = source == low_row
    is_high = source == low_row + 1
    zero = jnp.zeros((), dtype)
    matrix = jnp.where(is_low, 1 - weight, jnp.where(is_high, weight, zero))
    difference = is_high.astype(dtype) - is_low.astype(dtype)
    return matrix, difference


def _batched_matmul(a: jax.Array, b: jax.Array, contract: tuple[int, int]) -> jax.Array:
    """Per-channel (axis 0 of both) product contracting ``a``'s axis contract[0] with ``b``'s contract[1]."""
    return lax.dot_general(a, b, (((contract[0],), (contract[1],)), ((0,), (0,))))


def _frame_shift(x: jax.Array, matrix: jax.Array) -> jax.Array:
    """x: (C, V, B, T_in), matrix (C, T_in, T_out) -> (C, V, B, T_out)."""
    C, V, B, T = x.shape
    return _batched_matmul(x.reshape(C, V * B, T), matrix, (2, 1)).reshape(C, V, B, matrix.shape[2])


def _frame_shift_backward(grad: jax.Array, x: jax.Array, matrix: jax.Array, difference: jax.Array):
    """(grad_x, raw position gradient per channel) for :func:`_frame_shift`; two matmuls, no scatter."""
    C, V, B, T = x.shape
    grad_rows = grad.reshape(C, V * B, grad.shape[3])
    grad_x = _batched_matmul(grad_rows, matrix, (2, 2)).reshape(x.shape)
    # sum_{vb,t} grad * (x @ D): the product in the forward's form (contracting x's minor axis), which
    # XLA's CPU matmul library takes; x^T grad (contracting the long V*B axis) ran slower.
    raw = jnp.sum(grad_rows * _batched_matmul(x.reshape(C, V * B, T), difference, (2, 1)), axis=(1, 2))
    return grad_x, raw


# --- joint axis: two row gathers with per-channel indices ------------------------------------------
#
# The shift runs this pass first and the frame matmul second. The two act on different axes and are
# both linear per channel with zero padding, so they commute (exactly, up to float rounding). In this
# order XLA fuses the gathers and their weights with the batch norm that feeds them, and the frame
# matmul ends the shift, so a block's output is materialised once instead of being recomputed by each
# of its consumers (fewer ops per network; docs/performance.md). In
# training the order measured the same speed; it is used there too so both compute the same thing.
#
# Padding the joint axis by one zero row on each side, channel c's output joint v reads rows
# v + k_c and v + k_c + 1 (k_c = floor(xpos[c])), clamped into [-1, V]: every clamped index lands on
# a zero row, which is exactly the zero padding, so this is exact for any xpos. Rows are B*T floats
# long and contiguous in the (C, V, B, T) layout, so the gather is a row copy; its adjoint is the
# same gather with k negated (no scatter). Inference plans skip the padded copy: a tap outside the
# skeleton reads a clamped row with weight 0 (TemporalPlan); in training that form was slower.

def _tap_joints(shift_rows: jax.Array, joints: int, offset: int) -> jax.Array:
    """(C, V) joint ``v + shift_rows[c] + offset`` that output joint v of channel c reads (may lie outside [0, V))."""
    return jnp.arange(joints, dtype=jnp.int32)[None, :] + shift_rows[:, None] + offset


def _joint_rows(shift_rows: jax.Array, joints: int, offset: int) -> jax.Array:
    """(C*V,) rows of the joint-padded ``(C*(V+2), B*T)`` view read by output joint v of channel c:
    joint ``v + shift_rows[c] + offset``, or a zero pad row when that is outside [0, V)."""
    channels = shift_rows.shape[0]
    source = _tap_joints(shift_rows, joints, offset)
    rows = jnp.arange(channels, dtype=jnp.int32)[:, None] * (joints + 2) + jnp.clip(source, -1, joints) + 1
    return rows.reshape(-1)


def _joint_split(xpos: jax.Array, joints: int) -> tuple[jax.Array, jax.Array]:
    """(floor(xpos) as int32, fraction); beyond V + 2 every tap reads padding, so clamping is exact."""
    limited = jnp.clip(xpos, -joints - 2.0, joints + 2.0)
    low = jnp.floor(limited)
    return low.astype(jnp.int32), limited - low


def _gather_joint_rows(x: jax.Array, rows: jax.Array) -> jax.Array:
    """``x: (C, V, B, T)`` -> (C, V, B, T): row ``rows[c*V + v]`` of the joint-padded x."""
    C, V, B, T = x.shape
    padded = jnp.pad(x, ((0, 0), (1, 1), (0, 0), (0, 0))).reshape(C * (V + 2), B * T)
    return padded.at[rows].get(mode="promise_in_bounds").reshape(x.shape)


def _joint_interpolate(frames: jax.Array, low_rows: jax.Array, high_rows: jax.Array, weight: jax.Array) -> jax.Array:
    w = _broadcast_channel(weight.astype(frames.dtype), frames.ndim)
    return _gather_joint_rows(frames, low_rows) * (1 - w) + _gather_joint_rows(frames, high_rows) * w


def _joint_shift_backward(frames: jax.Array, xpos: jax.Array, grad: jax.Array, with_position: bool):
    """(grad_frames, true xpos gradient or None) of the joint pass: row gathers and sums only."""
    joints = frames.shape[1]
    shift_rows, fraction = _joint_split(xpos, joints)
    w = _broadcast_channel(fraction.astype(frames.dtype), frames.ndim)
    # Joint u took low's weight from output v = u - k and high's from v = u - k - 1.
    grad_frames = (_gather_joint_rows(grad * (1 - w), _joint_rows(-shift_rows, joints, 0))
                   + _gather_joint_rows(grad * w, _joint_rows(-shift_rows, joints, -1)))
    if not with_position:
        return grad_frames, None
    low = _gather_joint_rows(frames, _joint_rows(shift_rows, joints, 0))
    high = _gather_joint_rows(frames, _joint_rows(shift_rows, joints, 1))
    return grad_frames, _sum_per_channel(grad * (high - low))


# --- the plan: everything one shift needs beyond x, derived from its positions ---------------------

class TemporalPlan(NamedTuple):
    """The position-derived operands of one temporal shift for inference (a pytree of arrays).

    frame_matrix: ``(C, T_in, T_out)`` interpolation matrix of the frame pass. joint_low_rows,
    joint_high_rows: ``(C*V,)`` int32 rows of the *unpadded* ``(C*V, B*T)`` view that output row
    ``c*V + v`` reads for its two joint taps; joint_low_weight, joint_high_weight: ``(C*V,)`` the taps'
    weights, 0 where a tap falls outside ``[0, V)`` (its row index is then clamped in range). The zero
    weight stands for the zero padding, so no padded copy of x is made: at batch 1 that removes one
    op per shift (docs/performance.md). Built once per checkpoint by :func:`temporal_plan`
    (``jaxshift.inference.prepare``).
    """

    frame_matrix: jax.Array
    joint_low_rows: jax.Array
    joint_high_rows: jax.Array
    joint_low_weight: jax.Array
    joint_high_weight: jax.Array


def _unpadded_joint_taps(xpos: jax.Array, joints: int, dtype) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """(low rows, high rows, low weights, high weights), each ``(C*V,)``, for :class:`TemporalPlan`."""
    shift_rows, fraction = _joint_split(xpos, joints)
    weight = fraction.astype(dtype)
    channel_base = jnp.arange(shift_rows.shape[0], dtype=jnp.int32)[:, None] * joints
    taps = []
    for offset, tap_weight in ((0, 1 - weight), (1, weight)):
        source = _tap_joints(shift_rows, joints, offset)
        inside = (source >= 0) & (source < joints)
        rows = channel_base + jnp.clip(source, 0, joints - 1)
        taps.append((rows.reshape(-1), jnp.where(inside, tap_weight[:, None], jnp.zeros((), dtype)).reshape(-1)))
    (low_rows, low_weight), (high_rows, high_weight) = taps
    return low_rows, high_rows, low_weight, high_weight


def temporal_plan(
    xpos: jax.Array, ypos: jax.Array, *, num_joints: int, frames: int, stride: int = 1, dtype=jnp.float32
) -> TemporalPlan:
    """The plan of one temporal shift with positions ``xpos, ypos: (C,)`` for inputs of ``frames`` frames."""
    _check_shift_arguments(xpos.shape[0], xpos, ypos, stride, "reference", frames)
    matrix, _ = _frame_matrices(_effective_ypos(ypos, stride), frames, stride, dtype)
    return TemporalPlan(matrix, *_unpadded_joint_taps(xpos, num_joints, dtype))


def apply_temporal_plan(x: jax.Array, plan: TemporalPlan) -> jax.Array:
    """The forward of :func:`temporal_shift` from a precomputed plan; ``x: (C, V, B, T_in)`` -> (C, V, B, T_out).

    The same products in the same order as :func:`temporal_shift`, except that a joint tap outside the
    skeleton multiplies a clamped row by 0 instead of reading a zero pad row: for finite x the result
    is identical for the op alone (inside a larger jit XLA may fuse differently, ~1e-7 relative).
    Differentiable with respect to x by plain autodiff (the plan's positions are constants here).
    """
    if x.ndim != 4:
        raise ValueError(f"temporal shift expects x: (C, V, B, T), got shape {x.shape}")
    C, V, B, T = x.shape
    if plan.frame_matrix.shape[:2] != (C, T) or plan.joint_low_rows.shape != (C * V,):
        raise ValueError(
            f"temporal shift plan was built for (C, T_in) = {tuple(plan.frame_matrix.shape[:2])} and "
            f"C*V = {plan.joint_low_rows.shape[0]}, but x has shape (C, V, B, T) = {x.shape}: prepare the "
            f"model again for this window length"
        )
    rows = x.reshape(C * V, B * T)

    def tap(tap_rows: jax.Array, weight: jax.Array) -> jax.Array:
        gathered = rows.at[tap_rows].get(mode="promise_in_bounds").reshape(x.shape)
        return gathered * weight.astype(x.dtype).reshape(C, V, 1, 1)

    joints = tap(plan.joint_low_rows, plan.joint_low_weight) + tap(plan.joint_high_rows, plan.joint_high_weight)
    return _frame_shift(joints, plan.frame_matrix)


def _forward(x, xpos, ypos, stride):
    # Joints first, then frames, as in apply_temporal_plan (the passes commute; see the joint-axis notes).
    V, T = x.shape[1], x.shape[3]
    matrix, difference = _frame_matrices(_effective_ypos(ypos, stride), T, stride, x.dtype)
    shift_rows, fraction = _joint_split(xpos, V)
    joints = _joint_interpolate(x, _joint_rows(shift_rows, V, 0), _joint_rows(shift_rows, V, 1),
                                fraction.astype(x.dtype))
    out = _frame_shift(joints, matrix)
    return out, (x, joints, matrix, difference)


@partial(jax.custom_vjp, nondiff_argnums=(3, 4))
def _temporal_shift(x, xpos, ypos, stride: int, gradient: str):
    return _forward(x, xpos, ypos, stride)[0]


def _temporal_shift_fwd(x, xpos, ypos, stride, gradient):
    out, residuals = _forward(x, xpos, ypos, stride)
    return out, (residuals, xpos, ypos)


def _ypos_gradient(raw_y: jax.Array, batch: int, ypos: jax.Array, gradient: str) -> jax.Array:
    """ypos's gradient under rule ``gradient`` from its true gradient ``raw_y`` (summed over the batch)."""
    raw_y = raw_y.astype(ypos.dtype)
    if gradient == "autodiff":
        return raw_y
    # Reference rule (the CUDA extension): raw = batch mean of the true gradient; only its sign
    # survives, with a tiny positive step where the channel's gradient is exactly zero.
    raw_y = raw_y / batch
    grad_ypos = jnp.where(raw_y == 0, jnp.asarray(REFERENCE_ZERO_STEP, ypos.dtype), REFERENCE_STEP * jnp.sign(raw_y))
    return grad_ypos.astype(ypos.dtype)


def _temporal_shift_bwd(stride, gradient, saved, grad):
    (x, joints, matrix, difference), xpos, ypos = saved
    autodiff = gradient == "autodiff"
    grad_joints, raw_y = _frame_shift_backward(grad, joints, matrix, difference)
    grad_x, raw_x = _joint_shift_backward(x, xpos, grad_joints, with_position=autodiff)
    grad_xpos = raw_x.astype(xpos.dtype) if autodiff else jnp.zeros_like(xpos)
    return grad_x, grad_xpos, _ypos_gradient(raw_y, x.shape[2], ypos, gradient)


_temporal_shift.defvjp(_temporal_shift_fwd, _temporal_shift_bwd)


def _check_shift_arguments(channels: int, xpos, ypos, stride: int, gradient: str, frames: int) -> None:
    if xpos.shape != (channels,) or ypos.shape != (channels,):
        raise ValueError(f"xpos {xpos.shape} and ypos {ypos.shape} must both be ({channels},) for {channels} channels")
    if stride not in (1, 2):
        raise ValueError(f"temporal shift stride must be 1 or 2 (the original implements only these), got {stride}")
    if gradient not in SHIFT_GRADIENTS:
        raise ValueError(f"shift gradient must be one of {SHIFT_GRADIENTS}, got {gradient!r}")
    if frames < stride:
        raise ValueError(f"temporal shift with stride {stride} needs at least {stride} frames, got {frames}")


def temporal_shift(
    x: jax.Array,
    xpos: jax.Array,
    ypos: jax.Array,
    *,
    stride: int = 1,
    gradient: ShiftGradient = "reference",
) -> jax.Array:
    """The adaptive temporal shift of Shift-GCN on ``x: (C, V, B, T)`` with positions ``xpos, ypos: (C,)``.

    Returns ``(C, V, B, T // stride)``: ``out[c, v, b, t]`` is ``x[c, :, b, :]`` bilinearly sampled
    at frame ``t*stride + ypos[c] (+0.5 if stride == 2)`` and joint ``v + xpos[c]``; taps outside
    the sequence read 0. ``gradient`` picks the position gradient (module docstring).
    """
    if x.ndim != 4:
        raise ValueError(f"temporal_shift expects x: (C, V, B, T), got shape {x.shape}")
    _check_shift_arguments(x.shape[0], xpos, ypos, stride, gradient, x.shape[3])
    return _temporal_shift(x, xpos, ypos, stride, gradient)
