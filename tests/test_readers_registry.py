"""The reader registry the build CLI calls, and the shared parse helpers."""

from __future__ import annotations

import inspect
import json
import pickle
from pathlib import Path

import numpy as np
import pytest

from data_tools.readers import READERS, ReadError, SourceData, get_reader
from data_tools.readers.common import OptionError, collect, load_json, parse_float, parse_int, read_class_names, shown
from jaxshift.dataset import make_sequence


def test_every_format_resolves_to_a_documented_function_taking_a_path() -> None:
    assert sorted(READERS) == ["coco_wholebody", "mediapipe", "ntu", "nw_ucla", "openpose", "pyskl"]
    for name, reader in READERS.items():
        function = reader.resolve()  # type: ignore[attr-defined]
        parameters = list(inspect.signature(function).parameters.values())
        assert parameters[0].name == "path"
        assert all(p.kind is inspect.Parameter.KEYWORD_ONLY for p in parameters[1:]), name
        assert reader.__doc__ and reader.__doc__ == function.__doc__


def test_unknown_format_lists_the_known_ones() -> None:
    with pytest.raises(KeyError, match="known formats: coco_wholebody, mediapipe, ntu"):
        get_reader("kinect")


def test_readers_are_lazy_streams(tmp_path: Path) -> None:
    (tmp_path / "a01_s01_e00_v01.json").write_text("{")
    source = READERS["nw_ucla"](tmp_path)
    assert isinstance(source, SourceData) and source.failures == []  # nothing read yet
    assert list(source.sequences) == [] and len(source.failures) == 1


def test_read_error_names_file_and_place(tmp_path: Path) -> None:
    error = ReadError(tmp_path / "f.txt", "line 3", "expected 25 joints")
    assert str(error) == f"{tmp_path / 'f.txt'}: line 3: expected 25 joints" and isinstance(error, ValueError)
    with pytest.raises(ReadError, match="line 2 column"):
        (tmp_path / "bad.json").write_text('{\n  "a": }')
        load_json(tmp_path / "bad.json")
    (tmp_path / "latin.json").write_bytes(b'{"a": "\xff"}')
    with pytest.raises(ReadError, match="UTF-8"):
        load_json(tmp_path / "latin.json")
    with pytest.raises(ReadError, match="Infinity"):
        (tmp_path / "inf.json").write_text("[Infinity]")
        load_json(tmp_path / "inf.json")
    with pytest.raises(ReadError, match="integer >= 1"):
        parse_int("0", "f", "line 1", "frame count", minimum=1)
    with pytest.raises(ReadError, match="finite"):
        parse_float("-inf", "f", "line 1", "x")


def test_label_maps(tmp_path: Path) -> None:
    (tmp_path / "labels.txt").write_text("wave\npoint\n\n")
    assert read_class_names(tmp_path / "labels.txt") == ("wave", "point")
    (tmp_path / "gap.txt").write_text("wave\n\npoint\n")
    with pytest.raises(ReadError, match="line 2"):
        read_class_names(tmp_path / "gap.txt")


def test_read_error_survives_pickling_for_worker_processes() -> None:
    import pickle

    error = pickle.loads(pickle.dumps(ReadError("a.json", "line 2", "expected a list")))
    assert str(error) == "a.json: line 2: expected a list" and error.path == "a.json" and error.where == "line 2"


# ---- a coordinate beyond float32 (finite as text) is a failure naming the place, in every reader ----

def _nw_ucla(root: Path) -> dict:
    skeletons = [[[0.1 * joint, 0.2, 3.0] for joint in range(20)] for _ in range(2)]
    skeletons[1][4][2] = 1e39
    (root / "a01_s01_e01_v01.json").write_text(json.dumps({"file_name": "a01_s01_e01_v01", "skeletons": skeletons, "label": 1}))
    return {}


def _coco(root: Path) -> dict:
    keypoints = [[100.0 + k, 50.0] for k in range(133)]
    keypoints[7][1] = -1e39
    frame = {"frame_id": 0, "instances": [{"keypoints": keypoints, "keypoint_scores": [0.9] * 133}]}
    (root / "clip.json").write_text(json.dumps([frame]))
    np.save(root / "depth.npy", np.full((1, 10, 10), 1000, dtype=np.uint16))
    return {"depth": {"images": root / "depth.npy", "intrinsics": [5.0, 5.0, 10.0, 10.0]}}


def _mediapipe(root: Path) -> dict:
    names = [f"POSE_WORLD_LANDMARKS/{name}" for name in ("NOSE", "LEFT_SHOULDER", "RIGHT_SHOULDER")]
    names = [name.replace("POSE_WORLD_LANDMARKS", "POSE_LANDMARKS") for name in names] + names
    data = np.ones((2, 1, len(names), 3))
    data[1, 0, 4, 0] = 1e39
    np.savez(root / "clip.npz", data=data, confidence=np.ones((2, 1, len(names))), point_names=np.array(names),
             dims=np.array([640, 480]), mask=np.zeros((2, 1, len(names)), dtype=bool))
    return {}


def _pyskl(root: Path) -> dict:
    keypoint = np.ones((1, 3, 25, 3))
    keypoint[0, 2, 6, 1] = 1e39
    annotation = {"frame_dir": "S001C001P001R001A001", "label": 0, "total_frames": 3, "keypoint": keypoint}
    with open(root / "a.pkl", "wb") as handle:
        pickle.dump({"split": {}, "annotations": [annotation]}, handle)
    return {}


FLOAT32_CASES = {
    # reader: (writes the file, returns options), path under tmp_path, expected place in the message
    "nw_ucla": (_nw_ucla, "", "a01_s01_e01_v01.json: skeletons frame 1: joints: joint 4 (", ", z is 1e+39"),
    "coco_wholebody": (_coco, "clip.json", "clip.json: frame 0 (list item 0).instances[0].keypoints: keypoints: keypoint 7, y is -1e+39", ""),
    "mediapipe": (_mediapipe, "clip.npz", "clip.npz: data: coordinates: frame 1, person 0, point POSE_WORLD_LANDMARKS/LEFT_SHOULDER, x is 1e+39", ""),
    "pyskl": (_pyskl, "a.pkl", "a.pkl: annotations[0] ('S001C001P001R001A001'), frame 2 (0-based), person 0, joint 6 (", "y = 1e+39"),
}


@pytest.mark.parametrize("reader", sorted(FLOAT32_CASES))
def test_a_coordinate_beyond_float32_is_a_failure_in_every_reader(tmp_path: Path, reader: str) -> None:
    write, name, place, value = FLOAT32_CASES[reader]
    options = write(tmp_path)
    source = READERS[reader](tmp_path / name if name else tmp_path, **options)
    assert list(source.sequences) == []
    ((_, message),) = source.failures
    assert place in message and value in message and "beyond float32" in message


def test_an_unexpected_exception_in_one_file_is_listed_with_its_type_and_the_rest_still_read() -> None:
    def read_one(item: int):
        if item == 1:
            raise KeyError("frame_dir")  # stands for a reader bug or an input no check anticipated
        return make_sequence(f"s{item}", np.ones((2, 1, 15, 3)))

    failures: list = []
    sequences = list(collect([0, 1, 2], read_one, failures, name=lambda item: f"file{item}"))
    assert [sequence.sample_id for sequence in sequences] == ["s0", "s2"]
    assert failures == [("file1", "file1: unexpected KeyError: 'frame_dir' (no reader check caught this input; "
                                   "please report it with the file)")]


def test_an_interrupt_is_not_swallowed_as_a_bad_file() -> None:
    def read_one(item: int):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        list(collect([0], read_one, []))


@pytest.mark.parametrize("reader, options, expected", [
    ("pyskl", {"layout": "foo"}, "option layout: got 'foo'; expected one of 'body', 'hand', "),
    ("pyskl", {"max_persons": "two"}, "option max_persons: got 'two'; expected an integer or null"),
    ("openpose", {"variant": "4d"}, "option variant: got '4d'; expected one of 'auto', '2d', '3d'"),
    ("openpose", {"depth": {"images": "d.npy", "intrinsics": [1, 2, 3, 4], "body_window": 4}},
     "option depth.body_window: got 4; expected an odd number of pixels >= 1"),
    ("openpose", {"depth": {"images": "d.npy", "intrinsics": [1, 2, 3, 4], "hand_rule": "max"}},
     "option depth.hand_rule: got 'max'; expected one of 'median', 'min'"),
    ("openpose", {"labels": ["a"]}, "option labels: got ['a']; expected a mapping of strings to strings or null"),
    ("openpose", {"depth": {"images": "d.npy"}}, "option depth.intrinsics: got None; expected the camera intrinsics"),
    ("openpose", {"depth": {"intrinsics": [1, 2, 3, 4]}}, "option depth.images: got None; expected the depth images"),
    ("openpose", {"depth": {"images": "d.npy", "intrinsics": [1, 2, 3]}}, "option depth.intrinsics: got [1, 2, 3]; expected (cx, cy, fx, fy)"),
    ("openpose", {"depth": "d.npy"}, "option depth: got "),
    ("openpose", {"intrinsics": [1, 2, 3, 4]}, "option intrinsics: got [1, 2, 3, 4]; expected no such option any more; "
     "it is spelled depth.intrinsics, inside the option depth (depth: {images: PATH, intrinsics: [cx, cy, fx, fy]"),
    ("coco_wholebody", {"depth_scale": 0.01}, "option depth_scale: got 0.01; expected no such option any more; it is spelled depth.scale"),
    ("coco_wholebody", {"depth": {"images": "d.npy", "intrinsics": [1, 2, 3, 4], "depth_scale": 0.01}},
     "option depth.depth_scale: got 0.01; expected nothing: there is no such field (fields: images, intrinsics, scale"),
    ("openpose", {"channels": "xyzw"}, "option channels: got 'xyzw'; expected one of 'xyz', 'xy', 'xy_score'"),
    ("openpose", {"channels": "xy", "depth": {"images": "d.npy", "intrinsics": [1, 2, 3, 4]}}, "option depth: got "),
    ("mediapipe", {"coordinates": "pixels"}, "option coordinates: got 'pixels'; expected one of 'world', 'depth'"),
    ("coco_wholebody", {"gate": 0}, "option gate: got 0; expected a number > 0"),
    ("nw_ucla", {"fps": -30}, "option fps: got -30; expected a number > 0"),
])
def test_bad_options_name_the_option_the_value_and_what_is_allowed(tmp_path: Path, reader: str, options: dict, expected: str,
                                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)  # depth images "d.npy" are found relative to it
    (tmp_path / "d.npy").write_bytes(b"")
    (tmp_path / "anything").mkdir()
    (tmp_path / "anything" / "x_keypoints.json").write_text('{"people": []}')
    with pytest.raises(OptionError) as error:
        READERS[reader](tmp_path / "anything", **options)
    assert str(error.value).startswith(expected)


def test_a_long_value_in_a_message_is_cut_visibly_and_a_path_never() -> None:
    token = "9" * 100
    assert shown(token, 40) == repr(token)[:40] + "... (102 characters)"
    assert shown("1.5", 40) == "'1.5'"
    path = "/a/very/long/folder/name/that/goes/on/" * 4 + "depth.npy"
    assert str(OptionError("depth", path, "a mapping")) == f"option depth: got {path!r}; expected a mapping"
    with pytest.raises(ReadError, match=r"expected a number, got 'x{39}\.\.\. \(102 characters\)"):
        parse_float("x" * 100, Path("frames.txt"), "line 3", "x")
