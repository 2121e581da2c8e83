"""Live decisions of the body + left hand + right hand ensemble on one window (batch 1).

    decider = EnsembleDecider({"body": body_net, "left": left_net, "right": right_net}, frames=32,
                              class_names=names)
    decision = decider({"body": body_window, "left": left_window, "right": right_window},
                       left_valid=True, right_valid=True)
    decision.class_name, decision.case, decision.fused

Each network is one :class:`Network` (config, params, state). For latency on a small CPU the
decider, once at construction:

* prepares each network for the window length (:func:`jaxshift.inference.prepare`: the temporal shifts'
  interpolation matrices and joint rows are built once instead of on every call);
* compiles each network with its prepared parameters closed over, so XLA treats them as constants
  (folded batch norm, no per-call argument handling), and spreads the work over the CPU devices JAX
  exposes, which run their programs concurrently. With three or more devices each network runs on
  its own (largest first onto the least loaded device). With two, whole networks would leave a core
  idle for the length of a hand network, so one hand network is split (:func:`plan_split`, by
  multiply-adds): stream A runs the body and then the split hand's last blocks, stream B that hand's
  first blocks and then the other hand, each program ordered after the one before it on its device;
* if asked (``idle_helper_threads=True``; process-wide, :func:`jaxshift.tuning.configure`), sets
  XLA's helper threads to run only on idle cores: its matmul library hands even batch-1 products to
  them, and with two programs side by side they take the other program's core (docs/tuning.md).

JAX exposes one CPU device unless asked for more before it is imported: ask for one per core, at
most three, with ``jaxshift.tuning.configure(cpu_devices=min(3, os.cpu_count()))`` or
``XLA_FLAGS=--xla_force_host_platform_device_count=N``.

A call runs all three networks (so its latency does not depend on which hands are valid), then
applies Algorithm 1 of the thesis (:func:`jaxshift.hand_rule.algorithm1_cases`) to the three score
vectors on the host. The scores equal the softmax of :func:`jaxshift.model.apply` in eval mode up to
float rounding (XLA folds the constant batch norm differently): tests hold them to 1e-5.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from jaxshift import checkpoint, cost, inference, model, tuning
from jaxshift.hand_rule import CASES, COMBINATIONS, HandRuleWeights, algorithm1_cases, combination_weights

MEMBERS: tuple[str, ...] = ("body", "left", "right")


# The joint layout each member's network must have been trained on (checked when known).
MEMBER_LAYOUTS: dict[str, str] = {"body": "body", "left": "left_hand", "right": "right_hand"}


@dataclass(frozen=True, eq=False)
class Network:
    """One trained network: its config, parameters and batch-norm state; ``class_names`` and
    ``layout`` when known (a checkpoint records both), so the decider can check the ensemble."""

    config: model.ModelConfig
    params: Any
    state: Any
    class_names: tuple[str, ...] | None = None
    layout: str | None = None

    @classmethod
    def load(cls, path: str | Path) -> "Network":
        """A network from a jaxshift checkpoint (e.g. a fine-tuning run's ``best.ckpt``)."""
        ckpt = checkpoint.load(path)
        names = ckpt.meta.get("class_names")
        return cls(checkpoint.model_config(ckpt), ckpt.params, ckpt.state,
                   tuple(names) if names is not None else None, ckpt.meta.get("layout"))


@dataclass(frozen=True)
class Decision:
    """One decision. ``scores`` holds the softmax of each network that ran (K,); ``fused`` (K,) the
    weighted sum of the case's networks; ``label`` its argmax; ``case`` the Algorithm 1 branch."""

    label: int
    class_name: str
    case: str
    combination: str
    fused: np.ndarray
    scores: dict[str, np.ndarray]


def assign_devices(costs: Mapping[str, float], devices: Sequence[Any]) -> dict[str, Any]:
    """Greedy longest-first placement: each member, largest cost first, goes to the least loaded
    device (ties to the lower device index). Returns member -> device."""
    if not devices:
        raise ValueError("assign_devices: no devices given")
    load = [0.0] * len(devices)
    placement: dict[str, Any] = {}
    for name in sorted(costs, key=lambda member: (-costs[member], member)):
        index = min(range(len(devices)), key=lambda i: (load[i], i))
        placement[name] = devices[index]
        load[index] += costs[name]
    return placement


def member_costs(networks: Mapping[str, Network], frames: int) -> dict[str, tuple[int, ...]]:
    """Per member, the multiply-adds of each block and, last, of the fc (:func:`jaxshift.cost.block_macs`)."""
    return {name: (*cost.block_macs(network.config, frames), model.FEATURE_CHANNELS * network.config.num_classes)
            for name, network in networks.items()}


@dataclass(frozen=True)
class SplitPlan:
    """Two streams for three members on two devices: stream A runs ``first`` and then ``split`` from
    block ``blocks + 1`` on; stream B runs ``split``'s first ``blocks`` blocks and then ``last``."""

    first: str
    split: str
    last: str
    blocks: int


def plan_split(costs: Mapping[str, Sequence[float]]) -> SplitPlan:
    """The :class:`SplitPlan` whose longer stream costs least, for three members' per-block costs
    (:func:`member_costs`; the last entry, the fc, always goes with the tail). ``first`` is the
    costliest member (ties: the first in :data:`MEMBERS` order); ties between plans go to the
    earlier member in that order and the fewer blocks."""
    if sorted(costs) != sorted(MEMBERS):
        raise ValueError(f"plan_split needs the costs of {list(MEMBERS)}, got {sorted(costs)}")
    total = {name: float(sum(values)) for name, values in costs.items()}
    first = min(MEMBERS, key=lambda name: (-total[name], MEMBERS.index(name)))
    best: tuple[float, SplitPlan] | None = None
    for split in (name for name in MEMBERS if name != first):
        last = next(name for name in MEMBERS if name not in (first, split))
        blocks = costs[split]
        for count in range(len(blocks)):  # the fc (last entry) stays in the tail
            head = float(sum(blocks[:count]))
            longer = max(total[first] + total[split] - head, head + total[last])
            if best is None or longer < best[0]:
                best = (longer, SplitPlan(first, split, last, count))
    assert best is not None
    return best[1]


@dataclass(frozen=True)
class _Stage:
    """One compiled program of a decision: it reads ``inputs`` (member windows by member name, or
    earlier stages' outputs), writes ``outputs`` and runs on ``device``. An input it does not use
    orders it after the stage that makes it (a device starts a program once its inputs exist)."""

    label: str
    device: Any
    program: Callable
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]


def _scores_key(member: str) -> str:
    return f"scores:{member}"


def _on_device(network: Network, device: Any) -> tuple[Any, Any]:
    """(params, state) of ``network`` on ``device``."""
    return jax.device_put(network.params, device), jax.device_put(network.state, device)


def _prepared(network: Network, frames: int, device: Any) -> tuple[Any, Any, Any]:
    """(params, state, plans) of ``network`` on ``device``, the plans for ``frames``-frame windows."""
    params, state = _on_device(network, device)
    return params, state, inference.prepare_jit(network.config, params, frames=frames)


def _softmax(logits: jax.Array) -> jax.Array:
    return jax.nn.softmax(logits[0].astype(jnp.float32))


def _stage(label: str, device: Any, function: Callable, inputs: Sequence[str], outputs: Sequence[str]) -> _Stage:
    # Prepared parameters are closed over: XLA treats them as constants (folded batch norm).
    sharding = jax.sharding.SingleDeviceSharding(device)
    program = jax.jit(function, in_shardings=sharding, out_shardings=sharding)
    return _Stage(label, device, program, tuple(inputs), tuple(outputs))


def _group_stage(networks: Mapping[str, Network], names: Sequence[str], frames: int, device: Any,
                 after: Sequence[str] = ()) -> _Stage:
    """The full networks ``names`` in one program on ``device``: their windows -> their scores; it
    also takes the outputs ``after`` names, unused, to start only once they exist."""
    forwards = [inference.bind(networks[name].config, *_on_device(networks[name], device), frames=frames)
                for name in names]

    def scores(*arguments: jax.Array) -> tuple[jax.Array, ...]:
        return tuple(_softmax(forward(x)) for forward, x in zip(forwards, arguments))

    return _stage("+".join(names), device, scores, [*names, *after], [_scores_key(name) for name in names])


def _split_stages(networks: Mapping[str, Network], plan: SplitPlan, frames: int, devices: Sequence[Any]) -> list[_Stage]:
    """:class:`SplitPlan` as four programs, in dispatch order: the split member's head (B), the first
    member (A), the last member after the head (B), the split member's tail after the first (A)."""
    device_a, device_b = devices
    split = networks[plan.split]
    head_label, tail_label = f"{plan.split}[:{plan.blocks}]", f"{plan.split}[{plan.blocks}:]"
    head_params, head_state, head_plans = _prepared(split, frames, device_b)
    # The same prepared network, not prepared twice.
    tail_params, tail_state, tail_plans = jax.device_put((head_params, head_state, head_plans), device_a)

    def head(x: jax.Array) -> tuple[jax.Array]:
        return (inference.apply_head(split.config, head_params, head_state, x, blocks=plan.blocks, plans=head_plans),)

    def tail(h: jax.Array, _after: jax.Array) -> tuple[jax.Array]:
        return (_softmax(inference.apply_tail(split.config, tail_params, tail_state, h, blocks=plan.blocks,
                                              plans=tail_plans)),)

    return [
        _stage(head_label, device_b, head, [plan.split], [head_label]),
        _group_stage(networks, [plan.first], frames, device_a),
        _group_stage(networks, [plan.last], frames, device_b, after=[head_label]),
        _stage(tail_label, device_a, tail, [head_label, _scores_key(plan.first)], [_scores_key(plan.split)]),
    ]


class EnsembleDecider:
    """Compiled, device-placed body/left/right networks for batch-1 decisions on ``frames``-frame windows.

    networks: ``{"body": Network, "left": Network, "right": Network}``, trained on the same classes
    (and on the body / left_hand / right_hand layouts, where they record it); ``class_names`` (K names,
    default: the body network's) must contain ``rest_class``. weights: the per-combination
    fusion weights (default: the thesis's). devices: where to run (default: every CPU device JAX
    exposes; two give the split plan of the module docstring, recorded in ``split``).
    idle_helper_threads: put XLA's helper threads under ``SCHED_IDLE`` for the rest of the process
    (process-wide, so off by default; Linux CPU backend only; ``idled_helper_threads`` says how many). Compiles every program at construction
    (``compile_seconds``), so the first decision is as fast as the others.
    """

    def __init__(
        self,
        networks: Mapping[str, Network],
        *,
        frames: int,
        class_names: Sequence[str] | None = None,
        rest_class: str = "REST",
        weights: HandRuleWeights = HandRuleWeights(),
        devices: Sequence[Any] | None = None,
        idle_helper_threads: bool = False,
    ) -> None:
        if sorted(networks) != sorted(MEMBERS):
            raise ValueError(f"EnsembleDecider needs networks {list(MEMBERS)}, got {sorted(networks)}")
        if class_names is None:
            class_names = networks["body"].class_names
            if class_names is None:
                raise ValueError("class_names not given and the body network does not record them")
        class_names = tuple(class_names)
        for name, network in networks.items():
            if network.config.num_classes != len(class_names):
                raise ValueError(f"network '{name}' has {network.config.num_classes} classes, but "
                                 f"{len(class_names)} class names were given")
            if network.class_names is not None and tuple(network.class_names) != class_names:
                raise ValueError(f"network '{name}' was trained on classes {list(network.class_names)}, "
                                 f"not {list(class_names)}")
            if network.layout is not None and network.layout != MEMBER_LAYOUTS[name]:
                raise ValueError(f"network '{name}' was trained on layout '{network.layout}'; the '{name}' "
                                 f"member needs '{MEMBER_LAYOUTS[name]}'")
        if rest_class not in class_names:
            raise ValueError(f"rest class {rest_class!r} is not among the class names {list(class_names)}")
        self.frames = frames
        self.class_names = class_names
        self.rest = class_names.index(rest_class)
        self.weights = weights
        self.networks = dict(networks)
        devices = list(devices) if devices is not None else jax.devices("cpu")
        if not devices:
            raise ValueError("EnsembleDecider: no devices given")
        costs = member_costs(networks, frames)
        if len(devices) == 2:
            # Three networks, two cores: whole networks would leave one core idle for the length of a
            # hand network; splitting one between the streams balances them (docs/performance.md).
            self.split: SplitPlan | None = plan_split(costs)
            self._stages = _split_stages(networks, self.split, frames, devices)
        else:
            self.split = None
            placement = assign_devices({name: float(sum(values)) for name, values in costs.items()}, devices)
            self._stages = [_group_stage(networks, [name for name in MEMBERS if placement[name] == device], frames, device)
                            for device in dict.fromkeys(placement.values())]
        # member -> the device that computes its scores (a split member's head runs on the other one).
        self.placement = {name: stage.device for stage in self._stages for name in MEMBERS
                          if _scores_key(name) in stage.outputs}
        # Zero windows stand in for invalid hands (and compile every program once, here).
        self._blanks = {name: np.zeros((1, n.config.num_persons, frames, n.config.num_joints, n.config.in_channels),
                                       np.float32) for name, n in self.networks.items()}
        start = time.perf_counter()
        jax.block_until_ready(self._run(self._blanks))
        self.compile_seconds = time.perf_counter() - start
        # Last: XLA's thread pool must exist (it does once a program has run).
        self.idled_helper_threads = (tuning.configure(idle_helper_threads=True).idled_helper_threads
                                     if idle_helper_threads else 0)

    @property
    def stages(self) -> tuple[tuple[str, Any], ...]:
        """The decision's programs in dispatch order, as ``(label, device)``: a member's name for a
        whole network, ``name[:k]`` / ``name[k:]`` for the two parts of a split one."""
        return tuple((stage.label, stage.device) for stage in self._stages)

    def stage_seconds(self, windows: Mapping[str, Any]) -> tuple[dict[str, np.ndarray], dict[str, float]]:
        """(scores, seconds): the decision's programs run one after another, each to completion,
        with every window valid; ``seconds`` maps each stage's label (:attr:`stages`) to its wall time.
        For measuring the programs apart (``experiments.benchmark``); :meth:`scores` overlaps them."""
        arrays = {name: self._window(name, windows[name]) for name in MEMBERS}
        seconds: dict[str, float] = {}
        values = self._run(arrays, seconds)
        return {name: np.asarray(values[_scores_key(name)]) for name in MEMBERS}, seconds

    def _window(self, name: str, window: Any) -> np.ndarray:
        config = self.networks[name].config
        array = np.asarray(window, np.float32)
        if array.ndim == 3:
            array = array[None]
        expected = (config.num_persons, self.frames, config.num_joints, config.in_channels)
        if array.shape != expected:
            raise ValueError(f"window '{name}' has shape {array.shape}; expected (M, T, V, C) = {expected} "
                             f"(or (T, V, C) for one person)")
        return array[None]

    def _run(self, windows: Mapping[str, np.ndarray], seconds: dict[str, float] | None = None) -> dict[str, Any]:
        """Every stage, in order, on ``windows`` (member -> ``(1, M, T, V, C)``): the values by key
        (member windows, activations, ``scores:<member>``). Each stage is dispatched without waiting
        for the previous ones, unless ``seconds`` asks for each stage's time."""
        values: dict[str, Any] = dict(windows)
        for stage in self._stages:
            # An activation made on another device is copied over; XLA's copy waits for it.
            arguments = [jax.device_put(value, stage.device) if isinstance(value, jax.Array)
                         and value.devices() != {stage.device} else value
                         for value in (values[key] for key in stage.inputs)]
            start = time.perf_counter()
            outputs = stage.program(*arguments)
            if seconds is not None:
                jax.block_until_ready(outputs)
                seconds[stage.label] = time.perf_counter() - start
            values.update(zip(stage.outputs, outputs))
        return values

    def scores(self, windows: Mapping[str, Any], *, left_valid: bool = True, right_valid: bool = True) -> dict[str, np.ndarray]:
        """Softmax scores (K,) of body and of each valid hand. All three networks run on every call
        (the latency does not depend on validity); an invalid hand's window may be omitted."""
        valid = {"body": True, "left": left_valid, "right": right_valid}
        missing = [name for name in MEMBERS if valid[name] and name not in windows]
        if missing:
            raise ValueError(f"no window given for {missing} (windows for: {sorted(windows)})")
        arrays = {name: self._window(name, windows[name]) if valid[name] else self._blanks[name]
                  for name in MEMBERS}
        values = self._run(arrays)
        return {name: np.asarray(values[_scores_key(name)]) for name in MEMBERS if valid[name]}

    def __call__(self, windows: Mapping[str, Any], *, left_valid: bool = True, right_valid: bool = True) -> Decision:
        """Algorithm 1 on one window per valid group; the body window is always needed."""
        scores = self.scores(windows, left_valid=left_valid, right_valid=right_valid)
        return decide(scores, class_names=self.class_names, rest=self.rest, weights=self.weights)


def decide(
    scores: Mapping[str, np.ndarray], *, class_names: Sequence[str], rest: int,
    weights: HandRuleWeights = HandRuleWeights(),
) -> Decision:
    """Algorithm 1 for one sample from the softmax scores (K,) of ``body`` and of each valid hand
    (a hand is valid when its key is present), with the same cases and weights as
    :func:`jaxshift.hand_rule.hand_rule_fuse` (a sample without valid hands gets the body's scores)."""
    if "body" not in scores:
        raise ValueError(f"decide needs the body scores, got {sorted(scores)}")
    num_classes = len(class_names)
    for name, values in scores.items():
        if name not in MEMBERS or np.shape(values) != (num_classes,):
            raise ValueError(f"scores '{name}' must be one of {list(MEMBERS)} with shape ({num_classes},), "
                             f"got shape {np.shape(values)}")
    stacked = np.stack([np.asarray(scores.get(name, np.zeros(num_classes)), np.float32) for name in MEMBERS])
    case = list(CASES)[int(algorithm1_cases(stacked[:, None], np.array(["left" in scores]),
                                            np.array(["right" in scores]), rest)[0])]
    combination = CASES[case]
    fused = np.zeros(num_classes, np.float32)
    for weight, name in zip(combination_weights(combination, weights), COMBINATIONS[combination]):
        fused += np.float32(weight) * stacked[MEMBERS.index(name)]
    label = int(np.argmax(fused))
    return Decision(label, str(class_names[label]), case, combination, fused, {k: np.asarray(v) for k, v in scores.items()})
