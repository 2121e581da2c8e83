"""Crash safety: durable atomic writes with the user's umask, stale temporaries, and a training run
that is really killed (SIGKILL) at seeded random points and resumed to bit-identical weights."""

from __future__ import annotations

import json
import os
import random
import signal
import stat
import subprocess
import sys
import time
from dataclasses import asdict
from pathlib import Path

import jax
import numpy as np
import pytest
from jax.experimental.compilation_cache import compilation_cache

from jaxshift import checkpoint, files, model
from jaxshift.config import build
from jaxshift.files import append_line, atomic_write, is_temporary, remove_stale_temporaries
from jaxshift.train import fit
from jaxshift.train_config import TrainConfig
from jaxshift.tree import flatten

# --- files: umask, durability, stale temporaries ------------------------------------------------


def _mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


@pytest.mark.parametrize("umask", [0o022, 0o077, 0o002])
def test_files_are_created_with_the_umask(tmp_path: Path, umask: int) -> None:
    config = model.ModelConfig(num_classes=2, num_joints=3)
    previous = os.umask(umask)
    try:
        with atomic_write(tmp_path / "report.json") as partial:
            partial.write_text("{}")
        checkpoint.save(tmp_path / "tiny.ckpt", params={"w": np.zeros(2, np.float32)}, state={},
                        meta={"model_config": asdict(config)})
        append_line(tmp_path / "log.jsonl", "{}")
    finally:
        os.umask(previous)
    for name in ("report.json", "tiny.ckpt", "log.jsonl"):
        assert _mode(tmp_path / name) == 0o666 & ~umask, name


def test_atomic_write_syncs_the_file_renames_then_syncs_the_folder(tmp_path: Path, monkeypatch) -> None:
    events: list[str] = []
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(descriptor: int) -> None:
        events.append("fsync folder" if stat.S_ISDIR(os.fstat(descriptor).st_mode) else "fsync file")
        real_fsync(descriptor)

    def replace(source, target) -> None:
        events.append("rename")
        real_replace(source, target)

    monkeypatch.setattr(files.os, "fsync", fsync)
    monkeypatch.setattr(files.os, "replace", replace)
    with atomic_write(tmp_path / "a.txt") as partial:
        partial.write_text("new")
    assert events == ["fsync file", "rename", "fsync folder"]
    events.clear()
    append_line(tmp_path / "log.jsonl", '{"epoch": 1}')  # a new file: its folder entry is synced too
    append_line(tmp_path / "log.jsonl", '{"epoch": 2}')
    assert events == ["fsync file", "fsync folder", "fsync file"]
    assert (tmp_path / "log.jsonl").read_text() == '{"epoch": 1}\n{"epoch": 2}\n'
    with pytest.raises(ValueError, match="must not contain a newline"):
        append_line(tmp_path / "log.jsonl", "a\nb")


def test_only_atomic_write_temporaries_count_as_stale(tmp_path: Path) -> None:
    with atomic_write(tmp_path / "last.ckpt") as partial:
        assert is_temporary(partial.name)
        partial.write_bytes(b"x" * 2048)
    kept = ["last.ckpt", ".hidden", ".last.ckpt", ".last.ckpt.notes", ".last.ckpt.1234567.ckpt",
            ".last.ckpt.abcdefgh.json", ".config.yaml.0123abcd.partial.json", "last.ckpt.0123abcd.partial.ckpt"]
    stale = [".last.ckpt.0123abcd.partial.ckpt", ".summary.json.k2j_9x0q.json", ".notes.9f8e7d6c.partial.tmp"]
    for name in kept[1:] + stale:
        (tmp_path / name).write_bytes(b"y" * 100)
    (tmp_path / ".best.ckpt.fedcba98.partial.ckpt").mkdir()  # not a file
    removed = remove_stale_temporaries(tmp_path)
    assert [(path.name, size) for path, size in removed] == [(name, 100) for name in sorted(stale)]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(kept + [".best.ckpt.fedcba98.partial.ckpt"])
    assert remove_stale_temporaries(tmp_path / "absent") == []


# --- the kill test ----------------------------------------------------------------------------

EPOCHS, STEPS_PER_EPOCH = 2, 3  # 12 train samples in batches of 4
# The points a child may be stopped at, in the order a run passes them (jaxshift.files.pause_for_test):
# during a step, in the middle of a metrics line, with a checkpoint's temporary written but not renamed.
TIMELINE = [
    (epoch, point)
    for epoch in range(1, EPOCHS + 1)
    for point in [f"step {step}" for step in range((epoch - 1) * STEPS_PER_EPOCH + 1, epoch * STEPS_PER_EPOCH + 1)]
    + [f"metrics epoch {epoch}"] + (["checkpoint best.ckpt epoch 1"] if epoch == 1 else [])
    + [f"checkpoint last.ckpt epoch {epoch}"]
]
# A training process run exactly as a user's, through the library.
CHILD = ("import sys; from pathlib import Path; from jaxshift.train import fit; "
         "from jaxshift.train_config import load_train_config; "
         "fit(load_train_config(sys.argv[1]), Path(sys.argv[2]), resume=sys.argv[3] == 'resume')")


@pytest.fixture(scope="module")
def crash_world(tmp_path_factory) -> dict:
    from test_train import write_hand_dataset, write_pretrained

    root = tmp_path_factory.mktemp("crash")
    config = {
        "data": {"path": str(write_hand_dataset(root / "hand.h5")), "split": "subjects", "batch_size": 4,
                 "val_batch_size": 4, "prefetch": 1},
        "epochs": EPOCHS, "seed": 5, "optim": {"lr": 0.05},
        "transfer": {"checkpoint": str(write_pretrained(root / "pre.ckpt")), "learnable": ["l10", "fc"]},
        "progress": False,
    }
    (root / "run.yaml").write_text(json.dumps(config))  # JSON is YAML
    return {"root": root, "config": config, "config_path": root / "run.yaml"}


@pytest.fixture
def shared_compilation_cache(crash_world):
    """jax's persistent compilation cache in this process too, for one test: the compilation of the
    uninterrupted run here then serves the children (restored afterwards)."""
    settings = {"jax_compilation_cache_dir": str(crash_world["root"] / "xla_cache"),
                "jax_persistent_cache_min_compile_time_secs": 0.0}
    saved = {name: getattr(jax.config, name) for name in settings}
    for name, value in settings.items():
        jax.config.update(name, value)
    compilation_cache.reset_cache()  # jax decides once per process whether to use it
    yield
    for name, value in saved.items():
        jax.config.update(name, value)
    compilation_cache.reset_cache()


def launch(world: dict, run_dir: Path, *, resume: bool, pause: str | None) -> subprocess.Popen:
    env = {key: value for key, value in os.environ.items() if not key.startswith(files.TEST_PAUSE)}
    # The children share one compilation cache, so only the first compiles the step.
    env.update(JAX_PLATFORMS="cpu", JAX_COMPILATION_CACHE_DIR=str(world["root"] / "xla_cache"),
               JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0", JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES="0")
    if pause is not None:
        env[files.TEST_PAUSE] = pause
        env[f"{files.TEST_PAUSE}_FILE"] = str(world["root"] / "paused")
    (world["root"] / "paused").unlink(missing_ok=True)
    return subprocess.Popen([sys.executable, "-c", CHILD, str(world["config_path"]), str(run_dir),
                             "resume" if resume else "start"],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def kill_when_paused(world: dict, child: subprocess.Popen) -> str:
    """SIGKILL ``child`` once it reports that it reached its pause point; returns its stderr."""
    deadline = time.monotonic() + 300
    try:
        while not (world["root"] / "paused").exists():
            if child.poll() is not None:
                pytest.fail(f"the child ended (status {child.returncode}) before its pause point:\n"
                            f"{child.communicate()[1]}")
            assert time.monotonic() < deadline, "the child did not reach its pause point in 300 s"
            time.sleep(0.05)
        os.kill(child.pid, signal.SIGKILL)
        _, stderr = child.communicate()
    finally:
        if child.poll() is None:  # a failed wait: leave no sleeping child behind
            child.kill()
            child.wait()
    assert child.returncode == -signal.SIGKILL
    return stderr


def epochs_done(run_dir: Path) -> int:
    last = run_dir / "last.ckpt"
    return checkpoint.load(last).meta["epoch"] if last.exists() else 0


def trees(path: Path) -> dict[str, np.ndarray]:
    ckpt = checkpoint.load(path)
    return {f"{where}.{name}": np.asarray(value) for where in ("params", "state", "opt_state")
            if getattr(ckpt, where) is not None for name, value in flatten(getattr(ckpt, where)).items()}


def records(run_dir: Path) -> list[dict]:
    timing = ("train_samples_per_s", "epoch_s")
    lines = (run_dir / "metrics.jsonl").read_text().splitlines()
    return [{key: value for key, value in json.loads(line).items() if key not in timing} for line in lines]


@pytest.mark.heavy
def test_sigkilled_run_resumes_to_identical_weights(crash_world, shared_compilation_cache, tmp_path: Path,
                                                    capfd) -> None:
    started = time.perf_counter()
    config = build(TrainConfig, crash_world["config"])
    reference_dir = tmp_path / "uninterrupted"
    fit(config, reference_dir)
    timings = [("uninterrupted", time.perf_counter() - started)]
    rng = random.Random(20)
    run_dir = tmp_path / "run"
    kinds = ["step", "checkpoint", "metrics"]
    rng.shuffle(kinds)  # one kill in each kind of window, in a seeded order, each at a seeded point
    history: list[tuple[str | None, str]] = []  # (where the launch before was killed, this launch's stderr)
    killed_at = None
    for number, kind in enumerate(kinds):
        point = rng.choice([name for epoch, name in TIMELINE if epoch > epochs_done(run_dir) and name.startswith(kind)])
        child = launch(crash_world, run_dir, resume=number > 0, pause=point)
        history.append((killed_at, kill_when_paused(crash_world, child)))
        timings.append((point, time.perf_counter() - started - sum(t for _, t in timings)))
        killed_at = point
        left = sorted(p.name for p in run_dir.iterdir())
        if kind == "checkpoint":  # the killed write's temporary is still there
            assert any(is_temporary(name) for name in left), left
        if kind == "metrics":
            assert not (run_dir / "metrics.jsonl").read_bytes().endswith(b"\n")
    # The last resume runs here, on the uninterrupted run's compiled step.
    capfd.readouterr()
    fit(config, run_dir, resume=True)
    history.append((killed_at, capfd.readouterr().err))
    timings.append(("resumed here", time.perf_counter() - started - sum(t for _, t in timings)))

    # Each launch after a kill cleaned up what the kill left, and said so.
    for killed_at, stderr in history[1:]:
        if killed_at.startswith("checkpoint"):
            name = killed_at.split()[1]
            assert f"removed .{name}." in stderr and "left by a write that was interrupted" in stderr, stderr
        if killed_at.startswith("metrics"):
            assert "metrics.jsonl:" in stderr and "dropped an incomplete last line" in stderr, stderr
    assert sorted(p.name for p in run_dir.iterdir()) == ["best.ckpt", "config.yaml", "last.ckpt", "metrics.jsonl",
                                                          "summary.json"]
    for name in ("last.ckpt", "best.ckpt"):
        resumed, uninterrupted = trees(run_dir / name), trees(reference_dir / name)
        assert resumed.keys() == uninterrupted.keys()
        assert [key for key in resumed if not np.array_equal(resumed[key], uninterrupted[key])] == [], name
    assert records(run_dir) == records(reference_dir)
    assert json.loads((run_dir / "summary.json").read_text())["status"] == "completed"
    with capfd.disabled():
        print(f"\nkill test: {len(kinds)} kills at {[killed for killed, _ in history[1:]]}, {len(kinds)} resumes, "
              f"identical weights: yes, {time.perf_counter() - started:.1f} s "
              f"({', '.join(f'{what}: {seconds:.1f} s' for what, seconds in timings)})")
