"""2D keypoints end to end: readers keep 2D (xy / xy_score), the schema records the channels, the 2D body
frame, the NW-UCLA projection, and a C = 2 dataset trains."""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import h5py
import numpy as np
import pytest

from data_tools.build import BuildConfig, build_datasets
from data_tools.lift import Intrinsics, project
from data_tools.readers import READERS
from data_tools.readers.common import OptionError, ReadError
from data_tools.readers.pyskl import write_pyskl
from jaxshift import checkpoint
from jaxshift.config import build
from jaxshift.data import load_training_data
from jaxshift.dataset import DatasetError, DatasetInfo, make_sequence, open_dataset, write_dataset
from jaxshift.preprocess import PreprocessError, image_body_axes, project_to_image, to_image_body_frame
from jaxshift.skeleton import get_layout

WHOLEBODY = get_layout("wholebody")
KINECT = get_layout("kinect_v1")


def openpose_frame(folder: Path, number: int, offset: float) -> None:
    """One BODY_25 person: body point k at (100 + 10 k + offset, 200 + 5 k), score 0.5 + k / 100; hand
    point k at (300 + k, 400 + k), score 0.8; body point 3 not detected (score 0)."""
    pose = []
    for k in range(25):
        pose += [100.0 + 10 * k + offset, 200.0 + 5 * k, 0.0 if k == 3 else 0.5 + k / 100]
    hand = [value for k in range(21) for value in (300.0 + k, 400.0 + k, 0.8)]
    person = {"pose_keypoints_2d": pose, "hand_left_keypoints_2d": hand, "hand_right_keypoints_2d": hand}
    (folder / f"clip_{number:012d}_keypoints.json").write_text(json.dumps({"version": 1.3, "people": [person]}))


def test_openpose_2d_is_kept_as_pixels_with_its_score_and_needs_no_depth(tmp_path: Path) -> None:
    for number in range(3):
        openpose_frame(tmp_path, number, offset=number)
    source = READERS["openpose"](tmp_path, channels="xy_score")
    (sequence,) = list(source.sequences)
    assert source.info.channels == "xy_score" and sequence.channels == "xy_score"
    assert sequence.joints.shape == (3, 1, 39, 3)
    neck = WHOLEBODY.index("neck")  # BODY_25 point 1
    np.testing.assert_allclose(sequence.joints[:, 0, neck], [[110 + t, 205, 0.51] for t in range(3)], rtol=1e-6)
    assert not sequence.mask[:, 0, 3].any()  # BODY_25 point 3 (score 0) is missing, not a pixel
    (plain,) = list(READERS["openpose"](tmp_path, channels="xy").sequences)
    np.testing.assert_array_equal(plain.joints, sequence.joints[..., :2])
    as_3d = READERS["openpose"](tmp_path)
    assert list(as_3d.sequences) == [] and "channels: xy" in as_3d.failures[0][1]  # 3D without depth says how to keep 2D
    with pytest.raises(OptionError, match="channels"):
        READERS["openpose"](tmp_path, channels="xy", variant="3d")


def test_coco_wholebody_2d_infers_neck_and_pelvis_as_midpoints_with_the_smaller_score(tmp_path: Path) -> None:
    keypoints = [[10.0 * k, 1000.0 - k] for k in range(133)]
    scores = [0.9] * 133
    scores[5], scores[6] = 0.6, 0.7  # shoulders
    frames = [{"frame_id": t, "instances": [{"keypoints": keypoints, "keypoint_scores": scores}]} for t in range(2)]
    (tmp_path / "clip.json").write_text(json.dumps(frames))
    (sequence,) = list(READERS["coco_wholebody"](tmp_path / "clip.json", channels="xy_score").sequences)
    neck = sequence.joints[0, 0, WHOLEBODY.index("neck")]
    np.testing.assert_allclose(neck, [(50 + 60) / 2, (995 + 994) / 2, 0.6], rtol=1e-6)
    np.testing.assert_allclose(sequence.joints[0, 0, WHOLEBODY.index("left_wrist")], [90, 991, 0.9], rtol=1e-6)


def test_mediapipe_image_landmarks_stay_2d(tmp_path: Path) -> None:
    names = ["POSE_LANDMARKS/LEFT_SHOULDER", "POSE_LANDMARKS/RIGHT_SHOULDER", "POSE_LANDMARKS/NOSE"]
    data = np.array([[[[300.0, 200.0, 0.1], [200.0, 210.0, 0.2], [250.0, 150.0, 0.0]]]] * 2)
    confidence = np.array([[[0.9, 0.5, 0.8]]] * 2)
    np.savez(tmp_path / "clip.npz", data=data, confidence=confidence, point_names=np.array(names), dims=np.array([640, 480]))
    (sequence,) = list(READERS["mediapipe"](tmp_path / "clip.npz", channels="xy_score").sequences)
    np.testing.assert_allclose(sequence.joints[:, 0, WHOLEBODY.index("head")], [[250, 150, 0.8]] * 2)
    np.testing.assert_allclose(sequence.joints[0, 0, WHOLEBODY.index("neck")], [250, 205, 0.5])
    assert not sequence.mask[:, 0, WHOLEBODY.index("pelvis")].any()  # no hips in this export
    with pytest.raises(OptionError, match="coordinates"):
        READERS["mediapipe"](tmp_path / "clip.npz", channels="xy", coordinates="depth")


def test_pyskl_2d_pickles_read_as_xy_or_xy_score_and_round_trip(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    keypoint = rng.uniform(10, 500, size=(1, 4, 15, 2))
    score = rng.uniform(0.1, 1.0, size=(1, 4, 15))
    score[0, 1, 2] = 0.0
    annotation = {"frame_dir": "a", "label": 0, "total_frames": 4, "keypoint": keypoint, "keypoint_score": score}
    with open(tmp_path / "hrnet.pkl", "wb") as handle:
        pickle.dump({"split": {}, "annotations": [annotation]}, handle)
    with pytest.raises(ReadError, match="channels: xy"):
        READERS["pyskl"](tmp_path / "hrnet.pkl")
    source = READERS["pyskl"](tmp_path / "hrnet.pkl", channels="xy_score")
    (sequence,) = list(source.sequences)
    assert source.info.channels == "xy_score" and not sequence.mask[1, 0, 2]
    np.testing.assert_allclose(sequence.joints[0, 0, :, :2], keypoint[0, 0], rtol=1e-6)
    np.testing.assert_allclose(sequence.joints[0, 0, :, 2], score[0, 0], rtol=1e-6)
    write_pyskl(tmp_path / "again.pkl", [sequence], source.info)
    (again,) = list(READERS["pyskl"](tmp_path / "again.pkl").sequences)  # channels from the jaxshift key
    assert again.channels == "xy_score"
    np.testing.assert_array_equal(again.mask, sequence.mask)
    np.testing.assert_allclose(again.joints[again.mask], sequence.joints[sequence.mask])


def test_a_dataset_records_its_channels_and_refuses_to_mix(tmp_path: Path) -> None:
    flat = make_sequence("flat", np.ones((2, 1, 15, 2)), channels="xy")
    deep = make_sequence("deep", np.ones((2, 1, 15, 3)))
    info = DatasetInfo("body", 1, ("a",), channels="xy")
    with pytest.raises(DatasetError, match="holds channels 'xyz' but the dataset holds 'xy'"):
        write_dataset(tmp_path / "mixed.h5", [flat, deep], info)
    with pytest.raises(DatasetError, match=r"\(T, M, V, 2\) for channels 'xy'"):
        make_sequence("wrong", np.ones((2, 1, 15, 3)), channels="xy")
    write_dataset(tmp_path / "flat.h5", [flat], info)
    with open_dataset(tmp_path / "flat.h5") as dataset:
        assert dataset.info.channels == "xy" and dataset.sequence(0).joints.shape == (2, 1, 15, 2)
    write_dataset(tmp_path / "old.h5", [deep], DatasetInfo("body", 1, ("a",)))
    with h5py.File(tmp_path / "old.h5", "a") as handle:
        del handle.attrs["channels"]  # a file written before channels were recorded holds 3D joints
    with open_dataset(tmp_path / "old.h5") as dataset:
        assert dataset.info.channels == "xyz" and dataset.sequence(0).channels == "xyz"


def kinect_person(frames: int, *, roll: float = 0.0, scale: float = 100.0, shift=(320.0, 240.0)) -> np.ndarray:
    """(T, 1, 20, 3) pixels + score of an upright person facing the camera, turned by ``roll`` in the
    image, ``scale`` pixels per unit, at ``shift``; the score channel is the joint index / 100."""
    body = np.zeros((20, 2))
    body[KINECT.index("hip_center")] = (0.0, 1.0)       # image rows grow down: pelvis below the neck
    body[KINECT.index("shoulder_center")] = (0.0, 0.0)
    body[KINECT.index("right_shoulder")] = (-0.4, 0.1)  # the person's right is the image's left
    body[KINECT.index("left_shoulder")] = (0.4, 0.1)
    body[KINECT.index("head")] = (0.0, -0.5)
    turn = np.array([[np.cos(roll), -np.sin(roll)], [np.sin(roll), np.cos(roll)]])
    pixels = body @ turn.T * scale + np.asarray(shift)
    joints = np.concatenate([pixels, np.arange(20)[:, None] / 100.0], axis=-1)
    return np.repeat(joints[None, None], frames, axis=0)


@pytest.mark.parametrize("roll, scale, shift", [(0.0, 100.0, (320.0, 240.0)), (0.7, 37.0, (10.0, -50.0))])
def test_the_2d_body_frame_removes_position_roll_and_size_and_keeps_the_score(roll, scale, shift) -> None:
    sequence = make_sequence("s", kinect_person(3, roll=roll, scale=scale, shift=shift), channels="xy_score")
    local = to_image_body_frame(sequence, KINECT).joints[:, 0]
    index = KINECT.index
    np.testing.assert_allclose(local[:, index("shoulder_center"), :2], 0.0, atol=1e-6)
    np.testing.assert_allclose(local[:, index("hip_center"), :2], [[0.0, -1.0]] * 3, atol=1e-6)
    np.testing.assert_allclose(local[:, index("head"), :2], [[0.0, 0.5]] * 3, atol=1e-6)
    # A rotation, not a mirror: the person's right shoulder is on +x, as in the 3D body frame.
    np.testing.assert_allclose(local[:, index("right_shoulder"), :2], [[0.4, -0.1]] * 3, atol=1e-6)
    np.testing.assert_array_equal(local[..., 2], sequence.joints[:, 0, :, 2])
    rotation, length = image_body_axes(sequence.joints, KINECT)
    np.testing.assert_allclose(np.linalg.det(rotation), 1.0)
    np.testing.assert_allclose(length, scale)


def test_the_2d_body_frame_from_the_first_frame_keeps_global_motion() -> None:
    joints = kinect_person(2)
    joints[1, ..., 0] += 50.0  # the person walks 50 px (half a spine) to the right in frame 1
    sequence = make_sequence("s", joints[..., :2], channels="xy")
    local = to_image_body_frame(sequence, KINECT, reference="first_frame").joints[:, 0]
    np.testing.assert_allclose(local[1, KINECT.index("shoulder_center")], [-0.5, 0.0], atol=1e-6)
    with pytest.raises(PreprocessError, match="pelvis and neck coincide"):
        to_image_body_frame(make_sequence("flat", np.zeros((1, 1, 20, 2)), channels="xy"), KINECT)


def test_projection_is_the_pinhole_with_kinects_y_up() -> None:
    points = np.array([[[[0.3, 0.5, 2.0], [-0.2, -0.1, 3.0]]]])
    sequence = make_sequence("s", points)
    flat = project_to_image(sequence, (319.5, 239.5, 525.0, 525.0), y_up=True)
    expected = project(points * np.array([1.0, -1.0, 1.0]), Intrinsics(319.5, 239.5, 525.0, 525.0))
    assert flat.channels == "xy"
    np.testing.assert_allclose(flat.joints, expected, rtol=1e-6)
    with pytest.raises(PreprocessError, match="z > 0"):
        project_to_image(make_sequence("b", -points), (0, 0, 1, 1))


def raw_kinect_dataset(path: Path, samples: int = 12) -> Path:
    """3D Kinect-camera-space skeletons (z about 3 m, y up) whose arm motion depends on the class."""
    rng = np.random.default_rng(3)
    sequences, classes = [], ("wave", "reach")
    index = KINECT.index
    for number in range(samples):
        label = number % 2
        joints = np.zeros((10, 1, 20, 3))
        joints[..., 2] = 3.0
        joints[:, 0, :, :2] = rng.normal(scale=0.05, size=(20, 2))
        joints[:, 0, index("hip_center"), 1] = -0.5
        joints[:, 0, index("shoulder_center"), 1] = 0.0
        joints[:, 0, index("left_shoulder"), :2] = (-0.2, 0.0)
        joints[:, 0, index("right_shoulder"), :2] = (0.2, 0.0)
        t = np.linspace(0, 1, 10)
        joints[:, 0, index("right_hand"), 1 - label] += 0.3 * np.sin(2 * np.pi * t)
        sequences.append(make_sequence(f"s{number:02d}", joints, label=label, subject=1, camera=1 + number % 3))
    return write_dataset(path, sequences, DatasetInfo("kinect_v1", 1, classes))


@pytest.mark.heavy  # compiles the network once (V=20, T=8, batch 4)
def test_a_projected_2d_dataset_builds_and_trains_one_epoch_with_in_channels_2(tmp_path: Path) -> None:
    from jaxshift.train import fit  # here: importing it compiles nothing, but pulls in JAX
    from jaxshift.train_config import TrainConfig

    config = build(BuildConfig, {
        "source": {"path": str(raw_kinect_dataset(tmp_path / "raw.h5"))},
        "output": str(tmp_path / "flat.h5"),
        "groups": ["kinect_v1"],
        "project": {"intrinsics": [319.5, 239.5, 525.0, 525.0]},
        "preprocess": {"num_frames": 8, "min_complete_frames": 1, "normalize": "body_frame"},
        "splits": {"views": {"kind": "cross_view", "train_cameras": [1, 2]}},
    })
    result = build_datasets(config, show_progress=False)
    assert result.groups["kinect_v1"].kept == 12
    train_config = build(TrainConfig, {
        "data": {"path": str(tmp_path / "flat.h5"), "split": "views", "val_subset": "test", "batch_size": 4,
                 "val_batch_size": 4, "prefetch": 0},
        "epochs": 1, "optim": {"lr": 0.05}, "progress": False,
    })
    info, train, _ = load_training_data(train_config.data)
    assert info.channels == "xy" and train.x.shape == (8, 1, 8, 20, 2)
    np.testing.assert_allclose(train.x[:, 0, :, KINECT.index("hip_center")], np.tile([0.0, -1.0], (8, 8, 1)), atol=1e-5)
    run = fit(train_config, tmp_path / "run")
    saved = checkpoint.load(run.last_checkpoint).meta["model_config"]
    assert saved["in_channels"] == 2 and saved["num_joints"] == 20
    assert len(run.step_losses) == 2 and np.isfinite(run.step_losses).all()


def test_a_score_channel_is_refused_for_the_difference_streams(tmp_path: Path) -> None:
    from jaxshift.data import DataError, load_subset

    sequences = [make_sequence(f"s{k}", np.ones((4, 1, 15, 3)), label=0, channels="xy_score") for k in range(2)]
    write_dataset(tmp_path / "s.h5", sequences, DatasetInfo("body", 1, ("a",), channels="xy_score"),
                  splits={"all": ["train", "train"]})
    with open_dataset(tmp_path / "s.h5") as dataset:
        assert load_subset(dataset, "all", "train").x.shape == (2, 1, 4, 15, 3)
        with pytest.raises(DataError, match="would difference the detector scores"):
            load_subset(dataset, "all", "train", "bone")
