"""The training input pipeline: dense loading, absent persons, clear errors, seeded batches, prefetch, augmentation."""

from __future__ import annotations

import threading

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxshift.augment import AugmentConfig, augment, crop_resample, rotate_vertical
from jaxshift.config import ConfigError, build
from jaxshift.data import (
    DataConfig,
    DataError,
    eval_batch_indices,
    gather,
    iterate,
    load_training_data,
    train_batch_indices,
)
from jaxshift.dataset import DatasetError, DatasetInfo, make_sequence, write_dataset


def _write(path, *, frames=(8,) * 10, persons=1, absent=(), nan_at=None, labels=None, classes=3):
    rng = np.random.default_rng(0)
    sequences, split = [], []
    for index, count in enumerate(frames):
        joints = rng.normal(size=(count, persons, 12, 3)).astype(np.float32)
        for person in range(persons):
            if (index, person) in absent:
                joints[:, person] = np.nan
        if nan_at is not None and nan_at[0] == index:
            _, frame, person, joint = nan_at
            joints[frame, person, joint, 1] = np.nan
        label = (labels[index] if labels is not None else index % classes)
        sequences.append(make_sequence(f"s{index:02d}", joints, label=label, subject=index % 3 + 1))
        split.append("val" if index % 5 == 4 else "train")
    info = DatasetInfo(layout="hand", num_persons=persons, class_names=tuple(f"c{k}" for k in range(classes)))
    return write_dataset(path, sequences, info, splits={"subjects": split})


def test_load_dense_layout_and_labels(tmp_path):
    path = _write(tmp_path / "d.h5")
    info, train, val = load_training_data(DataConfig(path=str(path), batch_size=4))
    assert info.layout == "hand" and len(train) == 8 and len(val) == 2
    assert train.x.shape == (8, 1, 8, 12, 3) and train.x.dtype == np.float32
    assert list(val.sample_ids) == ["s04", "s09"]
    assert train.labels.dtype == np.int32 and set(train.labels) <= {0, 1, 2}
    from jaxshift.dataset import open_dataset

    with open_dataset(path) as dataset:
        expected = dataset.sequence(4).joints.transpose(1, 0, 2, 3)
    np.testing.assert_array_equal(val.x[0], expected)


def test_absent_person_becomes_zero(tmp_path):
    path = _write(tmp_path / "d.h5", persons=2, absent={(0, 1), (3, 1)})
    _, train, _ = load_training_data(DataConfig(path=str(path), batch_size=2))
    assert np.all(np.isfinite(train.x))
    assert np.all(train.x[0, 1] == 0) and np.all(train.x[3, 1] == 0)
    assert np.any(train.x[1, 1] != 0)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(frames=(8,) * 9 + (12,)), "different frame counts.*data_tools.build"),
        (dict(nan_at=(2, 5, 0, 7)), "sample 's02' frame 5 person 0 joint 7: NaN"),
        (dict(persons=2, absent={(1, 0)}), "sample 's01': person 0 has no observed joint"),
        (dict(labels=[0] * 9 + [-1]), "sample 's09' has label -1"),
    ],
)
def test_bad_dataset_errors_name_the_sample(tmp_path, kwargs, message):
    path = _write(tmp_path / "bad.h5", **kwargs)
    with pytest.raises(DataError, match=message):
        load_training_data(DataConfig(path=str(path), batch_size=2))


def test_split_subset_and_file_errors(tmp_path):
    path = _write(tmp_path / "d.h5")
    with pytest.raises(DatasetError, match="no split 'xsub'; the file has: subjects"):
        load_training_data(DataConfig(path=str(path), split="xsub"))
    with pytest.raises(DataError, match="assigns no sample to 'test'; its subsets are: train, val"):
        load_training_data(DataConfig(path=str(path), val_subset="test", batch_size=2))
    with pytest.raises(DataError, match="8 'train' samples, fewer than batch_size 16"):
        load_training_data(DataConfig(path=str(path), batch_size=16))
    with pytest.raises(DatasetError, match="no such dataset file"):
        load_training_data(DataConfig(path=str(tmp_path / "missing.h5")))
    with pytest.raises(ConfigError, match="batch sizes must be >= 1"):
        build(DataConfig, {"path": "x.h5", "batch_size": 0})


def test_batches_seeded_drop_last_and_padding():
    first = train_batch_indices(10, 4, seed=1, epoch=0, drop_last=True)
    assert [len(b) for b in first] == [4, 4]
    assert first[0].tolist() == train_batch_indices(10, 4, seed=1, epoch=0, drop_last=True)[0].tolist()
    other_epoch = train_batch_indices(10, 4, seed=1, epoch=1, drop_last=True)
    assert np.concatenate(first).tolist() != np.concatenate(other_epoch).tolist()
    assert [len(b) for b in train_batch_indices(10, 4, seed=1, epoch=0, drop_last=False)] == [4, 4, 2]
    assert [b.tolist() for b in eval_batch_indices(5, 2)] == [[0, 1], [2, 3], [4]]


def test_prefetch_matches_plain_and_propagates_errors(tmp_path):
    path = _write(tmp_path / "d.h5")
    _, train, val = load_training_data(DataConfig(path=str(path), batch_size=3))
    batches = eval_batch_indices(len(val), 3)
    x, labels, valid = gather(val, batches[0], 3)
    assert x.shape[0] == 3 and valid.tolist() == [True, True, False] and np.all(x[2] == 0)
    order = train_batch_indices(len(train), 3, seed=0, epoch=0, drop_last=True)
    plain = [np.asarray(b.x) for b in iterate(train, order, 3, prefetch=0)]
    fetched = [np.asarray(b.x) for b in iterate(train, order, 3, prefetch=2)]
    assert len(plain) == 2 and all(np.array_equal(a, b) for a, b in zip(plain, fetched))

    def broken(*arrays):
        raise RuntimeError("device gone")

    with pytest.raises(RuntimeError, match="device gone"):
        list(iterate(train, order, 3, prefetch=2, place=broken))
    # Leaving early stops the worker thread instead of leaking it.
    before = threading.active_count()
    stream = iterate(train, order * 50, 3, prefetch=1)
    next(stream)
    stream.close()
    assert threading.active_count() == before


def test_augment_is_identity_when_off_and_keyed():
    x = jax.random.normal(jax.random.key(0), (3, 2, 8, 5, 3))
    assert augment(jax.random.key(1), x, AugmentConfig()) is x
    config = AugmentConfig(enabled=True, rotation_deg=30.0, scale=(0.9, 1.1), crop=(0.5, 1.0))
    jitted = jax.jit(augment, static_argnums=2)
    once, again = jitted(jax.random.key(1), x, config), jitted(jax.random.key(1), x, config)
    assert np.array_equal(np.asarray(once), np.asarray(again))
    assert not np.array_equal(np.asarray(once), np.asarray(jitted(jax.random.key(2), x, config)))
    zeros = jnp.zeros_like(x)
    assert np.all(np.asarray(jitted(jax.random.key(3), zeros, config)) == 0)


def test_augment_transforms_geometry():
    x = jax.random.normal(jax.random.key(0), (1, 6, 4, 3))
    rotated = rotate_vertical(x, jnp.float32(np.pi / 2), axis=2)
    np.testing.assert_allclose(rotated[..., 0], -x[..., 1], atol=1e-6)
    np.testing.assert_allclose(rotated[..., 1], x[..., 0], atol=1e-6)
    np.testing.assert_array_equal(rotated[..., 2], x[..., 2])
    np.testing.assert_allclose(crop_resample(x, jnp.float32(1.0), jnp.float32(0.0)), x, atol=1e-6)
    ramp = jnp.arange(8, dtype=jnp.float32).reshape(1, 8, 1, 1)
    half = crop_resample(ramp, jnp.float32(0.5), jnp.float32(1.0))  # last 4 frames, stretched to 8
    np.testing.assert_allclose(half[0, :, 0, 0], np.linspace(4, 7, 8), atol=1e-5)
    with pytest.raises(ConfigError, match="crop must be"):
        build(AugmentConfig, {"crop": [0.5, 1.5]})
