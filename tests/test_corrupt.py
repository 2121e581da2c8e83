"""data_tools.corrupt: another dataset's missing patterns, mapped by joint name, drawn per sample id."""

from __future__ import annotations

import json

import numpy as np
import pytest

from data_tools.corrupt import CorruptConfig, corrupt, joint_mapping, main, stretch
from jaxshift.dataset import DatasetInfo, make_sequence, open_dataset, write_dataset
from jaxshift.skeleton import get_layout

BODY, KINECT = get_layout("body"), get_layout("kinect_v1")
KINECT_MAP = {"hip_center": "pelvis", "spine": "pelvis", "shoulder_center": "neck",
              "left_hand": "left_wrist", "right_hand": "right_wrist", "left_foot": "left_ankle",
              "right_foot": "right_ankle"}


def _write(tmp_path):
    rng = np.random.default_rng(0)
    patterns = []
    for index in range(3):
        mask = np.ones((5, 1, BODY.num_joints), bool)
        mask[index:index + 2, 0, BODY.index("left_wrist")] = False
        mask[4, 0, :] = index == 0            # a lost skeleton in the last frame of two patterns
        patterns.append(make_sequence(f"p{index}", rng.normal(size=(5, 1, BODY.num_joints, 3)), mask))
    write_dataset(tmp_path / "patterns.h5", patterns, DatasetInfo("body", 1, ("a",)))
    clean = [make_sequence(f"c{index}", rng.normal(size=(10, 1, KINECT.num_joints, 3)), label=0, camera=1 + index % 2)
             for index in range(6)]
    write_dataset(tmp_path / "clean.h5", clean, DatasetInfo("kinect_v1", 1, ("a",)), {"x": ["train"] * 6})
    return CorruptConfig(str(tmp_path / "clean.h5"), str(tmp_path / "patterns.h5"), str(tmp_path / "out.h5"),
                         KINECT_MAP, seed=4)


def test_joints_are_removed_where_the_drawn_pattern_misses_them(tmp_path) -> None:
    config = _write(tmp_path)
    summary = corrupt(config, show_progress=False)
    mapping = joint_mapping(KINECT, BODY, KINECT_MAP)
    with open_dataset(tmp_path / "patterns.h5") as patterns:
        bank = [s.mask[:, 0] for s in patterns]
    with open_dataset(config.output) as out:
        assert out.splits["x"].tolist() == ["train"] * 6
        for sequence in out:
            matches = [np.array_equal(sequence.mask[:, 0], stretch(p, 10)[:, mapping]) for p in bank]
            assert any(matches)
            assert np.isnan(sequence.joints[~sequence.mask]).all()
    rates = summary["missing_percent_per_joint"]
    assert rates["left_hand"]["from"] == "left_wrist" and rates["left_hand"]["output"] > 0
    assert rates["head"]["output"] == 0.0
    again = tmp_path / "again.h5"
    corrupt(CorruptConfig(config.source, config.patterns, str(again), KINECT_MAP, seed=4), show_progress=False)
    with open_dataset(config.output) as one, open_dataset(again) as two:
        assert all(np.array_equal(a.mask, b.mask) for a, b in zip(one, two))
    assert json.loads((tmp_path / "out_corrupt.json").read_text())["bank_size"] == 3


def test_unmapped_joints_are_named(tmp_path) -> None:
    with pytest.raises(ValueError, match=r"no joint for \['hip_center'"):
        joint_mapping(KINECT, BODY, {})
    with pytest.raises(ValueError, match="not joints of layout 'kinect_v1'"):
        joint_mapping(KINECT, BODY, {"tail": "head"})
    config = _write(tmp_path)
    (tmp_path / "bad.yaml").write_text(f"source: {config.source}\npatterns: {config.patterns}\noutput: {config.output}\n")
    assert main([str(tmp_path / "bad.yaml")]) == 2
