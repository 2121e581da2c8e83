"""PYSKL/MMAction2 annotation pickles: round trip with the NTU reader, plain PYSKL files, refusal of code."""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import pytest

from conftest import shared_path
from data_tools.readers import READERS, ReadError
from data_tools.readers.pyskl import export_dataset, load_annotation_pickle, write_pyskl
from jaxshift.dataset import make_sequence, open_dataset, write_dataset


def assert_same(first, second) -> None:
    for a, b in zip(first, second, strict=True):
        assert (a.sample_id, a.label, a.subject, a.camera, a.setup, a.replication, a.source_file) == (
            b.sample_id, b.label, b.subject, b.camera, b.setup, b.replication, b.source_file)
        np.testing.assert_array_equal(a.mask, b.mask)
        np.testing.assert_array_equal(a.joints, b.joints)
        np.testing.assert_array_equal(a.frame_time, b.frame_time)


def test_real_ntu_samples_round_trip_through_a_pickle(tmp_path: Path) -> None:
    source = READERS["ntu"](shared_path("data", "ntu_rgbd_samples", "skeletons"))
    sequences = list(source.sequences)
    splits = {"xsub": {s.sample_id: "train" if s.subject in (1, 8, 15) else "val" for s in sequences}}
    write_pyskl(tmp_path / "ntu.pkl", sequences, source.info, splits)
    back = READERS["pyskl"](tmp_path / "ntu.pkl")
    assert_same(sequences, list(back.sequences))
    assert back.info == source.info and back.splits == splits and back.failures == []
    raw = load_annotation_pickle(tmp_path / "ntu.pkl")
    assert sorted(raw["split"]) == ["xsub_train", "xsub_val"]
    assert raw["annotations"][2]["keypoint"].shape == (2, 70, 25, 3)  # M x T x V x C


def test_hdf5_dataset_export(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    sequences = [make_sequence(f"s{i}", rng.normal(size=(5 + i, 1, 15, 3)), label=i % 2, subject=i) for i in range(3)]
    sequences[1].joints[2, 0, 4] = np.nan
    sequences[1].mask[2, 0, 4] = False
    from jaxshift.dataset import DatasetInfo

    info = DatasetInfo("body", 1, ("a", "b"), "test")
    write_dataset(tmp_path / "d.h5", sequences, info, {"subjects": ["train", "val", ""]})
    export_dataset(tmp_path / "d.h5", tmp_path / "d.pkl")
    back = READERS["pyskl"](tmp_path / "d.pkl")
    with open_dataset(tmp_path / "d.h5") as dataset:
        assert_same(list(dataset), list(back.sequences))
    assert back.splits == {"subjects": {"s0": "train", "s1": "val"}}


def test_a_plain_pyskl_file(tmp_path: Path) -> None:
    keypoint = np.random.default_rng(0).normal(size=(2, 4, 25, 3)).astype(np.float32)
    keypoint[1] = 0.0  # PYSKL pads an absent second person with zeros
    score = np.ones((2, 4, 25), np.float32)
    score[0, 1, 3] = 0.0
    document = {
        "split": {"xsub_train": ["S001C002P003R004A005"], "xsub_val": ["other"], "train1": ["other"], "odd": ["x"]},
        "annotations": [
            {"frame_dir": "S001C002P003R004A005", "label": 4, "total_frames": 4, "keypoint": keypoint, "keypoint_score": score,
             "img_shape": (1080, 1920)},
            {"frame_dir": "other", "label": np.int64(1), "total_frames": 4, "keypoint": keypoint[:1]},
            {"frame_dir": "flat", "label": 0, "total_frames": 4, "keypoint": keypoint[:, :, :, :2]},
            {"frame_dir": "wrong", "label": 0, "total_frames": 5, "keypoint": keypoint},
        ],
    }
    with open(tmp_path / "p.pkl", "wb") as handle:
        pickle.dump(document, handle)
    source = READERS["pyskl"](tmp_path / "p.pkl")
    sequences = list(source.sequences)
    assert source.info.layout == "ntu" and source.info.num_persons == 2 and len(source.info.class_names) == 5
    first, second = sequences
    assert (first.setup, first.camera, first.subject, first.replication, first.label) == (1, 2, 3, 4, 4)
    assert not first.mask[:, 1].any() and not first.mask[1, 0, 3] and first.mask[:, 0].sum() == 4 * 25 - 1
    assert second.joints.shape == (4, 2, 25, 3) and not second.mask[:, 1].any() and second.subject == -1
    assert [name for name, _ in source.failures] == [f"{tmp_path / 'p.pkl'}[2]", f"{tmp_path / 'p.pkl'}[3]"]
    assert "2D keypoints" in source.failures[0][1] and "total_frames" in source.failures[1][1]
    assert source.splits == {"xsub": {"S001C002P003R004A005": "train", "other": "val"}, "split1": {"other": "train"}}
    assert "odd" in source.skipped[0][0]


class Payload:
    def __reduce__(self):
        return (print, ("this must never run",))


def test_pickles_that_would_run_code_or_are_broken_are_refused(tmp_path: Path) -> None:
    with open(tmp_path / "evil.pkl", "wb") as handle:
        pickle.dump({"annotations": [Payload()]}, handle)
    with pytest.raises(ReadError, match="refusing to load builtins.print"):
        READERS["pyskl"](tmp_path / "evil.pkl")
    (tmp_path / "cut.pkl").write_bytes(pickle.dumps({"annotations": []})[:-3])
    with pytest.raises(ReadError, match="not a readable"):
        READERS["pyskl"](tmp_path / "cut.pkl")
    (tmp_path / "empty.pkl").write_bytes(pickle.dumps({"split": {}, "annotations": []}))
    with pytest.raises(ReadError, match="empty"):
        READERS["pyskl"](tmp_path / "empty.pkl")
    keypoint = np.zeros((1, 2, 20, 3))
    keypoint[0, 1, 0, 0] = np.inf
    (tmp_path / "inf.pkl").write_bytes(pickle.dumps({"annotations": [{"frame_dir": "a", "label": 0, "keypoint": keypoint}]}))
    source = READERS["pyskl"](tmp_path / "inf.pkl")
    assert list(source.sequences) == [] and "frame 1" in source.failures[0][1] and "infinite" in source.failures[0][1]


def _annotation(index: int, **fields) -> dict:
    keypoint = np.random.default_rng(index).normal(size=(1, 3, 25, 3))
    return {"frame_dir": f"S001C001P{index:03d}R001A001", "label": 0, "total_frames": 3, "keypoint": keypoint, **fields}


def test_each_bad_annotation_is_a_failure_naming_it_and_the_good_ones_are_kept(tmp_path: Path) -> None:
    overflow = _annotation(4)
    overflow["keypoint"][0, 1, 7, 2] = -1e39
    annotations = [
        _annotation(1),
        _annotation(2, keypoint_score=np.array([[["high"] * 25] * 3])),
        _annotation(3, frame_time=["0", "1", "2"]),
        overflow,
        _annotation(5, frame_time=7.5),
        _annotation(6),
    ]
    with open(tmp_path / "p.pkl", "wb") as handle:
        pickle.dump({"split": {}, "annotations": annotations}, handle)
    source = READERS["pyskl"](tmp_path / "p.pkl")
    assert [s.sample_id for s in source.sequences] == ["S001C001P001R001A001", "S001C001P006R001A001"]
    assert [name for name, _ in source.failures] == [f"{tmp_path / 'p.pkl'}[{index}]" for index in (1, 2, 3, 4)]
    messages = [message for _, message in source.failures]
    assert "annotations[1] ('S001C001P002R001A001').keypoint_score: expected numbers, got dtype <U4" in messages[0]
    assert "annotations[2] ('S001C001P003R001A001').frame_time: expected 3 finite times (numbers), got dtype <U1" in messages[1]
    assert ("annotations[3] ('S001C001P004R001A001'), frame 1 (0-based), person 0, joint 7 (left_hand): "
            "z = -1e+39 is beyond float32") in messages[2]
    assert "annotations[4] ('S001C001P005R001A001').frame_time: expected 3 finite times (numbers), got float" in messages[3]


def test_a_bad_jaxshift_key_is_an_error_naming_the_field(tmp_path: Path) -> None:
    for stored, field in (({"layout": "foo"}, "jaxshift.layout"), ({"num_persons": "two"}, "jaxshift.num_persons"),
                          ({"class_names": 3}, "jaxshift.class_names")):
        with open(tmp_path / "p.pkl", "wb") as handle:
            pickle.dump({"split": {}, "annotations": [_annotation(1)], "jaxshift": stored}, handle)
        with pytest.raises(ReadError, match=field):
            READERS["pyskl"](tmp_path / "p.pkl")
