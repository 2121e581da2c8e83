"""Where the time of one Shift-GCN call goes on CPU: XLA's ops grouped by kind, from a profiler trace.

    python -m experiments.profile_ops --case ntu --mode train --batch-size 16
    python -m experiments.profile_ops --case hand --mode eval --batch-size 1 --calls 50 --out results/profile

Builds the same jitted call as :mod:`experiments.benchmark` (the trainer's SGD step, or the eval
forward), runs it under :func:`jax.profiler.trace` and sums, per call, the time of every op XLA ran,
grouped by what the op does:

* ``matmul``: the 1x1 convolutions, gcn linear maps and classifier (rank-2 dots, whether XLA's matmul
  library or its own kernel runs them); ``matmul (batched)``: the temporal shift's per-channel
  interpolation matmuls and their gradients (dots with a batch dimension);
* ``reduction``: batch-norm statistics, bias and shift-position gradients, pooling;
* ``gather``: the spatial shift and the temporal shift's joint pass; ``pad``; ``elementwise``: every
  other fused loop (batch norm, ReLU, residual adds, their gradients).

The report also gives the op time of the counted model FLOPs' matmuls alone: the fraction of the
2048^3 matmul peak (measured in the same process) that the call would reach if nothing but those
matmuls took time, which bounds what reorganising the rest could achieve (docs/performance.md).

Op times are the profiler's per-op spans on the thread that ran each op (an op split across threads
counts once, at its wall duration). XLA runs independent ops side by side on both cores, so the sum
can exceed the call's wall time; shares are of the sum. Writes ``profile.json`` and ``profile.md`` to ``--out``.

``--ablate`` also times the same call with parts of the network replaced by identities: batch norm,
the temporal shift, the spatial shift, and all three (what is left is the 1x1 convolutions, ReLUs,
residual adds, pooling, loss and SGD); and with the temporal shift's joint pass left out (xpos taken
as 0, as the 2-tap PyTorch shift does), which shows what the exact 4-tap shift costs over it. The
variants compute wrong results; their times bound what removing a part, or making it free, could
save, and the fraction of the peak the call would then reach with the full model's FLOPs. The calls are interleaved round by round, so that a drifting host
affects every variant alike.
"""

from __future__ import annotations

import argparse
import contextlib
import gzip
import json
import os
import re
import sys
import tempfile
import time
from collections import defaultdict
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Callable, Iterator, Sequence

import jax
import jax.numpy as jnp

from experiments.benchmark import (
    DEFAULT_CASES,
    TRAIN_FLOP_FACTOR,
    Case,
    environment,
    eval_call,
    forward_macs,
    matmul_peak_gflops,
    train_call,
)
from jaxshift import nn, scoring, shift, steps, tuning

KINDS: tuple[str, ...] = ("matmul", "matmul (batched)", "reduction", "gather", "pad", "elementwise", "other")


@dataclass(frozen=True)
class HloOp:
    """One instruction of the compiled module's entry computation: what the profiler names it by."""

    name: str
    shape: str
    kind: str
    source: str  # the JAX operation it came from (XLA's op_name metadata), or ""


_INSTRUCTION = re.compile(r"^\s*(?:ROOT\s+)?%?([\w.\-]+)\s*=\s*(\S+)\s+([\w\-]+)\((.*)$")
_COMPUTATION = re.compile(r"^(?:ENTRY\s+)?%?([\w.\-]+)\s.*\{\s*$")


Instruction = tuple[str, str, str, str]  # (name, shape, opcode, rest of the line)


def _computations(hlo_text: str) -> dict[str, list[Instruction]]:
    """computation name -> its instructions; the entry computation is keyed ``ENTRY``."""
    computations: dict[str, list[Instruction]] = {}
    current: list[Instruction] | None = None
    for line in hlo_text.splitlines():
        if current is None:
            header = _COMPUTATION.match(line)
            if header and not line.startswith("HloModule"):
                current = computations.setdefault("ENTRY" if line.startswith("ENTRY") else header.group(1), [])
            continue
        if line.strip() == "}":
            current = None
            continue
        instruction = _INSTRUCTION.match(line)
        if instruction:
            current.append(instruction.groups())
    return computations


def _rank(shape: str) -> int:
    dims = re.match(r"\w+\[([\d,]*)\]", shape)
    return len([d for d in dims.group(1).split(",") if d]) if dims else 0


def _dot_kind(output_shape: str) -> str:
    # Rank-2 dots are the (D, C) @ (C, N) convolutions; the frame pass is a per-channel batched dot (rank 3).
    return "matmul" if _rank(output_shape) <= 2 else "matmul (batched)"


def classify(hlo_text: str) -> dict[str, HloOp]:
    """Every entry-computation instruction of a compiled module's ``as_text()``, with its kind (:data:`KINDS`)."""
    computations = _computations(hlo_text)
    if "ENTRY" not in computations:
        raise ValueError("compiled HLO text has no ENTRY computation")
    ops: dict[str, HloOp] = {}
    for name, shape, opcode, rest in computations["ENTRY"]:
        called = re.search(r"calls=%?([\w.\-]+)", rest)
        body = computations.get(called.group(1), []) if called else []
        opcodes = {opcode} | {op for _, _, op, _ in body}
        if opcodes & {"dot", "convolution"}:
            dot_shape = next((dot for _, dot, op, _ in body if op == "dot"), shape)
            kind = _dot_kind(dot_shape)
        elif "reduce" in opcodes:
            kind = "reduction"
        elif "gather" in opcodes:
            kind = "gather"
        elif "pad" in opcodes:
            kind = "pad"
        elif opcode in ("fusion", "copy", "transpose", "broadcast", "select", "add", "multiply", "maximum", "subtract"):
            kind = "elementwise"
        else:
            kind = "other"
        source = re.search(r'op_name="([^"]*)"', rest)
        ops[name] = HloOp(name, shape, kind, source.group(1) if source else "")
    return ops


def _trace_spans(trace_dir: Path) -> dict[str, float]:
    """Microseconds per op name over the whole trace (complete events of the perfetto trace)."""
    files = sorted(trace_dir.rglob("*perfetto_trace.json.gz"))
    if not files:
        raise RuntimeError(f"jax.profiler wrote no perfetto trace under {trace_dir}")
    with gzip.open(files[-1], "rt") as handle:
        trace = json.load(handle)
    events = trace["traceEvents"] if isinstance(trace, dict) else trace
    spans: dict[str, float] = defaultdict(float)
    for event in events:
        if event.get("ph") == "X":
            spans[event["name"]] += float(event.get("dur", 0.0))
    return spans


def profile_call(call: Callable[[], object], hlo_text: str, calls: int) -> tuple[dict[str, dict], list[dict]]:
    """(per-kind totals, per-op rows) in ms per call for ``calls`` traced calls of ``call`` (already compiled)."""
    ops = classify(hlo_text)
    with tempfile.TemporaryDirectory() as folder:
        with jax.profiler.trace(folder, create_perfetto_trace=True):
            for _ in range(calls):
                jax.block_until_ready(call())
        spans = _trace_spans(Path(folder))
    matched = {name: spans[name] for name in ops if name in spans}
    if not matched:
        raise RuntimeError("the profiler trace names none of the compiled module's ops; this jax/jaxlib "
                           "does not record XLA CPU ops, so no breakdown can be made")
    kinds = {kind: {"ms_per_call": 0.0, "ops": 0} for kind in KINDS}
    rows = []
    for name, micros in matched.items():
        op = ops[name]
        ms = micros / 1000.0 / calls
        kinds[op.kind]["ms_per_call"] += ms
        kinds[op.kind]["ops"] += 1
        rows.append({"op": name, "kind": op.kind, "shape": op.shape, "source": op.source, "ms_per_call": ms})
    rows.sort(key=lambda row: -row["ms_per_call"])
    return kinds, rows


# ---------------------------------------------------------------------------------------------
# Ablation: the call with parts of the network replaced by identities
# ---------------------------------------------------------------------------------------------

def _identity_batch_norm(x, params, state, layout, *, train):
    return x, state


def _identity_temporal_shift(x, xpos, ypos, *, stride=1, gradient="reference"):
    return x[..., ::stride]  # keeps the shapes: the strided shift halves the frames


def _identity_planned_shift(x, plan):
    frames_in, frames_out = plan.frame_matrix.shape[1:]
    return x[..., ::frames_in // frames_out]


def _identity_spatial_shift(x, perm):
    return x


# The frame pass alone: the temporal shift with xpos taken as 0, which is what the 2-tap PyTorch shift
# of experiments.torch_shiftgcn computes. Built from shift's own passes so that it costs what they cost.
def _frames_only_fwd(x, xpos, ypos, stride, gradient):
    matrix, difference = shift._frame_matrices(shift._effective_ypos(ypos, stride), x.shape[3], stride, x.dtype)
    return shift._frame_shift(x, matrix), (x, matrix, difference, xpos, ypos)


@partial(jax.custom_vjp, nondiff_argnums=(3, 4))
def _frames_only(x, xpos, ypos, stride: int, gradient: str):
    return _frames_only_fwd(x, xpos, ypos, stride, gradient)[0]


def _frames_only_bwd(stride, gradient, saved, grad):
    x, matrix, difference, xpos, ypos = saved
    grad_x, raw_y = shift._frame_shift_backward(grad, x, matrix, difference)
    return grad_x, jnp.zeros_like(xpos), shift._ypos_gradient(raw_y, x.shape[2], ypos, gradient)


_frames_only.defvjp(_frames_only_fwd, _frames_only_bwd)


def _frames_only_temporal_shift(x, xpos, ypos, *, stride=1, gradient="reference"):
    return _frames_only(x, xpos, ypos, stride, gradient)


def _frames_only_planned_shift(x, plan):
    return shift._frame_shift(x, plan.frame_matrix)


# part -> the module attributes the model calls for it, and their stand-ins: the training step's
# shifts and the eval forward's planned ones (the plans are still built, outside the timed call).
ABLATED_PARTS: dict[str, tuple[tuple[object, str, Callable], ...]] = {
    "batch norm": ((nn, "batch_norm", _identity_batch_norm),),
    "temporal shift": ((shift, "temporal_shift", _identity_temporal_shift),
                       (shift, "apply_temporal_plan", _identity_planned_shift)),
    "spatial shift": ((shift, "spatial_shift", _identity_spatial_shift),),
    # Not an identity: the temporal shift without its joint pass (exact where xpos is 0).
    "joint pass": ((shift, "temporal_shift", _frames_only_temporal_shift),
                   (shift, "apply_temporal_plan", _frames_only_planned_shift)),
}
ABLATION_VARIANTS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("full model", ()),
    ("without batch norm", ("batch norm",)),
    ("without temporal shift", ("temporal shift",)),
    ("without the temporal shift's joint pass", ("joint pass",)),
    ("without spatial shift", ("spatial shift",)),
    ("1x1 convolutions only", ("batch norm", "temporal shift", "spatial shift")),
)


@contextlib.contextmanager
def replaced(parts: Sequence[str]) -> Iterator[None]:
    """Within the block, the model runs with ``parts`` (keys of :data:`ABLATED_PARTS`) replaced by
    identities; a call must be traced (called once) inside it. The memoised step builders (training's,
    scoring's) are cleared on entry and exit, so that no step traced with stand-ins outlives the block."""
    unknown = [part for part in parts if part not in ABLATED_PARTS]
    if unknown:
        raise ValueError(f"unknown parts {unknown}; known: {', '.join(ABLATED_PARTS)}")
    swaps = [swap for part in parts for swap in ABLATED_PARTS[part]]
    originals = [(module, name, getattr(module, name)) for module, name, _ in swaps]
    try:
        for module, name, stand_in in swaps:
            setattr(module, name, stand_in)
        _clear_step_caches()
        yield
    finally:
        for module, name, original in originals:
            setattr(module, name, original)
        _clear_step_caches()


def _clear_step_caches() -> None:
    steps.make_train_step.cache_clear()
    scoring.softmax_step.cache_clear()


def ablate(case: Case, mode: str, batch_size: int, rounds: int) -> list[dict]:
    """Median and best ms per call of every :data:`ABLATION_VARIANTS` entry, interleaved over ``rounds``."""
    build = train_call if mode == "train" else eval_call
    calls: dict[str, Callable[[], object]] = {}
    for variant, parts in ABLATION_VARIANTS:
        with replaced(parts):
            call, _ = build(case, batch_size)
            jax.block_until_ready(call())  # trace and compile with the stand-ins in place
        jax.block_until_ready(call())
        calls[variant] = call
    times: dict[str, list[float]] = {variant: [] for variant in calls}
    for _ in range(rounds):
        for variant, call in calls.items():
            start = time.perf_counter()
            jax.block_until_ready(call())
            times[variant].append(1000.0 * (time.perf_counter() - start))
    return [{"variant": variant, "removed": list(parts), "ms_per_call": sorted(times[variant])[rounds // 2],
             "best_ms": min(times[variant])} for variant, parts in ABLATION_VARIANTS]


def add_ablation(report: dict, rows: list[dict], rounds: int) -> None:
    """Put :func:`ablate`'s rows into ``report``, each with the fraction of the report's peak it reaches."""
    for row in rows:
        row["fraction_of_peak"] = (report["model_gflop_per_call"] / (row["ms_per_call"] / 1000.0)
                                   / report["matmul_peak_gflops"])
    report["ablation"] = rows
    report["ablation_rounds"] = rounds


def write_report(report: dict, out: Path) -> tuple[Path, Path]:
    out.mkdir(parents=True, exist_ok=True)
    json_path = out / "profile.json"
    json_path.write_text(json.dumps(report, indent=2) + "\n")
    total = report["op_ms_per_call"]
    env = report["environment"]
    lines = [
        f"# Op-time profile: {report['case']} V={report['num_joints']} M={report['num_persons']} "
        f"T={report['frames']}, {report['mode']} batch {report['batch_size']}",
        "",
        f"commit `{env['git_commit']}`{' (dirty)' if env['git_dirty'] else ''}, jax {env['jax']}, "
        f"{env['cpu_count']} CPUs, {env['time_utc']}; {report['calls']} traced calls; wall "
        f"{report['wall_ms_per_call']:.1f} ms per call (untraced, median of {report['calls']}); op time "
        f"{total:.1f} ms per call; matmul peak {report['matmul_peak_gflops']:.0f} GFLOP/s (2048^3 f32).",
        "",
        "| kind | ops | ms per call | share of op time |",
        "|---|---|---|---|",
    ]
    for kind, entry in report["kinds"].items():
        if entry["ops"]:
            lines.append(f"| {kind} | {entry['ops']} | {entry['ms_per_call']:.2f} | "
                         f"{100 * entry['ms_per_call'] / total:.1f} % |")
    bound = report["matmul_only_bound"]
    lines += [
        "",
        f"Counted model FLOPs: {report['model_gflop_per_call']:.2f} GFLOP per call. At the wall time that is "
        f"{report['achieved_gflops']:.1f} GFLOP/s ({100 * report['achieved_fraction_of_peak']:.1f} % of the peak). "
        f"The rank-2 matmuls alone take {bound['matmul_ms_per_call']:.1f} ms: if nothing else took time the call "
        f"would reach {bound['gflops']:.1f} GFLOP/s, {100 * bound['fraction_of_peak']:.1f} % of the peak.",
        "",
        "Largest ops:",
        "",
        "| op | kind | shape | from | ms per call |",
        "|---|---|---|---|---|",
    ]
    for row in report["top_ops"]:
        lines.append(f"| {row['op']} | {row['kind']} | `{row['shape']}` | {row['source']} | {row['ms_per_call']:.2f} |")
    if "ablation" in report:
        full = report["ablation"][0]["ms_per_call"]
        lines += [
            "",
            f"Ablation ({report['ablation_rounds']} interleaved rounds): the same call with parts replaced by "
            "identities. The variants compute wrong results; each row bounds what removing the part, or making "
            "it free, could save. The fraction of the peak uses the full model's FLOPs.",
            "",
            "| variant | ms per call (median) | best | saved against the full model | fraction of the peak |",
            "|---|---|---|---|---|",
        ]
        for row in report["ablation"]:
            saved = round(full - row["ms_per_call"], 1) + 0.0  # + 0.0: no "-0.0"
            lines.append(f"| {row['variant']} | {row['ms_per_call']:.1f} | {row['best_ms']:.1f} | "
                         f"{saved:.1f} ms | {100 * row['fraction_of_peak']:.1f} % |")
    md_path = out / "profile.md"
    md_path.write_text("\n".join(lines) + "\n")
    return json_path, md_path


def _case(name: str, frames: int | None) -> Case:
    known = {case.name: case for case in DEFAULT_CASES}
    if name not in known:
        raise ValueError(f"unknown case {name!r}; known: {', '.join(known)}")
    case = known[name]
    if frames is None:
        return case
    if frames <= 0 or frames % 4:
        raise ValueError(f"--frames must be a positive multiple of 4 (Shift-GCN halves T twice), got {frames}")
    return Case(case.name, case.num_joints, case.num_persons, frames, case.num_classes)


def run(case: Case, mode: str, batch_size: int, calls: int, top: int) -> dict:
    """Build, compile, time and trace one call; the report :func:`write_report` writes."""
    call, lower = (train_call if mode == "train" else eval_call)(case, batch_size)
    jax.block_until_ready(call())  # compile
    jax.block_until_ready(call())  # warm
    hlo_text = lower().compile().as_text()
    walls = []
    for _ in range(calls):
        start = time.perf_counter()
        jax.block_until_ready(call())
        walls.append(time.perf_counter() - start)
    wall_ms = 1000.0 * sorted(walls)[len(walls) // 2]
    kinds, rows = profile_call(call, hlo_text, calls)
    peak = matmul_peak_gflops()
    gflop = 2e-9 * forward_macs(case) * batch_size * (TRAIN_FLOP_FACTOR if mode == "train" else 1.0)
    op_ms = sum(entry["ms_per_call"] for entry in kinds.values())
    matmul_ms = kinds["matmul"]["ms_per_call"]
    bound_gflops = gflop / (matmul_ms / 1000.0) if matmul_ms > 0 else float("nan")
    return {
        "case": case.name, "num_joints": case.num_joints, "num_persons": case.num_persons, "frames": case.frames,
        "mode": mode, "batch_size": batch_size, "calls": calls, "wall_ms_per_call": wall_ms,
        "op_ms_per_call": op_ms, "kinds": kinds, "matmul_peak_gflops": peak, "model_gflop_per_call": gflop,
        "achieved_gflops": gflop / (wall_ms / 1000.0), "achieved_fraction_of_peak": gflop / (wall_ms / 1000.0) / peak,
        "matmul_only_bound": {"matmul_ms_per_call": matmul_ms, "gflops": bound_gflops,
                              "fraction_of_peak": bound_gflops / peak},
        "top_ops": rows[:top], "environment": environment(),
    }


def main(argv: Sequence[str] | None = None) -> int:
    from experiments import cli

    # The benchmark's configuration, so that the two agree.
    tuned = tuning.configure(**cli.requested_tuning(os.environ, keep_freed_memory=True))
    parser = argparse.ArgumentParser(prog="python -m experiments.profile_ops", description=__doc__.splitlines()[0])
    parser.add_argument("--case", default="ntu", help=f"one of {', '.join(c.name for c in DEFAULT_CASES)} (default ntu)")
    parser.add_argument("--mode", choices=["train", "eval"], default="train")
    parser.add_argument("--batch-size", type=int, default=16)
    parser.add_argument("--frames", type=int, default=None, help="override the case's T (a multiple of 4)")
    parser.add_argument("--calls", type=int, default=3, help="traced (and timed) calls (default 3)")
    parser.add_argument("--top", type=int, default=25, help="largest ops listed (default 25)")
    parser.add_argument("--ablate", action="store_true",
                        help="also time the call without batch norm, the temporal shift, the spatial shift, and all three")
    parser.add_argument("--rounds", type=int, default=6, help="interleaved rounds of the ablation (default 6)")
    parser.add_argument("--out", type=Path, default=Path("results/profile"))
    args = parser.parse_args(argv)
    if args.batch_size < 1 or args.calls < 1 or args.top < 0 or args.rounds < 1:
        parser.error("--batch-size, --calls and --rounds must be >= 1, --top >= 0")
    try:
        case = _case(args.case, args.frames)
    except ValueError as error:
        parser.error(str(error))
    report = run(case, args.mode, args.batch_size, args.calls, args.top)
    report["environment"]["host_memory"] = tuned.host_memory
    report["environment"]["tuning"] = tuned.as_dict()
    for kind, entry in report["kinds"].items():
        if entry["ops"]:
            print(f"{kind:>17}: {entry['ms_per_call']:9.2f} ms per call over {entry['ops']:4d} ops "
                  f"({100 * entry['ms_per_call'] / report['op_ms_per_call']:.1f} %)")
    bound = report["matmul_only_bound"]
    print(f"wall {report['wall_ms_per_call']:.1f} ms, op time {report['op_ms_per_call']:.1f} ms per call; "
          f"{100 * report['achieved_fraction_of_peak']:.1f} % of the {report['matmul_peak_gflops']:.0f} GFLOP/s "
          f"peak; matmuls alone would allow {100 * bound['fraction_of_peak']:.1f} %")
    if args.ablate:
        add_ablation(report, ablate(case, args.mode, args.batch_size, args.rounds), args.rounds)
        for row in report["ablation"]:
            print(f"{row['variant']:>23}: {row['ms_per_call']:8.1f} ms per call (best {row['best_ms']:.1f}), "
                  f"{100 * row['fraction_of_peak']:.1f} % of the peak with the full model's FLOPs")
    json_path, md_path = write_report(report, args.out)
    print(f"wrote {json_path} and {md_path}")
    return 0


if __name__ == "__main__":
    from experiments import cli

    sys.exit(cli.run(main, huge_pages=True))
