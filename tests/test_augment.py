"""Augmentation: the in-step transforms leave the validity channel alone; missing-joint dropout draws
the training set's own patterns, only onto complete samples, reproducibly per (seed, epoch)."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from jaxshift.augment import AugmentConfig, augment, drop_missing_joints, missing_patterns
from jaxshift.data import ArraySubset


def _subset() -> ArraySubset:
    """6 samples, 2 persons (person 1 absent in all but sample 5), T=4, V=3; samples 0 and 1 incomplete."""
    mask = np.ones((6, 2, 4, 3), bool)
    mask[:5, 1] = False
    mask[0, 0, 1:3, 2] = False
    mask[1, 0, 0, :] = False
    x = np.where(mask[..., None], np.arange(1, 6 * 2 * 4 * 3 * 4 + 1, dtype=np.float32).reshape(6, 2, 4, 3, 4), 0.0)
    x[..., 3] = mask
    return ArraySubset("train", x.astype(np.float32), np.zeros(6, np.int32), np.array([f"s{i}" for i in range(6)]), mask)


def test_the_bank_holds_the_incomplete_persons_patterns() -> None:
    subset = _subset()
    bank = missing_patterns(subset.mask)
    assert bank.shape == (2, 4, 3)
    np.testing.assert_array_equal(bank, subset.mask[[0, 1], 0])


def test_dropout_applies_drawn_patterns_to_complete_samples_only() -> None:
    subset = _subset()
    bank = missing_patterns(subset.mask)
    out = drop_missing_joints(subset, bank, 1.0, seed=3, epoch=0)
    np.testing.assert_array_equal(out.x[:2], subset.x[:2])            # already incomplete: unchanged
    for sample in range(2, 6):
        for person in (0, 1) if sample == 5 else (0,):
            pattern = out.mask[sample, person]
            assert any(np.array_equal(pattern, p) for p in bank)
            np.testing.assert_array_equal(out.x[sample, person][~pattern], 0.0)   # coordinates and validity
            np.testing.assert_array_equal(out.x[sample, person][pattern], subset.x[sample, person][pattern])
    assert not out.mask[2:5, 1].any()                                  # absent persons stay absent
    again = drop_missing_joints(subset, bank, 1.0, seed=3, epoch=0)
    np.testing.assert_array_equal(again.x, out.x)
    other_epochs = [drop_missing_joints(subset, bank, 0.5, seed=3, epoch=e).mask for e in range(6)]
    assert len({m.tobytes() for m in other_epochs}) > 1
    untouched = drop_missing_joints(subset, bank, 0.0, seed=3, epoch=0)
    np.testing.assert_array_equal(untouched.x, subset.x)


def test_dropout_refuses_an_empty_bank_and_wrong_shapes() -> None:
    subset = _subset()
    with pytest.raises(ValueError, match="no incomplete sample"):
        drop_missing_joints(subset, np.zeros((0, 4, 3), bool), 0.5, seed=0, epoch=0)
    with pytest.raises(ValueError, match=r"patterns must be \(P, T, V\)"):
        drop_missing_joints(subset, np.zeros((2, 5, 3), bool), 0.5, seed=0, epoch=0)
    with pytest.raises(ValueError, match="missing_joints must be a share"):
        AugmentConfig(missing_joints=1.5)


def test_rotation_and_scale_leave_the_validity_channel_alone() -> None:
    subset = _subset()
    config = AugmentConfig(enabled=True, rotation_deg=90.0, scale=(2.0, 3.0))
    out = np.asarray(augment(jax.random.key(0), subset.x, config))
    np.testing.assert_array_equal(out[..., 3], subset.x[..., 3])
    assert not np.allclose(out[..., :3], subset.x[..., :3])
    np.testing.assert_array_equal(out[..., :3][~subset.mask], 0.0)     # zeros stay zeros
    with pytest.raises(ValueError, match="C=2"):
        augment(jax.random.key(0), subset.x[..., :2], config)
