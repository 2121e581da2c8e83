"""Model structure: config, init, parameter count for every layout, input checks, a small jitted
train step, and the original state_dict import/export."""

from __future__ import annotations

from functools import lru_cache

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import shared_path
from jaxshift import cost, inference, model, shift, state_dict
from jaxshift.config import ConfigError, build
from jaxshift.skeleton import LAYOUTS
from jaxshift.tree import flatten, unflatten

SMALL = model.ModelConfig(num_classes=5, num_joints=4, num_persons=2)


@lru_cache(maxsize=None)
def small_model() -> tuple:
    return model.init(jax.random.PRNGKey(0), SMALL)


def _count(tree) -> int:
    return sum(int(np.prod(np.shape(leaf))) for leaf in flatten(tree).values())


@pytest.mark.parametrize("layout", sorted(LAYOUTS))
@pytest.mark.parametrize("num_persons", [1, 2])
def test_parameter_count_formula_for_every_layout(layout: str, num_persons: int) -> None:
    V, K = LAYOUTS[layout].num_joints, 18
    config = model.ModelConfig(num_classes=K, num_joints=V, num_persons=num_persons)
    expected = 578112 + 3971 * V + 6 * num_persons * V + 257 * K
    assert state_dict.parameter_count(config) == expected
    assert _count(model.init(jax.random.PRNGKey(0), config)[0]) == expected


def test_parameter_counts_quoted_in_the_reference() -> None:
    for (V, M, K), count in {(25, 2, 60): 693107, (25, 2, 120): 708527, (15, 1, 50): 650617,
                             (39, 1, 18): 737841, (12, 1, 18): 630462}.items():
        assert state_dict.parameter_count(model.ModelConfig(num_classes=K, num_joints=V, num_persons=M)) == count


def test_init_structure_names_and_blocks() -> None:
    params, state = small_model()
    assert tuple(params) == model.BLOCKS
    entries = model.state_dict_entries(SMALL)
    assert len(entries) == 302
    flat_params, flat_state = flatten(params), flatten(state)
    for entry in entries:
        if entry.kind == "buffer":
            assert entry.name not in flat_params and entry.name not in flat_state
            continue
        tree = flat_params if entry.kind == "param" else flat_state
        assert tree[entry.name].shape == entry.shape, entry.name
    assert params["l1"]["gcn1"]["Linear_weight"].shape == (3, 64)
    assert params["l5"]["tcn1"]["shift_out"]["ypos"].shape == (128,)
    assert params["fc"]["weight"].shape == (5, 256)
    assert state["l1"]["gcn1"]["bn"]["running_mean"].shape == (4 * 64,)
    assert "down" in params["l1"]["gcn1"] and "down" not in params["l2"]["gcn1"]
    assert "residual" not in params["l1"] and "residual" in params["l5"] and "residual" in params["l8"]


def test_init_follows_the_original_distributions_and_is_deterministic() -> None:
    config = model.ModelConfig(num_classes=60, num_joints=25, num_persons=2)
    params, state = model.init(jax.random.PRNGKey(7), config)
    again, _ = model.init(jax.random.PRNGKey(7), config)
    other, _ = model.init(jax.random.PRNGKey(8), config)
    flat, flat_again, flat_other = flatten(params), flatten(again), flatten(other)
    assert all(np.array_equal(flat[k], flat_again[k]) for k in flat)
    assert not np.array_equal(flat["l3.gcn1.Linear_weight"], flat_other["l3.gcn1.Linear_weight"])
    assert np.std(flat["l9.gcn1.Linear_weight"]) == pytest.approx(np.sqrt(1 / 256), rel=0.05)
    assert np.std(flat["l9.tcn1.temporal_linear.weight"]) == pytest.approx(np.sqrt(2 / 256), rel=0.05)
    assert np.abs(flat["l9.tcn1.temporal_linear.bias"]).max() <= 1 / 16
    assert np.abs(flat["l9.tcn1.temporal_linear.bias"]).max() > 0.04
    assert np.abs(flat["fc.bias"]).max() <= 1 / 16
    for name, value in flat.items():
        if name.endswith("ypos"):
            assert np.abs(value).max() <= 1.0 and np.abs(value).max() > 0.5
        if name.endswith("xpos"):
            assert np.abs(value).max() <= 1e-8
        if name.endswith(("bn.weight", "bn2.weight", "down.1.weight")):
            assert np.all(value == 1.0), name
    assert not np.asarray(flatten(state)["l1.gcn1.bn.num_batches_tracked"])


def test_config_is_hashable_validated_and_buildable_from_yaml_data() -> None:
    assert hash(SMALL) == hash(model.ModelConfig(num_classes=5, num_joints=4, num_persons=2))
    with pytest.raises(ValueError, match="num_joints"):
        model.ModelConfig(num_classes=5, num_joints=0)
    with pytest.raises(ValueError, match="shift_gradient"):
        model.ModelConfig(num_classes=5, num_joints=4, shift_gradient="sign")  # type: ignore[arg-type]
    built = build(model.ModelConfig, {"num_classes": 5, "num_joints": 4, "shift_gradient": "autodiff"})
    assert built.shift_gradient == "autodiff"
    with pytest.raises(ConfigError, match="shift_gradient"):
        build(model.ModelConfig, {"num_classes": 5, "num_joints": 4, "shift_gradient": "sign"})


@pytest.mark.parametrize("frames", [6, 10, 2])
def test_frame_count_not_divisible_by_four_is_a_clear_error(frames: int) -> None:
    params, state = small_model()
    with pytest.raises(ValueError, match=f"T = {frames} frames"):
        model.apply(SMALL, params, state, jnp.zeros((1, 2, frames, 4, 3)), train=False)


def test_input_shape_mismatch_names_the_axis() -> None:
    params, state = small_model()
    with pytest.raises(ValueError, match="V \\(joints\\) is 5, the config expects 4"):
        model.apply(SMALL, params, state, jnp.zeros((1, 2, 8, 5, 3)), train=False)
    with pytest.raises(ValueError, match="M \\(persons\\) is 1"):
        model.apply(SMALL, params, state, jnp.zeros((1, 1, 8, 4, 3)), train=False)
    with pytest.raises(ValueError, match="\\(N, M, T, V, C\\)"):
        model.apply(SMALL, params, state, jnp.zeros((2, 8, 4, 3)), train=False)


@lru_cache(maxsize=None)
def _train_step(config: model.ModelConfig):
    def loss(params, state, x, labels):
        logits, new_state = model.apply(config, params, state, x, train=True)
        log_probs = jax.nn.log_softmax(logits)
        return -jnp.take_along_axis(log_probs, labels[:, None], axis=1).mean(), (logits, new_state)

    return jax.jit(jax.value_and_grad(loss, has_aux=True))


def test_small_jitted_train_step_updates_state_and_gives_sign_gradients() -> None:
    params, state = small_model()
    x = jax.random.normal(jax.random.PRNGKey(1), (3, 2, 8, 4, 3))
    labels = jnp.array([0, 3, 4])
    (loss, (logits, new_state)), grads = _train_step(SMALL)(params, state, x, labels)
    assert logits.shape == (3, 5) and np.isfinite(float(loss))
    flat_state, flat_new = flatten(state), flatten(new_state)
    assert int(flat_new["data_bn.num_batches_tracked"]) == 1
    assert not np.array_equal(flat_new["l1.gcn1.bn.running_mean"], flat_state["l1.gcn1.bn.running_mean"])
    flat_grads = flatten(grads)
    assert set(flat_grads) == set(flatten(params))
    for name, grad in flat_grads.items():
        if name.endswith("ypos"):
            assert set(np.unique(np.asarray(grad))) <= {np.float32(0.01), np.float32(-0.01), np.float32(1e-4)}, name
        if name.endswith("xpos"):
            assert not np.asarray(grad).any()
    # Same inputs, same results: the step is deterministic.
    (loss_again, _), grads_again = _train_step(SMALL)(params, state, x, labels)
    assert float(loss_again) == float(loss)
    assert all(np.array_equal(flat_grads[k], v) for k, v in flatten(grads_again).items())


# --- original state_dict ---------------------------------------------------------------------

def test_state_dict_round_trip_from_init_is_exact() -> None:
    params, state = small_model()
    sd = state_dict.to_original_state_dict(SMALL, params, state)
    assert list(sd) == [entry.name for entry in model.state_dict_entries(SMALL)]
    assert sd["l1.gcn1.shift_in"].dtype == np.int64 and sd["l1.gcn1.shift_in"].shape == (4 * 3,)
    assert sd["l1.gcn1.bn.num_batches_tracked"].dtype == np.int64 and sd["l1.gcn1.bn.num_batches_tracked"].shape == ()
    assert sd["fc.weight"].dtype == np.float32
    config, params_back, state_back = state_dict.from_original_state_dict(sd)
    assert config == SMALL
    again = state_dict.to_original_state_dict(config, params_back, state_back)
    assert list(again) == list(sd)
    for name in sd:
        assert again[name].dtype == sd[name].dtype and np.array_equal(again[name], sd[name]), name


def test_state_dict_round_trip_of_the_reference_file_is_exact() -> None:
    path = shared_path("fixtures", "shiftgcn", "V25_M2_K60_T64", "state_dict.npz")
    reference = dict(np.load(path))
    config, params, state = state_dict.from_original_state_dict(reference)
    assert (config.num_joints, config.num_persons, config.num_classes, config.in_channels) == (25, 2, 60, 3)
    exported = state_dict.to_original_state_dict(config, params, state)
    assert list(exported) == list(reference)
    for name, value in reference.items():
        assert exported[name].dtype == value.dtype, name
        assert np.array_equal(exported[name], value), name


def test_state_dict_errors_name_the_key_and_both_shapes() -> None:
    params, state = small_model()
    sd = state_dict.to_original_state_dict(SMALL, params, state)
    missing = {k: v for k, v in sd.items() if k != "l3.tcn1.bn2.bias"}
    with pytest.raises(ValueError, match="missing keys: l3.tcn1.bn2.bias"):
        state_dict.from_original_state_dict(missing)
    with pytest.raises(ValueError, match="unexpected keys: l11.gcn1.Linear_weight"):
        state_dict.from_original_state_dict({**sd, "l11.gcn1.Linear_weight": np.zeros((2, 2), np.float32)})
    wrong = {**sd, "l4.gcn1.Linear_weight": np.zeros((64, 32), np.float32)}
    with pytest.raises(ValueError, match=r"'l4.gcn1.Linear_weight' has shape \(64, 32\), expected \(64, 64\)"):
        state_dict.from_original_state_dict(wrong)
    bad_index = {**sd, "l2.gcn1.shift_out": sd["l2.gcn1.shift_out"][::-1].copy()}
    with pytest.raises(ValueError, match="l2.gcn1.shift_out"):
        state_dict.from_original_state_dict(bad_index)
    with pytest.raises(KeyError, match="fc.weight"):
        state_dict.from_original_state_dict({k: v for k, v in sd.items() if k != "fc.weight"})


def test_tree_flatten_unflatten() -> None:
    tree = {"a": {"b": 1, "c": {"d": 2}}, "e": 3}
    flat = flatten(tree)
    assert flat == {"a.b": 1, "a.c.d": 2, "e": 3}
    assert unflatten(flat) == tree
    with pytest.raises(ValueError, match="without '.'"):
        flatten({"a.b": 1})
    with pytest.raises(ValueError, match="both a leaf and a node|is a leaf"):
        unflatten({"a": 1, "a.b": 2})


@pytest.mark.heavy
def test_autodiff_mode_gives_the_true_position_gradients() -> None:
    """shift_gradient='autodiff' reproduces autodiff_position_grads_f64.npz (sum over the batch)."""
    folder = shared_path("fixtures", "shiftgcn", "V15_M1_K50_T32")
    sd = {k: (v.astype(np.float64) if v.dtype.kind == "f" else v) for k, v in np.load(folder / "state_dict.npz").items()}
    io = np.load(folder / "io.npz")
    expected = np.load(folder / "autodiff_position_grads_f64.npz")
    with jax.enable_x64(True):
        config, params, state = state_dict.from_original_state_dict(sd, shift_gradient="autodiff")
        x = jnp.asarray(state_dict.from_original_layout(io["x"]), jnp.float64)
        _, grads = _train_step(config)(params, state, x, jnp.asarray(io["labels"]))
        flat = {k: np.asarray(v) for k, v in flatten(grads).items()}
    for name in expected.files:
        scale = np.abs(expected[name]).max()
        assert np.abs(flat[name] - expected[name]).max() <= 1e-8 * scale, name


def test_a_forward_split_at_any_block_equals_the_whole() -> None:
    params, state = small_model()
    plans = inference.prepare(SMALL, params, frames=8)
    x = jnp.asarray(np.random.default_rng(5).normal(size=(3, 2, 8, 4, 3)), jnp.float32)
    whole = np.asarray(inference.apply(SMALL, params, state, x, plans=plans))
    shapes = []
    for blocks in range(len(model.block_specs()) + 1):
        head = inference.apply_head(SMALL, params, state, x, blocks=blocks, plans=plans)
        shapes.append(head.shape)
        tail = inference.apply_tail(SMALL, params, state, head, blocks=blocks, plans=plans)
        np.testing.assert_array_equal(np.asarray(tail), whole, err_msg=f"split after {blocks} blocks")
    # (C, V, N*M, T) after data_bn, l4 (64 channels), l8 (256 channels, T/4).
    assert (shapes[0], shapes[4], shapes[8]) == ((3, 4, 6, 8), (64, 4, 6, 8), (256, 4, 6, 2))
    for blocks in (-1, 11, True, 2.0):
        with pytest.raises(ValueError, match="blocks must be an int from 0 to 10"):
            inference.apply_head(SMALL, params, state, x, blocks=blocks, plans=plans)


def test_block_costs_add_up_to_the_model_cost() -> None:
    per_block = cost.block_macs(SMALL, 32)
    assert len(per_block) == 10
    assert sum(per_block) + model.FEATURE_CHANNELS * SMALL.num_classes == cost.forward_macs(SMALL, 32)
    # l2 (64 -> 64, T=32, V*M=8 joints): gcn linear + temporal linear, 64 * 64 * 8 * 32 each.
    assert per_block[1] == 2 * 64 * 64 * 8 * 32


def test_inference_gives_the_eval_logits_with_and_without_plans() -> None:
    params, state = small_model()
    rng = np.random.default_rng(3)
    flat = flatten(params)
    for name in flat:
        if name.endswith("pos"):
            flat[name] = jnp.asarray(rng.uniform(-3.0, 3.0, flat[name].shape), jnp.float32)
    params = unflatten(flat)
    x = jnp.asarray(rng.normal(size=(2, 2, 8, 4, 3)), jnp.float32)
    plans = inference.prepare(SMALL, params, frames=8)
    assert isinstance(plans["l5"]["shift_out"], shift.TemporalPlan)
    assert plans["l5"]["shift_out"].frame_matrix.shape == (128, 8, 4)
    plain = np.asarray(jax.jit(lambda p, x: model.apply(SMALL, p, state, x, train=False)[0])(params, x))
    # The materialised block outputs are exact: the same bits as the plain eval forward.
    np.testing.assert_array_equal(np.asarray(jax.jit(lambda p, x: inference.apply(SMALL, p, state, x))(params, x)), plain)
    # The same operations; XLA may fuse them differently when the plans are inputs (~1e-7 relative).
    planned = jax.jit(lambda p, plans, x: inference.apply(SMALL, p, state, x, plans=plans))(params, plans, x)
    np.testing.assert_allclose(np.asarray(planned), plain, rtol=1e-5, atol=1e-6)
    # Weights closed over are constants to XLA, which folds the eval batch norms: rounding only.
    bound = jax.jit(inference.bind(SMALL, params, state, frames=8))(x)
    np.testing.assert_allclose(np.asarray(bound), plain, rtol=1e-5, atol=1e-6)
    jitted_plans = inference.prepare_jit(SMALL, params, frames=8)
    np.testing.assert_allclose(np.asarray(jitted_plans["l5"]["shift_out"].frame_matrix),
                               np.asarray(plans["l5"]["shift_out"].frame_matrix), rtol=1e-6, atol=1e-7)
    with pytest.raises(ValueError, match="prepare the model again"):
        inference.apply(SMALL, params, state, x[:, :, :4], plans=plans)
    with pytest.raises(ValueError, match="multiple of 4, got 6"):
        inference.prepare(SMALL, params, frames=6)
