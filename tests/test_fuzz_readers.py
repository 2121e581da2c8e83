"""Fuzzing the text parsers: whatever the bytes, nothing but ReadError comes out."""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from data_tools.readers import ReadError
from data_tools.readers.ntu import ntu_sequence, read_ntu_skeleton
from data_tools.readers.openpose import openpose_sequence, read_openpose_frame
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
        st.sampled_from(["nan", "inf", "-1", "0", "99999999999999999999", "1e309", "", "x", "25 25", "4"]),
        st.text(max_size=8),
    ))
    if kind == "insert":
        return "".join(lines[:line] + [replacement + "\n"] + lines[line:])
    tokens = lines[line].split(" ")
    tokens[data.draw(st.integers(0, len(tokens) - 1))] = replacement
    return "".join(lines[:line] + [" ".join(tokens)] + lines[line + 1:])


def only_read_errors(call, path: Path) -> None:
    try:
        call(path)
    except ReadError as error:
        assert str(path) in str(error)


@FUZZ
@given(st.data())
def test_ntu_parser_on_mutated_files(data: st.DataObject) -> None:
    path = scratch("S001C001P001R001A001.skeleton", mutate(VALID_NTU, data).encode("utf-8", "surrogatepass"))
    only_read_errors(ntu_sequence, path)


@FUZZ
@given(st.binary(max_size=300))
def test_ntu_parser_on_arbitrary_bytes(raw: bytes) -> None:
    only_read_errors(read_ntu_skeleton, scratch("S001C001P001R001A002.skeleton", raw))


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
    only_read_errors(read_openpose_frame, path)
    try:
        openpose_sequence(frame_dir, scale_3d=0.001)
    except ReadError:
        pass


@FUZZ
@given(st.data())
def test_openpose_parser_on_mutated_and_random_text(data: st.DataObject) -> None:
    text = mutate(VALID_FRAME.replace(", ", ",\n"), data) if data.draw(st.booleans()) else data.draw(st.text(max_size=60))
    only_read_errors(read_openpose_frame, scratch("mutated_keypoints.json", text.encode("utf-8", "surrogatepass")))
