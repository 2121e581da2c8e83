import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from jaxshift.preprocess import (
    InvalidSequence,
    PreprocessConfig,
    PreprocessError,
    rotation_onto,
    body_axes,
    complete_frames,
    drop_incomplete_frames,
    group_indices,
    group_layout,
    main_persons,
    ntu_pre_normalize,
    preprocess,
    resample,
    select_group,
    to_body_frame,
)
from jaxshift.dataset import Sequence, make_sequence
from jaxshift.skeleton import JOINT_GROUPS, get_layout

WHOLEBODY = get_layout("wholebody")
NTU = get_layout("ntu")


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


def _wholebody(rng: np.random.Generator, frames: int = 10, persons: int = 1) -> np.ndarray:
    """(T, M, 39, 3): an upright torso near 2.5 m from the camera, the other joints scattered, turning over time."""
    joints = rng.normal(scale=0.3, size=(frames, persons, 39, 3)) + np.array([0.0, 0.0, 1.2])
    torso = {1: (0.0, 0.0, 1.5), 8: (0.0, 0.0, 1.0), 5: (-0.2, 0.05, 1.45), 2: (0.2, -0.05, 1.45)}
    for joint, position in torso.items():
        joints[:, :, joint] = np.array(position) + rng.normal(scale=0.01, size=(frames, persons, 3))
    angle = np.linspace(0, 0.8, frames)
    turn = np.stack(
        [np.stack([np.cos(angle), -np.sin(angle), 0 * angle], -1),
         np.stack([np.sin(angle), np.cos(angle), 0 * angle], -1),
         np.stack([0 * angle, 0 * angle, 1 + 0 * angle], -1)], 1)
    return np.einsum("tij,tmvj->tmvi", turn, joints) + np.array([0.3, -0.2, 2.5])


def _sequence(joints: np.ndarray, sample_id: str = "s", **kwargs) -> Sequence:
    return make_sequence(sample_id, joints, **kwargs)


def test_body_frame_puts_neck_at_origin_with_orthonormal_right_handed_axes():
    rng = np.random.default_rng(0)
    sequence = _sequence(_wholebody(rng))
    axes = body_axes(sequence.joints, WHOLEBODY)
    np.testing.assert_allclose(axes @ np.swapaxes(axes, 1, 2), np.broadcast_to(np.eye(3), axes.shape), atol=1e-6)
    np.testing.assert_allclose(np.linalg.det(axes), 1.0, atol=1e-6)
    local = to_body_frame(sequence, WHOLEBODY).joints[:, 0]
    np.testing.assert_allclose(local[:, 1], 0.0, atol=1e-6)  # neck
    np.testing.assert_allclose(local[:, 8, :2], 0.0, atol=1e-6)  # pelvis on the z axis, below
    assert np.all(local[:, 8, 2] < 0)
    np.testing.assert_allclose(local[:, 2, 1], local[:, 5, 1], atol=1e-6)  # shoulders span x within x-z
    assert np.all(local[:, 2, 0] > local[:, 5, 0])  # right shoulder on +x


@pytest.mark.parametrize("reference", ["per_frame", "first_frame"])
def test_normalised_output_is_invariant_to_a_rigid_motion_of_the_input(reference):
    rng = np.random.default_rng(1)
    joints = _wholebody(rng)
    moved = joints @ _random_rotation(rng).T + rng.normal(size=3)
    config = PreprocessConfig(num_frames=8, reference=reference)
    for group in JOINT_GROUPS:
        a = preprocess(_sequence(joints), WHOLEBODY, group, config).joints
        b = preprocess(_sequence(moved), WHOLEBODY, group, config).joints
        np.testing.assert_allclose(a, b, atol=2e-5)


def test_first_frame_reference_fixes_origin_at_frame_zero_only():
    joints = _wholebody(np.random.default_rng(2))
    joints[:, :, :] += np.linspace(0, 1, joints.shape[0])[:, None, None, None]  # walking away
    local = to_body_frame(_sequence(joints), WHOLEBODY, reference="first_frame").joints[:, 0]
    np.testing.assert_allclose(local[0, 1], 0.0, atol=1e-6)
    assert np.linalg.norm(local[-1, 1]) > 0.5


def test_hand_groups_are_centred_on_their_root_but_rotated_by_the_body_axes():
    sequence = _sequence(_wholebody(np.random.default_rng(3)))
    config = PreprocessConfig(num_frames=10)
    whole = preprocess(sequence, WHOLEBODY, "wholebody", config).joints
    left_wrist, right_wrist = WHOLEBODY.index("left_hand_wrist"), WHOLEBODY.index("right_hand_wrist")
    for group, root in (("left_hand", left_wrist), ("right_hand", right_wrist), ("hands", right_wrist)):
        hand = preprocess(sequence, WHOLEBODY, group, config).joints
        layout = get_layout(group)
        np.testing.assert_allclose(hand[:, 0, layout.index(WHOLEBODY.joint_names[root])], 0.0, atol=1e-6)
        expected = whole[:, :, list(WHOLEBODY.groups[group])] - whole[:, :, root : root + 1]
        np.testing.assert_allclose(hand, expected, atol=2e-5)


def test_resample_keeps_endpoints_exactly_and_interpolates_over_time():
    joints = np.random.default_rng(4).normal(size=(3, 1, 15, 3)).astype(np.float32)
    sequence = _sequence(joints, frame_time=np.array([0.0, 1.0, 3.0]))
    over_time = resample(sequence, 4, over="time")
    np.testing.assert_array_equal(over_time.joints[0], joints[0])
    np.testing.assert_array_equal(over_time.joints[-1], joints[-1])
    np.testing.assert_allclose(over_time.frame_time, [0.0, 1.0, 2.0, 3.0])
    np.testing.assert_array_equal(over_time.joints[1], joints[1])
    np.testing.assert_allclose(over_time.joints[2], 0.5 * (joints[1] + joints[2]), atol=1e-6)
    over_index = resample(sequence, 5, over="index")
    np.testing.assert_array_equal(over_index.joints[2], joints[1])
    np.testing.assert_allclose(over_index.frame_time, [0.0, 0.5, 1.0, 2.0, 3.0])
    np.testing.assert_array_equal(resample(sequence, 1).joints[0], joints[0])
    single = resample(_sequence(joints[:1]), 6)
    assert single.joints.shape[0] == 6 and np.all(single.joints == joints[0])


def test_resample_marks_frames_next_to_a_missing_joint_missing():
    joints = np.ones((3, 1, 15, 3), np.float32)
    joints[1, 0, 4] = np.nan
    out = resample(_sequence(joints), 5)
    assert out.mask[:, 0, 4].tolist() == [True, False, False, False, True]
    assert np.isnan(out.joints[1:4, 0, 4]).all()


def test_resample_rejects_non_increasing_time_naming_the_frame():
    sequence = _sequence(np.zeros((3, 1, 15, 3)), "bad", frame_time=np.array([0.0, 2.0, 2.0]))
    with pytest.raises(PreprocessError, match="sample 'bad': frame 2: frame_time"):
        resample(sequence, 4)
    for times, frame in (([np.nan, 1.0, 2.0], 0), ([0.0, np.nan, 2.0], 1), ([0.0, 1.0, np.inf], 2)):
        sequence = _sequence(np.zeros((3, 1, 15, 3)), "bad", frame_time=np.array(times))
        with pytest.raises(PreprocessError, match=f"frame {frame}: frame_time must be finite"):
            resample(sequence, 4)
    assert resample(sequence, 4, over="index").num_frames == 4


def test_dropping_incomplete_frames_and_validity():
    joints = _wholebody(np.random.default_rng(5), frames=6)
    left_tip = WHOLEBODY.index("left_hand_index_tip")
    joints[[1, 2, 4], 0, left_tip] = np.nan
    sequence = _sequence(joints, "gappy")
    left = group_indices(WHOLEBODY, "left_hand")
    assert complete_frames(sequence.mask, left).tolist() == [True, False, False, True, False, True]
    assert drop_incomplete_frames(sequence, left).frame_time.tolist() == [0.0, 3.0, 5.0]
    assert drop_incomplete_frames(sequence, group_indices(WHOLEBODY, "body")).num_frames == 6
    out = preprocess(sequence, WHOLEBODY, "left_hand", PreprocessConfig(num_frames=4))
    assert out.joints.shape == (4, 1, 12, 3) and out.mask.all()
    assert out.frame_time[0] == 0.0 and out.frame_time[-1] == 5.0
    with pytest.raises(InvalidSequence, match="3 of 6 frames") as caught:
        preprocess(sequence, WHOLEBODY, "left_hand", PreprocessConfig(num_frames=4, min_complete_frames=4))
    assert caught.value.reason == "fewer than 4 complete frames"


def test_hand_frames_need_the_body_frame_joints():
    joints = _wholebody(np.random.default_rng(6), frames=5)
    joints[[0, 1, 2], 0, 8] = np.nan  # pelvis lost, hands fine
    with pytest.raises(InvalidSequence, match="2 of 5 frames"):
        preprocess(_sequence(joints), WHOLEBODY, "right_hand", PreprocessConfig(num_frames=4))
    none = PreprocessConfig(num_frames=4, normalize="none")
    assert preprocess(_sequence(joints), WHOLEBODY, "right_hand", none).mask.all()


def test_degenerate_body_frame_names_the_frame():
    joints = _wholebody(np.random.default_rng(7), frames=4)
    joints[2, 0, 8] = joints[2, 0, 1]
    with pytest.raises(PreprocessError, match="sample 'flat': frame 2: pelvis and neck coincide"):
        to_body_frame(_sequence(joints, "flat"), WHOLEBODY)


def test_absent_second_person_stays_missing():
    joints = _wholebody(np.random.default_rng(8), frames=5, persons=2)
    joints[:, 1] = np.nan
    out = preprocess(_sequence(joints), WHOLEBODY, "body", PreprocessConfig(num_frames=8))
    assert out.mask[:, 0].all() and not out.mask[:, 1].any()
    assert np.isnan(out.joints[:, 1]).all() and np.isfinite(out.joints[:, 0]).all()


def test_select_group_and_unknown_groups():
    sequence = _sequence(_wholebody(np.random.default_rng(9), frames=2))
    hands = select_group(sequence, WHOLEBODY, "hands")
    np.testing.assert_array_equal(hands.joints, sequence.joints[:, :, 15:])
    assert group_layout(WHOLEBODY, "hands").name == "hands"
    assert group_layout(NTU, "body").name == "body"
    with pytest.raises(KeyError, match="no joint group 'feet'; known groups: wholebody, body"):
        group_indices(WHOLEBODY, "feet")
    with pytest.raises(PreprocessError, match="has 39 joints, layout 'body' has 15"):
        preprocess(sequence, get_layout("body"), "body")


def test_rotation_onto_target_like_the_original():
    rng = np.random.default_rng(10)
    for _ in range(5):
        vector = rng.normal(size=3)
        for target in (np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0])):
            rotation = rotation_onto(vector, target)
            np.testing.assert_allclose(rotation @ rotation.T, np.eye(3), atol=1e-12)
            np.testing.assert_allclose(rotation @ vector, np.linalg.norm(vector) * target, atol=1e-12)
    np.testing.assert_array_equal(rotation_onto(np.array([0.0, 0.0, 2.0]), np.array([0.0, 0.0, 1.0])), np.eye(3))


def test_ntu_pre_normalisation():
    rng = np.random.default_rng(11)
    joints = rng.normal(scale=0.3, size=(6, 2, 25, 3)) + np.array([0.0, 0.5, 3.0])
    joints[:2, 1] = np.nan  # person 1 enters late
    joints[4:, 1] = np.nan  # and leaves: the trailing gap is refilled by repetition
    sequence = _sequence(joints, "ntu")
    out = ntu_pre_normalize(sequence, NTU)
    spine_mid, left, right = NTU.index("spine_mid"), NTU.index("left_shoulder"), NTU.index("right_shoulder")
    np.testing.assert_allclose(out.joints[:, 0, spine_mid], 0.0, atol=1e-6)
    shoulders = out.joints[0, 0, right] - out.joints[0, 0, left]
    np.testing.assert_allclose(shoulders[1:], 0.0, atol=1e-6)
    assert shoulders[0] > 0
    # Rigid: pairwise distances within a frame are kept.
    before = np.linalg.norm(joints[3, 0, :, None] - joints[3, 0, None], axis=-1)
    after = np.linalg.norm(out.joints[3, 0, :, None] - out.joints[3, 0, None], axis=-1)
    np.testing.assert_allclose(after, before, atol=1e-5)
    # Person 1: frames 2,3 moved to the front, then repeated over the tail (2,3,2,3,2,3).
    assert out.mask[:, 1].all()
    moved = ntu_pre_normalize(_sequence(joints[:, :1], "p0"), NTU).joints  # same transform for person 0 alone
    np.testing.assert_allclose(out.joints[:, 0], moved[:, 0], atol=1e-6)
    # Centring subtracts person 0's spine per frame, so compare person 1's shape, not its position.
    shape = out.joints[:, 1] - out.joints[:, 1, :1]
    np.testing.assert_allclose(shape[0], shape[2], atol=1e-5)
    np.testing.assert_allclose(shape[1], shape[5], atol=1e-5)
    raw = joints[:, 1] - joints[:, 1, :1]
    np.testing.assert_allclose(np.linalg.norm(shape[0], axis=-1), np.linalg.norm(raw[2], axis=-1), atol=1e-5)
    padded = ntu_pre_normalize(_sequence(joints[:, :1], "p0"), NTU, pad_to=10)
    assert padded.num_frames == 10
    np.testing.assert_allclose(padded.joints[6:, 0], padded.joints[:4, 0], atol=1e-6)
    assert padded.frame_time.tolist() == list(range(10))


def test_ntu_pre_normalisation_needs_its_axis_joints():
    joints = np.random.default_rng(12).normal(size=(3, 1, 25, 3))
    joints[0, 0, NTU.index("spine_base")] = np.nan
    with pytest.raises(PreprocessError, match="frame 0: joints 'spine_base' and 'spine_mid'"):
        ntu_pre_normalize(_sequence(joints), NTU)
    with pytest.raises(PreprocessError, match="NTU pre-normalisation"):
        ntu_pre_normalize(_sequence(np.zeros((2, 1, 39, 3))), WHOLEBODY)


def test_preprocess_config_rejects_nonsense():
    with pytest.raises(ValueError, match="num_frames must be >= 1"):
        PreprocessConfig(num_frames=0)
    with pytest.raises(ValueError, match="min_complete_frames"):
        dataclasses.replace(PreprocessConfig(), min_complete_frames=0)


def test_observed_joints_must_be_finite():
    joints = _wholebody(np.random.default_rng(14), frames=4).astype(np.float32)
    mask = np.ones(joints.shape[:3], dtype=bool)
    joints[1, 0, 3] = np.inf
    sequence = Sequence("inf", joints, mask, np.arange(4.0))  # bypasses make_sequence on purpose
    with pytest.raises(PreprocessError, match="sample 'inf': frame 1: person 0 joint 'right_elbow' is marked observed"):
        preprocess(sequence, WHOLEBODY, "body")


@settings(max_examples=60, deadline=None)
@given(
    frames=st.integers(1, 6),
    missing=st.lists(st.tuples(st.integers(0, 5), st.integers(0, 38)), max_size=30),
    times=st.lists(st.floats(-5, 5) | st.just(float("nan")), min_size=6, max_size=6),
    group=st.sampled_from(JOINT_GROUPS),
    reference=st.sampled_from(["per_frame", "first_frame"]),
    increasing=st.booleans(),
)
def test_preprocess_either_returns_a_complete_sample_or_says_why(frames, missing, times, group, reference, increasing):
    joints = _wholebody(np.random.default_rng(frames), frames=frames)
    for frame, joint in missing:
        if frame < frames:
            joints[frame, 0, joint] = np.nan
    frame_time = np.cumsum(np.abs(times[:frames]) + 0.01) if increasing else np.array(times[:frames])
    sequence = _sequence(joints, frame_time=frame_time)
    config = PreprocessConfig(num_frames=4, min_complete_frames=1, reference=reference)
    try:
        out = preprocess(sequence, WHOLEBODY, group, config)
    except PreprocessError as error:
        assert str(error).startswith("sample 's': ")
        return
    assert out.joints.shape == (4, 1, get_layout(group).num_joints, 3)
    assert out.mask.all() and np.isfinite(out.joints).all()


def test_a_briefly_seen_second_person_does_not_cost_the_main_persons_frames():
    joints = _wholebody(np.random.default_rng(15), frames=10, persons=2)
    noise = joints.copy()
    noise[2:, 1] = np.nan  # a noise body seen in 2 of 10 frames
    body = group_indices(WHOLEBODY, "body")
    sequence = _sequence(noise)
    assert main_persons(sequence.mask, body).tolist() == [True, False]
    out = preprocess(sequence, WHOLEBODY, "body", PreprocessConfig(num_frames=10))
    assert out.frame_time.tolist() == list(range(10)) and not out.mask[:, 1].any()
    partner = joints.copy()
    partner[[3, 7], 1] = np.nan  # a real partner missed in 2 frames
    sequence = _sequence(partner)
    assert main_persons(sequence.mask, body).tolist() == [True, True]
    out = preprocess(sequence, WHOLEBODY, "body", PreprocessConfig(num_frames=8))
    assert out.mask.all() and out.frame_time[-1] == 9.0
    strict = PreprocessConfig(num_frames=8, min_person_share=0.9)
    assert not preprocess(sequence, WHOLEBODY, "body", strict).mask[:, 1].any()
