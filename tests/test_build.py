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
    with pytest.raises(BuildError, match="no shipped build config 'hrc'; known: hrc_groups, ntu120, ntu60, "):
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


def _pyskl_source(tmp_path: Path) -> Path:
    """A PYSKL pickle: annotations 0 and 3 good; 1 has string scores, 2 a coordinate beyond float32."""
    import pickle

    rng = np.random.default_rng(3)
    annotations = [{"frame_dir": f"S001C001P00{index}R001A001", "label": 0, "total_frames": 4,
                    "keypoint": rng.normal(size=(1, 4, 25, 3)) + 3.0} for index in range(4)]
    annotations[1]["keypoint_score"] = np.full((1, 4, 25), "0.9")
    annotations[2]["keypoint"][0, 3, 11, 0] = 1e39
    path = tmp_path / "ann.pkl"
    with open(path, "wb") as handle:
        pickle.dump({"split": {}, "annotations": annotations}, handle)
    return path


def _pyskl_config(tmp_path: Path, name: str) -> Path:
    config_path = tmp_path / f"{name}.yaml"
    config_path.write_text(yaml.safe_dump({
        "source": {"format": "pyskl", "path": str(_pyskl_source(tmp_path))},
        "output": str(tmp_path / f"{name}_{{group}}.h5"), "groups": ["ntu"], "raw": True,
    }))
    return config_path


def test_a_partial_build_writes_the_good_files_and_exits_3(tmp_path, capsys):
    summary_json = tmp_path / "summary.json"
    assert main([str(_pyskl_config(tmp_path, "partial")), "--quiet", "--summary-json", str(summary_json)]) == 3
    out = capsys.readouterr().out
    assert "bad files skipped: 2; the datasets were written without them (exit status 3" in out
    assert "annotations[1] ('S001C001P001R001A001').keypoint_score: expected numbers, got dtype <U3" in out
    assert "annotations[2] ('S001C001P002R001A001'), frame 3 (0-based), person 0, joint 11" in out
    with open_dataset(tmp_path / "partial_ntu.h5") as dataset:
        assert dataset.sample_ids.tolist() == ["S001C001P000R001A001", "S001C001P003R001A001"]
    summary = json.loads(summary_json.read_text())
    assert summary["written"] is True and summary["exit_status"] == 3
    assert [entry["file"] for entry in summary["bad_files"]] == [f"{tmp_path / 'ann.pkl'}[1]", f"{tmp_path / 'ann.pkl'}[2]"]


def test_strict_lists_every_bad_file_writes_nothing_and_exits_2(tmp_path, capsys):
    config_path = _pyskl_config(tmp_path, "strict")
    assert main([str(config_path), "--quiet", "--strict"]) == 2
    captured = capsys.readouterr()
    assert "bad files: 2; --strict: nothing written" in captured.out and "(not written: " in captured.out
    assert "error: --strict: 2 bad source files (listed above); nothing written" in captured.err
    assert not (tmp_path / "strict_ntu.h5").exists()
    result = build_datasets(load_config(config_path), strict=True, show_progress=False)
    assert not result.written and result.exit_status == 2 and len(result.failures) == 2


def test_strict_build_of_good_files_writes_and_exits_0(raw_file, tmp_path, capsys):
    config_path = tmp_path / "good.yaml"
    config_path.write_text(yaml.safe_dump({"source": {"path": str(raw_file)}, "output": str(tmp_path / "good_{group}.h5"),
                                           "groups": ["body"], "preprocess": {"num_frames": 4}}))
    assert main([str(config_path), "--quiet", "--strict"]) == 0
    assert (tmp_path / "good_body.h5").exists() and "bad files skipped: 0" in capsys.readouterr().out


@pytest.mark.parametrize("option, value, expected", [
    ("max_persons", "two", "source.options.max_persons: got 'two'; expected an integer or null (reader 'pyskl')"),
    ("max_persons", "0", "source.options.max_persons: got 0; expected an integer >= 1 (reader 'pyskl')"),
    ("layout", "foo", "source.options.layout: got 'foo'; expected one of 'body', 'hand', 'hands', 'kinect_v1', "),
])
def test_reader_options_are_checked_before_the_build_starts(tmp_path, capsys, option, value, expected):
    config_path = _pyskl_config(tmp_path, "options")
    assert main([str(config_path), "--quiet", "--set", f"source.options.{option}={value}"]) == 2
    assert expected in capsys.readouterr().err
    assert not (tmp_path / "options_ntu.h5").exists()


def test_an_unexpected_exception_for_one_sequence_is_listed_and_the_rest_is_built(raw_file, tmp_path, monkeypatch):
    import data_tools.build as build_module

    real = build_module.preprocess

    def failing(sequence, *args, **kwargs):
        if sequence.sample_id == "s5" and args[1] == "hands":  # after its body sample was made
            raise ZeroDivisionError("float division by zero")
        return real(sequence, *args, **kwargs)

    monkeypatch.setattr(build_module, "preprocess", failing)
    result = build_datasets(_config(raw_file, tmp_path, groups=["body", "hands"]), show_progress=False)
    assert result.failures == [("s5", "s5 (sample 's5'): unexpected ZeroDivisionError: float division by zero "
                                      "(no reader check caught this input; please report it with the file)")]
    assert result.exit_status == 3
    for group in ("body", "hands"):  # the failing sample is in no group, not in the groups before the failure
        with open_dataset(tmp_path / f"hrc_{group}.h5") as dataset:
            assert "s5" not in dataset.sample_ids.tolist()


def test_help_documents_strict_and_the_exit_statuses(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    out = " ".join(capsys.readouterr().out.split())
    assert "--strict fail on any bad source file" in out
    assert "exit status: 0 every source file was read; 3 written, but the bad files the summary lists were skipped; 2" in out


def test_a_source_of_only_bad_files_writes_nothing_and_exits_2(tmp_path, capsys):
    import pickle

    path = _pyskl_source(tmp_path)
    with open(path, "rb") as handle:
        document = pickle.load(handle)
    document["annotations"] = document["annotations"][1:3]  # only the two bad ones
    with open(path, "wb") as handle:
        pickle.dump(document, handle)
    config_path = tmp_path / "bad.yaml"
    config_path.write_text(yaml.safe_dump({"source": {"format": "pyskl", "path": str(path)},
                                           "output": str(tmp_path / "bad_{group}.h5"), "groups": ["ntu"], "raw": True}))
    assert main([str(config_path), "--quiet"]) == 2
    captured = capsys.readouterr()
    assert "bad files: 2; no source file could be read: nothing written" in captured.out
    assert "error: no source file could be read: 2 bad source files" in captured.err
    assert not (tmp_path / "bad_ntu.h5").exists()


def test_depth_lifting_options_are_one_mapping_and_the_old_flat_keys_say_the_new_spelling(tmp_path):
    frames = tmp_path / "clip"
    frames.mkdir()
    (frames / "clip_000000000000_keypoints.json").write_text('{"people": []}')
    np.save(tmp_path / "depth.npy", np.zeros((1, 4, 4), np.uint16))

    def build_with(options: dict):
        source = {"format": "openpose", "path": str(frames), "options": options}
        return build_datasets(_config(Path("in"), tmp_path, groups=["body"], source=source), show_progress=False)

    depth = {"images": str(tmp_path / "depth.npy"), "intrinsics": [2, 2, 5, 5]}
    with pytest.raises(BuildError, match=r"^source\.options\.depth\.intrinsics: got \[1, 2\]; expected \(cx, cy, fx, fy\)"):
        build_with({"depth": {**depth, "intrinsics": [1, 2]}})
    with pytest.raises(BuildError, match=r"^source\.options\.depth\.body_window: got 2; expected an odd number"):
        build_with({"depth": {**depth, "body_window": 2}})
    with pytest.raises(BuildError, match=r"^source\.options\.intrinsics: got \[2, 2, 5, 5\]; expected no such option any "
                       r"more; it is spelled depth\.intrinsics, inside the option depth \(depth: \{images: PATH"):
        build_with({"depth": depth["images"], "intrinsics": depth["intrinsics"]})
    with pytest.raises(BuildError, match=r"^source\.options\.depth: got '.*depth\.npy'; expected a mapping"):
        build_with({"depth": depth["images"]})
    # The mapping itself is accepted: the build gets past the options to the clip, in which nobody was seen.
    result = build_with({"depth": depth})
    assert not result.written and "no joint observed" in result.failures[0][1]
