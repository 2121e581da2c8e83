"""Skeleton augmentation inside the jitted train step: rotation about the vertical axis, scale,
temporal crop-and-resample. Off by default, because the original recipe uses none (reference
section 6: the feeder's random_* options are all False).

Every transform draws from the key it is given, one independent draw per sample, so an augmented
run is as reproducible as a plain one. Zeros stay zeros under every transform, so absent persons
(zero-filled by the loader) remain absent.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import jax
import jax.numpy as jnp


@dataclass(frozen=True)
class AugmentConfig:
    """rotation_deg: angle drawn uniformly from [-rotation_deg, rotation_deg] about ``vertical_axis``
    (2 = z, the body frame's pelvis->neck axis). scale: factor drawn uniformly from [low, high].
    crop: fraction of the T frames kept, drawn uniformly from [low, high]; the window starts uniformly
    at random and is resampled back to T frames by linear interpolation."""

    enabled: bool = False
    rotation_deg: float = 0.0
    scale: tuple[float, float] = (1.0, 1.0)
    crop: tuple[float, float] = (1.0, 1.0)
    vertical_axis: Literal[0, 1, 2] = 2

    def __post_init__(self) -> None:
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
    if config.rotation_deg > 0.0:
        limit = math.radians(config.rotation_deg)
        x = rotate_vertical(x, jax.random.uniform(rotation_key, (), minval=-limit, maxval=limit), config.vertical_axis)
    if config.scale != (1.0, 1.0):
        x = x * jax.random.uniform(scale_key, (), minval=config.scale[0], maxval=config.scale[1])
    if config.crop != (1.0, 1.0):
        fraction = jax.random.uniform(crop_key, (), minval=config.crop[0], maxval=config.crop[1])
        x = crop_resample(x, fraction, jax.random.uniform(start_key, ()))
    return x


def augment(key: jax.Array, x: jax.Array, config: AugmentConfig) -> jax.Array:
    """x: (N, M, T, V, 3) -> augmented x, one independent draw per sample; identity when disabled."""
    if not config.enabled:
        return x
    if x.shape[-1] != 3:
        raise ValueError(f"augmentation rotates 3-D coordinates; x has C={x.shape[-1]} (x: (N, M, T, V, C))")
    keys = jax.random.split(key, x.shape[0])
    return jax.vmap(lambda k, sample: _augment_sample(k, sample, config))(keys, x)
