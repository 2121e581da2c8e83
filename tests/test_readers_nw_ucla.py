"""NW-UCLA reader: the full real set (1,484 sequences, standard cross-view counts) and bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from conftest import shared_path
from data_tools.readers import READERS, ReadError
from data_tools.readers.nw_ucla import CLASS_NAMES, nw_ucla_sequence


def test_the_full_set_gives_the_standard_cross_view_counts() -> None:
    root = shared_path("data", "nw_ucla", "all_sqe")
    splits = shared_path("data", "nw_ucla", "splits")
    source = READERS["nw_ucla"](root)
    sequences = list(source.sequences)
    assert source.failures == [] and len(sequences) == 1484
    assert source.info.layout == "kinect_v1" and source.info.class_names == CLASS_NAMES
    assert sum(s.camera in (1, 2) for s in sequences) == 1020
    assert sum(s.camera == 3 for s in sequences) == 464
    single = sorted(s.sample_id for s in sequences if s.num_frames == 1)
    assert single == ["a02_s09_e04_v02", "a02_s09_e04_v03"]
    by_id = {s.sample_id: s for s in sequences}
    # Independent truth: the split lists written from CTR-GCN's feeder (name, frames, label 1..10).
    for listing in ("train.txt", "val.txt"):
        for line in (splits / listing).read_text().splitlines():
            if line.startswith("#") or not line.strip():
                continue
            name, frames, label = line.split()
            assert by_id[name].num_frames == int(frames) and by_id[name].label == int(label) - 1
    sample = by_id["a01_s01_e00_v01"]
    assert (sample.subject, sample.camera, sample.replication, sample.setup) == (1, 1, 0, -1)
    first = json.loads((root / "a01_s01_e00_v01.json").read_text())["skeletons"][0][0]
    np.testing.assert_allclose(sample.joints[0, 0, 0], first, rtol=1e-6)
    assert {s.label for s in sequences} == set(range(10))


def write(directory: Path, name: str, document: object) -> Path:
    path = directory / f"{name}.json"
    path.write_text(json.dumps(document))
    return path


def frames(count: int) -> list:
    return [[[0.1 * j, 0.2, 3.0] for j in range(20)] for _ in range(count)]


def test_zero_joints_are_missing(tmp_path: Path) -> None:
    skeletons = frames(2)
    skeletons[1][3] = [0.0, 0.0, 0.0]
    sequence = nw_ucla_sequence(write(tmp_path, "a08_s02_e01_v03", {"file_name": "a08_s02_e01_v03", "skeletons": skeletons, "label": 7}))
    assert sequence.label == 6 and not sequence.mask[1, 0, 3] and sequence.mask.sum() == 39


@pytest.mark.parametrize(
    "name, document, expected",
    [
        ("a01_s01_e00_v01", {"skeletons": [], "label": 1}, "non-empty"),
        ("a01_s01_e00_v01", {"skeletons": frames(2), "label": 2}, "has label 1"),
        ("a01_s01_e00_v01", {"skeletons": [frames(1)[0][:19]], "label": 1}, "frame 0"),
        ("a01_s01_e00_v01", {"skeletons": frames(1) + [[[1, 2]] * 20], "label": 1}, "frame 1"),
        ("a07_s01_e00_v01", {"skeletons": frames(1), "label": 7}, "not an NW-UCLA action"),
        ("walk", {"skeletons": frames(1), "label": 1}, "aAA_sSS_eEE_vVV"),
        ("a01_s01_e00_v01", {"file_name": "a02_s01_e00_v01", "skeletons": frames(1), "label": 1}, "file's own name"),
        ("a01_s01_e00_v01", [1, 2], "expected an object"),
    ],
)
def test_bad_files_raise_read_error_naming_file_and_place(tmp_path: Path, name: str, document: object, expected: str) -> None:
    path = write(tmp_path, name, document)
    with pytest.raises(ReadError) as error:
        nw_ucla_sequence(path)
    assert str(path) in str(error.value) and expected in str(error.value)


def test_nan_in_the_json_and_batch_skipping(tmp_path: Path) -> None:
    write(tmp_path, "a01_s01_e00_v01", {"skeletons": frames(3), "label": 1})
    (tmp_path / "a01_s01_e01_v01.json").write_text('{"skeletons": [[[NaN, 1, 2]]], "label": 1}')
    (tmp_path / "a01_s01_e02_v01.json").write_text('{"skeletons": [[[1, 2, 3]')
    source = READERS["nw_ucla"](tmp_path)
    assert [s.sample_id for s in source.sequences] == ["a01_s01_e00_v01"]
    messages = dict(source.failures)
    assert "NaN" in messages[str(tmp_path / "a01_s01_e01_v01.json")]
    assert "line 1 column" in messages[str(tmp_path / "a01_s01_e02_v01.json")]
