"""The original Shift-GCN state_dict: import, export, the shift index buffers and the parameter count.

Names, order and shapes come from :func:`jaxshift.model.state_dict_entries`, the one description of
the network's parameters; this module turns it into the original format and back:

    config, params, state = from_original_state_dict(read_original_state_dict("ntu60_xsub_joint.pt"))
    sd = to_original_state_dict(config, params, state)     # names -> numpy arrays, original dtypes
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

import jax
import jax.numpy as jnp
import numpy as np

from jaxshift import shift, torch_pickle
from jaxshift.checkpoint import CheckpointError, read_npz
from jaxshift.model import FEATURE_CHANNELS, ModelConfig, Params, State, block_specs, state_dict_entries
from jaxshift.tree import flatten, unflatten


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


def from_original_layout(x: np.ndarray | jax.Array) -> np.ndarray | jax.Array:
    """The original model input ``(N, C, T, V, M)`` -> jaxshift's ``(N, M, T, V, C)``."""
    return x.transpose(0, 4, 2, 3, 1)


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


def read_original_state_dict(path: str | Path) -> dict[str, np.ndarray]:
    """An original-format state_dict (original key names -> arrays) from ``.npz`` or ``.pt``.

    ``.npz`` needs nothing extra. ``.pt`` is loaded by torch where it is installed (``weights_only=True``,
    on the CPU); without torch a zip-format ``.pt`` (torch >= 1.6) is read by
    :func:`jaxshift.torch_pickle.read_state_dict`, and a legacy one needs torch
    (``pip install 'jaxshift[torch]'``). Feed the result to :func:`from_original_state_dict`.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such file")
    suffix = path.suffix.lower()
    if suffix == ".npz":
        return read_npz(path, "state_dict")
    if suffix in (".pt", ".pth"):
        try:
            import torch
        except ImportError:
            return torch_pickle.read_state_dict(path)
        try:
            loaded = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as error:  # torch raises many types for a bad file
            raise CheckpointError(f"{path}: torch cannot read it ({type(error).__name__}: {error})") from None
        if not isinstance(loaded, Mapping):
            raise CheckpointError(f"{path}: expected a state_dict (a mapping of names to tensors), got {type(loaded).__name__}")
        result = {}
        for name, value in loaded.items():
            if not hasattr(value, "detach"):
                raise CheckpointError(f"{path}: entry '{name}' is a {type(value).__name__}, not a tensor")
            result[name] = value.detach().cpu().numpy()
        return result
    raise CheckpointError(f"{path}: unknown state_dict format '{suffix}' (expected .npz or .pt)")
