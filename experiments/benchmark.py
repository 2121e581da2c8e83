"""CPU throughput of Shift-GCN: train step, eval, ensemble latency, fraction of the matmul peak.

    python -m experiments.benchmark --quick          # about a minute on 2 cores: batch 16, 3 repeats
    python -m experiments.benchmark                  # eval at batch 1/16/64, train at 16/64, 10 repeats
    python -m experiments.benchmark --batch-sizes 16 32 --cases hand ntu --out results/benchmark
    python -m experiments.benchmark --against torch --quick   # jaxshift vs PyTorch, V15 and NTU
    python -m experiments.benchmark --against torch           # every layout: train b16, eval b1 and b16

``--against torch`` (the ``torch`` extra) measures jaxshift and the PyTorch Shift-GCN of
:mod:`experiments.torch_shiftgcn` (2-tap and 4-tap temporal shift) side by side in two worker
processes, interleaved, each sample gated on the machine being otherwise idle, and reports both
sides, the ratios and the matmul peak of that run (:mod:`experiments.side_by_side`). Without it the
report has no ratio to PyTorch at all: a ratio is only ever measured in the same run.

Otherwise measured in one process, back to back (docs/performance.md):

* ``train``: the trainer's own jitted step (:func:`jaxshift.steps.make_train_step`: train-mode
  forward, mean cross-entropy, gradients with the reference shift-position rule, the original's
  nesterov SGD with per-name weight decay, new BN state; params and optimiser state donated).
* ``eval``: the jitted eval-mode forward (logits).
* ``ensemble``: one live decision of the body (V=15) + left hand (V=12) + right hand (V=12) networks
  on a 32-frame window at batch 1, through :class:`jaxshift.realtime.EnsembleDecider` (numpy windows
  in; prepared networks with constant-folded parameters, spread over the CPU devices; Algorithm 1
  on the host). It runs in a child process that asks XLA for ``--ensemble-devices`` CPU devices
  (default: one per core, at most one per network, as :mod:`jaxshift.realtime` advises), since the device count must be
  set before JAX starts and the single-network cases are measured with XLA's default single device
  (extra host devices slow a single network's step: docs/performance.md). ``ensemble-plain``, measured in the
  same child, is the baseline: the three forwards, softmax and a weighted sum in one jitted call
  with the parameters as arguments, on one device. ``ensemble-serial`` runs the decider's own
  programs one after another, and ``ensemble-one-core`` (Linux) the same with every thread pinned to
  one CPU: the work a decision must spread over the cores, and from it an estimate of the least time
  a schedule that runs each program on one core at a time could take (the report's last line; pinned,
  the programs also share one core's caches, so the estimate can exceed what a decision takes).
* ``matmul peak``: a 2048^3 float32 ``jnp.dot`` measured before and after the model cases; the
  achieved GFLOP/s of every case is reported as a fraction of the larger of the two (the progress
  lines, printed before the second exists, use the first).

FLOPs count the 1x1 convolutions, the gcn linear maps and the classifier, the model's cost as the
issue states it (:func:`forward_macs`: 91 M multiply-adds per sample at V=12, 114 M at V=15, 297 M
at V=39, 761 M for NTU); a train step counts 3x the forward; 1 MAC = 2 FLOP. Extra work of this
implementation (the temporal shift's interpolation matmuls, batch norm) is not counted.

Compile time is the first call (trace + compile + one run); the median and best of ``--repeats``
timed calls are reported, the median process CPU time per call (all threads; it moves much less
than wall time when other processes share the cores), the load average around each measurement and the
host's CPU steal during it (the share of the machine's CPU time the hypervisor gave to other guests).
Peak memory is the process's ``ru_maxrss`` after each case (a running maximum). Writes
``benchmark.json`` and ``benchmark.md`` to ``--out``. It never fails on speed: it reports.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager, nullcontext
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable, Iterator, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from experiments.side_by_side import machine_ticks
from jaxshift import cost, inference, model, optim, realtime, scoring, steps, tuning
from jaxshift.augment import AugmentConfig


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

TRAIN_FLOP_FACTOR = 3.0


def forward_macs(case: Case) -> int:
    """Multiply-adds per sample of ``case`` (:func:`jaxshift.cost.forward_macs`)."""
    return cost.forward_macs(_config(case), case.frames)


@dataclass
class Measurement:
    case: str
    # "train" (SGD step), "eval" (forward), "ensemble" (3-network decision), "ensemble-serial" and
    # "ensemble-one-core" (its programs one after another; unpinned / on one pinned core) or
    # "ensemble-plain" (the one-jit baseline) or "stream" (the live recogniser, frame to decision)
    mode: str
    num_joints: int
    num_persons: int
    frames: int
    batch_size: int
    compile_s: float
    median_ms_per_batch: float
    best_ms_per_batch: float
    # CPU time of this process per call (all threads): on a shared machine it moves far less than wall time.
    cpu_ms_per_batch: float
    repeats: int
    gflop_per_batch: float
    peak_rss_mib: float
    load_before: list[float]
    load_after: list[float]
    # Share of all CPU time the hypervisor gave to other guests while this was measured (Linux
    # /proc/stat "steal"; None elsewhere). The load average cannot show a busy host; this can.
    steal_percent: float | None = None
    extra: dict = field(default_factory=dict)

    @property
    def samples_per_s(self) -> float:
        return 1000.0 * self.batch_size / self.median_ms_per_batch

    @property
    def gflop_per_s(self) -> float:
        return self.gflop_per_batch / (self.median_ms_per_batch / 1000.0)


def _load() -> list[float]:
    return [round(value, 2) for value in os.getloadavg()] if hasattr(os, "getloadavg") else []


def cpu_jiffies(stat: Path = Path("/proc/stat")) -> tuple[int, int] | None:
    """(steal, total) clock ticks of all CPUs since boot from the ``cpu`` line of ``/proc/stat``, or None
    where there is no such file (not Linux) or it has no steal column."""
    ticks = machine_ticks(stat)
    return None if ticks is None else (ticks.steal, ticks.total)


def steal_percent(before: tuple[int, int] | None, after: tuple[int, int] | None) -> float | None:
    """Steal as a percentage of all CPU ticks between two :func:`cpu_jiffies` readings."""
    if before is None or after is None or after[1] <= before[1]:
        return None
    return 100.0 * (after[0] - before[0]) / (after[1] - before[1])


@dataclass(frozen=True)
class HostState:
    """What the host was doing at one moment: the load averages and the CPU tick counters."""

    load: list[float]
    jiffies: tuple[int, int] | None


def _host() -> HostState:
    return HostState(_load(), cpu_jiffies())


def _peak_rss_mib() -> float:
    # ru_maxrss is KiB on Linux (bytes on macOS).
    scale = 1.0 / 1024 if sys.platform != "darwin" else 1.0 / (1024 * 1024)
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * scale


def _timed(call: Callable[[], object]) -> tuple[float, float]:
    """(wall seconds, process CPU seconds) of one call run to completion."""
    cpu_start = time.process_time()
    start = time.perf_counter()
    jax.block_until_ready(call())
    return time.perf_counter() - start, time.process_time() - cpu_start


def _repeat(call: Callable[[], object], repeats: int) -> tuple[float, list[tuple[float, float]]]:
    compile_s = _timed(call)[0]
    _timed(call)  # one warm run: allocator and thread pools settle
    return compile_s, [_timed(call) for _ in range(repeats)]


def inputs(case: Case, batch_size: int, seed: int) -> tuple[jax.Array, jax.Array]:
    """The batch every measurement of ``case`` uses: ``x: (N, M, T, V, 3)`` and labels, seeded."""
    rng = np.random.default_rng(seed)
    x = jnp.asarray(rng.normal(size=(batch_size, case.num_persons, case.frames, case.num_joints, 3)), jnp.float32)
    labels = jnp.asarray(rng.integers(0, case.num_classes, size=batch_size), jnp.int32)
    return x, labels


def _trained_like(params: dict, seed: int) -> dict:
    """ypos spread over +-9 frames, as trained networks have (the temporal shift's cost must not hinge on ypos = 0)."""
    rng = np.random.default_rng(seed)

    def spread(block: dict) -> dict:
        return {name: (jnp.asarray(rng.uniform(-9.0, 9.0, value.shape), jnp.float32) if name == "ypos"
                       else spread(value) if isinstance(value, dict) else value)
                for name, value in block.items()}

    return spread(params)


def _config(case: Case) -> model.ModelConfig:
    return model.ModelConfig(num_classes=case.num_classes, num_joints=case.num_joints, num_persons=case.num_persons)


def _measurement(case: Case, mode: str, batch_size: int, compile_s: float, samples: list[tuple[float, float]],
                 gflop: float, before: HostState, **extra: object) -> Measurement:
    times = [wall for wall, _ in samples]
    return Measurement(
        case=case.name, mode=mode, num_joints=case.num_joints, num_persons=case.num_persons, frames=case.frames,
        batch_size=batch_size, compile_s=compile_s, median_ms_per_batch=1000.0 * statistics.median(times),
        best_ms_per_batch=1000.0 * min(times), cpu_ms_per_batch=1000.0 * statistics.median(cpu for _, cpu in samples),
        repeats=len(times), gflop_per_batch=gflop,
        peak_rss_mib=_peak_rss_mib(), load_before=before.load, load_after=_load(),
        steal_percent=steal_percent(before.jiffies, cpu_jiffies()), extra=dict(extra),
    )


def benchmark_network(case: Case, seed: int = 0) -> tuple[model.ModelConfig, dict, dict]:
    """(config, params, state) of the network every measurement of ``case`` uses: jaxshift's init
    with trained-like ypos (:func:`_trained_like`); deterministic in ``seed``."""
    config = _config(case)
    params, state = model.init(jax.random.PRNGKey(seed), config)
    return config, _trained_like(params, seed), state


# How an eval forward is compiled: "scoring" as scoring.score_arrays runs a checkpoint on a dataset
# (weights and plans as arguments), "live" as the live recognisers do (closed over: constants to XLA).
EVAL_FORMS: tuple[str, ...] = ("scoring", "live")


def eval_call(case: Case, batch_size: int, seed: int = 0, *, form: str = "scoring") -> tuple[Callable[[], object], Callable]:
    """``(call, lower)`` for ``case``: ``call()`` runs the jitted eval forward on a fixed batch, compiled
    in ``form`` (:data:`EVAL_FORMS`), ``lower()`` lowers the same function for the same arguments. The
    benchmark times the call; :mod:`experiments.profile_ops` traces it and reads the compiled HLO."""
    config, params, state = benchmark_network(case, seed)
    x, _ = inputs(case, batch_size, seed)
    if form == "scoring":
        step = scoring.softmax_step(config)
        plans = inference.prepare_jit(config, params, frames=case.frames)
        return (lambda: step(params, state, plans, x)), (lambda: step.lower(params, state, plans, x))
    if form == "live":
        bound = inference.bind(config, params, state, frames=case.frames)
        forward = jax.jit(lambda x: jax.nn.softmax(bound(x).astype(jnp.float32), axis=-1))
        return (lambda: forward(x)), (lambda: forward.lower(x))
    raise ValueError(f"unknown eval form {form!r}; known: {', '.join(EVAL_FORMS)}")


def train_call(case: Case, batch_size: int, seed: int = 0) -> tuple[Callable[[], object], Callable]:
    """Like :func:`eval_call` for the trainer's step, threading params/state/optimiser state through
    (they are donated)."""
    config, params, state = benchmark_network(case, seed)
    sgd = optim.make_sgd(optim.OptimConfig(), params)
    opt_state = sgd.init(params)
    step = steps.make_train_step(config, sgd, AugmentConfig(), True)
    x, labels = inputs(case, batch_size, seed)
    lr = jnp.asarray(0.01, jnp.float32)
    key = jax.random.PRNGKey(seed)
    carry = {"params": params, "state": state, "opt_state": opt_state}

    def call():
        carry["params"], carry["state"], carry["opt_state"], metrics = step(
            carry["params"], carry["state"], carry["opt_state"], x, labels, lr, key)
        return metrics

    return call, (lambda: step.lower(carry["params"], carry["state"], carry["opt_state"], x, labels, lr, key))


def measure_eval(case: Case, batch_size: int, repeats: int, seed: int = 0) -> Measurement:
    call, _ = eval_call(case, batch_size, seed)
    before = _host()
    compile_s, times = _repeat(call, repeats)
    return _measurement(case, "eval", batch_size, compile_s, times,
                        2e-9 * forward_macs(case) * batch_size, before)


def measure_train(case: Case, batch_size: int, repeats: int, seed: int = 0) -> Measurement:
    call, _ = train_call(case, batch_size, seed)
    before = _host()
    compile_s, times = _repeat(call, repeats)
    return _measurement(case, "train", batch_size, compile_s, times,
                        2e-9 * TRAIN_FLOP_FACTOR * forward_macs(case) * batch_size, before)


ENSEMBLE_CASES: tuple[Case, ...] = (
    Case("body", 15, 1, 32, 18), Case("left_hand", 12, 1, 32, 18), Case("right_hand", 12, 1, 32, 18),
)


def ensemble_networks(seed: int) -> dict[str, realtime.Network]:
    """The body, left-hand and right-hand networks of the latency benchmark (ENSEMBLE_CASES), with
    trained-like shift positions, from ``seed``."""
    networks = {}
    for index, (name, case) in enumerate(zip(realtime.MEMBERS, ENSEMBLE_CASES)):
        config = _config(case)
        params, state = model.init(jax.random.PRNGKey(seed + index), config)
        networks[name] = realtime.Network(config, _trained_like(params, seed + index), state)
    return networks


# Measurements of already compiled programs: they have no compile time of their own.
SERIAL_MODES = ("ensemble-serial", "ensemble-one-core")
ENSEMBLE_MACS = sum(forward_macs(case) for case in ENSEMBLE_CASES)
ENSEMBLE_CASE = Case("ensemble body+left+right", 15 + 12 + 12, 1, 32, 18)


def measure_ensemble(repeats: int, seed: int = 0) -> list[Measurement]:
    """One live decision (:class:`jaxshift.realtime.EnsembleDecider`): numpy windows in, Algorithm 1's
    decision out; prepared, constant-folded networks spread over the CPU devices. Then the same
    programs one after another (:func:`measure_programs_serial`), unpinned and, where threads can be
    pinned (Linux), on one core: the work a decision has to spread over the cores."""
    networks = ensemble_networks(seed)
    class_names = [f"class{index}" for index in range(ENSEMBLE_CASES[0].num_classes - 1)] + ["REST"]
    before = _host()
    start = time.perf_counter()
    decider = realtime.EnsembleDecider(networks, frames=ENSEMBLE_CASES[0].frames, class_names=class_names,
                                       idle_helper_threads=True)  # as a live process is advised to run it
    build_s = time.perf_counter() - start
    windows = {name: np.asarray(inputs(case, 1, seed + index)[0][0])
               for index, (name, case) in enumerate(zip(realtime.MEMBERS, ENSEMBLE_CASES))}
    _, times = _repeat(lambda: decider(windows).fused, repeats)
    decision = _measurement(ENSEMBLE_CASE, "ensemble", 1, build_s, times, 2e-9 * ENSEMBLE_MACS, before,
                            p90_ms=1000.0 * float(np.percentile([wall for wall, _ in times], 90)),
                            stages=[[label, str(device)] for label, device in decider.stages],
                            idled_helper_threads=decider.idled_helper_threads, variant="EnsembleDecider")
    serial = [measure_programs_serial(decider, windows, repeats, ENSEMBLE_CASE, 2e-9 * ENSEMBLE_MACS, one_core=False)]
    if can_pin_threads():
        serial.append(measure_programs_serial(decider, windows, repeats, ENSEMBLE_CASE, 2e-9 * ENSEMBLE_MACS,
                                              one_core=True))
    return [decision, *serial]


def can_pin_threads() -> bool:
    """Whether this process can list its threads and set their CPU affinity (Linux)."""
    return hasattr(os, "sched_setaffinity") and bool(tuning.process_threads())


@contextmanager
def threads_pinned(cpus: set[int]) -> Iterator[None]:
    """Every thread of this process (XLA's executor and thread-pool threads included) runs on ``cpus``
    inside the block; afterwards each gets its previous CPU set back, and a thread started inside the
    block the process's original one. Linux only (:func:`can_pin_threads`)."""
    original = os.sched_getaffinity(0)
    previous: dict[int, set[int]] = {}
    try:
        for thread in tuning.process_threads():
            try:
                previous[thread] = os.sched_getaffinity(thread)
                os.sched_setaffinity(thread, cpus)
            except ProcessLookupError:  # the thread ended in between
                continue
        yield
    finally:
        for thread in tuning.process_threads():
            try:
                os.sched_setaffinity(thread, previous.get(thread, original))
            except ProcessLookupError:
                continue


def spread_bound_ms(program_ms: Sequence[float], cores: int) -> float:
    """The least time programs of these one-core durations can take together on ``cores`` cores, each
    program running on one core at a time: their sum spread evenly, or the longest, whichever is more.
    Only as good as the durations: measured pinned to one core, they can overstate the work."""
    return max(sum(program_ms) / cores, max(program_ms))


def measure_programs_serial(decider: realtime.EnsembleDecider, windows: dict[str, np.ndarray], repeats: int,
                            case: Case, gflop: float, *, one_core: bool) -> Measurement:
    """The decider's programs one after another, each run to completion
    (:meth:`jaxshift.realtime.EnsembleDecider.stage_seconds`): per call, the sum of their times.
    With ``one_core`` every thread of the process is pinned to one CPU meanwhile
    (:func:`threads_pinned`; Linux only), which gives the work a decision has to spread over the
    cores; without, each program may use every core through XLA's matmul threads, which shows what
    that parallelism gives a batch-1 program.

    ``extra`` holds each program's median (``program_ms``, by stage label) and the cores this process
    may use; pinned, also :func:`spread_bound_ms` over them.
    """
    allowed = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else set(range(os.cpu_count() or 1))
    per_program: dict[str, list[float]] = {label: [] for label, _ in decider.stages}
    samples: list[tuple[float, float]] = []
    before = _host()
    with threads_pinned({min(allowed)}) if one_core else nullcontext():
        for call in range(repeats + 2):  # two warm calls first (after pinning, the threads settle)
            cpu_start = time.process_time()
            _, seconds = decider.stage_seconds(windows)
            if call >= 2:
                samples.append((sum(seconds.values()), time.process_time() - cpu_start))
                for label, elapsed in seconds.items():
                    per_program[label].append(1000.0 * elapsed)
    program_ms = {label: statistics.median(values) for label, values in per_program.items()}
    extra: dict[str, object] = {"program_ms": program_ms, "cores": len(allowed)}
    if one_core:
        extra["spread_bound_ms"] = spread_bound_ms(list(program_ms.values()), len(allowed))
    variant = "pinned to one CPU" if one_core else "unpinned"
    return _measurement(case, "ensemble-one-core" if one_core else "ensemble-serial", 1, 0.0, samples, gflop,
                        before, variant=f"the decider's programs one after another, {variant}", **extra)


def measure_ensemble_plain(repeats: int, seed: int = 0) -> Measurement:
    """The same three networks as one jitted call with parameters as arguments, on one device (the baseline)."""
    networks = ensemble_networks(seed)
    members = [networks[name] for name in realtime.MEMBERS]
    windows = tuple(inputs(case, 1, seed + index)[0] for index, case in enumerate(ENSEMBLE_CASES))
    weights = jnp.full((len(members),), 1.0 / len(members), jnp.float32)
    configs = tuple(member.config for member in members)
    trees = [(member.params, member.state) for member in members]

    @jax.jit
    def decide(trees, windows, weights):
        scores = [jax.nn.softmax(inference.apply(config, params, state, x), axis=-1)
                  for config, (params, state), x in zip(configs, trees, windows)]
        fused = sum(weight * score for weight, score in zip(weights, scores))
        return jnp.argmax(fused, axis=-1), fused

    before = _host()
    compile_s, times = _repeat(lambda: decide(trees, windows, weights), repeats)
    return _measurement(ENSEMBLE_CASE, "ensemble-plain", 1, compile_s, times, 2e-9 * ENSEMBLE_MACS, before,
                        p90_ms=1000.0 * float(np.percentile([wall for wall, _ in times], 90)),
                        variant="one jit, parameters as arguments, one device")


def matmul_peak_gflops(size: int = 2048, repeats: int = 5) -> float:
    """GFLOP/s of a large float32 matmul in this process (median of ``repeats``)."""
    a = jnp.asarray(np.random.default_rng(0).normal(size=(size, size)), jnp.float32)
    b = jnp.asarray(np.random.default_rng(1).normal(size=(size, size)), jnp.float32)
    product = jax.jit(jnp.dot)
    _, samples = _repeat(lambda: product(a, b), repeats)
    return 2e-9 * size**3 / statistics.median(wall for wall, _ in samples)


def environment() -> dict[str, object]:
    """What the figures depend on: commit, machine, library versions, XLA flags."""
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
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "time_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }


def write_report(measurements: Sequence[Measurement], peaks: Sequence[float], env: dict[str, object],
                 out: Path) -> tuple[Path, Path]:
    out.mkdir(parents=True, exist_ok=True)
    peak = max(peaks)
    rows = []
    for m in measurements:
        rows.append({**asdict(m), "samples_per_s": m.samples_per_s, "gflop_per_s": m.gflop_per_s,
                     "fraction_of_matmul_peak": m.gflop_per_s / peak})
    json_path = out / "benchmark.json"
    json_path.write_text(json.dumps({"environment": env, "matmul_peak_gflops": list(peaks), "results": rows},
                                    indent=2) + "\n")
    lines = [
        "# jaxshift CPU benchmark",
        "",
        f"commit `{env['git_commit']}`{' (dirty)' if env['git_dirty'] else ''}, jax {env['jax']} on "
        f"{env['backend']}, {env['cpu_count']} CPUs, {env['time_utc']}. Matmul peak (2048^3 f32, measured "
        f"before/after): {' / '.join(f'{p:.0f}' for p in peaks)} GFLOP/s.",
        "",
        "train = the trainer's jitted SGD step (forward, loss, gradient, update); eval = jitted forward; "
        "ensemble = body V15 + left V12 + right V12 live decision at batch 1, T=32 (EnsembleDecider; "
        "ensemble-plain: one jit with parameters as arguments, one device; compile s = build time); stream = the live "
        "recogniser from one wholebody frame in to the decision out, the preprocessing of the three joint groups "
        "included (p99 below the table). GFLOP/s counts the model's "
        "conv/linear MACs (train 3x forward). A ratio to PyTorch is measured side by side, in the same run: "
        "--against torch. load = 1-min load average before/after; steal = the share of the "
        "machine's CPU time the hypervisor gave to other guests during the measurement (a busy host slows "
        "every figure, which the load average does not show).",
        "",
        "| case | V | M | T | mode | batch | compile s | ms/batch median (best) | CPU ms/batch | samples/s | "
        "GFLOP/s | of peak | peak RSS MiB | load | steal |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for m, row in zip(measurements, rows):
        lines.append(
            f"| {m.case} | {m.num_joints} | {m.num_persons} | {m.frames} | {m.mode} | {m.batch_size} | "
            f"{'' if m.mode in SERIAL_MODES else f'{m.compile_s:.1f}'} | "
            f"{m.median_ms_per_batch:.2f} ({m.best_ms_per_batch:.2f}) | {m.cpu_ms_per_batch:.1f} | "
            f"{m.samples_per_s:.1f} | "
            f"{m.gflop_per_s:.1f} | {100 * row['fraction_of_matmul_peak']:.0f} % | {m.peak_rss_mib:.0f} | "
            f"{m.load_before[0] if m.load_before else ''}/{m.load_after[0] if m.load_after else ''} | "
            f"{_steal_text(m)} |"
        )
    lines += ensemble_bound_lines(measurements)
    lines += [f"Live recogniser (stream): frame to decision median {m.median_ms_per_batch:.2f} ms, p99 "
              f"{m.extra['p99_ms']:.2f} ms, of which preprocessing {m.extra['preprocess_median_ms']:.2f} ms (median), "
              f"over {m.repeats} frames." for m in measurements if m.mode == "stream"]
    md_path = out / "benchmark.md"
    md_path.write_text("\n".join(lines) + "\n")
    return json_path, md_path


def ensemble_bound_lines(measurements: Sequence[Measurement]) -> list[str]:
    """The report's sentences on how close the decision came to what its work allows on this machine
    (empty without both an ``ensemble`` and an ``ensemble-one-core`` measurement)."""
    by_mode = {m.mode: m for m in measurements}
    if "ensemble" not in by_mode or "ensemble-one-core" not in by_mode:
        return []
    decision, one_core = by_mode["ensemble"], by_mode["ensemble-one-core"]
    programs = ", ".join(f"{names} {ms:.2f}" for names, ms in one_core.extra["program_ms"].items())
    bound = one_core.extra["spread_bound_ms"]
    sentences = [f"Ensemble work: the decider's programs one after another on one pinned core took "
                 f"{one_core.median_ms_per_batch:.2f} ms per decision (medians, ms: {programs})."]
    if "ensemble-serial" in by_mode:
        sentences.append(f"Unpinned, one after another, where XLA's matmul threads may use every core, they took "
                         f"{by_mode['ensemble-serial'].median_ms_per_batch:.2f} ms.")
    ratio = decision.median_ms_per_batch / bound
    sentences.append(f"Spread evenly over this process's {one_core.extra['cores']} cores, with each program on one "
                     f"core at a time, the one-core times come to {bound:.2f} ms (an estimate of the least a decision "
                     f"can take, not a strict bound); the decision's median of {decision.median_ms_per_batch:.2f} ms "
                     f"is {ratio:.2f}x that estimate.")
    if ratio < 1:
        sentences.append("Below 1x, the one-core times overstated the work; pinned, the programs also share one "
                         "core's caches and XLA's threads, a likely cause not measured apart.")
    return ["", " ".join(sentences)]


def _steal_text(m: Measurement) -> str:
    return f"{m.steal_percent:.1f} %" if m.steal_percent is not None else "n/a"


def _print(m: Measurement, peak: float) -> None:
    print(f"{m.case:>10} V={m.num_joints:<3} M={m.num_persons} T={m.frames:<3} {m.mode:>8} b{m.batch_size:<3}: "
          f"{m.median_ms_per_batch:8.2f} ms/batch (cpu {m.cpu_ms_per_batch:.1f}) {m.samples_per_s:8.1f} samples/s {m.gflop_per_s:6.1f} GFLOP/s "
          f"({100 * m.gflop_per_s / peak:.0f} % of the start peak) "
          f"[{'' if m.mode in SERIAL_MODES else f'compile {m.compile_s:.1f} s, '}load {m.load_before[:1]}->{m.load_after[:1]}, steal {_steal_text(m)}]",
          flush=True)


STREAM_CASE = Case("stream body+left+right", 15 + 12 + 12, 1, 32, 18)


def stream_frames(seed: int = 0) -> list:
    """A live pose stream for the recogniser: one synthetic HRC take (STOP, camera frame, every joint
    seen, so that the three-network path runs), as :class:`jaxshift.stream.Frame` objects."""
    from data_tools.synthetic import SynthConfig, recordings
    from jaxshift.config import build
    from jaxshift.stream import frames_from_sequence

    config = build(SynthConfig, {"world": "hrc", "seed": seed, "subjects": 1, "left_handed": [], "repetitions": 1,
                                 "classes": ["STOP"],
                                 "camera": {"fps": 15.0, "duration": [4.0, 4.0]}})
    recording = next(iter(recordings(config)))
    joints = recording.joints_true[:, None].astype(np.float32)
    mask = np.ones(joints.shape[:3], bool)
    return list(frames_from_sequence(joints, mask, recording.sequence.frame_time))


def measure_stream(repeats: int, seed: int = 0) -> Measurement:
    """Frame-to-decision latency of the live recogniser (:class:`jaxshift.stream.Recogniser`) with the
    ensemble's three networks at T=32, batch 1: one frame in, the window's preprocessing (the build's
    steps per joint group), the networks and Algorithm 1 out (:func:`jaxshift.stream.measure_latency`)."""
    from jaxshift.config import build
    from jaxshift.stream import RecognitionConfig, Recogniser, measure_latency

    class_names = tuple(f"class{index}" for index in range(STREAM_CASE.num_classes - 1)) + ("REST",)
    groups = {"body": "body", "left": "left_hand", "right": "right_hand"}
    networks = {groups[name]: realtime.Network(network.config, network.params, network.state, class_names, groups[name])
                for name, network in ensemble_networks(seed).items()}
    config = build(RecognitionConfig, {
        "networks": {group: f"{group}.ckpt" for group in networks}, "preprocess": {"num_frames": STREAM_CASE.frames},
        "window": {"frames": STREAM_CASE.frames}, "combine": "body_left_right", "body_left_right": {}})
    before = _host()
    start = time.perf_counter()
    recogniser = Recogniser(config, networks=networks, idle_helper_threads=True)  # as a live process is advised
    build_s = time.perf_counter() - start
    result = measure_latency(recogniser, stream_frames(seed), repeats)
    case = STREAM_CASE
    return Measurement(
        case=case.name, mode="stream", num_joints=case.num_joints, num_persons=case.num_persons, frames=case.frames,
        batch_size=1, compile_s=build_s, median_ms_per_batch=result["median_ms"], best_ms_per_batch=result["min_ms"],
        cpu_ms_per_batch=float("nan"),  # measure_latency times wall clock only
        repeats=result["count"], gflop_per_batch=2e-9 * ENSEMBLE_MACS, peak_rss_mib=_peak_rss_mib(),
        load_before=before.load, load_after=_load(), steal_percent=steal_percent(before.jiffies, cpu_jiffies()),
        extra={"variant": "Recogniser (frame in, preprocessing included, decision out)", **result},
    )


def _ensemble_in_child(repeats: int, devices: int) -> list[Measurement]:
    """The ensemble measurements from a child process with ``devices`` CPU devices."""
    flags = re.sub(r"--xla_force_host_platform_device_count=\d+", "", os.environ.get("XLA_FLAGS", ""))
    env = {**os.environ, "XLA_FLAGS": f"{flags} --xla_force_host_platform_device_count={devices}".strip()}
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "ensemble.json"
        command = [sys.executable, "-m", "experiments.benchmark", "--modes", "ensemble", "--repeats", str(repeats),
                   "--ensemble-child", str(path)]
        subprocess.run(command, env=env, check=True)
        return [Measurement(**row) for row in json.loads(path.read_text())]


def main_ensemble_child(args: argparse.Namespace, repeats: int) -> int:
    """The child of :func:`_ensemble_in_child`: measure the decider and its baseline, write them as JSON."""
    calls = max(repeats * 10, 20)
    ensemble = [*measure_ensemble(calls), measure_ensemble_plain(calls), measure_stream(calls)]
    for measurement in ensemble:
        measurement.extra["devices"] = [str(device) for device in jax.devices()]
    args.ensemble_child.write_text(json.dumps([asdict(m) for m in ensemble]))
    return 0


def _ensemble_mode(args: argparse.Namespace, repeats: int) -> list[Measurement]:
    return _ensemble_in_child(repeats, args.ensemble_devices)


# Modes measured after the single-network cases, each by its own runner (``(args, repeats) ->
# measurements``); ``--modes`` offers every key. A new mode (e.g. a live recogniser's latency) adds
# its runner here.
SINGLE_NETWORK_MODES = ("train", "eval")
OTHER_MODES: dict[str, Callable[[argparse.Namespace, int], list[Measurement]]] = {"ensemble": _ensemble_mode}


def _torch_version() -> str | None:
    """torch's version where it is installed, without importing it."""
    from importlib import metadata

    try:
        return metadata.version("torch")
    except metadata.PackageNotFoundError:
        return None


def main_against_torch(args: argparse.Namespace, parser: argparse.ArgumentParser, cases: list[Case],
                       repeats: int) -> int:
    """``--against torch``: the side-by-side comparison (:mod:`experiments.side_by_side`)."""
    from experiments import side_by_side

    version = _torch_version()
    if version is None:
        parser.error("--against torch needs PyTorch: pip install -e '.[torch]' (a CPU wheel)")
    if args.modes is not None or args.batch_sizes is not None:
        parser.error("--against torch measures train b16, eval b1 and eval b16 itself; --modes and --batch-sizes "
                     "are for the single-process benchmark")
    if not args.cases and args.quick:
        cases = [case for case in cases if case.name in side_by_side.QUICK_CASES]
    results, facts = side_by_side.compare(cases, side_by_side.MODES, repeats=repeats, threads=args.threads,
                                          retries=args.busy_retries, threshold=args.idle_threshold,
                                          min_sample_s=args.min_sample_s,
                                          progress=lambda line: print(line, flush=True))
    env = {**environment(), "torch": version}
    json_path, md_path = side_by_side.write_report(results, facts, env, args.out)
    print(f"wrote {json_path} and {md_path}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m experiments.benchmark", description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true",
                        help="batch 16 only, 3 timed repeats (about a minute on 2 cores); with --against torch: "
                             "body and ntu, 3 samples")
    parser.add_argument("--batch-sizes", type=int, nargs="+", default=None,
                        help="batch sizes for eval and train (default: eval 1 16 64, train 16 64; --quick: 16)")
    parser.add_argument("--repeats", type=int, default=None,
                        help="timed calls per measurement (default 10, --quick 3); with --against torch: samples "
                             "per variant (default 5, --quick 3)")
    parser.add_argument("--modes", nargs="+", default=None, choices=[*SINGLE_NETWORK_MODES, *OTHER_MODES],
                        help=f"default: {' '.join([*SINGLE_NETWORK_MODES, *OTHER_MODES])}")
    parser.add_argument("--cases", nargs="*", default=None,
                        help=f"subset of cases by name (default all: {', '.join(c.name for c in DEFAULT_CASES)})")
    parser.add_argument("--out", type=Path, default=Path("results/benchmark"))
    parser.add_argument("--ensemble-devices", type=int, default=min(len(realtime.MEMBERS), os.cpu_count() or 1),
                        help="CPU devices the ensemble's child process asks XLA for (default: one per core, at "
                             "most one per network, as jaxshift.realtime advises)")
    parser.add_argument("--ensemble-child", type=Path, default=None, help=argparse.SUPPRESS)
    comparison = parser.add_argument_group("side by side with PyTorch (--against torch)")
    comparison.add_argument("--against", choices=["torch"], default=None,
                            help="measure the PyTorch Shift-GCN in the same run, interleaved, and report the ratios")
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    comparison.add_argument("--threads", type=int, default=cpus,
                            help=f"CPUs (and threads) each worker gets, the same for both (default: all {cpus})")
    comparison.add_argument("--busy-retries", type=int, default=3,
                            help="times a sample taken while the machine was busy is taken again (default 3)")
    comparison.add_argument("--idle-threshold", type=float, default=0.05,
                            help="share of the machine's CPU time other processes and steal may use in an idle "
                                 "sample (default 0.05)")
    comparison.add_argument("--min-sample-s", type=float, default=0.3,
                            help="least wall time of one sample: short calls are repeated within it (default 0.3)")
    args = parser.parse_args(argv)
    default_repeats = (3 if args.quick else 5) if args.against else (3 if args.quick else 10)
    repeats = args.repeats if args.repeats is not None else default_repeats
    if repeats < 1 or (args.batch_sizes and min(args.batch_sizes) < 1) or args.ensemble_devices < 1:
        parser.error("--repeats, --batch-sizes and --ensemble-devices must be >= 1")
    if args.busy_retries < 0 or not 0 <= args.idle_threshold < 1 or args.min_sample_s < 0:
        parser.error("--busy-retries must be >= 0, --idle-threshold in [0, 1), --min-sample-s >= 0")
    known = {case.name: case for case in DEFAULT_CASES}
    if args.cases:
        unknown = [name for name in args.cases if name not in known]
        if unknown:
            parser.error(f"unknown case(s) {unknown}; known: {', '.join(known)}")
        cases = [known[name] for name in args.cases]
    else:
        cases = list(DEFAULT_CASES)
    if args.against == "torch":
        return main_against_torch(args, parser, cases, repeats)
    modes = args.modes if args.modes is not None else [*SINGLE_NETWORK_MODES, *OTHER_MODES]
    if args.batch_sizes:
        eval_batches = train_batches = list(args.batch_sizes)
    elif args.quick:
        eval_batches = train_batches = [16]
    else:
        eval_batches, train_batches = [1, 16, 64], [16, 64]

    if args.ensemble_child is not None:
        # Measured as a live-decision process runs: its batch-1 programs have no large buffers to
        # keep, so no kept freed memory (and its slower compiles); huge-page advice is inherited.
        return main_ensemble_child(args, repeats)
    # The configuration docs/performance.md measured (__main__ asks for huge pages; the JAXSHIFT_*
    # variables can turn either off); the report records what took effect.
    from experiments import cli

    tuned = tuning.configure(**cli.requested_tuning(os.environ, keep_freed_memory=True))  # before JAX starts
    peaks = [matmul_peak_gflops()]
    print(f"matmul peak {peaks[0]:.1f} GFLOP/s (2048^3 float32), load {_load()}", flush=True)
    measurements: list[Measurement] = []
    for case in cases:
        if "train" in modes:
            for batch_size in train_batches:
                measurements.append(measure_train(case, batch_size, repeats))
                _print(measurements[-1], peaks[0])
        if "eval" in modes:
            for batch_size in eval_batches:
                measurements.append(measure_eval(case, batch_size, repeats))
                _print(measurements[-1], peaks[0])
    for mode, runner in OTHER_MODES.items():
        if mode in modes:
            for measurement in runner(args, repeats):
                measurements.append(measurement)
                _print(measurements[-1], peaks[0])
    peaks.append(matmul_peak_gflops())
    print(f"matmul peak {peaks[1]:.1f} GFLOP/s at the end, load {_load()}", flush=True)
    env = {**environment(), "host_memory": tuned.host_memory, "tuning": tuned.as_dict()}
    json_path, md_path = write_report(measurements, peaks, env, args.out)
    print(f"wrote {json_path} and {md_path}")
    return 0


if __name__ == "__main__":
    from experiments import cli

    sys.exit(cli.run(main, huge_pages=True))
