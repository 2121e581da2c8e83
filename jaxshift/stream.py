"""Live recognition: wholebody frames in, one decision per frame out.

    recogniser = Recogniser.from_yaml("results/fusion_hrc/recognition.yaml")
    for frame in frames:                       # jaxshift.stream.Frame, from any pose stack
        decision = recogniser.push(frame)      # decision.label, .reason, .fused, .scores, .case ...

A :class:`Frame` is one pose-stack sample in jaxshift's ``wholebody`` layout (``jaxshift.skeleton``):
39 joints = body 0..14, left hand 15..26, right hand 27..38, each with a detection confidence; a
joint counts as observed when its confidence exceeds ``min_confidence`` (0, as the readers do).

Each :class:`Stream` (one per source; ``Recogniser.push`` uses a default one) keeps a sliding window
of the latest frames (a number of frames or of seconds). On every frame the window becomes a raw
sequence and each network's joint group goes through :func:`jaxshift.preprocess.preprocess` with the
:class:`~jaxshift.preprocess.PreprocessConfig` the training data was built with (the complete-frame
rule, resampling to the network's T, the body frame, the group cut), so a group is valid in the
window exactly when ``data_tools.build`` would have kept it as a sample. Each valid group's sample
is fed to its network as the training loader fed it (the input stream and the validity channel the
checkpoint records, ``jaxshift.skeleton.input_stream``, ``jaxshift.data.with_validity``), and the
scores are combined as the config says:

* ``single``: one network; its group invalid -> ``unknown``.
* ``body_hands``: weighted sum of a body and a hands network; either invalid -> ``unknown`` (the
  fusion was measured on samples where both are valid).
* ``body_left_right``: Algorithm 1 of the thesis (:func:`jaxshift.realtime.decide`, the same cases
  and weights as :func:`jaxshift.hand_rule.hand_rule_fuse`) through a
  :class:`jaxshift.realtime.EnsembleDecider`; body invalid -> ``unknown``; no hand valid ->
  ``unknown`` with ``no_hand_valid: exclude`` (the thesis's set), the body alone with ``body``.
* ``coverage``: every listed network whose group is valid, each weighted by its weight times its
  coverage, the share of its group's joint-frames seen (not gap-filled) in the window's sample
  (:func:`jaxshift.coverage_fusion.sample_coverage`, the weighting ``experiments.fusion_search``
  and ``experiments.partial`` measure offline); no group valid -> ``unknown``.

A decision is never carried over: a window that cannot be decided gives ``label == "unknown"`` and
the reason. Two options, both off by default: ``smoothing`` (an exponential moving average of the
fused scores over consecutive decided frames, restarted after every unknown) and ``min_score`` (a
top fused score below it gives ``unknown``, with the scores still reported).

The networks run on the devices JAX gives by default (a GPU if the process has one); nothing
process-wide changes unless asked (``idle_helper_threads=True`` is passed on to the decider).
"""

from __future__ import annotations

import dataclasses
import math
import statistics
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator, Literal, Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from jaxshift import checkpoint, inference
from jaxshift.config import load_yaml
from jaxshift.coverage_fusion import CoverageRule, sample_coverage
from jaxshift.data import with_validity
from jaxshift.dataset import make_sequence
from jaxshift.scoring import checkpoint_stream, checkpoint_validity_channel, fit_problems
from jaxshift.fusion import check_weights
from jaxshift.hand_rule import HandRuleWeights
from jaxshift.preprocess import PreprocessConfig, PreprocessError, group_layout, preprocess
from jaxshift.realtime import EnsembleDecider, Network, decide
from jaxshift.skeleton import get_layout, input_stream

WHOLEBODY = get_layout("wholebody")
UNKNOWN = "unknown"
# Version of the newline-delimited JSON messages (docs/realtime.md).
PROTOCOL_VERSION = 1


@dataclass(frozen=True)
class Frame:
    """One wholebody frame.

    joints: (39, 3) float, the ``wholebody`` layout of ``jaxshift.skeleton`` (x, y, z; metres for 3D
        sources, or 2D + depth after lifting). Coordinates of undetected joints may be anything finite.
    confidence: (39,) in [0, 1]; 0 = joint not detected (its coordinates are ignored).
    timestamp: seconds, any origin; must increase strictly within one stream.
    """

    joints: np.ndarray
    confidence: np.ndarray
    timestamp: float

    def __post_init__(self) -> None:
        joints = np.asarray(self.joints, dtype=np.float32)
        confidence = np.asarray(self.confidence, dtype=np.float32)
        num = WHOLEBODY.num_joints
        if joints.shape != (num, 3):
            raise ValueError(f"Frame.joints: expected shape ({num}, 3) (wholebody layout, x y z), got {joints.shape}")
        if confidence.shape != (num,):
            raise ValueError(f"Frame.confidence: expected shape ({num},), got {confidence.shape}")
        if not np.all(np.isfinite(joints)):
            bad = sorted({int(v) for v in np.argwhere(~np.isfinite(joints))[:, 0]})
            names = ", ".join(WHOLEBODY.joint_names[v] for v in bad[:5]) + (f" and {len(bad) - 5} more" if len(bad) > 5 else "")
            raise ValueError(f"Frame.joints: non-finite coordinates at {len(bad)} joints ({names}); give an "
                             "undetected joint confidence 0 and any finite coordinates")
        if not np.all(np.isfinite(confidence)) or np.any(confidence < 0) or np.any(confidence > 1):
            raise ValueError("Frame.confidence: every value must be finite and within [0, 1]")
        try:
            timestamp = float(self.timestamp)
        except (TypeError, ValueError):
            raise ValueError(f"Frame.timestamp: expected a number of seconds, got {self.timestamp!r}") from None
        if not math.isfinite(timestamp):
            raise ValueError(f"Frame.timestamp: must be a finite number of seconds, got {self.timestamp!r}")
        # Read-only copies: a frame kept in a window must not change when the caller reuses its buffer.
        joints, confidence = joints.copy(), confidence.copy()
        joints.flags.writeable = False
        confidence.flags.writeable = False
        object.__setattr__(self, "joints", joints)
        object.__setattr__(self, "confidence", confidence)
        object.__setattr__(self, "timestamp", timestamp)


# ---------------------------------------------------------------------------------------- config


@dataclass(frozen=True)
class WindowConfig:
    """The sliding window: the latest ``frames`` frames, or the frames of the latest ``seconds``
    (those with ``timestamp > newest - seconds``); give exactly one."""

    frames: int | None = None
    seconds: float | None = None

    def __post_init__(self) -> None:
        if (self.frames is None) == (self.seconds is None):
            raise ValueError("give exactly one of window.frames and window.seconds")
        if self.frames is not None and self.frames < 1:
            raise ValueError(f"window.frames must be >= 1, got {self.frames}")
        if self.seconds is not None and not (math.isfinite(self.seconds) and self.seconds > 0):
            raise ValueError(f"window.seconds must be > 0, got {self.seconds}")


@dataclass(frozen=True)
class BodyHandsRule:
    """``body_hands``: fused = weights[0] * body + weights[1] * hands (network names)."""

    weights: tuple[float, float]
    body: str = "body"
    hands: str = "hands"

    def __post_init__(self) -> None:
        check_weights(self.weights, 2, what="body_hands.weights")


@dataclass(frozen=True)
class HandRule:
    """``body_left_right``: Algorithm 1 on the networks named ``body``, ``left``, ``right``.

    rest_class: the class a resting hand predicts (any class name). no_hand_valid: a window with the
    body valid but neither hand gives ``unknown`` (``exclude``) or the body's scores (``body``).
    """

    body: str = "body"
    left: str = "left_hand"
    right: str = "right_hand"
    rest_class: str = "REST"
    no_hand_valid: Literal["exclude", "body"] = "exclude"
    weights: HandRuleWeights = field(default_factory=HandRuleWeights)


@dataclass(frozen=True)
class RecognitionConfig:
    """What a :class:`Recogniser` loads (YAML; ``experiments.fusion_search`` writes one).

    networks: name -> checkpoint path (relative to the working directory); each checkpoint records
        the joint group it was trained on. Only the networks ``combine`` uses are loaded.
    preprocess: the training data's preprocessing (``data_tools.build`` records it in every group
        dataset; fusion_search copies it from there).
    window: the sliding window (frames or seconds).
    combine: ``single`` (the network named ``single``, or the only one), ``body_hands``,
        ``body_left_right`` or ``coverage`` (their sections say which networks and weights).
    min_confidence: a joint is observed when its confidence exceeds this (the readers' rule).
    smoothing: 0 = off; else each decided frame's fused scores are ``smoothing * previous +
        (1 - smoothing) * current``, restarted after an unknown.
    min_score: 0 = off; else a top fused score below it gives ``unknown``.
    """

    networks: dict[str, str]
    preprocess: PreprocessConfig
    window: WindowConfig
    combine: Literal["single", "body_hands", "body_left_right", "coverage"] = "single"
    single: str | None = None
    body_hands: BodyHandsRule | None = None
    body_left_right: HandRule | None = None
    coverage: CoverageRule | None = None
    min_confidence: float = 0.0
    smoothing: float = 0.0
    min_score: float = 0.0

    def __post_init__(self) -> None:
        if not self.networks:
            raise ValueError("networks: give at least one checkpoint")
        if self.combine == "single":
            if self.single is None and len(self.networks) != 1:
                raise ValueError(f"combine 'single' with {len(self.networks)} networks: say which in 'single'")
        elif getattr(self, self.combine) is None:
            raise ValueError(f"combine '{self.combine}' needs the '{self.combine}' section")
        for role, name in self.roles().items():
            if name not in self.networks:
                raise ValueError(f"{role} names network '{name}', which is not in networks: {sorted(self.networks)}")
        if not 0.0 <= self.min_confidence < 1.0:
            raise ValueError(f"min_confidence must be within [0, 1), got {self.min_confidence}")
        if not 0.0 <= self.smoothing < 1.0:
            raise ValueError(f"smoothing must be within [0, 1) (0 = off), got {self.smoothing}")
        if not 0.0 <= self.min_score <= 1.0:
            raise ValueError(f"min_score must be within [0, 1] (0 = off), got {self.min_score}")

    def required_groups(self) -> dict[str, str]:
        """role -> the joint group its network must have been trained on (``single``: any)."""
        if self.combine == "body_hands":
            return {"body_hands.body": "body", "body_hands.hands": "hands"}
        if self.combine == "body_left_right":
            return {"body_left_right.body": "body", "body_left_right.left": "left_hand",
                    "body_left_right.right": "right_hand"}
        return {}

    def roles(self) -> dict[str, str]:
        """The networks ``combine`` uses: role (config field) -> network name, in fusion order."""
        if self.combine == "single":
            return {"single": self.single if self.single is not None else next(iter(self.networks))}
        if self.combine == "body_hands":
            rule = self.body_hands
            return {"body_hands.body": rule.body, "body_hands.hands": rule.hands}
        if self.combine == "coverage":
            return {f"coverage.networks[{index}]": name for index, name in enumerate(self.coverage.networks)}
        rule = self.body_left_right
        return {"body_left_right.body": rule.body, "body_left_right.left": rule.left,
                "body_left_right.right": rule.right}


def load_config(path: str | Path, overrides: dict | None = None) -> RecognitionConfig:
    """A :class:`RecognitionConfig` from YAML (errors name the file, line and field)."""
    return load_yaml(RecognitionConfig, path, overrides)


# -------------------------------------------------------------------------------------- decision


@dataclass(frozen=True)
class GroupInput:
    """One network's input from a window: x (1, M, T, V, C) as its training loader fed it, and the
    share of its joint group's joint-frames seen there (:func:`jaxshift.coverage_fusion.sample_coverage`)."""

    x: np.ndarray
    coverage: float


@dataclass(frozen=True)
class Decision:
    """The decision on one frame's window.

    label: the class name, or ``"unknown"`` (then ``reason`` says why; ``class_index`` is None).
    fused: (K,) the combined (and, with smoothing, smoothed) scores, None when no network could run.
    scores: network name -> (K,) softmax of each network whose group was valid.
    valid: network name -> whether its group was valid in the window.
    case: which validity case decided: the Algorithm 1 branch, ``body+hands``, ``single``,
        ``coverage``, or for an unknown ``<network>_invalid`` / ``no_hand_valid`` / ``none_valid`` /
        ``below_min_score``.
    coverage: network name -> its coverage in the window (0 where its group was not valid).
    span: (first, last) timestamp of the window's frames; frames: how many it held.
    latency: seconds from the frame's arrival in :meth:`Stream.push` to this decision.
    """

    label: str
    class_index: int | None
    reason: str
    fused: np.ndarray | None
    scores: dict[str, np.ndarray]
    valid: dict[str, bool]
    case: str
    timestamp: float
    span: tuple[float, float]
    frames: int
    latency: float
    coverage: dict[str, float] = field(default_factory=dict)

    @property
    def decided(self) -> bool:
        return self.class_index is not None

    def to_dict(self) -> dict[str, Any]:
        """The decision as JSON-ready data (the wire protocol's ``decision`` message)."""
        def values(array: np.ndarray | None) -> list[float] | None:
            return None if array is None else [round(float(v), 7) for v in array]

        return {
            "type": "decision",
            "timestamp": self.timestamp,
            "label": self.label,
            "score": None if self.fused is None else round(float(np.max(self.fused)), 7),
            "reason": self.reason,
            "case": self.case,
            "fused": values(self.fused),
            "scores": {name: values(array) for name, array in self.scores.items()},
            "valid": dict(self.valid),
            "coverage": {name: round(float(value), 7) for name, value in self.coverage.items()},
            "span": list(self.span),
            "frames": self.frames,
            "latency_ms": round(1000.0 * self.latency, 4),
        }


# ------------------------------------------------------------------------------------ recogniser


class _Scorer:
    """One network compiled for batch-1 windows of ``frames`` frames on ``device``, its prepared
    parameters closed over (constants to XLA, as in :mod:`jaxshift.realtime`)."""

    def __init__(self, network: Network, frames: int, device: Any) -> None:
        forward = inference.bind(network.config, jax.device_put(network.params, device),
                                 jax.device_put(network.state, device), frames=frames)

        def scores(x: jax.Array) -> jax.Array:
            return jax.nn.softmax(forward(x)[0].astype(jnp.float32))

        sharding = jax.sharding.SingleDeviceSharding(device)
        self._program = jax.jit(scores, in_shardings=sharding, out_shardings=sharding)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """x: (1, M, T, V, C) -> (K,) softmax scores."""
        return np.asarray(self._program(x))


class Recogniser:
    """Compiled networks and the rules of one recognition config; :meth:`stream` gives each source
    its own window, :meth:`push` feeds a default one.

    networks: already loaded networks by name, fed joint coordinates without a validity channel
        (else each is loaded from its checkpoint, which records its input stream and channels).
    devices: where the networks run (default: JAX's default devices, a GPU when there is one).
    idle_helper_threads: passed to :class:`jaxshift.realtime.EnsembleDecider` (process-wide: it
        lowers the priority of XLA's helper threads); off unless asked.
    Everything is compiled here, so the first decision is as fast as the others.
    """

    def __init__(
        self,
        config: RecognitionConfig,
        *,
        networks: Mapping[str, Network] | None = None,
        devices: Sequence[Any] | None = None,
        idle_helper_threads: bool = False,
    ) -> None:
        self.config = config
        self.frames = config.preprocess.num_frames
        roles = config.roles()
        names = list(dict.fromkeys(roles.values()))
        loaded: dict[str, Network] = {}
        # name -> (input stream, validity channel): how the training loader fed the network.
        self.inputs: dict[str, tuple[str, bool]] = {}
        for name in names:
            if networks is not None and name in networks:
                loaded[name], self.inputs[name] = networks[name], ("joint", False)
            else:
                loaded[name], self.inputs[name] = _load_network(config.networks[name])
        self.networks = loaded
        # name -> the wholebody joint group live recognition feeds it: its role's, else its layout's.
        self.groups: dict[str, str] = {}
        required = config.required_groups()
        for role, name in roles.items():
            group = _fed_group(name, loaded[name], role, required.get(role))
            source = None if networks is not None and name in networks else config.networks[name]
            _check_fits(name, source, loaded[name], group, role if role in required else None,
                        validity=self.inputs[name][1])
            self.groups.setdefault(name, group)
        class_names: tuple[str, ...] | None = None
        for name, network in loaded.items():
            if network.class_names is None:
                raise ValueError(f"network '{name}': its checkpoint records no class_names")
            if class_names is None:
                class_names = tuple(network.class_names)
            elif tuple(network.class_names) != class_names:
                raise ValueError(f"network '{name}' was trained on classes {list(network.class_names)}, "
                                 f"network '{names[0]}' on {list(class_names)}; fused networks share one label space")
        assert class_names is not None
        self.class_names = class_names
        devices = list(devices) if devices is not None else jax.devices()
        if not devices:
            raise ValueError("Recogniser: no devices given")
        self.devices = tuple(devices)
        start = time.perf_counter()
        self._decider: EnsembleDecider | None = None
        self._scorers: dict[str, _Scorer] = {}
        if config.combine == "body_left_right":
            rule = config.body_left_right
            self._members = {"body": rule.body, "left": rule.left, "right": rule.right}
            self._decider = EnsembleDecider(
                {member: loaded[name] for member, name in self._members.items()}, frames=self.frames,
                class_names=class_names, rest_class=rule.rest_class, weights=rule.weights, devices=devices,
                idle_helper_threads=idle_helper_threads,
            )
        else:
            for name in names:
                scorer = _Scorer(loaded[name], self.frames, devices[0])
                scorer(self._blank(name))  # compiles
                self._scorers[name] = scorer
        self.compile_seconds = time.perf_counter() - start
        self._rest = self._rest_index()
        self._default: Stream | None = None

    @classmethod
    def from_yaml(cls, path: str | Path, overrides: dict | None = None, **options: Any) -> "Recogniser":
        return cls(load_config(path, overrides), **options)

    def reconfigured(self, config: RecognitionConfig) -> "Recogniser":
        """This recogniser's compiled networks under ``config``, which may change the window, the
        rule's options and weights, smoothing and thresholds, but not which checkpoints play which
        role nor the preprocessing (those are compiled in)."""
        same = {role: self.config.networks[name] for role, name in self.config.roles().items()}
        wanted = {role: config.networks[name] for role, name in config.roles().items()}
        if config.combine != self.config.combine or wanted != same or config.preprocess != self.config.preprocess:
            raise ValueError("reconfigured: combine, the networks' checkpoints and preprocess must stay the same; "
                             "build a new Recogniser for other networks")
        copy = object.__new__(Recogniser)
        copy.__dict__.update(self.__dict__, config=config, _default=None)
        copy._rest = copy._rest_index()
        return copy

    def _rest_index(self) -> int:
        if self.config.combine != "body_left_right":
            return -1
        rest_class = self.config.body_left_right.rest_class
        if rest_class not in self.class_names:
            raise ValueError(f"body_left_right.rest_class {rest_class!r} is not among the class names "
                             f"{list(self.class_names)}")
        return self.class_names.index(rest_class)

    def stream(self) -> "Stream":
        """A new, empty window (one per client or camera)."""
        return Stream(self)

    def push(self, frame: Frame) -> Decision:
        """The default stream's decision on ``frame`` (see :meth:`Stream.push`)."""
        if self._default is None:
            self._default = self.stream()
        return self._default.push(frame)

    def _blank(self, name: str) -> np.ndarray:
        config = self.networks[name].config
        return np.zeros((1, config.num_persons, self.frames, config.num_joints, config.in_channels), np.float32)

    def model_input(self, name: str, window: Any) -> np.ndarray | str:
        """Network ``name``'s input (1, M, T, V, C) from a raw wholebody window sequence
        (:class:`jaxshift.dataset.Sequence`, M = 1), or the reason its group is not valid there."""
        prepared = self.group_input(name, window)
        return prepared if isinstance(prepared, str) else prepared.x

    def group_input(self, name: str, window: Any) -> GroupInput | str:
        """Network ``name``'s :class:`GroupInput` from a raw wholebody window sequence, or the reason
        its group is not valid there."""
        try:
            sample = preprocess(window, WHOLEBODY, self.groups[name], self.config.preprocess)
        except PreprocessError as error:
            # The build drops these windows too: the group is not valid in them.
            return str(error).removeprefix(f"sample '{window.sample_id}': ")
        config = self.networks[name].config
        # Unobserved joints (a config that keeps partial frames) and further persons are zeros and
        # unobserved, then the stream and validity channel follow, as the training loader makes them.
        x = np.zeros((1, config.num_persons, self.frames, config.num_joints, 3), np.float32)
        observed = np.zeros(x.shape[:-1], bool)
        observed[0, 0] = sample.mask[:, 0]
        x[0, 0] = np.where(observed[0, 0, ..., None], sample.joints[:, 0], np.float32(0.0))
        stream, validity = self.inputs[name]
        coverage = sample_coverage(sample.mask, sample.filled)
        if stream != "joint":
            x, observed = input_stream(x, get_layout(self.groups[name]), stream, observed, fill=0.0)
        return GroupInput(with_validity(x, observed) if validity else x, coverage)

    def model_inputs(self, window: Any) -> dict[str, GroupInput | str]:
        """:meth:`group_input` of every network used, by name."""
        return {name: self.group_input(name, window) for name in self.networks}

    def decide(self, prepared: Mapping[str, GroupInput | str]) -> tuple[np.ndarray | None, dict[str, np.ndarray], str, str]:
        """(fused, scores, case, reason) from each used network's input or invalidity reason
        (:meth:`model_inputs`); ``fused`` is None when the window cannot be decided."""
        config = self.config
        valid = {name: not isinstance(value, str) for name, value in prepared.items()}
        inputs = {name: value.x if valid[name] else value for name, value in prepared.items()}

        def invalid(name: str) -> tuple[None, dict, str, str]:
            return None, {}, f"{name}_invalid", f"{name}: {inputs[name]}"

        if config.combine == "body_left_right":
            rule = config.body_left_right
            if not valid[rule.body]:
                return invalid(rule.body)
            if not (valid[rule.left] or valid[rule.right]) and rule.no_hand_valid == "exclude":
                return None, {}, "no_hand_valid", (f"neither hand is valid ({rule.left}: {inputs[rule.left]}; "
                                                   f"{rule.right}: {inputs[rule.right]})")
            windows = {member: inputs[name] for member, name in self._members.items() if valid[name]}
            member_scores = self._decider.scores({m: w[0] for m, w in windows.items()},
                                                 left_valid="left" in windows, right_valid="right" in windows)
            decision = decide(member_scores, class_names=self.class_names, rest=self._rest, weights=rule.weights)
            scores = {self._members[member]: values for member, values in decision.scores.items()}
            return decision.fused, scores, decision.case, ""
        if config.combine == "body_hands":
            rule = config.body_hands
            for name in (rule.body, rule.hands):
                if not valid[name]:
                    return invalid(name)
            scores = {name: self._scorers[name](inputs[name]) for name in (rule.body, rule.hands)}
            fused = np.float32(rule.weights[0]) * scores[rule.body] + np.float32(rule.weights[1]) * scores[rule.hands]
            return fused, scores, "body+hands", ""
        if config.combine == "coverage":
            rule = config.coverage
            seen = [name for name in rule.networks if valid[name] and prepared[name].coverage > 0]
            if not seen:
                return None, {}, "none_valid", "no network saw its joint group (" + "; ".join(
                    f"{name}: {inputs[name] if not valid[name] else 'nothing seen'}" for name in rule.networks) + ")"
            scores = {name: self._scorers[name](inputs[name]) for name in seen}
            # The offline fusion's float32 sum (coverage_fusion.coverage_fuse), in the networks' order.
            fused = np.zeros(len(self.class_names), np.float32)
            for name, weight in zip(rule.networks, rule.fixed_weights()):
                if name in scores:
                    fused += np.float32(weight) * (np.float32(prepared[name].coverage) * scores[name])
            return fused, scores, "coverage", ""
        (name,) = inputs
        if not valid[name]:
            return invalid(name)
        scores = {name: self._scorers[name](inputs[name])}
        return scores[name], scores, "single", ""


def _load_network(path: str) -> tuple[Network, tuple[str, bool]]:
    """A checkpoint's network and how it was fed: (input stream, validity channel)."""
    ckpt = checkpoint.load(path)
    names = ckpt.meta.get("class_names")
    network = Network(checkpoint.model_config(ckpt), ckpt.params, ckpt.state,
                      tuple(names) if names is not None else None, ckpt.meta.get("layout"))
    return network, (checkpoint_stream(ckpt.meta), checkpoint_validity_channel(ckpt.meta))


def _fed_group(name: str, network: Network, role: str, required: str | None) -> str:
    """The wholebody joint group live recognition feeds network ``name`` in ``role``: the role's
    (``required``), else (``single``) the one its checkpoint's layout names."""
    if network.layout is None:
        raise ValueError(f"network '{name}': its checkpoint records no layout, so its joint group is unknown")
    if required is not None:
        return required
    try:
        group_layout(WHOLEBODY, network.layout)
    except KeyError:
        known = ", ".join(["wholebody", *sorted(WHOLEBODY.groups)])
        raise ValueError(f"network '{name}' was trained on layout '{network.layout}', not a wholebody group "
                         f"({known})") from None
    return network.layout


def _check_fits(name: str, source: str | None, network: Network, group: str, role: str | None, *,
                validity: bool) -> None:
    """Refuse network ``name`` (loaded from checkpoint ``source``, None when given loaded) unless it
    fits joint ``group`` as :meth:`Recogniser.model_input` feeds it, by the check training and
    evaluation use (:func:`jaxshift.scoring.fit_problems`): the group's layout and joints (V), x, y, z
    and the validity channel where its training had one (C). M and the input stream are the network's
    own (further persons are zeros, the stream is the one its checkpoint records), so they always fit."""
    layout = group_layout(WHOLEBODY, group)
    channels = 3 + int(validity)
    meta = {"layout": network.layout, "model_config": dataclasses.asdict(network.config)}
    wanted = dataclasses.replace(network.config, num_joints=layout.num_joints, in_channels=channels)
    problems = fit_problems(meta, group, wanted, fed="the group")
    if problems:
        named = f"network '{name}'" + (f" ({source})" if source is not None else "")
        whose = f"the group of {role}" if role is not None else "the group of its layout"
        raise ValueError(f"{named} does not fit joint group '{group}' as live recognition feeds it: it "
                         + "; ".join(problems) + f" ({whose}: V={layout.num_joints}, C={channels}: x, y, z"
                         + (", validity)" if validity else ")"))


class Stream:
    """One source's sliding window and smoothing state; :meth:`push` gives a decision per frame."""

    def __init__(self, recogniser: Recogniser) -> None:
        self.recogniser = recogniser
        self.window_config = recogniser.config.window
        self._frames: deque[Frame] = deque(maxlen=self.window_config.frames)
        self._smoothed: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self._frames)

    def reset(self) -> None:
        """Forget the window and the smoothing (e.g. when the source restarts its clock)."""
        self._frames.clear()
        self._smoothed = None

    def push(self, frame: Frame) -> Decision:
        """Add ``frame`` to the window and decide on the window. A timestamp not after the previous
        frame's is refused (ValueError), anything but a :class:`Frame` too (TypeError); the window is
        unchanged then."""
        started = time.perf_counter()
        if not isinstance(frame, Frame):
            raise TypeError(f"Stream.push takes a jaxshift.stream.Frame, got {type(frame).__name__}")
        if self._frames and not frame.timestamp > self._frames[-1].timestamp:
            raise ValueError(f"frame timestamp {frame.timestamp} is not after the previous frame's "
                             f"{self._frames[-1].timestamp}; timestamps must increase within a stream")
        self._frames.append(frame)
        if self.window_config.seconds is not None:
            oldest = frame.timestamp - self.window_config.seconds
            while self._frames[0].timestamp <= oldest:
                self._frames.popleft()
        return self._decide(started)

    def window(self) -> Any:
        """The window as a raw wholebody :class:`jaxshift.dataset.Sequence` (T, 1, 39, 3): joints
        NaN and mask False where a joint's confidence is at most ``min_confidence``."""
        frames = self._frames
        joints = np.stack([f.joints for f in frames])[:, None]
        observed = np.stack([f.confidence for f in frames])[:, None] > self.recogniser.config.min_confidence
        times = np.array([f.timestamp for f in frames], np.float64)
        return make_sequence("window", joints, observed, times)

    def _decide(self, started: float) -> Decision:
        recogniser = self.recogniser
        config = recogniser.config
        window = self.window()
        inputs = recogniser.model_inputs(window)
        fused, scores, case, reason = recogniser.decide(inputs)
        if fused is not None and config.smoothing > 0:
            if self._smoothed is not None:
                fused = np.float32(config.smoothing) * self._smoothed + np.float32(1 - config.smoothing) * fused
            self._smoothed = fused
        elif fused is None:
            self._smoothed = None
        index: int | None = None
        if fused is not None:
            index = int(np.argmax(fused))
            if float(fused[index]) < config.min_score:
                case, reason = "below_min_score", (f"top score {float(fused[index]):.4f} "
                                                   f"({recogniser.class_names[index]}) below min_score {config.min_score}")
                index = None
        times = window.frame_time
        return Decision(
            label=recogniser.class_names[index] if index is not None else UNKNOWN,
            class_index=index,
            reason=reason,
            fused=fused,
            scores=scores,
            valid={name: not isinstance(value, str) for name, value in inputs.items()},
            coverage={name: 0.0 if isinstance(value, str) else value.coverage for name, value in inputs.items()},
            case=case,
            timestamp=float(times[-1]),
            span=(float(times[0]), float(times[-1])),
            frames=len(times),
            latency=time.perf_counter() - started,
        )


# ------------------------------------------------------------------------------ wire protocol


class ProtocolError(ValueError):
    """A message that is not a valid frame; the text says which field and what was expected."""


def frame_from_message(message: Any) -> Frame:
    """A :class:`Frame` from a decoded ``frame`` message (docs/realtime.md)::

        {"timestamp": 0.033, "joints": [[x, y, z] or null, ... 39], "confidence": [c, ... 39]}

    ``null`` marks an undetected joint; ``confidence`` may be left out: 1 for every given joint
    and 0 for the null ones. ``type`` (``"frame"``) and ``id`` (echoed back) are optional.
    """
    if not isinstance(message, dict):
        raise ProtocolError(f"expected a JSON object, got {type(message).__name__}")
    kind = message.get("type", "frame")
    if kind != "frame":
        raise ProtocolError(f"field 'type': expected \"frame\", got {kind!r}")
    unknown = sorted(set(message) - {"type", "id", "timestamp", "joints", "confidence"})
    if unknown:
        raise ProtocolError(f"unknown fields {unknown}; a frame has timestamp, joints, confidence, id, type")
    for key in ("timestamp", "joints"):
        if key not in message:
            raise ProtocolError(f"field '{key}' is missing")
    timestamp = message["timestamp"]
    if isinstance(timestamp, bool) or not isinstance(timestamp, (int, float)):
        raise ProtocolError(f"field 'timestamp': expected a number of seconds, got {timestamp!r}")
    rows = message["joints"]
    num = WHOLEBODY.num_joints
    if not isinstance(rows, list) or len(rows) != num:
        raise ProtocolError(f"field 'joints': expected a list of {num} joints (wholebody layout), "
                            f"got {len(rows) if isinstance(rows, list) else type(rows).__name__}")
    joints = np.zeros((num, 3), np.float32)
    given = np.zeros(num, bool)
    for index, row in enumerate(rows):
        if row is None:
            continue
        if (not isinstance(row, list) or len(row) != 3
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in row)):
            raise ProtocolError(f"field 'joints[{index}]' ({WHOLEBODY.joint_names[index]}): expected [x, y, z] "
                                f"numbers or null, got {str(row)[:40]}")
        joints[index] = row
        given[index] = True
    if "confidence" in message:
        values = message["confidence"]
        if (not isinstance(values, list) or len(values) != num
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)):
            raise ProtocolError(f"field 'confidence': expected a list of {num} numbers in [0, 1]")
        confidence = np.where(given, np.asarray(values, np.float32), np.float32(0.0))
    else:
        confidence = given.astype(np.float32)
    try:
        return Frame(joints, confidence, float(timestamp))
    except ValueError as error:
        raise ProtocolError(str(error)) from None


def hello_message(recogniser: Recogniser) -> dict[str, Any]:
    """The first message a server sends: what its decisions mean."""
    config = recogniser.config
    return {
        "type": "hello",
        "protocol": PROTOCOL_VERSION,
        "class_names": list(recogniser.class_names),
        "combine": config.combine,
        "networks": dict(recogniser.groups),
        "window": dataclasses.asdict(config.window),
        "num_frames": recogniser.frames,
    }


# ------------------------------------------------------------------------------------ latency


def measure_latency(recogniser: Recogniser, frames: Sequence[Frame], repeats: int) -> dict[str, Any]:
    """Frame-to-decision latency of ``recogniser`` (window upkeep, preprocessing, networks, fusion):
    ``frames`` are replayed through a new stream, once untimed to fill the window, then ``repeats``
    timed pushes cycling through them, restamped to keep the timestamps increasing.

    Returns milliseconds (median, p99, mean, min, max), the count, how many timed decisions were
    unknown (a replay that only measures the unknown path would time much less work), and
    ``preprocess_median_ms``: the window and every group's preprocessing alone, timed as often on
    the last window.
    """
    if not frames:
        raise ValueError("measure_latency: no frames given")
    if repeats < 1:
        raise ValueError(f"measure_latency: repeats must be >= 1, got {repeats}")
    times = np.array([f.timestamp for f in frames], np.float64)
    steps = np.diff(times)
    step = float(np.median(steps)) if len(steps) and np.median(steps) > 0 else 1.0 / 30.0
    replay = [Frame(frames[i % len(frames)].joints, frames[i % len(frames)].confidence, i * step)
              for i in range(len(frames) + repeats)]
    stream = recogniser.stream()
    for frame in replay[:len(frames)]:
        stream.push(frame)
    seconds, unknown = [], 0
    for frame in replay[len(frames):]:
        start = time.perf_counter()
        decision = stream.push(frame)
        seconds.append(time.perf_counter() - start)
        unknown += not decision.decided
    preprocessing = []
    for _ in range(repeats):
        start = time.perf_counter()
        recogniser.model_inputs(stream.window())
        preprocessing.append(time.perf_counter() - start)
    ms = np.asarray(seconds) * 1000.0
    return {
        "median_ms": float(np.median(ms)),
        "p99_ms": float(np.percentile(ms, 99)),
        "mean_ms": float(statistics.fmean(ms)),
        "min_ms": float(ms.min()),
        "max_ms": float(ms.max()),
        "count": int(len(ms)),
        "unknown": int(unknown),
        "preprocess_median_ms": float(np.median(preprocessing)) * 1000.0,
    }


def frames_from_sequence(joints: np.ndarray, mask: np.ndarray, frame_time: np.ndarray) -> Iterator[Frame]:
    """Frames of a recorded wholebody sequence of person 0: joints (T, M, 39, 3), mask (T, M, 39),
    frame_time (T,); a joint is given confidence 1 where observed, 0 (coordinates 0) where not."""
    for t in range(len(frame_time)):
        observed = np.asarray(mask[t, 0], bool)
        yield Frame(np.where(observed[:, None], joints[t, 0], 0.0), observed.astype(np.float32), float(frame_time[t]))
