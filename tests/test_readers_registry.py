"""The reader registry the build CLI calls, and the shared parse helpers."""

from __future__ import annotations

import inspect
from pathlib import Path

import pytest

from data_tools.readers import READERS, ReadError, SourceData, get_reader
from data_tools.readers.common import load_json, parse_float, parse_int, read_class_names


def test_every_format_resolves_to_a_documented_function_taking_a_path() -> None:
    assert sorted(READERS) == ["coco_wholebody", "mediapipe", "ntu", "nw_ucla", "openpose", "pyskl"]
    for name, reader in READERS.items():
        function = reader.resolve()  # type: ignore[attr-defined]
        parameters = list(inspect.signature(function).parameters.values())
        assert parameters[0].name == "path"
        assert all(p.kind is inspect.Parameter.KEYWORD_ONLY for p in parameters[1:]), name
        assert reader.__doc__ and reader.__doc__ == function.__doc__


def test_unknown_format_lists_the_known_ones() -> None:
    with pytest.raises(KeyError, match="known formats: coco_wholebody, mediapipe, ntu"):
        get_reader("kinect")


def test_readers_are_lazy_streams(tmp_path: Path) -> None:
    (tmp_path / "a01_s01_e00_v01.json").write_text("{")
    source = READERS["nw_ucla"](tmp_path)
    assert isinstance(source, SourceData) and source.failures == []  # nothing read yet
    assert list(source.sequences) == [] and len(source.failures) == 1


def test_read_error_names_file_and_place(tmp_path: Path) -> None:
    error = ReadError(tmp_path / "f.txt", "line 3", "expected 25 joints")
    assert str(error) == f"{tmp_path / 'f.txt'}: line 3: expected 25 joints" and isinstance(error, ValueError)
    with pytest.raises(ReadError, match="line 2 column"):
        (tmp_path / "bad.json").write_text('{\n  "a": }')
        load_json(tmp_path / "bad.json")
    (tmp_path / "latin.json").write_bytes(b'{"a": "\xff"}')
    with pytest.raises(ReadError, match="UTF-8"):
        load_json(tmp_path / "latin.json")
    with pytest.raises(ReadError, match="Infinity"):
        (tmp_path / "inf.json").write_text("[Infinity]")
        load_json(tmp_path / "inf.json")
    with pytest.raises(ReadError, match="integer >= 1"):
        parse_int("0", "f", "line 1", "frame count", minimum=1)
    with pytest.raises(ReadError, match="finite"):
        parse_float("-inf", "f", "line 1", "x")


def test_label_maps(tmp_path: Path) -> None:
    (tmp_path / "labels.txt").write_text("wave\npoint\n\n")
    assert read_class_names(tmp_path / "labels.txt") == ("wave", "point")
    (tmp_path / "gap.txt").write_text("wave\n\npoint\n")
    with pytest.raises(ReadError, match="line 2"):
        read_class_names(tmp_path / "gap.txt")


def test_read_error_survives_pickling_for_worker_processes() -> None:
    import pickle

    error = pickle.loads(pickle.dumps(ReadError("a.json", "line 2", "expected a list")))
    assert str(error) == "a.json: line 2: expected a list" and error.path == "a.json" and error.where == "line 2"
