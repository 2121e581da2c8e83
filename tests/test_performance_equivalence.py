"""The fast formulations of the performance work equal the reference ones (issue 7).

* The temporal shift's interpolation-matrix frame pass and its row-gather joint pass against the
  windowed-read formulation ``reference_shift.temporal_shift_windowed``, forward and every gradient, for trained-like,
  fractional and far out-of-range positions.
* The 1x1 convolutions' library-form matmuls (explicit weight transpose, custom VJP) against plain
  ``jnp.dot`` under autodiff, forward and both gradients.
* The benchmark's FLOP count reproduces the model cost quoted in issue 7.
* The eval forward's materialised block outputs: the runtime 1 is exactly 1 for any anchor, the
  division by it is the identity bit for bit, and XLA keeps one per block in every eval program.
"""

from __future__ import annotations

from functools import lru_cache

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from experiments.benchmark import DEFAULT_CASES, forward_macs
from jaxshift import inference, model, nn, shift
from reference_shift import temporal_shift_windowed


@lru_cache(maxsize=None)
def _vjps(stride: int):
    def run(function, x, xpos, ypos, cotangent):
        out, pullback = jax.vjp(function, x, xpos, ypos)
        return (out,) + pullback(cotangent)

    fast = jax.jit(lambda *a: run(lambda x, p, q: shift.temporal_shift(x, p, q, stride=stride, gradient="autodiff"), *a))
    plain = jax.jit(lambda *a: run(lambda x, p, q: temporal_shift_windowed(x, p, q, stride=stride), *a))
    return fast, plain


@pytest.mark.parametrize("stride", [1, 2])
@pytest.mark.parametrize("xpos_scale", [1e-8, 0.9, 3.0, 40.0])  # trained-like, fractional, beyond neighbours, outside
def test_fast_temporal_shift_equals_the_windowed_formulation(stride: int, xpos_scale: float) -> None:
    rng = np.random.default_rng(stride)
    channels, joints, batch, frames = 8, 5, 3, 12
    x = jnp.asarray(rng.normal(size=(channels, joints, batch, frames)), jnp.float32)
    # Integer, fractional, negative and wholly out-of-range frame positions; xpos on both sides of 0.
    ypos = jnp.asarray([0.0, 0.3, -1.7, 2.0, -9.25, 8.5, 30.0, -30.0], jnp.float32)
    xpos = jnp.asarray(xpos_scale * rng.uniform(-1.0, 1.0, channels), jnp.float32)
    cotangent = jnp.asarray(rng.normal(size=(channels, joints, batch, frames // stride)), jnp.float32)
    fast, plain = _vjps(stride)
    got = fast(x, xpos, ypos, cotangent)
    want = plain(x, xpos, ypos, cotangent)
    for value, reference, what in zip(got, want, ("out", "grad_x", "grad_xpos", "grad_ypos")):
        np.testing.assert_allclose(np.asarray(value), np.asarray(reference), rtol=1e-5, atol=1e-5, err_msg=what)


def test_joint_pass_edge_positions_are_exact() -> None:
    """xpos exactly -1 (floor -1, weight 0), just below 1, 0 and -1e-8 give the windowed result."""
    rng = np.random.default_rng(0)
    x = jnp.asarray(rng.normal(size=(4, 6, 2, 8)), jnp.float32)
    xpos = jnp.asarray([-1.0, np.nextafter(np.float32(1.0), np.float32(0.0)), 0.0, -1e-8], jnp.float32)
    ypos = jnp.asarray([0.5, -0.5, 3.0, -2.0], jnp.float32)
    fast = shift.temporal_shift(x, xpos, ypos, stride=1)
    plain = temporal_shift_windowed(x, xpos, ypos, stride=1)
    np.testing.assert_allclose(np.asarray(fast), np.asarray(plain), rtol=1e-6, atol=1e-6)


def test_benchmark_flop_count_matches_the_issue() -> None:
    """91 M (V12), 114 M (V15), 297 M (V39), 761 M (NTU V25 M2 T64) multiply-adds per sample."""
    macs = {case.name: forward_macs(case) / 1e6 for case in DEFAULT_CASES}
    assert round(macs["hand"]) == 91
    assert round(macs["body"]) == 114
    assert round(macs["wholebody"]) == 297
    assert round(macs["ntu"]) == 761


@pytest.mark.parametrize("transposed", [False, True])
def test_channel_matmuls_equal_plain_dot_with_gradients(transposed: bool) -> None:
    rng = np.random.default_rng(7)
    in_channels, out_channels = 5, 7
    x = jnp.asarray(rng.normal(size=(in_channels, 3, 2, 4)), jnp.float32)
    shape = (in_channels, out_channels) if transposed else (out_channels, in_channels)
    weight = jnp.asarray(rng.normal(size=shape), x.dtype)
    cotangent = jnp.asarray(rng.normal(size=(out_channels, 3, 2, 4)), x.dtype)
    fast = nn.channel_matmul_transposed if transposed else nn.channel_matmul

    def plain(w, h):
        factor = w.T if transposed else w
        return (factor @ h.reshape(in_channels, -1)).reshape((out_channels,) + h.shape[1:])

    out, pullback = jax.vjp(jax.jit(fast), weight, x)
    want, want_pullback = jax.vjp(plain, weight, x)
    np.testing.assert_allclose(out, want, rtol=1e-5, atol=1e-5)
    for got, expected in zip(pullback(cotangent), want_pullback(cotangent)):
        assert got.shape == expected.shape
        np.testing.assert_allclose(got, expected, rtol=1e-5, atol=1e-5)


def test_runtime_one_is_exactly_one_for_every_anchor() -> None:
    anchors = jnp.asarray([0.0, -0.0, 1.5, -3e38, 1e-42, np.inf, -np.inf, np.nan], jnp.float32)
    ones = jax.jit(jax.vmap(lambda a: inference.runtime_one(a[None])))(anchors)
    assert ones.dtype == jnp.float32
    np.testing.assert_array_equal(np.asarray(ones), np.ones(anchors.shape, np.float32))
    assert inference.runtime_one(jnp.zeros((2, 3), jnp.bfloat16)).dtype == jnp.bfloat16


def test_materialise_is_the_identity_bit_for_bit() -> None:
    # No subnormals: XLA's CPU kernels flush them to zero in every op, this one no differently.
    values = np.asarray([0.0, -0.0, 1.0, -2.5, 1.2e-38, 3e38, np.inf, -np.inf, np.nan], np.float32)
    values = np.concatenate([values, np.random.default_rng(0).normal(size=55).astype(np.float32)])
    out = jax.jit(lambda x, anchor: inference.materialise(x, inference.runtime_one(anchor)))(values, jnp.asarray([np.nan]))
    np.testing.assert_array_equal(np.asarray(out).view(np.int32), values.view(np.int32))


def test_eval_forward_divides_once_per_block_even_with_constant_parameters() -> None:
    """The division that materialises each block's output (docs/performance.md) is anchored
    on the input, so XLA keeps it whether the parameters are arguments (the eval forward) or
    constants (the live decider's programs); nothing else in an eval forward divides."""
    config = model.ModelConfig(num_classes=3, num_joints=3, num_persons=1)
    params, state = model.init(jax.random.PRNGKey(0), config)
    x = jnp.zeros((1, 1, 8, 3, 3), jnp.float32)

    def divides(function, *arguments) -> int:
        return function.lower(*arguments).compile().as_text().count(" divide(")

    with_arguments = jax.jit(lambda p, x: inference.apply(config, p, state, x))
    with_constants = jax.jit(lambda x: inference.apply(config, params, state, x))
    head = jax.jit(lambda x: inference.apply_head(config, params, state, x, blocks=4))
    assert divides(with_arguments, params, x) == len(model.block_specs())
    assert divides(with_constants, x) == len(model.block_specs())
    assert divides(head, x) == 4
    # The paper's model itself stays plain: the trick lives in jaxshift.inference only.
    assert divides(jax.jit(lambda p, x: model.apply(config, p, state, x, train=False)[0]), params, x) == 0
