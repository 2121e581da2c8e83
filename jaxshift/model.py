"""Shift-GCN (Cheng et al., CVPR 2020) as pure JAX functions, faithful to the original PyTorch code.

    params, state = init(key, config)
    logits, state = apply(config, params, state, x, train=True)      # x: (N, M, T, V, C)

``params`` and ``state`` are nested dicts whose '.'-joined paths are the original state_dict names
(``params["l1"]["gcn1"]["Linear_weight"]`` is ``l1.gcn1.Linear_weight``, with the original shape);
``state`` holds every batch norm's ``running_mean``, ``running_var`` and ``num_batches_tracked``.
The spatial-shift index buffers (``shift_in``/``shift_out``) are derived from the config, not
stored; :func:`to_original_state_dict` exports them.

Internally everything runs in the ``(C, V, B, T)`` layout (``B = N*M``, ``b = n*M + m``): channels
first, frames innermost, which keeps the spatial shift a row gather, makes every 1x1 convolution
one matmul and lets batch norm fuse without transposes. See ``docs/model.md``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Iterator, Literal

import jax
import jax.numpy as jnp
import numpy as np

from jaxshift import nn, shift
from jaxshift.tree import flatten, unflatten

Params = dict[str, Any]
State = dict[str, Any]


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
# The state_dict, entry by entry: the single description used by init, import and export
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


def block_macs(config: ModelConfig, frames: int) -> tuple[int, ...]:
    """Multiply-adds per sample of each block (l1..l10) for ``frames`` input frames: its 1x1
    convolutions and gcn linear maps (:func:`forward_macs` without the fc)."""
    joints = config.num_joints * config.num_persons
    macs = []
    for spec in block_specs(config.in_channels):
        C, D = spec.in_channels, spec.out_channels
        frames_out = frames // spec.stride
        total = C * D * joints * frames  # gcn Linear_weight
        if spec.has_down:
            total += C * D * joints * frames  # gcn down 1x1 conv
        total += D * D * joints * frames  # tcn temporal_linear (before the strided shift)
        if spec.residual == "conv":
            total += C * D * joints * frames_out
        macs.append(total)
        frames = frames_out
    return tuple(macs)


def forward_macs(config: ModelConfig, frames: int) -> int:
    """Multiply-adds per sample of the 1x1 convolutions, gcn linear maps and fc for ``frames`` input
    frames (the model cost issue 7 quotes: 91 M at V=12, T=32). Shift and batch-norm work is not counted."""
    return sum(block_macs(config, frames)) + FEATURE_CHANNELS * config.num_classes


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


def shift_buffers(config: ModelConfig) -> dict[str, np.ndarray]:
    """The original int64 ``shift_in``/``shift_out`` buffers of every gcn, keyed by state_dict name."""
    V = config.num_joints
    buffers = {}
    for spec in block_specs(config.in_channels):
        buffers[f"{spec.name}.gcn1.shift_in"] = shift.original_shift_in(V, spec.in_channels)
        buffers[f"{spec.name}.gcn1.shift_out"] = shift.original_shift_out(V, spec.out_channels)
    return buffers


def parameter_count(config: ModelConfig) -> int:
    """Trainable parameters (the shift index buffers excluded): 578112 + 3971*V + 6*M*V + 257*K for C = 3."""
    return sum(int(np.prod(entry.shape)) for entry in state_dict_entries(config) if entry.kind == "param")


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

def _spatial_permutations(config: ModelConfig, spec: BlockSpec) -> tuple[np.ndarray, np.ndarray]:
    V = config.num_joints
    shift_in = shift.channel_major_permutation(shift.original_shift_in(V, spec.in_channels), V, spec.in_channels)
    shift_out = shift.channel_major_permutation(shift.original_shift_out(V, spec.out_channels), V, spec.out_channels)
    return shift_in, shift_out


def _to_original_layout(x: jax.Array) -> jax.Array:
    """``(C, V, B, T)`` -> the original's ``(B, C, T, V)``, for returned activations."""
    return x.transpose(2, 0, 3, 1)


def _gcn(
    config: ModelConfig, spec: BlockSpec, params: Params, state: State, x: jax.Array, train: bool
) -> tuple[jax.Array, State]:
    """Shift_gcn on ``x: (C_in, V, B, T)`` -> ``(D, V, B, T)``."""
    perm_in, perm_out = _spatial_permutations(config, spec)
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


def _temporal_shift(config: ModelConfig, positions: Params, x: jax.Array, stride: int, train: bool) -> jax.Array:
    """One temporal shift; with a ``plan`` from :func:`prepare` its position-derived operands are reused."""
    plan = positions.get("plan")
    if plan is None:
        return shift.temporal_shift(x, positions["xpos"], positions["ypos"], stride=stride, gradient=config.shift_gradient)
    if train:
        raise ValueError("parameters from model.prepare are for inference only (apply with train=False); "
                         "train the checkpoint's own parameters")
    return shift.apply_temporal_plan(x, plan)


def _tcn(
    config: ModelConfig, spec: BlockSpec, params: Params, state: State, x: jax.Array, train: bool
) -> tuple[jax.Array, State]:
    """Shift_tcn on ``x: (D, V, B, T)`` -> ``(D, V, B, T // stride)``; no ReLU after bn2."""
    new_state: State = {}
    x, new_state["bn"] = nn.batch_norm(x, params["bn"], state["bn"], nn.channel_layout(), train=train)
    x = _temporal_shift(config, params["shift_in"], x, 1, train)
    linear = params["temporal_linear"]
    x = jax.nn.relu(nn.channel_matmul(linear["weight"], x) + linear["bias"].reshape(-1, 1, 1, 1))
    x = _temporal_shift(config, params["shift_out"], x, spec.stride, train)
    x, new_state["bn2"] = nn.batch_norm(x, params["bn2"], state["bn2"], nn.channel_layout(), train=train)
    return x, new_state


def _block(
    config: ModelConfig,
    spec: BlockSpec,
    params: Params,
    state: State,
    x: jax.Array,
    train: bool,
    captured: dict[str, jax.Array] | None,
    one: jax.Array | None = None,
) -> tuple[jax.Array, State]:
    """One block; with ``one`` (:func:`_materialisation_one`, eval only) its output is materialised."""
    new_state: State = {}
    g, new_state["gcn1"] = _gcn(config, spec, params["gcn1"], state["gcn1"], x, train)
    if captured is not None:
        captured[f"{spec.name}.gcn1"] = _to_original_layout(g)
    y, new_state["tcn1"] = _tcn(config, spec, params["tcn1"], state["tcn1"], g, train)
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
    y = jax.nn.relu(y)
    return (y if one is None else nn.materialise(y, one)), new_state


def _materialisation_one(anchor: jax.Array, train: bool) -> jax.Array | None:
    """In eval mode, the runtime 1 that materialises each block's output (:func:`jaxshift.nn.materialise`;
    docs/performance.md, item 15: 8-39 % less time per eval batch at batch 16-64, 1-3 % at batch 1 in
    the live decider), anchored on the input so that XLA cannot fold it even where the parameters are
    constants; None in training, where it gained at most a few per cent."""
    return None if train else nn.runtime_one(anchor)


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


def _stem(config: ModelConfig, params: Params, state: State, x: jax.Array, train: bool) -> tuple[jax.Array, State]:
    """data_bn on ``x: (N, M, T, V, C)`` -> ``(C, V, N*M, T)``, the blocks' layout."""
    check_input(config, x)
    N, M, T, V, C = x.shape
    # (N, M, T, V, C) -> (C, V, N, M, T): data_bn's features (m, v, c) with statistics over (N, T).
    h = x.transpose(4, 3, 0, 1, 2)
    h, data_bn = nn.batch_norm(h, params["data_bn"], state["data_bn"], nn.person_joint_channel_layout(M, V), train=train)
    return h.reshape(C, V, N * M, T), data_bn


def _classify(config: ModelConfig, params: Params, h: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(pooled ``(N, 256)``, logits ``(N, K)``) from the last block's ``h: (256, V, N*M, T')``."""
    # Mean over frames and joints per sequence, then over persons (absent persons count, as in the original).
    # The frame mean as a matrix-vector product: XLA's CPU reduction of the contiguous frame axis took
    # ~50 us of a batch-1 network, and the product form saved ~0.1 ms per network (docs/performance.md, item 12).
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
    h, new_state["data_bn"] = _stem(config, params, state, x, train)
    if captured is not None:
        captured["l1_in"] = _to_original_layout(h)
    one = _materialisation_one(x, train)
    for spec in block_specs(config.in_channels):
        h, new_state[spec.name] = _block(config, spec, params[spec.name], state[spec.name], h, train, captured, one)
        if captured is not None:
            captured[spec.name] = _to_original_layout(h)
    pooled, logits = _classify(config, params, h)
    if captured is not None:
        captured["pooled"] = pooled
    return logits, (new_state if train else state)


def _check_split(blocks: int) -> None:
    count = len(block_specs())
    if isinstance(blocks, bool) or not isinstance(blocks, int) or not 0 <= blocks <= count:
        raise ValueError(f"blocks must be an int from 0 to {count}, got {blocks!r}")


def apply_head(config: ModelConfig, params: Params, state: State, x: jax.Array, *, blocks: int) -> jax.Array:
    """Eval mode, ``x: (N, M, T, V, C)`` through data_bn and the first ``blocks`` blocks: the
    activations ``(C', V, N*M, T')`` in the internal layout. With :func:`apply_tail` it splits one
    forward in two programs (``jaxshift.realtime`` runs them on different devices):
    ``apply_tail(..., apply_head(..., x, blocks=k), blocks=k)`` is ``apply(..., x, train=False)[0]``
    up to float rounding."""
    _check_split(blocks)
    h, _ = _stem(config, params, state, x, False)
    one = _materialisation_one(x, False)
    for spec in block_specs(config.in_channels)[:blocks]:
        h, _ = _block(config, spec, params[spec.name], state[spec.name], h, False, None, one)
    return h


def apply_tail(config: ModelConfig, params: Params, state: State, h: jax.Array, *, blocks: int) -> jax.Array:
    """Eval mode, the rest of :func:`apply_head`: blocks ``blocks + 1`` to 10, pooling and fc on
    ``h: (C', V, N*M, T')`` -> logits ``(N, K)``."""
    _check_split(blocks)
    one = _materialisation_one(h, False)
    for spec in block_specs(config.in_channels)[blocks:]:
        h, _ = _block(config, spec, params[spec.name], state[spec.name], h, False, None, one)
    return _classify(config, params, h)[1]


def apply(
    config: ModelConfig, params: Params, state: State, x: jax.Array, *, train: bool
) -> tuple[jax.Array, State]:
    """Logits ``(N, K)`` for ``x: (N, M, T, V, C)``; in train mode BNs use batch statistics and the
    returned state has the moved running stats (eval mode returns ``state`` unchanged).

    Pure and jittable with ``config`` and ``train`` static.
    """
    return _network(config, params, state, x, train)


def prepare(config: ModelConfig, params: Params, *, frames: int) -> Params:
    """Inference parameters for windows of ``frames`` frames: ``params`` plus, beside every temporal
    shift's ``xpos``/``ypos``, its ``plan`` (interpolation matrix and joint rows, see
    :func:`jaxshift.shift.temporal_plan`), so :func:`apply` with ``train=False`` no longer rebuilds
    them from the positions on every call. The same operations, so the same logits up to how XLA
    fuses them (~1e-7 relative).

    Raises ValueError if ``frames`` is not a positive multiple of 4; apply then rejects other window
    lengths with a message naming both. Pure and jittable with ``config`` and ``frames`` static.
    """
    if frames <= 0 or frames % TEMPORAL_DOWNSAMPLING:
        raise ValueError(f"prepare: frames must be a positive multiple of {TEMPORAL_DOWNSAMPLING}, got {frames}")
    prepared = dict(params)
    length = frames
    for spec in block_specs(config.in_channels):
        block = dict(params[spec.name])
        tcn = dict(block["tcn1"])
        for name, stride in (("shift_in", 1), ("shift_out", spec.stride)):
            positions = tcn[name]
            plan = shift.temporal_plan(positions["xpos"], positions["ypos"], num_joints=config.num_joints,
                                       frames=length, stride=stride, dtype=positions["ypos"].dtype)
            tcn[name] = {**positions, "plan": plan}
        length //= spec.stride
        block["tcn1"] = tcn
        prepared[spec.name] = block
    return prepared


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


def from_original_layout(x: np.ndarray | jax.Array) -> np.ndarray | jax.Array:
    """The original model input ``(N, C, T, V, M)`` -> jaxshift's ``(N, M, T, V, C)``."""
    return x.transpose(0, 4, 2, 3, 1)


# ---------------------------------------------------------------------------------------------
# Original state_dict import / export
# ---------------------------------------------------------------------------------------------

def config_from_state_dict(sd: dict[str, Any], *, shift_gradient: str = "reference") -> ModelConfig:
    """V, M, K and C read from the shapes of ``l1.gcn1.Feature_Mask``, ``data_bn.weight`` and ``fc.weight``."""
    for name in ("l1.gcn1.Feature_Mask", "data_bn.weight", "fc.weight"):
        if name not in sd:
            raise KeyError(f"state_dict has no '{name}', needed to read the model's shape")
    mask_shape = tuple(np.shape(sd["l1.gcn1.Feature_Mask"]))
    if len(mask_shape) != 3 or mask_shape[0] != 1:
        raise ValueError(f"state_dict 'l1.gcn1.Feature_Mask' has shape {mask_shape}, expected (1, V, C)")
    _, V, C = mask_shape
    features = int(np.prod(np.shape(sd["data_bn.weight"])))
    if features % (V * C) != 0:
        raise ValueError(f"state_dict 'data_bn.weight' has {features} features, not a multiple of V*C = {V * C}")
    fc_shape = tuple(np.shape(sd["fc.weight"]))
    if len(fc_shape) != 2:
        raise ValueError(f"state_dict 'fc.weight' has shape {fc_shape}, expected (K, {FEATURE_CHANNELS})")
    return ModelConfig(num_classes=fc_shape[0], num_joints=V, num_persons=features // (V * C),
                       in_channels=C, shift_gradient=shift_gradient)


def from_original_state_dict(sd: dict[str, Any], *, shift_gradient: str = "reference") -> tuple[ModelConfig, Params, State]:
    """Import an original-format state_dict (names -> arrays, e.g. ``np.load("x.npz")`` or a torch state_dict).

    Strict: a missing or extra key or a wrong shape raises, naming the key and both shapes; the
    int64 shift buffers must equal the ones the config implies (they are not stored in params).
    Floating arrays keep their dtype (float32 for released checkpoints).
    """
    sd = {name: np.asarray(value) for name, value in sd.items()}
    config = config_from_state_dict(sd, shift_gradient=shift_gradient)
    entries = state_dict_entries(config)
    expected_names = {entry.name for entry in entries}
    missing = [entry.name for entry in entries if entry.name not in sd]
    extra = [name for name in sd if name not in expected_names]
    problems = []
    if missing:
        problems.append(f"missing keys: {', '.join(missing[:10])}{' ...' if len(missing) > 10 else ''}")
    if extra:
        problems.append(f"unexpected keys: {', '.join(extra[:10])}{' ...' if len(extra) > 10 else ''}")
    for entry in entries:
        if entry.name in sd and tuple(sd[entry.name].shape) != entry.shape:
            problems.append(f"'{entry.name}' has shape {tuple(sd[entry.name].shape)}, expected {entry.shape}")
    if problems:
        raise ValueError(f"state_dict does not fit Shift-GCN with {config}: " + "; ".join(problems))
    buffers = shift_buffers(config)
    params: dict[str, jax.Array] = {}
    state: dict[str, jax.Array] = {}
    for entry in entries:
        value = sd[entry.name]
        if entry.kind == "buffer":
            if not np.array_equal(value, buffers[entry.name]):
                raise ValueError(f"'{entry.name}' is not the standard Shift-GCN shift index for V = {config.num_joints}")
            continue
        if entry.init == "count":
            if not np.issubdtype(value.dtype, np.integer):
                raise ValueError(f"'{entry.name}' has dtype {value.dtype}, expected an integer count")
            params_or_state = state
        else:
            if not np.issubdtype(value.dtype, np.floating):
                raise ValueError(f"'{entry.name}' has dtype {value.dtype}, expected a floating-point array")
            params_or_state = params if entry.kind == "param" else state
        params_or_state[entry.name] = jnp.asarray(value)
    return config, unflatten(params), unflatten(state)


def to_original_state_dict(config: ModelConfig, params: Params, state: State) -> dict[str, np.ndarray]:
    """Export to the original names, order and dtypes (float32 arrays, int64 buffers and counts)."""
    flat_params = flatten(params)
    flat_state = flatten(state)
    buffers = shift_buffers(config)
    sd: dict[str, np.ndarray] = {}
    for entry in state_dict_entries(config):
        if entry.kind == "buffer":
            sd[entry.name] = buffers[entry.name]
            continue
        source = flat_params if entry.kind == "param" else flat_state
        if entry.name not in source:
            raise KeyError(f"{entry.kind} '{entry.name}' is missing from the {'params' if entry.kind == 'param' else 'state'} tree")
        value = np.asarray(source[entry.name])
        if value.shape != entry.shape:
            raise ValueError(f"'{entry.name}' has shape {value.shape}, expected {entry.shape}")
        sd[entry.name] = value.astype(np.int64) if entry.init == "count" else value.astype(np.float32)
    leftover = (set(flat_params) | set(flat_state)) - set(sd)
    if leftover:
        raise ValueError(f"params/state hold entries Shift-GCN does not have: {sorted(leftover)}")
    return sd
