import dataclasses

import numpy as np
import pytest

from jaxshift.dataset import make_sequence
from jaxshift.gaps import GapConfig, fill_gaps, group_anchor, interpolate_gaps
from jaxshift.skeleton import get_layout

WHOLEBODY = get_layout("wholebody")


def _track(frames: int = 10) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One person, two joints moving along straight lines at different speeds."""
    time = np.array([0.0, 0.1, 0.2, 0.4, 0.5, 0.6, 0.9, 1.0, 1.1, 1.2])[:frames]
    joints = np.zeros((frames, 1, 2, 3), np.float32)
    joints[:, 0, 0] = np.stack([time, 2 * time, -time], axis=1)
    joints[:, 0, 1] = np.stack([1 + 3 * time, time ** 0, 0 * time], axis=1)
    return joints, np.ones((frames, 1, 2), bool), time


def test_interior_gaps_up_to_max_gap_are_interpolated_over_time() -> None:
    truth, mask, time = _track()
    mask[3:5, 0, 0] = False          # 2 frames, uneven timestamps around them
    mask[6:9, 0, 1] = False          # 3 frames: longer than max_gap
    joints = np.where(mask[..., None], truth, np.nan)
    filled_joints, filled = interpolate_gaps(joints, mask, time, max_gap=2)
    np.testing.assert_allclose(filled_joints[3:5, 0, 0], truth[3:5, 0, 0], rtol=1e-6)
    assert filled[3:5, 0, 0].all() and filled.sum() == 2
    assert np.isnan(filled_joints[6:9, 0, 1]).all()
    np.testing.assert_array_equal(filled_joints[mask], truth[mask])


def test_edges_are_never_extrapolated_and_zero_gap_changes_nothing() -> None:
    truth, mask, time = _track()
    mask[:2, 0, 0] = False
    mask[-1, 0, 1] = False
    joints = np.where(mask[..., None], truth, np.nan)
    _, filled = interpolate_gaps(joints, mask, time, max_gap=5)
    assert not filled.any()
    sequence = make_sequence("s", joints, mask, time)
    same, none = fill_gaps(sequence, WHOLEBODY, GapConfig(max_gap=0, max_hand_gap=0))
    assert same is sequence and not none.any()


def _wholebody_with_rigid_hand(frames: int = 12) -> tuple[np.ndarray, np.ndarray]:
    """A left body wrist moving in a circle and a left hand rigidly attached to it."""
    rng = np.random.default_rng(0)
    joints = rng.normal(size=(frames, 1, 39, 3)).astype(np.float32)
    angle = np.linspace(0, np.pi, frames)
    anchor = group_anchor(WHOLEBODY, "left_hand")
    joints[:, 0, anchor] = np.stack([np.cos(angle), np.sin(angle), 0 * angle], axis=1)
    hand_offsets = rng.normal(scale=0.05, size=(12, 3)).astype(np.float32)
    hand = list(WHOLEBODY.groups["left_hand"])
    joints[:, 0, hand] = joints[:, 0, anchor][:, None] + hand_offsets
    return joints, np.ones((frames, 1, 39), bool)


def test_the_left_hand_hangs_from_the_body_left_wrist() -> None:
    assert WHOLEBODY.joint_names[group_anchor(WHOLEBODY, "left_hand")] == "left_wrist"
    assert WHOLEBODY.joint_names[group_anchor(WHOLEBODY, "right_hand")] == "right_wrist"
    with pytest.raises(ValueError, match="does not hang"):
        group_anchor(WHOLEBODY, "wholebody")


def test_a_briefly_lost_hand_follows_its_wrist_and_is_flagged() -> None:
    truth, mask = _wholebody_with_rigid_hand()
    hand = list(WHOLEBODY.groups["left_hand"])
    mask[4:9, 0, hand] = False       # the hand is lost for 5 frames while the wrist moves on
    mask[:2, 0, hand] = False        # and appears late
    sequence = make_sequence("s", truth, mask, np.arange(12) / 30.0)
    filled_sequence, filled = fill_gaps(sequence, WHOLEBODY, GapConfig(max_gap=2, max_hand_gap=5))
    lost = np.zeros_like(mask)
    lost[4:9, 0, hand] = lost[:2, 0, hand] = True
    np.testing.assert_array_equal(filled, lost)
    np.testing.assert_allclose(filled_sequence.joints[lost], truth[lost], atol=1e-6)
    assert filled_sequence.mask.all()


def test_a_hand_is_not_attached_where_its_wrist_is_missing_or_too_far() -> None:
    truth, mask = _wholebody_with_rigid_hand()
    hand = list(WHOLEBODY.groups["left_hand"])
    anchor = group_anchor(WHOLEBODY, "left_hand")
    mask[2:10, 0, hand] = False       # 8 frames lost: only 2 next to each observation are re-attached
    mask[5, 0, anchor] = False        # the wrist is missing too in one frame, and not interpolated
    sequence = make_sequence("s", truth, mask, np.arange(12) / 30.0)
    out, filled = fill_gaps(sequence, WHOLEBODY, GapConfig(max_gap=0, max_hand_gap=2))
    assert filled[2:4, 0, hand].all() and filled[8:10, 0, hand].all()
    assert not filled[4:8].any() and not out.mask[4:8, 0, hand].any()
    assert np.isnan(out.joints[4:8, 0, hand]).all()


def test_the_interpolated_wrist_carries_the_hand() -> None:
    truth, mask = _wholebody_with_rigid_hand()
    hand = list(WHOLEBODY.groups["left_hand"])
    anchor = group_anchor(WHOLEBODY, "left_hand")
    mask[6, 0, hand + [anchor]] = False
    time = np.arange(12) / 30.0
    # A wrist on a straight line makes the interpolation exact.
    truth[:, 0, anchor] = np.stack([time, 0 * time, 0 * time], axis=1)
    truth[:, 0, hand] = truth[:, 0, anchor][:, None] + 0.01
    out, filled = fill_gaps(make_sequence("s", truth, mask, time), WHOLEBODY, GapConfig(max_gap=1))
    assert filled[6, 0, hand + [anchor]].all()
    np.testing.assert_allclose(out.joints[6, 0, hand], truth[6, 0, hand], atol=1e-6)


def test_bad_settings_and_times_are_refused() -> None:
    for bad in (-1, 1.5, True):
        with pytest.raises(ValueError, match="max_gap must be an int"):
            GapConfig(max_gap=bad)
    with pytest.raises(ValueError, match="max_hand_gap"):
        GapConfig(max_hand_gap=-2)
    truth, mask = _wholebody_with_rigid_hand(4)
    sequence = make_sequence("s7", truth, mask, np.array([0.0, 0.1, 0.1, 0.2]))
    with pytest.raises(ValueError, match="sample 's7': frame_time must increase"):
        fill_gaps(sequence, WHOLEBODY, GapConfig(max_gap=1))
    assert dataclasses.replace(GapConfig(max_gap=3), max_hand_gap=None).hand_gap == 3


# ------------------------------------------------------------------ in preprocessing and the build


def _lost_hand_sequence(sample_id: str = "s") -> tuple:
    """A wholebody recording whose left hand is lost in frames 1-4 of 6 (2 complete frames only)."""
    truth, mask = _wholebody_with_rigid_hand(6)
    hand = list(WHOLEBODY.groups["left_hand"])
    mask[1:5, 0, hand] = False
    return make_sequence(sample_id, truth, mask, np.arange(6) / 10.0, label=0, subject=1), hand


def test_preprocess_fills_first_and_carries_the_filled_flags_to_the_sample() -> None:
    from jaxshift.preprocess import InvalidSequence, PreprocessConfig, preprocess

    sequence, _ = _lost_hand_sequence()
    with pytest.raises(InvalidSequence, match="2 of 6 frames have a complete 'left_hand' group"):
        preprocess(sequence, WHOLEBODY, "left_hand", PreprocessConfig(num_frames=11))
    sample = preprocess(sequence, WHOLEBODY, "left_hand", PreprocessConfig(num_frames=11, gaps=GapConfig(max_gap=4)))
    assert sample.mask.all()
    # 11 output frames over 6 inputs: frames 0 and 10 are inputs 0 and 5 (measured); 1 lies between
    # inputs 0 and 1, where input 1 was filled, so it is flagged; 2..8 lie within filled inputs.
    frames_flagged = sample.filled[:, 0].all(axis=-1)
    np.testing.assert_array_equal(frames_flagged, [False] + [True] * 9 + [False])
    plain = preprocess(make_sequence("c", *_wholebody_with_rigid_hand(6), np.arange(6) / 10.0), WHOLEBODY,
                       "left_hand", PreprocessConfig(num_frames=11, gaps=GapConfig(max_gap=4)))
    assert not plain.filled.any()  # nothing to fill: nothing flagged


def test_partial_samples_keep_their_missing_joints_missing() -> None:
    from jaxshift.preprocess import InvalidSequence, PreprocessConfig, preprocess

    truth, mask = _wholebody_with_rigid_hand(6)
    hand = list(WHOLEBODY.groups["left_hand"])
    mask[1:5, 0, hand[3:]] = False                     # the fingers are lost, the hand root stays
    sample = preprocess(make_sequence("p", truth, mask, np.arange(6) / 10.0), WHOLEBODY, "left_hand",
                        PreprocessConfig(num_frames=6, partial=True))
    np.testing.assert_array_equal(sample.mask[:, 0], mask[:, 0, hand])
    assert np.isnan(sample.joints[~sample.mask]).all() and np.isfinite(sample.joints[sample.mask]).all()
    mask[:, 0, hand[0]] = False                        # without its origin joint a hand has no frame
    with pytest.raises(InvalidSequence, match="0 of 6 frames show part of the 'left_hand' group"):
        preprocess(make_sequence("p", truth, mask, np.arange(6) / 10.0), WHOLEBODY, "left_hand",
                   PreprocessConfig(num_frames=6, partial=True))


def test_the_build_records_gaps_and_stores_the_flags(tmp_path) -> None:
    from data_tools.build import BuildConfig, build_datasets
    from jaxshift.config import build
    from jaxshift.data import load_subset
    from jaxshift.dataset import DatasetInfo, open_dataset, write_dataset
    from jaxshift.preprocess import PreprocessConfig

    lost, _ = _lost_hand_sequence("lost")
    truth, mask = _wholebody_with_rigid_hand(6)
    whole = make_sequence("whole", truth, mask, np.arange(6) / 10.0, label=0, subject=1)
    write_dataset(tmp_path / "raw.h5", [lost, whole], DatasetInfo("wholebody", 1, ("a",)))
    preprocess = {"num_frames": 8, "gaps": {"max_gap": 4}}
    config = build(BuildConfig, {"source": {"path": str(tmp_path / "raw.h5")}, "output": str(tmp_path / "{group}.h5"),
                                 "groups": ["left_hand", "body"], "preprocess": preprocess,
                                 "splits": {"s": {"kind": "leave_subjects_out", "train_subjects": [1]}}})
    build_datasets(config, show_progress=False)
    with open_dataset(tmp_path / "left_hand.h5") as dataset:
        # The live recogniser builds its PreprocessConfig from this record, so it fills the same gaps.
        assert build(PreprocessConfig, dataset.info.preprocess) == config.preprocess
        samples = {s.sample_id: s for s in dataset}
        assert samples["lost"].filled.any() and not samples["whole"].filled.any()
        arrays = load_subset(dataset, "s", "train", validity_channel=True)
        assert arrays.x.shape[-1] == 4 and (arrays.x[..., 3] == 1).all()
    with open_dataset(tmp_path / "body.h5") as dataset:
        assert not any(s.filled_mask.any() for s in dataset)  # no flags stored, or none set


def test_files_without_filled_flags_read_as_nothing_filled(tmp_path) -> None:
    from jaxshift.dataset import DatasetInfo, open_dataset, write_dataset

    truth, mask = _wholebody_with_rigid_hand(4)
    write_dataset(tmp_path / "old.h5", [make_sequence("s", truth, mask)], DatasetInfo("wholebody", 1, ("a",)))
    with open_dataset(tmp_path / "old.h5") as dataset:
        sequence = dataset.sequence(0)
    assert sequence.filled is None and sequence.filled_mask.shape == mask.shape and not sequence.filled_mask.any()
    with pytest.raises(ValueError, match="filled must be"):
        dataclasses.replace(sequence, filled=np.zeros((1, 1, 39), bool))
