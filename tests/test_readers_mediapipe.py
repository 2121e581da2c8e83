"""MediaPipe Holistic reader: the pose-format npz exports map to wholebody (world metres or depth lifting)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from conftest import shared_path
from data_tools.readers import READERS, ReadError
from jaxshift.skeleton import LAYOUTS

WHOLEBODY = LAYOUTS["wholebody"]
NPZ = "data", "sign_pose_samples", "npz"


def named(archive: np.lib.npyio.NpzFile, name: str) -> tuple[np.ndarray, np.ndarray]:
    position = list(archive["point_names"]).index(name)
    valid = ~archive["mask"][:, 0, position] & (archive["confidence"][:, 0, position] > 0)
    return archive["data"][:, 0, position].astype(np.float64), valid


def test_holistic_world_landmarks_map_to_wholebody() -> None:
    path = shared_path(*NPZ, "FOOTBALL_mediapipe_holistic.npz")
    archive = np.load(path)
    width, height = float(archive["dims"][0]), float(archive["dims"][1])
    source = READERS["mediapipe"](path)
    (sequence,) = list(source.sequences)
    assert source.failures == [] and sequence.joints.shape == (62, 1, 39, 3)
    np.testing.assert_allclose(np.diff(sequence.frame_time), 1 / float(archive["fps"]), rtol=1e-5)
    joints = sequence.joints[:, 0].astype(np.float64)
    unscale = np.array([width, height, 1.0])
    for joint, name in (("right_shoulder", "RIGHT_SHOULDER"), ("left_wrist", "LEFT_WRIST"),
                        ("head", "NOSE"), ("left_knee", "LEFT_KNEE"), ("right_hip", "RIGHT_HIP")):
        world, _ = named(archive, f"POSE_WORLD_LANDMARKS/{name}")
        np.testing.assert_allclose(joints[:, WHOLEBODY.index(joint)], world / unscale, rtol=1e-5, atol=1e-6)
    index = WHOLEBODY.index
    np.testing.assert_allclose(joints[:, index("neck")],
                               (joints[:, index("left_shoulder")] + joints[:, index("right_shoulder")]) / 2, atol=1e-6)
    # World landmarks are metres around the hip centre: the pelvis sits at the origin.
    assert np.abs(joints[:, index("pelvis")]).max() < 0.02
    shoulders = np.linalg.norm(joints[:, index("left_shoulder")] - joints[:, index("right_shoulder")], axis=-1)
    assert 0.25 < shoulders.mean() < 0.45
    for side, wrist in (("left", "left_wrist"), ("right", "right_wrist")):
        _, hand_valid = named(archive, f"{side.upper()}_HAND_LANDMARKS/WRIST")
        np.testing.assert_array_equal(sequence.mask[:, 0, index(f"{side}_hand_wrist")], hand_valid)
        seen = sequence.mask[:, 0, index(f"{side}_hand_wrist")]
        np.testing.assert_allclose(joints[seen, index(f"{side}_hand_wrist")], joints[seen, index(wrist)], atol=1e-6)
        span = np.linalg.norm(joints[seen, index(f"{side}_hand_middle_tip")] - joints[seen, index(f"{side}_hand_wrist")], axis=-1)
        assert 0.08 < np.median(span) < 0.3  # a real hand, in metres


def test_hands_can_be_left_missing_instead_of_scaled() -> None:
    path = shared_path(*NPZ, "FOOTBALL_mediapipe_holistic.npz")
    (sequence,) = list(READERS["mediapipe"](path, hands="missing").sequences)
    assert not sequence.mask[:, 0, 15:].any() and sequence.mask[:, 0, :15].all()


def test_reduced_export_needs_depth_and_lifts_with_it(tmp_path: Path) -> None:
    path = shared_path(*NPZ, "mediapipe.npz")
    failed = READERS["mediapipe"](path)
    assert list(failed.sequences) == [] and "coordinates='depth'" in failed.failures[0][1]
    archive = np.load(path)
    # One depth image shared by all 170 frames through links keeps the test small and fast.
    np.save(tmp_path / "frame.npy", np.full((1250, 1250), 1200, dtype=np.uint16))
    (tmp_path / "depth").mkdir()
    for frame in range(170):
        (tmp_path / "depth" / f"{frame:04d}.npy").symlink_to(tmp_path / "frame.npy")
    camera = [625.0, 600.0, 1100.0, 1050.0]
    source = READERS["mediapipe"](path, coordinates="depth", depth={"images": tmp_path / "depth", "intrinsics": camera})
    (sequence,) = list(source.sequences)
    shoulder, valid = named(archive, "POSE_LANDMARKS/RIGHT_SHOULDER")
    inside = valid & (shoulder[:, 0] < 1249.5) & (shoulder[:, 1] < 1249.5) & (shoulder[:, :2] >= -0.5).all(axis=1)
    np.testing.assert_array_equal(sequence.mask[:, 0, WHOLEBODY.index("right_shoulder")], inside)
    expected_x = (shoulder[inside, 0] - camera[0]) * 1.2 / camera[2]
    np.testing.assert_allclose(sequence.joints[inside, 0, WHOLEBODY.index("right_shoulder"), 0], expected_x, rtol=1e-5)
    # The reduced export has no nose, knees or ankles: missing, never a coordinate.
    for joint in ("head", "right_knee", "left_ankle"):
        assert not sequence.mask[:, 0, WHOLEBODY.index(joint)].any()


def test_a_non_holistic_or_broken_file_is_a_read_error(tmp_path: Path) -> None:
    from data_tools.readers.mediapipe import mediapipe_sequence

    (tmp_path / "broken.npz").write_bytes(b"not a zip")
    with pytest.raises(ReadError, match="broken.npz"):
        mediapipe_sequence(tmp_path / "broken.npz")
    np.savez(tmp_path / "other.npz", data=np.zeros((2, 1, 3, 3), np.float32), confidence=np.ones((2, 1, 3), np.float32),
             point_names=np.array(["A/x", "A/y", "A/z"]), dims=np.array([10, 10, 0]))
    source = READERS["mediapipe"](tmp_path)
    assert list(source.sequences) == []
    assert [Path(file).name for file, _ in source.failures] == ["broken.npz", "other.npz"]
    assert "POSE_LANDMARKS" in source.failures[1][1]
    np.savez(tmp_path / "other.npz", data=np.full((2, 1, 3, 3), np.inf, np.float32), confidence=np.ones((2, 1, 3), np.float32),
             point_names=np.array(["POSE_LANDMARKS/NOSE", "A/y", "A/z"]), dims=np.array([10, 10, 0]))
    with pytest.raises(ReadError, match="frame 0.*infinite"):
        mediapipe_sequence(tmp_path / "other.npz")
