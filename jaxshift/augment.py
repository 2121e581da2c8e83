"""Skeleton augmentation: rotation about the vertical axis, scale and temporal crop-and-resample
inside the jitted train step, and missing-joint dropout on the host. Off by default, because the
original recipe uses none (reference section 6: the feeder's random_* options are all False).

Every transform draws from the key it is given, one independent draw per sample, so an augmented
run is as reproducible as a plain one. Zeros stay zeros under every transform, so absent persons
(zero-filled by the loader) remain absent. Channels after the first three (the validity channel of
``data.validity_channel``) are not geometry: rotation and scale leave them alone, a crop resamples them.

Missing-joint dropout (:func:`drop_missing_joints`) gives complete training samples the missing
patterns of the training set's own incomplete samples (:func:`missing_patterns`), so a mask-aware
network sees realistic absences on samples it otherwise only sees whole. It runs in numpy once per
epoch on the host, keyed by (seed, epoch) like the epoch's batch order: it is one gather and one
multiply over the training array, small next to an epoch of training, and it keeps the pattern bank
out of the compiled step (which stays cached and shared across runs).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import jax
import jax.numpy as jnp
import numpy as np

if TYPE_CHECKING:
    from jaxshift.data import ArraySubset


@dataclass(frozen=True)
class AugmentConfig:
    """rotation_deg: angle drawn uniformly from [-rotation_deg, rotation_deg] about ``vertical_axis``
    (2 = z, the body frame's pelvis->neck axis). scale: factor drawn uniformly from [low, high].
    crop: fraction of the T frames kept, drawn uniformly from [low, high]; the window starts uniformly
    at random and is resampled back to T frames by linear interpolation.
    missing_joints: share of the complete training samples that get, each epoch, a missing-joint
    pattern drawn from the training set's incomplete samples (:func:`drop_missing_joints`); 0 = off."""

    enabled: bool = False
    rotation_deg: float = 0.0
    scale: tuple[float, float] = (1.0, 1.0)
    crop: tuple[float, float] = (1.0, 1.0)
    vertical_axis: Literal[0, 1, 2] = 2
    missing_joints: float = 0.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.missing_joints <= 1.0:
            raise ValueError(f"missing_joints must be a share in [0, 1], got {self.missing_joints}")
        if not 0.0 <= self.rotation_deg <= 180.0:
            raise ValueError(f"rotation_deg must be in [0, 180], got {self.rotation_deg}")
        low, high = self.scale
        if not 0.0 < low <= high:
            raise ValueError(f"scale must be (low, high) with 0 < low <= high, got {self.scale}")
        low, high = self.crop
        if not 0.0 < low <= high <= 1.0:
            raise ValueError(f"crop must be (low, high) with 0 < low <= high <= 1, got {self.crop}")


def rotate_vertical(x: jax.Array, angle: jax.Array, axis: int) -> jax.Array:
    """x: (M, T, V, 3), angle: () radians -> x rotated about coordinate axis ``axis``."""
    first, second = [a for a in range(3) if a != axis]
    cos, sin = jnp.cos(angle), jnp.sin(angle)
    a, b = x[..., first], x[..., second]
    rotated = [None, None, None]
    rotated[first] = cos * a - sin * b
    rotated[second] = sin * a + cos * b
    rotated[axis] = x[..., axis]
    return jnp.stack(rotated, axis=-1)


def crop_resample(x: jax.Array, fraction: jax.Array, start_fraction: jax.Array) -> jax.Array:
    """x: (M, T, V, C); keep a window of ``fraction * T`` frames starting at ``start_fraction`` of the
    free room, and resample it to T frames by linear interpolation (the window's ends included)."""
    frames = x.shape[1]
    length = jnp.maximum(fraction * frames, 1.0)
    start = start_fraction * (frames - length)
    steps = jnp.arange(frames, dtype=x.dtype) / max(frames - 1, 1)
    positions = jnp.clip(start + steps * (length - 1.0), 0.0, frames - 1)
    below = jnp.floor(positions)
    weight = (positions - below)[None, :, None, None]
    lower = below.astype(jnp.int32)
    upper = jnp.minimum(lower + 1, frames - 1)
    return x[:, lower] * (1.0 - weight) + x[:, upper] * weight


def _augment_sample(key: jax.Array, x: jax.Array, config: AugmentConfig) -> jax.Array:
    rotation_key, scale_key, crop_key, start_key = jax.random.split(key, 4)
    coordinates, extra = x[..., :3], x[..., 3:]
    if config.rotation_deg > 0.0:
        limit = math.radians(config.rotation_deg)
        angle = jax.random.uniform(rotation_key, (), minval=-limit, maxval=limit)
        coordinates = rotate_vertical(coordinates, angle, config.vertical_axis)
    if config.scale != (1.0, 1.0):
        coordinates = coordinates * jax.random.uniform(scale_key, (), minval=config.scale[0], maxval=config.scale[1])
    x = jnp.concatenate([coordinates, extra], axis=-1) if extra.shape[-1] else coordinates
    if config.crop != (1.0, 1.0):
        fraction = jax.random.uniform(crop_key, (), minval=config.crop[0], maxval=config.crop[1])
        x = crop_resample(x, fraction, jax.random.uniform(start_key, ()))
    return x


def augment(key: jax.Array, x: jax.Array, config: AugmentConfig) -> jax.Array:
    """x: (N, M, T, V, C >= 3), the first three channels coordinates -> augmented x, one independent
    draw per sample; identity when disabled."""
    if not config.enabled:
        return x
    if x.shape[-1] < 3:
        raise ValueError(f"augmentation rotates 3-D coordinates; x has C={x.shape[-1]} (x: (N, M, T, V, C))")
    keys = jax.random.split(key, x.shape[0])
    return jax.vmap(lambda k, sample: _augment_sample(k, sample, config))(keys, x)


# ----------------------------------------------------------------------------- missing joints


def incomplete_persons(mask: np.ndarray) -> np.ndarray:
    """mask: (N, M, T, V) -> (N, M) bool: a person seen somewhere but missing somewhere."""
    return mask.any(axis=(2, 3)) & ~mask.all(axis=(2, 3))


def missing_patterns(mask: np.ndarray) -> np.ndarray:
    """The bank of missing patterns of a training set: every incomplete person's (T, V) mask.

    mask: (N, M, T, V) bool (``ArraySubset.mask``). Returns (P, T, V) bool, in sample order.
    """
    mask = np.asarray(mask, bool)
    return mask[incomplete_persons(mask)]


def drop_missing_joints(subset: "ArraySubset", patterns: np.ndarray, share: float, *, seed: int,
                        epoch: int) -> "ArraySubset":
    """``subset`` with ``share`` of its complete samples given missing patterns, for one epoch.

    patterns: (P, T, V) bool from :func:`missing_patterns`. A chosen sample's every present person
    gets its own pattern, drawn uniformly; where the pattern is False all channels become 0 (the
    loader's value for a missing joint, and 0 in the validity channel) and ``mask`` False. Samples
    with a missing joint already, absent persons and unchosen samples are unchanged. The draw is a
    function of (seed, epoch) alone, so a resumed run repeats it.
    """
    if subset.mask is None:
        raise ValueError(f"missing-joint dropout needs the subset's validity mask; subset '{subset.name}' has none")
    patterns = np.asarray(patterns, bool)
    if patterns.ndim != 3 or patterns.shape[1:] != subset.mask.shape[2:]:
        raise ValueError(f"patterns must be (P, T, V) = (P, {subset.mask.shape[2]}, {subset.mask.shape[3]}), "
                         f"got {patterns.shape}")
    if len(patterns) == 0:
        raise ValueError(f"missing-joint dropout: subset '{subset.name}' has no incomplete sample to draw missing "
                         "patterns from (build its dataset with preprocess.partial: true, or set missing_joints: 0)")
    rng = np.random.default_rng(np.random.SeedSequence([seed, epoch, 0x6D697373]))
    present = subset.mask.any(axis=(2, 3))  # (N, M)
    complete = ~incomplete_persons(subset.mask).any(axis=1) & present.any(axis=1)
    chosen = complete & (rng.random(len(complete)) < share)
    drawn = patterns[rng.integers(0, len(patterns), size=present.shape)]  # (N, M, T, V)
    keep = np.where((chosen[:, None] & present)[:, :, None, None], drawn, True)
    x = subset.x * keep[..., None].astype(subset.x.dtype)
    return dataclasses.replace(subset, x=x, mask=subset.mask & keep)
