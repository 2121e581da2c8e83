"""The synthetic world: determinism, kinematic realism, handedness, OpenPose-like missing joints
(against the thesis's Table 6.4 via data_tools.stats), sensor rendering, configs and the CLI."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from data_tools import synthesize as synth_cli
from data_tools.lift import Intrinsics, LiftSettings, lift_sequence
from jaxshift.preprocess import is_valid
from data_tools.stats import quality_report
from data_tools.synthetic import HRC_ACTIONS, PRETRAIN_ACTIONS, NoiseConfig, SynthConfig, recordings, takes
from data_tools.synthetic.generator import other_hand_rate, perform, uses_other_hand
from data_tools.synthetic.sensor import joint_noise_std
from jaxshift.config import ConfigError, build, load_yaml
from jaxshift.dataset import open_dataset
from jaxshift.skeleton import get_layout

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "data_tools" / "configs"
WHOLEBODY = get_layout("wholebody")
GROUPS = {name: list(WHOLEBODY.groups[name]) for name in ("body", "left_hand", "right_hand", "hands")}
TINY = {"world": "hrc", "subjects": 2, "left_handed": [], "repetitions": 1, "classes": ["STOP", "WALK", "PICK"]}


@pytest.fixture(scope="module")
def default_hrc(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The default collaborative set, written once by the CLI for every test that needs it."""
    out = tmp_path_factory.mktemp("hrc")
    assert synth_cli.main([str(CONFIGS / "synth_hrc.yaml"), "--out", str(out)]) == 0
    return out / "hrc_wholebody.h5"


def test_same_seed_gives_identical_bytes_and_another_seed_differs(tmp_path: Path) -> None:
    config = build(SynthConfig, TINY)
    first = synth_cli.synthesize(config, tmp_path / "a", show_progress=False).path
    again = synth_cli.synthesize(config, tmp_path / "b", show_progress=False).path
    other = synth_cli.synthesize(dataclasses.replace(config, seed=1), tmp_path / "c", show_progress=False).path
    assert first.read_bytes() == again.read_bytes()
    assert first.read_bytes() != other.read_bytes()
    with open_dataset(first) as one, open_dataset(other) as two:
        assert not np.allclose(one.sequence(0).joints[:5], two.sequence(0).joints[:5], equal_nan=True)


def test_default_hrc_protocol(default_hrc: Path) -> None:
    with open_dataset(default_hrc) as dataset:
        assert len(dataset) == 540
        assert dataset.info.layout == "wholebody" and dataset.info.num_persons == 1
        assert dataset.info.class_names == tuple(action.name for action in HRC_ACTIONS)
        assert sorted(set(dataset.meta["subject"])) == [1, 2, 3, 4, 5, 6]
        assert sorted(set(dataset.meta["replication"])) == [1, 2, 3, 4, 5]
        assert np.all(np.bincount(dataset.labels) == 30)
        frames = dataset.num_frames
        assert 28 <= frames.min() and frames.max() <= 40 and 31 <= frames.mean() <= 34
        sequence = dataset.sequence(0)
        fps = (sequence.num_frames - 1) / (sequence.frame_time[-1] - sequence.frame_time[0])
        assert 5.5 < fps < 7.5
        # Camera frame: the subject stands ~2.5 m along the optical axis, the head above (y down) the pelvis.
        neck = [np.nanmedian(dataset.sequence(i).joints[:, 0, WHOLEBODY.index("neck"), 2]) for i in range(0, 540, 7)]
        assert 2.2 < np.median(neck) < 2.8 and min(neck) > 1.5
        head_y = np.nanmedian(sequence.joints[:, 0, WHOLEBODY.index("head"), 1])
        assert head_y < np.nanmedian(sequence.joints[:, 0, WHOLEBODY.index("pelvis"), 1])
        assert list(dataset.splits["subjects"][dataset.meta["subject"] == 6]) == ["val"] * 90


def test_missing_joint_statistics_near_table_6_4(default_hrc: Path) -> None:
    report = quality_report(default_hrc, split="subjects")
    valid = {group: quality.valid["total"] for group, quality in report.groups.items()}
    # Table 6.4: body 539, left 397 (74 %), right 370 (69 %), hands 235 (44 %), wholebody 234 of 540.
    assert valid["body"] >= 530
    assert 0.62 * 540 <= valid["left_hand"] <= 0.82 * 540
    assert 0.58 * 540 <= valid["right_hand"] <= 0.78 * 540
    assert 0.35 * 540 <= valid["hands"] <= 0.52 * 540
    assert abs(valid["wholebody"] - valid["hands"]) <= 5
    # Fingertips are the most often lost joints of a hand.
    for group in ("left_hand", "right_hand"):
        worst = [name for name, _ in report.groups[group].missing_joints[:3]]
        assert all(name.endswith("tip") for name in worst), worst
    # One hand is often missing while the other is seen.
    with open_dataset(default_hrc) as dataset:
        one_hand = sum(
            is_valid(s.mask, GROUPS["left_hand"]) != is_valid(s.mask, GROUPS["right_hand"]) for s in dataset
        )
    assert one_hand >= 0.4 * 540


def test_bone_lengths_are_constant_up_to_the_noise(default_hrc: Path) -> None:
    clean = build(SynthConfig, {**TINY, "noise": {"body": 0.0, "hand_wrist": 0.0, "hand_knuckle": 0.0,
                                                  "hand_middle": 0.0, "hand_tip": 0.0, "tip_background": 0.0}})
    bones = np.array(WHOLEBODY.bones)
    for recording in recordings(clean):
        joints = recording.joints_true
        lengths = np.linalg.norm(joints[:, bones[:, 0]] - joints[:, bones[:, 1]], axis=-1)
        assert np.max(lengths.std(axis=0)) < 1e-6
    # With the default noise, the spread of a body bone's length is of the order of the joint noise.
    sigma = NoiseConfig().body
    body_bones = bones[(bones[:, 0] < 15) & (bones[:, 1] < 15)]
    spreads = []
    with open_dataset(default_hrc) as dataset:
        for index in range(0, len(dataset), 9):
            joints = dataset.sequence(index).joints[:, 0].astype(np.float64)
            lengths = np.linalg.norm(joints[:, body_bones[:, 0]] - joints[:, body_bones[:, 1]], axis=-1)
            spreads.append(np.nanstd(lengths, axis=0))
    median = np.nanmedian(np.array(spreads))
    assert 0.5 * sigma < median < 2.5 * sigma


def test_noise_grows_from_body_to_fingertips() -> None:
    config = build(SynthConfig, TINY)
    std = joint_noise_std(config.noise)
    kinds = {kind: std[[i for i, name in enumerate(WHOLEBODY.joint_names) if cond(name)]].mean() for kind, cond in {
        "body": lambda n: "_hand_" not in n, "knuckle": lambda n: n.endswith("mcp"), "tip": lambda n: n.endswith("tip"),
    }.items()}
    assert kinds["body"] < kinds["knuckle"] < kinds["tip"]
    residual = {"body": [], "tip": []}
    for recording in recordings(config):
        error = np.linalg.norm(recording.sequence.joints[:, 0] - recording.joints_true, axis=-1)
        residual["body"].append(np.nanmedian(error[:, :15]))
        residual["tip"].append(np.nanmedian(error[:, [i for i, n in enumerate(WHOLEBODY.joint_names) if n.endswith("tip")]]))
    assert np.median(residual["body"]) < np.median(residual["tip"])


def test_left_handed_subject_performs_one_hand_actions_with_the_left_hand() -> None:
    config = build(SynthConfig, {"world": "hrc", "subjects": 4, "left_handed": [3], "repetitions": 2,
                                 "classes": ["STOP", "POINT", "OK/CONFIRM", "REQUIRE"]})
    left, right = WHOLEBODY.index("left_wrist"), WHOLEBODY.index("right_wrist")
    for take in takes(config):
        _, joints, _ = perform(config, take)
        raised = {side: np.ptp(joints[:, joint, 2]) for side, joint in (("left", left), ("right", right))}
        active = "left" if take.subject.subject_id == 3 else "right"
        idle = "right" if active == "left" else "left"
        assert raised[active] > 0.2 and raised[active] > 2.5 * raised[idle], (take, raised)


def test_other_hand_takes_mirror_the_active_hand_at_each_subjects_rate() -> None:
    base = {"world": "hrc", "subjects": 4, "left_handed": [3], "repetitions": 6, "classes": ["STOP", "POINT"]}
    plain = build(SynthConfig, base)
    config = build(SynthConfig, {**base, "other_hand_rate": [0.3, 0.7]})
    rates = [other_hand_rate(config, subject) for subject in range(1, 5)]
    assert all(0.3 <= rate <= 0.7 for rate in rates) and len(set(rates)) == 4
    left, right = WHOLEBODY.index("left_wrist"), WHOLEBODY.index("right_wrist")
    swapped_takes = 0
    for take in takes(config):
        _, joints, _ = perform(config, take)
        _, plain_joints, _ = perform(plain, take)
        swapped = uses_other_hand(config, take)
        swapped_takes += swapped
        raised = {side: np.ptp(joints[:, joint, 2]) for side, joint in (("left", left), ("right", right))}
        dominant = "left" if take.subject.subject_id == 3 else "right"
        active = {"left": "right", "right": "left"}[dominant] if swapped else dominant
        assert raised[active] > 0.2 and raised[active] > 2.5 * min(raised.values()), (take, raised)
        if not swapped:
            # Takes done with the usual hand are exactly the takes of a world without the option.
            np.testing.assert_array_equal(joints, plain_joints)
    assert 0 < swapped_takes < len(takes(config))
    with pytest.raises(ValueError, match="other_hand_rate must be \\[low, high\\]"):
        build(SynthConfig, {**base, "other_hand_rate": [0.5, 0.2]})


def test_pretrain_world_views_subjects_and_splits(tmp_path: Path) -> None:
    config = load_yaml(SynthConfig, CONFIGS / "synth_pretrain.yaml",
                       {"takes_per_class": 2, "classes": ["drink water", "hand waving"]})
    result = synth_cli.synthesize(config, tmp_path, show_progress=False)
    assert len(PRETRAIN_ACTIONS) == 50
    with open_dataset(result.path) as dataset:
        assert len(dataset) == 2 * 2 * 3
        assert sorted(set(dataset.meta["camera"])) == [1, 2, 3]
        assert set(dataset.splits) == {"xsub", "xview", "thesis", "thesis_left"}
        assert set(dataset.splits["xview"][dataset.meta["camera"] == 1]) == {"test"}
        assert set(dataset.splits["xview"][dataset.meta["camera"] != 1]) == {"train"}
        frames = dataset.num_frames
        assert 30 <= frames.min() and frames.max() <= 52
        # The three views of one take see the same motion: same frame count, different coordinates.
        first = [dataset.sequence(i) for i in range(3)]
        assert len({s.num_frames for s in first}) == 1
        assert not np.allclose(first[0].joints, first[1].joints, equal_nan=True)


def test_rendered_depth_lets_lifting_recover_the_joints(tmp_path: Path) -> None:
    config = build(SynthConfig, {**TINY, "classes": ["STOP"], "subjects": 1, "rgbd_sequences": 1,
                                 "camera": {"duration": [0.6, 0.7]}})
    result = synth_cli.synthesize(config, tmp_path, show_progress=False)
    data = np.load(result.rgbd_path)
    truth = data["joints_true"]
    assert data["depth"].dtype == np.uint16 and data["depth"].shape[1:] == (480, 640)
    fx, fy, cx, cy = data["intrinsics"]
    from data_tools.synthetic.sensor import project
    uv = project(truth.astype(np.float64), config.camera)
    joints, mask = lift_sequence(uv, np.ones(truth.shape[:2], bool), data["depth"], Intrinsics(cx, cy, fx, fy),
                                 "wholebody", LiftSettings())
    assert mask.mean() > 0.9
    depth_error = joints[..., 2] - truth[..., 2]
    # Lifting sees the limb's surface: a little in front of the joint centre, never behind the body.
    assert np.nanmedian(np.abs(depth_error[:, :15])) < 0.1
    assert np.nanmedian(depth_error[:, :15]) < 0.0
    assert np.nanmedian(np.abs(depth_error[:, 15:])) < 0.05
    # 2D keypoints stored are the observed joints projected (NaN where missing).
    with open_dataset(result.path) as dataset:
        observed = dataset.sequence(0).mask[:, 0]
    assert np.array_equal(np.isfinite(data["keypoints_2d"][..., 0]), observed)


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("world: hrc\nsubjects: 6\nrepetition: 5\n", "config.yaml:3: field 'repetition': unknown key"),
        ("world: hrc\nclasses: [STOP, JUMP]\n", "classes ['JUMP'] are not in the 'hrc' world"),
        ("world: hrc\nsubjects: 2\nleft_handed: [3]\n", "left_handed lists subjects [3] outside 1..2"),
        ("world: hrc\nmissing:\n  one_hand_poor: 1.5\n", "missing.one_hand_poor must be a probability"),
        ("world: mars\n", "config.yaml:1: field 'world': expected one of 'hrc', 'pretrain'"),
        ("world: hrc\ncamera:\n  distance: [3.0, 2.0]\n", "camera.distance must be an increasing pair"),
    ],
)
def test_config_errors_name_the_field(tmp_path: Path, text: str, expected: str) -> None:
    path = tmp_path / "config.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError) as error:
        load_yaml(SynthConfig, path)
    assert expected in str(error.value)


def test_cli_reports_and_rejects_bad_config(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("world: hrc\nseed: fast\n")
    assert synth_cli.main([str(bad), "--out", str(tmp_path)]) == 2
    assert "bad.yaml:2: field 'seed': expected int" in capsys.readouterr().err
    good = tmp_path / "good.yaml"
    good.write_text("world: hrc\nsubjects: 1\nleft_handed: []\nrepetitions: 1\nclasses: [REST]\n")
    assert synth_cli.main([str(good), "--out", str(tmp_path), "--seed", "4", "--set", "repetitions=2"]) == 0
    printed = capsys.readouterr().out
    assert "hrc_wholebody.h5: 2 sequences, 1 classes" in printed and "seed 4" in printed


def test_within_subset_accuracy_ignores_other_classes() -> None:
    from experiments.learnability import per_class_accuracy, within_accuracy
    from jaxshift.evaluate import Scores

    names = ("WALK", "REST", "STOP")
    # Sample 0 (WALK) is top-1 STOP but WALK beats REST; sample 1 (REST) loses to WALK; sample 2 is STOP.
    scores = Scores(np.array(["a", "b", "c"]), np.array([0, 1, 2]),
                    np.array([[0.3, 0.1, 0.6], [0.5, 0.4, 0.1], [0.1, 0.1, 0.8]]), names)
    assert within_accuracy(scores, ("WALK", "REST")) == (0.5, 2)
    assert per_class_accuracy(scores) == {"WALK": 0.0, "REST": 0.0, "STOP": 1.0}
    with pytest.raises(ValueError, match="POINT"):
        within_accuracy(scores, ("POINT",))
