import json
from pathlib import Path

import numpy as np
import pytest

from conftest import shared_path
from data_tools.stats import main, quality_report, report_groups
from jaxshift.dataset import DatasetError, DatasetInfo, make_sequence, write_dataset
from jaxshift.skeleton import get_layout

WHOLEBODY = get_layout("wholebody")
LEFT_TIP = WHOLEBODY.index("left_hand_index_tip")
RIGHT_WRIST = WHOLEBODY.index("right_hand_wrist")


@pytest.fixture
def known(tmp_path: Path) -> Path:
    """A: 4 complete frames. B: 4 frames, left index tip lost in frames 0-1, nobody seen in frame 3.
    C: 2 frames, right wrist lost in frame 0. Split: A, C train; B val."""
    rng = np.random.default_rng(0)
    a = rng.normal(size=(4, 1, 39, 3))
    b = rng.normal(size=(4, 1, 39, 3))
    b[[0, 1], 0, LEFT_TIP] = np.nan
    b[3] = np.nan
    c = rng.normal(size=(2, 1, 39, 3))
    c[0, 0, RIGHT_WRIST] = np.nan
    sequences = [make_sequence(name, joints, label=0) for name, joints in zip("ABC", (a, b, c))]
    info = DatasetInfo("wholebody", 1, ("X",))
    return write_dataset(tmp_path / "known.h5", sequences, info, {"subjects": ["train", "val", "train"]})


def test_figures_on_known_missing_patterns(known):
    report = quality_report(known, split="subjects")
    assert report.num_sequences == 3 and report.msps == pytest.approx(3.0)  # 4 + 3 + 2 skeletons
    groups = report.groups
    assert list(groups) == ["wholebody", "body", "hands", "left_hand", "right_hand"]
    assert groups["wholebody"].mzj == pytest.approx(100 * 3 / (9 * 39))
    assert groups["left_hand"].mzj == pytest.approx(100 * 2 / (9 * 12))
    assert groups["right_hand"].mzj == pytest.approx(100 * 1 / (9 * 12))
    assert groups["body"].mzj == 0.0
    assert groups["body"].mfsf == pytest.approx(100 * (1 + 0.75 + 1) / 3)
    assert groups["left_hand"].mfsf == pytest.approx(100 * (1 + 0.25 + 1) / 3)
    assert groups["right_hand"].mfsf == pytest.approx(100 * (1 + 0.75 + 0.5) / 3)
    assert groups["body"].valid == {"train": 1, "val": 1, "total": 2}
    assert groups["right_hand"].valid == {"train": 1, "val": 1, "total": 2}
    assert groups["left_hand"].valid == {"train": 1, "val": 0, "total": 1}
    assert groups["wholebody"].valid["total"] == groups["hands"].valid["total"] == 1
    assert groups["left_hand"].missing_joints[0] == ("left_hand_index_tip", pytest.approx(100 * 2 / 9))
    assert groups["wholebody"].missing_joints[1][0] == "right_hand_wrist"
    assert quality_report(known, min_complete_frames=2).groups["left_hand"].valid == {"total": 2}


def test_cli_prints_and_writes_json_and_markdown(known, tmp_path, capsys):
    assert main([str(known), "--split", "subjects", "--out", str(tmp_path / "q"), "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "MSPS 3.00" in out and "valid train" in out and "left_hand_index_tip 22.22%" in out
    data = json.loads((tmp_path / "q" / "known_quality.json").read_text())
    assert data["groups"]["body"]["valid"] == {"train": 1, "val": 1, "total": 2}
    assert data["groups"]["left_hand"]["missing_joints"][0]["joint"] == "left_hand_index_tip"
    markdown = (tmp_path / "q" / "known_quality.md").read_text()
    assert "| left_hand | 12 |" in markdown


def test_bad_input_is_a_clear_error(known, tmp_path, capsys):
    with pytest.raises(DatasetError, match="no split 'xsub'; the file has: subjects"):
        quality_report(known, split="xsub")
    with pytest.raises(DatasetError, match="no joint group 'feet'"):
        quality_report(known, groups=["feet"])
    assert main([str(tmp_path / "absent.h5"), "--quiet"]) == 2
    assert "absent.h5: no such dataset file" in capsys.readouterr().err


def test_default_groups_per_layout():
    assert report_groups(get_layout("ntu")) == ["ntu", "body"]
    assert report_groups(get_layout("body")) == ["body"]
    assert report_groups(get_layout("hands")) == ["hands", "left_hand", "right_hand"]


def test_stats_of_real_ntu_samples(tmp_path):
    from data_tools.readers import READERS

    source = READERS["ntu"](shared_path("data", "ntu_rgbd_samples", "skeletons"))
    path = write_dataset(tmp_path / "ntu.h5", list(source.sequences), source.info)
    report = quality_report(path)
    assert report.num_sequences == 6
    # 103 + 82 + 2 * 70 + 100 + 71 + 124 skeletons: the two-person sample has both bodies in every frame.
    assert report.msps == pytest.approx((103 + 82 + 140 + 100 + 71 + 124) / 6)
    assert report.groups["ntu"].valid["total"] == 6


def test_a_noise_body_does_not_make_frames_incomplete(tmp_path):
    joints = np.random.default_rng(1).normal(size=(6, 2, 39, 3))
    joints[1:, 1] = np.nan  # second body seen in one frame only
    path = write_dataset(tmp_path / "two.h5", [make_sequence("a", joints)], DatasetInfo("wholebody", 2, ("X",)))
    report = quality_report(path)
    assert report.msps == 7.0 and report.groups["body"].mfsf == 100.0
    assert quality_report(path, min_person_share=0.0).groups["body"].mfsf == pytest.approx(100 / 6)
