"""jaxshift and the PyTorch Shift-GCN measured side by side: ``python -m experiments.benchmark --against torch``.

Two worker processes, one per side (this module run as ``--worker jax`` / ``--worker torch``), each
pinned to the same ``threads`` CPUs (XLA sizes its thread pool by them; torch gets
``set_num_threads(threads)`` too) and each configuring host memory as the benchmark does. They
answer one JSON request per line. The parent drives them in turn, so only one side computes at a
time:

* for each layout and mode, the jax worker writes the benchmark's network (jaxshift's init, ypos
  spread over +-9 frames) as an original state_dict and the inputs to a temporary folder, and the
  torch worker loads the same file (:func:`experiments.torch_shiftgcn.from_state_dict`, strict) into
  a 2-tap and a 4-tap network;
* every layout gets a fresh pair of workers; every variant is compiled/warmed, then timed in rounds
  (each sample after one untimed call of its own), jaxshift, [jaxshift live,] torch 2-tap,
  torch 4-tap, jaxshift, ...; one sample is as many calls as fill ``min_sample_s`` (at least one);
* each sample is gated on the machine being otherwise idle: from ``/proc/stat`` and
  ``/proc/<pid>/stat``, the CPU time that processes other than the timed worker and this parent
  used during it (the waiting worker included: it should sleep) plus the hypervisor's steal must stay
  within ``IDLE_TICKS_ALLOWED`` clock ticks plus ``idle_threshold`` of the machine's CPU time. A busy
  sample is taken again up to ``retries`` times after a pause; if it stays busy the last one is kept
  and marked busy. Off Linux nothing can be read and samples are marked ``unknown``.

Train is the trainer's jitted step against :func:`experiments.torch_shiftgcn.train_step` (the
original's recipe: nesterov SGD with per-name weight decay, the reference position rule), both at
lr 0.01; eval is the jitted forward in both of the benchmark's forms (``jaxshift``: as scoring runs
it, ``jaxshift-live``: as the live recognisers compile it) against ``eval()`` under
``torch.inference_mode()``. The matmul peak (2048^3 float32) is measured by both workers before and
after the cases.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

# variant -> the benchmark's eval form (experiments.benchmark.EVAL_FORMS); train has one jax variant.
JAX_EVAL_VARIANTS = {"jaxshift": "scoring", "jaxshift-live": "live"}
TORCH_VARIANTS = {"torch-2tap": "2tap", "torch-4tap": "4tap"}
# (mode, batch) of the comparison.
MODES: tuple[tuple[str, int], ...] = (("train", 16), ("eval", 1), ("eval", 16))
QUICK_CASES = ("body", "ntu")
# Clock ticks of interference always allowed: /proc/stat and the per-process counters are sampled
# separately, so their difference carries a tick or two of error per CPU.
IDLE_TICKS_ALLOWED = 2
TRAIN_LR = 0.01


# ---------------------------------------------------------------------------------------------
# CPU accounting from /proc
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class MachineTicks:
    """Clock ticks of all CPUs since boot (``/proc/stat``'s ``cpu`` line): busy (user, nice, system,
    irq, softirq; guest time is inside user), steal, and the total with idle and iowait."""

    busy: int
    steal: int
    total: int


def machine_ticks(stat: Path = Path("/proc/stat")) -> MachineTicks | None:
    """The machine's tick counters, or None where ``stat`` is missing or has no steal column."""
    try:
        fields = stat.read_text().splitlines()[0].split()
    except (OSError, IndexError):
        return None
    if len(fields) < 9 or fields[0] != "cpu":
        return None
    user, nice, system, idle, iowait, irq, softirq, steal = (int(value) for value in fields[1:9])
    return MachineTicks(busy=user + nice + system + irq + softirq, steal=steal,
                        total=user + nice + system + idle + iowait + irq + softirq + steal)


def process_ticks(pid: int, proc: Path = Path("/proc")) -> int | None:
    """User + system clock ticks of process ``pid`` (all its threads), or None if it cannot be read."""
    try:
        text = (proc / str(pid) / "stat").read_text()
    except OSError:
        return None
    # The command name (field 2) is in parentheses and may hold spaces: count fields after it.
    fields = text[text.rindex(")") + 2:].split()
    return int(fields[11]) + int(fields[12])  # utime, stime: fields 14 and 15 of the full line


@dataclass(frozen=True)
class Snapshot:
    machine: MachineTicks
    processes: dict[int, int]  # pid -> ticks, for this parent and the workers


def snapshot(pids: Sequence[int], stat: Path = Path("/proc/stat"), proc: Path = Path("/proc")) -> Snapshot | None:
    machine = machine_ticks(stat)
    ticks = {pid: process_ticks(pid, proc) for pid in pids}
    if machine is None or any(value is None for value in ticks.values()):
        return None
    return Snapshot(machine, ticks)  # type: ignore[arg-type]


@dataclass(frozen=True)
class Interference:
    """What else the machine did during one sample, in clock ticks: ``others`` is the busy time of
    every process but the timed worker and this parent (the waiting worker included), ``steal`` the
    hypervisor's, ``capacity`` all CPUs' ticks; ``waiting_worker`` the part of ``others`` that the
    other worker used (it should sleep: a spinning thread pool would show here)."""

    others: int
    steal: int
    capacity: int
    waiting_worker: int = 0

    def idle(self, threshold: float) -> bool:
        return self.others + self.steal <= IDLE_TICKS_ALLOWED + threshold * self.capacity

    @property
    def percent(self) -> float:
        return 100.0 * (self.others + self.steal) / self.capacity if self.capacity > 0 else 0.0


def interference(before: Snapshot, after: Snapshot, ours: Sequence[int]) -> Interference:
    """The :class:`Interference` between two snapshots, ``ours`` being the pids not counted (timed worker, parent)."""
    used = {pid: after.processes[pid] - before.processes[pid] for pid in after.processes}
    own = sum(used[pid] for pid in ours)
    busy = after.machine.busy - before.machine.busy
    return Interference(others=max(0, busy - own), steal=after.machine.steal - before.machine.steal,
                        capacity=after.machine.total - before.machine.total,
                        waiting_worker=sum(ticks for pid, ticks in used.items() if pid not in ours))


@dataclass
class Sample:
    """One gated sample: ``calls`` calls in ``wall_s`` (worker's own clock), its CPU time, and the gate."""

    wall_s: float
    cpu_s: float
    calls: int
    attempts: int
    idle: bool | None  # None: not measurable here
    interference_percent: float | None
    waiting_worker_percent: float | None = None


def gated_sample(run: Callable[[], tuple[float, float, int]], read: Callable[[], Snapshot | None],
                 ours: Sequence[int], *, retries: int, threshold: float, pause_s: float = 0.5,
                 sleep: Callable[[float], None] = time.sleep) -> Sample:
    """Run ``run()`` -> (wall s, cpu s, calls) until a sample is idle or ``retries`` retries are spent;
    the last sample is returned with its gate (``idle`` False when it stayed busy)."""
    for attempt in range(retries + 1):
        before = read()
        wall, cpu, calls = run()
        after = read()
        if before is None or after is None:
            return Sample(wall, cpu, calls, attempt + 1, None, None)
        load = interference(before, after, ours)
        idle = load.idle(threshold)
        if idle or attempt == retries:
            waiting = 100.0 * load.waiting_worker / load.capacity if load.capacity > 0 else 0.0
            return Sample(wall, cpu, calls, attempt + 1, idle, load.percent, waiting)
        sleep(pause_s)
    raise AssertionError("unreachable")


# ---------------------------------------------------------------------------------------------
# Workers
# ---------------------------------------------------------------------------------------------

class JaxSide:
    """The jax worker's calls: the benchmark's own :func:`experiments.benchmark.train_call` / ``eval_call``."""

    def __init__(self, threads: int) -> None:
        self.calls: dict[str, Callable[[], object]] = {}

    def peak(self) -> float:
        from experiments.benchmark import matmul_peak_gflops

        return matmul_peak_gflops()

    def prepare(self, case, mode: str, batch: int, seed: int, folder: Path) -> None:
        from experiments import benchmark
        from jaxshift import state_dict

        config, params, state = benchmark.benchmark_network(case, seed)
        np.savez(folder / "state_dict.npz", **state_dict.to_original_state_dict(config, params, state))
        x, labels = benchmark.inputs(case, batch, seed)
        np.savez(folder / "inputs.npz", x=np.asarray(x), labels=np.asarray(labels))
        if mode == "train":
            self.calls = {"jaxshift": benchmark.train_call(case, batch, seed)[0]}
        else:
            self.calls = {variant: benchmark.eval_call(case, batch, seed, form=form)[0]
                          for variant, form in JAX_EVAL_VARIANTS.items()}

    def run(self, variant: str) -> None:
        import jax

        jax.block_until_ready(self.calls[variant]())


class TorchSide:
    """The torch worker's calls: :mod:`experiments.torch_shiftgcn` with the 2-tap and the 4-tap shift."""

    def __init__(self, threads: int) -> None:
        import torch

        torch.set_num_threads(threads)
        self.calls: dict[str, Callable[[], object]] = {}

    def peak(self, size: int = 2048, repeats: int = 5) -> float:
        import torch

        generator = torch.Generator().manual_seed(0)
        a, b = (torch.randn(size, size, generator=generator) for _ in range(2))
        torch.mm(a, b)
        times = []
        for _ in range(repeats):
            start = time.perf_counter()
            torch.mm(a, b)
            times.append(time.perf_counter() - start)
        return 2e-9 * size**3 / statistics.median(times)

    def prepare(self, case, mode: str, batch: int, seed: int, folder: Path) -> None:
        import torch

        from experiments import torch_shiftgcn as ts

        sd = dict(np.load(folder / "state_dict.npz"))
        inputs = np.load(folder / "inputs.npz")
        x = ts.to_original_input(inputs["x"])
        labels = torch.from_numpy(inputs["labels"].astype(np.int64))
        self.calls = {}
        for variant, kind in TORCH_VARIANTS.items():
            net = ts.from_state_dict(sd, temporal_shift=kind)
            if mode == "train":
                sgd = ts.make_sgd(net, lr=TRAIN_LR)
                self.calls[variant] = lambda net=net, sgd=sgd: ts.train_step(net, sgd, x, labels)
            else:
                net.eval()

                def forward(net=net):
                    with torch.inference_mode():
                        return net(x)

                self.calls[variant] = forward

    def run(self, variant: str) -> None:
        self.calls[variant]()


def worker_main(side: str, threads: int) -> int:
    """Serve requests from stdin, one JSON object per line, answering on the original stdout; anything
    the libraries print goes to stderr."""
    from experiments.benchmark import Case
    from jaxshift import tuning

    replies = os.fdopen(os.dup(1), "w", buffering=1)
    os.dup2(2, 1)
    from experiments import cli

    # Before JAX (or torch) allocates, as the benchmark runs.
    host_memory = tuning.configure(**cli.requested_tuning(os.environ, keep_freed_memory=True)).host_memory
    backend = JaxSide(threads) if side == "jax" else TorchSide(threads)
    for line in sys.stdin:
        request = json.loads(line)
        op = request["op"]
        try:
            if op == "hello":
                reply: dict = {"host_memory": host_memory, "pid": os.getpid(),
                               "cpus": sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None}
            elif op == "peak":
                reply = {"gflops": backend.peak()}
            elif op == "prepare":
                backend.prepare(Case(**request["case"]), request["mode"], request["batch"], request["seed"],
                                Path(request["folder"]))
                reply = {"variants": list(backend.calls)}
            elif op == "run":
                for _ in range(request.get("warmup", 0)):
                    backend.run(request["variant"])
                cpu_start, start = time.process_time(), time.perf_counter()
                for _ in range(request["calls"]):
                    backend.run(request["variant"])
                reply = {"wall_s": time.perf_counter() - start, "cpu_s": time.process_time() - cpu_start}
            elif op == "release":
                backend.calls = {}
                reply = {}
            elif op == "exit":
                return 0
            else:
                raise ValueError(f"unknown request {op!r}")
        except Exception as error:  # reported to the parent, which stops the run with it
            reply = {"error": f"{type(error).__name__}: {error}"}
        replies.write(json.dumps(reply) + "\n")
    return 0


def _worker_start(cpus: set[int], parent: int) -> None:
    """The worker's first step, before JAX or torch start their threads: its CPUs, and (Linux) a
    SIGTERM when the parent dies, so a killed benchmark leaves no worker computing on."""
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, cpus)
    if sys.platform.startswith("linux"):
        import ctypes
        import signal

        ctypes.CDLL(None).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    if os.getppid() != parent:  # the parent died before the signal was armed
        sys.exit(1)


class Worker:
    """A worker process and its request/reply pipe."""

    def __init__(self, side: str, threads: int, cpus: set[int]) -> None:
        self.side = side
        command = [sys.executable, "-m", "experiments.side_by_side", "--worker", side, "--threads", str(threads),
                   "--cpus", ",".join(str(cpu) for cpu in sorted(cpus)), "--parent", str(os.getpid())]
        self.process = subprocess.Popen(command, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        self.info = self.request(op="hello")

    @property
    def pid(self) -> int:
        return self.process.pid  # a huge-page restart is an exec: the pid stays

    def request(self, **message: object) -> dict:
        assert self.process.stdin is not None and self.process.stdout is not None
        self.process.stdin.write(json.dumps(message) + "\n")
        self.process.stdin.flush()
        line = self.process.stdout.readline()
        if not line:
            raise RuntimeError(f"the {self.side} worker exited (status {self.process.wait()}) during {message['op']}")
        reply = json.loads(line)
        if "error" in reply:
            raise RuntimeError(f"the {self.side} worker failed on {message['op']}: {reply['error']}")
        return reply

    def close(self) -> None:
        if self.process.poll() is None:
            try:
                self.request(op="exit")
            except (RuntimeError, BrokenPipeError, json.JSONDecodeError):
                pass
            self.process.wait(timeout=30)


@dataclass
class Comparison:
    """One layout and mode: every variant's gated samples and first-call time."""

    case: str
    num_joints: int
    num_persons: int
    frames: int
    mode: str
    batch_size: int
    compile_s: dict[str, float]
    samples: dict[str, list[Sample]] = field(default_factory=dict)
    worker_pids: dict[str, int] = field(default_factory=dict)

    @property
    def variants(self) -> tuple[str, ...]:
        return tuple(self.samples)

    @property
    def jax_variants(self) -> tuple[str, ...]:
        return tuple(variant for variant in self.samples if variant not in TORCH_VARIANTS)

    def samples_per_s(self, variant: str) -> float:
        """Median over the samples of batch * calls / wall time."""
        return statistics.median(self.batch_size * s.calls / s.wall_s for s in self.samples[variant])

    def ratio(self, variant: str, ours: str = "jaxshift") -> float:
        return self.samples_per_s(ours) / self.samples_per_s(variant)

    def round_ratios(self, variant: str, ours: str = "jaxshift") -> list[float]:
        """The ratio within each round: its two samples ran seconds apart, so a host that speeds up or
        slows down between rounds moves both alike and their spread shows how far the ratio holds."""
        return [(o.calls / o.wall_s) / (t.calls / t.wall_s) for o, t in zip(self.samples[ours], self.samples[variant])]

    def ratio_text(self, variant: str, ours: str = "jaxshift") -> str:
        rounds = self.round_ratios(variant, ours)
        return f"{self.ratio(variant, ours):.2f}x ({min(rounds):.2f}-{max(rounds):.2f})"

    def busy(self, variant: str) -> int:
        return sum(1 for s in self.samples[variant] if s.idle is False)


def _sample_calls(seconds_per_call: float, min_sample_s: float) -> int:
    return max(1, math.ceil(min_sample_s / max(seconds_per_call, 1e-6)))


def compare(cases: Sequence, modes: Sequence[tuple[str, int]], *, repeats: int, threads: int, retries: int,
            threshold: float, min_sample_s: float, seed: int = 0,
            progress: Callable[[str], None] = print) -> tuple[list[Comparison], dict]:
    """Measure every (case, mode) on both workers, interleaved and gated; returns the comparisons and
    the run's facts (matmul peaks, workers' host memory, threads)."""
    allowed = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else list(range(os.cpu_count() or 1))
    if not 1 <= threads <= len(allowed):
        raise ValueError(f"--threads must be between 1 and the {len(allowed)} CPUs this process may use, got {threads}")
    cpus = set(allowed[:threads])
    peaks: dict[str, list[float]] = {"jax": [], "torch": []}
    host_memory: dict[str, object] = {}
    results = []
    with tempfile.TemporaryDirectory() as folder:
        for index, case in enumerate(cases):
            # Fresh workers for every layout: a worker that has compiled and run the earlier layouts
            # was measured slower on the later ones than a fresh one (docs/performance.md).
            workers = _start_workers(threads, cpus)
            try:
                if index == 0:
                    host_memory = {side: worker.info["host_memory"] for side, worker in workers.items()}
                    for side in workers:
                        peaks[side].append(workers[side].request(op="peak")["gflops"])
                    progress(f"matmul peak (2048^3 float32, {threads} threads): jax {peaks['jax'][0]:.1f}, "
                             f"torch {peaks['torch'][0]:.1f} GFLOP/s")
                owner = {**{variant: workers["jax"] for variant in JAX_EVAL_VARIANTS},
                         **{variant: workers["torch"] for variant in TORCH_VARIANTS}}
                pids = [os.getpid(), *(worker.pid for worker in workers.values())]
                for mode, batch in modes:
                    results.append(_compare_one(case, mode, batch, owner, workers, pids, folder, repeats=repeats,
                                                retries=retries, threshold=threshold, min_sample_s=min_sample_s,
                                                seed=seed))
                    progress(comparison_line(results[-1]))
                if index == len(cases) - 1:
                    for side in workers:
                        peaks[side].append(workers[side].request(op="peak")["gflops"])
                    progress(f"matmul peak at the end: jax {peaks['jax'][-1]:.1f}, torch {peaks['torch'][-1]:.1f} GFLOP/s")
            finally:
                for worker in workers.values():
                    worker.close()
    facts = {"threads": threads, "cpus": sorted(cpus), "matmul_peak_gflops": peaks, "host_memory": host_memory,
             "workers": "fresh for every layout",
             "repeats": repeats, "retries": retries, "idle_threshold": threshold,
             "idle_ticks_allowed": IDLE_TICKS_ALLOWED, "min_sample_s": min_sample_s,
             "clock_ticks_per_s": os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else None}
    return results, facts


def _start_workers(threads: int, cpus: set[int]) -> dict[str, Worker]:
    """A jax and a torch worker on ``cpus``; a failed start closes the one already started."""
    workers: dict[str, Worker] = {}
    try:
        for side in ("jax", "torch"):
            workers[side] = Worker(side, threads, cpus)
    except BaseException:
        for worker in workers.values():
            worker.close()
        raise
    return workers


def _compare_one(case, mode: str, batch: int, owner: dict, workers: dict, pids: list[int], folder: str, *,
                 repeats: int, retries: int, threshold: float, min_sample_s: float, seed: int) -> Comparison:
    request = {"op": "prepare", "case": asdict(case), "mode": mode, "batch": batch, "seed": seed, "folder": folder}
    # The jax worker writes the weights and inputs the torch worker reads.
    variants = [*workers["jax"].request(**request)["variants"], *workers["torch"].request(**request)["variants"]]
    compile_s, calls = {}, {}
    for variant in variants:
        first = owner[variant].request(op="run", variant=variant, calls=1)["wall_s"]
        settled = owner[variant].request(op="run", variant=variant, calls=1)["wall_s"]
        compile_s[variant], calls[variant] = first, _sample_calls(settled, min_sample_s)
    result = Comparison(case.name, case.num_joints, case.num_persons, case.frames, mode, batch, compile_s,
                        {variant: [] for variant in variants}, {side: worker.pid for side, worker in workers.items()})
    read = lambda: snapshot(pids)  # noqa: E731
    for _ in range(repeats):
        for variant in variants:
            worker = owner[variant]

            def run(worker=worker, variant=variant) -> tuple[float, float, int]:
                # One untimed call first: the other side's sample ran in between, and the first call
                # after a pause pays for memory the allocator gave back (docs/performance.md).
                reply = worker.request(op="run", variant=variant, calls=calls[variant], warmup=1)
                return reply["wall_s"], reply["cpu_s"], calls[variant]

            result.samples[variant].append(gated_sample(run, read, [os.getpid(), worker.pid], retries=retries,
                                                        threshold=threshold))
    for worker in workers.values():
        worker.request(op="release")
    return result


# ---------------------------------------------------------------------------------------------
# Report
# ---------------------------------------------------------------------------------------------

def _gate_text(result: Comparison) -> str:
    samples = [s for variant in result.variants for s in result.samples[variant]]
    if any(s.idle is None for s in samples):
        return "unknown"
    busy = sum(1 for s in samples if s.idle is False)
    return f"busy {busy}/{len(samples)}" if busy else "idle"


def comparison_line(result: Comparison) -> str:
    rates = ", ".join(f"{variant} {result.samples_per_s(variant):.1f}/s" for variant in result.variants)
    ratios = "; ".join(f"{ours} = " + ", ".join(f"{result.ratio(variant, ours):.2f}x {variant}" for variant in TORCH_VARIANTS)
                       for ours in result.jax_variants)
    return (f"{result.case:>10} V={result.num_joints:<3} M={result.num_persons} T={result.frames:<3} "
            f"{result.mode:>5} b{result.batch_size:<3}: {rates}; {ratios} [{_gate_text(result)}]")


def write_report(results: Sequence[Comparison], facts: dict, env: dict, out: Path) -> tuple[Path, Path]:
    """``side_by_side.json`` (every sample) and ``side_by_side.md`` (the table) in ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for r in results:
        rows.append({
            "case": r.case, "num_joints": r.num_joints, "num_persons": r.num_persons, "frames": r.frames,
            "mode": r.mode, "batch_size": r.batch_size, "compile_s": r.compile_s,
            "samples_per_s": {variant: r.samples_per_s(variant) for variant in r.variants},
            "ratio": {f"{ours}/{variant}": r.ratio(variant, ours) for ours in r.jax_variants for variant in TORCH_VARIANTS},
            "round_ratios": {f"{ours}/{variant}": r.round_ratios(variant, ours)
                             for ours in r.jax_variants for variant in TORCH_VARIANTS},
            "busy_samples": {variant: r.busy(variant) for variant in r.variants},
            "worker_pids": r.worker_pids,
            "samples": {variant: [asdict(s) for s in r.samples[variant]] for variant in r.variants},
        })
    json_path = out / "side_by_side.json"
    json_path.write_text(json.dumps({"environment": env, **facts, "results": rows}, indent=2) + "\n")
    peaks = facts["matmul_peak_gflops"]
    lines = [
        "# jaxshift against PyTorch, side by side",
        "",
        f"commit `{env['git_commit']}`{' (dirty)' if env['git_dirty'] else ''}, jax {env['jax']}, torch "
        f"{env.get('torch', '?')}, {facts['threads']} threads each (CPUs {facts['cpus']}), {env['time_utc']}. "
        f"Matmul peak (2048^3 f32, before/after): jax {' / '.join(f'{p:.0f}' for p in peaks['jax'])}, torch "
        f"{' / '.join(f'{p:.0f}' for p in peaks['torch'])} GFLOP/s. Host memory: jax {facts['host_memory']['jax']}, "
        f"torch {facts['host_memory']['torch']}.",
        "",
        "The same weights and inputs on both sides; calls interleaved (jaxshift, [jaxshift live,] torch 2-tap, torch "
        f"4-tap, ...), {facts['repeats']} samples each, a sample at least {facts['min_sample_s']} s of calls. samples/s: "
        "the median over the samples; a ratio divides the medians, and in parentheses are the lowest and highest "
        "ratio within one round (the two samples next to each other in time). Eval runs jaxshift in two forms: as scoring a checkpoint runs it (weights as "
        "arguments) and as the live recognisers compile it (weights closed over as constants); train has one. A "
        "sample is busy when other processes (the waiting worker included) and steal used more than "
        f"{facts['idle_ticks_allowed']} ticks + {100 * facts['idle_threshold']:.0f} % of the machine's CPU time during "
        f"it; busy samples were retried up to {facts['retries']} times. gate: busy k/n counts the samples kept busy; "
        "max other %: the most any kept sample saw.",
        "",
        "| case | V | M | T | mode | batch | jaxshift /s | jaxshift live /s | torch 2-tap /s | torch 4-tap /s | "
        "jaxshift / 2-tap | jaxshift / 4-tap | live / 2-tap | live / 4-tap | gate | max other % |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        percents = [s.interference_percent for v in r.variants for s in r.samples[v] if s.interference_percent is not None]
        live = "jaxshift-live" in r.samples
        rates = [f"{r.samples_per_s('jaxshift'):.1f}", f"{r.samples_per_s('jaxshift-live'):.1f}" if live else "-",
                 *(f"{r.samples_per_s(v):.1f}" for v in TORCH_VARIANTS)]
        ratios = [r.ratio_text(v) for v in TORCH_VARIANTS]
        ratios += [r.ratio_text(v, "jaxshift-live") if live else "-" for v in TORCH_VARIANTS]
        lines.append(
            f"| {r.case} | {r.num_joints} | {r.num_persons} | {r.frames} | {r.mode} | {r.batch_size} | "
            + " | ".join(rates + ratios) + f" | {_gate_text(r)} | {f'{max(percents):.1f}' if percents else 'n/a'} |"
        )
    md_path = out / "side_by_side.md"
    md_path.write_text("\n".join(lines) + "\n")
    return json_path, md_path


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m experiments.side_by_side", description=argparse.SUPPRESS)
    parser.add_argument("--worker", choices=["jax", "torch"], required=True)
    parser.add_argument("--threads", type=int, required=True)
    parser.add_argument("--cpus", required=True, help="comma-separated CPU ids")
    parser.add_argument("--parent", type=int, required=True)
    args = parser.parse_args(argv)
    _worker_start({int(cpu) for cpu in args.cpus.split(",")}, args.parent)
    return worker_main(args.worker, args.threads)


if __name__ == "__main__":
    from experiments import cli

    sys.exit(cli.run(main, huge_pages=True))
