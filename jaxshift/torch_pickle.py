"""Read a PyTorch ``.pt`` state_dict without torch: the zip format, through a restricted unpickler.

``torch.save`` (torch >= 1.6) writes a zip archive: ``<name>/data.pkl``, a pickle of the object in
which every tensor is ``torch._utils._rebuild_tensor_v2(storage, offset, size, stride, ...)`` and
every storage a persistent id ``("storage", torch.<Type>Storage, key, location, numel)`` whose
bytes are the member ``<name>/data/<key>``; ``<name>/byteorder`` says the storages' byte order.

:func:`read_state_dict` unpickles ``data.pkl`` admitting only the globals a state_dict uses
(``collections.OrderedDict``, ``torch._utils._rebuild_tensor_v2`` and ``_rebuild_parameter``, the
storage types of :data:`STORAGE_DTYPES`); every tensor becomes a numpy array (a copy, in its own
memory). Anything else in the pickle, a legacy (pre-zip) file, a dtype numpy lacks (bfloat16,
complex32) or an inconsistent archive raises :class:`jaxshift.checkpoint.CheckpointError` naming the
file. Nothing in the file is executed.
"""

from __future__ import annotations

import collections
import pickle
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from jaxshift.checkpoint import CheckpointError

# torch's storage types -> numpy dtype (byte order applied from the archive's ``byteorder``).
STORAGE_DTYPES: dict[str, str] = {
    "FloatStorage": "f4", "DoubleStorage": "f8", "HalfStorage": "f2",
    "LongStorage": "i8", "IntStorage": "i4", "ShortStorage": "i2", "CharStorage": "i1",
    "ByteStorage": "u1", "BoolStorage": "?",
}
_PICKLE_PROTOCOL_2 = b"\x80\x02"


class _StorageType:
    """The stand-in for a ``torch.<Type>Storage`` global: only its name is used."""

    def __init__(self, name: str) -> None:
        self.name = name


def _rebuild_tensor(storage: np.ndarray, offset: int, size: tuple, stride: tuple, *_: Any) -> np.ndarray:
    """A tensor as a numpy copy of the strided view into its storage (``_rebuild_tensor_v2``'s
    trailing arguments, requires_grad, backward hooks and metadata, do not change the values)."""
    size, stride = tuple(int(n) for n in size), tuple(int(s) for s in stride)
    if len(size) != len(stride) or offset < 0 or any(n < 0 for n in size) or any(s < 0 for s in stride):
        raise ValueError(f"tensor of size {size}, stride {stride}, offset {offset} is malformed")
    if 0 not in size:
        last = offset + sum((n - 1) * s for n, s in zip(size, stride))
        if last >= storage.size:
            raise ValueError(f"tensor of size {size}, stride {stride}, offset {offset} reads past its "
                             f"storage of {storage.size} elements")
        view = np.lib.stride_tricks.as_strided(storage[offset:], size, tuple(s * storage.itemsize for s in stride))
        return np.array(view)
    return np.zeros(size, storage.dtype)


def _rebuild_parameter(data: np.ndarray, *_: Any) -> np.ndarray:
    return data


_ALLOWED: dict[tuple[str, str], Any] = {
    ("collections", "OrderedDict"): collections.OrderedDict,
    ("torch._utils", "_rebuild_tensor_v2"): _rebuild_tensor,
    ("torch._utils", "_rebuild_parameter"): _rebuild_parameter,
}


class _StateDictUnpickler(pickle.Unpickler):
    def __init__(self, file, archive: zipfile.ZipFile, prefix: str, byteorder: str, path: Path) -> None:
        super().__init__(file)
        self.archive, self.prefix, self.byteorder, self.path = archive, prefix, byteorder, path
        self.storages: dict[str, np.ndarray] = {}

    def find_class(self, module: str, name: str) -> Any:
        if (module, name) in _ALLOWED:
            return _ALLOWED[(module, name)]
        if module == "torch" and name in STORAGE_DTYPES:
            return _StorageType(name)
        raise CheckpointError(
            f"{self.path}: the pickle asks for {module}.{name}, which a state_dict of tensors never holds; "
            "refused (only tensors, storages and OrderedDict are read without torch). If you trust the file, "
            "read it with torch (pip install 'jaxshift[torch]')")

    def persistent_load(self, pid: Any) -> np.ndarray:
        if not (isinstance(pid, tuple) and len(pid) == 5 and pid[0] == "storage" and isinstance(pid[1], _StorageType)):
            raise CheckpointError(f"{self.path}: unknown persistent id {pid!r} in data.pkl (expected a tensor storage)")
        _, storage_type, key, _, numel = pid
        if key not in self.storages:
            dtype = np.dtype(STORAGE_DTYPES[storage_type.name]).newbyteorder("<" if self.byteorder == "little" else ">")
            member = f"{self.prefix}data/{key}"
            try:
                raw = self.archive.read(member)
            except KeyError:
                raise CheckpointError(f"{self.path}: storage '{key}' ({member}) is missing from the archive") from None
            if len(raw) < int(numel) * dtype.itemsize:
                raise CheckpointError(f"{self.path}: storage '{key}' holds {len(raw)} bytes, fewer than its "
                                      f"{numel} x {dtype.itemsize}")
            self.storages[key] = np.frombuffer(raw, dtype, count=int(numel)).astype(dtype.newbyteorder("="))
        return self.storages[key]


def _data_prefix(archive: zipfile.ZipFile, path: Path) -> str:
    """The archive's folder prefix (``<name>/``) from its single ``data.pkl`` member."""
    pickles = [name for name in archive.namelist() if name == "data.pkl" or name.endswith("/data.pkl")]
    if len(pickles) != 1:
        raise CheckpointError(f"{path}: a zip, but not a PyTorch archive (expected one data.pkl, found {len(pickles)})")
    return pickles[0][: -len("data.pkl")]


def read_state_dict(path: str | Path) -> dict[str, np.ndarray]:
    """The state_dict saved in zip-format ``.pt`` file ``path`` (names -> numpy arrays, in file order).

    Raises CheckpointError naming the file for a legacy (non-zip) ``.pt`` file, which needs torch;
    for anything in the pickle that is not a state_dict's tensors; for a corrupted or truncated
    archive; and when the object is not a mapping of names to tensors.
    """
    path = Path(path)
    try:
        if not zipfile.is_zipfile(path):
            with open(path, "rb") as handle:
                head = handle.read(2)
            what = ("a legacy (pre-zip, torch < 1.6) .pt file" if head == _PICKLE_PROTOCOL_2 else
                    "not a zip-format .pt file (neither a zip archive nor a legacy torch pickle)")
            raise CheckpointError(f"{path}: {what}; without torch only zip-format files are read, and a legacy "
                                  "one needs torch (pip install 'jaxshift[torch]')")
        with zipfile.ZipFile(path) as archive:
            prefix = _data_prefix(archive, path)
            names = set(archive.namelist())
            byteorder = archive.read(f"{prefix}byteorder").decode().strip() if f"{prefix}byteorder" in names else "little"
            if byteorder not in ("little", "big"):
                raise CheckpointError(f"{path}: unknown byteorder {byteorder!r} in the archive")
            with archive.open(f"{prefix}data.pkl") as handle:
                loaded = _StateDictUnpickler(handle, archive, prefix, byteorder, path).load()
    except CheckpointError:
        raise
    except (zipfile.BadZipFile, OSError, EOFError, ValueError, pickle.UnpicklingError, TypeError,
            IndexError, KeyError, AttributeError, UnicodeDecodeError) as error:
        raise CheckpointError(f"{path}: corrupted or truncated .pt file ({type(error).__name__}: {error})") from None
    if not isinstance(loaded, dict):
        raise CheckpointError(f"{path}: expected a state_dict (a mapping of names to tensors), got {type(loaded).__name__}")
    for name, value in loaded.items():
        if not isinstance(name, str) or not isinstance(value, np.ndarray):
            raise CheckpointError(f"{path}: entry {name!r} is a {type(value).__name__}, not a tensor")
    return dict(loaded)
