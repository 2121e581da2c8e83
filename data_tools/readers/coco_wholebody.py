"""COCO-WholeBody 133-keypoint predictions (MMPose, OpenPifPaf) -> ``wholebody``.

Keypoint index ranges: 0-16 COCO body, 17-22 feet, 23-90 face, 91-111 left hand, 112-132 right hand
(hands in OpenPose order). COCO has no neck and no mid-hip: jaxshift's neck and pelvis are the midpoints
of the two shoulders and of the two hips, taken after lifting (so they are exact 3D midpoints), and
missing unless both joints are there.

Accepted files (one sequence per file; ``read_coco_wholebody`` takes a file or a directory of them):

* MMPose JSON: ``[{"frame_id": n, "instances": [{"keypoints": [[x, y]] * 133, "keypoint_scores": [s] * 133}]}]``
* OpenPifPaf video JSON lines: one ``{"frame": n, "predictions": [{"keypoints": [x, y, c] * 133}]}`` per line
* pose-format ``.npz`` exports (``data``, ``mask``, ``confidence``, components BODY/FACE/LEFT_HAND/RIGHT_HAND)

All are 2D pixels: for 3D (``channels="xyz"``, the default) the reader lifts them with depth images
(option ``depth``, a ``data_tools.lift.LiftOptions``), and without depth it is an error;
``channels="xy"`` keeps the pixels, ``"xy_score"`` the pixels and the keypoint score (the inferred neck
and pelvis: the midpoints, with the smaller of the two scores). A keypoint with score <= ``min_confidence`` is missing. With several people per frame the
main person is chosen by ``keypoints.track_main_person``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Callable

import numpy as np

from jaxshift.dataset import Sequence

from data_tools.lift import LiftOptions
from data_tools.readers.common import (
    POSITIVE,
    ReadError,
    SourceData,
    load_json,
    number_array,
    reader_options,
    require_float32,
    shown,
)
from data_tools.readers.keypoints import (
    BODY_SIZE,
    RETIRED_DEPTH_OPTIONS,
    Channels,
    assemble_wholebody,
    check_depth,
    check_labels,
    fill_neck_and_pelvis,
    lift_wholebody,
    need_depth,
    planar_joints,
    source_files,
    track_main_person,
    wholebody_batch,
    wholebody_sequence,
)

NUM_KEYPOINTS = 133
LEFT_HAND = slice(91, 112)
RIGHT_HAND = slice(112, 133)
# jaxshift body order -> COCO index (-1: inferred midpoint).
_BODY_INDEX = (0, -1, 6, 8, 10, 5, 7, 9, -1, 12, 14, 16, 11, 13, 15)
_NPZ_COMPONENTS = (("BODY", 23), ("FACE", 68), ("LEFT_HAND", 21), ("RIGHT_HAND", 21))

# people[t] = [(keypoints (133, 2), scores (133,)), ...]
Frames = list[list[tuple[np.ndarray, np.ndarray]]]


def read_coco_wholebody_file(path: str | Path) -> tuple[np.ndarray, Frames]:
    """Frame numbers (T,) and the people of every frame, from any accepted file."""
    path = Path(path)
    if path.suffix == ".npz":
        return _read_npz(path)
    text_start = _first_text(path)
    if text_start == "[":
        return _read_mmpose(path, load_json(path))
    return _read_openpifpaf_lines(path)


def _first_text(path: Path) -> str:
    try:
        head = path.read_bytes()[:4096].lstrip()
    except OSError as error:
        raise ReadError(path, "", f"cannot read the file ({error.strerror or error})") from None
    if not head:
        raise ReadError(path, "line 1", "the file is empty; expected COCO-WholeBody predictions")
    return chr(head[0])


def _read_mmpose(path: Path, document: Any) -> tuple[np.ndarray, Frames]:
    if not isinstance(document, list) or not document:
        raise ReadError(path, "top level", "expected a non-empty list of frames {frame_id, instances}")
    numbers, frames = [], []
    for index, frame in enumerate(document):
        where = f"frame {index} (list item {index})"
        if not isinstance(frame, dict) or "instances" not in frame:
            raise ReadError(path, where, "expected an object with 'instances'")
        number, people = _frame_people(path, where, frame, ("frame_id", index), "instances",
                                       "expected an object with 'keypoints' and 'keypoint_scores'", _mmpose_person)
        numbers.append(number)
        frames.append(people)
    return _ordered(path, numbers, frames)


def _mmpose_person(path: Path, at: str, instance: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    points = number_array(instance.get("keypoints"), path, f"{at}.keypoints", "keypoints",
                          lambda index: f"keypoint {index[0]}" + (f", {'xy'[index[1]]}" if len(index) > 1 else ""))
    scores = number_array(instance.get("keypoint_scores"), path, f"{at}.keypoint_scores", "keypoint scores",
                          lambda index: f"score of keypoint {index[0]}")
    if points.shape != (NUM_KEYPOINTS, 2):
        raise ReadError(path, f"{at}.keypoints", f"expected {NUM_KEYPOINTS} [x, y] pairs, got shape {points.shape}")
    if scores.shape != (NUM_KEYPOINTS,):
        raise ReadError(path, f"{at}.keypoint_scores", f"expected {NUM_KEYPOINTS} scores, got shape {scores.shape}")
    return points, scores


def _read_openpifpaf_lines(path: Path) -> tuple[np.ndarray, Frames]:
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as error:
        raise ReadError(path, "", f"cannot read the file as UTF-8 text ({error})") from None
    numbers, frames = [], []
    for line_number, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        where = f"line {line_number}"
        try:
            record = json.loads(line, parse_constant=_no_constant)
        except (json.JSONDecodeError, ValueError) as error:
            raise ReadError(path, where, f"expected one JSON object per line ({error})") from None
        if not isinstance(record, dict) or "predictions" not in record:
            raise ReadError(path, where, "expected an object {frame, predictions}")
        number, people = _frame_people(path, where, record, ("frame", len(frames)), "predictions",
                                       "expected an object with 'keypoints'", _openpifpaf_person)
        numbers.append(number)
        frames.append(people)
    if not frames:
        raise ReadError(path, "line 1", "no frames; expected OpenPifPaf JSON lines {frame, predictions}")
    return _ordered(path, numbers, frames)


def _openpifpaf_person(path: Path, at: str, prediction: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    flat = number_array(prediction.get("keypoints"), path, f"{at}.keypoints", "keypoints",
                        lambda index: f"value {index[0]} (keypoint {index[0] // 3}, {('x', 'y', 'c')[index[0] % 3]})")
    if flat.shape != (NUM_KEYPOINTS * 3,):
        raise ReadError(path, f"{at}.keypoints", f"expected {NUM_KEYPOINTS} x, y, c triples, got {flat.size} values")
    triples = flat.reshape(NUM_KEYPOINTS, 3)
    return triples[:, :2], triples[:, 2]


def _frame_people(
    path: Path,
    where: str,
    record: dict[str, Any],
    number: tuple[str, int],
    people_key: str,
    expected_person: str,
    read_person: Callable[[Path, str, dict[str, Any]], tuple[np.ndarray, np.ndarray]],
) -> tuple[int, list[tuple[np.ndarray, np.ndarray]]]:
    """The frame number (``record[number[0]]``, default ``number[1]``) and the people listed under
    ``people_key`` of one frame record, each parsed by ``read_person(path, where, person)``; MMPose and
    OpenPifPaf differ only in these names and in how one person is written."""
    number_key, default = number
    frame_number = record.get(number_key, default)
    if isinstance(frame_number, bool) or not isinstance(frame_number, int):
        raise ReadError(path, f"{where}.{number_key}", f"expected an integer, got {shown(frame_number, 40)}")
    entries = record[people_key]
    if not isinstance(entries, list):
        raise ReadError(path, f"{where}.{people_key}", "expected a list")
    people = []
    for person, entry in enumerate(entries):
        at = f"{where}.{people_key}[{person}]"
        if not isinstance(entry, dict):
            raise ReadError(path, at, expected_person)
        people.append(read_person(path, at, entry))
    return frame_number, people


def _no_constant(name: str) -> float:
    raise ValueError(f"'{name}' is not a finite number")


def _read_npz(path: Path) -> tuple[np.ndarray, Frames]:
    try:
        with np.load(path, allow_pickle=False) as archive:
            arrays = {key: archive[key] for key in ("data", "confidence", "components", "component_sizes")}
            mask = archive["mask"] if "mask" in archive.files else None
    except KeyError as error:
        raise ReadError(path, "", f"missing array {error}; expected a pose-format export (data, confidence, components, component_sizes)") from None
    except (OSError, ValueError) as error:
        raise ReadError(path, "", f"not a readable .npz ({error})") from None
    components = tuple(zip((str(name) for name in arrays["components"]), (int(size) for size in arrays["component_sizes"])))
    if components != _NPZ_COMPONENTS:
        raise ReadError(path, "components", f"expected COCO-WholeBody components {_NPZ_COMPONENTS}, got {components}")
    data, confidence = arrays["data"], arrays["confidence"]
    if data.ndim != 4 or data.shape[2] != NUM_KEYPOINTS or data.shape[3] < 2 or confidence.shape != data.shape[:3]:
        raise ReadError(path, "data", f"expected (T, P, {NUM_KEYPOINTS}, 2) data and (T, P, {NUM_KEYPOINTS}) confidence, got {data.shape} and {confidence.shape}")
    if np.isinf(data).any():
        frame = int(np.argwhere(np.isinf(data))[0, 0])
        raise ReadError(path, f"frame {frame}", "infinite coordinate; expected finite numbers (NaN or mask for missing)")
    require_float32(data[..., :2], path, "data", "coordinates",
                    lambda index: f"frame {index[0]}, person {index[1]}, keypoint {index[2]}, {'xy'[index[3]]}")
    missing = ~np.isfinite(data[..., :2]).all(axis=-1) | ~np.isfinite(confidence)
    if mask is not None:
        missing |= mask.astype(bool)
    scores = np.where(missing, 0.0, confidence)
    frames = [[(data[t, p, :, :2].astype(np.float64), scores[t, p].astype(np.float64)) for p in range(data.shape[1])]
              for t in range(data.shape[0])]
    return np.arange(len(frames), dtype=np.float64), frames


def _ordered(path: Path, numbers: list[int], frames: Frames) -> tuple[np.ndarray, Frames]:
    for previous, number in zip(numbers, numbers[1:]):
        if number <= previous:
            raise ReadError(path, f"frame {number}", f"frame numbers must increase; {number} follows {previous}")
    return np.asarray(numbers, dtype=np.float64), frames


def coco_wholebody_sequence(
    path: str | Path,
    *,
    depth: LiftOptions | None,
    depth_key: str | None = None,
    channels: str = "xyz",
    min_confidence: float = 0.0,
    fps: float | None = None,
    gate: float = 1.0,
    label: int = -1,
) -> Sequence:
    """One predictions file -> a ``wholebody`` Sequence (M=1): lifted with ``depth`` for ``channels``
    "xyz", else kept 2D ("xy", "xy_score")."""
    path = Path(path)
    numbers, frames = read_coco_wholebody_file(path)
    if depth is None and channels == "xyz":
        raise need_depth(path, "COCO-WholeBody keypoints")
    body_only = [[(points[:17], scores[:17] > min_confidence) for points, scores in people] for people in frames]
    main = track_main_person(body_only, gate=gate)
    num_frames = len(frames)
    # (x, y, score) rows, so one assembly carries the scores along.
    body = np.zeros((num_frames, BODY_SIZE, 3))
    body_valid = np.zeros((num_frames, BODY_SIZE), dtype=bool)
    left = np.zeros((num_frames, 21, 3))
    left_valid = np.zeros((num_frames, 21), dtype=bool)
    right = np.zeros((num_frames, 21, 3))
    right_valid = np.zeros((num_frames, 21), dtype=bool)
    for frame, person in enumerate(main):
        if person < 0:
            continue
        points, scores = frames[frame][person]
        rows = np.concatenate([points, scores[:, None]], axis=1)
        seen = scores > min_confidence
        for target, source in enumerate(_BODY_INDEX):
            if source >= 0:
                body[frame, target], body_valid[frame, target] = rows[source], seen[source]
        left[frame], left_valid[frame] = rows[LEFT_HAND], seen[LEFT_HAND]
        right[frame], right_valid[frame] = rows[RIGHT_HAND], seen[RIGHT_HAND]
    rows, mask = assemble_wholebody(body, body_valid, left, left_valid, right, right_valid)
    uv, score = rows[..., :2], rows[..., 2].copy()
    if channels == "xyz":
        joints, mask = lift_wholebody(uv, mask, depth, depth_key, str(path))  # type: ignore[arg-type]
        fill_neck_and_pelvis(joints, mask)
    else:
        fill_neck_and_pelvis(uv, mask, score)
        joints = planar_joints(uv, score, channels)
    return wholebody_sequence(path.stem, joints, mask, numbers, fps, label, str(path), channels)


@reader_options(retired=RETIRED_DEPTH_OPTIONS, fps=POSITIVE, gate=POSITIVE)
def read_coco_wholebody(
    path: str | Path,
    *,
    channels: Channels = "xyz",
    depth: LiftOptions | None = None,
    min_confidence: float = 0.0,
    fps: float | None = None,
    gate: float = 1.0,
    class_names: tuple[str, ...] | list[str] = (),
    labels: dict[str, str] | None = None,
) -> SourceData:
    """COCO-WholeBody prediction files (a file, or a directory of .json/.jsonl/.npz files) as a lazy
    ``wholebody`` stream (M=1). channels and depth as in ``read_openpose``; with several files the depth
    images of file X are ``images/X.npy`` or ``images/X/`` (X = file name without suffix)."""
    root, files, single = source_files(path, (".json", ".jsonl", ".npz"), "no .json, .jsonl or .npz prediction files in the directory")
    source = check_depth(depth, channels)
    if source is None and channels == "xyz":
        raise need_depth(root, "COCO-WholeBody keypoints")
    class_names, labels = check_labels(class_names, labels)

    def read_sequence(file: Path, depth_key: str | None, label: int) -> Sequence:
        return coco_wholebody_sequence(file, depth=source, depth_key=depth_key, channels=channels,
                                       min_confidence=min_confidence, fps=fps, gate=gate, label=label)

    return wholebody_batch("coco_wholebody", root, files, single, class_names, labels, read_sequence, channels=channels)
