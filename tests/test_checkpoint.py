"""jaxshift checkpoints (atomic single file, exact round trip, clear errors) and reading original
state_dict files (.npz always, .pt only with torch)."""

from __future__ import annotations

import builtins
import io
import json
import os
import zipfile
from dataclasses import asdict
from functools import lru_cache
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxshift import checkpoint, files, model, state_dict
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


# --- every corruption is a CheckpointError, never different data ---------------------------------

_LOCAL_FIELDS = (("signature", 4), ("version", 2), ("flags", 2), ("method", 2), ("time", 2), ("date", 2),
                 ("crc", 4), ("compressed_size", 4), ("size", 4), ("name_length", 2), ("extra_length", 2))
_CENTRAL_FIELDS = (("signature", 4), ("made_by", 2), ("version", 2), ("flags", 2), ("method", 2), ("time", 2),
                   ("date", 2), ("crc", 4), ("compressed_size", 4), ("size", 4), ("name_length", 2),
                   ("extra_length", 2), ("comment_length", 2), ("disk", 2), ("internal_attributes", 2),
                   ("external_attributes", 4), ("local_header_offset", 4))
_END_FIELDS = (("signature", 4), ("disk", 2), ("directory_disk", 2), ("disk_entries", 2), ("entries", 2),
               ("directory_size", 4), ("directory_offset", 4), ("comment_length", 2))


def _fields(data: bytes, start: int, layout) -> tuple[list[str], int]:
    """Region names of a fixed-size zip record's bytes, and the values of its fields."""
    names, values, offset = [], {}, start
    for name, size in layout:
        names += [name] * size
        values[name] = int.from_bytes(data[offset:offset + size], "little")
        offset += size
    return names, values


def zip_regions(data: bytes) -> list[str]:
    """What each byte of a (single-disk, uncommented) zip file is, e.g. 'central.crc', 'member data'."""
    regions = ["?"] * len(data)
    end = data.rindex(b"PK\x05\x06")
    names, end_record = _fields(data, end, _END_FIELDS)
    regions[end:end + 22] = [f"end.{name}" for name in names]
    offset = end_record["directory_offset"]
    while offset < end:
        names, entry = _fields(data, offset, _CENTRAL_FIELDS)
        size = 46 + entry["name_length"] + entry["extra_length"] + entry["comment_length"]
        regions[offset:offset + size] = [f"central.{name}" for name in names] + ["central.name"] * entry["name_length"] \
            + ["central.extra"] * entry["extra_length"] + ["central.comment"] * entry["comment_length"]
        local = entry["local_header_offset"]
        names, header = _fields(data, local, _LOCAL_FIELDS)
        data_start = local + 30 + header["name_length"] + header["extra_length"]
        regions[local:data_start] = [f"local.{name}" for name in names] + ["local.name"] * header["name_length"] \
            + ["local.extra"] * header["extra_length"]
        regions[data_start:data_start + entry["compressed_size"]] = ["member data"] * entry["compressed_size"]
        offset += size
    assert "?" not in regions, "the zip layout has bytes this map does not know"
    return regions


# Bytes that must never pass: every member's bytes (the zip CRC-32 detects any change of up to 32
# consecutive bits), the CRCs themselves, member names (the central and local copies are compared)
# and the record signatures.
MUST_FAIL = {"member data", "central.crc", "central.name", "local.name", "central.signature", "local.signature",
             "end.signature"}


def small_checkpoint(path: Path) -> Path:
    """A checkpoint of a few tiny arrays (every dtype kind the trainer writes): small enough to flip
    each of its bytes in turn."""
    params = {"l1": {"weight": np.arange(6, dtype=np.float32).reshape(2, 3)}}
    state = {"l1": {"count": np.int64(7)}}
    opt_state = {"step": np.int32(4), "empty": {}, "flag": np.bool_(True)}
    return checkpoint.save(path, params=params, state=state, opt_state=opt_state,
                           meta={"model_config": asdict(CONFIG), "epoch": 2})


def same_checkpoint(first: checkpoint.Checkpoint, second: checkpoint.Checkpoint) -> bool:
    """Equal trees (names, order, dtypes, shapes, values) and equal meta."""
    def same_tree(a, b) -> bool:
        if isinstance(a, dict) or isinstance(b, dict):
            return (isinstance(a, dict) and isinstance(b, dict) and list(a) == list(b)
                    and all(same_tree(a[key], b[key]) for key in a))
        if a is None or b is None:
            return a is b
        return a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b)

    return (same_tree(first.params, second.params) and same_tree(first.state, second.state)
            and same_tree(first.opt_state, second.opt_state) and first.meta == second.meta)


def flip_outcomes(path: Path, original: checkpoint.Checkpoint, flips) -> dict[str, set[str]]:
    """Load ``path`` with each ``(position, xor)`` applied in turn; returns region -> outcomes
    ('error' or 'identical'). Fails on anything else: another exception, a message that does not
    name the file, or different data."""
    data = path.read_bytes()
    regions = zip_regions(data)
    damaged = path.with_name("damaged.ckpt")
    outcomes: dict[str, set[str]] = {}
    for position, xor in flips:
        flipped = bytearray(data)
        flipped[position] ^= xor
        damaged.write_bytes(bytes(flipped))
        try:
            loaded = checkpoint.load(damaged)
        except checkpoint.CheckpointError as error:
            assert str(error).startswith(f"{damaged}: "), (position, regions[position], str(error))
            outcome = "error"
        else:
            assert same_checkpoint(loaded, original), f"byte {position} ({regions[position]}) ^ {xor:#x}: different data loaded"
            outcome = "identical"
        outcomes.setdefault(regions[position], set()).add(outcome)
    return outcomes


def test_every_flipped_byte_is_an_error_or_changes_nothing(tmp_path: Path) -> None:
    path = small_checkpoint(tmp_path / "small.ckpt")
    original = checkpoint.load(path)
    regions = zip_regions(path.read_bytes())
    directory = [i for i, region in enumerate(regions) if region.startswith(("central", "end"))]
    elsewhere = [i for i, region in enumerate(regions) if not region.startswith(("central", "end"))]
    rng = np.random.default_rng(20)
    # Each byte of the central directory and the end record inverted and with its lowest bit
    # flipped (lengths and offsets one off); a seeded sample of the local headers and members.
    flips = [(position, xor) for position in directory for xor in (0xFF, 0x01)]
    flips += [(int(position), int(rng.integers(1, 256))) for position in rng.choice(elsewhere, 200, replace=False)]
    outcomes = flip_outcomes(path, original, flips)
    passed = {region for region, seen in outcomes.items() if "identical" in seen}
    assert not passed & MUST_FAIL, sorted(passed & MUST_FAIL)
    # What can pass is what zipfile does not read or does not need: timestamps, attributes, the
    # local copies of method, CRC and sizes (the central directory's are used), the central
    # compressed size and the last entry's lengths (the directory is read as a block of its own
    # size), the end record's disk numbers, entry counts and comment length.
    assert passed <= {"local.version", "local.flags", "local.method", "local.time", "local.date", "local.crc",
                      "local.compressed_size", "local.size", "local.extra", "central.made_by", "central.version",
                      "central.flags", "central.time", "central.date", "central.compressed_size", "central.size",
                      "central.name_length", "central.extra_length", "central.comment_length", "central.disk",
                      "central.internal_attributes", "central.external_attributes", "end.disk",
                      "end.directory_disk", "end.disk_entries", "end.entries", "end.comment_length"}, sorted(passed)
    assert {region for region in regions if region.startswith(("central", "end"))} <= set(outcomes)
    assert "member data" in outcomes and outcomes["member data"] == {"error"}


def test_flipped_bytes_in_a_model_checkpoint(tmp_path: Path) -> None:
    # The full-size tree (190 members): a seeded sample of its directory and of the whole file
    # (the small checkpoint above has its directory covered byte by byte).
    path = _save(tmp_path / "model.ckpt")
    original = checkpoint.load(path)
    data = path.read_bytes()
    regions = zip_regions(data)
    directory = [i for i, region in enumerate(regions) if not region.startswith(("local", "member"))]
    rng = np.random.default_rng(21)
    positions = list(rng.choice(directory, 8, replace=False)) + list(rng.integers(0, len(data), 8))
    outcomes = flip_outcomes(path, original, [(int(p), int(rng.integers(1, 256))) for p in positions])
    assert {region for region, seen in outcomes.items() if "identical" in seen}.isdisjoint(MUST_FAIL)


def npy_bytes(array: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, array, allow_pickle=True)
    return buffer.getvalue()


def header_bytes(path: Path) -> dict:
    with zipfile.ZipFile(path) as archive:
        return json.loads(np.load(io.BytesIO(archive.read("__meta__.npy"))).tobytes())


def rewritten(path: Path, out: Path, members: dict[str, bytes | None]) -> Path:
    """A copy of the checkpoint zip with ``members`` replaced (None: removed) or added; every CRC is valid."""
    with zipfile.ZipFile(path) as archive:
        contents = {name: archive.read(name) for name in archive.namelist()}
    contents.update(members)
    with zipfile.ZipFile(out, "w") as archive:
        for name, data in contents.items():
            if data is not None:
                archive.writestr(name, data)
    return out


def with_header(path: Path, out: Path, change) -> Path:
    header = header_bytes(path)
    change(header)
    return rewritten(path, out, {"__meta__.npy": npy_bytes(np.frombuffer(json.dumps(header).encode(), np.uint8))})


def test_a_consistent_zip_with_wrong_contents_is_refused(tmp_path: Path) -> None:
    path = small_checkpoint(tmp_path / "small.ckpt")
    out = tmp_path / "wrong.ckpt"
    weight = "params/l1.weight.npy"
    truncated_npy = npy_bytes(np.zeros((2, 3), np.float32))[:-4]
    cases = [
        ({weight: npy_bytes(np.zeros((3, 2), np.float32))},
         r"array 'params/l1.weight' is <f4 \[3, 2\] but the header records <f4 \[2, 3\]"),
        ({weight: npy_bytes(np.zeros((2, 3), np.float64))}, r"array 'params/l1.weight' is <f8 \[2, 3\]"),
        ({weight: truncated_npy}, r"member 'params/l1.weight.npy' holds 20 bytes of array data but its header "
                                  r"declares <f4 \[2, 3\] \(24 bytes\)"),
        ({weight: npy_bytes(np.array([{"a": 1}], dtype=object))}, r"'params/l1.weight.npy' holds Python objects"),
        ({weight: b"not an array"}, r"truncated or corrupted checkpoint \(ValueError"),
        ({weight: None}, r"do not match its header \(missing \['params/l1.weight'\], unexpected \[\]\)"),
        ({"params/l2.weight.npy": npy_bytes(np.zeros(2))}, r"unexpected \['params/l2.weight'\]"),
        ({"notes.txt": b"hello"}, r"zip member 'notes.txt' is not an .npy array"),
        ({"__meta__.npy": npy_bytes(np.frombuffer(b'{"format": ', np.uint8))}, r"header is not valid JSON"),
        ({"__meta__.npy": npy_bytes(np.frombuffer(b"[1, 2]", np.uint8))}, r"not a jaxshift checkpoint \(format 'list'\)"),
        ({"__meta__.npy": npy_bytes(np.zeros(3, np.float32))}, r"header is a float32 \[3\] array, not UTF-8 bytes"),
    ]
    for members, message in cases:
        with pytest.raises(checkpoint.CheckpointError, match=f"^{out}: .*{message}"):
            checkpoint.load(rewritten(path, out, members))
    header_cases = [
        (lambda h: h.update(version=3), r"checkpoint format version 3, this jaxshift reads 1 and 2"),
        (lambda h: h.update(meta=[1]), r"'meta' must be a mapping, got list"),
        (lambda h: h["trees"].pop("state"), r"'trees' must map params, state, opt_state, got \['opt_state', 'params'\]"),
        (lambda h: h["trees"].update(state=None), r"tree 'state' must be a mapping, got NoneType"),
        (lambda h: h["trees"]["params"]["l1"].update(weight=["<f4", [2, -3]]),
         r"leaf 'params.l1.weight' must be \[dtype, shape\], got \['<f4', \[2, -3\]\]"),
        (lambda h: h["trees"]["params"]["l1"].update(weight=["<f4", [3, 2]]),
         r"array 'params/l1.weight' is <f4 \[2, 3\] but the header records <f4 \[3, 2\]"),
    ]
    for change, message in header_cases:
        with pytest.raises(checkpoint.CheckpointError, match=f"^{out}: .*{message}"):
            checkpoint.load(with_header(path, out, change))
    with zipfile.ZipFile(out, "w") as archive, pytest.warns(UserWarning, match="Duplicate name"):
        archive.writestr(weight, npy_bytes(np.zeros((2, 3), np.float32)))
        archive.writestr(weight, npy_bytes(np.ones((2, 3), np.float32)))
    with pytest.raises(checkpoint.CheckpointError, match=r"zip members \['params/l1.weight.npy'\] appear more than once"):
        checkpoint.load(out)
    for garbage, message in ((b"", "File is not a zip file"), (b"weights: [1, 2]\n", "File is not a zip file")):
        out.write_bytes(garbage)
        with pytest.raises(checkpoint.CheckpointError, match=f"^{out}: truncated or corrupted checkpoint .*{message}"):
            checkpoint.load(out)


def test_format_1_checkpoints_still_load(tmp_path: Path) -> None:
    # Format 1 had no dtype and shape at the leaves.
    path = small_checkpoint(tmp_path / "small.ckpt")

    def to_format_1(header: dict) -> None:
        def strip(tree):
            return {key: strip(value) if isinstance(value, dict) else None for key, value in tree.items()}

        header.update(version=1, trees={name: strip(tree) for name, tree in header["trees"].items()})

    old = with_header(path, tmp_path / "old.ckpt", to_format_1)
    assert header_bytes(old)["trees"]["params"] == {"l1": {"weight": None}}
    assert same_checkpoint(checkpoint.load(old), checkpoint.load(path))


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
    sd = state_dict.to_original_state_dict(CONFIG, params, state)
    path = tmp_path / "original.npz"
    np.savez(path, **sd)
    read = state_dict.read_original_state_dict(path)
    assert list(read) == list(sd) and all(read[k].dtype == sd[k].dtype for k in sd)
    config, params_back, _ = state_dict.from_original_state_dict(read, shift_gradient="autodiff")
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
        state_dict.read_original_state_dict(path)


def test_reading_pt_with_torch(tmp_path: Path) -> None:
    torch = pytest.importorskip("torch")
    params, state = _model()
    sd = state_dict.to_original_state_dict(CONFIG, params, state)
    path = tmp_path / "original.pt"
    torch.save({name: torch.from_numpy(np.array(value)) for name, value in sd.items()}, path)
    read = state_dict.read_original_state_dict(path)
    assert all(np.array_equal(read[k], sd[k]) and read[k].dtype == sd[k].dtype for k in sd)


def test_unknown_state_dict_suffix(tmp_path: Path) -> None:
    path = tmp_path / "weights.h5"
    path.write_bytes(b"")
    with pytest.raises(checkpoint.CheckpointError, match="unknown state_dict format '.h5'"):
        state_dict.read_original_state_dict(path)
