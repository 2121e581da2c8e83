"""The entry points' shared start: opt-in process tuning, then the command's ``main``.

Every ``python -m experiments.X`` ends with ``raise SystemExit(run(main))``, and every console
script of ``pyproject.toml`` (``jaxshift-train`` and the others below) runs that same module as
``__main__``, so both behave the same. :func:`run` applies what the environment asks for through
:func:`jaxshift.tuning.configure` (docs/tuning.md):

* ``JAXSHIFT_HUGE_PAGES=1``: restart the process with glibc advising transparent huge pages;
* ``JAXSHIFT_KEEP_FREED_MEMORY=1``: glibc keeps freed memory for reuse.

Unset (or ``0``), nothing process-wide happens, except where an entry point asks for its own measured
configuration (``run(main, huge_pages=True)``: the benchmark), which ``=0`` still turns off.
"""

from __future__ import annotations

import os
import runpy
import sys
from typing import Callable, Mapping, Sequence

from jaxshift import tuning

OPT_INS = {"huge_pages": "JAXSHIFT_HUGE_PAGES", "keep_freed_memory": "JAXSHIFT_KEEP_FREED_MEMORY"}


def requested_tuning(environ: Mapping[str, str], **defaults: bool) -> dict[str, bool]:
    """The ``tuning.configure`` arguments ``environ`` asks for: each of :data:`OPT_INS` is on for
    ``1``, off for ``0``, and ``defaults`` (else off) when unset or empty."""
    requested = {}
    for argument, variable in OPT_INS.items():
        value = environ.get(variable, "").strip()
        if value not in ("", "0", "1"):
            raise SystemExit(f"{variable}={value!r}: expected 1 (on) or 0 (off)")
        requested[argument] = value == "1" if value else defaults.get(argument, False)
    return requested


def run(main: Callable[[Sequence[str] | None], int], argv: Sequence[str] | None = None, *,
        huge_pages: bool = False, keep_freed_memory: bool = False) -> int:
    """Configure the process as the environment asks (module docstring; the keywords are this entry
    point's defaults), say on stderr what was asked for and skipped, then return ``main(argv)``."""
    report = tuning.configure(**requested_tuning(os.environ, huge_pages=huge_pages,
                                                 keep_freed_memory=keep_freed_memory))
    for line in report.skipped:
        print(f"jaxshift tuning skipped: {line}", file=sys.stderr)
    return main(argv)


def _command(module: str) -> Callable[[], int]:
    def command() -> int:
        runpy.run_module(module, run_name="__main__", alter_sys=True)
        return 0  # a module's __main__ block exits with main's status itself

    command.__doc__ = f"``python -m {module}``, as a console script."
    return command


# The console scripts of pyproject.toml's [project.scripts], each the module it runs.
COMMANDS = {
    "jaxshift-synthesize": "data_tools.synthesize",
    "jaxshift-stats": "data_tools.stats",
    "jaxshift-build": "data_tools.build",
    "jaxshift-train": "experiments.pretrain",
    "jaxshift-finetune": "experiments.finetune",
    "jaxshift-evaluate": "experiments.evaluate",
    "jaxshift-fusion-search": "experiments.fusion_search",
    "jaxshift-reproduce": "experiments.reproduce",
    "jaxshift-recognize": "experiments.recognize",
    "jaxshift-benchmark": "experiments.benchmark",
}
synthesize = _command(COMMANDS["jaxshift-synthesize"])
stats = _command(COMMANDS["jaxshift-stats"])
build = _command(COMMANDS["jaxshift-build"])
train = _command(COMMANDS["jaxshift-train"])
finetune = _command(COMMANDS["jaxshift-finetune"])
evaluate = _command(COMMANDS["jaxshift-evaluate"])
fusion_search = _command(COMMANDS["jaxshift-fusion-search"])
reproduce = _command(COMMANDS["jaxshift-reproduce"])
recognize = _command(COMMANDS["jaxshift-recognize"])
benchmark = _command(COMMANDS["jaxshift-benchmark"])
