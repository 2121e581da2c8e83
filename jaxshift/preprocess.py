"""Thesis preprocessing as small pure steps on :class:`jaxshift.dataset.Sequence` (numpy, no JAX).

A raw sequence (camera coordinates, missing joints as NaN + mask) becomes a training sample for one
joint group by :func:`preprocess`, which chains the steps in this order:

0. :func:`main_persons` (several persons only): person 0 is kept; another person is kept when its
   group is complete in at least ``min_person_share`` of person 0's complete frames, else it is
   made absent (a noise body or a passer-by seen for a few frames must not cost the main person's
   frames).
1. ``usable_frames``: a frame is kept when every joint of the group is observed for every person
   present in the sequence, and (for the body frame) the four body-frame joints of person 0 are
   observed. :func:`drop_incomplete_frames` keeps only those frames.
2. validity: at least ``min_complete_frames`` (default 3, as in the thesis) frames remain, otherwise
   :class:`InvalidSequence` says why.
3. :func:`resample` to a fixed T by linear interpolation over the frame timestamps (or indices).
   This runs on the whole-layout sequence, BEFORE the body frame, so every output frame satisfies
   the body frame exactly (neck at the origin, pelvis on -z, shoulders in the x-z plane).
4. :func:`to_body_frame` (thesis Section 6.4.1) or :func:`ntu_pre_normalize` (the original
   Shift-GCN's), with axes computed from the whole-layout joints, i.e. before the group is cut out,
   so the hands keep their orientation relative to the body. 2D sequences (channels ``xy`` /
   ``xy_score``) take the body frame's 2D counterpart, :func:`to_image_body_frame`.
5. :func:`select_group`: the group's joints, as a sequence of the group's own layout.

The bone and motion streams of the original Shift-GCN are not preprocessing steps: they are
:func:`jaxshift.skeleton.input_stream`, applied where training, evaluation and live recognition load
their arrays.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from jaxshift.dataset import Sequence
from jaxshift.gaps import GapConfig, fill_gaps
from jaxshift.skeleton import BodyFrameJoints, Layout, get_layout

# Below this length (metres) a body axis has no direction: the frame cannot define a body frame.
_DEGENERATE = 1e-6

# Origin of the body frame per joint group (thesis 6.4.1): the neck, or the hand root joint
# (the right hand's when both hands are used).
GROUP_ORIGIN: dict[str, str] = {
    "wholebody": "neck",
    "body": "neck",
    "hands": "right_hand_wrist",
    "left_hand": "left_hand_wrist",
    "right_hand": "right_hand_wrist",
}


class PreprocessError(ValueError):
    """A sequence the steps cannot process; the message names the sample and the frame."""


class InvalidSequence(PreprocessError):
    """A sequence that is well formed but not usable (e.g. too few complete frames).

    reason: a short, sample-independent text used to count drops in build summaries.
    """

    def __init__(self, message: str, reason: str) -> None:
        super().__init__(message)
        self.reason = reason


@dataclass(frozen=True)
class PreprocessConfig:
    """How :func:`preprocess` turns a raw sequence into a sample.

    num_frames: T of every output sample.
    min_complete_frames: a sequence with fewer usable frames is invalid (thesis: 3).
    normalize: ``body_frame`` (thesis), ``ntu`` (original Shift-GCN pre-normalisation) or ``none``.
    reference: body-frame origin and axes taken in every frame (``per_frame``) or from the first
        output frame and applied to all (``first_frame``).
    resample_over: interpolate over ``frame_time`` (gaps left by dropped frames keep their length)
        or over the kept frames' ``index`` (gaps collapse).
    min_person_share: see :func:`main_persons` (only matters for M > 1).
    gaps: gap filling (:mod:`jaxshift.gaps`), applied first; off by default.
    partial: keep frames whose group is incomplete (see :func:`partial_frames`): missing joints
        stay missing (NaN, mask False) in the sample, and the training loader feeds them as zeros.
        Off by default (the thesis's complete-frame rule).
    """

    num_frames: int = 32
    min_complete_frames: int = 3
    normalize: Literal["body_frame", "ntu", "none"] = "body_frame"
    reference: Literal["per_frame", "first_frame"] = "per_frame"
    resample_over: Literal["time", "index"] = "time"
    min_person_share: float = 0.5
    gaps: GapConfig = GapConfig()
    partial: bool = False

    def __post_init__(self) -> None:
        if not 0.0 <= self.min_person_share <= 1.0:
            raise ValueError(f"min_person_share must be within 0..1, got {self.min_person_share}")
        if self.num_frames < 1:
            raise ValueError(f"num_frames must be >= 1, got {self.num_frames}")
        if self.min_complete_frames < 1:
            raise ValueError(f"min_complete_frames must be >= 1, got {self.min_complete_frames}")


def _all(values: np.ndarray) -> bool:
    """``np.all`` without its Python-level dispatch, which costs more than the reduction on small arrays."""
    return bool(np.logical_and.reduce(values, axis=None))


def _any(values: np.ndarray) -> bool:
    """``np.any``, likewise."""
    return bool(np.logical_or.reduce(values, axis=None))


def _observed_finite(joints: np.ndarray, mask: np.ndarray) -> bool:
    """joints: (T, M, V, C), mask: (T, M, V) -> every observed joint has finite coordinates."""
    # A sum of the coordinates is finite only if each is (a reduction over the short last axis
    # would cost more than the check); an overflowing sum of finite ones is looked at exactly.
    channels = joints.shape[-1]
    total = joints.reshape(-1, channels) @ np.ones(channels, dtype=joints.dtype)
    if _all(np.isfinite(total) >= mask.reshape(-1)):
        return True
    return not _any(mask & ~np.isfinite(joints).all(axis=-1))


# ----------------------------------------------------------------------------------------- groups


def group_indices(layout: Layout, group: str) -> tuple[int, ...]:
    """Joint indices of ``group`` in ``layout``; the layout's own name means all its joints."""
    if group == layout.name:
        return tuple(range(layout.num_joints))
    if group in layout.groups:
        return tuple(layout.groups[group])
    known = ", ".join([layout.name] + sorted(layout.groups))
    raise KeyError(f"layout '{layout.name}' has no joint group '{group}'; known groups: {known}")


def group_layout(layout: Layout, group: str) -> Layout:
    """The layout of the joints that :func:`select_group` returns for ``group``."""
    if group == layout.name:
        return layout
    indices = group_indices(layout, group)
    try:
        target = get_layout(group)
    except KeyError:
        raise KeyError(
            f"group '{group}' of layout '{layout.name}' has no layout of its own; "
            f"add a layout named '{group}' to jaxshift.skeleton.LAYOUTS"
        ) from None
    if target.num_joints != len(indices):
        raise KeyError(
            f"group '{group}' of layout '{layout.name}' has {len(indices)} joints, "
            f"layout '{group}' has {target.num_joints}"
        )
    return target


def group_origin(layout: Layout, group: str) -> int:
    """Index (in ``layout``) of the joint the body frame puts at the origin for ``group``."""
    name = GROUP_ORIGIN.get(group)
    if name is not None and name in layout.joint_names:
        return layout.index(name)
    if layout.body_frame is None:
        raise KeyError(f"layout '{layout.name}' defines no body frame, so group '{group}' has no origin joint")
    return layout.body_frame.neck


def select_group(sequence: Sequence, layout: Layout, group: str) -> Sequence:
    """The joints of ``group`` only: joints (T, M, V_group, 3)."""
    indices = list(group_indices(layout, group))
    return dataclasses.replace(sequence, joints=sequence.joints[:, :, indices], mask=sequence.mask[:, :, indices])


# ----------------------------------------------------------------------------------------- frames


def present_persons(mask: np.ndarray) -> np.ndarray:
    """mask: (T, M, V) -> (M,) bool, True for a person observed in at least one frame."""
    return mask.any(axis=(0, 2))


def complete_frames(mask: np.ndarray, joints: tuple[int, ...] | list[int] | None = None) -> np.ndarray:
    """mask: (T, M, V) -> (T,) bool: every joint in ``joints`` (default all) is observed for every
    person present in the sequence. A sequence with nobody in it has no complete frame."""
    selected = mask if joints is None else mask[:, :, list(joints)]
    present = present_persons(mask)
    if not present.any():
        return np.zeros(mask.shape[0], dtype=bool)
    return selected[:, present].all(axis=(1, 2))


def main_persons(
    mask: np.ndarray, joints: tuple[int, ...] | list[int] | None = None, min_person_share: float = 0.5
) -> np.ndarray:
    """mask: (T, M, V) -> (M,) bool, the persons a sample keeps: person 0 when present, and every
    other person whose ``joints`` are complete in at least ``min_person_share`` of the frames where
    person 0's are."""
    selected = mask if joints is None else mask[:, :, list(joints)]
    complete = selected.all(axis=2)  # (T, M)
    keep = present_persons(mask)
    main_frames = complete[:, 0]
    reference = int(main_frames.sum())
    for person in range(1, mask.shape[1]):
        if keep[person]:
            shared = int((complete[:, person] & main_frames).sum())
            keep[person] = reference > 0 and shared >= min_person_share * reference
    return keep


def drop_persons(sequence: Sequence, keep: np.ndarray) -> Sequence:
    """Make the persons where ``keep`` (M,) is False absent (NaN, mask False)."""
    mask = sequence.mask & keep[None, :, None]
    joints = np.where(mask[..., None], sequence.joints, np.float32(np.nan)).astype(np.float32)
    return dataclasses.replace(sequence, joints=joints, mask=mask)


def keep_frames(sequence: Sequence, keep: np.ndarray) -> Sequence:
    """The frames where ``keep`` (T,) is True, in order."""
    return dataclasses.replace(
        sequence, joints=sequence.joints[keep], mask=sequence.mask[keep], frame_time=sequence.frame_time[keep]
    )


def drop_incomplete_frames(sequence: Sequence, joints: tuple[int, ...] | list[int] | None = None) -> Sequence:
    """Keep only the frames where ``joints`` (default all) are complete, see :func:`complete_frames`."""
    return keep_frames(sequence, complete_frames(sequence.mask, joints))


def is_valid(mask: np.ndarray, joints: tuple[int, ...] | list[int] | None = None, min_complete_frames: int = 3) -> bool:
    """mask: (T, M, V). The thesis's validity: at least ``min_complete_frames`` complete frames."""
    return int(complete_frames(mask, joints).sum()) >= min_complete_frames


# --------------------------------------------------------------------------------------- resample


def resample(sequence: Sequence, num_frames: int, *, over: Literal["time", "index"] = "time") -> Sequence:
    """Linear interpolation to ``num_frames`` frames evenly spaced from the first to the last frame.

    over="time": positions are ``frame_time`` (must strictly increase); over="index": 0..T-1.
    The first and last output frames are the input's first and last frames exactly (one output
    frame: the first). An output frame between two inputs is observed only where both neighbours
    are. The output ``frame_time`` holds the resampling instants (evenly spaced between the first
    and the last input timestamp); a one-frame input is repeated, every copy with its timestamp.
    """
    joints, mask, frame_time = _resample_arrays(
        sequence.joints, sequence.mask, sequence.frame_time, num_frames, over, f"sample '{sequence.sample_id}'"
    )
    return dataclasses.replace(sequence, joints=joints, mask=mask, frame_time=frame_time)


def _resample_arrays(
    joints: np.ndarray, mask: np.ndarray, frame_time: np.ndarray, num_frames: int, over: str, where: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`resample` on arrays: joints (T, M, V, C), mask (T, M, V), frame_time (T,) ->
    (num_frames, M, V, C) float32, (num_frames, M, V) bool, (num_frames,) float64. Every output value
    depends only on the same joint's inputs, so a subset of the joints resamples as the whole would."""
    if num_frames < 1:
        raise PreprocessError(f"{where}: cannot resample to {num_frames} frames")
    count = joints.shape[0]
    if count == 0:
        raise PreprocessError(f"{where}: cannot resample an empty sequence")
    times = np.asarray(frame_time, dtype=np.float64)
    # Strictly increasing between finite ends means finite throughout; only a failure looks closer.
    if over == "time" and not (math.isfinite(times[0]) and math.isfinite(times[-1]) and _all(times[1:] > times[:-1])):
        bad_frames = ~np.isfinite(times)
        bad_frames[1:] |= ~(times[1:] - times[:-1] > 0)
        if bad_frames.any():
            bad = int(np.flatnonzero(bad_frames)[0])
            previous = f"{times[bad - 1]} then " if bad else ""
            raise PreprocessError(
                f"{where}: frame {bad}: frame_time must be finite and strictly "
                f"increasing to resample over time, got {previous}{times[bad]}"
            )
    if over == "time":
        positions = times
    elif over == "index":
        positions = np.arange(count, dtype=np.float64)
    else:
        raise PreprocessError(f"resample over must be 'time' or 'index', got {over!r}")
    if count == 1:
        picks = np.zeros(num_frames, dtype=np.int64)
        return joints[picks], mask[picks], np.full(num_frames, times[0], dtype=np.float64)
    targets = _linspace(positions[0], positions[-1], num_frames)
    if num_frames > 1:
        targets[-1] = positions[-1]  # linspace can miss the end by one ulp
    # The frame at or before each target, but never the last: counting the inner positions up to it
    # gives just that (np.searchsorted(positions, ...) - 1 clipped to 0..count - 2).
    left = np.searchsorted(positions[1:-1], targets, side="right")
    right = left + 1
    at_left = positions[left]
    weight = (targets - at_left) / (positions[right] - at_left)
    weight = np.minimum(np.maximum(weight, 0.0), 1.0)
    # At w = 0 (w = 1) the output is the frame before (after) alone, observed as it is: both
    # neighbours become that frame, and (1 - w) a + w a is then a exactly (signed zeros included).
    right = np.where(weight == 0, left, right)
    left = np.where(weight == 1, right, left)
    # Rows of (frame, everything else) keep the inner loops long on these small arrays.
    wide = joints.reshape(count, -1).astype(np.float64)
    w = weight[:, None]
    values = (1 - w) * wide[left] + w * wide[right]
    flat_mask = mask.reshape(count, -1)
    observed = flat_mask[left] & flat_mask[right]
    values = values.reshape((num_frames,) + joints.shape[1:])
    observed = observed.reshape((num_frames,) + mask.shape[1:])
    if not _all(observed):
        np.copyto(values, np.nan, where=~observed[..., None])
    resampled_time = targets if over == "time" else np.interp(targets, positions, times)
    return values.astype(np.float32), observed, resampled_time


def _linspace(start: float, stop: float, num: int) -> np.ndarray:
    """``np.linspace(start, stop, num)`` for float64 scalars, with its arithmetic (so the same values)
    but without its argument handling, which costs more than the arithmetic on a few frames."""
    y = np.arange(num, dtype=np.float64)
    start, stop = float(start), float(stop)  # Python floats are IEEE doubles: the same arithmetic, cheaper
    delta = stop - start
    div = num - 1
    if div > 0:
        step = delta / div
        if step == 0:  # denormal spans, as linspace handles them
            y /= div
            y *= delta
        else:
            y *= step
    else:
        y = y * delta
    y += start
    if num > 1:
        y[-1] = stop
    return y


# ------------------------------------------------------------------------------------- body frame


def _norm(vectors: np.ndarray) -> np.ndarray:
    """(T, D) -> (T,) Euclidean lengths, computed as ``np.linalg.norm(vectors, axis=-1)`` computes them."""
    return np.sqrt(np.add.reduce(vectors * vectors, axis=-1))


def _usable_lengths(lengths: np.ndarray) -> bool:
    """(T,) -> every length finite and at least ``_DEGENERATE`` (a NaN fails both comparisons)."""
    return lengths.size == 0 or bool(np.minimum.reduce(lengths) >= _DEGENERATE and np.maximum.reduce(lengths) < np.inf)


def _spine(person: np.ndarray, neck: int, pelvis: int, where: str, axis: str) -> tuple[np.ndarray, np.ndarray]:
    """person: (T, V, D) float64 -> unit pelvis -> neck vectors (T, D) and their lengths (T,); a frame
    where the two coincide or one is missing is an error that names the ``axis`` it leaves undefined."""
    spine = person[:, neck] - person[:, pelvis]
    length = _norm(spine)
    if not _usable_lengths(length):
        bad = ~np.isfinite(length) | (length < _DEGENERATE)
        frame = int(np.flatnonzero(bad)[0])
        raise PreprocessError(f"{where}: frame {frame}: pelvis and neck coincide or are missing, so the {axis} is undefined")
    return spine / length[:, None], length


_NEXT, _AFTER_NEXT = np.array([1, 2, 0]), np.array([2, 0, 1])


def _axes(person: np.ndarray, body: BodyFrameJoints, where: str) -> np.ndarray:
    """:func:`body_axes` of person 0's joints (T, V, 3) float64, ``body`` indexing into V."""
    z, _ = _spine(person, body.neck, body.pelvis, where, "body z axis")
    across = person[:, body.right_shoulder] - person[:, body.left_shoulder]
    x = across - np.add.reduce(across * z, axis=-1, keepdims=True) * z
    x_length = _norm(x)
    if not _usable_lengths(x_length):
        bad = ~np.isfinite(x_length) | (x_length < _DEGENERATE)
        frame = int(np.flatnonzero(bad)[0])
        raise PreprocessError(
            f"{where}: frame {frame}: the shoulder line is missing or parallel to the spine, "
            "so the body x axis is undefined"
        )
    x = x / x_length[:, None]
    # y = z cross x with np.cross's products and differences: y_c = z_(c+1) x_(c+2) - z_(c+2) x_(c+1).
    y = z[:, _NEXT] * x[:, _AFTER_NEXT] - z[:, _AFTER_NEXT] * x[:, _NEXT]
    return np.concatenate((x, y, z), axis=1).reshape(-1, 3, 3)


def body_axes(joints: np.ndarray, layout: Layout, *, where: str = "sequence") -> np.ndarray:
    """Rotation into the thesis body frame, one per frame, from person 0.

    joints: (T, M, V, 3) in ``layout``. Returns (T, 3, 3) whose ROWS are the body axes in input
    coordinates: z = pelvis -> neck, x = left -> right shoulder made orthogonal to z, y = z cross x
    (right-handed: x to the person's right, y forward out of the chest, z up the spine).
    ``R @ (p - origin)`` expresses a point in the body frame.
    """
    if layout.body_frame is None:
        raise PreprocessError(f"{where}: layout '{layout.name}' defines no body frame")
    return _axes(joints[:, 0].astype(np.float64), layout.body_frame, where)


def _rotate(
    rotation: np.ndarray, points: np.ndarray, centre: np.ndarray, scale: np.ndarray | None = None
) -> np.ndarray:
    """rotation: (T or 1, D, D), points: (T, M, V, D) float32 or float64, centre: (T or 1, D), scale: (T or 1,)
    -> float32 (T, M, V, D): ``rotation @ (point - centre)`` of every point with its frame's values,
    divided by ``scale``. Equals ``np.einsum("tij,tmvj->tmvi", rotation, points - centre)`` (then
    ``/ scale``) bit for bit: the terms are summed in the order einsum's kernel sums them (first, last,
    then the middle one for D = 3), onto a zero (so a sum of zeros is +0, never -0)."""
    frames, size = points.shape[0], points.shape[-1]
    # Coordinate-major (D, T, M * V) keeps every inner loop as long as a frame's points.
    coordinates = points.reshape(frames, -1, size).transpose(2, 0, 1).astype(np.float64, order="C")
    coordinates -= centre.T[:, :, None]
    matrix = rotation.transpose(1, 2, 0)[..., None]  # (D rows, D columns, T or 1, 1)
    order = (0, 2, 1) if size == 3 else tuple(range(size))
    local = matrix[:, order[0]] * coordinates[order[0]]
    for j in order[1:]:
        local = local + matrix[:, j] * coordinates[j]
    local += 0.0
    if scale is not None:
        local /= scale[None, :, None]
    result = np.empty(points.shape, dtype=np.float32)
    result.reshape(frames, -1, size)[...] = local.transpose(1, 2, 0)
    return result


def _origin_centre(frames: np.ndarray, origin: int, origin_name: str, where: str) -> np.ndarray:
    """frames: (T, M, V, C) -> person 0's ``origin`` joint (T, min(C, 3)) float64, which must be observed."""
    centre = frames[:, 0, origin, :3].astype(np.float64)
    if not _all(np.isfinite(centre)):
        finite = np.isfinite(centre).all(axis=-1)
        frame = int(np.flatnonzero(~finite)[0])
        raise PreprocessError(f"{where}: frame {frame}: origin joint '{origin_name}' is missing")
    return centre


def _body_frame_arrays(
    joints: np.ndarray, body: BodyFrameJoints, origin: int, origin_name: str, reference: str, where: str,
    keep: int | None = None,
) -> np.ndarray:
    """:func:`to_body_frame` on 3D joints (T, M, V, 3) -> float32 (T, M, keep or V, 3): ``body`` and
    ``origin`` index into V (any subset of a layout's joints that holds them); only the first ``keep``
    joints are transformed and returned."""
    if reference == "per_frame":
        frames = joints
    elif reference == "first_frame":
        frames = joints[:1]
    else:
        raise PreprocessError(f"{where}: reference must be 'per_frame' or 'first_frame', got {reference!r}")
    rotation = _axes(frames[:, 0].astype(np.float64), body, where)
    centre = _origin_centre(frames, origin, origin_name, where)
    return _rotate(rotation, joints[:, :, :keep], centre)


def to_body_frame(
    sequence: Sequence,
    layout: Layout,
    *,
    origin: int | None = None,
    reference: Literal["per_frame", "first_frame"] = "per_frame",
) -> Sequence:
    """Express every joint of every person in the body frame of person 0 (thesis Section 6.4.1).

    origin: the joint (index in ``layout``) put at the origin, default the neck; use
    :func:`group_origin` for hand groups (hand root, rotated by the same body axes).
    reference="per_frame": origin and axes of each frame; "first_frame": those of frame 0 for all.
    Missing joints stay NaN. A 2D sequence (channels xy / xy_score) goes to :func:`to_image_body_frame`.
    """
    if sequence.channels != "xyz":
        return to_image_body_frame(sequence, layout, origin=origin, reference=reference)
    where = f"sample '{sequence.sample_id}'"
    if layout.body_frame is None:
        raise PreprocessError(f"{where}: layout '{layout.name}' defines no body frame")
    if sequence.num_frames == 0:
        raise PreprocessError(f"{where}: empty sequence")
    origin = layout.body_frame.neck if origin is None else origin
    joints = _body_frame_arrays(sequence.joints, layout.body_frame, origin, layout.joint_names[origin], reference, where)
    return dataclasses.replace(sequence, joints=joints)


# ---------------------------------------------------------------------------- 2D (image) body frame


def _image_axes(person: np.ndarray, neck: int, pelvis: int, where: str) -> tuple[np.ndarray, np.ndarray]:
    """:func:`image_body_axes` of person 0's joints (T, V, C >= 2), ``neck`` and ``pelvis`` indexing V."""
    y, length = _spine(person[:, :, :2].astype(np.float64), neck, pelvis, where, "2D body y axis")
    axes = np.empty(y.shape[:1] + (2, 2))
    axes[:, 0, 0] = y[:, 1]
    axes[:, 0, 1] = -y[:, 0]
    axes[:, 1] = y
    return axes, length


def image_body_axes(joints: np.ndarray, layout: Layout, *, where: str = "sequence") -> tuple[np.ndarray, np.ndarray]:
    """The 2D counterpart of :func:`body_axes`, per frame from person 0.

    joints: (T, M, V, C >= 2) in ``layout``, image coordinates in the first two channels. Returns
    rotations (T, 2, 2) whose ROWS are the axes in image coordinates, y = unit pelvis -> neck and
    x = y turned a quarter turn clockwise in the (x, y) plane, so ``R @ (p - origin)`` puts the spine on
    +y with a proper rotation (no mirroring); and the spine lengths (T,) |neck - pelvis|.
    """
    body = layout.body_frame
    if body is None:
        raise PreprocessError(f"{where}: layout '{layout.name}' defines no body frame")
    return _image_axes(joints[:, 0], body.neck, body.pelvis, where)


def _image_body_frame_arrays(
    joints: np.ndarray, neck: int, pelvis: int, origin: int, origin_name: str, reference: str, where: str,
    keep: int | None = None,
) -> np.ndarray:
    """:func:`to_image_body_frame` on joints (T, M, V, C >= 2) -> float32 (T, M, keep or V, C); the
    indices point into V (any subset of a layout's joints that holds them); only the first ``keep``
    joints are transformed and returned."""
    if reference not in ("per_frame", "first_frame"):
        raise PreprocessError(f"{where}: reference must be 'per_frame' or 'first_frame', got {reference!r}")
    frames = joints if reference == "per_frame" else joints[:1]
    rotation, length = _image_axes(frames[:, 0], neck, pelvis, where)
    centre = _origin_centre(frames[..., :2], origin, origin_name, where)
    joints = joints[:, :, :keep]
    local = _rotate(rotation, joints[..., :2], centre, length)
    result = np.empty(joints.shape, dtype=np.float32)
    result[..., :2] = local
    result[..., 2:] = joints[..., 2:]
    return result


def to_image_body_frame(
    sequence: Sequence,
    layout: Layout,
    *,
    origin: int | None = None,
    reference: Literal["per_frame", "first_frame"] = "per_frame",
) -> Sequence:
    """The body frame of a 2D sequence (channels ``xy`` or ``xy_score``): x, y of every joint of every
    person, relative to person 0's ``origin`` joint (default the neck), turned by the image-plane rotation
    of :func:`image_body_axes` that puts person 0's pelvis -> neck on +y, and divided by that
    pelvis-neck length. A third (score) channel passes through untouched.

    Why: 2D keypoints have no depth to take a 3D body frame from, and their units are pixels, so the
    position in the image, the camera's roll and the person's distance (size in pixels) would all be
    learned as if they were the action. Origin, rotation and scale remove exactly those three and keep
    the rest of the image-plane geometry (handedness included: a rotation, never a mirror; for an
    upright person facing the camera x then points to the person's right, as in the 3D body frame).
    reference: per frame, or frame 0's origin, rotation and scale for every frame (global motion kept).
    """
    where = f"sample '{sequence.sample_id}'"
    if sequence.num_frames == 0:
        raise PreprocessError(f"{where}: empty sequence")
    body = layout.body_frame
    if body is None:
        raise PreprocessError(f"{where}: layout '{layout.name}' defines no body frame")
    origin = body.neck if origin is None else origin
    joints = _image_body_frame_arrays(
        sequence.joints, body.neck, body.pelvis, origin, layout.joint_names[origin], reference, where
    )
    return dataclasses.replace(sequence, joints=joints)


def project_to_image(
    sequence: Sequence, intrinsics: tuple[float, float, float, float], *, y_up: bool = True
) -> Sequence:
    """3D camera-space joints (channels ``xyz``, metres, z > 0 in front of the camera) -> the pixels a
    pinhole camera with ``intrinsics`` (cx, cy, fx, fy) sees: u = cx + fx x / z, v = cy -+ fy y / z
    (minus when the source's y points up, as Kinect camera space does, since image rows grow down).
    The result has channels ``xy``; a missing joint stays missing, an observed one with z <= 0 is an error.
    """
    where = f"sample '{sequence.sample_id}'"
    if sequence.channels != "xyz":
        raise PreprocessError(f"{where}: projection needs 3D joints (channels xyz), got channels '{sequence.channels}'")
    cx, cy, fx, fy = (float(value) for value in intrinsics)
    joints = sequence.joints.astype(np.float64)
    z = joints[..., 2]
    behind = sequence.mask & ~(z > 0)
    if behind.any():
        frame, person, joint = (int(i) for i in np.argwhere(behind)[0])
        raise PreprocessError(f"{where}: frame {frame}: person {person} joint {joint} has z = {z[frame, person, joint]:.3g}; "
                              "a pinhole projection needs z > 0 (in front of the camera)")
    with np.errstate(invalid="ignore", divide="ignore"):
        u = cx + fx * joints[..., 0] / z
        v = cy + (-fy if y_up else fy) * joints[..., 1] / z
    pixels = np.where(sequence.mask[..., None], np.stack([u, v], axis=-1), np.nan)
    return dataclasses.replace(sequence, joints=pixels.astype(np.float32), channels="xy")


# ------------------------------------------------------------------------ NTU pre-normalisation


def rotation_onto(vector: np.ndarray, target: np.ndarray) -> np.ndarray:
    """The original's rotation_matrix(cross(v, t), angle(v, t)): turns ``vector`` onto ``target``
    about their common normal (identity when they are already parallel, as there)."""
    axis = np.cross(vector, target)
    norms = np.linalg.norm(vector) * np.linalg.norm(target)
    angle = np.arccos(np.clip(np.dot(vector, target) / norms, -1.0, 1.0)) if norms > 0 else 0.0
    if np.abs(axis).sum() < 1e-6 or abs(angle) < 1e-6:
        return np.eye(3)
    axis = axis / np.linalg.norm(axis)
    a = np.cos(angle / 2.0)
    b, c, d = -axis * np.sin(angle / 2.0)
    aa, bb, cc, dd = a * a, b * b, c * c, d * d
    bc, ad, ac, ab, bd, cd = b * c, a * d, a * c, a * b, b * d, c * d
    return np.array(
        [
            [aa + bb - cc - dd, 2 * (bc + ad), 2 * (bd - ac)],
            [2 * (bc - ad), aa + cc - bb - dd, 2 * (cd + ab)],
            [2 * (bd + ac), 2 * (cd - ab), aa + dd - bb - cc],
        ]
    )


def ntu_pre_normalize(
    sequence: Sequence,
    layout: Layout | None = None,
    *,
    center: str = "spine_mid",
    z_axis: tuple[str, str] = ("spine_base", "spine_mid"),
    x_axis: tuple[str, str] = ("left_shoulder", "right_shoulder"),
    pad_to: int | None = None,
) -> Sequence:
    """The original Shift-GCN ``pre_normalization`` (data_gen/preprocess.py), on NaN/mask data.

    1. Per person: if its first frame is empty, move its non-empty frames to the front; fill its
       trailing empty frames by repeating its frames from the start (``pad_to`` first extends the
       sequence with empty frames, as the original's zero-filled 300-frame arrays).
    2. Subtract, per frame, person 0's ``center`` joint from every observed joint of every person
       (nothing is subtracted in a frame where it is unobserved, as the original's zeros).
    3. Rotate all so that person 0's ``z_axis`` bone at frame 0 is parallel to +z.
    4. Then so that person 0's ``x_axis`` bone (right minus left shoulder) at frame 0 is parallel
       to +x (about the common normal, as the original: the z alignment is not kept exactly).
    A frame is empty for a person when none of its joints is observed. ``frame_time`` is shared by
    the persons, so it stays as it is (padded frames continue the last timestamp in steps of one).
    """
    layout = get_layout("ntu") if layout is None else layout
    where = f"sample '{sequence.sample_id}'"
    try:
        centre_index = layout.index(center)
        z_from, z_to = (layout.index(name) for name in z_axis)
        x_from, x_to = (layout.index(name) for name in x_axis)
    except KeyError as error:
        raise PreprocessError(f"{where}: NTU pre-normalisation: {error.args[0]}") from None
    joints = sequence.joints.astype(np.float64)
    mask = sequence.mask.copy()
    frame_time = sequence.frame_time.astype(np.float64)
    if pad_to is not None and pad_to > sequence.num_frames:
        extra = pad_to - sequence.num_frames
        joints = np.concatenate([joints, np.full((extra,) + joints.shape[1:], np.nan)])
        mask = np.concatenate([mask, np.zeros((extra,) + mask.shape[1:], dtype=bool)])
        last = frame_time[-1] if len(frame_time) else -1.0
        frame_time = np.concatenate([frame_time, last + 1.0 + np.arange(extra)])
    num_frames = joints.shape[0]
    for person in range(joints.shape[1]):
        filled = mask[:, person].any(axis=-1)
        if not filled.any():
            continue
        if not filled[0]:
            order = np.concatenate([np.flatnonzero(filled), np.flatnonzero(~filled)])
            joints[:, person] = joints[order, person]
            mask[:, person] = mask[order, person]
            filled = filled[order]
        empty = np.flatnonzero(~filled)
        if len(empty):
            start = int(empty[0])
            if not filled[start:].any():
                # The original repeats frames 0..start-1 over the empty tail.
                source = np.arange(num_frames - start) % start
                joints[start:, person] = joints[source, person]
                mask[start:, person] = mask[source, person]
    main = mask[:, 0].any()
    if not main:
        raise PreprocessError(f"{where}: person 0 is never observed; NTU pre-normalisation needs it")
    centre = np.where(mask[:, 0, centre_index, None], joints[:, 0, centre_index], 0.0)
    joints = joints - centre[:, None, None, :]
    for (start, stop), target in (((z_from, z_to), np.array([0.0, 0.0, 1.0])), ((x_from, x_to), np.array([1.0, 0.0, 0.0]))):
        if not (mask[0, 0, start] and mask[0, 0, stop]):
            raise PreprocessError(
                f"{where}: frame 0: joints '{layout.joint_names[start]}' and '{layout.joint_names[stop]}' "
                "of person 0 must be observed to align the axes"
            )
        rotation = rotation_onto(joints[0, 0, stop] - joints[0, 0, start], target)
        joints = np.einsum("ij,tmvj->tmvi", rotation, joints)
    joints = np.where(mask[..., None], joints, np.nan).astype(np.float32)
    return dataclasses.replace(sequence, joints=joints, mask=mask, frame_time=frame_time)


# --------------------------------------------------------------------------------------- pipeline


def reference_joints(layout: Layout, normalize: str, channels: str = "xyz") -> tuple[int, ...]:
    """The joints of person 0 that normalisation ``normalize`` needs in every kept frame (for 2D
    ``channels`` the body frame needs only neck and pelvis; the NTU one is 3D only)."""
    if normalize == "body_frame":
        body = layout.body_frame
        if body is None:
            raise PreprocessError(f"layout '{layout.name}' defines no body frame; use normalize: none or ntu")
        if channels != "xyz":
            return (body.neck, body.pelvis)
        return (body.neck, body.pelvis, body.left_shoulder, body.right_shoulder)
    if normalize == "ntu" and channels != "xyz":
        raise PreprocessError(f"normalize: ntu rotates 3D joints; channels '{channels}' are 2D: use body_frame or none")
    if normalize == "ntu":
        missing = [n for n in ("spine_base", "spine_mid", "left_shoulder", "right_shoulder") if n not in layout.joint_names]
        if missing:
            raise PreprocessError(f"normalize: ntu needs joints {missing}, which layout '{layout.name}' lacks")
        return tuple(layout.index(n) for n in ("spine_base", "spine_mid", "left_shoulder", "right_shoulder"))
    if normalize == "none":
        return ()
    raise PreprocessError(f"normalize must be 'body_frame', 'ntu' or 'none', got {normalize!r}")


def usable_frames(sequence: Sequence, layout: Layout, group: str, normalize: str = "body_frame") -> np.ndarray:
    """(T,) bool: the group is complete and person 0's normalisation joints are observed."""
    complete = complete_frames(sequence.mask, group_indices(layout, group))
    needed = list(reference_joints(layout, normalize, sequence.channels))
    if needed:
        complete &= sequence.mask[:, 0, needed].all(axis=-1)
    return complete


def partial_frames(sequence: Sequence, layout: Layout, group: str, normalize: str = "body_frame") -> np.ndarray:
    """(T,) bool: frames that can be normalised and hold some of the group: person 0's normalisation
    joints and, for the body frame, the group's origin joint are observed (the rule of
    ``PreprocessConfig.partial``; a frame lacking them has no coordinate frame to put the group in)."""
    needed = list(reference_joints(layout, normalize))
    if normalize == "body_frame":
        needed.append(group_origin(layout, group))
    group_seen = sequence.mask[:, 0, list(group_indices(layout, group))].any(axis=-1)
    return group_seen & sequence.mask[:, 0, needed].all(axis=-1) if needed else group_seen


@dataclass(frozen=True)
class _Plan:
    """Index arrays :func:`preprocess` needs for one layout, group and normalisation.

    group: the group's joints. columns: the joints carried through resampling and normalisation,
    the group's first (``size`` of them), then those the normalisation reads; ``roles`` says where
    those sit among the columns. NTU pre-normalisation looks at whole persons (its empty-frame rule),
    so it carries every joint. complete: the group's and person 0's normalisation joints (one person:
    a usable frame has all of them). partial_needed: those :func:`partial_frames` asks of person 0.
    """

    group: np.ndarray
    columns: np.ndarray
    size: int
    roles: dict[str, int]
    complete: np.ndarray
    partial_needed: np.ndarray


def _make_plan(layout: Layout, group: str, normalize: str, channels: str, partial: bool) -> _Plan:
    indices = list(group_indices(layout, group))
    # Each rule asks what its step asks (partial_frames does not pass the channels).
    needed = () if partial else reference_joints(layout, normalize, channels)
    partial_needed = list(reference_joints(layout, normalize)) if partial else []
    if partial and normalize == "body_frame":
        partial_needed.append(group_origin(layout, group))
    size = len(indices)
    roles: dict[str, int] = {}
    columns = list(indices)
    if normalize == "ntu":
        columns = list(range(layout.num_joints))
    elif normalize == "body_frame":
        body = layout.body_frame
        assert body is not None  # reference_joints has refused a layout without one
        wanted = {"neck": body.neck, "pelvis": body.pelvis, "origin": group_origin(layout, group)}
        if channels == "xyz":
            wanted.update(left_shoulder=body.left_shoulder, right_shoulder=body.right_shoulder)
        for role, joint in wanted.items():
            if joint not in columns:
                columns.append(joint)
            roles[role] = columns.index(joint)
    as_array = lambda values: np.asarray(values, dtype=np.intp)  # noqa: E731
    return _Plan(as_array(indices), as_array(columns), size, roles,
                 as_array(sorted(set(indices) | set(needed))), as_array(partial_needed))


# Plans of the (layout, group, normalisation, channels, partial) seen so far: a memo of derived constants,
# checked against the layout object itself, so it never changes a result.
_PLANS: dict[tuple[int, str, str, str, bool], tuple[Layout, _Plan]] = {}


def _plan(layout: Layout, group: str, normalize: str, channels: str, partial: bool) -> _Plan:
    key = (id(layout), group, normalize, channels, partial)
    known = _PLANS.get(key)
    if known is not None and known[0] is layout:
        return known[1]
    plan = _make_plan(layout, group, normalize, channels, partial)
    if len(_PLANS) >= 256:
        _PLANS.clear()
    _PLANS[key] = (layout, plan)
    return plan


def _usable(sequence: Sequence, layout: Layout, group: str, config: PreprocessConfig) -> tuple[np.ndarray, _Plan]:
    """:func:`usable_frames` (or :func:`partial_frames` with ``config.partial``) and the plan."""
    try:
        plan = _plan(layout, group, config.normalize, sequence.channels, config.partial)
    except (KeyError, PreprocessError):
        # The steps themselves raise the error, in their order.
        (partial_frames if config.partial else usable_frames)(sequence, layout, group, config.normalize)
        raise
    mask = sequence.mask
    if config.partial:
        usable = np.logical_or.reduce(mask[:, 0, plan.group], axis=-1)
        if len(plan.partial_needed):
            usable &= np.logical_and.reduce(mask[:, 0, plan.partial_needed], axis=-1)
    elif mask.shape[1] == 1:
        if _any(mask):
            usable = np.logical_and.reduce(mask[:, 0, plan.complete], axis=-1)
        else:
            usable = np.zeros(mask.shape[0], dtype=bool)
    else:
        usable = usable_frames(sequence, layout, group, config.normalize)
    return usable, plan


def preprocess(sequence: Sequence, layout: Layout, group: str, config: PreprocessConfig = PreprocessConfig()) -> Sequence:
    """Raw whole-layout sequence -> sample of ``group``: (num_frames, M, V_group, 3), complete for
    every present person, in the body frame. Raises :class:`InvalidSequence` for too few usable
    frames and :class:`PreprocessError` for geometry the body frame cannot use.

    Every output value depends only on its own joint and on the normalisation joints, so the steps
    run on those joints alone (the group is cut out first, not last) and on arrays, with one
    :class:`Sequence` built at the end; the results are those of the steps chained as listed above.
    """
    where = f"sample '{sequence.sample_id}'"
    if sequence.joints.shape[2] != layout.num_joints:
        raise PreprocessError(
            f"{where}: has {sequence.joints.shape[2]} joints, layout '{layout.name}' has {layout.num_joints}"
        )
    if not _observed_finite(sequence.joints, sequence.mask):
        inconsistent = sequence.mask & ~np.isfinite(sequence.joints).all(axis=-1)
        frame, person, joint = (int(i) for i in np.argwhere(inconsistent)[0])
        raise PreprocessError(
            f"{where}: frame {frame}: person {person} joint '{layout.joint_names[joint]}' is marked observed "
            "but its coordinates are not finite"
        )
    # Filled flags travel beside the steps (which change T), not inside the sequence.
    filled = sequence.filled if sequence.filled is not None and _any(sequence.filled) else None
    if sequence.filled is not None:
        sequence = dataclasses.replace(sequence, filled=None)
    if config.gaps.enabled:
        try:
            sequence, gap_filled = fill_gaps(sequence, layout, config.gaps)
        except ValueError as error:
            raise PreprocessError(str(error)) from None
        filled = gap_filled if filled is None else filled | gap_filled
    if sequence.joints.shape[1] > 1:
        keep = main_persons(sequence.mask, group_indices(layout, group), config.min_person_share)
        if not np.array_equal(keep, present_persons(sequence.mask)):
            sequence = drop_persons(sequence, keep)
    usable, plan = _usable(sequence, layout, group, config)
    count = int(np.count_nonzero(usable))
    if count < config.min_complete_frames:
        what = "show part of the" if config.partial else "have a complete"
        raise InvalidSequence(
            f"{where}: {count} of {sequence.num_frames} frames {what} '{group}' group "
            f"(need >= {config.min_complete_frames})",
            reason=f"fewer than {config.min_complete_frames} {'usable' if config.partial else 'complete'} frames",
        )
    columns, size, roles = plan.columns, plan.size, plan.roles
    kept = slice(None) if count == sequence.num_frames else np.flatnonzero(usable)
    joints, mask, frame_time = _resample_arrays(
        np.take(sequence.joints[kept], columns, axis=2), np.take(sequence.mask[kept], columns, axis=2),
        sequence.frame_time[kept], config.num_frames, config.resample_over, where,
    )
    if config.normalize == "body_frame":
        origin, origin_name = roles["origin"], layout.joint_names[columns[roles["origin"]]]
        if sequence.channels == "xyz":
            body = BodyFrameJoints(roles["neck"], roles["pelvis"], roles["left_shoulder"], roles["right_shoulder"])
            joints = _body_frame_arrays(joints, body, origin, origin_name, config.reference, where, keep=size)
        else:
            joints = _image_body_frame_arrays(
                joints, roles["neck"], roles["pelvis"], origin, origin_name, config.reference, where, keep=size
            )
    elif config.normalize == "ntu":
        normalized = ntu_pre_normalize(
            dataclasses.replace(sequence, joints=joints, mask=mask, frame_time=frame_time), layout
        )
        joints, mask, frame_time = normalized.joints, normalized.mask, normalized.frame_time
        columns = plan.group
        joints, mask = joints[:, :, columns], mask[:, :, columns]
    if joints.shape[2] != size:
        joints = np.ascontiguousarray(joints[:, :, :size])
    if mask.shape[2] != size:
        mask = np.ascontiguousarray(mask[:, :, :size])
    carried = None
    if filled is not None:
        carried = _carry_filled(filled[kept][:, :, columns[:size]], frame_time_of=sequence.frame_time[kept],
                                config=config, where=where) & mask
    if config.partial:
        if not _observed_finite(joints, mask):
            raise PreprocessError(f"{where}: group '{group}' has an observed joint without coordinates after preprocessing")
    elif not (_all(mask) and _all(np.isfinite(joints))):  # everything observed, or look per person
        present = present_persons(mask)
        if not mask[:, present].all() or not np.isfinite(joints[:, present]).all():
            raise PreprocessError(f"{where}: group '{group}' is not complete after preprocessing")
    return dataclasses.replace(sequence, joints=joints, mask=mask, frame_time=frame_time, filled=carried)


def _carry_filled(filled: np.ndarray, *, frame_time_of: np.ndarray, config: PreprocessConfig, where: str) -> np.ndarray:
    """The kept frames' filled flags (T, M, V) taken through the resampling of :func:`preprocess`: an
    output value is filled when an input it is interpolated from (with weight) was."""
    # resample keeps a value observed only where both neighbours are: resampling "not filled"
    # gives "filled" where either neighbour was.
    values = np.zeros(filled.shape + (1,), np.float32)
    _, not_filled, _ = _resample_arrays(values, ~filled, frame_time_of, config.num_frames, config.resample_over, where)
    return ~not_filled
