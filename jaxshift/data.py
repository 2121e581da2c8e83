"""Training input pipeline: group datasets in memory, seeded shuffled batches, background prefetch.

A group dataset (``jaxshift/dataset.py`` schema, built by ``data_tools.build``) has one frame count T
for every sample, joints in the body frame and complete skeletons. The loader reads one split's subset
into a dense array ``x: (N, M, T, V, C)`` float32 (the model's input layout) and checks the promise:

* an absent person (every joint of every frame NaN, mask False) becomes zeros, as the original
  Shift-GCN feeds zero-filled persons (reference section 10.15: no masking of absent persons);
* any other NaN, a missing joint of a present person, unequal T, or a label outside the class list
  is a :class:`DataError` naming the file, the sample and, where it applies, the frame/person/joint.

``stream`` picks the input stream (:func:`jaxshift.skeleton.input_stream`: joint, bone, joint_motion,
bone_motion), computed from the dataset layout's bones once, when the subset is loaded; an absent
person stays zero in every stream. Augmentation in the train step then acts on the stream: rotation
and scale commute with bones and motions, a temporal crop resamples the stream itself.

Partial samples (a dataset built with ``preprocess.partial: true``, recorded in its preprocessing):
a missing joint of a present person is fed as zeros instead of being an error, and the subset keeps
the validity ``mask`` of its stream. ``validity_channel`` appends that mask as one more input channel
(C + 1, the model's ``in_channels`` follows), so a network can tell a zero coordinate from an
unseen joint.

Batches: the order of epoch ``e`` is a permutation drawn from ``(seed, e)`` alone, so a resumed run
sees exactly the batches an uninterrupted one would. ``drop_last`` drops the final partial training
batch like the reference's ``DataLoader(drop_last=True)``; evaluation batches are padded to a full
batch instead (so one compiled step serves them all) with a ``valid`` mask marking the real samples.
"""

from __future__ import annotations

import queue
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator, Literal, Sequence

import numpy as np

from jaxshift.dataset import Dataset, DatasetError, DatasetInfo, open_dataset
from jaxshift.skeleton import INPUT_STREAMS, get_layout, input_stream

BUILD_HINT = "build the dataset with data_tools.build (python -m data_tools.build CONFIG.yaml)"


class DataError(DatasetError):
    """A dataset that cannot be trained on as it is; the message names the file and sample."""


@dataclass(frozen=True)
class DataConfig:
    """Where the training data is and how it is batched.

    path: group dataset file (e.g. data/hrc_body.h5); split: the ``splits/<name>`` to use; the
    train/val subsets are that split's values for training and for validation.
    prefetch: batches prepared ahead of the train step on a background thread (0 = none).
    stream: the input stream the network sees: joint, bone, joint_motion or bone_motion.
    validity_channel: append the stream's validity mask (1 observed, 0 missing) as a last channel.
    """

    path: str
    split: str = "subjects"
    train_subset: str = "train"
    val_subset: str = "val"
    batch_size: int = 64
    val_batch_size: int = 64
    drop_last: bool = True
    prefetch: int = 2
    stream: Literal["joint", "bone", "joint_motion", "bone_motion"] = "joint"
    validity_channel: bool = False

    def __post_init__(self) -> None:
        if self.stream not in INPUT_STREAMS:
            raise ValueError(f"stream must be one of {', '.join(INPUT_STREAMS)}, got {self.stream!r}")
        if self.batch_size < 1 or self.val_batch_size < 1:
            raise ValueError(f"batch sizes must be >= 1, got batch_size={self.batch_size}, "
                             f"val_batch_size={self.val_batch_size}")
        if self.prefetch < 0:
            raise ValueError(f"prefetch must be >= 0, got {self.prefetch}")


@dataclass(frozen=True)
class ArraySubset:
    """One subset of a split, dense and ready for the model.

    x: (N, M, T, V, C) float32, absent persons zeroed. labels: (N,) int32. sample_ids: (N,) str.
    mask: (N, M, T, V) bool, where the stream is observed (False for absent persons and, in a
    partial dataset, for missing joints); None when not kept.
    """

    name: str
    x: np.ndarray
    labels: np.ndarray
    sample_ids: np.ndarray
    mask: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.labels.shape[0])


@dataclass(frozen=True)
class Batch:
    """x: (B, M, T, V, C) float32; labels: (B,) int32; valid: (B,) bool (False on eval padding)."""

    x: object
    labels: object
    valid: object


def _check_frame_counts(dataset: Dataset, indices: np.ndarray) -> int:
    counts = dataset.num_frames[indices]
    if len(counts) == 0:
        raise DataError(f"{dataset.path}: no samples selected")
    if np.any(counts != counts[0]):
        first = int(np.flatnonzero(counts != counts[0])[0])
        raise DataError(
            f"{dataset.path}: samples have different frame counts ('{dataset.sample_ids[indices[0]]}' has "
            f"{counts[0]}, '{dataset.sample_ids[indices[first]]}' has {counts[first]}); training needs one T "
            f"for every sample: {BUILD_HINT}"
        )
    return int(counts[0])


def _dense_joints(dataset: Dataset, indices: np.ndarray, frames: int) -> tuple[np.ndarray, np.ndarray]:
    """Rows of ``indices`` as (N, T, M, V, C) joints and (N, T, M, V) mask, read in one pass."""
    starts = dataset.offsets[indices]
    rows = (starts[:, None] + np.arange(frames)[None, :]).reshape(-1)
    # h5py fancy indexing wants increasing rows; read the covering block once and gather in memory.
    low, high = int(rows.min()), int(rows.max()) + 1
    block, block_mask = dataset.rows(low, high)
    joints, mask = block[rows - low], block_mask[rows - low]
    persons, joints_per_person, channels = joints.shape[1:]
    return (
        joints.reshape(len(indices), frames, persons, joints_per_person, channels),
        mask.reshape(len(indices), frames, persons, joints_per_person),
    )


def _zero_absent_persons(path: Path, sample_ids: np.ndarray, joints: np.ndarray, mask: np.ndarray,
                         *, partial: bool = False) -> np.ndarray:
    """joints: (N, T, M, V, 3) -> same, absent persons zeroed; any other gap is a DataError, unless
    ``partial`` (a partial dataset), where every missing joint is zeroed."""
    finite = np.isfinite(joints).all(axis=-1)
    present = mask & finite
    absent_person = ~present.any(axis=(1, 3))  # (N, M)
    if absent_person[:, 0].any():
        sample = sample_ids[int(np.flatnonzero(absent_person[:, 0])[0])]
        raise DataError(f"{path}: sample '{sample}': person 0 has no observed joint in any frame")
    gaps = ~present & ~absent_person[:, None, :, None]
    if partial:
        return np.where(present[..., None], joints, np.float32(0.0)).astype(np.float32)
    if gaps.any():
        n, t, m, v = (int(i) for i in np.argwhere(gaps)[0])
        what = "NaN coordinates" if not finite[n, t, m, v] else "mask False"
        raise DataError(
            f"{path}: sample '{sample_ids[n]}' frame {t} person {m} joint {v}: {what}; a group dataset "
            f"must have complete joints (only a wholly absent person may be NaN): {BUILD_HINT}"
        )
    return np.where(absent_person[:, None, :, None, None], np.float32(0.0), joints).astype(np.float32)


def is_partial(info: DatasetInfo) -> bool:
    """Whether the dataset was built keeping incomplete frames (``preprocess.partial``)."""
    return bool((info.preprocess or {}).get("partial", False))


def with_validity(x: np.ndarray, observed: np.ndarray) -> np.ndarray:
    """x: (..., C), observed: (...) bool -> (..., C + 1), the mask as a last 0/1 channel."""
    return np.concatenate([x, observed[..., None].astype(x.dtype)], axis=-1)


def load_subset(dataset: Dataset, split: str, subset: str, stream: str = "joint", *,
                validity_channel: bool = False) -> ArraySubset:
    """The samples that ``split`` assigns to ``subset``, as dense model input in ``stream``
    (with the validity mask as a last channel when ``validity_channel``)."""
    if stream not in INPUT_STREAMS:
        raise DataError(f"{dataset.path}: unknown input stream '{stream}'; streams are: {', '.join(INPUT_STREAMS)}")
    if stream != "joint" and dataset.info.channels == "xy_score":
        # Bones and motions difference every channel; a difference of detector scores is no score.
        raise DataError(f"{dataset.path}: stream '{stream}' of channels 'xy_score' would difference the detector "
                        "scores; use the joint stream, or a dataset built with channels xy")
    indices = dataset.split_indices(split, subset)
    if len(indices) == 0:
        values = sorted(set(dataset.splits[split].tolist()) - {""})
        raise DataError(
            f"{dataset.path}: split '{split}' assigns no sample to '{subset}'; its subsets are: "
            f"{', '.join(values) or 'none'}"
        )
    frames = _check_frame_counts(dataset, indices)
    labels = dataset.labels[indices]
    bad = (labels < 0) | (labels >= len(dataset.info.class_names))
    if bad.any():
        first = int(np.flatnonzero(bad)[0])
        raise DataError(
            f"{dataset.path}: sample '{dataset.sample_ids[indices[first]]}' has label {labels[first]}; "
            f"expected 0..{len(dataset.info.class_names) - 1}"
        )
    sample_ids = dataset.sample_ids[indices]
    joints, mask = _dense_joints(dataset, indices, frames)
    joints = _zero_absent_persons(dataset.path, sample_ids, joints, mask, partial=is_partial(dataset.info))
    x = np.ascontiguousarray(joints.transpose(0, 2, 1, 3, 4))  # (N, T, M, V, C) -> (N, M, T, V, C)
    observed = mask.transpose(0, 2, 1, 3)
    if stream != "joint":
        # Absent persons (and a partial dataset's missing joints) are unobserved: zero in every stream.
        x, observed = input_stream(x, get_layout(dataset.info.layout), stream, observed, fill=0.0)
    if validity_channel:
        x = with_validity(x, observed)
    return ArraySubset(name=subset, x=x, labels=labels.astype(np.int32), sample_ids=sample_ids, mask=observed)


def load_training_data(config: DataConfig) -> tuple[DatasetInfo, ArraySubset, ArraySubset]:
    """(info, train, val) for ``config``; every problem with the file is raised here, before training."""
    with open_dataset(config.path) as dataset:
        train = load_subset(dataset, config.split, config.train_subset, config.stream,
                            validity_channel=config.validity_channel)
        val = load_subset(dataset, config.split, config.val_subset, config.stream,
                          validity_channel=config.validity_channel)
        info = dataset.info
    if train.x.shape[2] != val.x.shape[2]:
        raise DataError(f"{config.path}: train T={train.x.shape[2]} but val T={val.x.shape[2]}: {BUILD_HINT}")
    if config.drop_last and len(train) < config.batch_size:
        raise DataError(
            f"{config.path}: split '{config.split}' has {len(train)} '{config.train_subset}' samples, fewer "
            f"than batch_size {config.batch_size}; with drop_last there would be no training batch"
        )
    return info, train, val


def epoch_order(num_samples: int, seed: int, epoch: int) -> np.ndarray:
    """The shuffled sample order of ``epoch``: a function of (seed, epoch) only, so resuming repeats it."""
    return np.random.default_rng(np.random.SeedSequence([seed, epoch])).permutation(num_samples)


def train_batch_indices(num_samples: int, batch_size: int, *, seed: int, epoch: int, drop_last: bool) -> list[np.ndarray]:
    order = epoch_order(num_samples, seed, epoch)
    stop = num_samples - num_samples % batch_size if drop_last else num_samples
    return [order[start:start + batch_size] for start in range(0, stop, batch_size)]


def num_train_batches(num_samples: int, batch_size: int, drop_last: bool) -> int:
    return num_samples // batch_size if drop_last else -(-num_samples // batch_size)


def eval_batch_indices(num_samples: int, batch_size: int) -> list[np.ndarray]:
    return [np.arange(start, min(start + batch_size, num_samples)) for start in range(0, num_samples, batch_size)]


def gather(subset: ArraySubset, indices: np.ndarray, batch_size: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Host batch for ``indices``, zero-padded to ``batch_size`` rows: (x, labels, valid)."""
    count = len(indices)
    x = subset.x[indices]
    labels = subset.labels[indices]
    valid = np.ones(count, dtype=bool)
    if count < batch_size:
        pad = batch_size - count
        x = np.concatenate([x, np.zeros((pad,) + x.shape[1:], x.dtype)])
        labels = np.concatenate([labels, np.zeros(pad, labels.dtype)])
        valid = np.concatenate([valid, np.zeros(pad, bool)])
    return x, labels, valid


Placer = Callable[[np.ndarray, np.ndarray, np.ndarray], Batch]


def default_placer(x: np.ndarray, labels: np.ndarray, valid: np.ndarray) -> Batch:
    import jax

    return Batch(*jax.device_put((x, labels, valid)))


def iterate(
    subset: ArraySubset,
    index_batches: Sequence[np.ndarray],
    batch_size: int,
    *,
    prefetch: int = 2,
    place: Placer = default_placer,
    pad: bool = True,
) -> Iterator[Batch]:
    """Device batches for ``index_batches``, prepared ``prefetch`` ahead on a background thread.

    pad: zero-pad short batches to ``batch_size`` (evaluation); training passes False so that a short
    final batch (drop_last off) stays short, as in the reference, instead of feeding zeros to BN.

    The thread does the host gather and the host-to-device copy, so the train step (which releases
    the GIL while XLA runs) never waits for them. Closing the generator early stops the thread.
    """
    def prepare(indices: np.ndarray) -> Batch:
        return place(*gather(subset, indices, batch_size if pad else len(indices)))

    if prefetch == 0:
        for indices in index_batches:
            yield prepare(indices)
        return
    ready: queue.Queue = queue.Queue(maxsize=prefetch)
    stop = threading.Event()
    done = object()

    def produce() -> None:
        try:
            for indices in index_batches:
                item = prepare(indices)
                while not stop.is_set():
                    try:
                        ready.put(item, timeout=0.1)
                        break
                    except queue.Full:
                        continue
                if stop.is_set():
                    return
            ready.put(done)
        except BaseException as error:  # noqa: BLE001 - handed to the consumer, which re-raises it
            ready.put(error)

    worker = threading.Thread(target=produce, name="jaxshift-prefetch", daemon=True)
    worker.start()
    try:
        while True:
            item = ready.get()
            if item is done:
                return
            if isinstance(item, BaseException):
                raise item
            yield item
    finally:
        stop.set()
        while worker.is_alive():
            try:
                ready.get(timeout=0.05)
            except queue.Empty:
                pass
        worker.join()
