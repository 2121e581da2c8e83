"""What the 2D pose-estimator readers (OpenPose, COCO-WholeBody, MediaPipe) share.

* ``track_main_person``: which of several detected people is the one to keep, consistently over frames.
* ``assemble_wholebody``: body (15) + OpenPose-ordered hands (21 each) -> jaxshift's ``wholebody`` (39).
* ``check_depth`` / ``lift_wholebody``: 2D pixels become 3D only through ``data_tools.lift`` with real
  depth images (the option ``depth``, a ``LiftOptions``); a 2D source read as 3D without them is an
  error that says so (no depth is ever guessed). ``planar_joints``: or they stay 2D (option
  ``channels``: ``xy``, or ``xy_score`` with the detector's confidence as the third channel).
* ``source_files`` / ``check_labels`` / ``wholebody_batch`` / ``wholebody_sequence``: the batch-reader
  scaffolding the three readers share, so each format module keeps only how its files are parsed.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, Literal, Sequence as Seq

import numpy as np

from jaxshift.dataset import DatasetInfo, Sequence
from jaxshift.skeleton import OPENPOSE_HAND_POINTS, get_layout

from data_tools.lift import FLAT_OPTIONS, NEW_SPELLING, LiftOptions, lift_sequence
from data_tools.readers.common import OptionError, ReadError, SourceData, collect, reader_sequence

WHOLEBODY = get_layout("wholebody")
BODY_SIZE = len(WHOLEBODY.groups["body"])
LEFT_HAND = WHOLEBODY.groups["left_hand"]
RIGHT_HAND = WHOLEBODY.groups["right_hand"]
NECK = WHOLEBODY.index("neck")
PELVIS = WHOLEBODY.index("pelvis")
LEFT_SHOULDER = WHOLEBODY.index("left_shoulder")
RIGHT_SHOULDER = WHOLEBODY.index("right_shoulder")
LEFT_WRIST = WHOLEBODY.index("left_wrist")
RIGHT_WRIST = WHOLEBODY.index("right_wrist")
LEFT_HIP = WHOLEBODY.index("left_hip")
RIGHT_HIP = WHOLEBODY.index("right_hip")
# The reader option every 2D-keypoint reader takes: lift to 3D ("xyz", with ``depth``) or keep 2D.
Channels = Literal["xyz", "xy", "xy_score"]


def track_main_person(
    people: Seq[Seq[tuple[np.ndarray, np.ndarray]]],
    ids: Seq[Seq[int]] | None = None,
    gate: float = 1.0,
) -> list[int]:
    """The index of the main person in every frame (-1 where that person is not seen).

    people[t][p] = (points (V, D) with D >= 2, valid (V,) bool): the body keypoints of person p in frame t.
    ids[t][p]: the estimator's person id; when every id is >= 0 (tracking was on) the ids are the tracks.
    Otherwise tracks are built greedily frame to frame: a person continues the track whose last centroid
    (mean of its valid points, first two coordinates) is nearest, when the distance is at most ``gate``
    times the larger of the two bounding-box diagonals; anyone else starts a new track.
    The main person is the track with the largest sum, over its frames, of the bounding-box diagonal of
    its valid points: the person who is both large (near the camera) and present most of the time.
    Ties go to the track that appeared first.
    """
    centroids: list[list[np.ndarray | None]] = []
    sizes: list[list[float]] = []
    for frame in people:
        frame_centroids: list[np.ndarray | None] = []
        frame_sizes: list[float] = []
        for points, valid in frame:
            if not np.any(valid):
                frame_centroids.append(None)
                frame_sizes.append(0.0)
                continue
            seen = np.asarray(points)[np.asarray(valid)][:, :2]
            frame_centroids.append(seen.mean(axis=0))
            frame_sizes.append(float(np.linalg.norm(seen.max(axis=0) - seen.min(axis=0))))
        centroids.append(frame_centroids)
        sizes.append(frame_sizes)

    members: list[dict[int, int]] = []
    use_ids = ids is not None and all(len(frame_ids) == len(frame) for frame_ids, frame in zip(ids, people)) and all(
        person_id >= 0 for frame_ids in ids for person_id in frame_ids
    )
    if use_ids:
        by_id: dict[int, int] = {}
        for frame, frame_ids in enumerate(ids):  # type: ignore[arg-type]
            for person, person_id in enumerate(frame_ids):
                if centroids[frame][person] is None:
                    continue
                track = by_id.setdefault(person_id, len(members))
                if track == len(members):
                    members.append({})
                members[track].setdefault(frame, person)
    else:
        last: list[tuple[np.ndarray, float]] = []
        for frame in range(len(people)):
            pairs = []
            for track, (centroid, size) in enumerate(last):
                for person, person_centroid in enumerate(centroids[frame]):
                    if person_centroid is None:
                        continue
                    scale = max(size, sizes[frame][person], 1e-9)
                    pairs.append((float(np.linalg.norm(person_centroid - centroid)) / scale, track, person))
            pairs.sort()
            used_tracks: set[int] = set()
            used_people: set[int] = set()
            for cost, track, person in pairs:
                if cost > gate or track in used_tracks or person in used_people:
                    continue
                used_tracks.add(track)
                used_people.add(person)
                members[track][frame] = person
                last[track] = (centroids[frame][person], sizes[frame][person])  # type: ignore[assignment]
            for person, person_centroid in enumerate(centroids[frame]):
                if person_centroid is not None and person not in used_people:
                    members.append({frame: person})
                    last.append((person_centroid, sizes[frame][person]))
    if not members:
        return [-1] * len(people)
    scores = [sum(sizes[frame][person] for frame, person in track.items()) for track in members]
    main = members[int(np.argmax(scores))]
    return [main.get(frame, -1) for frame in range(len(people))]


def assemble_wholebody(
    body: np.ndarray,
    body_valid: np.ndarray,
    left_hand: np.ndarray,
    left_valid: np.ndarray,
    right_hand: np.ndarray,
    right_valid: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """body (T, 15, D) in jaxshift ``body`` order and hands (T, 21, D) in OpenPose hand order
    -> (T, 39, D) and valid (T, 39) in ``wholebody`` order (hands cut to OPENPOSE_HAND_POINTS)."""
    keep = list(OPENPOSE_HAND_POINTS)
    points = np.concatenate([body, left_hand[:, keep], right_hand[:, keep]], axis=1)
    valid = np.concatenate([body_valid, left_valid[:, keep], right_valid[:, keep]], axis=1)
    return points, valid


def fill_midpoint(
    points: np.ndarray, valid: np.ndarray, target: int, first: int, second: int, score: np.ndarray | None = None
) -> None:
    """points[:, target] = midpoint of joints ``first`` and ``second`` where both are valid (in place);
    score (T, V), when given, gets the smaller of the two scores: an inferred joint is as sure as its
    less sure end."""
    both = valid[:, first] & valid[:, second]
    points[:, target] = np.where(both[:, None], (points[:, first] + points[:, second]) / 2.0, np.nan)
    valid[:, target] = both
    if score is not None:
        score[:, target] = np.where(both, np.minimum(score[:, first], score[:, second]), 0.0)


def fill_neck_and_pelvis(points: np.ndarray, valid: np.ndarray, score: np.ndarray | None = None) -> None:
    """For estimators without those joints (in place): neck = midpoint of the shoulders, pelvis = midpoint
    of the hips. points (T, 39, D), valid (T, 39) and score (T, 39) in ``wholebody`` order."""
    fill_midpoint(points, valid, NECK, LEFT_SHOULDER, RIGHT_SHOULDER, score)
    fill_midpoint(points, valid, PELVIS, LEFT_HIP, RIGHT_HIP, score)


class _DepthFiles:
    """One depth image per frame from a directory of ``.npy`` files, read only when asked for."""

    def __init__(self, files: list[Path]) -> None:
        self.files = files

    def __len__(self) -> int:
        return len(self.files)

    def __getitem__(self, frame: int) -> np.ndarray:
        file = self.files[frame]
        try:
            image = np.load(file, allow_pickle=False)
        except (OSError, ValueError) as error:
            raise ReadError(file, "", f"cannot read the depth image ({error}); expected a .npy (H, W) array") from None
        if image.ndim != 2:
            raise ReadError(file, "", f"depth image must be (H, W), got shape {image.shape}")
        return image


def depth_frames(depth: LiftOptions, sequence: str | None, num_frames: int, source_file: str) -> Any:
    """The depth images of one sequence (``sequence`` None: ``depth.images`` itself, else
    ``images/<sequence>.npy`` or ``images/<sequence>/``), checked against ``num_frames``."""
    root = depth.images if sequence is None else _sequence_images(depth.images, sequence, source_file)
    if root.is_dir():
        frames: Any = _DepthFiles(sorted(root.glob("*.npy")))
    else:
        try:
            frames = np.load(root, mmap_mode="r", allow_pickle=False)
        except (OSError, ValueError) as error:
            raise ReadError(root, "", f"cannot read the depth images ({error}); expected a .npy (T, H, W) array") from None
        if frames.ndim != 3:
            raise ReadError(root, "", f"depth images must be (T, H, W), got shape {frames.shape}")
    if len(frames) != num_frames:
        raise ReadError(source_file, "", f"has {num_frames} keypoint frames but {root} holds {len(frames)} depth images")
    return frames


def _sequence_images(images: Path, sequence: str, source_file: str) -> Path:
    for candidate in (images / f"{sequence}.npy", images / sequence):
        if candidate.exists():
            return candidate
    raise ReadError(source_file, "", f"no depth images for sequence '{sequence}': expected {images / sequence}.npy or {images / sequence}/")


# The flat depth options that ``LiftOptions`` replaced: a reader given one says how it is spelled now.
RETIRED_DEPTH_OPTIONS: dict[str, str] = {
    old: f"depth.{new}, inside the option depth ({NEW_SPELLING})" for old, new in FLAT_OPTIONS.items()
}


def check_depth(depth: LiftOptions | None, channels: str = "xyz") -> LiftOptions | None:
    """The reader option ``depth`` (already a LiftOptions, see ``reader_options``), checked before any file
    is read: its images exist; depth with 2D ``channels`` (which keep the pixels) is an OptionError."""
    if depth is None:
        return None
    if channels != "xyz":
        raise OptionError("depth", depth.images, f"no depth with channels '{channels}': 2D channels keep the "
                          "pixel coordinates; depth images lift them to 3D (channels: xyz)")
    if not depth.images.exists():
        raise ReadError(depth.images, "", "no such depth image file or directory")
    return depth


def need_depth(file: str | Path, what: str) -> ReadError:
    """The error for a 2D source read as 3D without depth images."""
    return ReadError(
        file,
        "",
        f"{what} are 2D pixel coordinates. Give depth images registered to the colour camera and its "
        "intrinsics (reader option depth: {images: ..., intrinsics: ...}; see data_tools.lift) so the "
        "keypoints can be lifted to 3D (no depth is guessed), or keep them 2D with the reader option "
        "channels: xy (or xy_score, with the detector's confidence)",
    )


def lift_wholebody(
    uv: np.ndarray, valid: np.ndarray, depth: LiftOptions, sequence: str | None, source_file: str
) -> tuple[np.ndarray, np.ndarray]:
    """uv (T, 39, 2) pixels, valid (T, 39) in ``wholebody`` order -> joints (T, 39, 3) metres, mask (T, 39)."""
    frames = depth_frames(depth, sequence, len(uv), source_file)
    return lift_sequence(uv, valid, frames, depth.intrinsics, "wholebody", depth.settings)


def planar_joints(uv: np.ndarray, score: np.ndarray, channels: str) -> np.ndarray:
    """Keypoints kept 2D: uv (T, V, 2) pixels and score (T, V) -> (T, V, 2) for ``xy``, (T, V, 3) with the
    score as the third channel for ``xy_score``."""
    if channels == "xy":
        return np.asarray(uv, dtype=np.float64)
    if channels == "xy_score":
        return np.concatenate([uv, np.asarray(score, dtype=np.float64)[..., None]], axis=-1)
    raise ValueError(f"planar channels are 'xy' or 'xy_score', got {channels!r}")


def wholebody_sequence(
    name: str,
    joints: np.ndarray,
    mask: np.ndarray,
    frame_numbers: np.ndarray,
    fps: float | None,
    label: int,
    source_file: str,
    channels: str = "xyz",
) -> Sequence:
    """The main person's joints (T, 39, C) and mask (T, 39) -> a ``wholebody`` Sequence (M=1) of ``channels``.

    frame_numbers (T,): frame_time is frame_numbers / fps, or the frame numbers themselves without an fps.
    """
    return reader_sequence(
        name,
        joints[:, None],
        mask[:, None],
        path=source_file,
        layout="wholebody",
        frame_time=frame_numbers / fps if fps else frame_numbers,
        label=label,
        source_file=source_file,
        channels=channels,
    )


def source_files(path: str | Path, suffixes: tuple[str, ...], none_found: str) -> tuple[Path, list[Path], bool]:
    """A file, or a directory of files ending in one of ``suffixes`` -> (root, files sorted by name, single).

    single: the path was one file, whose depth is then the ``depth`` option itself (see ``DepthSource``).
    none_found: the message for a directory holding no such file.
    """
    root = Path(path)
    if root.is_dir():
        files = sorted(file for file in root.iterdir() if file.suffix in suffixes and file.is_file())
        if not files:
            raise ReadError(root, "", none_found)
        return root, files, False
    if root.is_file():
        return root, [root], True
    raise ReadError(root, "", "no such file or directory")


def check_labels(
    class_names: tuple[str, ...] | list[str], labels: dict[str, str] | None
) -> tuple[tuple[str, ...], dict[str, str]]:
    """The reader options ``class_names`` and ``labels`` (sequence name -> class name), checked against
    each other before any file is read."""
    class_names = tuple(class_names)
    labels = dict(labels or {})
    for name, class_name in labels.items():
        if class_name not in class_names:
            raise ValueError(f"label '{class_name}' of sequence '{name}' is not in class_names {list(class_names)}")
    return class_names, labels


def wholebody_batch(
    reader: str,
    root: Path,
    items: list[Path],
    single: bool,
    class_names: tuple[str, ...],
    labels: dict[str, str],
    read_sequence: Callable[[Path, str | None, int], Sequence],
    *,
    name_of: Callable[[Path], str] = lambda item: item.stem,
    note: str = "",
    failures: list[tuple[str, str]] | None = None,
    channels: str = "xyz",
) -> SourceData:
    """A lazy ``wholebody`` stream (M=1) of ``read_sequence(item, depth_key, label)`` over ``items``.

    reader: the module name under ``data_tools.readers``, recorded in ``DatasetInfo.source`` with ``root``
    and ``note``. name_of(item): the sequence name that ``labels`` and the per-sequence depth use;
    depth_key is None when ``single`` (the depth option is that one sequence's own), else that name.
    Items without a label get -1; a bad item is recorded in ``SourceData.failures`` (``collect``).
    failures: that list, when ``read_sequence`` also reports into it (e.g. single bad frames).
    channels: what the sequences hold (``jaxshift.dataset.CHANNELS``), recorded in ``DatasetInfo``.
    """
    failures = [] if failures is None else failures

    def read_one(item: Path) -> Sequence:
        name = name_of(item)
        label = class_names.index(labels[name]) if name in labels else -1
        return read_sequence(item, None if single else name, label)

    info = DatasetInfo(layout="wholebody", num_persons=1, class_names=class_names,
                       source=f"data_tools.readers.{reader}: {root}{note}", channels=channels)
    return SourceData(info=info, sequences=collect(items, read_one, failures), failures=failures)
