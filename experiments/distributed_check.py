"""Multi-process data parallelism, checked: N processes follow the one-process loss trajectory.

    python -m experiments.distributed_check                        # a tiny synthetic run, 2 processes
    python -m experiments.distributed_check CONFIG.yaml --processes 4 --set epochs=1

Trains the same config (the same global batch) three times on this machine: in one process on one
CPU device; in one process on a mesh of ``--processes`` CPU devices (leave it out with
``--no-mesh``); and as ``--processes`` OS processes joined by ``jax.distributed`` over localhost (one
CPU device each, gloo collectives), each feeding its share of every global batch, exactly as N
hosts would run it (docs/training.md "Several devices and hosts"). Prints the train loss of every
step of the runs and the largest relative differences, and checks that every process saw the same
validation metrics and that only process 0 wrote its run folder (exit status 1 otherwise). Without
CONFIG it writes a small class-dependent motion dataset (hand layout, V=12, T=8) and fine-tunes
l10 + fc of a fresh init on it (:func:`write_demo`).

Each process of a run is this module with ``--worker``: it trains with
:func:`jaxshift.train.fit` from the same ``cli_config`` as ``experiments.pretrain`` and prints one
JSON line (its process index, step losses, per-epoch validation metrics, best epoch).
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

REPO = Path(__file__).resolve().parents[1]


class WorkerFailed(RuntimeError):
    """A training process exited with an error (the message holds its stderr tail)."""


def free_port() -> int:
    """A TCP port nobody listens on now (for the coordinator)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind(("localhost", 0))
        return probe.getsockname()[1]


def distributed_overrides(*, port: int, processes: int, process_id: int, host: str = "localhost") -> list[str]:
    """The ``--set`` overrides that make process ``process_id`` of ``processes`` join the job."""
    return ["parallel.distributed=true", f"parallel.coordinator_address={host}:{port}",
            f"parallel.num_processes={processes}", f"parallel.process_id={process_id}"]


def _worker_env(devices_per_process: int) -> dict[str, str]:
    flags = [flag for flag in os.environ.get("XLA_FLAGS", "").split()
             if not flag.startswith("--xla_force_host_platform_device_count")]
    flags.append(f"--xla_force_host_platform_device_count={devices_per_process}")
    path = os.pathsep.join([str(REPO)] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p])
    return {**os.environ, "JAX_PLATFORMS": "cpu", "XLA_FLAGS": " ".join(flags), "PYTHONPATH": path}


@dataclass(frozen=True)
class Run:
    """One training run's processes, each one's report (the --worker JSON line) in process order."""

    reports: list[dict]
    wall_s: float

    @property
    def step_losses(self) -> list[float]:
        return self.reports[0]["step_losses"]


def launch(config: str | Path, run_dirs: Sequence[Path], overrides: Sequence[str] = (), *,
           devices_per_process: int = 1, timeout: float = 600.0) -> Run:
    """Train ``config`` as ``len(run_dirs)`` processes on this machine, process I writing (if it is
    process 0) to ``run_dirs[I]``; one process is a plain run, several join a ``jax.distributed`` job
    on a free localhost port. WorkerFailed with the failing process's stderr tail."""
    processes = len(run_dirs)
    port = free_port()
    started = time.perf_counter()
    children, logs = [], []
    for process_id, run_dir in enumerate(run_dirs):
        command = [sys.executable, "-m", "experiments.distributed_check", "--worker", str(config),
                   "--run-dir", str(run_dir)]
        extra = list(overrides)
        if processes > 1:
            extra += distributed_overrides(port=port, processes=processes, process_id=process_id)
        for override in extra:
            command += ["--set", override]
        logs.append((tempfile.TemporaryFile("w+"), tempfile.TemporaryFile("w+")))
        children.append(subprocess.Popen(command, cwd=REPO, env=_worker_env(devices_per_process), text=True,
                                         stdout=logs[-1][0], stderr=logs[-1][1]))
    try:
        # A process that fails leaves the others waiting for it in a collective: stop them at once.
        while any(child.poll() is None for child in children):
            if any(child.returncode not in (None, 0) for child in children):
                break
            if time.perf_counter() - started > timeout:
                raise WorkerFailed(f"{processes} process(es) still running after {timeout:.0f} s")
            time.sleep(0.1)
    finally:
        for child in children:
            if child.poll() is None:
                child.kill()
                child.wait()
    wall = time.perf_counter() - started
    outputs = []
    for stdout, stderr in logs:
        stdout.seek(0)
        stderr.seek(0)
        outputs.append((stdout.read(), stderr.read()))
        stdout.close()
        stderr.close()
    failed = [index for index, child in enumerate(children) if child.returncode != 0]
    # Name the first process that failed by itself, not one killed because it was left waiting.
    failed.sort(key=lambda index: children[index].returncode == -9)
    if failed:
        index = failed[0]
        raise WorkerFailed(f"process {index} of {processes} exited with {children[index].returncode}; "
                           f"its stderr ends:\n{outputs[index][1][-3000:]}")
    reports = [json.loads(stdout.strip().splitlines()[-1]) for stdout, _ in outputs]
    return Run(reports, wall)


def relative_differences(reference: Sequence[float], other: Sequence[float]) -> np.ndarray:
    reference, other = np.asarray(reference, np.float64), np.asarray(other, np.float64)
    return np.abs(other - reference) / np.maximum(np.abs(reference), 1e-12)


def trajectory_table(single: Sequence[float], mesh: Sequence[float] | None, multi: Sequence[float],
                     processes: int) -> str:
    """The Markdown table of the runs' losses per step (1 process on 1 device, 1 process on a mesh of
    ``processes`` devices when given, ``processes`` processes) with the relative differences."""
    head = ["step", "1 process, 1 device"] + ([f"1 process, {processes} devices"] if mesh is not None else [])
    head += [f"{processes} processes x 1 device", "rel. diff. vs 1 device"]
    head += [f"rel. diff. vs {processes}-device mesh"] if mesh is not None else []
    lines = ["| " + " | ".join(head) + " |", "|" + "---:|" * len(head)]
    to_one = relative_differences(single, multi)
    to_mesh = relative_differences(mesh, multi) if mesh is not None else None
    for step in range(len(single)):
        cells = [f"{step + 1}", f"{single[step]:.7f}"] + ([f"{mesh[step]:.7f}"] if mesh is not None else [])
        cells += [f"{multi[step]:.7f}", f"{to_one[step]:.1e}"] + ([f"{to_mesh[step]:.1e}"] if to_mesh is not None else [])
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def write_demo(root: Path) -> Path:
    """A tiny fine-tuning run: a dataset (hand layout, V=12, T=8, 3 classes of class-dependent motion,
    24 train + 8 val samples), a 'pre-trained' checkpoint (a fresh init) and a config fine-tuning its
    l10 + fc on it, batch 8, lr 0.01, 2 epochs (6 steps); returns the config's path."""
    import jax
    import yaml

    from jaxshift import checkpoint, model
    from jaxshift.dataset import DatasetInfo, make_sequence, write_dataset

    rng = np.random.default_rng(11)
    sequences, split = [], []
    for index in range(32):
        label = index % 3
        t = np.linspace(0, 1, 8)[:, None, None, None]
        joints = (rng.normal(scale=0.1, size=(1, 1, 12, 3)) + np.sin(2 * np.pi * (label + 1) * t) * 0.3
                  + rng.normal(scale=0.05, size=(8, 1, 12, 3)))
        sequences.append(make_sequence(f"seq{index:02d}", joints.astype(np.float32), label=label, subject=1 + index % 4))
        split.append("val" if index % 4 == 3 else "train")
    info = DatasetInfo(layout="hand", num_persons=1, class_names=("a0", "a1", "a2"))
    data = write_dataset(root / "demo.h5", sequences, info, splits={"subjects": split})
    model_config = model.ModelConfig(num_classes=3, num_joints=12)
    params, state = model.init(jax.random.key(2), model_config)
    pretrained = checkpoint.save(root / "demo_pretrained.ckpt", params=jax.tree.map(np.asarray, params),
                                 state=jax.tree.map(np.asarray, state),
                                 meta={"model_config": {"num_classes": 3, "num_joints": 12, "num_persons": 1,
                                                        "in_channels": 3, "shift_gradient": "reference"},
                                       "layout": "hand", "class_names": list(info.class_names)})
    config = {"data": {"path": str(data), "split": "subjects", "batch_size": 8, "val_batch_size": 8, "prefetch": 1},
              "epochs": 2, "seed": 3, "optim": {"lr": 0.01}, "progress": False,
              "transfer": {"checkpoint": str(pretrained), "learnable": ["l10", "fc"]}}
    path = root / "demo.yaml"
    path.write_text(yaml.safe_dump(config))
    return path


def compare(config: str | Path, root: Path, *, processes: int = 2, overrides: Sequence[str] = (),
            timeout: float = 600.0, mesh: bool = False) -> dict:
    """The runs of ``config`` under ``root`` (single/, with ``mesh`` also mesh/: one process on
    ``processes`` devices, and multi_0/, multi_1/, ...: one folder per process) and what they show."""
    single = launch(config, [root / "single"], overrides, timeout=timeout)
    meshed = launch(config, [root / "mesh"], overrides, devices_per_process=processes, timeout=timeout) if mesh else None
    multi = launch(config, [root / f"multi_{index}" for index in range(processes)], overrides, timeout=timeout)
    return {
        "single": single, "mesh": meshed, "multi": multi,
        "max_relative_difference": float(relative_differences(single.step_losses, multi.step_losses).max()),
        "max_relative_difference_to_mesh": (
            float(relative_differences(meshed.step_losses, multi.step_losses).max()) if meshed else None),
        "same_val_on_every_process": all(report["epoch_val"] == multi.reports[0]["epoch_val"] for report in multi.reports),
        "written_by": sorted(path.name for path in root.iterdir() if path.name.startswith("multi_") and any(path.iterdir())),
    }


def _worker(argv: Sequence[str]) -> int:
    cli = argparse.ArgumentParser(prog="experiments.distributed_check --worker")
    cli.add_argument("config")
    cli.add_argument("--run-dir", type=Path, required=True)
    cli.add_argument("--set", dest="overrides", action="append", default=[])
    args = cli.parse_args(argv)
    from jaxshift.train import fit
    from jaxshift.train_config import cli_config

    result = fit(cli_config(args.config, args.overrides), args.run_dir)
    import jax

    print(json.dumps({"process_index": jax.process_index(), "process_count": jax.process_count(),
                      "devices": len(jax.devices()), "step_losses": list(result.step_losses),
                      "epoch_val": list(result.epoch_val), "best_epoch": result.best_epoch,
                      "best_val_top1": result.best_val_top1}))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["--worker"]:
        return _worker(argv[1:])
    cli = argparse.ArgumentParser(description="N localhost processes (jax.distributed) against one process: "
                                              "the train loss of every step.")
    cli.add_argument("config", nargs="?", help="TrainConfig YAML (default: a tiny synthetic demo)")
    cli.add_argument("--processes", type=int, default=2)
    cli.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY.PATH=VALUE")
    cli.add_argument("--out", type=Path, default=None, help="keep the run folders here (default: a temporary folder)")
    cli.add_argument("--no-mesh", action="store_true",
                     help="leave out the run of one process on a mesh of --processes devices")
    args = cli.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="distributed_check_") as scratch:
        root = args.out or Path(scratch)
        root.mkdir(parents=True, exist_ok=True)
        config = args.config or write_demo(root)
        outcome = compare(config, root, processes=args.processes, overrides=args.overrides, mesh=not args.no_mesh)
    single, meshed, multi = outcome["single"], outcome["mesh"], outcome["multi"]
    print(trajectory_table(single.step_losses, meshed.step_losses if meshed else None, multi.step_losses,
                           args.processes))
    print(f"\nmax relative difference over {len(single.step_losses)} steps: "
          f"{outcome['max_relative_difference']:.1e} to 1 process on 1 device"
          + (f", {outcome['max_relative_difference_to_mesh']:.1e} to 1 process on {args.processes} devices"
             if meshed else ""))
    print(f"wall: {single.wall_s:.0f} s (1 process, 1 device)"
          + (f", {meshed.wall_s:.0f} s (1 process, {args.processes} devices)" if meshed else "")
          + f", {multi.wall_s:.0f} s ({args.processes} processes, mesh of {multi.reports[0]['devices']} devices)")
    print(f"validation metrics the same on every process: {outcome['same_val_on_every_process']}; "
          f"best epoch per process {[report['best_epoch'] for report in multi.reports]}; "
          f"run folders written: {outcome['written_by']} (only multi_0 expected)")
    ok = outcome["same_val_on_every_process"] and outcome["written_by"] == ["multi_0"]
    return 0 if ok else 1


if __name__ == "__main__":
    from experiments import cli as entry

    raise SystemExit(entry.run(main))
