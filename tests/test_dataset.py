import hashlib

import h5py
import numpy as np
import pytest

from jaxshift.dataset import CoordinateOverflow, DatasetError, DatasetInfo, make_sequence, open_dataset, write_dataset


def sequences(count: int = 3, joints: int = 15):
    rng = np.random.default_rng(0)
    result = []
    for index in range(count):
        coords = rng.normal(size=(4 + index, 1, joints, 3))
        coords[1, 0, 2] = 0.0  # an observed joint that happens to sit at the origin stays observed
        mask = np.ones(coords.shape[:3], bool)
        mask[0, 0, 5] = False
        result.append(make_sequence(f"s{index}", coords, mask, label=index % 2, subject=index + 1, camera=2))
    return result


def test_missing_joints_are_nan_never_origin():
    sequence = make_sequence("a", np.array([[[[np.nan, 0, 0], [1, 2, 3]]]]))
    assert sequence.mask.tolist() == [[[False, True]]]
    assert np.isnan(sequence.joints[0, 0, 0]).all()


def test_write_then_read_round_trip(tmp_path):
    written = sequences()
    path = write_dataset(
        tmp_path / "set.h5", written, DatasetInfo("body", 1, ("walk", "rest"), "unit test"),
        splits={"subjects": ["train", "train", "val"]},
    )
    with open_dataset(path) as dataset:
        assert len(dataset) == 3
        assert dataset.info.class_names == ("walk", "rest")
        assert dataset.num_frames.tolist() == [4, 5, 6]
        assert dataset.split_indices("subjects", "val").tolist() == [2]
        for original, loaded in zip(written, dataset):
            assert loaded.sample_id == original.sample_id
            np.testing.assert_array_equal(loaded.joints, original.joints)
            np.testing.assert_array_equal(loaded.mask, original.mask)
            assert loaded.meta == original.meta
        with pytest.raises(DatasetError, match="no split 'xsub'; the file has: subjects"):
            dataset.split_indices("xsub", "train")


def test_same_data_same_bytes(tmp_path):
    info = DatasetInfo("body", 1, ("walk", "rest"))
    digests = {
        hashlib.sha256(write_dataset(tmp_path / f"{name}.h5", sequences(), info).read_bytes()).hexdigest()
        for name in ("first", "second")
    }
    assert len(digests) == 1


def test_writer_refuses_inconsistent_samples(tmp_path):
    info = DatasetInfo("body", 1, ("walk", "rest"))
    with pytest.raises(DatasetError, match="sample 's0' has M=1, V=12; the dataset expects M=1, V=15"):
        write_dataset(tmp_path / "x.h5", sequences(joints=12), info)
    twice = sequences(2)
    with pytest.raises(DatasetError, match="duplicate sample ids"):
        write_dataset(tmp_path / "x.h5", [twice[0], twice[0]], info)
    with pytest.raises(DatasetError, match="split 'subjects' has 1 entries for 3 samples"):
        write_dataset(tmp_path / "x.h5", sequences(), info, splits={"subjects": ["train"]})
    assert not (tmp_path / "x.h5").exists()


def test_reader_refuses_foreign_files(tmp_path):
    with pytest.raises(DatasetError, match="no such dataset file"):
        open_dataset(tmp_path / "absent.h5")
    (tmp_path / "text.h5").write_text("not hdf5")
    with pytest.raises(DatasetError, match="not a readable HDF5 file"):
        open_dataset(tmp_path / "text.h5")
    with h5py.File(tmp_path / "other.h5", "w") as handle:
        handle.attrs["schema"] = "something-else"
    with pytest.raises(DatasetError, match="schema is 'something-else'"):
        open_dataset(tmp_path / "other.h5")


def test_atomic_write_leaves_no_trace_on_error(tmp_path):
    from jaxshift.files import atomic_write

    target = tmp_path / "report.json"
    target.write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_write(target) as partial:
            partial.write_text("half")
            raise RuntimeError("crash while writing")
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report.json"]
    with atomic_write(target) as partial:
        partial.write_text("new")
    assert target.read_text() == "new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report.json"]


def test_a_finite_value_beyond_float32_is_an_error_naming_sample_frame_person_joint_while_nan_stays_missing():
    joints = np.ones((3, 2, 4, 3))
    joints[2, 1, 3, 1] = -1e39
    joints[0, 0, 0] = np.nan
    with pytest.raises(CoordinateOverflow, match=r"sample 'gen7': frame 2 \(0-based\), person 1, joint 3: y = -1e\+39 is beyond float32"):
        make_sequence("gen7", joints)
    # Where the caller's mask already says missing, the value is not a coordinate: no error.
    mask = np.ones((3, 2, 4), bool)
    mask[2, 1, 3] = False
    sequence = make_sequence("gen7", joints, mask)
    assert not sequence.mask[2, 1, 3] and not sequence.mask[0, 0, 0] and np.isnan(sequence.joints[0, 0, 0]).all()
    scores = np.ones((1, 1, 1, 3))
    scores[0, 0, 0, 2] = 1e300
    with pytest.raises(CoordinateOverflow, match="joint 0: score = 1e"):
        make_sequence("s", scores, channels="xy_score")
