"""OpenPose JSON reader: real frames mapped to wholebody through depth lifting, 3D variant, COCO-18,
main-person tracking, bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from conftest import shared_path
from data_tools.readers import READERS, ReadError
from data_tools.readers.keypoints import track_main_person
from data_tools.readers.openpose import read_openpose_frame
from jaxshift.skeleton import BODY25_POINTS, LAYOUTS, OPENPOSE_HAND_POINTS

WHOLEBODY = LAYOUTS["wholebody"]
CAMERA = [500.0, 480.0, 1000.0, 990.0]  # cx, cy, fx, fy


def constant_depth(path: Path, frames: int, millimetres: int = 1500, size: int = 1000) -> Path:
    np.save(path, np.full((frames, size, size), millimetres, dtype=np.uint16))
    return path


def lifted(u: float, v: float, z: float) -> np.ndarray:
    cx, cy, fx, fy = CAMERA
    return np.array([(u - cx) * z / fx, (v - cy) * z / fy, z])


def test_real_frames_need_depth_and_map_to_wholebody_with_it(tmp_path: Path) -> None:
    root = shared_path("data", "sign_pose_samples", "openpose_json")
    without = READERS["openpose"](root)
    assert list(without.sequences) == []
    assert "depth" in without.failures[0][1] and "no depth is guessed" in without.failures[0][1]

    source = READERS["openpose"](root, depth={"images": constant_depth(tmp_path / "depth.npy", 9), "intrinsics": CAMERA}, fps=24.0)
    (sequence,) = list(source.sequences)
    assert source.failures == [] and source.info.layout == "wholebody"
    assert sequence.joints.shape == (9, 1, 39, 3)
    np.testing.assert_allclose(sequence.frame_time, np.arange(9) / 24.0)
    for frame, file in enumerate(sorted(root.glob("*.json"))):
        person = json.loads(file.read_text())["people"][0]
        pose = np.array(person["pose_keypoints_2d"]).reshape(25, 3)
        hands = {side: np.array(person[f"hand_{side}_keypoints_2d"]).reshape(21, 3) for side in ("left", "right")}
        # README: 12 of 25 BODY_25 points detected (lower body out of view), all hand points.
        expected_mask = np.concatenate([pose[list(BODY25_POINTS), 2] > 0,
                                        hands["left"][list(OPENPOSE_HAND_POINTS), 2] > 0,
                                        hands["right"][list(OPENPOSE_HAND_POINTS), 2] > 0])
        np.testing.assert_array_equal(sequence.mask[frame, 0], expected_mask)
        assert sequence.mask[frame, 0, :8].all() and not sequence.mask[frame, 0, 8:15].any()
        for joint, source_point in (("neck", pose[1]), ("right_wrist", pose[4]), ("head", pose[0]),
                                    ("left_hand_wrist", hands["left"][0]),
                                    ("right_hand_index_tip", hands["right"][8])):
            np.testing.assert_allclose(sequence.joints[frame, 0, WHOLEBODY.index(joint)],
                                       lifted(source_point[0], source_point[1], 1.5), rtol=1e-5, atol=1e-6)


def person(points: np.ndarray, person_id: int = -1, dims: str = "2d", coco: bool = False) -> dict:
    """An OpenPose person; points (P, 2 or 3) body keypoints, confidence 0.9 (0 where NaN)."""
    count = 18 if coco else 25
    body = np.zeros((count, 3 if dims == "2d" else 4))
    body[: len(points), : points.shape[1]] = points
    body[: len(points), -1] = 0.9
    record = {"person_id": [person_id], f"pose_keypoints_{dims}": body.ravel().tolist(),
              f"hand_left_keypoints_{dims}": [], f"hand_right_keypoints_{dims}": []}
    return record


def write_frames(directory: Path, frames: list[list[dict]]) -> Path:
    directory.mkdir(parents=True, exist_ok=True)
    for index, people in enumerate(frames):
        (directory / f"clip_{index:012d}_keypoints.json").write_text(json.dumps({"version": 1.3, "people": people}))
    return directory


def body_at(x: float, y: float, size: float) -> np.ndarray:
    return np.array([[x, y], [x, y + size], [x - size, y + size], [x + size, y + size], [x, y + 2 * size]])


def test_main_person_is_kept_consistently_when_the_list_order_changes(tmp_path: Path) -> None:
    big = [body_at(300 + 5 * t, 300, 80) for t in range(6)]
    small = [body_at(800 - 5 * t, 200, 20) for t in range(6)]
    frames = [[person(big[t]), person(small[t])] if t % 2 else [person(small[t]), person(big[t])] for t in range(6)]
    directory = write_frames(tmp_path / "clip", frames)
    source = READERS["openpose"](directory, depth={"images": constant_depth(tmp_path / "d.npy", 6), "intrinsics": CAMERA})
    (sequence,) = list(source.sequences)
    expected_neck_u = [b[1, 0] for b in big]
    np.testing.assert_allclose(sequence.joints[:, 0, 1, 0], [lifted(u, 0, 1.5)[0] for u in expected_neck_u])


def test_tracking_uses_person_ids_when_tracking_was_on() -> None:
    people = [[(body_at(0, 0, 10), np.ones(5, bool)), (body_at(500, 0, 50), np.ones(5, bool))]] * 3
    ids = [[7, 3], [7, 3], [7, 3]]
    assert track_main_person(people, ids=ids) == [1, 1, 1]
    # A frame without the main person is missing (-1), not filled with someone else.
    people_gap = people[:1] + [[(body_at(0, 0, 10), np.ones(5, bool))]] + people[2:]
    assert track_main_person(people_gap, ids=[[7, 3], [7], [7, 3]]) == [1, -1, 1]


def test_3d_variant_needs_a_unit_and_coco18_infers_the_pelvis(tmp_path: Path) -> None:
    points = np.zeros((18, 3))
    points[:, :] = np.arange(54).reshape(18, 3) + 1000.0
    frames = [[person(points, dims="3d", coco=True)] for _ in range(3)]
    directory = write_frames(tmp_path / "coco3d", frames)
    failed = READERS["openpose"](directory)
    assert list(failed.sequences) == [] and "scale_3d" in failed.failures[0][1]
    (sequence,) = list(READERS["openpose"](directory, scale_3d=0.001).sequences)
    joints = sequence.joints[0, 0]
    # jaxshift right_hip (9) is COCO-18 index 8, left_hip (12) index 11; pelvis (8) is their midpoint.
    np.testing.assert_allclose(joints[9], points[8] * 0.001, rtol=1e-6)
    np.testing.assert_allclose(joints[8], (points[8] + points[11]) / 2 * 0.001, rtol=1e-6)
    assert not sequence.mask[0, 0, 15:].any()  # no hands written


def test_a_directory_of_sequences_reads_each_with_its_own_depth(tmp_path: Path) -> None:
    for name in ("take", "give"):
        write_frames(tmp_path / "json" / name, [[person(body_at(400, 400, 50))]] * 4)
    (tmp_path / "depth").mkdir()
    constant_depth(tmp_path / "depth" / "take.npy", 4, 1000)
    constant_depth(tmp_path / "depth" / "give.npy", 3, 1000)  # one frame short: a failure, not a crash
    source = READERS["openpose"](tmp_path / "json", depth={"images": tmp_path / "depth", "intrinsics": CAMERA},
                                 class_names=["give", "take"], labels={"take": "take"})
    sequences = list(source.sequences)
    assert [(s.sample_id, s.label) for s in sequences] == [("take", 1)]
    assert "4 keypoint frames but" in source.failures[0][1]


@pytest.mark.parametrize(
    "content, expected",
    [
        ("", "empty"),
        ('{"people": [', "line 1"),
        ('{"people": [{"pose_keypoints_2d": [1, 2, 3, 4]}]}', "3 values per keypoint"),
        ('{"people": [{"pose_keypoints_2d": ' + json.dumps([1.0] * 60) + "}]}", "25 or 18 keypoints"),
        ('{"people": [{"hand_left_keypoints_2d": ' + json.dumps([1.0] * 60) + "}]}", "expected 21 keypoints"),
        ('{"people": [{"pose_keypoints_2d": [NaN, 1, 1]}]}', "NaN"),
        ('{"people": [{"pose_keypoints_2d": [true, 1, 1]}]}', "numbers only"),
        ('{"people": {}}', "expected a list"),
        ("[1, 2]", "JSON object"),
    ],
)
def test_bad_frames_raise_read_error_naming_the_file(tmp_path: Path, content: str, expected: str) -> None:
    path = tmp_path / "x_000000000000_keypoints.json"
    path.write_text(content)
    with pytest.raises(ReadError) as error:
        read_openpose_frame(path)
    assert str(path) in str(error.value) and expected in str(error.value)


def test_depth_without_intrinsics_is_an_error(tmp_path: Path) -> None:
    directory = write_frames(tmp_path / "clip", [[person(body_at(1, 1, 1))]])
    with pytest.raises(ValueError, match="intrinsics"):
        READERS["openpose"](directory, depth=constant_depth(tmp_path / "d.npy", 1))


def frame_file(directory: Path, index: int) -> Path:
    return directory / f"clip_{index:012d}_keypoints.json"


def test_a_keypoint_beyond_float32_names_the_file_the_person_and_the_keypoint(tmp_path: Path) -> None:
    values = [1.0] * 75
    values[4] = 1e39  # keypoint 1 (neck), y
    path = tmp_path / "x_000000000000_keypoints.json"
    path.write_text(json.dumps({"people": [{"pose_keypoints_2d": values}]}))
    with pytest.raises(ReadError) as error:
        read_openpose_frame(path)
    assert str(error.value).startswith(f"{path}: people[0].pose_keypoints_2d: keypoints: value 4 (keypoint 1, y) is 1e+39")


def test_only_the_malformed_frames_are_dropped_and_each_is_listed(tmp_path: Path) -> None:
    frames = [[person(body_at(400 + 10 * t, 400, 50))] for t in range(5)]
    directory = write_frames(tmp_path / "clip", frames)
    reference = write_frames(tmp_path / "reference" / "clip", frames)
    frame_file(directory, 1).write_text('{"people": [')
    values = json.loads(frame_file(directory, 3).read_text())
    values["people"][0]["pose_keypoints_2d"][0] = 1e39
    frame_file(directory, 3).write_text(json.dumps(values))
    options = dict(depth={"images": constant_depth(tmp_path / "d.npy", 5), "intrinsics": CAMERA})
    source = READERS["openpose"](directory, **options)
    (sequence,) = list(source.sequences)
    (good,) = list(READERS["openpose"](reference, **options).sequences)
    assert [Path(file).name for file, _ in source.failures] == [frame_file(directory, 1).name, frame_file(directory, 3).name]
    assert "line 1 column" in source.failures[0][1] and "beyond float32" in source.failures[1][1]
    assert all("clip clip keeps its other 3 of 5 frames" in message for _, message in source.failures)
    assert sequence.num_frames == 5 and not sequence.mask[[1, 3]].any()
    kept = [0, 2, 4]
    np.testing.assert_array_equal(sequence.mask[kept], good.mask[kept])
    np.testing.assert_array_equal(sequence.joints[kept], good.joints[kept])
    np.testing.assert_array_equal(sequence.frame_time, good.frame_time)


def test_a_clip_without_any_readable_frame_is_a_failure_and_lists_every_frame(tmp_path: Path) -> None:
    directory = write_frames(tmp_path / "clip", [[], []])
    frame_file(directory, 0).write_text("[]")
    frame_file(directory, 1).write_text("")
    source = READERS["openpose"](directory, scale_3d=0.001)
    assert list(source.sequences) == []
    assert [Path(file).name for file, _ in source.failures] == [frame_file(directory, 0).name, frame_file(directory, 1).name,
                                                                  "clip"]
    assert "none of its 2 frames is readable" in source.failures[2][1]


def test_a_frame_with_the_wrong_body_format_is_dropped_when_the_format_is_given(tmp_path: Path) -> None:
    frames = [[person(body_at(400, 400, 50), dims="3d")] for _ in range(3)]
    frames[1] = [person(body_at(400, 400, 50), dims="3d", coco=True)]
    directory = write_frames(tmp_path / "clip", frames)
    source = READERS["openpose"](directory, body="body25", scale_3d=0.001)
    (sequence,) = list(source.sequences)
    ((file, message),) = source.failures
    assert file == str(frame_file(directory, 1)) and "expected 25 keypoints (body25) like the other frames, got 18" in message
    assert sequence.mask[[0, 2], 0, 0].all() and not sequence.mask[1].any()


def test_one_clip_read_directly_still_raises_on_a_malformed_frame(tmp_path: Path) -> None:
    from data_tools.readers.openpose import openpose_sequence

    directory = write_frames(tmp_path / "clip", [[person(body_at(1, 1, 1), dims="3d")]] * 2)
    frame_file(directory, 1).write_text("{")
    with pytest.raises(ReadError, match=frame_file(directory, 1).name):
        openpose_sequence(directory, scale_3d=0.001)


def test_a_scaled_coordinate_beyond_float32_names_frame_person_and_joint(tmp_path: Path) -> None:
    directory = write_frames(tmp_path / "clip", [[person(body_at(3e30, 1, 1), dims="3d")]])
    source = READERS["openpose"](directory, scale_3d=1e9)
    assert list(source.sequences) == []
    ((_, message),) = source.failures
    assert f"{directory}: frame 0 (0-based), person 0, joint 0 (head): x = 3e+39 is beyond float32" in message
