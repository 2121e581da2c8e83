"""The PyTorch Shift-GCN of ``experiments.torch_shiftgcn`` (the ``torch`` extra): parity with the shared
fixtures, the 2-tap shift against the 4-tap one, and jaxshift against it on the same weights and inputs.

Skipped as a whole without torch (``pip install -e ".[torch]"``); the fixture tests skip when
``../shared`` is absent.
"""

from __future__ import annotations

import json
from functools import lru_cache

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="the PyTorch Shift-GCN needs torch (pip install -e '.[torch]')")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from conftest import shared_path  # noqa: E402
from experiments import torch_shiftgcn as ts  # noqa: E402
from jaxshift import model, state_dict  # noqa: E402
from jaxshift.tree import flatten  # noqa: E402

FIXTURES = ("V15_M1_K50_T32", "V25_M2_K60_T64")
ACTIVATIONS = ("l1_in", "l1.gcn1", "l1", "l5", "l8", "pooled")


def _folder(name: str):
    return shared_path("fixtures", "shiftgcn", name)


@lru_cache(maxsize=None)
def _fixture(name: str) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray], dict]:
    folder = _folder(name)
    sd = dict(np.load(folder / "state_dict.npz"))
    io = dict(np.load(folder / "io.npz"))
    return sd, io, json.loads((folder / "meta.json").read_text())


def _as64(sd: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    return {k: (v.astype(np.float64) if v.dtype.kind == "f" else v) for k, v in sd.items()}


def _assert_close(got, ref: np.ndarray, relative_to_max: float, what: str) -> None:
    got = got.detach().numpy() if isinstance(got, torch.Tensor) else np.asarray(got)
    assert got.shape == ref.shape, f"{what}: shape {got.shape} != {ref.shape}"
    error = np.abs(got.astype(np.float64) - ref).max()
    bound = relative_to_max * np.abs(ref).max()
    assert error <= bound, f"{what}: max|a-b| = {error:.3e} > {bound:.3e}"


def _gradients(net, x: torch.Tensor, labels: np.ndarray) -> tuple[float, dict[str, np.ndarray]]:
    """Loss and every trainable parameter's gradient of one train-mode forward (xpos outside the graph: 0)."""
    net.train()
    net.zero_grad(set_to_none=True)
    loss = torch.nn.functional.cross_entropy(net(x), torch.from_numpy(labels))
    loss.backward()
    grads = {name: (p.grad if p.grad is not None else torch.zeros_like(p)).numpy()
             for name, p in net.named_parameters() if p.requires_grad}
    return float(loss.detach()), grads


@pytest.mark.parametrize("kind", ts.TEMPORAL_SHIFTS)
@pytest.mark.parametrize("name", FIXTURES)
def test_fixture_forward_eval_train_and_running_stats(name: str, kind: str) -> None:
    sd, io, _ = _fixture(name)
    net = ts.from_state_dict(sd, temporal_shift=kind)
    x = torch.from_numpy(io["x"])
    with torch.no_grad():
        captured = net.eval().activations(x)
        _assert_close(captured["logits"], io["logits_eval"], 1e-4, "logits_eval")
        for key in ACTIVATIONS:
            fixture_key = "eval_pooled" if key == "pooled" else f"eval_act_{key.replace('.', '_')}"
            _assert_close(captured[key], io[fixture_key], 1e-4, fixture_key)
        train = net.train().activations(x)
    _assert_close(train["logits"], io["logits_train"], 5e-4, "logits_train")
    _assert_close(train["l1"], io["train_act_l1"], 5e-4, "train_act_l1")
    _assert_close(train["pooled"], io["train_pooled"], 5e-4, "train_pooled")
    expected = np.load(_folder(name) / "train_running_stats_after_1_forward.npz")
    state = net.state_dict()
    for key in expected.files:
        if key.endswith("num_batches_tracked"):
            assert int(state[key]) == int(expected[key]), key
        else:
            _assert_close(state[key], expected[key], 5e-5, key)


def test_state_dict_names_and_order_are_jaxshifts() -> None:
    config = model.ModelConfig(num_classes=7, num_joints=9, num_persons=2, in_channels=2)
    net = ts.ShiftGCN(7, 9, 2, 2)
    names = [entry.name for entry in model.state_dict_entries(config)]
    assert list(net.state_dict()) == names
    shapes = {entry.name: entry.shape for entry in model.state_dict_entries(config)}
    assert all(tuple(value.shape) == shapes[key] for key, value in net.state_dict().items())
    buffers = state_dict.shift_buffers(config)
    assert all(np.array_equal(net.state_dict()[key].numpy(), value) for key, value in buffers.items())
    trainable = sum(p.numel() for p in net.parameters() if p.requires_grad)
    assert trainable == state_dict.parameter_count(config)


# (loss rel, gradient rel-to-max, ypos mask): the 2-tap leaves out the fixture's xpos (U(+-1e-8)), which
# moves float64 results by about that much; the 4-tap computes it.
FLOAT64_TOLERANCES = {"4tap": (1e-12, 1e-8, 1e-9), "2tap": (1e-7, 1e-5, 1e-5)}


@pytest.mark.parametrize("kind", ts.TEMPORAL_SHIFTS)
def test_float64_gradients_match_the_reference_v15(kind: str) -> None:
    name = "V15_M1_K50_T32"
    loss_rel, grad_rel, ypos_mask = FLOAT64_TOLERANCES[kind]
    sd, io, meta = _fixture(name)
    folder = _folder(name)
    reference = np.load(folder / "grads_f64.npz")
    raw = np.load(folder / "autodiff_position_grads_f64.npz")
    net = ts.from_state_dict(_as64(sd), temporal_shift=kind)
    loss, grads = _gradients(net, torch.from_numpy(io["x"].astype(np.float64)), io["labels"])
    assert loss == pytest.approx(meta["float64_companion"]["loss_train_f64"], rel=loss_rel)
    assert set(grads) == set(reference.files)
    scale = meta["grad_abs_max_over_params"]
    ypos_checked = 0
    for key in reference.files:
        got, ref = grads[key], reference[key]
        if key.endswith("xpos"):
            assert not got.any(), key
        elif key.endswith("ypos"):
            kept = np.abs(raw[key]) >= ypos_mask * np.abs(raw[key]).max()
            assert np.array_equal(got[kept], ref[kept]), f"{key}: ypos sign gradients differ"
            ypos_checked += int(kept.sum())
        elif key in meta["grads_structurally_zero"]:
            assert np.abs(got - ref).max() <= 1e-12 * scale, key
        else:
            _assert_close(got, ref, grad_rel, key)
    assert ypos_checked > 0
    hits = sum(int(np.sum(g == 1e-4)) for k, g in grads.items() if k.endswith("ypos"))
    assert hits == meta["ypos_channels_in_1e-4_branch"]


def test_two_reference_sgd_steps_v15() -> None:
    """make_sgd + train_step (the benchmark's torch step) reproduce the reference's two SGD steps."""
    name = "V15_M1_K50_T32"
    sd, io, _ = _fixture(name)
    reference = np.load(_folder(name) / "sgd_2_steps_f64.npz")
    start = _as64(sd)
    net = ts.from_state_dict(start, temporal_shift="4tap")
    sgd = ts.make_sgd(net, lr=0.1)
    x, labels = torch.from_numpy(io["x"].astype(np.float64)), torch.from_numpy(io["labels"])
    losses = [float(ts.train_step(net, sgd, x, labels)) for _ in range(2)]
    assert losses[0] == pytest.approx(float(reference["loss_step1"]), rel=1e-12)
    assert losses[1] == pytest.approx(float(reference["loss_step2"]), rel=1e-10)
    after = net.state_dict()
    for key, value in after.items():
        ref = reference[f"after2/{key}"]
        if key.endswith(("shift_in", "shift_out", "num_batches_tracked")):
            assert np.array_equal(value.numpy(), ref), key
            continue
        moved, expected = value.numpy() - start[key], ref - start[key]
        if not expected.any():
            assert not moved.any(), key
            continue
        _assert_close(moved, expected, 1e-7, key)


def _shift(kind: str, xpos: np.ndarray, ypos: np.ndarray, stride: int, dtype=torch.float32) -> ts.Shift:
    shift = ts.Shift(len(ypos), stride, kind).to(dtype)
    with torch.no_grad():
        shift.xpos.copy_(torch.from_numpy(xpos))
        shift.ypos.copy_(torch.from_numpy(ypos))
    return shift


def test_four_tap_shift_matches_the_op_fixture() -> None:
    """Non-trivial xpos: the forward, the input gradient and the reference position rule."""
    cases = np.load(shared_path("fixtures", "shiftgcn", "shift_op.npz"))
    for case in range(4):
        get = lambda key: cases[f"case{case}/{key}"]  # noqa: E731
        shift = _shift("4tap", get("xpos"), get("ypos"), int(get("stride")))
        x = torch.from_numpy(get("input")).requires_grad_(True)
        out = shift(x)
        _assert_close(out, get("output"), 1e-6, f"case{case} output")
        out.backward(torch.from_numpy(get("grad_output")))
        _assert_close(x.grad, get("grad_input"), 1e-6, f"case{case} grad_input")
        assert not shift.xpos.grad.any()
        kept = np.abs(get("grad_ypos_autodiff")) > 1e-6 * np.abs(get("grad_ypos_autodiff")).max()
        assert np.array_equal(shift.ypos.grad.numpy()[kept], get("grad_ypos_kernel")[kept]), f"case{case} ypos"


# Positions of every kind: fractional, negative, integer after the stride's +0.5, out of range both ways.
YPOS = np.array([0.0, 0.3, -0.7, 2.0, -3.0, -0.5, 1.5, 4.25, -5.75, 11.25, -12.5, 0.999], np.float32)


@pytest.mark.parametrize("stride", (1, 2))
def test_two_tap_is_the_four_tap_bit_for_bit_where_xpos_rounds_away(stride: int) -> None:
    rng = np.random.default_rng(stride)
    x = torch.from_numpy(rng.normal(size=(3, len(YPOS), 9, 5)).astype(np.float32))
    for xpos in (0.0, -1e-8, -2.0**-25):
        positions = np.full(len(YPOS), xpos, np.float32)
        two, four = _shift("2tap", positions, YPOS, stride), _shift("4tap", positions, YPOS, stride)
        inputs = [x.clone().requires_grad_(True) for _ in range(2)]
        outs = [two(inputs[0]), four(inputs[1])]
        assert torch.equal(outs[0], outs[1]), f"xpos {xpos}"
        cotangent = torch.from_numpy(rng.normal(size=tuple(outs[0].shape)).astype(np.float32))
        for out in outs:
            out.backward(cotangent)
        assert torch.allclose(inputs[0].grad, inputs[1].grad, rtol=0, atol=1e-6), f"xpos {xpos}"
        assert torch.equal(two.ypos.grad, four.ypos.grad), f"xpos {xpos}"


def test_two_tap_differs_by_about_xpos_elsewhere_and_refuses_large_xpos() -> None:
    rng = np.random.default_rng(3)
    x = torch.from_numpy(rng.normal(size=(2, len(YPOS), 8, 6)).astype(np.float32))
    for xpos in (1e-8, 3e-7, -3e-7):
        positions = np.full(len(YPOS), xpos, np.float32)
        with torch.no_grad():
            two = _shift("2tap", positions, YPOS, 1)(x)
            four = _shift("4tap", positions, YPOS, 1)(x)
        difference = float((two - four).abs().max())
        assert 0 < difference <= 2 * abs(xpos) * float(x.abs().max()) + 1e-6, f"xpos {xpos}: {difference}"
    with pytest.raises(ValueError, match="4tap"):
        _shift("2tap", np.full(len(YPOS), 1e-3, np.float32), YPOS, 1)(x)
    # The check follows xpos when it changes in place after a first call.
    shift = _shift("2tap", np.zeros(len(YPOS), np.float32), YPOS, 1)
    shift(x)
    with torch.no_grad():
        shift.xpos.fill_(0.5)
    with pytest.raises(ValueError, match="xpos"):
        shift(x)


def test_two_tap_operands_kept_without_autograd_follow_ypos() -> None:
    rng = np.random.default_rng(5)
    x = torch.from_numpy(rng.normal(size=(2, len(YPOS), 8, 3)).astype(np.float32))
    zeros = np.zeros(len(YPOS), np.float32)
    two, four = _shift("2tap", zeros, YPOS, 2), _shift("4tap", zeros, YPOS, 2)
    with torch.inference_mode():
        assert torch.equal(two(x), four(x))
        for shift in (two, four):
            shift.ypos.add_(0.25)
        assert torch.equal(two(x), four(x))


# jaxshift against torch on the same weights (jaxshift's init, ypos spread to +-9, xpos 0 so that both
# torch shifts compute the same function) and inputs.
SMALL = model.ModelConfig(num_classes=5, num_joints=7, num_persons=2, in_channels=2)


@lru_cache(maxsize=None)
def _small_network(precision: int):
    params, state = model.init(jax.random.PRNGKey(3), SMALL)
    rng = np.random.default_rng(4)
    flat = {key: np.asarray(value) for key, value in flatten(params).items()}
    for key in flat:
        if key.endswith("ypos"):
            flat[key] = rng.uniform(-9, 9, flat[key].shape).astype(np.float32)
        elif key.endswith("xpos"):
            flat[key] = np.zeros_like(flat[key])
        elif key.endswith(("bn.weight", "bn2.weight", "bn.bias", "down.1.weight")):
            flat[key] = (flat[key] + rng.normal(0, 0.3, flat[key].shape)).astype(np.float32)
    from jaxshift.tree import unflatten

    sd = state_dict.to_original_state_dict(SMALL, unflatten(flat), state)
    for key in sd:
        if key.endswith("running_var"):
            sd[key] = rng.uniform(0.5, 2.0, sd[key].shape).astype(np.float32)
        elif key.endswith("running_mean"):
            sd[key] = rng.normal(0, 0.3, sd[key].shape).astype(np.float32)
    x = rng.normal(size=(3, SMALL.num_persons, 8, SMALL.num_joints, SMALL.in_channels)).astype(np.float32)
    labels = rng.integers(0, SMALL.num_classes, size=3)
    return (_as64(sd) if precision == 64 else sd), x.astype(np.float64 if precision == 64 else np.float32), labels


def test_jaxshift_and_torch_agree_in_eval_on_the_same_weights() -> None:
    sd, x, _ = _small_network(32)
    config, params, state = state_dict.from_original_state_dict(sd)
    expected = np.asarray(jax.jit(lambda p, s, x: model.apply(config, p, s, x, train=False)[0])(params, state, x))
    for kind in ts.TEMPORAL_SHIFTS:
        net = ts.from_state_dict(sd, temporal_shift=kind).eval()
        with torch.no_grad():
            got = net(ts.to_original_input(x))
        _assert_close(got, expected, 1e-5, f"{kind} eval logits")


@pytest.mark.heavy
def test_jaxshift_and_torch_agree_in_training_float64() -> None:
    """The loss, every gradient and the moved running statistics of one train-mode step, in float64 on
    both sides (heavy: one more float64 XLA compile of the network's gradient)."""
    from test_parity import cross_entropy

    sd, x, labels = _small_network(64)
    with jax.enable_x64(True):
        config, params, state = state_dict.from_original_state_dict(sd)

        def loss_fn(params):
            logits, new_state = model.apply(config, params, state, jnp.asarray(x), train=True)
            return cross_entropy(logits, jnp.asarray(labels)), new_state

        (loss, new_state), grads = jax.jit(jax.value_and_grad(loss_fn, has_aux=True))(params)
        grads = {k: np.asarray(v) for k, v in flatten(grads).items()}
        new_state = {k: np.asarray(v) for k, v in flatten(new_state).items()}
    for kind in ts.TEMPORAL_SHIFTS:
        net = ts.from_state_dict(sd, temporal_shift=kind)
        torch_loss, torch_grads = _gradients(net, ts.to_original_input(x), labels)
        assert torch_loss == pytest.approx(float(loss), rel=1e-12), kind
        assert set(torch_grads) == set(grads)
        for key, ref in grads.items():
            if key.endswith(("Linear_bias", "down.0.bias", "residual.conv.bias")):  # exactly 0 through the BN
                assert np.abs(torch_grads[key] - ref).max() <= 1e-12, f"{kind} {key}"
            else:
                _assert_close(torch_grads[key], ref, 1e-9, f"{kind} {key}")
        state_after = net.state_dict()
        for key, ref in new_state.items():
            _assert_close(state_after[key].to(torch.float64), ref.astype(np.float64), 1e-12, f"{kind} {key}")
