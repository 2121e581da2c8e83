"""SGD in PyTorch's form, per-name weight decay, schedule, frozen parameters, and parity with the
reference's two SGD steps (V15 fixture, float64, in a subprocess with x64 on)."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from conftest import shared_path
from jaxshift.config import ConfigError, build
from jaxshift.optim import OptimConfig, learning_rate, make_sgd, trainable_names, weight_decay_for
from jaxshift.tree import flatten, unflatten


def _params():
    rng = np.random.default_rng(0)
    return {
        "l1": {"gcn1": {"Linear_weight": rng.normal(size=(3, 4)).astype(np.float32),
                        "Feature_Mask": rng.normal(size=(1, 5, 3)).astype(np.float32)},
               "tcn1": {"shift_in": {"ypos": rng.normal(size=(4,)).astype(np.float32)}}},
        "fc": {"weight": rng.normal(size=(2, 4)).astype(np.float32), "bias": rng.normal(size=(2,)).astype(np.float32)},
    }


def test_weight_decay_by_name_first_match_and_default():
    config = OptimConfig()
    assert weight_decay_for("l3.gcn1.Linear_weight", config) == 1e-3
    assert weight_decay_for("l3.gcn1.Feature_Mask", config) == 0.0
    for name in ("l3.gcn1.Linear_bias", "l5.tcn1.shift_out.ypos", "data_bn.weight", "fc.bias"):
        assert weight_decay_for(name, config) == 1e-4
    custom = build(OptimConfig, {"weight_decay": {"fc.*": 0.5, "*weight": 0.25}, "default_weight_decay": 0.0})
    assert weight_decay_for("fc.weight", custom) == 0.5  # first matching pattern wins
    assert weight_decay_for("l1.gcn1.Linear_weight", custom) == 0.25
    assert weight_decay_for("l1.gcn1.Feature_Mask", custom) == 0.0


def test_schedule_steps_and_warmup():
    config = OptimConfig(lr=0.1, steps=(30, 50, 70))
    assert [learning_rate(config, e) for e in (0, 29)] == [0.1, 0.1]
    np.testing.assert_allclose([learning_rate(config, e) for e in (30, 49, 50, 70, 99)],
                               [0.01, 0.01, 1e-3, 1e-4, 1e-4])
    warm = OptimConfig(lr=0.1, warmup_epochs=4, steps=(10,))
    np.testing.assert_allclose([learning_rate(warm, e) for e in (0, 1, 3, 4, 10)], [0.025, 0.05, 0.1, 0.1, 0.01])
    with pytest.raises(ConfigError, match="steps must be increasing"):
        build(OptimConfig, {"steps": [50, 30]})
    with pytest.raises(ConfigError, match="field 'lr': expected float"):
        build(OptimConfig, {"lr": "fast"})


@pytest.mark.parametrize("nesterov", [True, False])
def test_update_is_pytorch_sgd(nesterov):
    """Three steps against the formula written out in numpy: d = g + wd p; buf = m buf + d; nesterov
    p -= lr (d + m buf), else p -= lr buf."""
    params = _params()
    config = OptimConfig(lr=0.1, nesterov=nesterov)
    sgd = make_sgd(config, params)
    state = sgd.init(params)
    expected = {k: v.astype(np.float64) for k, v in flatten(params).items()}
    buffers = {k: np.zeros_like(v) for k, v in expected.items()}
    current = params
    for step in range(3):
        grads = {k: np.full_like(v, 0.5 * (step + 1)) for k, v in flatten(current).items()}
        lr = 0.1 / (step + 1)
        current, state = sgd.update(current, unflatten(grads), state, lr)
        for name in expected:
            d = grads[name] + weight_decay_for(name, config) * expected[name]
            buffers[name] = 0.9 * buffers[name] + d
            expected[name] = expected[name] - lr * ((d + 0.9 * buffers[name]) if nesterov else buffers[name])
    for name, value in flatten(current).items():
        np.testing.assert_allclose(np.asarray(value), expected[name], rtol=2e-6, atol=1e-7, err_msg=name)
        assert value.dtype == jnp.float32


def test_frozen_parameters_untouched_and_have_no_buffer():
    params = _params()
    trainable = trainable_names(params, ["fc"])
    assert trainable == {"fc.weight", "fc.bias"}
    sgd = make_sgd(OptimConfig(), params, trainable)
    state = sgd.init(params)
    assert set(flatten(state["momentum"])) == {"fc.weight", "fc.bias"}
    grads = unflatten({k: np.ones_like(v) for k, v in flatten(params).items()})
    updated, _ = sgd.update(params, grads, state, 0.1)
    for name, value in flatten(updated).items():
        same = np.array_equal(np.asarray(value), flatten(params)[name])
        assert same == (name not in trainable), name
    with pytest.raises(KeyError, match="no parameter block"):
        trainable_names(params, ["l11"])


@pytest.mark.heavy
def test_train_step_two_sgd_steps_match_reference_float64():
    """The trainer's jitted step (forward, loss, reference ypos rule, decay, nesterov, BN state) twice
    from the V15 state_dict reproduces sgd_2_steps_f64.npz. (tests/test_parity.py checks the bare
    optimiser on the model's gradients; this checks the step fit() runs.)"""
    import jax

    from jaxshift import state_dict
    from jaxshift.steps import make_train_step

    root = shared_path("fixtures", "shiftgcn", "V15_M1_K50_T32")
    reference = np.load(root / "sgd_2_steps_f64.npz")
    start = {k: (v.astype(np.float64) if v.dtype.kind == "f" else v) for k, v in np.load(root / "state_dict.npz").items()}
    io = np.load(root / "io.npz")
    with jax.enable_x64(True):
        config, params, state = state_dict.from_original_state_dict(start)
        x = jnp.asarray(state_dict.from_original_layout(io["x"].astype(np.float64)))
        labels = jnp.asarray(io["labels"].astype(np.int32))
        sgd = make_sgd(OptimConfig(lr=0.1, momentum=0.9, nesterov=True), params)  # default decay rules
        step = make_train_step(config, sgd, donate=False)
        opt_state = sgd.init(params)
        losses = []
        for _ in range(2):
            params, state, opt_state, metrics = step(params, state, opt_state, x, labels, jnp.float64(0.1),
                                                     jax.random.key(0))
            losses.append(float(metrics["loss"]))
        after = {k: np.asarray(v) for k, v in {**flatten(params), **flatten(state)}.items()}
    np.testing.assert_allclose(losses, [float(reference["loss_step1"]), float(reference["loss_step2"])], rtol=1e-12)
    compared = 0
    for key in reference.files:
        name = key[len("after2/"):]
        if not key.startswith("after2/") or name.endswith((".gcn1.shift_in", ".gcn1.shift_out")):
            continue  # losses, and the static spatial-shift index buffers (not parameters)
        ours, ref = after[name], reference[key]
        if ref.dtype.kind != "f":
            assert np.array_equal(ours, ref), name
            continue
        assert ours.dtype == np.float64, name
        # Relative to the two-step change; biases feeding a BN (true gradient 0) set the 1e-9 bound.
        change = max(np.abs(ref - start[name]).max(), 1e-300)
        assert np.abs(ours - ref).max() <= 1e-9 * change, (name, np.abs(ours - ref).max() / change)
        compared += 1
    assert compared >= 240  # every float parameter and running statistic
