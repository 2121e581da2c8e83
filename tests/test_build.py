import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from conftest import shared_path
from data_tools.build import BuildConfig, BuildError, build_datasets, load_config, main, shipped_config
from data_tools.readers import READERS
from data_tools.readers.common import SourceData
from jaxshift.config import ConfigError, build
from jaxshift.dataset import DatasetInfo, make_sequence, open_dataset, write_dataset
from jaxshift.skeleton import JOINT_GROUPS, get_layout

WHOLEBODY = get_layout("wholebody")
LEFT = list(WHOLEBODY.groups["left_hand"])
RIGHT = list(WHOLEBODY.groups["right_hand"])
CONFIGS = Path(__file__).resolve().parents[1] / "data_tools" / "configs"


def _person(rng: np.random.Generator, frames: int) -> np.ndarray:
    joints = rng.normal(scale=0.3, size=(frames, 1, 39, 3)) + np.array([0.0, 0.0, 1.2])
    for joint, position in {1: (0, 0, 1.5), 8: (0, 0, 1.0), 5: (-0.2, 0, 1.45), 2: (0.2, 0, 1.45)}.items():
        joints[:, 0, joint] = position
    return joints + np.array([0.0, 0.0, 2.5])


def _raw_sequences() -> list:
    """Subjects 1-7, 2 classes. Missing: s2 lacks the left hand in all but 2 frames, s3 lacks the
    right hand everywhere, s4 has only 2 frames."""
    rng = np.random.default_rng(0)
    sequences = []
    for index, subject in enumerate([1, 2, 3, 4, 5, 6, 7]):
        frames = 2 if subject == 4 else 9
        joints = _person(rng, frames)
        if subject == 2:
            joints[2:, 0, LEFT[3]] = np.nan
        if subject == 3:
            joints[:, 0, RIGHT] = np.nan
        sequences.append(
            make_sequence(
                f"s{subject}", joints, frame_time=np.arange(frames) / 6.5, label=index % 2,
                subject=subject, camera=1 + index % 3, replication=1,
            )
        )
    return sequences


@pytest.fixture
def raw_file(tmp_path: Path) -> Path:
    info = DatasetInfo("wholebody", 1, ("WALK", "STOP"), "test world")
    return write_dataset(tmp_path / "raw.h5", _raw_sequences(), info)


def _config(raw_path: Path, out: Path, **extra) -> BuildConfig:
    data = {
        "source": {"path": str(raw_path)},
        "output": str(out / "hrc_{group}.h5"),
        "groups": list(JOINT_GROUPS),
        "preprocess": {"num_frames": 8},
        "splits": {"subjects": {"kind": "leave_subjects_out"}},
    }
    data.update(extra)
    return build(BuildConfig, data)


def test_build_writes_one_complete_fixed_length_dataset_per_group(raw_file, tmp_path):
    result = build_datasets(_config(raw_file, tmp_path), show_progress=False)
    kept = {group: result.groups[group].kept for group in JOINT_GROUPS}
    assert kept == {"wholebody": 4, "body": 6, "hands": 4, "left_hand": 5, "right_hand": 5}
    assert result.groups["left_hand"].dropped == {"fewer than 3 complete frames": 2}
    assert result.read == 7 and result.failures == []
    for group in JOINT_GROUPS:
        with open_dataset(tmp_path / f"hrc_{group}.h5") as dataset:
            assert dataset.info.layout == group and dataset.info.class_names == ("WALK", "STOP")
            assert (dataset.num_frames == 8).all()
            sequences = list(dataset)
            assert all(s.mask.all() and np.isfinite(s.joints).all() for s in sequences)
            by_subject = dict(zip(dataset.meta["subject"].tolist(), dataset.splits["subjects"].tolist()))
            assert all(by_subject[s] == ("val" if s == 6 else "" if s == 7 else "train") for s in by_subject)
    with open_dataset(tmp_path / "hrc_body.h5") as body:
        np.testing.assert_allclose(body.sequence(0).joints[:, 0, 1], 0.0, atol=1e-6)
        assert body.sample_ids.tolist() == ["s1", "s2", "s3", "s5", "s6", "s7"]
    summary = result.summary()
    assert "left_hand        5 kept       2 dropped" in summary
    assert "split subjects: unused 1, train 3, val 1" in summary
    assert "bad files skipped: 0" in summary


def test_build_is_deterministic(raw_file, tmp_path):
    for name in ("a", "b"):
        build_datasets(_config(raw_file, tmp_path / name, groups=["body"]), show_progress=False)
    with open_dataset(tmp_path / "a" / "hrc_body.h5") as a, open_dataset(tmp_path / "b" / "hrc_body.h5") as b:
        for first, second in zip(a, b):
            np.testing.assert_array_equal(first.joints, second.joints)


def test_exclude_classes_renumbers_labels(raw_file, tmp_path):
    result = build_datasets(_config(raw_file, tmp_path, groups=["body"], exclude_classes=["WALK"]), show_progress=False)
    assert result.excluded == 4 and result.groups["body"].kept == 2
    with open_dataset(tmp_path / "hrc_body.h5") as dataset:
        assert dataset.info.class_names == ("STOP",) and dataset.labels.tolist() == [0, 0]
    with pytest.raises(BuildError, match="exclude_classes: excluded class 'A051'"):
        build_datasets(_config(raw_file, tmp_path, exclude_classes=["A051"]), show_progress=False)


def test_reader_source_failures_are_skipped_and_listed(monkeypatch, tmp_path):
    failures: list[tuple[str, str]] = []

    def read_fake(path, *, bad: int = 1):
        def stream():
            for sequence in _raw_sequences()[:3]:
                yield sequence
            for number in range(bad):
                failures.append((f"{path}/broken{number}.json", f"{path}/broken{number}.json: line 3: expected a number"))
        return SourceData(DatasetInfo("wholebody", 1, ("WALK", "STOP")), stream(), failures)

    monkeypatch.setitem(READERS, "fake", read_fake)
    wrong = _config(Path("in"), tmp_path, source={"format": "fake", "path": "in", "options": {"worse": 2}})
    with pytest.raises(BuildError, match="source.options: .*'worse'.* for reader 'fake'; it accepts: bad"):
        build_datasets(wrong, show_progress=False)
    config = _config(Path("in"), tmp_path, groups=["body"], source={"format": "fake", "path": "in", "options": {"bad": 2}})
    result = build_datasets(config, show_progress=False)
    assert result.groups["body"].kept == 3
    summary = result.summary()
    assert "bad files skipped: 2" in summary and "in/broken1.json: line 3: expected a number" in summary


def test_config_errors_name_the_field(raw_file, tmp_path):
    with pytest.raises(BuildError, match="groups: layout 'wholebody' has no joint group 'feet'"):
        build_datasets(_config(raw_file, tmp_path, groups=["feet"]), show_progress=False)
    with pytest.raises(ConfigError, match="must contain \\{group\\}"):
        _config(raw_file, tmp_path, output=str(tmp_path / "x.h5"))
    with pytest.raises(BuildError, match="source.format: unknown source format 'kinect'"):
        build_datasets(_config(raw_file, tmp_path, source={"format": "kinect", "path": "x"}), show_progress=False)
    with pytest.raises(BuildError, match="preprocess.normalize: normalize: ntu needs joints"):
        build_datasets(_config(raw_file, tmp_path, preprocess={"normalize": "ntu"}), show_progress=False)
    bad_yaml = tmp_path / "bad.yaml"
    bad_yaml.write_text("source:\n  path: raw.h5\noutput: out.h5\npreprocess:\n  frames: 8\n")
    with pytest.raises(ConfigError, match=r"bad.yaml:5: field 'preprocess.frames': unknown key"):
        load_config(bad_yaml)


def test_cli_runs_prints_a_summary_and_reports_bad_input(raw_file, tmp_path, capsys):
    config_path = tmp_path / "build.yaml"
    config_path.write_text(
        yaml.safe_dump({"source": {"path": str(raw_file)}, "output": str(tmp_path / "out_{group}.h5"),
                        "groups": ["body"], "preprocess": {"num_frames": 4}})
    )
    summary_json = tmp_path / "summary.json"
    assert main([str(config_path), "--quiet", "--set", "preprocess.num_frames=12", "--summary-json", str(summary_json)]) == 0
    assert "body             6 kept" in capsys.readouterr().out
    summary = json.loads(summary_json.read_text())
    assert summary["groups"]["body"]["kept"] == 6
    assert summary["groups"]["body"]["dropped"] == {"fewer than 3 complete frames": 1}
    with open_dataset(tmp_path / "out_body.h5") as dataset:
        assert (dataset.num_frames == 12).all()
    assert main([str(config_path), "--quiet", "--set", f"source.path={tmp_path / 'nothing.h5'}"]) == 2
    assert "nothing.h5: no such dataset file" in capsys.readouterr().err
    missing_dir = tmp_path / "no_skeletons"
    assert main([str(config_path), "--quiet", "--set", "source.format=ntu", "--set", f"source.path={missing_dir}"]) == 2
    assert str(missing_dir) in capsys.readouterr().err
    with pytest.raises(SystemExit) as caught:
        main(["--help"])
    assert caught.value.code == 0 and "--set" in capsys.readouterr().out


def test_shipped_config_lookup():
    assert shipped_config("hrc_groups") == CONFIGS / "hrc_groups.yaml"
    with pytest.raises(BuildError, match="no shipped build config 'hrc'; known: hrc_groups, ntu60, "):
        shipped_config("hrc")


def test_shipped_configs_load():
    configs = {path.stem: load_config(path) for path in CONFIGS.glob("*.yaml") if not path.stem.startswith("synth_")}
    assert {"hrc_groups", "pretrain_groups", "nw_ucla"} <= set(configs)
    assert configs["hrc_groups"].preprocess.num_frames == 32
    assert set(configs["pretrain_groups"].splits) == {"xsub", "xview", "thesis", "thesis_left"}
    assert configs["nw_ucla"].preprocess.min_complete_frames == 1
    assert configs["nw_ucla"].preprocess.num_frames % 4 == 0


def test_build_real_ntu_samples(tmp_path):
    folder = shared_path("data", "ntu_rgbd_samples", "skeletons")
    config = build(BuildConfig, {
        "source": {"format": "ntu", "path": str(folder)},
        "output": str(tmp_path / "ntu_{group}.h5"),
        "groups": ["ntu", "body"],
        "preprocess": {"num_frames": 16},
        "splits": {"xsub": {"kind": "cross_subject"}, "xview": {"kind": "cross_view"}},
    })
    result = build_datasets(config, show_progress=False)
    assert result.read == 6 and result.failures == []
    with open_dataset(tmp_path / "ntu_body.h5") as dataset:
        subjects = dict(zip(dataset.meta["subject"].tolist(), dataset.splits["xsub"].tolist()))
        assert subjects[1] == subjects[8] == subjects[15] == "train" and subjects[3] == "test"
        for sequence in dataset:
            present = sequence.mask.any(axis=(0, 2))
            assert sequence.mask[:, present].all()
            np.testing.assert_allclose(sequence.joints[:, 0, 1], 0.0, atol=1e-5)


def test_raw_build_keeps_frames_and_missing_joints(raw_file, tmp_path):
    result = build_datasets(_config(raw_file, tmp_path, groups=["left_hand"], raw=True), show_progress=False)
    assert result.groups["left_hand"].kept == 7 and not result.groups["left_hand"].dropped
    with open_dataset(tmp_path / "hrc_left_hand.h5") as dataset:
        assert dataset.num_frames.tolist() == [9, 9, 9, 2, 9, 9, 9]
        assert not dataset.sequence(1).mask[2:, 0, 3].any()
        assert "raw (no preprocessing)" in dataset.info.source


def test_nw_ucla_builds_the_standard_cross_view_protocol(tmp_path):
    folder = shared_path("data", "nw_ucla", "all_sqe")
    config = load_config(CONFIGS / "nw_ucla.yaml", [f"source.path={folder}", f"output={tmp_path / 'ucla.h5'}"])
    result = build_datasets(config, show_progress=False)
    assert result.read == 1484 and result.failures == [] and not result.groups["kinect_v1"].dropped
    assert result.groups["kinect_v1"].split_counts["xview"] == {"train": 1020, "test": 464}
    with open_dataset(tmp_path / "ucla.h5") as dataset:
        assert dataset.info.layout == "kinect_v1" and len(dataset.info.class_names) == 10
        assert (dataset.num_frames == 52).all()
        first = dataset.sequence(0)
        np.testing.assert_allclose(first.joints[0, 0, get_layout("kinect_v1").index("shoulder_center")], 0.0, atol=1e-6)


def test_sequences_that_do_not_fit_the_source_are_bad_input(monkeypatch, tmp_path):
    good = _raw_sequences()[0]
    short = make_sequence("short", np.zeros((4, 1, 15, 3)), source_file="short.json")
    unknown_class = make_sequence("label", good.joints, label=5, source_file="label.json")

    def read_mixed(path):
        return SourceData(DatasetInfo("wholebody", 1, ("WALK", "STOP")), iter([good, short, unknown_class]))

    monkeypatch.setitem(READERS, "mixed", read_mixed)
    config = _config(Path("in"), tmp_path, groups=["body"], source={"format": "mixed", "path": "in"})
    result = build_datasets(config, show_progress=False)
    assert result.groups["body"].kept == 1
    assert result.failures == [
        ("short.json", "sample 'short': has M=1, V=15; the source declares M=1, V=39 (layout 'wholebody')"),
        ("label.json", "sample 'label': label 5 outside 0..1"),
    ]
