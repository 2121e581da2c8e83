"""The torch-free ``.pt`` reader (jaxshift.torch_pickle) against a real ``torch.save`` file
(``tests/fixtures/tiny_state_dict.pt``, made by ``tests/fixtures/make_tiny_state_dict.py``), and what
it refuses. Runs without torch; where torch is installed it is also compared with ``torch.load``."""

from __future__ import annotations

import collections
import pickle
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from jaxshift import state_dict, torch_pickle
from jaxshift.checkpoint import CheckpointError

FIXTURE = Path(__file__).parent / "fixtures" / "tiny_state_dict.pt"


def expected() -> dict[str, np.ndarray]:
    """The fixture's values, recomputed from make_tiny_state_dict.py's formulas."""
    base = np.arange(20, dtype=np.float32).reshape(4, 5)
    return {
        "0.weight": np.arange(6, dtype=np.float32).reshape(2, 3) / 4,
        "0.bias": np.array([-1.5, 2.25], np.float32),
        "1.weight": np.ones(2, np.float32),
        "1.bias": np.zeros(2, np.float32),
        "1.running_mean": np.array([0.125, -0.5], np.float32),
        "1.running_var": np.array([2.0, 3.0], np.float32),
        "1.num_batches_tracked": np.array(72616, np.int64),
        "view": base[1:, ::2],
        "shift_in": (np.arange(12, dtype=np.int64) * 7) % 12,
        "double": np.linspace(-1, 1, 5, dtype=np.float64),
        "half": np.array([0.5, -2.0, 65504.0], np.float16),
        "int32": np.array([[-3, 4]], np.int32),
        "uint8": np.array([0, 255, 7], np.uint8),
        "flags": np.array([True, False, True]),
        "empty": np.zeros((0, 3), np.float32),
    }


def _assert_same(got: dict[str, np.ndarray], want: dict[str, np.ndarray]) -> None:
    assert list(got) == list(want)
    for key, value in want.items():
        assert got[key].dtype == value.dtype and got[key].shape == value.shape, key
        assert np.array_equal(got[key], value), key


def test_reads_a_real_torch_save_file_without_torch() -> None:
    got = torch_pickle.read_state_dict(FIXTURE)
    _assert_same(got, expected())
    assert got["view"].flags.c_contiguous and got["view"].flags.writeable  # a copy, not a view of the file


def test_read_original_state_dict_uses_it_when_torch_is_absent(monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "torch", None)  # `import torch` raises ImportError
    _assert_same(state_dict.read_original_state_dict(FIXTURE), expected())


def test_agrees_with_torch_load() -> None:
    torch = pytest.importorskip("torch", reason="comparing with torch.load needs torch")
    loaded = torch.load(FIXTURE, map_location="cpu", weights_only=True)
    _assert_same(torch_pickle.read_state_dict(FIXTURE), {k: v.numpy() for k, v in loaded.items()})


def test_a_shift_gcn_state_dict_saved_by_torch_imports_without_torch(tmp_path) -> None:
    torch = pytest.importorskip("torch", reason="writing the .pt file needs torch")
    from experiments.torch_shiftgcn import ShiftGCN
    from jaxshift import state_dict

    path = tmp_path / "shiftgcn.pt"
    torch.save(ShiftGCN(num_class=4, num_point=5, num_person=2).state_dict(), path)
    got = torch_pickle.read_state_dict(path)
    want = {k: v.numpy() for k, v in torch.load(path, weights_only=True).items()}
    _assert_same(got, want)
    config, _, _ = state_dict.from_original_state_dict(got)  # strict: every name, shape and shift index
    assert (config.num_classes, config.num_joints, config.num_persons) == (4, 5, 2)


def _archive(path: Path, pickled: bytes, extra: dict[str, bytes] | None = None) -> Path:
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("made/data.pkl", pickled)
        for name, data in {"byteorder": b"little", **(extra or {})}.items():
            archive.writestr(f"made/{name}", data)
    return path


def test_refuses_globals_a_state_dict_never_holds(tmp_path) -> None:
    path = _archive(tmp_path / "evil.pt", pickle.dumps(collections.Counter(a=1), protocol=2))
    with pytest.raises(CheckpointError, match=r"evil\.pt: the pickle asks for collections\.Counter"):
        torch_pickle.read_state_dict(path)
    path = _archive(tmp_path / "list.pt", pickle.dumps([1, 2], protocol=2))
    with pytest.raises(CheckpointError, match=r"list\.pt: expected a state_dict"):
        torch_pickle.read_state_dict(path)
    path = _archive(tmp_path / "number.pt", pickle.dumps({"a": 1}, protocol=2))
    with pytest.raises(CheckpointError, match=r"number\.pt: entry 'a' is a int, not a tensor"):
        torch_pickle.read_state_dict(path)


def test_a_legacy_file_needs_torch_and_garbage_is_named(tmp_path) -> None:
    legacy = tmp_path / "old.pt"
    legacy.write_bytes(pickle.dumps(0x1950A86A20F9469CFC6C, protocol=2) + b"rest of a legacy file")
    with pytest.raises(CheckpointError, match=r"old\.pt: a legacy .*needs torch"):
        torch_pickle.read_state_dict(legacy)
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a checkpoint at all")
    with pytest.raises(CheckpointError, match=r"garbage\.pt: not a zip-format \.pt file .*needs torch"):
        torch_pickle.read_state_dict(garbage)


def test_corruption_is_a_checkpoint_error_naming_the_file(tmp_path) -> None:
    data = FIXTURE.read_bytes()
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="truncated.pt"):
        torch_pickle.read_state_dict(truncated)
    # Flip a byte inside the first storage's data (its CRC-32 no longer matches).
    with zipfile.ZipFile(FIXTURE) as archive:
        info = archive.getinfo("tiny_state_dict/data/0")
    name_length, extra_length = (int.from_bytes(data[info.header_offset + at: info.header_offset + at + 2], "little")
                                 for at in (26, 28))  # from the member's local header
    start = info.header_offset + 30 + name_length + extra_length
    flipped = bytearray(data)
    flipped[start + 3] ^= 0xFF
    corrupted = tmp_path / "flipped.pt"
    corrupted.write_bytes(bytes(flipped))
    with pytest.raises(CheckpointError, match=r"flipped\.pt: corrupted or truncated"):
        torch_pickle.read_state_dict(corrupted)
    # A storage that is shorter than the tensors read from it.
    with zipfile.ZipFile(FIXTURE) as archive:
        members = {name.split("/", 1)[1]: archive.read(name) for name in archive.namelist()}
    members["data/0"] = members["data/0"][:8]
    short = _archive(tmp_path / "short.pt", members.pop("data.pkl"), members)
    with pytest.raises(CheckpointError, match=r"short\.pt: storage '0' holds 8 bytes"):
        torch_pickle.read_state_dict(short)
