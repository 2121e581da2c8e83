"""MediaPipe Holistic landmarks (33 pose + 21 + 21 hands) from pose-format ``.npz`` exports -> ``wholebody``.

The export holds ``data`` (T, P, J, 3), ``mask`` (True = missing), ``confidence``, ``components``,
``component_sizes``, ``point_names`` ("COMPONENT/POINT"), ``dims`` (canvas width, height) and ``fps``.
Joints are looked up by name, so reduced exports (e.g. 8 upper-body pose points) work and the absent
joints are missing. pose-format stores every component as (x * width, y * height, z): image landmarks
become pixels, and the metric ``POSE_WORLD_LANDMARKS`` come out scaled by the canvas too, which the
reader undoes (world = (x / width, y / height, z), metres, origin between the hips).

Mapping: head = NOSE; neck = midpoint of the shoulders; pelvis = midpoint of the hips; shoulders,
elbows, wrists, hips, knees, ankles by name (MediaPipe's LEFT/RIGHT are the person's); hands =
``OPENPOSE_HAND_POINTS`` of LEFT/RIGHT_HAND_LANDMARKS (same 21-point order as OpenPose).

Coordinates (``coordinates``):

* ``"world"``: body from POSE_WORLD_LANDMARKS. Holistic has no metric hand landmarks; with
  ``hands="scaled"`` each hand keeps its image-space shape relative to its own wrist (pixels, z * width)
  scaled to metres by the frame's least-squares (x, y) scale between image pose and world pose, and
  is placed with its wrist on the world pose wrist (an approximation: the scale is the body's);
  ``hands="missing"`` leaves them missing instead.
* ``"depth"``: image landmarks (pixels) lifted with depth images (``data_tools.lift``), as for OpenPose.

Or 2D (``channels``, default ``"xyz"`` for the 3D choices above): ``"xy"`` keeps the image landmarks as
pixels, ``"xy_score"`` adds the export's confidence as the third channel (neck and pelvis: midpoints,
with the smaller score). ``coordinates`` chooses among the 3D sources only; with 2D channels it must
not be ``"depth"``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import numpy as np

from jaxshift.dataset import Sequence

from data_tools.lift import LiftOptions
from data_tools.readers.common import OptionError, ReadError, SourceData, reader_options, require_float32
from data_tools.readers.keypoints import (
    LEFT_WRIST,
    RETIRED_DEPTH_OPTIONS,
    RIGHT_WRIST,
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

POSE = "POSE_LANDMARKS"
WORLD = "POSE_WORLD_LANDMARKS"
HANDS = {"left": "LEFT_HAND_LANDMARKS", "right": "RIGHT_HAND_LANDMARKS"}
HAND_NAMES = (
    "WRIST", "THUMB_CMC", "THUMB_MCP", "THUMB_IP", "THUMB_TIP",
    "INDEX_FINGER_MCP", "INDEX_FINGER_PIP", "INDEX_FINGER_DIP", "INDEX_FINGER_TIP",
    "MIDDLE_FINGER_MCP", "MIDDLE_FINGER_PIP", "MIDDLE_FINGER_DIP", "MIDDLE_FINGER_TIP",
    "RING_FINGER_MCP", "RING_FINGER_PIP", "RING_FINGER_DIP", "RING_FINGER_TIP",
    "PINKY_MCP", "PINKY_PIP", "PINKY_DIP", "PINKY_TIP",
)
# jaxshift body order -> MediaPipe pose landmark name (None: inferred midpoint).
BODY_NAMES = (
    "NOSE", None, "RIGHT_SHOULDER", "RIGHT_ELBOW", "RIGHT_WRIST", "LEFT_SHOULDER", "LEFT_ELBOW", "LEFT_WRIST",
    None, "RIGHT_HIP", "RIGHT_KNEE", "RIGHT_ANKLE", "LEFT_HIP", "LEFT_KNEE", "LEFT_ANKLE",
)
_REQUIRED = ("data", "confidence", "point_names", "dims")


class HolisticExport:
    """A pose-format Holistic export: named points with coordinates, validity and canvas size."""

    def __init__(
        self,
        path: Path,
        data: np.ndarray,
        confidence: np.ndarray,
        mask: np.ndarray,
        point_names: list[str],
        dims: np.ndarray,
        fps: float | None,
    ) -> None:
        """data (T, P, J, 3), confidence and mask (T, P, J; mask True = missing), point_names (J,)
        "COMPONENT/POINT", dims (canvas width, height, ...); path names the source in errors."""
        self.path = path
        self.data = np.asarray(data, dtype=np.float64)
        self.fps = fps
        names = point_names
        if self.data.ndim != 4 or self.data.shape[-1] != 3 or confidence.shape != self.data.shape[:3]:
            raise ReadError(path, "data", f"expected (T, P, J, 3) data and (T, P, J) confidence, got {self.data.shape} and {confidence.shape}")
        if mask.shape != confidence.shape:
            raise ReadError(path, "mask", f"expected shape {confidence.shape}, got {mask.shape}")
        if len(names) != self.data.shape[2]:
            raise ReadError(path, "point_names", f"expected {self.data.shape[2]} names, got {len(names)}")
        if self.data.shape[0] == 0:
            raise ReadError(path, "data", "the export has no frames")
        if np.isinf(self.data).any():
            frame = int(np.argwhere(np.isinf(self.data))[0, 0])
            raise ReadError(path, f"frame {frame}", "infinite coordinate; expected finite numbers (NaN or mask for missing)")
        require_float32(self.data, path, "data", "coordinates",
                        lambda index: f"frame {index[0]}, person {index[1]}, point {names[index[2]]}, {'xyz'[index[3]]}")
        if dims.shape[0] < 2 or dims[0] <= 0 or dims[1] <= 0:
            raise ReadError(path, "dims", f"expected the canvas width and height (> 0), got {dims.tolist()}")
        self.width, self.height = float(dims[0]), float(dims[1])
        self.valid = ~mask & (confidence > 0) & np.isfinite(self.data).all(axis=-1)
        self.confidence = np.where(self.valid, np.asarray(confidence, dtype=np.float64), 0.0)
        self.index = {name: position for position, name in enumerate(names)}

    @classmethod
    def load(cls, path: Path) -> "HolisticExport":
        """Read a pose-format ``.npz`` export."""
        try:
            with np.load(path, allow_pickle=False) as archive:
                missing = [key for key in _REQUIRED if key not in archive.files]
                if missing:
                    raise ReadError(path, "", f"missing arrays {missing}; expected a pose-format export with {list(_REQUIRED)}")
                data = archive["data"]
                confidence = archive["confidence"]
                mask = archive["mask"].astype(bool) if "mask" in archive.files else np.zeros(confidence.shape, bool)
                names = [str(name) for name in archive["point_names"]]
                dims = archive["dims"]
                fps = float(archive["fps"]) if "fps" in archive.files else None
        except (OSError, ValueError) as error:
            raise ReadError(path, "", f"not a readable .npz ({error})") from None
        return cls(path, data, confidence, mask, names, dims, fps)

    @property
    def num_frames(self) -> int:
        return int(self.data.shape[0])

    def has(self, component: str) -> bool:
        return any(name.startswith(component + "/") for name in self.index)

    def points(self, component: str, names: tuple[str | None, ...], person: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(T, len(names), 3) coordinates and (T, len(names)) validity of the chosen person; a name that is
        None or absent from the export is invalid."""
        points, valid, _ = self.points_and_scores(component, names, person)
        return points, valid

    def points_and_scores(
        self, component: str, names: tuple[str | None, ...], person: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``points`` and the (T, len(names)) confidence of each (0 where invalid)."""
        frames = np.arange(self.num_frames)
        points = np.zeros((self.num_frames, len(names), 3))
        valid = np.zeros((self.num_frames, len(names)), dtype=bool)
        scores = np.zeros((self.num_frames, len(names)))
        chosen = np.maximum(person, 0)
        for target, name in enumerate(names):
            position = self.index.get(f"{component}/{name}") if name else None
            if position is None:
                continue
            points[:, target] = self.data[frames, chosen, position]
            valid[:, target] = self.valid[frames, chosen, position] & (person >= 0)
            scores[:, target] = np.where(valid[:, target], self.confidence[frames, chosen, position], 0.0)
        return points, valid, scores


def _main_person(export: HolisticExport) -> np.ndarray:
    if export.data.shape[1] == 1:
        return np.zeros(export.num_frames, dtype=np.int64)
    positions = [position for name, position in export.index.items() if name.startswith(POSE + "/")]
    people = [[(export.data[t, p, positions, :2], export.valid[t, p, positions]) for p in range(export.data.shape[1])]
              for t in range(export.num_frames)]
    return np.asarray(track_main_person(people), dtype=np.int64)


def _hand_to_world(
    export: HolisticExport, person: np.ndarray, side: str, world: np.ndarray, world_valid: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """One hand (T, 21, 3) in world metres: its image-space shape relative to its own wrist, scaled per frame
    by the least-squares (x, y) scale from image pose to world pose, placed at the world pose wrist."""
    image_body, image_valid = export.points(POSE, BODY_NAMES, person)
    hand, hand_valid = export.points(HANDS[side], HAND_NAMES, person)
    # Hand z is relative to the hand's own wrist, in units of the normalised width: times width it is pixels.
    hand = hand * np.array([1.0, 1.0, export.width])
    wrist = LEFT_WRIST if side == "left" else RIGHT_WRIST
    result = np.zeros_like(hand)
    valid = np.zeros_like(hand_valid)
    for frame in range(export.num_frames):
        both = image_valid[frame] & world_valid[frame]
        if both.sum() < 3 or not (world_valid[frame, wrist] and hand_valid[frame, 0]):
            continue
        # x, y only: the image pose's z is a coarse relative depth, its x, y are precise pixels.
        source = image_body[frame, both, :2] - image_body[frame, both, :2].mean(axis=0)
        target = world[frame, both, :2] - world[frame, both, :2].mean(axis=0)
        denominator = float((source**2).sum())
        if denominator <= 0:
            continue
        scale = float((source * target).sum()) / denominator
        result[frame] = world[frame, wrist] + scale * (hand[frame] - hand[frame, 0])
        valid[frame] = hand_valid[frame]
    return result, valid


def holistic_image_points(export: HolisticExport, person: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The image landmarks (pixels) of ``person`` (T,) in ``wholebody`` order: uv (T, 39, 2), valid (T, 39).
    Neck and pelvis are left invalid: they are midpoints, filled by the caller in its own space."""
    rows, valid = holistic_image_rows(export, person)
    return rows[..., :2], valid


def holistic_image_rows(export: HolisticExport, person: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``holistic_image_points`` with the confidence: rows (T, 39, 3) = u, v, score; valid (T, 39)."""
    parts = [export.points_and_scores(component, names, person)
             for component, names in ((POSE, BODY_NAMES), (HANDS["left"], HAND_NAMES), (HANDS["right"], HAND_NAMES))]
    (body, body_valid, body_score), (left, left_valid, left_score), (right, right_valid, right_score) = parts

    def rows(points: np.ndarray, score: np.ndarray) -> np.ndarray:
        return np.concatenate([points[..., :2], score[..., None]], axis=-1)
    return assemble_wholebody(rows(body, body_score), body_valid, rows(left, left_score), left_valid,
                              rows(right, right_score), right_valid)


def holistic_wholebody(
    export: HolisticExport,
    person: np.ndarray,
    *,
    coordinates: Literal["world", "depth"] = "world",
    hands: Literal["scaled", "missing"] = "scaled",
    depth: LiftOptions | None = None,
    depth_key: str | None = None,
    channels: str = "xyz",
) -> tuple[np.ndarray, np.ndarray]:
    """The landmarks of ``person`` (T,) mapped to ``wholebody`` (module docstring): joints (T, 39, 3)
    metres and mask (T, 39); for 2D ``channels`` joints (T, 39, 2 or 3) in pixels (and scores)."""
    path = export.path
    if channels != "xyz":
        rows, mask = holistic_image_rows(export, person)
        uv, score = rows[..., :2], rows[..., 2].copy()
        fill_neck_and_pelvis(uv, mask, score)
        return planar_joints(uv, score, channels), mask
    if coordinates == "world":
        if not export.has(WORLD):
            raise ReadError(path, "point_names", f"no {WORLD}: this export has only image landmarks; read it with "
                            "coordinates='depth' and depth images (options 'depth', 'intrinsics')")
        body, body_valid = export.points(WORLD, BODY_NAMES, person)
        body = body / np.array([export.width, export.height, 1.0])
        fill_neck_and_pelvis(body, body_valid)
        if hands == "scaled":
            left = _hand_to_world(export, person, "left", body, body_valid)
            right = _hand_to_world(export, person, "right", body, body_valid)
        elif hands == "missing":
            left = right = (np.zeros((export.num_frames, 21, 3)), np.zeros((export.num_frames, 21), dtype=bool))
        else:
            raise ValueError(f"hands must be 'scaled' or 'missing', got {hands!r}")
        return assemble_wholebody(body, body_valid, *left, *right)
    if coordinates == "depth":
        if depth is None:
            raise need_depth(path, "MediaPipe image landmarks")
        uv, valid = holistic_image_points(export, person)
        joints, mask = lift_wholebody(uv, valid, depth, depth_key, str(path))
        fill_neck_and_pelvis(joints, mask)
        return joints, mask
    raise ValueError(f"coordinates must be 'world' or 'depth', got {coordinates!r}")


def mediapipe_sequence(
    path: str | Path,
    *,
    coordinates: Literal["world", "depth"] = "world",
    hands: Literal["scaled", "missing"] = "scaled",
    depth: LiftOptions | None = None,
    depth_key: str | None = None,
    channels: str = "xyz",
    label: int = -1,
) -> Sequence:
    """One Holistic export -> a ``wholebody`` Sequence (M=1) of ``channels``; frame_time from the export's fps."""
    path = Path(path)
    export = HolisticExport.load(path)
    if not export.has(POSE):
        raise ReadError(path, "point_names", f"no {POSE} points; expected a MediaPipe Holistic export")
    person = _main_person(export)
    joints, mask = holistic_wholebody(export, person, coordinates=coordinates, hands=hands, depth=depth,
                                      depth_key=depth_key, channels=channels)
    frames = np.arange(export.num_frames, dtype=np.float64)
    return wholebody_sequence(path.stem, joints, mask, frames, export.fps, label, str(path), channels)


@reader_options(retired=RETIRED_DEPTH_OPTIONS)
def read_mediapipe(
    path: str | Path,
    *,
    channels: Channels = "xyz",
    coordinates: Literal["world", "depth"] = "world",
    hands: Literal["scaled", "missing"] = "scaled",
    depth: LiftOptions | None = None,
    class_names: tuple[str, ...] | list[str] = (),
    labels: dict[str, str] | None = None,
) -> SourceData:
    """Holistic ``.npz`` exports (a file or a directory of them, one sequence each) as a lazy ``wholebody``
    stream (M=1). ``depth`` as in ``read_openpose`` (used with ``coordinates="depth"``); 2D ``channels``
    read the image landmarks (module docstring)."""
    root, files, single = source_files(path, (".npz",), "no .npz exports in the directory")
    if channels != "xyz" and coordinates == "depth":
        raise OptionError("coordinates", coordinates, f"'world' (unused) with channels '{channels}': 2D channels "
                          "keep the image landmarks, depth lifts them to 3D (channels: xyz)")
    source = check_depth(depth, channels)
    class_names, labels = check_labels(class_names, labels)

    def read_sequence(file: Path, depth_key: str | None, label: int) -> Sequence:
        return mediapipe_sequence(file, coordinates=coordinates, hands=hands, depth=source, depth_key=depth_key,
                                  channels=channels, label=label)

    note = f" (coordinates={coordinates})" if channels == "xyz" else f" (image landmarks, channels={channels})"
    return wholebody_batch("mediapipe", root, files, single, class_names, labels, read_sequence, note=note,
                           channels=channels)
