"""NTU RGB+D ``.skeleton`` files (Kinect v2, 25 joints, 0-4 bodies per frame).

``read_ntu_skeleton`` parses one file completely (every body and joint field); ``read_ntu`` reads a
directory as a lazy stream of ``Sequence`` objects, choosing the bodies the way the original
ST-GCN / Shift-GCN ``ntu_gendata.py`` does:

* body slot m of a frame is the m-th body listed in that frame (``assign="position"``, the original),
  or, with ``assign="body_id"``, one slot per distinct Kinect body id in order of first appearance;
* the energy of a slot is the sum over x, y, z of the standard deviation of that coordinate over all
  joints of the frames where the slot is present;
* the ``max_persons`` slots with the largest energy are kept, most energetic first; a kept slot that is
  absent in a frame is missing there (mask False), and so is every joint of a person the file lacks.

File text format (one value group per line)::

    numFrames
    repeat numFrames: numBodies
        repeat numBodies: bodyID clippedEdges handLeftConfidence handLeftState handRightConfidence
                          handRightState isRestricted leanX leanY trackingState
                          numJoints (25)
                          repeat 25: x y z depthX depthY colorX colorY orientW orientX orientY orientZ trackingState
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from jaxshift.dataset import DatasetInfo, Sequence
from jaxshift.skeleton import LAYOUTS

from data_tools.readers.common import (
    POSITIVE,
    ReadError,
    SourceData,
    at_least,
    collect,
    overflows_float32,
    parse_float,
    parse_int,
    read_class_names,
    reader_options,
    reader_sequence,
    require_dir,
)

NUM_JOINTS = 25
FPS = 30.0
# An NTU sample name SsssCcccPpppRrrrAaaa (setup, camera, performer, replication, action); PYSKL names use it too.
NTU_NAME = re.compile(r"S(\d{3})C(\d{3})P(\d{3})R(\d{3})A(\d{3})")
_BODY_FIELDS = 10
_JOINT_FIELDS = 12


@dataclass(frozen=True)
class NtuBody:
    """One body of one frame, every field of the file.

    position: (25, 3) camera space, metres. depth_xy: (25, 2) pixels of the 512x424 depth frame.
    color_xy: (25, 2) pixels of the 1920x1080 colour frame. orientation: (25, 4) quaternion (w, x, y, z).
    joint_tracking: (25,) int, 0 not tracked, 1 inferred, 2 tracked.
    """

    body_id: int
    clipped_edges: int
    hand_left_confidence: int
    hand_left_state: int
    hand_right_confidence: int
    hand_right_state: int
    is_restricted: int
    lean: tuple[float, float]
    tracking_state: int
    position: np.ndarray
    depth_xy: np.ndarray
    color_xy: np.ndarray
    orientation: np.ndarray
    joint_tracking: np.ndarray


@dataclass(frozen=True)
class NtuSkeletonFile:
    """A parsed ``.skeleton`` file: ``frames[t]`` is the tuple of bodies seen in frame t."""

    path: Path
    frames: tuple[tuple[NtuBody, ...], ...]

    @property
    def num_frames(self) -> int:
        return len(self.frames)

    @property
    def max_bodies(self) -> int:
        """The largest number of bodies in any one frame."""
        return max((len(bodies) for bodies in self.frames), default=0)

    @property
    def body_ids(self) -> tuple[int, ...]:
        """Distinct body ids in order of first appearance."""
        seen: dict[int, None] = {}
        for bodies in self.frames:
            for body in bodies:
                seen.setdefault(body.body_id, None)
        return tuple(seen)


@dataclass(frozen=True)
class NtuName:
    """The fields of an NTU sample name ``SsssCcccPpppRrrrAaaa``."""

    setup: int
    camera: int
    subject: int
    replication: int
    action: int


def parse_ntu_name(name: str) -> NtuName:
    """Setup, camera, performer, replication and action from a sample name or file name."""
    match = NTU_NAME.search(Path(name).name)
    if match is None:
        raise ReadError(name, "file name", "expected an NTU sample name SsssCcccPpppRrrrAaaa (e.g. S001C002P003R002A013)")
    setup, camera, subject, replication, action = (int(group) for group in match.groups())
    return NtuName(setup=setup, camera=camera, subject=subject, replication=replication, action=action)


class _Lines:
    """A cursor over the non-blank lines of a file that knows each line's number."""

    def __init__(self, path: Path, text: str) -> None:
        self.path = path
        self.lines = [(number, line.split()) for number, line in enumerate(text.splitlines(), start=1) if line.strip()]
        self.position = 0
        self.last_line = len(text.splitlines())

    def next(self, expected: str) -> tuple[int, list[str]]:
        if self.position >= len(self.lines):
            raise ReadError(self.path, f"line {self.last_line + 1}", f"the file ends early; expected {expected}")
        entry = self.lines[self.position]
        self.position += 1
        return entry

    def fields(self, count: int, expected: str) -> tuple[str, list[str]]:
        number, tokens = self.next(expected)
        where = f"line {number}"
        if len(tokens) != count:
            raise ReadError(self.path, where, f"expected {expected} ({count} values), got {len(tokens)} values")
        return where, tokens


def read_ntu_skeleton(path: str | Path) -> NtuSkeletonFile:
    """Parse one ``.skeleton`` file completely; any deviation from the format is a ReadError naming the line."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as error:
        raise ReadError(path, "", f"cannot read the file ({error.strerror or error})") from None
    try:
        text = raw.decode("ascii")
    except UnicodeDecodeError as error:
        raise ReadError(path, f"byte {error.start}", "expected ASCII text (an NTU .skeleton file)") from None
    lines = _Lines(path, text)
    if not lines.lines:
        raise ReadError(path, "line 1", "the file is empty; expected the frame count")
    where, tokens = lines.fields(1, "the frame count")
    num_frames = parse_int(tokens[0], path, where, "frame count", minimum=1)
    frames = []
    for frame in range(num_frames):
        label = f"frame {frame + 1} of {num_frames}"
        where, tokens = lines.fields(1, f"the body count of {label}")
        num_bodies = parse_int(tokens[0], path, f"{where} ({label})", "body count", minimum=0)
        bodies = []
        for body in range(num_bodies):
            bodies.append(_read_body(lines, f"{label}, body {body + 1} of {num_bodies}"))
        frames.append(tuple(bodies))
    if lines.position < len(lines.lines):
        number, _ = lines.lines[lines.position]
        raise ReadError(path, f"line {number}", f"unexpected content after the last of {num_frames} frames")
    return NtuSkeletonFile(path=path, frames=tuple(frames))


def _read_body(lines: _Lines, label: str) -> NtuBody:
    path = lines.path
    where, tokens = lines.fields(_BODY_FIELDS, f"the body line of {label}")
    where = f"{where} ({label})"
    integers = [parse_int(tokens[index], path, where, name) for index, name in _BODY_INT_FIELDS]
    lean = (parse_float(tokens[7], path, where, "leanX"), parse_float(tokens[8], path, where, "leanY"))
    where_count, count_tokens = lines.fields(1, f"the joint count of {label}")
    joint_count = parse_int(count_tokens[0], path, f"{where_count} ({label})", "joint count")
    if joint_count != NUM_JOINTS:
        raise ReadError(path, f"{where_count} ({label})", f"expected {NUM_JOINTS} joints, got {joint_count}")
    start = lines.position
    values = _joint_block(lines)
    if values is None:
        # The fast path refused the block: parse it token by token to name the bad line and value.
        lines.position = start
        values = np.empty((NUM_JOINTS, _JOINT_FIELDS), dtype=np.float64)
        for joint in range(NUM_JOINTS):
            joint_where, joint_tokens = lines.fields(_JOINT_FIELDS, f"joint {joint + 1} of {label}")
            joint_where = f"{joint_where} ({label}, joint {joint + 1} {LAYOUTS['ntu'].joint_names[joint]})"
            for column, token in enumerate(joint_tokens[:-1]):
                values[joint, column] = parse_float(token, path, joint_where, _JOINT_FIELD_NAMES[column], float32=True)
            state = parse_int(joint_tokens[-1], path, joint_where, "trackingState")
            if state not in (0, 1, 2):
                raise ReadError(path, joint_where, f"trackingState: expected 0, 1 or 2, got {state}")
            values[joint, -1] = state
    return NtuBody(
        body_id=integers[0],
        clipped_edges=integers[1],
        hand_left_confidence=integers[2],
        hand_left_state=integers[3],
        hand_right_confidence=integers[4],
        hand_right_state=integers[5],
        is_restricted=integers[6],
        lean=lean,
        tracking_state=integers[7],
        position=values[:, 0:3],
        depth_xy=values[:, 3:5],
        color_xy=values[:, 5:7],
        orientation=values[:, 7:11],
        joint_tracking=values[:, 11].astype(np.int64),
    )


def _joint_block(lines: _Lines) -> np.ndarray | None:
    """The next 25 joint lines as a (25, 12) array in one numpy conversion, or None when anything is off
    (then the caller re-parses slowly for the error message). Full NTU has ~57k files: this is most of the time."""
    block = lines.lines[lines.position: lines.position + NUM_JOINTS]
    if len(block) != NUM_JOINTS or any(len(tokens) != _JOINT_FIELDS for _, tokens in block):
        return None
    if any(tokens[-1] not in ("0", "1", "2") for _, tokens in block):
        return None
    try:
        values = np.array([tokens for _, tokens in block], dtype=np.float64)
    except ValueError:
        return None
    if not np.isfinite(values).all() or overflows_float32(values).any():
        return None
    lines.position += NUM_JOINTS
    return values


_BODY_INT_FIELDS = (
    (0, "bodyID"), (1, "clippedEdges"), (2, "handLeftConfidence"), (3, "handLeftState"),
    (4, "handRightConfidence"), (5, "handRightState"), (6, "isRestricted"), (9, "trackingState"),
)
_JOINT_FIELD_NAMES = (
    "x", "y", "z", "depthX", "depthY", "colorX", "colorY",
    "orientationW", "orientationX", "orientationY", "orientationZ",
)


def body_slots(
    skeleton: NtuSkeletonFile, assign: Literal["position", "body_id"] = "position"
) -> tuple[np.ndarray, np.ndarray]:
    """All bodies of the file in slots: positions (S, T, 25, 3) and present (S, T) bool.

    Slot s is the s-th body of each frame (``position``) or the s-th distinct body id (``body_id``).
    """
    if assign == "position":
        slot_of = [{index: index for index in range(len(bodies))} for bodies in skeleton.frames]
        num_slots = skeleton.max_bodies
    elif assign == "body_id":
        ids = {body_id: slot for slot, body_id in enumerate(skeleton.body_ids)}
        slot_of = [{index: ids[body.body_id] for index, body in enumerate(bodies)} for bodies in skeleton.frames]
        num_slots = len(ids)
    else:
        raise ValueError(f"assign must be 'position' or 'body_id', got {assign!r}")
    positions = np.zeros((num_slots, skeleton.num_frames, NUM_JOINTS, 3), dtype=np.float64)
    present = np.zeros((num_slots, skeleton.num_frames), dtype=bool)
    for frame, bodies in enumerate(skeleton.frames):
        for index, body in enumerate(bodies):
            slot = slot_of[frame][index]
            if present[slot, frame]:
                raise ReadError(
                    skeleton.path, f"frame {frame + 1}", f"body id {body.body_id} appears twice in the frame"
                )
            positions[slot, frame] = body.position
            present[slot, frame] = True
    return positions, present


def body_energy(positions: np.ndarray, present: np.ndarray) -> np.ndarray:
    """Motion energy per slot, (S,): sum over x, y, z of the std of that coordinate over the joints of the
    frames where the slot is present (0 for a slot with no frame), as the original gendata computes it."""
    energy = np.zeros(positions.shape[0], dtype=np.float64)
    for slot in range(positions.shape[0]):
        frames = positions[slot][present[slot]]
        if len(frames):
            energy[slot] = sum(float(frames[..., axis].std()) for axis in range(3))
    return energy


def select_bodies(
    skeleton: NtuSkeletonFile,
    max_persons: int = 2,
    assign: Literal["position", "body_id"] = "position",
    untracked: Literal["keep", "missing"] = "keep",
) -> tuple[np.ndarray, np.ndarray]:
    """The ``max_persons`` most energetic bodies: joints (T, max_persons, 25, 3) and mask (T, max_persons, 25).

    untracked: "keep" keeps Kinect's estimate for joints with trackingState 0 (as the original does);
    "missing" masks them.
    """
    if max_persons < 1:
        raise ValueError(f"max_persons must be >= 1, got {max_persons}")
    positions, present = body_slots(skeleton, assign)
    tracked = np.ones(positions.shape[:3], dtype=bool)
    if untracked == "missing":
        for frame, bodies in enumerate(skeleton.frames):
            for index, body in enumerate(bodies):
                slot = index if assign == "position" else skeleton.body_ids.index(body.body_id)
                tracked[slot, frame] = body.joint_tracking != 0
    elif untracked != "keep":
        raise ValueError(f"untracked must be 'keep' or 'missing', got {untracked!r}")
    # A stable sort keeps the file order between equally energetic slots, so the choice is reproducible.
    order = np.argsort(-body_energy(positions, present), kind="stable")[:max_persons]
    joints = np.zeros((skeleton.num_frames, max_persons, NUM_JOINTS, 3), dtype=np.float64)
    mask = np.zeros((skeleton.num_frames, max_persons, NUM_JOINTS), dtype=bool)
    for person, slot in enumerate(order):
        joints[:, person] = positions[slot]
        # A joint reported exactly at the camera origin is Kinect's "no data", not a coordinate.
        observed = present[slot][:, None] & tracked[slot] & np.any(positions[slot] != 0.0, axis=-1)
        mask[:, person] = observed
    return joints, mask


def read_missing_list(path: str | Path) -> frozenset[str]:
    """Sample names from an official missing-skeleton list (header lines without a sample name are skipped)."""
    path = Path(path)
    try:
        lines = path.read_text(encoding="utf-8", errors="strict").splitlines()
    except (OSError, UnicodeDecodeError) as error:
        raise ReadError(path, "", f"cannot read the missing-skeleton list ({error})") from None
    names = set()
    for line in lines:
        token = line.strip()
        if NTU_NAME.fullmatch(token):
            names.add(token)
    if not names:
        raise ReadError(path, "", "no sample names (SsssCcccPpppRrrrAaaa) found in the missing-skeleton list")
    return frozenset(names)


def ntu_sequence(
    path: str | Path,
    *,
    layout: Literal["ntu", "body"] = "ntu",
    max_persons: int = 2,
    assign: Literal["position", "body_id"] = "position",
    untracked: Literal["keep", "missing"] = "keep",
    num_classes: int = 60,
    fps: float = FPS,
) -> Sequence:
    """One ``.skeleton`` file as a Sequence: joints (T, max_persons, V, 3) with V = 25 (``ntu``) or 15
    (``body``); label = action - 1; frame_time = frame / fps."""
    path = Path(path)
    name = parse_ntu_name(path.name)
    if not 1 <= name.action <= num_classes:
        raise ReadError(path, "file name", f"action A{name.action:03d} outside A001..A{num_classes:03d} (num_classes={num_classes})")
    skeleton = read_ntu_skeleton(path)
    joints, mask = select_bodies(skeleton, max_persons=max_persons, assign=assign, untracked=untracked)
    if layout == "body":
        indices = list(LAYOUTS["ntu"].groups["body"])
        joints, mask = joints[:, :, indices], mask[:, :, indices]
    elif layout != "ntu":
        raise ValueError(f"layout must be 'ntu' or 'body', got {layout!r}")
    return reader_sequence(
        path.stem,
        joints,
        mask,
        path=path,
        layout=layout,
        frame_time=np.arange(skeleton.num_frames, dtype=np.float64) / fps,
        label=name.action - 1,
        subject=name.subject,
        camera=name.camera,
        setup=name.setup,
        replication=name.replication,
        source_file=str(path),
    )


@reader_options(max_persons=at_least(1), num_classes=at_least(1), fps=POSITIVE)
def read_ntu(
    path: str | Path,
    *,
    layout: Literal["ntu", "body"] = "ntu",
    max_persons: int = 2,
    missing_list: str | Path | None = None,
    label_map: str | Path | None = None,
    num_classes: int = 60,
    assign: Literal["position", "body_id"] = "position",
    untracked: Literal["keep", "missing"] = "keep",
    fps: float = FPS,
) -> SourceData:
    """A directory of NTU ``.skeleton`` files as a lazy stream (sorted by file name).

    layout: "ntu" keeps the 25 Kinect joints; "body" maps them to jaxshift's 15-joint ``body`` layout.
    missing_list: an official missing-skeleton list; the files it names are skipped (listed in ``skipped``).
    label_map: class names, one per line (line k = action A(k)); its first ``num_classes`` lines are used.
    num_classes: 60 for NTU RGB+D, 120 for NTU RGB+D 120; an action beyond it is a failure for that file.
    """
    root = require_dir(path, "NTU .skeleton files")
    if label_map is not None:
        names = read_class_names(label_map)
        if len(names) < num_classes:
            raise ReadError(label_map, "", f"has {len(names)} class names; expected at least num_classes={num_classes}")
        class_names = names[:num_classes]
    else:
        class_names = tuple(f"A{action:03d}" for action in range(1, num_classes + 1))
    skip = read_missing_list(missing_list) if missing_list is not None else frozenset()
    files = sorted(root.glob("*.skeleton"))
    if not files:
        raise ReadError(root, "", "no .skeleton files in the directory")
    failures: list[tuple[str, str]] = []
    skipped: list[tuple[str, str]] = []

    def read_one(file: Path) -> Sequence | None:
        if file.stem in skip:
            skipped.append((str(file), "listed in the missing-skeleton list"))
            return None
        return ntu_sequence(
            file, layout=layout, max_persons=max_persons, assign=assign, untracked=untracked,
            num_classes=num_classes, fps=fps,
        )

    info = DatasetInfo(
        layout=layout,
        num_persons=max_persons,
        class_names=class_names,
        source=f"data_tools.readers.ntu: {root} (layout={layout}, max_persons={max_persons}, assign={assign})",
    )
    return SourceData(info=info, sequences=collect(files, read_one, failures), failures=failures, skipped=skipped)
