"""Parity with the original PyTorch Shift-GCN (fixtures in ../shared/fixtures/shiftgcn, see its README).

Forward (eval and train), running statistics after one train forward, float32 gradients (loose, as
the fixture README prescribes), float64 gradients (tight), the ypos sign gradients exactly, and the
two reference SGD steps of V15. Compiled functions are cached per fixture and precision so each
network is compiled once per mode.
"""

from __future__ import annotations

import json
from functools import lru_cache
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import shared_path
from jaxshift import model, state_dict
from jaxshift.tree import flatten

FIXTURES = ("V15_M1_K50_T32", "V25_M2_K60_T64")
# Fixture activation name -> name in model.activations().
ACTIVATION_NAMES = {"act_l1_in": "l1_in", "act_l1_gcn1": "l1.gcn1", "act_l1": "l1", "act_l5": "l5",
                    "act_l8": "l8", "pooled": "pooled"}


def _fixture_dir(name: str):
    return shared_path("fixtures", "shiftgcn", name)


@lru_cache(maxsize=None)
def _inputs(name: str, precision: int) -> tuple[model.ModelConfig, Any, Any, np.ndarray, np.ndarray, dict]:
    """(config, params, state, x (N, M, T, V, C), labels, meta) as numpy, in float32 or float64."""
    folder = _fixture_dir(name)
    dtype = np.float64 if precision == 64 else np.float32
    sd = {k: (v.astype(dtype) if v.dtype.kind == "f" else v) for k, v in np.load(folder / "state_dict.npz").items()}
    io = np.load(folder / "io.npz")
    with jax.enable_x64(precision == 64):
        config, params, state = state_dict.from_original_state_dict(sd)
        params = jax.tree.map(np.asarray, params)
        state = jax.tree.map(np.asarray, state)
    x = state_dict.from_original_layout(io["x"]).astype(dtype)
    meta = json.loads((folder / "meta.json").read_text())
    return config, params, state, x, io["labels"], meta


def cross_entropy(logits: jax.Array, labels: jax.Array) -> jax.Array:
    log_probs = jax.nn.log_softmax(logits)
    return -jnp.take_along_axis(log_probs, labels[:, None], axis=1).mean()


def _loss(config, params, state, x, labels):
    captured, new_state = model.activations(config, params, state, x, train=True)
    return cross_entropy(captured["logits"], labels), (captured, new_state)


@lru_cache(maxsize=None)
def _value_and_grad(config: model.ModelConfig):
    return jax.jit(jax.value_and_grad(lambda *args: _loss(config, *args), has_aux=True))


@lru_cache(maxsize=None)
def eval_run(name: str) -> dict[str, np.ndarray]:
    config, params, state, x, _, _ = _inputs(name, 32)
    captured, returned_state = jax.jit(model.activations, static_argnums=0, static_argnames="train")(
        config, params, state, x, train=False
    )
    flat_in, flat_out = flatten(state), flatten(returned_state)
    assert all(np.array_equal(flat_in[k], flat_out[k]) for k in flat_in), "eval mode changed the BN state"
    return {key: np.asarray(value) for key, value in captured.items()}


@lru_cache(maxsize=None)
def train_run(name: str, precision: int) -> dict[str, Any]:
    """One train-mode forward + backward: loss, activations, new state, gradients (numpy, flat)."""
    config, params, state, x, labels, _ = _inputs(name, precision)
    with jax.enable_x64(precision == 64):
        (loss, (captured, new_state)), grads = _value_and_grad(config)(params, state, x, labels)
        return {
            "loss": float(loss),
            "activations": {key: np.asarray(value) for key, value in captured.items()},
            "state": {key: np.asarray(value) for key, value in flatten(new_state).items()},
            "grads": {key: np.asarray(value) for key, value in flatten(grads).items()},
        }


def _assert_close(got: np.ndarray, ref: np.ndarray, relative_to_max: float, what: str) -> None:
    assert got.shape == ref.shape, f"{what}: shape {got.shape} != {ref.shape}"
    error = np.abs(got.astype(np.float64) - ref).max()
    bound = relative_to_max * np.abs(ref).max()
    assert error <= bound, f"{what}: max|a-b| = {error:.3e} > {bound:.3e} ({relative_to_max} * max|ref|)"


@pytest.mark.parametrize("name", FIXTURES)
def test_eval_logits_and_activations(name: str) -> None:
    io = np.load(_fixture_dir(name) / "io.npz")
    got = eval_run(name)
    _assert_close(got["logits"], io["logits_eval"], 1e-4, "logits_eval")
    for fixture_key, key in ACTIVATION_NAMES.items():
        _assert_close(got[key], io[f"eval_{fixture_key}"], 1e-4, f"eval_{fixture_key}")


# V25 train-mode runs (float32 and float64) are marked heavy: each is another ~15-25 s compile, and
# V15 exercises the same train/gradient code (V25's M=2 paths are also covered by its eval test).
TRAIN32_FIXTURES = ("V15_M1_K50_T32", pytest.param("V25_M2_K60_T64", marks=pytest.mark.heavy))


def _check_train_forward(name: str, run: dict[str, Any]) -> None:
    folder = _fixture_dir(name)
    io = np.load(folder / "io.npz")
    _assert_close(run["activations"]["logits"], io["logits_train"], 5e-4, "logits_train")
    _assert_close(run["activations"]["l1"], io["train_act_l1"], 5e-4, "train_act_l1")
    _assert_close(run["activations"]["pooled"], io["train_pooled"], 5e-4, "train_pooled")
    expected = np.load(folder / "train_running_stats_after_1_forward.npz")
    assert set(expected.files) == set(run["state"])
    for key in expected.files:
        if key.endswith("num_batches_tracked"):
            assert int(run["state"][key]) == int(expected[key]), key
        else:
            _assert_close(run["state"][key], expected[key], 5e-5, key)


@pytest.mark.parametrize("name", TRAIN32_FIXTURES)
def test_train_logits_activations_and_running_stats(name: str) -> None:
    _check_train_forward(name, train_run(name, 32))


def _l2_relative(got: np.ndarray, ref: np.ndarray) -> float:
    return float(np.linalg.norm(got - ref) / max(np.linalg.norm(ref), 1e-30))


def _cosine(got: np.ndarray, ref: np.ndarray) -> float:
    return float(np.dot(got.ravel(), ref.ravel()) / max(np.linalg.norm(got) * np.linalg.norm(ref), 1e-30))


@pytest.mark.parametrize("name", TRAIN32_FIXTURES)
def test_float32_gradients_loosely(name: str) -> None:
    folder = _fixture_dir(name)
    reference = np.load(folder / "grads.npz")
    raw = np.load(folder / "autodiff_position_grads.npz")
    raw64 = np.load(folder / "autodiff_position_grads_f64.npz")
    meta = _inputs(name, 32)[5]
    run = train_run(name, 32)
    assert abs(run["loss"] - meta["loss_train"]) <= 1e-4 * meta["loss_train"]
    assert set(reference.files) == set(run["grads"])
    for key in reference.files:
        got, ref = run["grads"][key], reference[key]
        if key.endswith("xpos"):
            assert not got.any(), f"{key}: the reference rule gives xpos no gradient"
        elif key.endswith("ypos"):
            # The README's mask (|raw| > 1e-2 max|raw|), applied to the float64 raw gradient too: the
            # float32 fixture itself has signs that float64 contradicts just above the threshold
            # (V25 l7.tcn1.shift_out.ypos[105]: f32 raw +0.0102 max, f64 raw -0.0004 max).
            strong = (np.abs(raw[key]) > 1e-2 * np.abs(raw[key]).max()) & (
                np.abs(raw64[key]) > 1e-2 * np.abs(raw64[key]).max()
            )
            assert np.array_equal(got[strong], ref[strong]), key
        elif key in meta["grads_structurally_zero"]:
            assert np.abs(got).max() <= 1e-5 * meta["grad_abs_max_over_params"], key
        else:
            assert _l2_relative(got, ref) <= 5e-2 or _cosine(got, ref) >= 0.998, key


def _check_float64_gradients(name: str) -> None:
    folder = _fixture_dir(name)
    reference = np.load(folder / "grads_f64.npz")
    raw = np.load(folder / "autodiff_position_grads_f64.npz")
    io64 = np.load(folder / "io_f64.npz")
    meta = _inputs(name, 64)[5]
    run = train_run(name, 64)
    # The float64 port must also meet the float32 fixture's forward tolerances (they differ by ~1e-6).
    _check_train_forward(name, run)
    assert run["loss"] == pytest.approx(meta["float64_companion"]["loss_train_f64"], rel=1e-12)
    for key in ("logits_train", "train_act_l1", "train_pooled"):
        got = run["activations"]["logits" if key == "logits_train" else key.replace("train_act_", "").replace("train_", "")]
        _assert_close(got, io64[key], 1e-10, key)
    scale = meta["grad_abs_max_over_params"]
    assert set(reference.files) == set(run["grads"])
    ypos_checked = 0
    for key in reference.files:
        got, ref = run["grads"][key], reference[key]
        assert got.dtype == np.float64, key
        if key.endswith("xpos"):
            assert not got.any() and not ref.any(), key
        elif key.endswith("ypos"):
            kept = np.abs(raw[key]) >= 1e-9 * np.abs(raw[key]).max()
            assert np.array_equal(got[kept], ref[kept]), f"{key}: ypos sign gradients differ"
            ypos_checked += int(kept.sum())
        elif key in meta["grads_structurally_zero"]:
            assert np.abs(got - ref).max() <= 1e-12 * scale, key
        else:
            _assert_close(got, ref, 1e-8, key)
    assert ypos_checked > 0


def test_float64_gradients_v15() -> None:
    _check_float64_gradients("V15_M1_K50_T32")


@pytest.mark.heavy
def test_float64_gradients_v25() -> None:
    _check_float64_gradients("V25_M2_K60_T64")


def test_ypos_zero_gradient_branch_hits_the_out_of_range_channels() -> None:
    """Channels shifted wholly out of range get exactly 1e-4, the reference's zero-gradient branch."""
    run = train_run("V15_M1_K50_T32", 64)
    meta = _inputs("V15_M1_K50_T32", 64)[5]
    hits = sum(int(np.sum(g == 1e-4)) for k, g in run["grads"].items() if k.endswith("ypos"))
    assert hits == meta["ypos_channels_in_1e-4_branch"]


def test_two_reference_sgd_steps_v15() -> None:
    """Two SGD steps (lr 0.1, nesterov, per-name weight decay) in float64 reproduce sgd_2_steps_f64.npz."""
    from jaxshift import optim

    name = "V15_M1_K50_T32"
    folder = _fixture_dir(name)
    reference = np.load(folder / "sgd_2_steps_f64.npz")
    config, params, state, x, labels, _ = _inputs(name, 64)
    with jax.enable_x64(True):
        sgd = optim.make_sgd(optim.OptimConfig(lr=0.1, momentum=0.9, nesterov=True), params)
        # numpy leaves keep optim's update eager in numpy: no per-shape XLA compiles for two steps.
        opt_state = jax.tree.map(np.asarray, sgd.init(params))
        losses = []
        for _ in range(2):
            (loss, (_, state)), grads = _value_and_grad(config)(params, state, x, labels)
            grads = jax.tree.map(np.asarray, grads)
            params, opt_state = sgd.update(params, grads, opt_state, 0.1)
            losses.append(float(loss))
        after = state_dict.to_original_state_dict(config, params, state)
        after64 = {**{k: np.asarray(v) for k, v in flatten(params).items()},
                   **{k: np.asarray(v) for k, v in flatten(state).items()}}
    assert losses[0] == pytest.approx(float(reference["loss_step1"]), rel=1e-12)
    assert losses[1] == pytest.approx(float(reference["loss_step2"]), rel=1e-10)
    start = np.load(folder / "state_dict.npz")
    for key in after:
        ref = reference[f"after2/{key}"]
        if key.endswith(("shift_in", "shift_out", "num_batches_tracked")):
            assert np.array_equal(after[key], ref), key
            continue
        # Compare the displacement: the parameters themselves hide errors in a small update.
        moved = after64[key] - start[key].astype(np.float64)
        expected = ref - start[key].astype(np.float64)
        if not expected.any():
            assert not moved.any(), key
            continue
        _assert_close(moved, expected, 1e-7, key)
