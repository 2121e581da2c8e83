"""Keep freed host memory in the process, so that XLA's large per-call buffers stop page-faulting.

XLA's CPU runtime allocates an executable's buffers with ``malloc`` on every call and frees them
afterwards: 226 MiB for a V=12 batch-16 training step, 1.8 GiB for NTU at batch 16. glibc serves
allocations that large with a fresh anonymous ``mmap`` (from a worker thread's arena it always does,
whatever the mmap threshold) and unmaps them on ``free``, so every call page-faults its buffers in
again and the kernel zeroes them: 58 thousand faults per V=12 step, 478 thousand per NTU step, about
40 % of the training step's time on a 2-core machine (docs/performance.md).

:func:`keep_freed_memory` sets glibc's allocator to one arena, no ``mmap`` and no trimming, so big
buffers come from the heap and are reused from call to call. The price: the process keeps the heap
it reached at its peak (its RSS does not shrink after a large step), and that heap holds the buffers
of every call alive at once. A call's buffers are allocated when it is dispatched, so the trainer's
loop, which dispatches the next step before the last one ends, keeps two or three steps' buffers:
1.3-2.4x the memory of returning them, for steps 1.24-1.39x faster (docs/performance.md, item 8).
Even calls made one after another can take a second region, when the next call's buffers are
allocated before the last call's are freed (a race within a millisecond; "Not reached", Memory).
And XLA compiles about 1.5x slower, its compiler
threads now sharing one arena (NTU train step at batch 64: 5.3-6.1 s -> 7.9-9.0 s), a one-off cost
per shape that a training run earns back within its first tens of steps.

It only works before JAX starts its CPU backend (the first computation): XLA's threads take their
arenas then. The project's entry points call it first thing; call it yourself at the top of a script.
This module imports nothing from JAX for that reason. ``JAXSHIFT_KEEP_FREED_MEMORY=0`` in the
environment turns it off (for a process that must give memory back between large steps).
"""

from __future__ import annotations

import ctypes
import os
import sys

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


def keep_freed_memory() -> bool:
    """Make glibc keep freed memory for reuse (one arena, no mmap, no trimming).

    Returns True when it took effect; False on a C library without glibc's ``mallopt`` (macOS, musl)
    or once JAX's backend has started, when it would no longer reach XLA's threads (nothing is
    changed then), and when ``JAXSHIFT_KEEP_FREED_MEMORY=0`` is set. Calling it again is harmless.
    """
    if os.environ.get("JAXSHIFT_KEEP_FREED_MEMORY", "1") == "0" or _jax_backend_started():
        return False
    try:
        libc = ctypes.CDLL(None)
        mallopt = libc.mallopt
        libc.gnu_get_libc_version  # only glibc has both
    except (OSError, AttributeError, TypeError):
        return False
    mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
    mallopt.restype = ctypes.c_int
    # One arena, so XLA's worker threads allocate from the main heap (a thread arena falls back to
    # mmap for anything over its 64 MiB heap); no mmap; -1 disables trimming the heap's top.
    settings = ((_M_ARENA_MAX, 1), (_M_MMAP_MAX, 0), (_M_TRIM_THRESHOLD, -1))
    return all(mallopt(parameter, value) == 1 for parameter, value in settings)
