"""Shift-GCN (Cheng et al., CVPR 2020) as pure JAX functions, faithful to the original PyTorch code.

    params, state = init(key, config)
    logits, state = apply(config, params, state, x, train=True)      # x: (N, M, T, V, C)

The network as the paper has it: data_bn (the stem), ten blocks of a shift gcn (spatial shift,
masked linear map, spatial shift, BN, optional down path) and a shift tcn (BN, temporal shift, 1x1
conv, temporal shift, BN) with residuals, then a mean over frames, joints and persons and the fc.

``params`` and ``state`` are nested dicts whose '.'-joined paths are the original state_dict names
(``params["l1"]["gcn1"]["Linear_weight"]`` is ``l1.gcn1.Linear_weight``, with the original shape);
``state`` holds every batch norm's ``running_mean``, ``running_var`` and ``num_batches_tracked``.
:func:`state_dict_entries` describes every entry once: init draws from it and
:mod:`jaxshift.state_dict` imports and exports the original format with it.

Internally everything runs in the ``(C, V, B, T)`` layout (``B = N*M``, ``b = n*M + m``): channels
first, frames innermost, which keeps the spatial shift a row gather, makes every 1x1 convolution
one matmul and lets batch norm fuse without transposes. Inference-only preparation (precomputed
temporal-shift plans, materialised block outputs, head/tail splits) is :mod:`jaxshift.inference`.
See ``docs/model.md``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Iterator, Literal

import jax
import jax.numpy as jnp
import numpy as np

from jaxshift import nn, shift
from jaxshift.tree import unflatten

Params = dict[str, Any]
State = dict[str, Any]
# (which shift of the tcn: "shift_in" | "shift_out", its positions {"xpos", "ypos"}, x: (C, V, B, T),
#  stride) -> (C, V, B, T // stride)
TemporalShift = Callable[[str, Params, jax.Array, int], jax.Array]


@dataclass(frozen=True)
class ModelConfig:
    """The network's shape and the shift-position gradient rule.

    num_classes: K; num_joints: V; num_persons: M (persons are averaged after the last block);
    in_channels: C of the input coordinates (the original hard-codes 3; any value works here).
    shift_gradient: ``reference`` - the original CUDA extension's ``0.01*sign`` rule for ypos and 0
    for xpos; ``autodiff`` - the true gradient of both positions.
    """

    num_classes: int
    num_joints: int
    num_persons: int = 1
    in_channels: int = 3
    shift_gradient: Literal["reference", "autodiff"] = "reference"

    def __post_init__(self) -> None:
        for name in ("num_classes", "num_joints", "num_persons", "in_channels"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"ModelConfig.{name} must be a positive int, got {value!r}")
        if self.shift_gradient not in shift.SHIFT_GRADIENTS:
            raise ValueError(
                f"ModelConfig.shift_gradient must be one of {shift.SHIFT_GRADIENTS}, got {self.shift_gradient!r}"
            )


@dataclass(frozen=True)
class BlockSpec:
    """One TCN_GCN_unit: ``residual`` is ``none`` (l1), ``identity`` or ``conv`` (strided 1x1 conv + BN)."""

    name: str
    in_channels: int
    out_channels: int
    stride: int
    residual: Literal["none", "identity", "conv"]

    @property
    def has_down(self) -> bool:
        # The gcn's own `down` path exists exactly when the channel count changes.
        return self.in_channels != self.out_channels


def block_specs(in_channels: int = 3) -> tuple[BlockSpec, ...]:
    """The ten blocks of Shift-GCN (l1 takes ``in_channels``; the original hard-codes 3)."""
    return (
        BlockSpec("l1", in_channels, 64, 1, "none"),
        BlockSpec("l2", 64, 64, 1, "identity"),
        BlockSpec("l3", 64, 64, 1, "identity"),
        BlockSpec("l4", 64, 64, 1, "identity"),
        BlockSpec("l5", 64, 128, 2, "conv"),
        BlockSpec("l6", 128, 128, 1, "identity"),
        BlockSpec("l7", 128, 128, 1, "identity"),
        BlockSpec("l8", 128, 256, 2, "conv"),
        BlockSpec("l9", 256, 256, 1, "identity"),
        BlockSpec("l10", 256, 256, 1, "identity"),
    )


BLOCKS: tuple[str, ...] = ("data_bn",) + tuple(spec.name for spec in block_specs()) + ("fc",)
FEATURE_CHANNELS = 256
TEMPORAL_DOWNSAMPLING = 4


# ---------------------------------------------------------------------------------------------
# The parameters, entry by entry in the original state_dict order: the single description used by
# init here and by the import and export in jaxshift.state_dict
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Entry:
    """One original state_dict entry.

    kind: ``param`` (trainable, in params), ``state`` (BN running stats, in state) or ``buffer``
    (the int64 spatial-shift index, derived from the config). ``init`` names the original init rule;
    ``scale`` is its std (normal) or bound (uniform).
    """

    name: str
    shape: tuple[int, ...]
    kind: Literal["param", "state", "buffer"]
    init: str
    scale: float = 0.0


def _batch_norm_entries(prefix: str, features: int) -> Iterator[Entry]:
    yield Entry(f"{prefix}.weight", (features,), "param", "ones")
    yield Entry(f"{prefix}.bias", (features,), "param", "zeros")
    yield Entry(f"{prefix}.running_mean", (features,), "state", "zeros")
    yield Entry(f"{prefix}.running_var", (features,), "state", "ones")
    yield Entry(f"{prefix}.num_batches_tracked", (), "state", "count")


def state_dict_entries(config: ModelConfig) -> tuple[Entry, ...]:
    """Every original state_dict entry for ``config``, in the original order (302 entries)."""
    V, M, K = config.num_joints, config.num_persons, config.num_classes
    entries: list[Entry] = list(_batch_norm_entries("data_bn", M * V * config.in_channels))
    for spec in block_specs(config.in_channels):
        C, D = spec.in_channels, spec.out_channels
        gcn = f"{spec.name}.gcn1"
        entries += [
            Entry(f"{gcn}.Linear_weight", (C, D), "param", "normal", float(np.sqrt(1.0 / D))),
            Entry(f"{gcn}.Linear_bias", (1, 1, D), "param", "zeros"),
            Entry(f"{gcn}.Feature_Mask", (1, V, C), "param", "zeros"),
            Entry(f"{gcn}.shift_in", (V * C,), "buffer", "shift_in"),
            Entry(f"{gcn}.shift_out", (V * D,), "buffer", "shift_out"),
        ]
        if spec.has_down:
            entries += [
                Entry(f"{gcn}.down.0.weight", (D, C, 1, 1), "param", "normal", float(np.sqrt(2.0 / D))),
                Entry(f"{gcn}.down.0.bias", (D,), "param", "zeros"),
            ]
            entries += _batch_norm_entries(f"{gcn}.down.1", D)
        entries += _batch_norm_entries(f"{gcn}.bn", V * D)
        tcn = f"{spec.name}.tcn1"
        entries += _batch_norm_entries(f"{tcn}.bn", D)
        entries += _batch_norm_entries(f"{tcn}.bn2", D)
        for position in ("shift_in", "shift_out"):
            entries += [
                Entry(f"{tcn}.{position}.xpos", (D,), "param", "uniform", 1e-8),
                Entry(f"{tcn}.{position}.ypos", (D,), "param", "uniform", 1.0),
            ]
        entries += [
            # kaiming_normal(mode="fan_out") for a 1x1 conv: std sqrt(2 / out_channels).
            Entry(f"{tcn}.temporal_linear.weight", (D, D, 1, 1), "param", "normal", float(np.sqrt(2.0 / D))),
            # Not re-initialised in the original: PyTorch's default conv bias U(+-1/sqrt(fan_in)).
            Entry(f"{tcn}.temporal_linear.bias", (D,), "param", "uniform", float(1.0 / np.sqrt(D))),
        ]
        if spec.residual == "conv":
            entries += [
                Entry(f"{spec.name}.residual.conv.weight", (D, C, 1, 1), "param", "normal", float(np.sqrt(2.0 / D))),
                Entry(f"{spec.name}.residual.conv.bias", (D,), "param", "zeros"),
            ]
            entries += _batch_norm_entries(f"{spec.name}.residual.bn", D)
    entries += [
        Entry("fc.weight", (K, FEATURE_CHANNELS), "param", "normal", float(np.sqrt(2.0 / K))),
        Entry("fc.bias", (K,), "param", "uniform", float(1.0 / np.sqrt(FEATURE_CHANNELS))),
    ]
    return tuple(entries)


# ---------------------------------------------------------------------------------------------
# init
# ---------------------------------------------------------------------------------------------

def _seed_words(key: jax.Array) -> list[int]:
    if jnp.issubdtype(key.dtype, jax.dtypes.prng_key):
        key = jax.random.key_data(key)
    return [int(word) for word in np.asarray(key).reshape(-1)]


def init(key: jax.Array, config: ModelConfig) -> tuple[Params, State]:
    """The original initialisation (weight 1 for the BNs whose init depended on the torch version).

    Entry i of the state_dict draws from a numpy generator seeded with ``(key words..., i)``:
    deterministic for a given key, independent per parameter, and free of the per-shape XLA
    compiles that ~170 eager ``jax.random`` calls would cost (seconds on a small CPU).
    """
    words = _seed_words(key)
    params: dict[str, jax.Array] = {}
    state: dict[str, jax.Array] = {}
    for index, entry in enumerate(state_dict_entries(config)):
        if entry.kind == "buffer":
            continue
        rng = np.random.default_rng(words + [index])
        if entry.init == "ones":
            value = np.ones(entry.shape, np.float32)
        elif entry.init == "zeros":
            value = np.zeros(entry.shape, np.float32)
        elif entry.init == "count":
            value = np.zeros(entry.shape, np.int32)
        elif entry.init == "normal":
            value = (entry.scale * rng.standard_normal(entry.shape)).astype(np.float32)
        elif entry.init == "uniform":
            value = rng.uniform(-entry.scale, entry.scale, entry.shape).astype(np.float32)
        else:
            raise AssertionError(f"no init rule '{entry.init}' for {entry.name}")
        (params if entry.kind == "param" else state)[entry.name] = jnp.asarray(value)
    return unflatten(params), unflatten(state)


# ---------------------------------------------------------------------------------------------
# forward
# ---------------------------------------------------------------------------------------------

def spatial_permutations(config: ModelConfig, spec: BlockSpec) -> tuple[np.ndarray, np.ndarray]:
    """The gcn's shift_in / shift_out as row permutations of the ``(C*V, ...)`` compute layout."""
    V = config.num_joints
    shift_in = shift.channel_major_permutation(shift.original_shift_in(V, spec.in_channels), V, spec.in_channels)
    shift_out = shift.channel_major_permutation(shift.original_shift_out(V, spec.out_channels), V, spec.out_channels)
    return shift_in, shift_out


def to_original_layout(x: jax.Array) -> jax.Array:
    """``(C, V, B, T)`` -> the original's ``(B, C, T, V)``, for returned activations."""
    return x.transpose(2, 0, 3, 1)


def learned_temporal_shift(config: ModelConfig) -> TemporalShift:
    """The temporal shift at the learned positions, with the config's position-gradient rule."""
    def temporal_shift(name: str, positions: Params, x: jax.Array, stride: int) -> jax.Array:
        return shift.temporal_shift(x, positions["xpos"], positions["ypos"], stride=stride,
                                    gradient=config.shift_gradient)
    return temporal_shift


def gcn(
    config: ModelConfig, spec: BlockSpec, params: Params, state: State, x: jax.Array, train: bool
) -> tuple[jax.Array, State]:
    """Shift_gcn on ``x: (C_in, V, B, T)`` -> ``(D, V, B, T)``."""
    perm_in, perm_out = spatial_permutations(config, spec)
    new_state: State = {}
    h = shift.spatial_shift(x, perm_in)
    mask = jnp.tanh(params["Feature_Mask"][0]) + 1  # (V, C_in); applied after the shift, before the linear map
    h = h * mask.T[:, :, None, None].astype(h.dtype)
    h = nn.channel_matmul_transposed(params["Linear_weight"], h) + params["Linear_bias"].reshape(-1, 1, 1, 1)
    h = shift.spatial_shift(h, perm_out)
    h, new_state["bn"] = nn.batch_norm(h, params["bn"], state["bn"], nn.joint_channel_layout(config.num_joints), train=train)
    if spec.has_down:
        down = nn.channel_matmul(params["down"]["0"]["weight"], x) + params["down"]["0"]["bias"].reshape(-1, 1, 1, 1)
        down, down_bn = nn.batch_norm(down, params["down"]["1"], state["down"]["1"], nn.channel_layout(), train=train)
        new_state["down"] = {"1": down_bn}
    else:
        down = x
    return jax.nn.relu(h + down), new_state


def tcn(
    spec: BlockSpec, params: Params, state: State, x: jax.Array, train: bool, temporal_shift: TemporalShift
) -> tuple[jax.Array, State]:
    """Shift_tcn on ``x: (D, V, B, T)`` -> ``(D, V, B, T // stride)``; no ReLU after bn2."""
    new_state: State = {}
    x, new_state["bn"] = nn.batch_norm(x, params["bn"], state["bn"], nn.channel_layout(), train=train)
    x = temporal_shift("shift_in", params["shift_in"], x, 1)
    linear = params["temporal_linear"]
    x = jax.nn.relu(nn.channel_matmul(linear["weight"], x) + linear["bias"].reshape(-1, 1, 1, 1))
    x = temporal_shift("shift_out", params["shift_out"], x, spec.stride)
    x, new_state["bn2"] = nn.batch_norm(x, params["bn2"], state["bn2"], nn.channel_layout(), train=train)
    return x, new_state


def block(
    config: ModelConfig,
    spec: BlockSpec,
    params: Params,
    state: State,
    x: jax.Array,
    *,
    train: bool,
    temporal_shift: TemporalShift | None = None,
    captured: dict[str, jax.Array] | None = None,
) -> tuple[jax.Array, State]:
    """One TCN_GCN_unit on ``x: (C_in, V, B, T)`` -> ``(D, V, B, T // stride)``: gcn, tcn, residual, ReLU.

    temporal_shift: how the tcn shifts (default :func:`learned_temporal_shift`); captured: filled with
    the gcn output in the original layout, for :func:`activations`.
    """
    temporal_shift = temporal_shift or learned_temporal_shift(config)
    new_state: State = {}
    g, new_state["gcn1"] = gcn(config, spec, params["gcn1"], state["gcn1"], x, train)
    if captured is not None:
        captured[f"{spec.name}.gcn1"] = to_original_layout(g)
    y, new_state["tcn1"] = tcn(spec, params["tcn1"], state["tcn1"], g, train, temporal_shift)
    if spec.residual == "identity":
        y = y + x
    elif spec.residual == "conv":
        conv = params["residual"]["conv"]
        # The strided 1x1 conv reads frames 0, 2, 4, ... while the main path interpolates at 2t + 0.5.
        r = x[..., :: spec.stride]
        r = nn.channel_matmul(conv["weight"], r) + conv["bias"].reshape(-1, 1, 1, 1)
        r, bn_state = nn.batch_norm(r, params["residual"]["bn"], state["residual"]["bn"], nn.channel_layout(), train=train)
        new_state["residual"] = {"bn": bn_state}
        y = y + r
    return jax.nn.relu(y), new_state


def check_input(config: ModelConfig, x: jax.Array) -> None:
    """Raise a ValueError naming the mismatch if ``x`` is not ``(N, M, T, V, C)`` for ``config`` with T % 4 == 0."""
    if x.ndim != 5:
        raise ValueError(f"model input must be x: (N, M, T, V, C), got shape {tuple(x.shape)}")
    N, M, T, V, C = x.shape
    expected = {"M (persons)": (M, config.num_persons), "V (joints)": (V, config.num_joints),
                "C (coordinates)": (C, config.in_channels)}
    for name, (got, want) in expected.items():
        if got != want:
            raise ValueError(f"model input x: (N, M, T, V, C) = {tuple(x.shape)}: {name} is {got}, the config expects {want}")
    if T % TEMPORAL_DOWNSAMPLING != 0 or T == 0:
        raise ValueError(
            f"model input has T = {T} frames; Shift-GCN halves T twice (l5, l8), so T must be a positive "
            f"multiple of {TEMPORAL_DOWNSAMPLING} (the original crashes otherwise): resample or pad to e.g. "
            f"{max(TEMPORAL_DOWNSAMPLING, T // TEMPORAL_DOWNSAMPLING * TEMPORAL_DOWNSAMPLING)}"
        )


def stem(config: ModelConfig, params: Params, state: State, x: jax.Array, train: bool) -> tuple[jax.Array, State]:
    """data_bn on ``x: (N, M, T, V, C)`` -> ``(C, V, N*M, T)``, the blocks' layout."""
    check_input(config, x)
    N, M, T, V, C = x.shape
    # (N, M, T, V, C) -> (C, V, N, M, T): data_bn's features (m, v, c) with statistics over (N, T).
    h = x.transpose(4, 3, 0, 1, 2)
    h, data_bn = nn.batch_norm(h, params["data_bn"], state["data_bn"], nn.person_joint_channel_layout(M, V), train=train)
    return h.reshape(C, V, N * M, T), data_bn


def classify(config: ModelConfig, params: Params, h: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(pooled ``(N, 256)``, logits ``(N, K)``) from the last block's ``h: (256, V, N*M, T')``."""
    # Mean over frames and joints per sequence, then over persons (absent persons count, as in the original).
    # The frame mean as a matrix-vector product, which XLA's CPU backend runs faster than a reduction
    # over the contiguous frame axis (docs/performance.md).
    frames_out = h.shape[3]
    pooled = (h @ jnp.full((frames_out,), 1.0 / frames_out, h.dtype)).mean(axis=1)
    pooled = pooled.reshape(FEATURE_CHANNELS, -1, config.num_persons).mean(axis=2).T
    return pooled, pooled @ params["fc"]["weight"].T + params["fc"]["bias"]


def _network(
    config: ModelConfig,
    params: Params,
    state: State,
    x: jax.Array,
    train: bool,
    captured: dict[str, jax.Array] | None = None,
) -> tuple[jax.Array, State]:
    new_state: State = {}
    h, new_state["data_bn"] = stem(config, params, state, x, train)
    if captured is not None:
        captured["l1_in"] = to_original_layout(h)
    temporal_shift = learned_temporal_shift(config)
    for spec in block_specs(config.in_channels):
        h, new_state[spec.name] = block(config, spec, params[spec.name], state[spec.name], h, train=train,
                                        temporal_shift=temporal_shift, captured=captured)
        if captured is not None:
            captured[spec.name] = to_original_layout(h)
    pooled, logits = classify(config, params, h)
    if captured is not None:
        captured["pooled"] = pooled
    return logits, (new_state if train else state)


def apply(
    config: ModelConfig, params: Params, state: State, x: jax.Array, *, train: bool
) -> tuple[jax.Array, State]:
    """Logits ``(N, K)`` for ``x: (N, M, T, V, C)``; in train mode BNs use batch statistics and the
    returned state has the moved running stats (eval mode returns ``state`` unchanged).

    Pure and jittable with ``config`` and ``train`` static. For fast evaluation use
    :func:`jaxshift.inference.apply`, which computes the same logits.
    """
    return _network(config, params, state, x, train)


def activations(
    config: ModelConfig, params: Params, state: State, x: jax.Array, *, train: bool
) -> tuple[dict[str, jax.Array], State]:
    """Like :func:`apply`, plus every intermediate in the original layout: ``l1_in`` (data_bn output),
    ``l{i}.gcn1`` and ``l{i}`` as ``(N*M, C, T, V)``, ``pooled`` ``(N, 256)`` and ``logits`` ``(N, K)``.
    """
    captured: dict[str, jax.Array] = {}
    logits, new_state = _network(config, params, state, x, train, captured)
    captured["logits"] = logits
    return captured, new_state
