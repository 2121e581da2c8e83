"""COCO-WholeBody reader: real MMPose and OpenPifPaf predictions map to wholebody; neck/pelvis are midpoints."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from conftest import shared_path
from data_tools.readers import READERS, ReadError
from jaxshift.skeleton import LAYOUTS, OPENPOSE_HAND_POINTS

WHOLEBODY = LAYOUTS["wholebody"]
CAMERA = [320.0, 180.0, 520.0, 510.0]
# jaxshift joint -> COCO-WholeBody index.
DIRECT = {"head": 0, "right_shoulder": 6, "right_elbow": 8, "right_wrist": 10, "left_shoulder": 5,
          "left_elbow": 7, "left_wrist": 9, "right_hip": 12, "right_knee": 14, "left_hip": 11, "left_ankle": 15}


def plane(path: Path, frames: int, millimetres: int = 2000) -> Path:
    np.save(path, np.full((frames, 400, 700), millimetres, dtype=np.uint16))
    return path


def lifted(uv: np.ndarray, z: float) -> np.ndarray:
    cx, cy, fx, fy = CAMERA
    return np.array([(uv[0] - cx) * z / fx, (uv[1] - cy) * z / fy, z])


def test_mmpose_predictions_map_to_wholebody_with_midpoint_neck_and_pelvis(tmp_path: Path) -> None:
    path = shared_path("data", "sign_pose_samples", "mmpose_wholebody_predictions", "SOUP.json")
    raw = json.loads(path.read_text())
    source = READERS["coco_wholebody"](path, depth={"images": plane(tmp_path / "d.npy", len(raw)), "intrinsics": CAMERA})
    (sequence,) = list(source.sequences)
    assert source.failures == [] and sequence.joints.shape == (41, 1, 39, 3)
    joints = sequence.joints[:, 0].astype(np.float64)
    index = WHOLEBODY.index
    neck = (joints[:, index("left_shoulder")] + joints[:, index("right_shoulder")]) / 2
    pelvis = (joints[:, index("left_hip")] + joints[:, index("right_hip")]) / 2
    np.testing.assert_allclose(joints[:, index("neck")], neck, atol=1e-6)
    np.testing.assert_allclose(joints[:, index("pelvis")], pelvis, atol=1e-6)
    for frame in (0, 20, 40):
        keypoints = np.array(raw[frame]["instances"][0]["keypoints"])
        for joint, coco in DIRECT.items():
            np.testing.assert_allclose(joints[frame, index(joint)], lifted(keypoints[coco], 2.0), rtol=1e-5)
        for offset, hand_point in enumerate(OPENPOSE_HAND_POINTS):
            np.testing.assert_allclose(joints[frame, 15 + offset], lifted(keypoints[91 + hand_point], 2.0), rtol=1e-5)
            np.testing.assert_allclose(joints[frame, 27 + offset], lifted(keypoints[112 + hand_point], 2.0), rtol=1e-5)


def test_a_directory_of_predictions_and_the_openpifpaf_export(tmp_path: Path) -> None:
    predictions = shared_path("data", "sign_pose_samples", "mmpose_wholebody_predictions")
    (tmp_path / "depth").mkdir()
    plane(tmp_path / "depth" / "FOOTBALL.npy", 62)
    plane(tmp_path / "depth" / "SOUP.npy", 41)
    source = READERS["coco_wholebody"](predictions, depth={"images": tmp_path / "depth", "intrinsics": CAMERA})
    assert [s.sample_id for s in source.sequences] == ["FOOTBALL", "SOUP"] and source.failures == []

    export = shared_path("data", "sign_pose_samples", "npz", "SOUP_openpifpaf_wholebody.npz")
    (sequence,) = list(READERS["coco_wholebody"](export, depth={"images": plane(tmp_path / "p.npy", 41), "intrinsics": CAMERA}).sequences)
    archive = np.load(export)
    observed = ~archive["mask"][:, 0] & (archive["confidence"][:, 0] > 0)
    np.testing.assert_array_equal(sequence.mask[:, 0, 4], observed[:, 10])  # right wrist
    np.testing.assert_array_equal(sequence.mask[:, 0, 1], observed[:, 5] & observed[:, 6])  # neck


def test_openpifpaf_json_lines_with_two_people(tmp_path: Path) -> None:
    def prediction(x: float, scale: float) -> dict:
        keypoints = np.zeros((133, 3))
        keypoints[:, 0] = x + scale * np.linspace(0, 1, 133)
        keypoints[:, 1] = 100 + scale * np.linspace(0, 1, 133) ** 2
        keypoints[:, 2] = 0.8
        keypoints[20, 2] = 0.0  # a foot point: unused; and a left-hand point with zero score
        keypoints[95, 2] = 0.0
        return {"keypoints": keypoints.ravel().tolist(), "bbox": [0, 0, 1, 1], "score": 0.9}

    lines = [json.dumps({"frame": t, "predictions": [prediction(500, 20), prediction(100, 200)]}) for t in range(3)]
    path = tmp_path / "clip.jsonl"
    path.write_text("\n".join(lines) + "\n")
    (sequence,) = list(READERS["coco_wholebody"](path, depth={"images": plane(tmp_path / "d.npy", 3), "intrinsics": CAMERA}).sequences)
    expected_head_u = 100.0  # the larger person
    assert sequence.joints[0, 0, 0, 0] == pytest.approx(lifted(np.array([expected_head_u, 100.0]), 2.0)[0], rel=1e-6)
    assert not sequence.mask[:, 0, 15 + OPENPOSE_HAND_POINTS.index(4)].any()  # left hand point 4 = index 95


def test_without_depth_it_is_an_error_that_says_what_to_give(tmp_path: Path) -> None:
    path = shared_path("data", "sign_pose_samples", "mmpose_wholebody_predictions", "SOUP.json")
    with pytest.raises(ReadError, match="intrinsics"):
        READERS["coco_wholebody"](path)


@pytest.mark.parametrize(
    "document, expected",
    [
        ([], "non-empty list"),
        ([{"frame_id": 0}], "instances"),
        ([{"frame_id": 0, "instances": [{"keypoints": [[1, 2]] * 132, "keypoint_scores": [1] * 132}]}], "133"),
        ([{"frame_id": 1, "instances": []}, {"frame_id": 1, "instances": []}], "must increase"),
    ],
)
def test_bad_predictions_fail_with_file_and_frame(tmp_path: Path, document: list, expected: str) -> None:
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(document))
    source = READERS["coco_wholebody"](path, depth={"images": plane(tmp_path / "d.npy", 1), "intrinsics": CAMERA})
    assert list(source.sequences) == []
    assert str(path) in source.failures[0][1] and expected in source.failures[0][1]
