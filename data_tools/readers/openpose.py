"""OpenPose per-frame JSON (``*_keypoints.json``): BODY_25 or COCO-18 body plus both hands, 2D or 3D.

One sequence is one directory of per-frame files (sorted by the frame number in ``..._<n>_keypoints.json``,
else by name). ``read_openpose`` takes such a directory, or a directory of them (one sequence each).

Mapping to ``wholebody``: body joints 0..14 of BODY_25 (``jaxshift.skeleton.BODY25_POINTS``: nose as
head, neck, arms, mid-hip as pelvis, legs); for COCO-18 the same joints by name, with the pelvis
inferred as the midpoint of the hips (COCO-18 has no mid-hip); hands: ``OPENPOSE_HAND_POINTS`` of
``hand_left/right_keypoints_*``. A keypoint with confidence <= ``min_confidence`` (OpenPose writes 0 for
"not detected") is missing.

Coordinates: ``pose_keypoints_3d`` (x, y, z, score per point) when present, times ``scale_3d`` (OpenPose
writes them in the units of its camera calibration, so the factor must be given: 0.001 for millimetres).
``pose_keypoints_2d`` (pixels) become 3D only through ``data_tools.lift`` with depth images
(option ``depth``, a ``LiftOptions``); a 2D-only source without them is an error. ``variant`` forces one.
``channels="xy"`` / ``"xy_score"`` keep ``pose_keypoints_2d`` as pixels instead (with the OpenPose score as
the third channel for ``xy_score``; the inferred COCO-18 pelvis takes the smaller hip score).

A malformed frame file costs only itself: in a batch read it is listed in ``SourceData.failures`` by
file name and the clip keeps it as a frame where nobody was detected (every joint missing), as long as
at least one frame of the clip is readable; the build's ``preprocess.min_complete_frames`` then decides,
as for any clip, whether enough complete frames remain. ``openpose_sequence`` without ``bad_frames``
and ``read_openpose_frame`` raise on a malformed frame instead.

Several people per frame: the main person is chosen by ``keypoints.track_main_person`` (tracks from
``person_id`` when OpenPose tracking was on, else nearest-centroid matching; the track with the largest
summed body size wins), so the same person is kept in every frame.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from jaxshift.dataset import Sequence

from data_tools.lift import LiftOptions
from data_tools.readers.common import (
    POSITIVE,
    OptionError,
    ReadError,
    SourceData,
    load_json,
    number_array,
    reader_options,
    require_dir,
    shown,
)
from data_tools.readers.keypoints import (
    BODY_SIZE,
    LEFT_HIP,
    PELVIS,
    RETIRED_DEPTH_OPTIONS,
    RIGHT_HIP,
    Channels,
    assemble_wholebody,
    check_depth,
    check_labels,
    fill_midpoint,
    lift_wholebody,
    need_depth,
    planar_joints,
    track_main_person,
    wholebody_batch,
    wholebody_sequence,
)

BODY_POINTS = {"body25": 25, "coco18": 18}
HAND_POINTS = 21
# jaxshift body order -> source index; -1 = inferred (COCO-18 pelvis = midpoint of the hips).
BODY_INDEX = {
    "body25": tuple(range(BODY_SIZE)),
    "coco18": (0, 1, 2, 3, 4, 5, 6, 7, -1, 8, 9, 10, 11, 12, 13),
}
# The frame number in a file name ``..._<n>_keypoints.json`` (also what the live follower orders by).
FRAME_NUMBER = re.compile(r"(\d+)(?:_keypoints)?\.json$")
_PARTS = ("pose", "hand_left", "hand_right")


@dataclass(frozen=True)
class OpenPosePerson:
    """One person of one frame. Each keypoint array is (P, 3) = x, y, confidence (2D) or (P, 4) = x, y, z,
    score (3D), or None when OpenPose did not write that part."""

    person_id: int
    pose_2d: np.ndarray | None
    pose_3d: np.ndarray | None
    hand_left_2d: np.ndarray | None
    hand_left_3d: np.ndarray | None
    hand_right_2d: np.ndarray | None
    hand_right_3d: np.ndarray | None


@dataclass(frozen=True)
class OpenPoseFrame:
    path: Path
    version: float | None
    people: tuple[OpenPosePerson, ...]


def read_openpose_frame(path: str | Path) -> OpenPoseFrame:
    """Parse one OpenPose JSON frame; anything but the documented structure is a ReadError."""
    path = Path(path)
    document = load_json(path)
    if not isinstance(document, dict):
        raise ReadError(path, "top level", f"expected a JSON object with 'people', got {type(document).__name__}")
    if "people" not in document:
        raise ReadError(path, "top level", "expected a 'people' list")
    people_value = document["people"]
    if not isinstance(people_value, list):
        raise ReadError(path, "people", f"expected a list, got {type(people_value).__name__}")
    version = document.get("version")
    if version is not None and (isinstance(version, bool) or not isinstance(version, (int, float))):
        raise ReadError(path, "version", f"expected a number, got {shown(version, 40)}")
    people = tuple(_read_person(path, index, person) for index, person in enumerate(people_value))
    return OpenPoseFrame(path=path, version=None if version is None else float(version), people=people)


def _read_person(path: Path, index: int, person: Any) -> OpenPosePerson:
    where = f"people[{index}]"
    if not isinstance(person, dict):
        raise ReadError(path, where, f"expected an object, got {type(person).__name__}")
    person_id = person.get("person_id", -1)
    if isinstance(person_id, list) and len(person_id) == 1:
        person_id = person_id[0]
    if isinstance(person_id, bool) or not isinstance(person_id, int):
        raise ReadError(path, f"{where}.person_id", f"expected an integer or [integer], got {shown(person_id, 40)}")
    arrays: dict[str, np.ndarray | None] = {}
    for part in _PARTS:
        for dims, width in (("2d", 3), ("3d", 4)):
            key = f"{part}_keypoints_{dims}"
            arrays[f"{part}_{dims}"] = _keypoints(path, f"{where}.{key}", person.get(key), width, part)
    return OpenPosePerson(person_id=person_id, **arrays)


def _keypoints(path: Path, where: str, value: Any, width: int, part: str) -> np.ndarray | None:
    if value is None:
        return None
    fields = ("x", "y", "confidence") if width == 3 else ("x", "y", "z", "score")
    flat = number_array(value, path, where, "keypoints",
                        lambda index: f"value {index[0]} (keypoint {index[0] // width}, {fields[index[0] % width]})")
    if flat.ndim != 1:
        raise ReadError(path, where, "expected a flat list of numbers")
    if flat.size == 0:
        return None
    if flat.size % width:
        raise ReadError(path, where, f"expected {width} values per keypoint, got {flat.size} values")
    points = flat.reshape(-1, width)
    allowed = (HAND_POINTS,) if part != "pose" else tuple(BODY_POINTS.values())
    if len(points) not in allowed:
        expected = " or ".join(str(count) for count in allowed)
        raise ReadError(path, where, f"expected {expected} keypoints, got {len(points)}")
    return points


def sequence_frames(directory: Path) -> list[tuple[int, Path]]:
    """(frame number, file) of a sequence directory, in frame order."""
    files = [file for file in directory.iterdir() if file.suffix == ".json" and file.is_file()]
    if not files:
        raise ReadError(directory, "", "no OpenPose .json frames in the directory")
    numbers = [FRAME_NUMBER.search(file.name) for file in files]
    if all(numbers):
        frames = sorted((int(match.group(1)), file) for match, file in zip(numbers, files))  # type: ignore[union-attr]
        for (first, file), (second, other) in zip(frames, frames[1:]):
            if first == second:
                raise ReadError(other, "file name", f"frame number {second} also used by {file.name}")
        return frames
    return list(enumerate(sorted(files)))


def openpose_sequence(
    directory: str | Path,
    *,
    variant: Literal["auto", "2d", "3d"] = "auto",
    body: Literal["auto", "body25", "coco18"] = "auto",
    depth: LiftOptions | None = None,
    depth_key: str | None = None,
    channels: str = "xyz",
    scale_3d: float | None = None,
    min_confidence: float = 0.0,
    fps: float | None = None,
    gate: float = 1.0,
    label: int = -1,
    bad_frames: list[tuple[str, str]] | None = None,
) -> Sequence:
    """One directory of OpenPose frames -> a ``wholebody`` Sequence (M=1, the main person) of ``channels``.

    bad_frames: None raises the ReadError of the first malformed frame; a list receives (file, message)
    for each malformed frame instead, and the clip keeps that frame with every joint missing (a clip with
    no readable frame at all is still a ReadError).
    """
    directory = Path(directory)
    numbered = sequence_frames(directory)
    bad: list[tuple[str, str]] = []
    try:
        sequence = _read_clip(directory, numbered, bad if bad_frames is not None else None, variant=variant,
                              body=body, depth=depth, depth_key=depth_key, channels=channels, scale_3d=scale_3d,
                              min_confidence=min_confidence, fps=fps, gate=gate, label=label)
    except ReadError:
        if bad_frames is not None:
            bad_frames.extend(bad)
        raise
    if bad_frames is not None:
        kept = len(numbered) - len(bad)
        bad_frames.extend((file, f"{message}; this frame is left out (its joints missing), clip {directory.name} "
                           f"keeps its other {kept} of {len(numbered)} frames") for file, message in bad)
    return sequence


def _read_clip(
    directory: Path,
    numbered: list[tuple[int, Path]],
    bad: list[tuple[str, str]] | None,
    *,
    variant: str,
    body: str,
    depth: LiftOptions | None,
    depth_key: str | None,
    channels: str,
    scale_3d: float | None,
    min_confidence: float,
    fps: float | None,
    gate: float,
    label: int,
) -> Sequence:
    """``openpose_sequence``'s work; a malformed frame raises when ``bad`` is None, else is recorded there
    and read as a frame without people."""
    frames = [_frame_or_empty(file, bad) for _, file in numbered]
    body = _body_format(frames, body)
    use_3d = _use_3d(frames, variant) if channels == "xyz" else _planar(frames, variant, channels, directory)
    dims = "3d" if use_3d else "2d"
    for index, frame in enumerate(frames):
        for person_index, person in enumerate(frame.people):
            pose = getattr(person, f"pose_{dims}")
            if pose is not None and len(pose) != BODY_POINTS[body]:
                error = ReadError(frame.path, f"people[{person_index}].pose_keypoints_{dims}",
                                  f"expected {BODY_POINTS[body]} keypoints ({body}) like the other frames, got {len(pose)}")
                frames[index] = _bad_frame(frame.path, error, bad)
                break
    if bad is not None and len(bad) == len(frames):
        raise ReadError(directory, "", f"none of its {len(frames)} frames is readable (each is listed)")
    if use_3d and scale_3d is None:
        raise ReadError(
            directory, "", "has pose_keypoints_3d, whose unit is that of the OpenPose camera calibration; set "
            "the reader option scale_3d (0.001 when the calibration was in millimetres)"
        )
    if not use_3d and channels == "xyz" and depth is None:
        raise need_depth(directory, "these OpenPose keypoints (pose_keypoints_2d)")

    def body_of(person: OpenPosePerson) -> tuple[np.ndarray, np.ndarray]:
        points = getattr(person, f"pose_{dims}")
        if points is None:
            return np.zeros((1, 2)), np.zeros(1, dtype=bool)
        return points[:, :-1], points[:, -1] > min_confidence

    main = track_main_person(
        [[body_of(person) for person in frame.people] for frame in frames],
        ids=[[person.person_id for person in frame.people] for frame in frames],
        gate=gate,
    )
    width = 3 if use_3d else 2
    num_frames = len(frames)
    # Rows are OpenPose's own (coordinates, then the score), so one assembly carries both.
    body_rows = np.zeros((num_frames, BODY_SIZE, width + 1))
    body_read = np.zeros((num_frames, BODY_SIZE), dtype=bool)
    hands = {side: np.zeros((num_frames, HAND_POINTS, width + 1)) for side in ("left", "right")}
    hands_read = {side: np.zeros((num_frames, HAND_POINTS), dtype=bool) for side in ("left", "right")}
    for frame_index, (frame, person_index) in enumerate(zip(frames, main)):
        if person_index < 0:
            continue
        person = frame.people[person_index]
        pose = getattr(person, f"pose_{dims}")
        if pose is not None:
            for target, source in enumerate(BODY_INDEX[body]):
                if source >= 0:
                    body_rows[frame_index, target] = pose[source]
                    body_read[frame_index, target] = True
        for side in ("left", "right"):
            hand = getattr(person, f"hand_{side}_{dims}")
            if hand is not None:
                hands[side][frame_index] = hand
                hands_read[side][frame_index] = True
    rows, read = assemble_wholebody(body_rows, body_read, hands["left"], hands_read["left"],
                                    hands["right"], hands_read["right"])
    points, score = rows[..., :width], rows[..., -1].copy()
    valid = read & (score > min_confidence)
    if use_3d:
        joints = points * float(scale_3d)  # type: ignore[arg-type]
    elif channels == "xyz":
        joints, valid = lift_wholebody(points, valid, depth, depth_key, str(directory))  # type: ignore[arg-type]
    else:
        joints = points
    if body == "coco18":
        fill_midpoint(joints, valid, PELVIS, RIGHT_HIP, LEFT_HIP, score)
    if channels != "xyz":
        joints = planar_joints(joints, score, channels)
    numbers = np.array([number for number, _ in numbered], dtype=np.float64)
    return wholebody_sequence(directory.name, joints, valid, numbers, fps, label, str(directory), channels)


def _frame_or_empty(file: Path, bad: list[tuple[str, str]] | None) -> OpenPoseFrame:
    try:
        return read_openpose_frame(file)
    except ReadError as error:
        return _bad_frame(file, error, bad)


def _bad_frame(file: Path, error: ReadError, bad: list[tuple[str, str]] | None) -> OpenPoseFrame:
    """A frame without people in place of a malformed one (recorded in ``bad``); re-raises without ``bad``."""
    if bad is None:
        raise error
    bad.append((str(file), str(error)))
    return OpenPoseFrame(path=file, version=None, people=())


def _body_format(frames: list[OpenPoseFrame], body: str) -> str:
    counts = {
        len(points)
        for frame in frames
        for person in frame.people
        for points in (person.pose_2d, person.pose_3d)
        if points is not None
    }
    if body != "auto":
        if body not in BODY_POINTS:
            raise ValueError(f"body must be 'auto', 'body25' or 'coco18', got {body!r}")
        return body
    if len(counts) > 1:
        raise ReadError(frames[0].path.parent, "", f"mixes body formats ({sorted(counts)} keypoints); expected one of BODY_25 (25) or COCO-18 (18)")
    count = counts.pop() if counts else 25
    return "body25" if count == 25 else "coco18"


def _planar(frames: list[OpenPoseFrame], variant: str, channels: str, directory: Path) -> bool:
    """False (the 2D keypoints are read) for 2D ``channels``, after checking that the clip has them."""
    if variant == "3d":
        raise ValueError(f"variant '3d' reads pose_keypoints_3d; channels '{channels}' keeps pose_keypoints_2d")
    people = [person for frame in frames for person in frame.people]
    if not any(person.pose_2d is not None for person in people) and any(person.pose_3d is not None for person in people):
        raise ReadError(directory, "", f"has only pose_keypoints_3d; channels '{channels}' needs pose_keypoints_2d")
    return False


def _use_3d(frames: list[OpenPoseFrame], variant: str) -> bool:
    has_3d = any(person.pose_3d is not None for frame in frames for person in frame.people)
    if variant == "auto":
        return has_3d
    if variant == "3d":
        if not has_3d:
            raise ReadError(frames[0].path.parent, "", "variant '3d' was asked for but no frame has pose_keypoints_3d")
        return True
    if variant == "2d":
        return False
    raise ValueError(f"variant must be 'auto', '2d' or '3d', got {variant!r}")


@reader_options(retired=RETIRED_DEPTH_OPTIONS, scale_3d=POSITIVE, fps=POSITIVE, gate=POSITIVE)
def read_openpose(
    path: str | Path,
    *,
    variant: Literal["auto", "2d", "3d"] = "auto",
    body: Literal["auto", "body25", "coco18"] = "auto",
    channels: Channels = "xyz",
    depth: LiftOptions | None = None,
    scale_3d: float | None = None,
    min_confidence: float = 0.0,
    fps: float | None = None,
    gate: float = 1.0,
    class_names: tuple[str, ...] | list[str] = (),
    labels: dict[str, str] | None = None,
) -> SourceData:
    """OpenPose JSON sequences as a lazy ``wholebody`` stream (M=1).

    path: a directory of frames (one sequence) or a directory of such directories (one sequence each).
    channels: "xyz" (3D: pose_keypoints_3d, or 2D lifted with ``depth``), "xy" (pixels) or "xy_score"
    (pixels and the OpenPose score); 2D channels read pose_keypoints_2d and take no depth.
    depth: how 2D keypoints are lifted (``data_tools.lift.LiftOptions``; a YAML mapping
    ``{images, intrinsics, scale, body_window, hand_window, body_rule, hand_rule}``); with several
    sequences the depth images of sequence X are ``images/X.npy`` or ``images/X/``.
    labels: sequence name -> class name (one of ``class_names``); sequences without one get label -1.
    """
    root = require_dir(path, "OpenPose JSON frames (or of sequence directories)")
    if variant == "3d" and channels != "xyz":
        raise OptionError("channels", channels, "'xyz' with variant '3d' (2D channels read pose_keypoints_2d)")
    source = check_depth(depth, channels)
    class_names, labels = check_labels(class_names, labels)
    if any(file.suffix == ".json" for file in root.iterdir()):
        directories, single = [root], True
    else:
        directories, single = sorted(entry for entry in root.iterdir() if entry.is_dir()), False
        if not directories:
            raise ReadError(root, "", "no OpenPose .json frames and no sequence directories")
    failures: list[tuple[str, str]] = []

    def read_sequence(directory: Path, depth_key: str | None, label: int) -> Sequence:
        return openpose_sequence(
            directory, variant=variant, body=body, depth=source, depth_key=depth_key, channels=channels,
            scale_3d=scale_3d, min_confidence=min_confidence, fps=fps, gate=gate, label=label,
            bad_frames=failures,
        )

    return wholebody_batch("openpose", root, directories, single, class_names, labels, read_sequence,
                           name_of=lambda directory: directory.name, failures=failures, channels=channels)
