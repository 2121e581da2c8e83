"""How the process's C library hands XLA its large per-call buffers, so that they stop page-faulting.

XLA's CPU runtime allocates an executable's buffers with ``malloc`` on every call and frees them
afterwards: 226 MiB for a V=12 batch-16 training step, 1.8 GiB for NTU at batch 16. glibc serves
allocations that large with a fresh anonymous ``mmap`` (from a worker thread's arena it always does,
whatever the mmap threshold) and unmaps them on ``free``, so every call page-faults its buffers in
again, 4 KiB at a time, and the kernel zeroes them: 58 thousand faults per V=12 step, 478 thousand
per NTU step, about 40 % of the training step's time on a 2-core machine (docs/performance.md).
Two remedies, and :func:`configure_host_memory` picks one:

* **Transparent huge pages** (:func:`restart_with_huge_pages`, docs/performance.md, item 16). With
  glibc's tunable ``glibc.malloc.hugetlb=1`` the allocator advises the kernel to back its mappings
  with 2 MiB pages: 512 times fewer faults, and the memory still goes back to the system after every
  call, so a process holds 1x its steps' buffers instead of 2-3x. On a 2-core machine the speed was
  the other remedy's within the host's drift, faster for large steps in the trainer's loop, and
  slower for a small (V=12) step called synchronously, whose buffers the kernel zeroes on every
  call (item 16 has the figures). The tunable is read
  when the process starts, so the entry points restart themselves with it (in their ``__main__``
  block, before any work) where the kernel offers huge pages (``always`` or ``madvise`` in
  ``/sys/kernel/mm/transparent_hugepage/enabled``) and glibc is 2.35 or newer.
  ``JAXSHIFT_HUGE_PAGES=0`` turns this off; setting ``GLIBC_TUNABLES=glibc.malloc.hugetlb=1``
  yourself before starting Python does the same for your own scripts.
* **Freed memory kept** (:func:`keep_freed_memory`, item 8), where huge pages are not available: one
  arena, no ``mmap`` and no trimming, so big buffers come from the heap and are reused from call to
  call. The price: the process keeps the heap it reached at its peak, and that heap holds the
  buffers of every call alive at once. A call's buffers are allocated when it is dispatched, so the
  trainer's loop keeps two or three steps' buffers: 1.3-2.4x the memory of returning them, for steps
  1.24-1.39x faster. Even calls made one after another can take a second region, when the next
  call's buffers are allocated before the last call's are freed (a race within a millisecond; "Not
  reached", Memory). And XLA compiles about 1.5x slower, its compiler threads sharing one arena (NTU
  train step at batch 64: 5.3-6.1 s -> 7.9-9.0 s). It only works before JAX starts its CPU backend
  (the first computation): XLA's threads take their arenas then. ``JAXSHIFT_KEEP_FREED_MEMORY=0``
  turns it off.

This module imports nothing from JAX, so that a script can call it first thing.
"""

from __future__ import annotations

import ctypes
import os
import re
import sys
from pathlib import Path
from typing import Mapping

# mallopt parameters (glibc's malloc.h).
_M_TRIM_THRESHOLD = -1
_M_MMAP_MAX = -4
_M_ARENA_MAX = -8


def _jax_backend_started() -> bool:
    if "jax" not in sys.modules:
        return False
    try:
        from jax._src import xla_bridge
    except ImportError:  # a JAX without this private module: assume the worst
        return True
    started = getattr(xla_bridge, "backends_are_initialized", None)
    return bool(started()) if started is not None else True


def glibc_version() -> tuple[int, int] | None:
    """(major, minor) of the running glibc; None under another C library."""
    try:
        version = ctypes.CDLL(None).gnu_get_libc_version
    except (OSError, AttributeError, TypeError):
        return None
    version.restype = ctypes.c_char_p
    major, minor = version().decode().split(".")[:2]
    return int(major), int(minor)


def keep_freed_memory() -> bool:
    """Make glibc keep freed memory for reuse (one arena, no mmap, no trimming).

    Returns True when it took effect; False on a C library without glibc's ``mallopt`` (macOS, musl)
    or once JAX's backend has started, when it would no longer reach XLA's threads (nothing is
    changed then), and when ``JAXSHIFT_KEEP_FREED_MEMORY=0`` is set. Calling it again is harmless.
    """
    if os.environ.get("JAXSHIFT_KEEP_FREED_MEMORY", "1") == "0" or _jax_backend_started():
        return False
    if glibc_version() is None:
        return False
    mallopt = ctypes.CDLL(None).mallopt
    mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
    mallopt.restype = ctypes.c_int
    # One arena, so XLA's worker threads allocate from the main heap (a thread arena falls back to
    # mmap for anything over its 64 MiB heap); no mmap; -1 disables trimming the heap's top.
    settings = ((_M_ARENA_MAX, 1), (_M_MMAP_MAX, 0), (_M_TRIM_THRESHOLD, -1))
    return all(mallopt(parameter, value) == 1 for parameter, value in settings)


# --- transparent huge pages -------------------------------------------------------------------

HUGE_PAGES_TUNABLE = "glibc.malloc.hugetlb=1"
THP_SETTING = Path("/sys/kernel/mm/transparent_hugepage/enabled")
THP_MODES_ON_REQUEST = ("always", "madvise")  # the kernel modes that grant huge pages to advised memory
# Set in the restarted process: glibc drops GLIBC_TUNABLES from the environment of a secure (setuid)
# process, and without this mark such a process would restart itself forever.
_RESTARTED = "JAXSHIFT_HUGE_PAGES_RESTARTED"


def transparent_huge_pages(setting: Path = THP_SETTING) -> str | None:
    """The kernel's transparent-huge-page mode, ``always``, ``madvise`` or ``never`` (the bracketed
    word of ``setting``); None where the file is missing or unreadable (not Linux, no THP)."""
    try:
        text = setting.read_text()
    except OSError:
        return None
    mode = re.search(r"\[(\w+)\]", text)
    return mode.group(1) if mode else None


def huge_pages_advised(environ: Mapping[str, str] = os.environ) -> bool:
    """Whether ``environ`` sets glibc's hugetlb tunable to 1 (tunables are ``:``-separated)."""
    return HUGE_PAGES_TUNABLE in environ.get("GLIBC_TUNABLES", "").split(":")


def huge_pages_restart_environment(environ: Mapping[str, str], thp_mode: str | None,
                                   glibc: tuple[int, int] | None) -> dict[str, str] | None:
    """The environment to restart with so that glibc advises huge pages, or None where a restart
    would not help: turned off (``JAXSHIFT_HUGE_PAGES=0``), already advised or already restarted,
    no huge pages from the kernel (``thp_mode`` not ``always``/``madvise``), or no glibc 2.35+."""
    if environ.get("JAXSHIFT_HUGE_PAGES", "1") == "0" or environ.get(_RESTARTED) or huge_pages_advised(environ):
        return None
    if thp_mode not in THP_MODES_ON_REQUEST or glibc is None or glibc < (2, 35):
        return None
    tunables = [entry for entry in environ.get("GLIBC_TUNABLES", "").split(":") if entry]
    return {**environ, "GLIBC_TUNABLES": ":".join(tunables + [HUGE_PAGES_TUNABLE]), _RESTARTED: "1"}


def restart_with_huge_pages() -> None:
    """Re-execute this process (the same interpreter and command line) with glibc's allocator
    advising transparent huge pages, when :func:`huge_pages_restart_environment` says it helps;
    return without doing anything otherwise. For an entry point's ``__main__`` block, before any
    work: everything the process did so far is discarded."""
    if not sys.platform.startswith("linux"):
        return
    environment = huge_pages_restart_environment(os.environ, transparent_huge_pages(), glibc_version())
    if environment is None:
        return
    sys.stdout.flush()
    sys.stderr.flush()
    os.execve(sys.executable, sys.orig_argv, environment)


def configure_host_memory() -> str:
    """The entry points' first call: ``"huge pages"`` when glibc advises them in this process (then
    freed memory is returned as usual), else ``"freed memory kept"`` if :func:`keep_freed_memory`
    took effect, else ``"default"``."""
    if huge_pages_advised() and transparent_huge_pages() in THP_MODES_ON_REQUEST:
        return "huge pages"
    return "freed memory kept" if keep_freed_memory() else "default"
