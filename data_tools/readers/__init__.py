"""Readers: one source format in, ``SourceData`` (lazy ``jaxshift.dataset.Sequence`` stream) out.

``READERS[name](path, **options) -> SourceData`` is what ``data_tools.build`` calls. The format
modules are imported on first use so that reading NTU never pays for (or needs) what the pickle or
JSON readers import.

| name             | path                                   | layout                       |
|------------------|----------------------------------------|------------------------------|
| ``ntu``          | dir of ``.skeleton`` files             | ``ntu`` (M=2) or ``body``    |
| ``openpose``     | dir of per-frame JSON (or dir of dirs) | ``wholebody``                |
| ``coco_wholebody`` | MMPose/OpenPifPaf JSON file or dir   | ``wholebody``                |
| ``mediapipe``    | Holistic ``.npz`` file or dir          | ``wholebody``                |
| ``nw_ucla``      | ``all_sqe`` dir of JSON                | ``kinect_v1``                |
| ``pyskl``        | PYSKL/MMAction2 annotation pickle      | given by option ``layout``   |

See docs/readers.md for every option and rule.
"""

from __future__ import annotations

import importlib
from typing import Any, Callable

from data_tools.readers.common import ReadError, SourceData

__all__ = ["READERS", "ReadError", "SourceData", "get_reader"]

# format name -> (module, function); resolved lazily by _Reader.
_ENTRIES: dict[str, tuple[str, str]] = {
    "ntu": ("data_tools.readers.ntu", "read_ntu"),
    "openpose": ("data_tools.readers.openpose", "read_openpose"),
    "coco_wholebody": ("data_tools.readers.coco_wholebody", "read_coco_wholebody"),
    "mediapipe": ("data_tools.readers.mediapipe", "read_mediapipe"),
    "nw_ucla": ("data_tools.readers.nw_ucla", "read_nw_ucla"),
    "pyskl": ("data_tools.readers.pyskl", "read_pyskl"),
}


class _Reader:
    """A registry entry that imports its module on first call; ``__doc__`` is the real function's."""

    def __init__(self, name: str, module: str, function: str) -> None:
        self.name = name
        self._module = module
        self._function = function

    def resolve(self) -> Callable[..., SourceData]:
        return getattr(importlib.import_module(self._module), self._function)

    def __call__(self, path: Any, **options: Any) -> SourceData:
        return self.resolve()(path, **options)

    @property
    def __doc__(self) -> str | None:  # type: ignore[override]
        return self.resolve().__doc__

    def __repr__(self) -> str:
        return f"<reader '{self.name}': {self._module}.{self._function}>"


READERS: dict[str, Callable[..., SourceData]] = {
    name: _Reader(name, module, function) for name, (module, function) in _ENTRIES.items()
}


def get_reader(name: str) -> Callable[..., SourceData]:
    """The reader for format ``name``; an unknown name is an error listing the known formats."""
    try:
        return READERS[name]
    except KeyError:
        raise KeyError(f"unknown source format '{name}'; known formats: {', '.join(sorted(READERS))}") from None
