import numpy as np
import pytest

from conftest import shared_path
from data_tools.splits import (
    NTU60_XSUB_TRAIN,
    NTU120_XSUB_TRAIN,
    SplitConfig,
    apply_split,
    cross_setup,
    cross_subject,
    cross_view,
    leave_subjects_out,
    merged_view_subject,
    single_person_classes,
    summarize,
)
from jaxshift.config import ConfigError, build


def _grid(subjects: int = 40, cameras: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Every (subject, camera) pair once."""
    subject, camera = np.meshgrid(np.arange(1, subjects + 1), np.arange(1, cameras + 1), indexing="ij")
    return subject.ravel(), camera.ravel()


def test_official_lists():
    assert len(NTU60_XSUB_TRAIN) == 20 and len(NTU120_XSUB_TRAIN) == 53
    assert {1, 2, 4, 5, 8, 9, 13, 14, 15, 16, 17, 18, 19, 25, 27, 28, 31, 34, 35, 38} == set(NTU60_XSUB_TRAIN)
    assert set(NTU60_XSUB_TRAIN) < set(NTU120_XSUB_TRAIN)


def test_cross_subject_and_view_on_constructed_metadata():
    subject, camera = _grid()
    xsub = cross_subject(subject)
    assert set(subject[xsub == "train"]) == set(NTU60_XSUB_TRAIN)
    assert summarize(xsub) == {"train": 60, "test": 60}
    xview = cross_view(camera)
    assert set(camera[xview == "test"]) == {1} and summarize(xview) == {"train": 80, "test": 40}
    assert summarize(cross_view(camera, (1, 2), held_out="val")) == {"train": 80, "val": 40}
    assert cross_setup(np.array([1, 2, 3, 4])).tolist() == ["test", "train", "test", "train"]


def test_thesis_merged_split_and_its_left_hand_variant():
    subject, camera = _grid()
    merged = merged_view_subject(subject, camera)
    train_subject = np.isin(subject, NTU60_XSUB_TRAIN)
    assert (merged[camera != 1] == "train").all()
    assert (merged[(camera == 1) & train_subject] == "train").all()
    assert (merged[(camera == 1) & ~train_subject] == "test").all()
    left = merged_view_subject(subject, camera, test_camera=2)
    assert (left[np.isin(camera, (1, 3))] == "train").all()
    assert left[(camera == 2) & ~train_subject].tolist() == ["test"] * 20
    assert summarize(left) == {"train": 100, "test": 20}


def test_leave_subjects_out():
    split = leave_subjects_out(np.array([1, 2, 3, 4, 5, 6, 7, 6]))
    assert split.tolist() == ["train"] * 5 + ["val", "", "val"]
    with pytest.raises(ValueError, match=r"subjects \[2\] are both"):
        leave_subjects_out(np.array([1]), (1, 2), (2,))


def test_split_metadata_must_be_integers():
    with pytest.raises(ValueError, match="'subject' must be a 1-D integer array"):
        cross_subject(np.array([1.0, 2.0]))


def test_single_person_subset_keeps_fifty_classes():
    names = [f"action {k}" for k in range(1, 61)]
    kept = single_person_classes(names)
    assert kept == tuple(range(50))
    assert single_person_classes(names, ("action 3", "A060")) == tuple(k for k in range(59) if k != 2)
    with pytest.raises(ValueError, match="excluded class 'A061' is neither"):
        single_person_classes(names, ("A061",))
    with pytest.raises(ValueError, match="excluded class 'drinking' is neither"):
        single_person_classes(names, ("drinking",))


def test_split_config_from_yaml_mapping():
    subject, camera = _grid()
    meta = {"subject": subject, "camera": camera, "setup": subject}
    config = build(SplitConfig, {"kind": "leave_subjects_out", "train_subjects": [1, 2], "val_subjects": [3]})
    assert summarize(apply_split(config, meta)) == {"": 111, "train": 6, "val": 3}
    assert summarize(apply_split(build(SplitConfig, {"kind": "merged", "test_camera": 2}), meta))["test"] == 20
    with pytest.raises(ConfigError, match="field 'kind': expected one of"):
        build(SplitConfig, {"kind": "cross_subjects"})


@pytest.mark.parametrize(
    "name, train_subjects, expected",
    [
        # Sizes of the official benchmarks once the missing-skeleton samples are removed.
        ("ntu60", NTU60_XSUB_TRAIN, {"xsub": (40091, 16487), "xview": (37646, 18932)}),
        ("ntu120", NTU120_XSUB_TRAIN, {"xsub": (63026, 50919), "xset": (54468, 59477)}),
    ],
)
def test_official_split_sizes_on_the_real_ntu_lists(name, train_subjects, expected):
    folder = shared_path("data", "ntu_rgbd_samples", "metadata", name)
    subject = np.loadtxt(folder / "performer.txt", dtype=np.int64)
    camera = np.loadtxt(folder / "camera.txt", dtype=np.int64)
    setup = np.loadtxt(folder / "setup.txt", dtype=np.int64)
    splits = {
        "xsub": cross_subject(subject, train_subjects),
        "xview": cross_view(camera),
        "xset": cross_setup(setup),
    }
    for split, (train, test) in expected.items():
        assert summarize(splits[split]) == {"train": train, "test": test}
