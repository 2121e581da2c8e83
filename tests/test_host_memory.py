"""jaxshift.host_memory: with freed memory kept, or with huge pages advised, repeated XLA calls stop
page-faulting their buffers 4 KiB at a time; the entry points restart themselves to advise them.

Each case runs in a fresh interpreter, since the settings only take effect when the process (or JAX)
starts.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from jaxshift import host_memory

# Two 1x1-convolution-like matmuls with a 32 MiB intermediate (at glibc's largest dynamic mmap
# threshold, so plain malloc never learns to keep it): XLA allocates and frees its buffers on every
# call, and glibc hands them out as fresh mmap'd pages unless freed memory is kept.
PROBE = """
import json, resource, sys
from jaxshift.host_memory import keep_freed_memory
kept = keep_freed_memory()
import jax, jax.numpy as jnp
weight = jnp.full((64, 64), 1 / 64, jnp.float32)
step = jax.jit(lambda x: jnp.dot(weight, jnp.maximum(jnp.dot(weight, x), 0.5)).sum())
x = jnp.ones((64, 131072), jnp.float32)
for _ in range(2):
    step(x).block_until_ready()
faults = []
for _ in range(6):
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    step(x).block_until_ready()
    faults.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
# The fewest of several calls: the buffers' faults recur on every call, stray ones (Python's own
# arenas, thread stacks) do not.
huge = [line for line in open("/proc/self/smaps_rollup") if line.startswith("AnonHugePages")]
print(json.dumps({"kept": kept, "faults_per_call": min(faults),
                  "huge_kib": int(huge[0].split()[1]) if huge else 0}))
"""


def _run(script: str, **env: str) -> dict:
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300,
                            env={**os.environ, **env})
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout.strip().splitlines()[-1])


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt: Linux only")
def test_kept_memory_removes_the_per_call_page_faults() -> None:
    kept = _run(PROBE)
    plain = _run(PROBE, JAXSHIFT_KEEP_FREED_MEMORY="0")
    assert kept["kept"] is True and plain["kept"] is False
    if plain["faults_per_call"] < 1000:
        pytest.skip(f"this C library reuses the buffers by itself ({plain['faults_per_call']} faults per call)")
    assert kept["faults_per_call"] <= plain["faults_per_call"] / 10, (kept, plain)


def test_it_refuses_once_jax_has_started() -> None:
    script = ("import json, jax.numpy as jnp; jnp.ones(2).block_until_ready()\n"
              "from jaxshift.host_memory import keep_freed_memory\nprint(json.dumps({'kept': keep_freed_memory()}))")
    assert _run(script) == {"kept": False}


HUGE_PAGES_POSSIBLE = (sys.platform.startswith("linux") and host_memory.transparent_huge_pages() in host_memory.THP_MODES_ON_REQUEST
                       and (host_memory.glibc_version() or (0, 0)) >= (2, 35))


@pytest.mark.skipif(not HUGE_PAGES_POSSIBLE, reason="needs Linux THP (always/madvise) and glibc 2.35+")
def test_advised_huge_pages_remove_most_per_call_page_faults() -> None:
    advised = _run(PROBE, JAXSHIFT_KEEP_FREED_MEMORY="0", GLIBC_TUNABLES=host_memory.HUGE_PAGES_TUNABLE)
    plain = _run(PROBE, JAXSHIFT_KEEP_FREED_MEMORY="0", GLIBC_TUNABLES="")
    if plain["faults_per_call"] < 1000:
        pytest.skip(f"this C library reuses the buffers by itself ({plain['faults_per_call']} faults per call)")
    if advised["huge_kib"] == 0:
        pytest.skip("the kernel granted no huge pages (none free, or compaction off)")
    assert advised["faults_per_call"] <= plain["faults_per_call"] / 10, (advised, plain)


def test_thp_mode_is_the_bracketed_word(tmp_path) -> None:
    setting = tmp_path / "enabled"
    setting.write_text("always [madvise] never\n")
    assert host_memory.transparent_huge_pages(setting) == "madvise"
    setting.write_text("[never]\n")
    assert host_memory.transparent_huge_pages(setting) == "never"
    assert host_memory.transparent_huge_pages(tmp_path / "missing") is None


@pytest.mark.parametrize("environ, thp, glibc, restart", [
    ({}, "madvise", (2, 36), True),
    ({}, "always", (2, 35), True),
    ({}, "never", (2, 36), False),
    ({}, None, (2, 36), False),
    ({}, "madvise", (2, 34), False),
    ({}, "madvise", None, False),
    ({"JAXSHIFT_HUGE_PAGES": "0"}, "madvise", (2, 36), False),
    ({"GLIBC_TUNABLES": "glibc.malloc.hugetlb=1"}, "madvise", (2, 36), False),
    ({"JAXSHIFT_HUGE_PAGES_RESTARTED": "1"}, "madvise", (2, 36), False),
])
def test_restart_only_where_it_helps(environ, thp, glibc, restart) -> None:
    environment = host_memory.huge_pages_restart_environment(environ, thp, glibc)
    assert (environment is not None) == restart
    if restart:
        assert host_memory.huge_pages_advised(environment)


def test_restart_keeps_other_tunables() -> None:
    environment = host_memory.huge_pages_restart_environment(
        {"GLIBC_TUNABLES": "glibc.malloc.arena_max=2", "HOME": "/h"}, "madvise", (2, 36))
    assert environment["GLIBC_TUNABLES"] == "glibc.malloc.arena_max=2:glibc.malloc.hugetlb=1"
    assert environment["HOME"] == "/h"


RESTARTING_SCRIPT = """
import json, os, sys
from jaxshift.host_memory import configure_host_memory, restart_with_huge_pages
if __name__ == "__main__":
    restart_with_huge_pages()
    print(json.dumps({"argv": sys.argv[1:], "tunables": os.environ.get("GLIBC_TUNABLES", ""),
                      "host_memory": configure_host_memory()}))
"""


def test_entry_point_restarts_itself_with_huge_pages(tmp_path) -> None:
    script = tmp_path / "entry.py"
    script.write_text(RESTARTING_SCRIPT)
    env = {key: value for key, value in os.environ.items()
           if key not in ("GLIBC_TUNABLES", "JAXSHIFT_HUGE_PAGES", "JAXSHIFT_HUGE_PAGES_RESTARTED")}
    result = subprocess.run([sys.executable, str(script), "--flag", "a b"], capture_output=True, text=True,
                            timeout=120, env=env)
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout.strip().splitlines()[-1])
    assert report["argv"] == ["--flag", "a b"]
    if HUGE_PAGES_POSSIBLE:
        assert report == {"argv": ["--flag", "a b"], "tunables": host_memory.HUGE_PAGES_TUNABLE,
                          "host_memory": "huge pages"}
    else:
        assert report["tunables"] == "" and report["host_memory"] != "huge pages"
    off = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120,
                         env={**env, "JAXSHIFT_HUGE_PAGES": "0"})
    assert json.loads(off.stdout.strip().splitlines()[-1])["tunables"] == ""
