"""jaxshift.tuning and experiments.cli: with freed memory kept, or with huge pages advised, repeated
XLA calls stop page-faulting their buffers 4 KiB at a time; all of it only when asked (nothing by
default, nothing on a GPU backend); the console scripts run the same modules as ``python -m``.

Each process-wide case runs in a fresh interpreter, since the settings only take effect when the
process (or JAX) starts.
"""

from __future__ import annotations

import importlib
import json
import os
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from experiments import cli
from jaxshift import tuning

ROOT = Path(__file__).resolve().parents[1]
# Variables that would turn tuning on (or mark a restart) in a child: the tests set them explicitly.
TUNING_VARIABLES = ("GLIBC_TUNABLES", "JAXSHIFT_HUGE_PAGES", "JAXSHIFT_HUGE_PAGES_RESTARTED",
                    "JAXSHIFT_KEEP_FREED_MEMORY", "XLA_FLAGS", "JAX_PLATFORMS")
CLEAN_ENV = {key: value for key, value in os.environ.items() if key not in TUNING_VARIABLES}

# Two 1x1-convolution-like matmuls with a 32 MiB intermediate (at glibc's largest dynamic mmap
# threshold, so plain malloc never learns to keep it): XLA allocates and frees its buffers on every
# call, and glibc hands them out as fresh mmap'd pages unless freed memory is kept.
PROBE = """
import json, resource, sys
from jaxshift import tuning
report = tuning.configure(keep_freed_memory=sys.argv[1] == "keep")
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
print(json.dumps({"host_memory": report.host_memory, "faults_per_call": min(faults),
                  "huge_kib": int(huge[0].split()[1]) if huge else 0}))
"""


def _run(script: str, *args: str, **env: str) -> dict:
    result = subprocess.run([sys.executable, "-c", script, *args], capture_output=True, text=True, timeout=300,
                            env={**CLEAN_ENV, **env})
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout.strip().splitlines()[-1])


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt: Linux only")
def test_kept_memory_removes_the_per_call_page_faults() -> None:
    kept = _run(PROBE, "keep")
    plain = _run(PROBE, "plain")
    assert kept["host_memory"] == "freed memory kept" and plain["host_memory"] == "default"
    if plain["faults_per_call"] < 1000:
        pytest.skip(f"this C library reuses the buffers by itself ({plain['faults_per_call']} faults per call)")
    assert kept["faults_per_call"] <= plain["faults_per_call"] / 10, (kept, plain)


def test_freed_memory_is_refused_once_jax_has_started() -> None:
    script = ("import json, jax.numpy as jnp; jnp.ones(2).block_until_ready()\n"
              "from jaxshift import tuning\nr = tuning.configure(keep_freed_memory=True)\n"
              "print(json.dumps([r.host_memory, r.applied, r.skipped]))")
    assert _run(script) == ["default", [], ["keep freed memory: JAX's backend has started (XLA's threads have "
                                            "their arenas)"]]


HUGE_PAGES_POSSIBLE = (sys.platform.startswith("linux") and tuning.transparent_huge_pages() in tuning.THP_MODES_ON_REQUEST
                       and (tuning.glibc_version() or (0, 0)) >= (2, 35))


@pytest.mark.skipif(not HUGE_PAGES_POSSIBLE, reason="needs Linux THP (always/madvise) and glibc 2.35+")
def test_advised_huge_pages_remove_most_per_call_page_faults() -> None:
    advised = _run(PROBE, "plain", GLIBC_TUNABLES=tuning.HUGE_PAGES_TUNABLE)
    plain = _run(PROBE, "plain")
    assert advised["host_memory"] == "huge pages" and plain["host_memory"] == "default"
    if plain["faults_per_call"] < 1000:
        pytest.skip(f"this C library reuses the buffers by itself ({plain['faults_per_call']} faults per call)")
    if advised["huge_kib"] == 0:
        pytest.skip("the kernel granted no huge pages (none free, or compaction off)")
    assert advised["faults_per_call"] <= plain["faults_per_call"] / 10, (advised, plain)


def test_thp_mode_is_the_bracketed_word(tmp_path) -> None:
    setting = tmp_path / "enabled"
    setting.write_text("always [madvise] never\n")
    assert tuning.transparent_huge_pages(setting) == "madvise"
    setting.write_text("[never]\n")
    assert tuning.transparent_huge_pages(setting) == "never"
    assert tuning.transparent_huge_pages(tmp_path / "missing") is None


@pytest.mark.parametrize("environ, thp, glibc, restart", [
    ({}, "madvise", (2, 36), True),
    ({}, "always", (2, 35), True),
    ({}, "never", (2, 36), False),
    ({}, None, (2, 36), False),
    ({}, "madvise", (2, 34), False),
    ({}, "madvise", None, False),
    ({"GLIBC_TUNABLES": "glibc.malloc.hugetlb=1"}, "madvise", (2, 36), False),
    ({"JAXSHIFT_HUGE_PAGES_RESTARTED": "1"}, "madvise", (2, 36), False),
])
def test_restart_only_where_it_helps(environ, thp, glibc, restart) -> None:
    environment = tuning.huge_pages_restart_environment(environ, thp, glibc)
    assert (environment is not None) == restart
    if restart:
        assert tuning.huge_pages_advised(environment)


def test_restart_keeps_other_tunables() -> None:
    environment = tuning.huge_pages_restart_environment(
        {"GLIBC_TUNABLES": "glibc.malloc.arena_max=2", "HOME": "/h"}, "madvise", (2, 36))
    assert environment["GLIBC_TUNABLES"] == "glibc.malloc.arena_max=2:glibc.malloc.hugetlb=1"
    assert environment["HOME"] == "/h"


RESTARTING_SCRIPT = """
import json, os, sys
from experiments import cli
from jaxshift import tuning

def main(argv):
    print(json.dumps({"argv": sys.argv[1:], "tunables": os.environ.get("GLIBC_TUNABLES", ""),
                      "restarted": "JAXSHIFT_HUGE_PAGES_RESTARTED" in os.environ,
                      "host_memory": tuning.configure().host_memory}))
    return 0

if __name__ == "__main__":
    sys.exit(cli.run(main))
"""


def test_entry_point_restarts_itself_with_huge_pages_only_when_asked(tmp_path) -> None:
    script = tmp_path / "entry.py"
    script.write_text(RESTARTING_SCRIPT)
    env = {**CLEAN_ENV, "PYTHONPATH": str(ROOT)}

    def report(**extra: str) -> dict:
        result = subprocess.run([sys.executable, str(script), "--flag", "a b"], capture_output=True, text=True,
                                timeout=120, env={**env, **extra})
        assert result.returncode == 0, result.stderr
        return json.loads(result.stdout.strip().splitlines()[-1])

    asked = report(JAXSHIFT_HUGE_PAGES="1")
    assert asked["argv"] == ["--flag", "a b"]
    if HUGE_PAGES_POSSIBLE:
        assert asked == {"argv": ["--flag", "a b"], "tunables": tuning.HUGE_PAGES_TUNABLE, "restarted": True,
                         "host_memory": "huge pages"}
    else:
        assert asked["tunables"] == "" and not asked["restarted"] and asked["host_memory"] == "default"
    for unasked in (report(), report(JAXSHIFT_HUGE_PAGES="0")):
        assert unasked == {"argv": ["--flag", "a b"], "tunables": "", "restarted": False, "host_memory": "default"}


# Counts the interpreter's starts: a re-executed process runs this code again.
COUNTING_START = """
import runpy, sys
with open(sys.argv[1], "a") as starts:
    starts.write("start\\n")
sys.argv = ["entry", "--help"]
runpy.run_module("experiments.pretrain", run_name="__main__", alter_sys=True)
"""


@pytest.mark.parametrize("huge_pages", ["", "1"])
def test_a_real_entry_point_restarts_only_when_asked(tmp_path, huge_pages: str) -> None:
    starts = tmp_path / "starts"
    result = subprocess.run([sys.executable, "-c", COUNTING_START, str(starts)], capture_output=True, text=True,
                            timeout=120, env={**CLEAN_ENV, "JAXSHIFT_HUGE_PAGES": huge_pages}, cwd=ROOT)
    assert result.returncode == 0, result.stderr
    assert "usage:" in result.stdout
    restarted = huge_pages == "1" and HUGE_PAGES_POSSIBLE
    assert starts.read_text().splitlines() == ["start"] * (2 if restarted else 1)


def test_configure_without_arguments_changes_nothing() -> None:
    script = ("import json, os, sys\nfrom jaxshift import tuning\nr = tuning.configure()\n"
              "print(json.dumps([r.as_dict(), os.environ.get('XLA_FLAGS'), 'jax' in sys.modules]))")
    report, xla_flags, jax_imported = _run(script)
    assert report == {"backend": "cpu", "host_memory": "default", "cpu_devices": None, "idled_helper_threads": 0,
                      "applied": [], "skipped": []}
    assert xla_flags is None and not jax_imported


def test_nothing_runs_on_a_gpu_backend() -> None:
    script = ("import json, os\nfrom jaxshift import tuning\n"
              "r = tuning.configure(huge_pages=True, keep_freed_memory=True, cpu_devices=2, idle_helper_threads=True)\n"
              "print(json.dumps([r.as_dict(), os.environ.get('XLA_FLAGS'), os.environ.get('GLIBC_TUNABLES')]))")
    report, xla_flags, tunables = _run(script, JAX_PLATFORMS="cuda")
    assert report["backend"] == "gpu" and report["applied"] == [] and report["host_memory"] == "default"
    assert [line.split(":")[0] for line in report["skipped"]] == [
        "huge pages", "keep freed memory", "cpu devices", "idle helper threads"]
    assert all("JAX runs on gpu" in line for line in report["skipped"])
    assert xla_flags is None and tunables is None


def test_idle_helper_threads_need_a_started_backend() -> None:
    script = ("import json\nfrom jaxshift import tuning\n"
              "print(json.dumps(tuning.configure(idle_helper_threads=True).skipped))")
    assert _run(script) == ["idle helper threads: JAX's CPU backend has not started (no XLA threads yet)"]


def test_the_environment_opts_in() -> None:
    assert cli.requested_tuning({}) == {"huge_pages": False, "keep_freed_memory": False}
    assert cli.requested_tuning({"JAXSHIFT_HUGE_PAGES": "1"}) == {"huge_pages": True, "keep_freed_memory": False}
    assert cli.requested_tuning({"JAXSHIFT_KEEP_FREED_MEMORY": "1", "JAXSHIFT_HUGE_PAGES": ""}) == {
        "huge_pages": False, "keep_freed_memory": True}
    # An entry point's own default (the benchmark's huge pages), which the environment can turn off.
    assert cli.requested_tuning({}, huge_pages=True)["huge_pages"] is True
    assert cli.requested_tuning({"JAXSHIFT_HUGE_PAGES": "0"}, huge_pages=True)["huge_pages"] is False
    with pytest.raises(SystemExit, match="JAXSHIFT_HUGE_PAGES='yes': expected 1 \\(on\\) or 0 \\(off\\)"):
        cli.requested_tuning({"JAXSHIFT_HUGE_PAGES": "yes"})


def test_console_scripts_are_declared_and_run_their_modules() -> None:
    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    assert set(scripts) == set(cli.COMMANDS) and len(scripts) == 10
    for name, target in scripts.items():
        module_name, attribute = target.split(":")
        command = getattr(importlib.import_module(module_name), attribute)
        assert callable(command), name
        assert command.__doc__ == f"``python -m {cli.COMMANDS[name]}``, as a console script.", name
        module = importlib.import_module(cli.COMMANDS[name])
        assert callable(module.main), name
        source = Path(module.__file__).read_text()
        main_block = source[source.index('if __name__ == "__main__":'):]
        if cli.COMMANDS[name].startswith("experiments."):  # the ones with tuning to ask for
            assert "cli.run(main" in main_block, name
        else:
            assert "main()" in main_block, name


@pytest.mark.skipif(shutil.which("jaxshift-build") is None, reason="console scripts not installed (pip install -e .)")
def test_an_installed_console_script_runs_from_any_folder(tmp_path) -> None:
    result = subprocess.run(["jaxshift-build", "--help"], capture_output=True, text=True, timeout=120, cwd=tmp_path,
                            env=CLEAN_ENV)
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith("usage: python -m data_tools.build")
