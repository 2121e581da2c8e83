"""The live ensemble decider: same scores as the model, same cases and weights as the batch fusion,
placement over devices, input errors; and the request for several CPU devices."""

from __future__ import annotations

import os
import subprocess
import sys
from functools import lru_cache

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxshift import hand_rule, model, realtime, tuning
from test_fusion import CLASSES, REST, hand_rule_world

FRAMES = 8
JOINTS = {"body": 5, "left": 4, "right": 4}


def _trained_like(params: dict, seed: int) -> dict:
    """Shift positions as trained networks have them: ypos over +-3 frames, xpos tiny or not."""
    rng = np.random.default_rng(seed)

    def spread(block: dict) -> dict:
        out = {}
        for name, value in block.items():
            if isinstance(value, dict):
                out[name] = spread(value)
            elif name == "ypos":
                out[name] = jnp.asarray(rng.uniform(-3.0, 3.0, value.shape), jnp.float32)
            elif name == "xpos":
                out[name] = jnp.asarray(rng.uniform(-1.5, 1.5, value.shape), jnp.float32)
            else:
                out[name] = value
        return out

    return spread(params)


@lru_cache(maxsize=None)
def tiny_networks() -> dict[str, realtime.Network]:
    """One small network per JOINTS member, with trained-like shift positions (shared with test_benchmark)."""
    networks = {}
    for seed, (name, joints) in enumerate(JOINTS.items()):
        config = model.ModelConfig(num_classes=len(CLASSES), num_joints=joints)
        params, state = model.init(jax.random.PRNGKey(seed), config)
        networks[name] = realtime.Network(config, _trained_like(params, seed), state)
    return networks


@lru_cache(maxsize=None)
def _decider() -> realtime.EnsembleDecider:
    # The helper threads keep their priority here: the test process goes on to other work.
    return realtime.EnsembleDecider(tiny_networks(), frames=FRAMES, class_names=CLASSES)  # the default: no tuning


def random_windows(seed: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {name: rng.normal(size=(FRAMES, joints, 3)).astype(np.float32) for name, joints in JOINTS.items()}


def assert_scores_equal_the_eval_forward(decider: realtime.EnsembleDecider, windows: dict[str, np.ndarray]) -> None:
    got = decider.scores(windows)
    for name, network in tiny_networks().items():
        logits, _ = model.apply(network.config, network.params, network.state, jnp.asarray(windows[name])[None, None],
                                train=False)
        want = np.asarray(jax.nn.softmax(logits[0]))
        np.testing.assert_allclose(got[name], want, rtol=1e-5, atol=1e-6, err_msg=name)


def test_decider_scores_equal_the_eval_forward() -> None:
    assert_scores_equal_the_eval_forward(_decider(), random_windows(0))


@pytest.mark.skipif(not hasattr(os, "sched_getscheduler") or not os.path.isdir("/proc/self/task"),
                    reason="thread scheduling policies: Linux only")
def test_decider_by_default_leaves_the_helper_threads_alone() -> None:
    decider = _decider()
    helpers = [tid for tid, name in tuning.process_threads().items() if "XLAEigen" in name]
    assert decider.idled_helper_threads == 0 and helpers
    assert all(os.sched_getscheduler(tid) != os.SCHED_IDLE for tid in helpers)


def test_decider_with_one_device_per_core() -> None:
    # As docs/tuning.md sets it up: CPU devices requested before JAX starts, the helper threads idled.
    # Two devices take the split plan, the harder placement; three devices (one network each) are
    # test_assign_devices_balances_longest_first's case, without a process of their own.
    code = (
        "from jaxshift import tuning; assert tuning.configure(cpu_devices=2).applied\n"
        "import os, test_realtime as t\n"
        "decider = t.realtime.EnsembleDecider(t.tiny_networks(), frames=t.FRAMES, class_names=t.CLASSES,\n"
        "                                     idle_helper_threads=True)\n"
        "print([(label, str(device)) for label, device in decider.stages])\n"
        "t.assert_scores_equal_the_eval_forward(decider, t.random_windows(3))\n"
        "helpers = [int(tid) for tid in os.listdir('/proc/self/task')\n"
        "           if 'XLAEigen' in open(f'/proc/self/task/{tid}/comm').read()]\n"
        "assert decider.idled_helper_threads == len(helpers) > 0, (decider.idled_helper_threads, helpers)\n"
        "assert all(os.sched_getscheduler(tid) == os.SCHED_IDLE for tid in helpers)\n"
    )
    env = {key: value for key, value in os.environ.items() if key != "XLA_FLAGS"}
    env["PYTHONPATH"] = os.pathsep.join([os.path.dirname(__file__), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert result.returncode == 0, result.stderr[-2000:]
    stages = result.stdout.strip().splitlines()[-1]
    # The left hand split: its head and the right hand on one device, body and its tail on the other.
    blocks = realtime.plan_split(realtime.member_costs(tiny_networks(), FRAMES)).blocks
    assert stages == (f"[('left[:{blocks}]', 'cpu:1'), ('body', 'cpu:0'), ('right', 'cpu:1'), "
                      f"('left[{blocks}:]', 'cpu:0')]")


def test_stages_run_one_by_one_give_the_decision_scores() -> None:
    decider = _decider()
    windows = random_windows(4)
    scores, seconds = decider.stage_seconds(windows)
    assert list(seconds) == [label for label, _ in decider.stages] and min(seconds.values()) > 0
    want = decider.scores(windows)
    for name in realtime.MEMBERS:
        np.testing.assert_array_equal(scores[name], want[name], err_msg=name)


@lru_cache(maxsize=None)
def split_decider() -> realtime.EnsembleDecider:
    # Two entries of the one device: the two-stream plan, each stream on the same device here.
    device = jax.devices("cpu")[0]
    return realtime.EnsembleDecider(tiny_networks(), frames=FRAMES, class_names=CLASSES, devices=[device, device],
                                    idle_helper_threads=False)


def test_two_devices_split_one_network_between_the_streams() -> None:
    decider = split_decider()
    plan = decider.split
    assert plan is not None and (plan.first, plan.split, plan.last) == ("body", "left", "right")
    assert [label for label, _ in decider.stages] == [f"left[:{plan.blocks}]", "body", "right", f"left[{plan.blocks}:]"]
    assert_scores_equal_the_eval_forward(decider, random_windows(5))
    scores, _ = decider.stage_seconds(random_windows(5))
    for name, value in decider.scores(random_windows(5)).items():
        np.testing.assert_array_equal(scores[name], value, err_msg=name)


def test_plan_split_balances_the_two_streams() -> None:
    # Stream A: first + split's tail; stream B: split's head + last. Block costs, fc last.
    costs = {"body": (6.0, 6.0, 1.0), "left": (3.0, 3.0, 3.0, 1.0), "right": (1.5, 0.5)}
    # Splitting the left hand after three blocks gives A = 13 + 1, B = 9 + 2; the right after one,
    # A = 13 + 0.5, B = 1.5 + 10: the longer stream is shorter.
    assert realtime.plan_split(costs) == realtime.SplitPlan("body", "right", "left", 1)
    # The benchmark's networks (body V15, hands V12, T=32, by multiply-adds): the split hand's first
    # eight blocks go to the other stream.
    from experiments.benchmark import ensemble_networks

    plan = realtime.plan_split(realtime.member_costs(ensemble_networks(0), 32))
    assert plan == realtime.SplitPlan("body", "left", "right", 8)
    with pytest.raises(ValueError, match="needs the costs of"):
        realtime.plan_split({"body": (1.0,), "left": (1.0,)})


def test_decision_applies_algorithm1_like_the_batch_fusion() -> None:
    decider = _decider()
    windows = random_windows(1)
    both = decider(windows)
    assert both.case.startswith("both_valid/") and set(both.scores) == {"body", "left", "right"}
    only_left = decider(windows, right_valid=False)
    assert only_left.case.startswith("left_valid/") and set(only_left.scores) == {"body", "left"}
    neither = decider(windows, left_valid=False, right_valid=False)
    assert (neither.case, neither.combination) == ("no_hand_valid", "body")
    np.testing.assert_array_equal(neither.fused, neither.scores["body"])
    assert neither.class_name == CLASSES[int(np.argmax(neither.scores["body"]))]
    # Every branch of Algorithm 1, one sample each, against hand_rule_fuse.
    body, left, right, expected = hand_rule_world()
    batch = hand_rule.hand_rule_fuse(hand_rule.hand_rule_cases(body, left, right, no_hand_valid="body"))
    for sample_id, want in zip(batch.sample_ids.tolist(), batch.scores):
        scores = {"body": body.select([sample_id]).scores[0]}
        for name, hand in (("left", left), ("right", right)):
            if hand.contains(np.array([sample_id]))[0]:
                scores[name] = hand.select([sample_id]).scores[0]
        decision = realtime.decide(scores, class_names=CLASSES, rest=REST)
        assert decision.case == expected[sample_id]
        np.testing.assert_allclose(decision.fused, want, rtol=1e-6, atol=1e-7, err_msg=sample_id)
        assert decision.label == int(np.argmax(want))


def test_assign_devices_balances_longest_first() -> None:
    placement = realtime.assign_devices({"body": 114.0, "left": 91.0, "right": 91.0}, ["cpu0", "cpu1"])
    assert placement == {"body": "cpu0", "left": "cpu1", "right": "cpu1"}
    assert realtime.assign_devices({"body": 1.0, "left": 1.0, "right": 1.0}, ["a", "b", "c"]) == {
        "body": "a", "left": "b", "right": "c"}
    with pytest.raises(ValueError, match="no devices"):
        realtime.assign_devices({"body": 1.0}, [])


def test_decider_input_errors_name_the_member_and_shape() -> None:
    decider = _decider()
    windows = random_windows(2)
    with pytest.raises(ValueError, match=r"window 'left' has shape \(1, 7, 4, 3\); expected \(M, T, V, C\) = \(1, 8, 4, 3\)"):
        decider({**windows, "left": windows["left"][:7]})
    with pytest.raises(ValueError, match=r"no window given for \['right'\]"):
        decider({"body": windows["body"], "left": windows["left"]})
    networks = tiny_networks()
    with pytest.raises(ValueError, match="needs networks"):
        realtime.EnsembleDecider({"body": networks["body"]}, frames=FRAMES, class_names=CLASSES)
    with pytest.raises(ValueError, match="rest class 'IDLE'"):
        realtime.EnsembleDecider(networks, frames=FRAMES, class_names=CLASSES, rest_class="IDLE")
    with pytest.raises(ValueError, match="has 4 classes, but 3 class names"):
        realtime.EnsembleDecider(networks, frames=FRAMES, class_names=CLASSES[:3])
    with pytest.raises(ValueError, match="with shape \\(4,\\)"):
        realtime.decide({"body": np.zeros(3)}, class_names=CLASSES, rest=REST)


def test_cpu_devices_request_respects_existing_flags(monkeypatch) -> None:
    monkeypatch.setenv("XLA_FLAGS", "--xla_force_host_platform_device_count=3")
    report = tuning.configure(cpu_devices=2)
    assert report.skipped == ("cpu devices: XLA_FLAGS asks for 3 already (kept)",) and report.cpu_devices == 3
    assert os.environ["XLA_FLAGS"] == "--xla_force_host_platform_device_count=3"
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_enable_fast_math=false")
    report = tuning.configure(cpu_devices=2)  # jax is imported in this process: too late
    assert not report.applied and "JAX is imported already" in report.skipped[0] and report.cpu_devices is None
    assert os.environ["XLA_FLAGS"] == "--xla_cpu_enable_fast_math=false"
    with pytest.raises(ValueError, match="cpu_devices must be >= 1"):
        tuning.configure(cpu_devices=0)


def test_cpu_devices_requested_before_jax_gives_that_many_devices() -> None:
    code = ("from jaxshift import tuning; assert tuning.configure(cpu_devices=2).applied == ('2 cpu devices',); "
            "import jax; print(len(jax.devices('cpu')))")
    env = {key: value for key, value in os.environ.items() if key != "XLA_FLAGS"}
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    assert result.stdout.strip().splitlines()[-1] == "2"


def test_networks_load_from_checkpoints_and_mismatches_are_refused(tmp_path) -> None:
    from jaxshift import checkpoint

    networks = tiny_networks()
    paths = {}
    for name, network in networks.items():
        layout = realtime.MEMBER_LAYOUTS[name]
        meta = {"model_config": {"num_classes": 4, "num_joints": JOINTS[name], "num_persons": 1, "in_channels": 3,
                                 "shift_gradient": "reference"},
                "class_names": list(CLASSES), "layout": layout}
        paths[name] = checkpoint.save(tmp_path / f"{name}.ckpt", params=network.params, state=network.state, meta=meta)
    loaded = {name: realtime.Network.load(path) for name, path in paths.items()}
    assert loaded["left"].class_names == CLASSES and loaded["left"].layout == "left_hand"
    assert loaded["body"].config == networks["body"].config
    swapped = {**loaded, "left": loaded["right"], "right": loaded["left"]}
    with pytest.raises(ValueError, match="network 'left' was trained on layout 'right_hand'"):
        realtime.EnsembleDecider(swapped, frames=FRAMES)
    renamed = {**loaded, "right": realtime.Network(loaded["right"].config, loaded["right"].params,
                                                   loaded["right"].state, ("A", "B", "C", "REST"), "right_hand")}
    with pytest.raises(ValueError, match=r"network 'right' was trained on classes \['A', 'B', 'C', 'REST'\]"):
        realtime.EnsembleDecider(renamed, frames=FRAMES)
    unnamed = {name: realtime.Network(n.config, n.params, n.state) for name, n in loaded.items()}
    with pytest.raises(ValueError, match="class_names not given"):
        realtime.EnsembleDecider(unnamed, frames=FRAMES)
