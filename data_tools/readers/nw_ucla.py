"""Northwestern-UCLA Multiview Action 3D skeletons (Kinect v1, 20 joints), the CTR-GCN ``all_sqe`` JSON.

Each ``aAA_sSS_eEE_vVV.json`` holds ``{"file_name", "skeletons": [[[x, y, z] x 20] x T], "label": 1..10}``
in Kinect v1 camera space (metres). The sequence keeps the ``kinect_v1`` layout, M=1; label = label - 1;
metadata: subject = SS, camera = view VV, replication = EE (setup -1). The JSON label must agree with
the action id (a07 and a10 do not exist). Every sequence is kept, also the single-frame ones: the
standard cross-view protocol (train views 1-2, test view 3) uses all 1,484.
A joint at exactly (0, 0, 0) is missing, never a coordinate.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from jaxshift.dataset import DatasetInfo, Sequence
from jaxshift.skeleton import get_layout

from data_tools.readers.common import (
    POSITIVE,
    ReadError,
    SourceData,
    collect,
    load_json,
    number_array,
    reader_options,
    reader_sequence,
    require_dir,
    shown,
)

NUM_JOINTS = 20
ACTION_IDS: tuple[int, ...] = (1, 2, 3, 4, 5, 6, 8, 9, 11, 12)
CLASS_NAMES: tuple[str, ...] = (
    "pick up with one hand",
    "pick up with two hands",
    "drop trash",
    "walk around",
    "sit down",
    "stand up",
    "donning",
    "doffing",
    "throw",
    "carry",
)
_NAME = re.compile(r"a(\d{2})_s(\d{2})_e(\d{2})_v(\d{2})")
_JOINT_NAMES = get_layout("kinect_v1").joint_names


def _joint(index: tuple[int, ...]) -> str:
    """Index (joint, axis) of one frame's [x, y, z] list -> words for an error message."""
    return f"joint {index[0]} ({_JOINT_NAMES[index[0]]})" + (f", {'xyz'[index[1]]}" if len(index) > 1 else "")


def nw_ucla_sequence(path: str | Path, fps: float | None = None) -> Sequence:
    """One NW-UCLA JSON file -> a ``kinect_v1`` Sequence (M=1)."""
    path = Path(path)
    match = _NAME.fullmatch(path.stem)
    if match is None:
        raise ReadError(path, "file name", "expected aAA_sSS_eEE_vVV.json (action, subject, repetition, view)")
    action, subject, repetition, view = (int(group) for group in match.groups())
    if action not in ACTION_IDS:
        raise ReadError(path, "file name", f"action a{action:02d} is not an NW-UCLA action; expected one of {ACTION_IDS}")
    document = load_json(path)
    if not isinstance(document, dict):
        raise ReadError(path, "top level", "expected an object {file_name, skeletons, label}")
    for key in ("skeletons", "label"):
        if key not in document:
            raise ReadError(path, "top level", f"missing '{key}'")
    file_name = document.get("file_name", path.stem)
    if file_name != path.stem:
        raise ReadError(path, "file_name", f"is {shown(file_name, 60)}; expected {path.stem!r}, the file's own name")
    label = document["label"]
    expected_label = ACTION_IDS.index(action) + 1
    if isinstance(label, bool) or not isinstance(label, int) or label != expected_label:
        raise ReadError(path, "label", f"is {shown(label, 40)}; action a{action:02d} has label {expected_label}")
    skeletons = document["skeletons"]
    if not isinstance(skeletons, list) or not skeletons:
        raise ReadError(path, "skeletons", "expected a non-empty list of frames")
    try:
        joints = number_array(skeletons, path, "skeletons", "joints")
    except ReadError:
        joints = None
    if joints is None or joints.shape[1:] != (NUM_JOINTS, 3):
        # Find the first bad frame so the message can name it.
        for frame, points in enumerate(skeletons):
            array = number_array(points, path, f"skeletons frame {frame}", "joints", _joint)
            if array.shape != (NUM_JOINTS, 3):
                raise ReadError(path, f"skeletons frame {frame}", f"expected {NUM_JOINTS} joints of [x, y, z], got shape {array.shape}")
        raise ReadError(path, "skeletons", f"expected frames of {NUM_JOINTS} joints of [x, y, z]")
    mask = np.any(joints != 0.0, axis=-1)
    frames = np.arange(len(skeletons), dtype=np.float64)
    return reader_sequence(
        path.stem,
        joints[:, None],
        mask[:, None],
        path=path,
        layout="kinect_v1",
        frame_time=frames / fps if fps else frames,
        label=label - 1,
        subject=subject,
        camera=view,
        replication=repetition,
        source_file=str(path),
    )


@reader_options(fps=POSITIVE)
def read_nw_ucla(path: str | Path, *, fps: float | None = None) -> SourceData:
    """The ``all_sqe`` directory as a lazy ``kinect_v1`` stream, sorted by file name.

    fps: the JSON does not record the frame rate (Kinect v1 is nominally 30 fps); without it frame_time is the frame index.
    """
    root = require_dir(path, "NW-UCLA JSON files (all_sqe)")
    files = sorted(root.glob("*.json"))
    if not files:
        raise ReadError(root, "", "no .json files in the directory")
    failures: list[tuple[str, str]] = []
    info = DatasetInfo(layout="kinect_v1", num_persons=1, class_names=CLASS_NAMES,
                       source=f"data_tools.readers.nw_ucla: {root}")
    return SourceData(info=info, sequences=collect(files, lambda file: nw_ucla_sequence(file, fps), failures),
                      failures=failures)
