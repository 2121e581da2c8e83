"""Fuzzing the text parsers against independent decoders of the formats.

Properties, for any bytes (a mutated valid file or random data):
* the reader raises only ReadError, and the message names the file;
* the reader returns data exactly when the independent decoder below finds the file valid, and then
  the arrays equal what the decoder reads from the text (so garbage is never returned as data, and a
  valid file is never refused);
* a valid file written from known values reads back as exactly those values (round trip).
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from data_tools.readers import ReadError
from data_tools.readers.ntu import ntu_sequence, read_ntu_skeleton
from data_tools.readers.openpose import openpose_sequence, read_openpose_frame
from jaxshift.skeleton import BODY25_POINTS
from test_readers_ntu import moving_body, skeleton_text

# JAXSHIFT_FUZZ_EXAMPLES raises the count for a longer hunt; the suite keeps it small to stay fast.
FUZZ = settings(max_examples=int(os.environ.get("JAXSHIFT_FUZZ_EXAMPLES", "60")), deadline=None, suppress_health_check=[HealthCheck.too_slow])
VALID_NTU = skeleton_text([[b] for b in moving_body(2, 0.0, 0.1)] + [[]])
VALID_FRAME = json.dumps({
    "version": 1.3,
    "people": [{
        "person_id": [-1],
        "pose_keypoints_2d": np.arange(75, dtype=float).tolist(),
        "hand_left_keypoints_2d": [1.0] * 63,
        "hand_right_keypoints_2d": [],
        "pose_keypoints_3d": np.arange(100, dtype=float).tolist(),
    }],
})
_SCRATCH = Path(tempfile.mkdtemp(prefix="jaxshift-fuzz-"))


def scratch(name: str, data: bytes) -> Path:
    path = _SCRATCH / name
    path.write_bytes(data)
    return path


def mutate(text: str, data: st.DataObject) -> str:
    """Cut, delete, duplicate or replace a piece of a valid file."""
    lines = text.splitlines(keepends=True)
    kind = data.draw(st.sampled_from(["truncate", "replace_token", "delete_line", "duplicate_line", "insert"]))
    if kind == "truncate":
        return text[: data.draw(st.integers(0, len(text)))]
    line = data.draw(st.integers(0, len(lines) - 1))
    if kind == "delete_line":
        return "".join(lines[:line] + lines[line + 1:])
    if kind == "duplicate_line":
        return "".join(lines[: line + 1] + lines[line:])
    replacement = data.draw(st.one_of(
        st.sampled_from(["nan", "inf", "-1", "0", "99999999999999999999", "1e309", "1e39", "-3.5e38", "3.4e38",
                         "", "x", "25 25", "4", "true"]),
        st.text(max_size=8),
    ))
    if kind == "insert":
        return "".join(lines[:line] + [replacement + "\n"] + lines[line:])
    tokens = lines[line].split(" ")
    tokens[data.draw(st.integers(0, len(tokens) - 1))] = replacement
    return "".join(lines[:line] + [" ".join(tokens)] + lines[line + 1:])


def _fits_float32(number: float) -> bool:
    """Finite, and still finite once rounded to float32 (the precision datasets store)."""
    if not math.isfinite(number):
        return False
    with np.errstate(over="ignore"):
        return math.isfinite(float(np.float32(number)))


# ---- NTU .skeleton ------------------------------------------------------------------------------------

def decode_ntu(raw: bytes) -> list[list[tuple[int, np.ndarray]]] | None:
    """An independent decoder of the documented .skeleton grammar: frames[t] = [(body id, (25, 3) x y z)]
    or None when the bytes are not a valid file (joint values must be finite float32, states 0/1/2)."""
    try:
        text = raw.decode("ascii")
    except UnicodeDecodeError:
        return None
    tokens = [line.split() for line in text.splitlines() if line.strip()]
    position = 0

    def take(count: int) -> list[str]:
        nonlocal position
        if position >= len(tokens) or len(tokens[position]) != count:
            raise ValueError
        position += 1
        return tokens[position - 1]

    try:
        num_frames = int(take(1)[0])
        if num_frames < 1:
            return None
        frames = []
        for _ in range(num_frames):
            num_bodies = int(take(1)[0])
            if num_bodies < 0:
                return None
            bodies = []
            for _ in range(num_bodies):
                header = take(10)
                body_id = int(header[0])
                [int(header[index]) for index in (1, 2, 3, 4, 5, 6, 9)]
                if not all(math.isfinite(float(header[index])) for index in (7, 8)):
                    return None
                if int(take(1)[0]) != 25:
                    return None
                rows = [take(12) for _ in range(25)]
                values = [[float(token) for token in row[:11]] for row in rows]
                if not all(_fits_float32(value) for row in values for value in row):
                    return None
                if not all(int(row[11]) in (0, 1, 2) for row in rows):
                    return None
                bodies.append((body_id, np.array([row[:3] for row in values])))
            frames.append(bodies)
    except ValueError:
        return None
    return frames if position == len(tokens) else None


def check_ntu_against_decoder(path: Path) -> None:
    expected = decode_ntu(path.read_bytes())
    try:
        skeleton = read_ntu_skeleton(path)
    except ReadError as error:
        assert str(path) in str(error)
        assert expected is None, f"a valid file was refused: {error}"
        return
    assert expected is not None, "the reader returned data for a file the format does not allow"
    assert len(skeleton.frames) == len(expected)
    for bodies, expected_bodies in zip(skeleton.frames, expected, strict=True):
        assert [body.body_id for body in bodies] == [body_id for body_id, _ in expected_bodies]
        for body, (_, positions) in zip(bodies, expected_bodies, strict=True):
            np.testing.assert_array_equal(body.position, positions)


def test_the_ntu_decoder_accepts_the_valid_file_and_rejects_an_overflow() -> None:
    # The oracle itself must be able to say both yes and no, or the properties below could not fail.
    assert decode_ntu(VALID_NTU.encode()) is not None
    assert decode_ntu(VALID_NTU.replace("0.1 ", "1e39 ", 1).encode()) is None


@FUZZ
@given(st.data())
def test_ntu_parser_on_mutated_files(data: st.DataObject) -> None:
    path = scratch("S001C001P001R001A001.skeleton", mutate(VALID_NTU, data).encode("utf-8", "surrogatepass"))
    check_ntu_against_decoder(path)
    try:
        ntu_sequence(path)
    except ReadError as error:
        assert str(path) in str(error)


@FUZZ
@given(st.binary(max_size=300))
def test_ntu_parser_on_arbitrary_bytes(raw: bytes) -> None:
    check_ntu_against_decoder(scratch("S001C001P001R001A002.skeleton", raw))


# Any float32 but 0 (a joint at the origin is Kinect's "no data"), so every joint must come back observed.
COORDINATES = st.floats(min_value=-1e6, max_value=1e6, width=32).map(lambda value: value or 0.5)


@FUZZ
@given(st.integers(1, 4).flatmap(lambda frames: arrays(np.float32, (frames, 25, 3), elements=COORDINATES)))
def test_ntu_round_trip_gives_back_exactly_the_written_joints(frames: np.ndarray) -> None:
    positions = frames.astype(np.float64)
    # skeleton_text writes each float64 as its shortest exact text, so the values must come back bit for bit.
    path = scratch("S002C003P004R005A006.skeleton", skeleton_text([[body] for body in positions]).encode())
    sequence = ntu_sequence(path, max_persons=2)
    assert sequence.joints.shape == (len(frames), 2, 25, 3)
    np.testing.assert_array_equal(sequence.joints[:, 0], positions.astype(np.float32))
    assert sequence.mask[:, 0].all() and not sequence.mask[:, 1].any()
    assert (sequence.label, sequence.setup, sequence.camera, sequence.subject, sequence.replication) == (5, 2, 3, 4, 5)


# ---- OpenPose JSON frame -----------------------------------------------------------------------------

_PARTS = {"pose": (25, 18), "hand_left": (21,), "hand_right": (21,)}


def _is_number(value: Any) -> bool:
    """A JSON number (not true/false) that float32 holds."""
    try:
        return type(value) in (int, float) and _fits_float32(float(value))
    except OverflowError:  # an integer beyond float64
        return False


def decode_openpose(document: Any) -> dict[tuple[int, str], np.ndarray] | None:
    """An independent decoder of the documented frame structure: {(person, key): (P, width) array} for
    every non-empty keypoint list, or None when the document is not a valid frame."""
    if not isinstance(document, dict) or not isinstance(document.get("people"), list):
        return None
    version = document.get("version")
    if version is not None and type(version) not in (int, float):
        return None
    arrays = {}
    for index, person in enumerate(document["people"]):
        if not isinstance(person, dict):
            return None
        person_id = person.get("person_id", -1)
        if isinstance(person_id, list) and len(person_id) == 1:
            person_id = person_id[0]
        if type(person_id) is not int:
            return None
        for part, counts in _PARTS.items():
            for dims, width in (("2d", 3), ("3d", 4)):
                key = f"{part}_keypoints_{dims}"
                value = person.get(key)
                if value is None:
                    continue
                if not isinstance(value, list) or not all(_is_number(item) for item in value):
                    return None
                if not value:
                    continue
                if len(value) % width or len(value) // width not in counts:
                    return None
                arrays[(index, key)] = np.array(value, dtype=np.float64).reshape(-1, width)
    return arrays


def decode_openpose_file(raw: bytes) -> dict[tuple[int, str], np.ndarray] | None:
    """``decode_openpose`` of a file's bytes: None unless they are UTF-8 JSON without NaN/Infinity."""
    try:
        document = json.loads(raw.decode("utf-8"), parse_constant=_no_constant)
    except (UnicodeDecodeError, ValueError, RecursionError):
        return None
    return decode_openpose(document)


def _no_constant(name: str) -> float:
    raise ValueError(name)


def check_openpose_against_decoder(path: Path) -> None:
    expected = decode_openpose_file(path.read_bytes())
    try:
        frame = read_openpose_frame(path)
    except ReadError as error:
        assert str(path) in str(error)
        assert expected is None, f"a valid frame was refused: {error}"
        return
    assert expected is not None, "the reader returned data for a frame the format does not allow"
    got = {}
    for index, person in enumerate(frame.people):
        for part in _PARTS:
            for dims in ("2d", "3d"):
                array = getattr(person, f"{part}_{dims}")
                if array is not None:
                    got[(index, f"{part}_keypoints_{dims}")] = array
    assert sorted(got) == sorted(expected)
    for key, array in expected.items():
        np.testing.assert_array_equal(got[key], array)


def test_the_openpose_decoder_accepts_the_valid_frame_and_rejects_an_overflow() -> None:
    document = json.loads(VALID_FRAME)
    assert decode_openpose(document)
    document["people"][0]["pose_keypoints_2d"][4] = 1e39
    assert decode_openpose(document) is None


JSON_VALUES = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(max_size=5),
    lambda children: st.lists(children, max_size=6) | st.dictionaries(
        st.sampled_from(["people", "person_id", "pose_keypoints_2d", "pose_keypoints_3d", "hand_left_keypoints_2d",
                         "hand_right_keypoints_3d", "version", "face_keypoints_2d"]), children, max_size=5),
    max_leaves=40,
)


@FUZZ
@given(JSON_VALUES)
def test_openpose_parser_on_arbitrary_json(document: object) -> None:
    frame_dir = _SCRATCH / "openpose_json"
    frame_dir.mkdir(exist_ok=True)
    path = frame_dir / "clip_000000000000_keypoints.json"
    path.write_text(json.dumps(document))
    check_openpose_against_decoder(path)
    try:
        openpose_sequence(frame_dir, scale_3d=0.001)
    except ReadError as error:
        assert str(frame_dir) in str(error)


BAD_NUMBERS = st.sampled_from([1e39, -1e39, 3.5e38, 1e308, True, "1", None, [1.0]])


@FUZZ
@given(st.data())
def test_openpose_frames_with_one_value_replaced(data: st.DataObject) -> None:
    """A valid frame with one keypoint value replaced: refused exactly when the value is not a float32 number."""
    document = json.loads(VALID_FRAME)
    key = data.draw(st.sampled_from(["pose_keypoints_2d", "hand_left_keypoints_2d", "pose_keypoints_3d"]))
    values = document["people"][0][key]
    values[data.draw(st.integers(0, len(values) - 1))] = data.draw(BAD_NUMBERS | st.floats(-1e6, 1e6, width=32))
    path = scratch("replaced_keypoints.json", json.dumps(document).encode())
    check_openpose_against_decoder(path)


@FUZZ
@given(st.data())
def test_openpose_parser_on_mutated_and_random_text(data: st.DataObject) -> None:
    text = mutate(VALID_FRAME.replace(", ", ",\n"), data) if data.draw(st.booleans()) else data.draw(st.text(max_size=60))
    check_openpose_against_decoder(scratch("mutated_keypoints.json", text.encode("utf-8", "surrogatepass")))


@FUZZ
@given(st.lists(st.lists(st.floats(-1e4, 1e4, width=32), min_size=100, max_size=100), min_size=1, max_size=3))
def test_openpose_3d_round_trip_gives_back_exactly_the_written_keypoints(frames: list) -> None:
    frame_dir = _SCRATCH / "openpose_3d"
    frame_dir.mkdir(exist_ok=True)
    for old in frame_dir.glob("*.json"):
        old.unlink()
    for index, values in enumerate(frames):
        values = [value if (position % 4) != 3 else 0.9 for position, value in enumerate(values)]  # scores
        (frame_dir / f"c_{index:012d}_keypoints.json").write_text(json.dumps({"people": [{"pose_keypoints_3d": values}]}))
    sequence = openpose_sequence(frame_dir, scale_3d=1.0)
    pose = np.array(frames, dtype=np.float64).reshape(len(frames), 25, 4)[:, :, :3]
    body = list(BODY25_POINTS)
    np.testing.assert_array_equal(sequence.joints[:, 0, :15], pose[:, body].astype(np.float32))
    assert sequence.mask[:, 0, :15].all() and not sequence.mask[:, 0, 15:].any()
