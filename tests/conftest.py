"""Shared test fixtures: the ../shared folder (skipped cleanly when absent), and one XLA compilation
cache for the whole test session."""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import pytest

SHARED = Path(__file__).resolve().parents[1].parent / "shared"


def shared_path(*parts: str) -> Path:
    """A path under ../shared; the calling test is skipped when it does not exist."""
    path = SHARED.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"{path} is not present (../shared is optional)")
    return path


@pytest.fixture
def shared() -> Path:
    if not SHARED.exists():
        pytest.skip("../shared is not present")
    return SHARED


# Many tests compile the same small networks: in other test modules, in xdist workers and in the
# subprocesses of the command-line tests. One persistent cache for the session lets XLA compile each
# program once; it starts empty and is removed at the end, so every session compiles from scratch.
_CACHE_VARIABLES = {
    "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0",
    "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES": "0",
}
_owned_cache: Path | None = None


def pytest_configure(config: pytest.Config) -> None:
    global _owned_cache
    if "JAX_COMPILATION_CACHE_DIR" not in os.environ:  # an xdist worker inherits its controller's
        _owned_cache = Path(tempfile.mkdtemp(prefix="jaxshift-test-xla-cache-"))
        os.environ["JAX_COMPILATION_CACHE_DIR"] = str(_owned_cache)
        for name, value in _CACHE_VARIABLES.items():
            os.environ.setdefault(name, value)


def pytest_unconfigure(config: pytest.Config) -> None:
    if _owned_cache is not None:
        shutil.rmtree(_owned_cache, ignore_errors=True)
