"""jaxshift checkpoints (atomic single file, exact round trip, clear errors) and reading original
state_dict files (.npz always, .pt only with torch)."""

from __future__ import annotations

import builtins
import os
from dataclasses import asdict
from functools import lru_cache
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxshift import checkpoint, files, model
from jaxshift.tree import flatten

CONFIG = model.ModelConfig(num_classes=7, num_joints=12, num_persons=1, shift_gradient="autodiff")


@lru_cache(maxsize=None)
def _model():
    return model.init(jax.random.PRNGKey(3), CONFIG)


def _save(path: Path, **overrides) -> Path:
    params, state = _model()
    opt_state = {"momentum": jax.tree.map(np.zeros_like, params), "step": jnp.asarray(5, jnp.int32), "empty": {}}
    arguments = dict(params=params, state=state, opt_state=opt_state,
                     meta={"model_config": asdict(CONFIG), "layout": "hand", "epoch": 2, "best_val_top1": 0.5})
    arguments.update(overrides)
    return checkpoint.save(path, **arguments)


def test_round_trip_is_exact(tmp_path: Path) -> None:
    path = _save(tmp_path / "run" / "best.ckpt")
    assert path.is_file() and os.listdir(path.parent) == ["best.ckpt"]  # no temp file left behind
    loaded = checkpoint.load(path)
    params, state = _model()
    for original, restored in ((params, loaded.params), (state, loaded.state)):
        flat_original, flat_restored = flatten(original), flatten(restored)
        assert list(flat_original) == list(flat_restored)
        for name, value in flat_original.items():
            assert flat_restored[name].dtype == np.asarray(value).dtype, name
            assert np.array_equal(flat_restored[name], value), name
    assert loaded.opt_state["empty"] == {} and int(loaded.opt_state["step"]) == 5
    assert loaded.meta["layout"] == "hand" and loaded.meta["epoch"] == 2
    assert checkpoint.model_config(loaded) == CONFIG


def test_without_optimizer_state(tmp_path: Path) -> None:
    loaded = checkpoint.load(_save(tmp_path / "a.ckpt", opt_state=None))
    assert loaded.opt_state is None


def test_a_crash_while_writing_leaves_the_old_file_intact(tmp_path: Path, monkeypatch) -> None:
    path = _save(tmp_path / "last.ckpt")
    before = path.read_bytes()

    def crash(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(files.os, "replace", crash)  # the atomic rename every writer goes through
    with pytest.raises(OSError, match="disk full"):
        _save(path, meta={"model_config": asdict(CONFIG), "epoch": 3})
    assert path.read_bytes() == before
    assert os.listdir(tmp_path) == ["last.ckpt"]


def test_truncated_or_corrupted_files_are_clear_errors(tmp_path: Path) -> None:
    path = _save(tmp_path / "good.ckpt")
    data = path.read_bytes()
    truncated = tmp_path / "truncated.ckpt"
    truncated.write_bytes(data[: len(data) // 2])
    with pytest.raises(checkpoint.CheckpointError, match="truncated.ckpt: truncated or corrupted"):
        checkpoint.load(truncated)
    corrupted = tmp_path / "corrupted.ckpt"
    flipped = bytearray(data)
    flipped[len(data) // 3] ^= 0xFF  # inside an array's bytes: caught by the zip CRC
    corrupted.write_bytes(bytes(flipped))
    with pytest.raises(checkpoint.CheckpointError, match="corrupted.ckpt"):
        checkpoint.load(corrupted)
    foreign = tmp_path / "foreign.ckpt"
    with open(foreign, "wb") as handle:
        np.savez(handle, weights=np.zeros(3))
    with pytest.raises(checkpoint.CheckpointError, match="not a jaxshift checkpoint"):
        checkpoint.load(foreign)
    with pytest.raises(checkpoint.CheckpointError, match="no such checkpoint"):
        checkpoint.load(tmp_path / "absent.ckpt")


def test_save_validates_meta_and_trees(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="model_config"):
        _save(tmp_path / "x.ckpt", meta={"epoch": 1})
    with pytest.raises(ValueError, match="num_joints"):
        _save(tmp_path / "x.ckpt", meta={"model_config": {"num_classes": 3}})
    with pytest.raises(TypeError, match="not JSON-able"):
        _save(tmp_path / "x.ckpt", meta={"model_config": asdict(CONFIG), "when": object()})
    with pytest.raises(TypeError, match="nested dicts of arrays"):
        _save(tmp_path / "x.ckpt", opt_state={"momentum": [1, 2]})
    assert not list(tmp_path.iterdir())


# --- original state_dict files ----------------------------------------------------------------

def test_read_original_npz_round_trips_through_the_model(tmp_path: Path) -> None:
    params, state = _model()
    sd = model.to_original_state_dict(CONFIG, params, state)
    path = tmp_path / "original.npz"
    np.savez(path, **sd)
    read = checkpoint.read_original_state_dict(path)
    assert list(read) == list(sd) and all(read[k].dtype == sd[k].dtype for k in sd)
    config, params_back, _ = model.from_original_state_dict(read, shift_gradient="autodiff")
    assert config == CONFIG
    assert np.array_equal(params_back["l3"]["tcn1"]["shift_in"]["ypos"], params["l3"]["tcn1"]["shift_in"]["ypos"])


def test_reading_pt_without_torch_is_a_clear_error(tmp_path: Path, monkeypatch) -> None:
    path = tmp_path / "released.pt"
    path.write_bytes(b"not really a torch file")
    real_import = builtins.__import__

    def no_torch(name, *args, **kwargs):
        if name == "torch" or name.startswith("torch."):
            raise ImportError("No module named 'torch'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_torch)
    with pytest.raises(checkpoint.CheckpointError, match=r"needs torch \(pip install 'jaxshift\[torch\]'\)"):
        checkpoint.read_original_state_dict(path)


def test_reading_pt_with_torch(tmp_path: Path) -> None:
    torch = pytest.importorskip("torch")
    params, state = _model()
    sd = model.to_original_state_dict(CONFIG, params, state)
    path = tmp_path / "original.pt"
    torch.save({name: torch.from_numpy(np.array(value)) for name, value in sd.items()}, path)
    read = checkpoint.read_original_state_dict(path)
    assert all(np.array_equal(read[k], sd[k]) and read[k].dtype == sd[k].dtype for k in sd)


def test_unknown_state_dict_suffix(tmp_path: Path) -> None:
    path = tmp_path / "weights.h5"
    path.write_bytes(b"")
    with pytest.raises(checkpoint.CheckpointError, match="unknown state_dict format '.h5'"):
        checkpoint.read_original_state_dict(path)
