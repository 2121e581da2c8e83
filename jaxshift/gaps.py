"""Gap filling: short losses of a joint or of a whole hand, filled before the complete-frame rule.

A pose estimator loses a joint for a few frames far more often than for good (occlusion, motion
blur, a hand leaving the view). Two fills, both numpy and both flagged:

1. :func:`interpolate_gaps`: a joint missing for at most ``max_gap`` frames between two observed
   frames is interpolated linearly over the frame timestamps. Gaps at the start or the end of a
   track are left missing: nothing is extrapolated.
2. Hand re-attachment (in :func:`fill_gaps`): a hand joint still missing is placed at its last (or
   next) observed offset from the joint its group hangs from (the body wrist for a hand in the
   ``wholebody`` layout) in frames at most ``max_hand_gap`` away from an observation of it, provided
   that the anchor is observed in the frame. Within a short gap the offset is interpolated; next to a
   longer one, or where the hand appears late or leaves early, the nearest observed offset is held.
   The anchor is read from the layout's bones, never retyped.

Every filled value is reported in a ``filled`` mask, so that a network or a report can tell a
measured joint from an inferred one.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from jaxshift.dataset import Sequence
from jaxshift.skeleton import Layout

# Groups that are re-attached to their anchor joint when a layout has them.
ATTACHED_GROUPS: tuple[str, ...] = ("left_hand", "right_hand")


@dataclass(frozen=True)
class GapConfig:
    """How short gaps are filled.

    max_gap: longest run of missing frames (between two observed frames) that is interpolated;
        0 turns gap filling off.
    reattach_hands: re-attach a lost hand to the joint its group hangs from (its wrist).
    max_hand_gap: longest run of frames a lost hand is re-attached for; ``None`` = ``max_gap``.
    """

    max_gap: int = 0
    reattach_hands: bool = True
    max_hand_gap: int | None = None

    def __post_init__(self) -> None:
        if isinstance(self.max_gap, bool) or not isinstance(self.max_gap, int) or self.max_gap < 0:
            raise ValueError(f"max_gap must be an int >= 0 (frames), got {self.max_gap!r}")
        if self.max_hand_gap is not None and (
                isinstance(self.max_hand_gap, bool) or not isinstance(self.max_hand_gap, int) or self.max_hand_gap < 0):
            raise ValueError(f"max_hand_gap must be an int >= 0 (frames) or null, got {self.max_hand_gap!r}")

    @property
    def hand_gap(self) -> int:
        return self.max_gap if self.max_hand_gap is None else self.max_hand_gap

    @property
    def enabled(self) -> bool:
        return self.max_gap > 0 or (self.reattach_hands and self.hand_gap > 0)


def _neighbours(observed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For every frame, the last observed frame at or before it (-1 if none) and the first at or
    after it (T if none). observed: (T, K) bool; both outputs (T, K) int64."""
    frames = observed.shape[0]
    index = np.arange(frames)[:, None]
    before = np.maximum.accumulate(np.where(observed, index, -1), axis=0)
    after = np.minimum.accumulate(np.where(observed, index, frames)[::-1], axis=0)[::-1]
    return before, after


def _fill(values: np.ndarray, observed: np.ndarray, frame_time: np.ndarray, max_gap: int,
          *, hold: bool, allowed: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Fill missing entries of tracks over time.

    values: (T, K, C); observed: (T, K) bool; frame_time: (T,) increasing.
    Interior gaps of at most ``max_gap`` frames are interpolated over ``frame_time``; with ``hold``,
    an edge gap within ``max_gap`` frames of an observation takes that observation. ``allowed``
    (T, K) bool limits which missing entries may be filled. Returns the values and the filled mask.
    """
    frames = observed.shape[0]
    before, after = _neighbours(observed)
    index = np.arange(frames)[:, None]
    has_before, has_after = before >= 0, after < frames
    interior = ~observed & has_before & has_after & (after - before - 1 <= max_gap)
    filled = interior.copy()
    source_low = np.clip(before, 0, frames - 1)
    source_high = np.clip(after, 0, frames - 1)
    time_low, time_high = frame_time[source_low], frame_time[source_high]
    span = np.where(interior, time_high - time_low, 1.0)
    weight = np.where(interior, (frame_time[:, None] - time_low) / span, 0.0)
    low = np.take_along_axis(values, source_low[..., None], axis=0)
    high = np.take_along_axis(values, source_high[..., None], axis=0)
    blended = low + weight[..., None].astype(values.dtype) * (high - low)
    if hold:
        from_before = ~observed & ~interior & has_before & (index - before <= max_gap)
        from_after = ~observed & ~interior & has_after & (after - index <= max_gap)
        # The nearer observation wins; a tie goes to the earlier one. Selected, not blended: the
        # other side may not exist (NaN).
        use_after = from_after & (~from_before | (after - index < index - before))
        blended = np.where(use_after[..., None], high, np.where((from_before & ~use_after)[..., None], low, blended))
        filled |= from_before | from_after
    if allowed is not None:
        filled &= allowed
    return np.where(filled[..., None], blended, values).astype(values.dtype), filled


def interpolate_gaps(joints: np.ndarray, mask: np.ndarray, frame_time: np.ndarray,
                     max_gap: int) -> tuple[np.ndarray, np.ndarray]:
    """Linear interpolation of every joint over interior gaps of at most ``max_gap`` frames.

    joints: (T, M, V, C) with any value where ``mask`` is False; mask: (T, M, V) bool;
    frame_time: (T,) strictly increasing. Returns (joints, filled), filled: (T, M, V) bool.
    """
    frames, persons, num_joints, channels = joints.shape
    tracks = joints.reshape(frames, persons * num_joints, channels)
    filled_tracks, filled = _fill(tracks, mask.reshape(frames, -1), np.asarray(frame_time, np.float64), max_gap,
                                  hold=False)
    return filled_tracks.reshape(joints.shape), filled.reshape(mask.shape)


def group_anchor(layout: Layout, group: str) -> int:
    """The joint outside ``group`` that the group's first joint hangs from in ``layout``'s bones."""
    indices = layout.groups[group]
    root = indices[0]
    parent = int(layout.parents()[root])
    if parent == root or parent in indices:
        raise ValueError(f"layout '{layout.name}': group '{group}' does not hang from a joint outside it")
    return parent


def reattach_group(joints: np.ndarray, mask: np.ndarray, frame_time: np.ndarray, indices: tuple[int, ...],
                   anchor: int, max_gap: int) -> tuple[np.ndarray, np.ndarray]:
    """Place missing joints of ``indices`` at their nearest observed offset from ``anchor``.

    joints: (T, M, V, C); mask: (T, M, V) bool. Only frames where the anchor is observed are filled.
    Returns (joints, filled), filled: (T, M, V) bool.
    """
    group = list(indices)
    anchor_position = joints[:, :, anchor:anchor + 1]
    anchor_seen = mask[:, :, anchor:anchor + 1]
    offsets = joints[:, :, group] - anchor_position
    seen = mask[:, :, group] & anchor_seen
    frames, persons, size, channels = offsets.shape
    allowed = np.broadcast_to(anchor_seen, seen.shape).reshape(frames, -1)
    offsets, filled_group = _fill(offsets.reshape(frames, -1, channels), seen.reshape(frames, -1),
                                  np.asarray(frame_time, np.float64), max_gap, hold=True, allowed=allowed)
    filled_group = filled_group.reshape(frames, persons, size) & ~mask[:, :, group]
    placed = anchor_position + offsets.reshape(frames, persons, size, channels)
    out = joints.copy()
    out[:, :, group] = np.where(filled_group[..., None], placed, joints[:, :, group])
    filled = np.zeros_like(mask)
    filled[:, :, group] = filled_group
    return out, filled


def fill_gaps(sequence: Sequence, layout: Layout, config: GapConfig) -> tuple[Sequence, np.ndarray]:
    """Both fills on a whole-layout sequence; returns the filled sequence and its (T, M, V) filled mask.

    Interpolation runs first, so a hand is re-attached to a wrist that may itself be interpolated.
    """
    filled = np.zeros_like(sequence.mask)
    if not config.enabled:
        return sequence, filled
    joints, mask = sequence.joints, sequence.mask
    if np.any(np.diff(sequence.frame_time) <= 0):
        raise ValueError(f"sample '{sequence.sample_id}': frame_time must increase strictly to fill gaps")
    if config.max_gap > 0:
        joints, filled = interpolate_gaps(joints, mask, sequence.frame_time, config.max_gap)
        mask = mask | filled
    if config.reattach_hands and config.hand_gap > 0:
        for group in ATTACHED_GROUPS:
            if group not in layout.groups:
                continue
            joints, attached = reattach_group(joints, mask, sequence.frame_time, layout.groups[group],
                                              group_anchor(layout, group), config.hand_gap)
            mask = mask | attached
            filled |= attached
    joints = np.where(mask[..., None], joints, np.float32(np.nan)).astype(np.float32)
    return dataclasses.replace(sequence, joints=joints, mask=mask), filled
