"""CPU throughput of the Shift-GCN model: forward (eval) and train step (loss + gradient) per sample.

    python -m experiments.benchmark --quick                # about a minute or two on 2 cores
    python -m experiments.benchmark --batch-size 16 --repeats 10 --out results/benchmark

Measures, for each case (layout size V, persons M, frames T), the jitted eval forward and the
jitted train step (train-mode forward, mean cross-entropy, gradient of every parameter with the
reference shift-position rule), at one batch size. Reports compile time (first call) and the median
over ``--repeats`` timed calls, as milliseconds per batch and per sample, plus samples/s. Writes
``benchmark.json`` and ``benchmark.md`` to ``--out``. It never fails on speed: it reports.

Structure for extensions (issue 7): a case is a :class:`Case`; :func:`measure` returns one
:class:`Measurement` per (case, mode); :func:`write_report` renders any list of them.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from jaxshift import model


@dataclass(frozen=True)
class Case:
    """One model shape to measure: ``name`` is descriptive (e.g. the joint group)."""

    name: str
    num_joints: int
    num_persons: int
    frames: int
    num_classes: int


# The thesis joint groups at T=32 (hand 12, body 15, hands 24, wholebody 39) and NTU at T=64.
DEFAULT_CASES: tuple[Case, ...] = (
    Case("hand", 12, 1, 32, 18),
    Case("body", 15, 1, 32, 18),
    Case("hands", 24, 1, 32, 18),
    Case("wholebody", 39, 1, 32, 18),
    Case("ntu", 25, 2, 64, 60),
)


@dataclass(frozen=True)
class Measurement:
    case: str
    mode: str  # "eval" (forward) or "train" (forward + backward: loss and gradient)
    num_joints: int
    num_persons: int
    frames: int
    batch_size: int
    compile_s: float
    median_ms_per_batch: float
    min_ms_per_batch: float
    repeats: int

    @property
    def ms_per_sample(self) -> float:
        return self.median_ms_per_batch / self.batch_size

    @property
    def samples_per_s(self) -> float:
        return 1000.0 * self.batch_size / self.median_ms_per_batch


def cross_entropy(logits: jax.Array, labels: jax.Array) -> jax.Array:
    log_probs = jax.nn.log_softmax(logits)
    return -jnp.take_along_axis(log_probs, labels[:, None], axis=1).mean()


def build_functions(config: model.ModelConfig) -> dict[str, Callable]:
    """The jitted functions measured, keyed by mode."""

    def forward(params, state, x):
        return model.apply(config, params, state, x, train=False)[0]

    def loss(params, state, x, labels):
        logits, new_state = model.apply(config, params, state, x, train=True)
        return cross_entropy(logits, labels), new_state

    train_step = jax.value_and_grad(loss, has_aux=True)
    return {
        "eval": jax.jit(lambda params, state, x, labels: forward(params, state, x)),
        "train": jax.jit(train_step),
    }


def _time_call(function: Callable, arguments: tuple) -> float:
    start = time.perf_counter()
    jax.block_until_ready(function(*arguments))
    return time.perf_counter() - start


def measure(case: Case, *, batch_size: int, repeats: int, modes: Sequence[str] = ("eval", "train"),
            seed: int = 0) -> list[Measurement]:
    config = model.ModelConfig(num_classes=case.num_classes, num_joints=case.num_joints, num_persons=case.num_persons)
    params, state = model.init(jax.random.PRNGKey(seed), config)
    rng = np.random.default_rng(seed)
    x = jnp.asarray(rng.normal(size=(batch_size, case.num_persons, case.frames, case.num_joints, 3)), jnp.float32)
    labels = jnp.asarray(rng.integers(0, case.num_classes, size=batch_size))
    functions = build_functions(config)
    results = []
    for mode in modes:
        arguments = (params, state, x, labels)
        compile_s = _time_call(functions[mode], arguments)  # first call: trace + compile + one run
        _time_call(functions[mode], arguments)  # one warm run: allocator and thread pools settle
        times = [_time_call(functions[mode], arguments) for _ in range(repeats)]
        results.append(Measurement(
            case=case.name, mode=mode, num_joints=case.num_joints, num_persons=case.num_persons,
            frames=case.frames, batch_size=batch_size, compile_s=compile_s,
            median_ms_per_batch=1000.0 * statistics.median(times), min_ms_per_batch=1000.0 * min(times),
            repeats=repeats,
        ))
    return results


def environment() -> dict[str, object]:
    """What the figures depend on: commit, machine, library versions, load while measuring."""
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True).stdout.strip()
        dirty = bool(subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                                    capture_output=True, text=True, check=True).stdout.strip())
    except (OSError, subprocess.CalledProcessError):
        commit, dirty = "unknown", False
    return {
        "git_commit": commit,
        "git_dirty": dirty,
        "python": platform.python_version(),
        "jax": jax.__version__,
        "backend": jax.default_backend(),
        "devices": [str(device) for device in jax.devices()],
        "cpu_count": os.cpu_count(),
        "machine": platform.machine(),
        "processor": platform.processor(),
        "load_average_1_5_15": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
        "time_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }


def write_report(measurements: Sequence[Measurement], env: dict[str, object], out: Path) -> tuple[Path, Path]:
    out.mkdir(parents=True, exist_ok=True)
    rows = [{**asdict(m), "ms_per_sample": m.ms_per_sample, "samples_per_s": m.samples_per_s} for m in measurements]
    json_path = out / "benchmark.json"
    json_path.write_text(json.dumps({"environment": env, "results": rows}, indent=2) + "\n")
    lines = [
        "# jaxshift CPU benchmark",
        "",
        f"commit `{env['git_commit']}`{' (dirty)' if env['git_dirty'] else ''}, jax {env['jax']} on "
        f"{env['backend']}, {env['cpu_count']} CPUs, load average at the end {env['load_average_1_5_15']}, "
        f"{env['time_utc']}.",
        "",
        "eval = jitted forward; train = jitted train-mode forward + loss + gradient (no optimiser update).",
        "",
        "| case | V | M | T | mode | batch | compile s | ms/batch (median) | ms/sample | samples/s |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for m in measurements:
        lines.append(
            f"| {m.case} | {m.num_joints} | {m.num_persons} | {m.frames} | {m.mode} | {m.batch_size} | "
            f"{m.compile_s:.1f} | {m.median_ms_per_batch:.1f} | {m.ms_per_sample:.2f} | {m.samples_per_s:.1f} |"
        )
    md_path = out / "benchmark.md"
    md_path.write_text("\n".join(lines) + "\n")
    return json_path, md_path


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m experiments.benchmark", description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="3 timed repeats per measurement (default 10)")
    parser.add_argument("--batch-size", type=int, default=16)
    parser.add_argument("--repeats", type=int, default=None, help="timed calls per measurement (median reported)")
    parser.add_argument("--cases", nargs="*", default=None,
                        help=f"subset of cases by name (default all: {', '.join(c.name for c in DEFAULT_CASES)})")
    parser.add_argument("--out", type=Path, default=Path("results/benchmark"))
    args = parser.parse_args(argv)
    repeats = args.repeats if args.repeats is not None else (3 if args.quick else 10)
    if repeats < 1 or args.batch_size < 1:
        parser.error("--repeats and --batch-size must be >= 1")
    known = {case.name: case for case in DEFAULT_CASES}
    if args.cases:
        unknown = [name for name in args.cases if name not in known]
        if unknown:
            parser.error(f"unknown case(s) {unknown}; known: {', '.join(known)}")
        cases = [known[name] for name in args.cases]
    else:
        cases = list(DEFAULT_CASES)
    measurements: list[Measurement] = []
    for case in cases:
        for m in measure(case, batch_size=args.batch_size, repeats=repeats):
            measurements.append(m)
            print(f"{m.case:>10} V={m.num_joints:<3} M={m.num_persons} T={m.frames:<3} {m.mode:>5}: "
                  f"{m.ms_per_sample:8.2f} ms/sample  {m.samples_per_s:8.1f} samples/s  "
                  f"(batch {m.batch_size}, median of {m.repeats}, compile {m.compile_s:.1f} s)", flush=True)
    json_path, md_path = write_report(measurements, environment(), args.out)
    print(f"wrote {json_path} and {md_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
