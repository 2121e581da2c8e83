"""jaxshift checkpoints (one atomic file) and reading original-format state_dicts (.npz / .pt).

A checkpoint is a single uncompressed ``.npz`` (zip) file:

* ``params/<name>``, ``state/<name>``, ``opt_state/<name>``: the arrays, by '.'-joined tree path;
* ``__meta__``: UTF-8 JSON with ``meta`` (at least ``model_config``), the format version and the
  skeleton of every tree (so empty sub-dicts and key order survive the round trip).

It is written to a temporary file in the target folder and renamed over the target, so a crash
never leaves a half-written checkpoint under the real name. Zip members carry CRC-32 checksums, and
every array is read in full on load, so truncation or corruption is reported, never loaded.
"""

from __future__ import annotations

import json
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import jax
import numpy as np

from jaxshift.config import build
from jaxshift.files import atomic_write
from jaxshift.model import ModelConfig

FORMAT = "jaxshift-checkpoint"
FORMAT_VERSION = 1
_META_KEY = "__meta__"
_TREES = ("params", "state", "opt_state")


class CheckpointError(ValueError):
    """A checkpoint (or original state_dict file) that cannot be read; the message names the file."""


@dataclass(frozen=True)
class Checkpoint:
    params: dict[str, Any]
    state: dict[str, Any]
    opt_state: dict[str, Any] | None
    meta: dict[str, Any]


def _skeleton(tree: Mapping[str, Any], where: str, prefix: str, arrays: dict[str, np.ndarray]) -> dict:
    """Nested-dict structure with ``None`` at the leaves; fills ``arrays`` with ``where/<path>`` -> array."""
    skeleton: dict[str, Any] = {}
    for key, value in tree.items():
        if not isinstance(key, str) or not key or "." in key or "/" in key:
            raise TypeError(f"{where}: tree key {key!r} under '{prefix or '<root>'}' must be a non-empty str without '.' or '/'")
        path = f"{prefix}.{key}" if prefix else key
        if isinstance(value, Mapping):
            skeleton[key] = _skeleton(value, where, path, arrays)
        elif isinstance(value, (jax.Array, np.ndarray, np.generic, int, float, bool)):
            arrays[f"{where}/{path}"] = np.asarray(value)
            skeleton[key] = None
        else:
            raise TypeError(
                f"{where}: '{path}' is a {type(value).__name__}; checkpoint trees hold nested dicts of arrays only"
            )
    return skeleton


def _rebuild(skeleton: Mapping[str, Any], where: str, prefix: str, arrays: Mapping[str, np.ndarray]) -> dict:
    tree: dict[str, Any] = {}
    for key, value in skeleton.items():
        path = f"{prefix}.{key}" if prefix else key
        tree[key] = _rebuild(value, where, path, arrays) if isinstance(value, dict) else arrays[f"{where}/{path}"]
    return tree


def save(
    path: str | Path,
    *,
    params: Mapping[str, Any],
    state: Mapping[str, Any],
    opt_state: Mapping[str, Any] | None = None,
    meta: Mapping[str, Any],
) -> Path:
    """Write one checkpoint file atomically (temp file in the same folder, fsync, rename). Returns the path.

    ``meta`` must be JSON-able and hold ``model_config`` (a dict of :class:`ModelConfig` fields).
    """
    path = Path(path)
    if "model_config" not in meta:
        raise ValueError("checkpoint meta must hold 'model_config' (a dict of ModelConfig fields)")
    build(ModelConfig, dict(meta["model_config"]), source=f"{path}: meta.model_config")
    arrays: dict[str, np.ndarray] = {}
    skeletons = {
        "params": _skeleton(params, "params", "", arrays),
        "state": _skeleton(state, "state", "", arrays),
        "opt_state": None if opt_state is None else _skeleton(opt_state, "opt_state", "", arrays),
    }
    header = {"format": FORMAT, "version": FORMAT_VERSION, "trees": skeletons, "meta": dict(meta)}
    try:
        header_bytes = json.dumps(header).encode("utf-8")
    except TypeError as error:
        raise TypeError(f"checkpoint meta for {path} is not JSON-able: {error}") from None
    arrays[_META_KEY] = np.frombuffer(header_bytes, dtype=np.uint8)
    with atomic_write(path) as partial, open(partial, "wb") as handle:
        np.savez(handle, **arrays)
    return path


def load(path: str | Path) -> Checkpoint:
    """Read a checkpoint written by :func:`save`; a truncated, corrupted or foreign file raises CheckpointError."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint file")
    try:
        with np.load(path, allow_pickle=False) as archive:
            names = set(archive.files)
            if _META_KEY not in names:
                raise CheckpointError(f"{path}: not a jaxshift checkpoint (no {_META_KEY} entry)")
            # Reading every member in full makes zipfile verify each CRC-32.
            arrays = {name: archive[name] for name in archive.files}
    except CheckpointError:
        raise
    except (zipfile.BadZipFile, OSError, ValueError, EOFError, KeyError) as error:
        raise CheckpointError(f"{path}: truncated or corrupted checkpoint ({type(error).__name__}: {error})") from None
    try:
        header = json.loads(arrays.pop(_META_KEY).tobytes().decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as error:
        raise CheckpointError(f"{path}: checkpoint header is not valid JSON ({error})") from None
    if header.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a jaxshift checkpoint (format {header.get('format')!r})")
    if header.get("version") != FORMAT_VERSION:
        raise CheckpointError(f"{path}: checkpoint format version {header.get('version')}, this jaxshift reads {FORMAT_VERSION}")
    trees = header["trees"]
    expected = set()
    for where in _TREES:
        if trees.get(where) is not None:
            expected |= {f"{where}/{name}" for name in _leaf_paths(trees[where])}
    if expected != set(arrays):
        missing = sorted(expected - set(arrays))[:5]
        extra = sorted(set(arrays) - expected)[:5]
        raise CheckpointError(f"{path}: checkpoint arrays do not match its header (missing {missing}, unexpected {extra})")
    rebuilt = {where: None if trees.get(where) is None else _rebuild(trees[where], where, "", arrays) for where in _TREES}
    return Checkpoint(params=rebuilt["params"], state=rebuilt["state"], opt_state=rebuilt["opt_state"], meta=header["meta"])


def _leaf_paths(skeleton: Mapping[str, Any], prefix: str = "") -> list[str]:
    paths = []
    for key, value in skeleton.items():
        path = f"{prefix}.{key}" if prefix else key
        paths.extend(_leaf_paths(value, path) if isinstance(value, dict) else [path])
    return paths


def model_config(ckpt: Checkpoint) -> ModelConfig:
    """The :class:`ModelConfig` a checkpoint was made with (from ``meta["model_config"]``)."""
    return build(ModelConfig, dict(ckpt.meta["model_config"]), source="checkpoint meta.model_config")


def read_original_state_dict(path: str | Path) -> dict[str, np.ndarray]:
    """An original-format state_dict (original key names -> arrays) from ``.npz`` or ``.pt``.

    ``.npz`` needs nothing extra. ``.pt`` needs torch (``pip install 'jaxshift[torch]'``); it is
    loaded with ``weights_only=True`` on the CPU. Feed the result to ``model.from_original_state_dict``.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such file")
    suffix = path.suffix.lower()
    if suffix == ".npz":
        try:
            with np.load(path, allow_pickle=False) as archive:
                return {name: archive[name] for name in archive.files}
        except (zipfile.BadZipFile, OSError, ValueError, EOFError) as error:
            raise CheckpointError(f"{path}: cannot read state_dict ({type(error).__name__}: {error})") from None
    if suffix in (".pt", ".pth"):
        try:
            import torch
        except ImportError:
            raise CheckpointError(
                f"{path}: reading a PyTorch .pt file needs torch (pip install 'jaxshift[torch]'); "
                "or convert it once elsewhere with numpy.savez(out, **{k: v.numpy() for k, v in sd.items()})"
            ) from None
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
