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


def test_named_subject_lists_and_a_held_out_validation_part():
    subject, camera = _grid()
    meta = {"subject": subject, "camera": camera, "setup": subject}
    named = build(SplitConfig, {"kind": "cross_subject", "train_subjects": "ntu120"})
    assert named.subjects() == NTU120_XSUB_TRAIN
    np.testing.assert_array_equal(apply_split(named, meta), cross_subject(subject, NTU120_XSUB_TRAIN))
    with pytest.raises(ConfigError, match="field 'train_subjects'"):
        build(SplitConfig, {"kind": "cross_subject", "train_subjects": "ntu90"})

    config = build(SplitConfig, {"kind": "cross_view", "train_cameras": [1, 2], "val_fraction": 0.25, "val_seed": 3})
    split = apply_split(config, meta)
    plain = cross_view(camera, (1, 2))
    assert summarize(split) == {"train": 60, "val": 20, "test": 40}  # a quarter of the 80 training samples
    assert (split[plain == "test"] == "test").all() and (plain[split == "val"] == "train").all()
    np.testing.assert_array_equal(apply_split(config, meta), split)  # seeded: the same every build
    other = apply_split(build(SplitConfig, {"kind": "cross_view", "train_cameras": [1, 2], "val_fraction": 0.25,
                                            "val_seed": 4}), meta)
    assert not np.array_equal(other, split)
    for bad, message in [
        ({"kind": "cross_view", "val_fraction": 1.0}, r"val_fraction must be in \[0, 1\)"),
        ({"kind": "leave_subjects_out", "val_fraction": 0.1}, "already has validation subjects"),
        ({"kind": "cross_view", "val_fraction": 0.1, "held_out": "val"}, "name the held-out part 'test'"),
    ]:
        with pytest.raises(ConfigError, match=message):
            build(SplitConfig, bad)


def test_shipped_ntu120_config_has_the_official_splits():
    """data_tools/configs/ntu120.yaml: its subject list is the official one, and on the real NTU-120
    sample lists its splits give the official benchmark sizes."""
    from data_tools.build import load_config, shipped_config

    config = load_config(shipped_config("ntu120"))
    assert config.splits["xsub"].subjects() == NTU120_XSUB_TRAIN
    assert config.splits["xset"].kind == "cross_setup"
    folder = shared_path("data", "ntu_rgbd_samples", "metadata", "ntu120")
    meta = {name: np.loadtxt(folder / f"{file}.txt", dtype=np.int64)
            for name, file in (("subject", "performer"), ("camera", "camera"), ("setup", "setup"))}
    assert summarize(apply_split(config.splits["xsub"], meta)) == {"train": 63026, "test": 50919}
    assert summarize(apply_split(config.splits["xset"], meta)) == {"train": 54468, "test": 59477}
    # 106 subjects in all, 53 of them train; setups 1-32.
    assert len(set(meta["subject"].tolist())) == 106 and set(NTU120_XSUB_TRAIN) <= set(meta["subject"].tolist())
    assert set(meta["setup"].tolist()) == set(range(1, 33))


def test_ntu120_builds_on_the_shared_samples(tmp_path):
    from data_tools.build import build_from_yaml, shipped_config
    from jaxshift.dataset import open_dataset

    shared_path("data", "ntu_rgbd_samples", "skeletons")
    result = build_from_yaml(shipped_config("ntu120"), [f"output={tmp_path}/ntu120_{{group}}.h5"], show_progress=False)
    assert result.failures == [] and result.read == 6
    with open_dataset(tmp_path / "ntu120_ntu.h5") as dataset:
        assert len(dataset.info.class_names) == 120 and dataset.info.layout == "ntu"
        by_id = {str(sample_id): index for index, sample_id in enumerate(dataset.sample_ids)}
        xsub = {name: str(dataset.splits["xsub"][index]) for name, index in by_id.items()}
        xset = {name: str(dataset.splits["xset"][index]) for name, index in by_id.items()}
    # P001, P008, P015 are training subjects, P003 is not; S002 and S004 are even setups.
    for sample_id in by_id:
        assert xsub[sample_id] == ("test" if "P003" in sample_id else "train"), sample_id
        assert xset[sample_id] == ("train" if sample_id[:4] in ("S002", "S004") else "test"), sample_id
