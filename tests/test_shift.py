"""The spatial and temporal shift operators: op-level parity, gradients, no scatter in backward."""

from __future__ import annotations

from functools import lru_cache

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from conftest import shared_path
from jaxshift import shift
from reference_shift import temporal_shift_windowed


def to_compute(x: np.ndarray) -> jax.Array:
    """Original (B, C, H=T, W=V) -> compute layout (C, V, B, T)."""
    return jnp.asarray(x).transpose(1, 3, 0, 2)


def to_original(x: jax.Array) -> np.ndarray:
    return np.asarray(x).transpose(2, 0, 3, 1)


def reference_shift(x: np.ndarray, xpos: np.ndarray, ypos: np.ndarray, stride: int) -> np.ndarray:
    """The 4-tap bilinear rule written literally from the reference doc, on (B, C, H, W), in float64."""
    B, C, H, W = x.shape
    out = np.zeros((B, C, H // stride, W))
    y_eff = ypos.astype(np.float64) + (0.5 if stride != 1 else 0.0)
    for c in range(C):
        px, py = float(xpos[c]), float(y_eff[c])
        x1, y1 = int(np.floor(px)), int(np.floor(py))
        dx, dy = px - x1, py - y1

        def tap(row: int, col: int) -> np.ndarray:
            if 0 <= row < H and 0 <= col < W:
                return x[:, c, row, col]
            return np.zeros(B)

        for h in range(H // stride):
            for w in range(W):
                r = h * stride
                out[:, c, h, w] = (
                    tap(r + y1, w + x1) * (1 - dx) * (1 - dy)
                    + tap(r + y1, w + x1 + 1) * dx * (1 - dy)
                    + tap(r + y1 + 1, w + x1) * (1 - dx) * dy
                    + tap(r + y1 + 1, w + x1 + 1) * dx * dy
                )
    return out


@lru_cache(maxsize=None)
def _vjp_function(stride: int, gradient: str):
    def run(x, xpos, ypos, cotangent):
        out, pullback = jax.vjp(lambda *a: shift.temporal_shift(*a, stride=stride, gradient=gradient), x, xpos, ypos)
        return (out,) + pullback(cotangent)

    return jax.jit(run)


@lru_cache(maxsize=None)
def _plain_vjp_function(stride: int):
    def run(x, xpos, ypos, cotangent):
        out, pullback = jax.vjp(lambda *a: temporal_shift_windowed(*a, stride=stride), x, xpos, ypos)
        return (out,) + pullback(cotangent)

    return jax.jit(run)


def _case(index: int) -> dict[str, np.ndarray]:
    data = np.load(shared_path("fixtures", "shiftgcn", "shift_op.npz"))
    prefix = f"case{index}/"
    return {name[len(prefix):]: data[name] for name in data.files if name.startswith(prefix)}


def _max_rel(got: np.ndarray, ref: np.ndarray) -> float:
    return float(np.abs(np.asarray(got, np.float64) - ref).max() / max(np.abs(ref).max(), 1e-30))


@pytest.mark.parametrize("index", range(4))
def test_temporal_shift_matches_the_original_op(index: int) -> None:
    """Forward, input gradient, kernel-rule and true position gradients, with non-trivial xpos."""
    case = _case(index)
    stride = int(case["stride"])
    args = (to_compute(case["input"]), jnp.asarray(case["xpos"]), jnp.asarray(case["ypos"]),
            to_compute(case["grad_output"]))
    out, grad_x, grad_xpos, grad_ypos = _vjp_function(stride, "reference")(*args)
    assert _max_rel(to_original(out), case["output"]) <= 1e-6
    assert _max_rel(to_original(grad_x), case["grad_input"]) <= 1e-6
    assert np.array_equal(np.asarray(grad_ypos), case["grad_ypos_kernel"])
    assert np.array_equal(np.asarray(grad_xpos), case["grad_xpos_kernel"])
    _, grad_x_true, grad_xpos_true, grad_ypos_true = _vjp_function(stride, "autodiff")(*args)
    assert np.array_equal(np.asarray(grad_x_true), np.asarray(grad_x))
    assert _max_rel(grad_xpos_true, case["grad_xpos_autodiff"]) <= 1e-5
    assert _max_rel(grad_ypos_true, case["grad_ypos_autodiff"]) <= 1e-5


POSITIONS = st.floats(min_value=-12.0, max_value=12.0, allow_nan=False, width=32)


@settings(max_examples=25, deadline=None)
@given(
    xpos=st.lists(POSITIONS, min_size=4, max_size=4),
    ypos=st.lists(POSITIONS, min_size=4, max_size=4),
    stride=st.sampled_from([1, 2]),
    seed=st.integers(0, 2**31 - 1),
)
def test_temporal_shift_forward_equals_the_literal_rule(xpos, ypos, stride, seed) -> None:
    """Any positions (negative, integer, beyond the sequence) follow the 4-tap rule with zero padding."""
    x = np.random.default_rng(seed).normal(size=(2, 4, 9, 3)).astype(np.float32)  # odd T on purpose
    xpos, ypos = np.array(xpos, np.float32), np.array(ypos, np.float32)
    cotangent = jnp.zeros((4, 3, 2, 9 // stride), jnp.float32)
    out = _vjp_function(stride, "reference")(to_compute(x), jnp.asarray(xpos), jnp.asarray(ypos), cotangent)[0]
    np.testing.assert_allclose(to_original(out), reference_shift(x, xpos, ypos, stride), atol=2e-6)


@pytest.mark.parametrize("stride", [1, 2])
def test_custom_vjp_in_autodiff_mode_equals_jax_autodiff(stride: int) -> None:
    rng = np.random.default_rng(stride)
    x = jnp.asarray(rng.normal(size=(6, 4, 3, 10)), jnp.float32)
    # Fractional, integer, negative and wholly out-of-range positions.
    ypos = jnp.asarray([0.3, -1.7, 2.0, -0.5, 13.25, -14.75], jnp.float32)
    xpos = jnp.asarray([1e-9, -1e-9, 0.6, -1.4, 2.5, 0.0], jnp.float32)
    cotangent = jnp.asarray(rng.normal(size=(6, 4, 3, 10 // stride)), jnp.float32)
    custom = _vjp_function(stride, "autodiff")(x, xpos, ypos, cotangent)
    plain = _plain_vjp_function(stride)(x, xpos, ypos, cotangent)
    for got, ref, what in zip(custom, plain, ("out", "grad_x", "grad_xpos", "grad_ypos")):
        np.testing.assert_allclose(np.asarray(got), np.asarray(ref), rtol=1e-5, atol=1e-5, err_msg=what)


def test_reference_rule_signs_and_zero_branch() -> None:
    """ypos gets 0.01*sign(true gradient), 1e-4 where a channel reads only padding; xpos gets 0."""
    rng = np.random.default_rng(0)
    x = jnp.asarray(rng.normal(size=(3, 4, 2, 8)), jnp.float32)
    ypos = jnp.asarray([0.4, -2.3, 30.0], jnp.float32)  # channel 2 is shifted out of range
    xpos = jnp.asarray([0.2, -0.7, 0.0], jnp.float32)
    cotangent = jnp.asarray(rng.normal(size=(3, 4, 2, 8)), jnp.float32)
    _, _, grad_xpos, grad_ypos = _vjp_function(1, "reference")(x, xpos, ypos, cotangent)
    _, _, _, true_ypos = _vjp_function(1, "autodiff")(x, xpos, ypos, cotangent)
    assert np.array_equal(np.asarray(grad_xpos), np.zeros(3, np.float32))
    assert np.asarray(true_ypos)[2] == 0.0
    expected = np.where(np.asarray(true_ypos) == 0, np.float32(1e-4), np.float32(0.01) * np.sign(true_ypos))
    assert np.array_equal(np.asarray(grad_ypos), expected)


@pytest.mark.parametrize("stride", [1, 2])
def test_autodiff_gradient_matches_finite_differences(stride: int) -> None:
    """Central differences in float64 for x, xpos and ypos (positions away from integer kinks)."""
    rng = np.random.default_rng(10 + stride)
    with jax.enable_x64(True):
        x = jnp.asarray(rng.normal(size=(3, 4, 2, 8)))
        xpos = jnp.asarray([0.3, -1.6, 0.45])
        ypos = jnp.asarray([0.7, -2.2, 3.35])
        weights = jnp.asarray(rng.normal(size=(3, 4, 2, 8 // stride)))

        def loss(x, xpos, ypos):
            out = shift.temporal_shift(x, xpos, ypos, stride=stride, gradient="autodiff")
            return jnp.sum(weights * out**2)

        grads = jax.grad(loss, argnums=(0, 1, 2))(x, xpos, ypos)
        step = 1e-6
        for index, argument in enumerate((x, xpos, ypos)):
            flat = np.asarray(argument).reshape(-1)
            for position in rng.choice(flat.size, size=min(6, flat.size), replace=False):
                delta = np.zeros_like(flat)
                delta[position] = step
                shifted = [x, xpos, ypos]
                shifted[index] = jnp.asarray((flat + delta).reshape(argument.shape))
                up = loss(*shifted)
                shifted[index] = jnp.asarray((flat - delta).reshape(argument.shape))
                down = loss(*shifted)
                numeric = float(up - down) / (2 * step)
                analytic = float(np.asarray(grads[index]).reshape(-1)[position])
                assert analytic == pytest.approx(numeric, rel=1e-6, abs=1e-8), (index, position)


def test_backward_passes_contain_no_scatter() -> None:
    """The point of both custom VJPs: gathers and slices only (a scatter-add is 10-20x slower on CPU)."""
    x = jnp.ones((8, 5, 2, 8))
    positions = jnp.zeros(8)
    perm = shift.channel_major_permutation(shift.original_shift_in(5, 8), 5, 8)
    for stride in (1, 2):
        for gradient in shift.SHIFT_GRADIENTS:
            jaxpr = jax.make_jaxpr(jax.grad(
                lambda x, a, b: shift.temporal_shift(x, a, b, stride=stride, gradient=gradient).sum(),
                argnums=(0, 1, 2)))(x, positions, positions)
            assert "scatter" not in str(jaxpr), (stride, gradient)
    jaxpr = jax.make_jaxpr(jax.grad(lambda x: (shift.spatial_shift(x, perm) ** 2).sum()))(x)
    assert "scatter" not in str(jaxpr)
    # ...whereas plain autodiff of the same forward does scatter (so the check above means something).
    plain = jax.make_jaxpr(jax.grad(lambda x: temporal_shift_windowed(x, positions + 0.3, positions).sum()))(x)
    assert "scatter" in str(plain)


@pytest.mark.parametrize("channels,num_joints", [(3, 15), (64, 25), (7, 4)])
def test_spatial_shift_follows_the_original_index(channels: int, num_joints: int) -> None:
    """shift_in reads joint (v + c) mod V for channel c; shift_out reads (v - d) mod V."""
    rng = np.random.default_rng(channels)
    # Original rows: (B*T, V*C) with column v*C + c.
    original = rng.normal(size=(6, num_joints * channels)).astype(np.float32)
    compute = jnp.asarray(original.reshape(6, num_joints, channels).transpose(2, 1, 0)[..., None])  # (C, V, B=6, T=1)
    for make, sign in ((shift.original_shift_in, 1), (shift.original_shift_out, -1)):
        index = make(num_joints, channels)
        assert index.dtype == np.int64
        v, c = np.divmod(np.arange(num_joints * channels), channels)
        assert np.array_equal(index, ((v + sign * c) % num_joints) * channels + c)
        expected = original[:, index].reshape(6, num_joints, channels).transpose(2, 1, 0)
        perm = shift.channel_major_permutation(index, num_joints, channels)
        got = shift.spatial_shift(compute, perm)[..., 0]
        assert np.array_equal(np.asarray(got), expected)


def test_spatial_shift_vjp_equals_autodiff() -> None:
    rng = np.random.default_rng(3)
    x = jnp.asarray(rng.normal(size=(16, 5, 3, 4)), jnp.float32)
    cotangent = jnp.asarray(rng.normal(size=(16, 5, 3, 4)), jnp.float32)
    perm = shift.channel_major_permutation(shift.original_shift_out(5, 16), 5, 16)
    _, custom = jax.vjp(lambda x: shift.spatial_shift(x, perm), x)
    _, plain = jax.vjp(lambda x: x.reshape(80, -1)[perm].reshape(x.shape), x)
    assert np.array_equal(np.asarray(custom(cotangent)[0]), np.asarray(plain(cotangent)[0]))


def test_bad_arguments_are_clear_errors() -> None:
    x = jnp.ones((4, 3, 2, 8))
    with pytest.raises(ValueError, match="stride must be 1 or 2"):
        shift.temporal_shift(x, jnp.zeros(4), jnp.zeros(4), stride=3)
    with pytest.raises(ValueError, match=r"must both be \(4,\)"):
        shift.temporal_shift(x, jnp.zeros(3), jnp.zeros(4))
    with pytest.raises(ValueError, match="shift gradient"):
        shift.temporal_shift(x, jnp.zeros(4), jnp.zeros(4), gradient="sign")
    with pytest.raises(ValueError, match="not a permutation"):
        shift.channel_major_permutation(np.tile(np.arange(4), 3), 3, 4)  # every joint reads joint 0
    with pytest.raises(ValueError, match="across channels"):
        shift.channel_major_permutation(np.zeros(12, np.int64), 3, 4)


@pytest.mark.parametrize("stride", [1, 2])
def test_precomputed_plan_gives_the_identical_forward(stride: int) -> None:
    rng = np.random.default_rng(7)
    x = jnp.asarray(rng.normal(size=(6, 5, 2, 8)), jnp.float32)
    xpos = jnp.asarray([0.0, 1e-8, -1e-8, 0.7, -2.5, 9.0], jnp.float32)  # trained-like, fractional, far out
    ypos = jnp.asarray([0.0, 0.3, -1.7, 2.0, -9.25, 30.0], jnp.float32)
    plan = shift.temporal_plan(xpos, ypos, num_joints=5, frames=8, stride=stride)
    got = shift.apply_temporal_plan(x, plan)
    want = shift.temporal_shift(x, xpos, ypos, stride=stride)
    # Taps outside the skeleton (xpos -2.5 and 9.0) get weight 0 instead of reading a zero pad row.
    np.testing.assert_array_equal(np.asarray(got), np.asarray(want))
    assert "pad" not in str(jax.make_jaxpr(lambda x: shift.apply_temporal_plan(x, plan))(x))
    np.testing.assert_allclose(np.asarray(got), np.asarray(temporal_shift_windowed(x, xpos, ypos, stride=stride)),
                               rtol=1e-6, atol=1e-6)
    with pytest.raises(ValueError, match=r"plan was built for \(C, T_in\) = \(6, 8\).*\(6, 5, 2, 4\)"):
        shift.apply_temporal_plan(x[..., :4], plan)
