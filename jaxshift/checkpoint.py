"""jaxshift checkpoints (one atomic file) and reading original-format state_dicts (.npz / .pt).

A checkpoint is a single uncompressed ``.npz`` (zip) file:

* ``params/<name>``, ``state/<name>``, ``opt_state/<name>``: the arrays, by '.'-joined tree path;
* ``__meta__``: UTF-8 JSON with ``meta`` (at least ``model_config``), the format version and the
  skeleton of every tree (so empty sub-dicts and key order survive the round trip), each leaf
  ``[dtype, shape]`` (format 1, still read, had no dtypes or shapes).

It is written to a temporary file in the target folder and renamed over the target, so a crash
never leaves a half-written checkpoint under the real name. On load every zip member is read in
full (so zipfile checks its CRC-32, which catches any change of up to 32 consecutive bits), its
``.npy`` header is parsed strictly and must account for every byte of the member, and each array
must have the dtype and shape the header records. So a damaged file is a :class:`CheckpointError`
naming the file, or, where the damage hit bytes that zipfile does not use (timestamps, attributes,
the local copies of sizes), loads exactly as saved; never as different data
(``tests/test_checkpoint.py`` flips each byte of a small checkpoint's zip directory, and a seeded
sample of the rest, to show it).
"""

from __future__ import annotations

import io
import json
import math
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import jax
import numpy as np

from jaxshift.config import build
from jaxshift.files import atomic_write, pause_for_test
from jaxshift.model import ModelConfig

FORMAT = "jaxshift-checkpoint"
FORMAT_VERSION = 2
_READABLE_VERSIONS = (1, 2)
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
    """Nested-dict structure with ``[dtype, shape]`` at the leaves; fills ``arrays`` with ``where/<path>`` -> array."""
    skeleton: dict[str, Any] = {}
    for key, value in tree.items():
        if not isinstance(key, str) or not key or "." in key or "/" in key:
            raise TypeError(f"{where}: tree key {key!r} under '{prefix or '<root>'}' must be a non-empty str without '.' or '/'")
        path = f"{prefix}.{key}" if prefix else key
        if isinstance(value, Mapping):
            skeleton[key] = _skeleton(value, where, path, arrays)
        elif isinstance(value, (jax.Array, np.ndarray, np.generic, int, float, bool)):
            array = np.asarray(value)
            arrays[f"{where}/{path}"] = array
            skeleton[key] = [array.dtype.str, list(array.shape)]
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
        pause_for_test(f"checkpoint {path.name} epoch {meta.get('epoch')}", handle)
    return path


def load(path: str | Path) -> Checkpoint:
    """Read a checkpoint written by :func:`save`; a truncated, corrupted or foreign file raises CheckpointError."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint file")
    arrays = read_npz(path, "checkpoint")
    if _META_KEY not in arrays:
        raise CheckpointError(f"{path}: not a jaxshift checkpoint (no {_META_KEY} entry)")
    header = _read_header(path, arrays.pop(_META_KEY))
    trees = header["trees"]
    leaves: dict[str, Any] = {}
    for where in _TREES:
        if trees[where] is not None:
            leaves.update({f"{where}/{name}": leaf for name, leaf in _leaves(trees[where])})
    if set(leaves) != set(arrays):
        missing = sorted(set(leaves) - set(arrays))[:5]
        extra = sorted(set(arrays) - set(leaves))[:5]
        raise CheckpointError(f"{path}: checkpoint arrays do not match its header (missing {missing}, unexpected {extra})")
    for name, leaf in leaves.items():
        if leaf is not None and (arrays[name].dtype.str, list(arrays[name].shape)) != (leaf[0], leaf[1]):
            raise CheckpointError(
                f"{path}: array '{name}' is {arrays[name].dtype.str} {list(arrays[name].shape)} but the header "
                f"records {leaf[0]} {leaf[1]}"
            )
    rebuilt = {where: None if trees[where] is None else _rebuild(trees[where], where, "", arrays) for where in _TREES}
    return Checkpoint(params=rebuilt["params"], state=rebuilt["state"], opt_state=rebuilt["opt_state"], meta=header["meta"])


def _leaves(skeleton: Mapping[str, Any], prefix: str = "") -> list[tuple[str, Any]]:
    """``(path, leaf)`` of every leaf of a tree skeleton, in order."""
    found = []
    for key, value in skeleton.items():
        path = f"{prefix}.{key}" if prefix else key
        found.extend(_leaves(value, path) if isinstance(value, dict) else [(path, value)])
    return found


def _read_header(path: Path, raw: np.ndarray) -> dict[str, Any]:
    """The ``__meta__`` JSON, its structure checked so that a foreign or damaged header is a CheckpointError."""
    if raw.dtype != np.uint8 or raw.ndim != 1:
        raise CheckpointError(f"{path}: checkpoint header is a {raw.dtype} {list(raw.shape)} array, not UTF-8 bytes")
    try:
        header = json.loads(raw.tobytes().decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as error:
        raise CheckpointError(f"{path}: checkpoint header is not valid JSON ({error})") from None
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        found = header.get("format") if isinstance(header, dict) else type(header).__name__
        raise CheckpointError(f"{path}: not a jaxshift checkpoint (format {found!r})")
    version = header.get("version")
    if version not in _READABLE_VERSIONS:
        readable = " and ".join(str(v) for v in _READABLE_VERSIONS)
        raise CheckpointError(f"{path}: checkpoint format version {version}, this jaxshift reads {readable}")
    trees, meta = header.get("trees"), header.get("meta")
    if not isinstance(meta, dict):
        raise CheckpointError(f"{path}: checkpoint header: 'meta' must be a mapping, got {type(meta).__name__}")
    if not isinstance(trees, dict) or set(trees) != set(_TREES):
        found = sorted(trees) if isinstance(trees, dict) else type(trees).__name__
        raise CheckpointError(f"{path}: checkpoint header: 'trees' must map {', '.join(_TREES)}, got {found}")
    for where in _TREES:
        if trees[where] is None and where == "opt_state":
            continue
        _check_skeleton(path, trees[where], where, version)
    return header


def _check_skeleton(path: Path, node: Any, where: str, version: int) -> None:
    if not isinstance(node, dict):
        raise CheckpointError(f"{path}: checkpoint header: tree '{where}' must be a mapping, got {type(node).__name__}")
    for key, value in node.items():
        child = f"{where}.{key}"
        if not key or "." in key or "/" in key:
            raise CheckpointError(f"{path}: checkpoint header: bad tree key {key!r} under '{where}'")
        if isinstance(value, dict):
            _check_skeleton(path, value, child, version)
        elif version == 1 and value is not None:
            raise CheckpointError(f"{path}: checkpoint header: leaf '{child}' must be null in format 1, got {value!r}")
        elif version > 1 and not _is_leaf_spec(value):
            raise CheckpointError(f"{path}: checkpoint header: leaf '{child}' must be [dtype, shape], got {value!r}")


def _is_leaf_spec(value: Any) -> bool:
    return (isinstance(value, list) and len(value) == 2 and isinstance(value[0], str) and isinstance(value[1], list)
            and all(isinstance(size, int) and not isinstance(size, bool) and size >= 0 for size in value[1]))


def read_npz(path: Path, what: str) -> dict[str, np.ndarray]:
    """Every array of an ``.npz`` file by name, each zip member read in full (zipfile then checks its
    CRC-32) and parsed strictly; any damage is a CheckpointError naming ``path``. ``what`` names the
    kind of file in messages."""
    try:
        handle = open(path, "rb")
    except OSError as error:
        raise CheckpointError(f"{path}: cannot read {what}: {error.strerror}") from None
    arrays: dict[str, np.ndarray] = {}
    with handle:
        try:
            with zipfile.ZipFile(handle) as archive:
                infos = archive.infolist()
                names = [info.filename for info in infos]
                if len(set(names)) != len(names):
                    twice = sorted({name for name in names if names.count(name) > 1})[:5]
                    raise CheckpointError(f"{path}: corrupted {what}: zip members {twice} appear more than once")
                for info in infos:
                    if not info.filename.endswith(".npy"):
                        raise CheckpointError(f"{path}: corrupted {what}: zip member '{info.filename}' is not an .npy array")
                    arrays[info.filename[: -len(".npy")]] = _parse_npy(path, info.filename, archive.read(info))
        except (CheckpointError, MemoryError):
            raise
        except Exception as error:
            # A damaged zip directory or header reaches zipfile's and zlib's many exception types
            # (BadZipFile, NotImplementedError for a "compression method", RuntimeError for an
            # "encrypted" flag, struct.error, zlib.error, UnicodeDecodeError, EOFError, ...).
            raise CheckpointError(f"{path}: truncated or corrupted {what} ({type(error).__name__}: {error})") from None
    return arrays


def _parse_npy(path: Path, member: str, data: bytes) -> np.ndarray:
    """The array in one ``.npy`` member's bytes; the header's shape and dtype must account for every byte."""
    stream = io.BytesIO(data)
    version = np.lib.format.read_magic(stream)
    if version == (1, 0):
        shape, fortran_order, dtype = np.lib.format.read_array_header_1_0(stream)
    elif version == (2, 0):
        shape, fortran_order, dtype = np.lib.format.read_array_header_2_0(stream)
    else:
        raise CheckpointError(f"{path}: zip member '{member}': unsupported .npy format version {version}")
    if dtype.hasobject:
        raise CheckpointError(f"{path}: zip member '{member}' holds Python objects, not numbers")
    count, offset = math.prod(shape), stream.tell()
    if len(data) - offset != count * dtype.itemsize:
        raise CheckpointError(
            f"{path}: zip member '{member}' holds {len(data) - offset} bytes of array data but its header declares "
            f"{dtype.str} {list(shape)} ({count * dtype.itemsize} bytes)"
        )
    array = np.frombuffer(data, dtype=dtype, count=count, offset=offset)
    array = array.reshape(shape[::-1]).T if fortran_order else array.reshape(shape)
    return array.copy()  # writable, and independent of the member's bytes


def model_config(ckpt: Checkpoint) -> ModelConfig:
    """The :class:`ModelConfig` a checkpoint was made with (from ``meta["model_config"]``)."""
    return build(ModelConfig, dict(ckpt.meta["model_config"]), source="checkpoint meta.model_config")
