"""Process-wide settings that speed XLA's CPU backend up, all opt-in, behind one call: :func:`configure`.

    from jaxshift import tuning
    report = tuning.configure(keep_freed_memory=True, cpu_devices=3)   # before the first JAX computation
    report.applied, report.skipped                                     # what it did, and what not and why

* ``huge_pages``: restart this process (the same interpreter and command line) with glibc's tunable
  ``glibc.malloc.hugetlb=1``, so that XLA's large per-call buffers are backed by 2 MiB pages and stop
  page-faulting 4 KiB at a time. glibc reads the tunable only at start-up, hence the restart: call it
  first thing, everything the process did before is discarded. Needs Linux with transparent huge
  pages (``always`` or ``madvise``) and glibc 2.35+; elsewhere it is skipped.
* ``keep_freed_memory``: make glibc keep freed memory for reuse (one arena, no ``mmap``, no trimming),
  the other remedy for the same page faults. The process then keeps its peak heap, and XLA compiles
  more slowly. Only before JAX's backend starts (XLA's threads take their arenas then); skipped where
  huge pages are advised already.
* ``cpu_devices``: ask XLA for that many host devices, which run their programs concurrently (the
  live ensemble, :mod:`jaxshift.realtime`, spreads its networks over them). Only before JAX is imported.
* ``idle_helper_threads``: put XLA's CPU thread-pool threads under Linux's ``SCHED_IDLE``, so that
  programs running side by side on their own cores do not lose them to each other's helpers. Only
  after JAX's first computation (the pool exists then); it stays for the rest of the process.

Nothing happens unless asked, and nothing on a non-CPU backend (these settings tune XLA's CPU
runtime): a requested setting that cannot take effect is reported in ``skipped`` with the reason. The
measurements behind each setting are in docs/performance.md. The entry points ask for these through
:func:`experiments.cli.run` (``JAXSHIFT_HUGE_PAGES=1``, ``JAXSHIFT_KEEP_FREED_MEMORY=1``; docs/tuning.md).

This module imports nothing from JAX at import time, so that a script can call it first thing.
"""

from __future__ import annotations

import ctypes
import importlib.util
import os
import pkgutil
import re
import sys
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Mapping

# mallopt parameters (glibc's malloc.h).
_M_TRIM_THRESHOLD = -1
_M_MMAP_MAX = -4
_M_ARENA_MAX = -8

HUGE_PAGES_TUNABLE = "glibc.malloc.hugetlb=1"
THP_SETTING = Path("/sys/kernel/mm/transparent_hugepage/enabled")
THP_MODES_ON_REQUEST = ("always", "madvise")  # the kernel modes that grant huge pages to advised memory
# Set in the restarted process: glibc drops GLIBC_TUNABLES from the environment of a secure (setuid)
# process, and without this mark such a process would restart itself forever.
_RESTARTED = "JAXSHIFT_HUGE_PAGES_RESTARTED"
_DEVICE_COUNT_FLAG = "--xla_force_host_platform_device_count"
# XLA names its CPU thread-pool threads "tf_XLAEigen" (Linux shows a thread's name in /proc).
_HELPER_THREAD_NAME = "XLAEigen"
_TASKS = "/proc/self/task"


@dataclass(frozen=True)
class Tuning:
    """What :func:`configure` found and did.

    host_memory: ``"huge pages"`` (glibc advises them in this process), ``"freed memory kept"`` (applied
    by this call) or ``"default"``. cpu_devices: the host device count ``XLA_FLAGS`` asks for (None:
    XLA's default of one). idled_helper_threads: XLA threads this call put under ``SCHED_IDLE``.
    applied / skipped: one line per requested setting, skipped ones with the reason.
    """

    backend: str
    host_memory: str
    cpu_devices: int | None
    idled_helper_threads: int
    applied: tuple[str, ...]
    skipped: tuple[str, ...]

    def as_dict(self) -> dict:
        return asdict(self)


def configure(*, huge_pages: bool = False, keep_freed_memory: bool = False, cpu_devices: int | None = None,
              idle_helper_threads: bool = False) -> Tuning:
    """Apply the requested process-wide settings (module docstring) and report what was done.

    huge_pages=True may not return: it re-executes the process when a restart makes glibc advise huge
    pages (the restarted process, calling this again, gets ``host_memory="huge pages"``). With no
    argument it changes nothing and only reports the process's state.
    """
    if cpu_devices is not None and cpu_devices < 1:
        raise ValueError(f"tuning.configure: cpu_devices must be >= 1, got {cpu_devices}")
    backend = planned_backend()
    applied: list[str] = []
    skipped: list[str] = []
    on_cpu = backend == "cpu"
    off_cpu = f"JAX runs on {backend}, and these settings tune XLA's CPU backend"
    advised = huge_pages_advised() and transparent_huge_pages() in THP_MODES_ON_REQUEST
    if huge_pages and not advised:
        reason = off_cpu if not on_cpu else _restart_with_huge_pages()
        skipped.append(f"huge pages: {reason}")
    elif huge_pages:
        applied.append("huge pages")
    host_memory = "huge pages" if advised else "default"
    if keep_freed_memory:
        if not on_cpu:
            reason = off_cpu
        elif advised:
            reason = "huge pages are advised (they stop the same page faults)"
        else:
            reason = _keep_freed_memory()
        if reason is None:
            host_memory = "freed memory kept"
            applied.append("freed memory kept")
        else:
            skipped.append(f"keep freed memory: {reason}")
    if cpu_devices is not None:
        reason = off_cpu if not on_cpu else _request_cpu_devices(cpu_devices)
        if reason is None:
            applied.append(f"{cpu_devices} cpu devices")
        else:
            skipped.append(f"cpu devices: {reason}")
    idled = 0
    if idle_helper_threads:
        if not on_cpu:
            skipped.append(f"idle helper threads: {off_cpu}")
        elif not _jax_backend_started():
            skipped.append("idle helper threads: JAX's CPU backend has not started (no XLA threads yet)")
        else:
            idled = _idle_xla_helper_threads()
            applied.append(f"{idled} XLA helper threads idled")
    return Tuning(backend=backend, host_memory=host_memory, cpu_devices=requested_cpu_devices(),
                  idled_helper_threads=idled, applied=tuple(applied), skipped=tuple(skipped))


# --- which backend -----------------------------------------------------------------------------

def _jax_backend_started() -> bool:
    if "jax" not in sys.modules:
        return False
    try:
        from jax._src import xla_bridge
    except ImportError:  # a JAX without this private module: assume the worst
        return True
    started = getattr(xla_bridge, "backends_are_initialized", None)
    return bool(started()) if started is not None else True


def planned_backend() -> str:
    """The platform JAX runs on (``jax.default_backend()`` once started) or will run on, without
    starting it: the first of ``JAX_PLATFORMS``, else ``"gpu"``/``"tpu"`` where such a JAX plugin is
    installed, else ``"cpu"``."""
    if _jax_backend_started():
        import jax

        return jax.default_backend()
    platforms = [name.strip() for name in os.environ.get("JAX_PLATFORMS", "").split(",") if name.strip()]
    if platforms:
        return "gpu" if platforms[0] in ("cuda", "rocm") else platforms[0]
    if importlib.util.find_spec("jax_plugins") is not None:
        import jax_plugins

        for plugin in pkgutil.iter_modules(jax_plugins.__path__):
            if "tpu" in plugin.name:
                return "tpu"
            if "cuda" in plugin.name or "rocm" in plugin.name:
                return "gpu"
    return "cpu"


# --- freed memory kept ---------------------------------------------------------------------------

def glibc_version() -> tuple[int, int] | None:
    """(major, minor) of the running glibc; None under another C library."""
    try:
        version = ctypes.CDLL(None).gnu_get_libc_version
    except (OSError, AttributeError, TypeError):
        return None
    version.restype = ctypes.c_char_p
    major, minor = version().decode().split(".")[:2]
    return int(major), int(minor)


def _keep_freed_memory() -> str | None:
    """None when glibc now keeps freed memory; else why not (calling it again is harmless)."""
    if _jax_backend_started():
        return "JAX's backend has started (XLA's threads have their arenas)"
    if glibc_version() is None:
        return "not glibc (no mallopt)"
    mallopt = ctypes.CDLL(None).mallopt
    mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
    mallopt.restype = ctypes.c_int
    # One arena, so XLA's worker threads allocate from the main heap (a thread arena falls back to
    # mmap for anything over its 64 MiB heap); no mmap; -1 disables trimming the heap's top.
    settings = ((_M_ARENA_MAX, 1), (_M_MMAP_MAX, 0), (_M_TRIM_THRESHOLD, -1))
    if all(mallopt(parameter, value) == 1 for parameter, value in settings):
        return None
    return "mallopt refused"


# --- transparent huge pages ----------------------------------------------------------------------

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
    would not help: already advised or already restarted, no huge pages from the kernel (``thp_mode``
    not ``always``/``madvise``), or no glibc 2.35+."""
    if environ.get(_RESTARTED) or huge_pages_advised(environ):
        return None
    if thp_mode not in THP_MODES_ON_REQUEST or glibc is None or glibc < (2, 35):
        return None
    tunables = [entry for entry in environ.get("GLIBC_TUNABLES", "").split(":") if entry]
    return {**environ, "GLIBC_TUNABLES": ":".join(tunables + [HUGE_PAGES_TUNABLE]), _RESTARTED: "1"}


def _restart_with_huge_pages() -> str:
    """Re-execute this process with huge pages advised where that helps (then it does not return);
    else say why not."""
    if not sys.platform.startswith("linux"):
        return "not Linux"
    thp, glibc = transparent_huge_pages(), glibc_version()
    environment = huge_pages_restart_environment(os.environ, thp, glibc)
    if environment is None:
        if os.environ.get(_RESTARTED):
            return "restarted once already, and glibc dropped the tunable (a secure process?)"
        return f"needs transparent huge pages (always/madvise; here: {thp}) and glibc 2.35+ (here: {glibc})"
    sys.stdout.flush()
    sys.stderr.flush()
    os.execve(sys.executable, sys.orig_argv, environment)
    raise AssertionError("unreachable: execve returns only by raising")


# --- CPU devices ---------------------------------------------------------------------------------

def requested_cpu_devices(environ: Mapping[str, str] = os.environ) -> int | None:
    """The host device count ``XLA_FLAGS`` asks for, None where it sets none."""
    found = re.search(rf"{_DEVICE_COUNT_FLAG}=(\d+)", environ.get("XLA_FLAGS", ""))
    return int(found.group(1)) if found else None


def _request_cpu_devices(count: int) -> str | None:
    """None when ``XLA_FLAGS`` now asks for ``count`` host devices; else why not."""
    already = requested_cpu_devices()
    if already is not None:
        return f"XLA_FLAGS asks for {already} already (kept)"
    if "jax" in sys.modules:
        return "JAX is imported already (the count is read when it starts)"
    os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {_DEVICE_COUNT_FLAG}={count}".strip()
    return None


# --- idled helper threads ------------------------------------------------------------------------

def process_threads() -> dict[int, str]:
    """This process's threads, thread id -> name, from Linux's ``/proc/self/task`` (empty elsewhere).
    A thread may end right after it is listed: callers acting on one must allow for that."""
    if not os.path.isdir(_TASKS):
        return {}
    threads = {}
    for entry in os.listdir(_TASKS):
        try:
            with open(f"{_TASKS}/{entry}/comm") as handle:
                threads[int(entry)] = handle.read().strip()
        except FileNotFoundError:  # the thread ended in between
            continue
    return threads


def _idle_xla_helper_threads() -> int:
    """How many of XLA's thread-pool threads now run under ``SCHED_IDLE`` (0 off Linux)."""
    if not hasattr(os, "sched_setscheduler"):
        return 0
    changed = 0
    for thread, name in process_threads().items():
        if _HELPER_THREAD_NAME not in name:
            continue
        try:
            os.sched_setscheduler(thread, os.SCHED_IDLE, os.sched_param(0))
            changed += 1
        except ProcessLookupError:  # the thread ended in between
            continue
    return changed
