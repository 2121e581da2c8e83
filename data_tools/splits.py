"""Train / validation / test splits as pure functions of per-sample metadata arrays.

Every function takes (N,) integer arrays (``subject``, ``camera``, ``setup`` as stored in a
jaxshift dataset) and returns an (N,) str array of "train", "val", "test" or "" (the sample is not
used by that split). :func:`jaxshift.dataset.write_dataset` stores them as ``splits/<name>``.

:func:`single_person_classes` is different: the 50-class subset removes classes (and renumbers
labels), so the build applies it as a sample filter, not as a split.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Literal

import numpy as np

# Official lists, as in the original Shift-GCN data_gen/ntu_gendata.py and ntu120_gendata.py.
NTU60_XSUB_TRAIN: tuple[int, ...] = (1, 2, 4, 5, 8, 9, 13, 14, 15, 16, 17, 18, 19, 25, 27, 28, 31, 34, 35, 38)
NTU120_XSUB_TRAIN: tuple[int, ...] = NTU60_XSUB_TRAIN + (
    45, 46, 47, 49, 50, 52, 53, 54, 55, 56, 57, 58, 59, 70, 74, 78, 80, 81, 82, 83, 84, 85, 86, 89, 91,
    92, 93, 94, 95, 97, 98, 100, 103,
)
NTU_XVIEW_TRAIN_CAMERAS: tuple[int, ...] = (2, 3)
# The official training-subject lists, selectable by name in a build config (train_subjects: ntu120).
NAMED_TRAIN_SUBJECTS: dict[str, tuple[int, ...]] = {"ntu60": NTU60_XSUB_TRAIN, "ntu120": NTU120_XSUB_TRAIN}
# NTU-60's mutual (two-person) actions; removing them leaves the thesis's 50 classes.
NTU60_MUTUAL_ACTIONS: tuple[str, ...] = tuple(f"A{action:03d}" for action in range(51, 61))

Subset = Literal["train", "val", "test"]


def _ints(values: np.ndarray | list[int], name: str) -> np.ndarray:
    array = np.asarray(values)
    if array.ndim != 1 or not np.issubdtype(array.dtype, np.integer):
        raise ValueError(f"split metadata '{name}' must be a 1-D integer array, got {array.dtype} {array.shape}")
    return array


def _assign(train: np.ndarray, held_out: np.ndarray, held_out_name: str) -> np.ndarray:
    result = np.full(train.shape, "", dtype=object)
    result[held_out] = held_out_name
    result[train] = "train"
    return result.astype(str)


def cross_subject(
    subject: np.ndarray, train_subjects: tuple[int, ...] = NTU60_XSUB_TRAIN, *, held_out: Subset = "test"
) -> np.ndarray:
    """Subjects in ``train_subjects`` train, every other sample is ``held_out``."""
    subject = _ints(subject, "subject")
    train = np.isin(subject, train_subjects)
    return _assign(train, ~train, held_out)


def cross_view(
    camera: np.ndarray, train_cameras: tuple[int, ...] = NTU_XVIEW_TRAIN_CAMERAS, *, held_out: Subset = "test"
) -> np.ndarray:
    """Cameras (views) in ``train_cameras`` train, the others are ``held_out``."""
    camera = _ints(camera, "camera")
    train = np.isin(camera, train_cameras)
    return _assign(train, ~train, held_out)


def cross_setup(setup: np.ndarray, *, held_out: Subset = "test") -> np.ndarray:
    """NTU-120 cross-setup: even setup ids train, odd ones are ``held_out``."""
    setup = _ints(setup, "setup")
    train = setup % 2 == 0
    return _assign(train, ~train, held_out)


def merged_view_subject(
    subject: np.ndarray,
    camera: np.ndarray,
    *,
    test_camera: int = 1,
    train_subjects: tuple[int, ...] = NTU60_XSUB_TRAIN,
    held_out: Subset = "test",
) -> np.ndarray:
    """The thesis's merged pre-training split (Section 6.5): train = every camera but
    ``test_camera``, plus ``test_camera`` for the cross-subject training subjects; held out = the
    rest of ``test_camera``. ``test_camera=1`` is the thesis split, ``test_camera=2`` its left-hand
    variant (train = cameras 1 and 3 plus camera 2 of the training subjects)."""
    subject = _ints(subject, "subject")
    camera = _ints(camera, "camera")
    if subject.shape != camera.shape:
        raise ValueError(f"subject {subject.shape} and camera {camera.shape} must have the same length")
    train = (camera != test_camera) | np.isin(subject, train_subjects)
    return _assign(train, ~train, held_out)


def leave_subjects_out(
    subject: np.ndarray, train_subjects: tuple[int, ...] = (1, 2, 3, 4, 5), val_subjects: tuple[int, ...] = (6,)
) -> np.ndarray:
    """Small collaborative sets (thesis 6.2): ``train_subjects`` train, ``val_subjects`` validate,
    any other subject is unused ("")."""
    subject = _ints(subject, "subject")
    overlap = set(train_subjects) & set(val_subjects)
    if overlap:
        raise ValueError(f"subjects {sorted(overlap)} are both train and val subjects")
    return _assign(np.isin(subject, train_subjects), np.isin(subject, val_subjects), "val")


def hold_out_validation(split: np.ndarray, fraction: float, seed: int) -> np.ndarray:
    """``split`` with ``round(fraction * #train)`` of its "train" samples, drawn with ``seed``,
    turned into "val": a held-out part of the training set for model selection and fusion weights,
    so that nothing is tuned on the test samples. The draw depends on the order of the samples,
    which the build keeps fixed for a given source."""
    split = np.asarray(split, dtype=str).copy()
    if not 0.0 <= fraction < 1.0:
        raise ValueError(f"val_fraction must be in [0, 1), got {fraction}")
    if fraction and np.any(split == "val"):
        raise ValueError("the split already has 'val' samples; a held-out validation part would mix with them")
    train = np.flatnonzero(split == "train")
    count = int(round(fraction * len(train)))
    chosen = np.random.default_rng(np.random.SeedSequence(seed)).choice(train, size=count, replace=False)
    split[chosen] = "val"
    return split


def single_person_classes(
    class_names: tuple[str, ...] | list[str], excluded: tuple[str, ...] = NTU60_MUTUAL_ACTIONS
) -> tuple[int, ...]:
    """Labels kept once the ``excluded`` classes are removed, in label order.

    An entry equal to a class name excludes that class; otherwise ``Annn`` names NTU action nnn,
    i.e. label nnn - 1 (the NTU convention label = action id - 1). An entry that matches nothing
    is an error, so a typo cannot silently keep a class.
    """
    names = list(class_names)
    removed: set[int] = set()
    for entry in excluded:
        if entry in names:
            removed.add(names.index(entry))
            continue
        match = re.fullmatch(r"A(\d{1,3})", entry)
        if match is None or not 1 <= int(match.group(1)) <= len(names):
            raise ValueError(
                f"excluded class '{entry}' is neither a class name nor an action id A001..A{len(names):03d} "
                f"of this dataset ({len(names)} classes)"
            )
        removed.add(int(match.group(1)) - 1)
    return tuple(label for label in range(len(names)) if label not in removed)


@dataclass(frozen=True)
class SplitConfig:
    """One named split of a build config.

    kind: cross_subject (``train_subjects``, default NTU-60's), cross_view (``train_cameras``),
        cross_setup (even setups), merged (thesis: ``test_camera`` 1; its left-hand variant: 2),
        leave_subjects_out (``train_subjects`` default 1-5, ``val_subjects`` default 6).
    train_subjects: a list of subject ids, or an official list by name (``ntu60``, ``ntu120``).
    held_out: the name of the non-training part for the cross_* and merged kinds.
    val_fraction: that fraction of the training samples (drawn with ``val_seed``) becomes "val"
        (:func:`hold_out_validation`); 0 = none.
    """

    kind: Literal["cross_subject", "cross_view", "cross_setup", "merged", "leave_subjects_out"]
    train_subjects: tuple[int, ...] | Literal["ntu60", "ntu120"] | None = None
    val_subjects: tuple[int, ...] = (6,)
    train_cameras: tuple[int, ...] = NTU_XVIEW_TRAIN_CAMERAS
    test_camera: int = 1
    held_out: Subset = "test"
    val_fraction: float = 0.0
    val_seed: int = 0

    def __post_init__(self) -> None:
        if isinstance(self.train_subjects, str) and self.train_subjects not in NAMED_TRAIN_SUBJECTS:
            raise ValueError(f"train_subjects '{self.train_subjects}' is not a known list: {', '.join(NAMED_TRAIN_SUBJECTS)}")
        if not 0.0 <= self.val_fraction < 1.0:
            raise ValueError(f"val_fraction must be in [0, 1), got {self.val_fraction}")
        if self.val_fraction and self.kind == "leave_subjects_out":
            raise ValueError("val_fraction: leave_subjects_out already has validation subjects (val_subjects)")
        if self.val_fraction and self.held_out == "val":
            raise ValueError("val_fraction with held_out 'val': name the held-out part 'test'")

    def subjects(self) -> tuple[int, ...] | None:
        """``train_subjects`` as ids (a named list resolved)."""
        if isinstance(self.train_subjects, str):
            return NAMED_TRAIN_SUBJECTS[self.train_subjects]
        return self.train_subjects


def apply_split(config: SplitConfig, meta: dict[str, np.ndarray]) -> np.ndarray:
    """The split ``config`` describes, computed from the per-sample ``meta`` arrays."""
    split = _base_split(config, meta)
    return hold_out_validation(split, config.val_fraction, config.val_seed) if config.val_fraction else split


def _base_split(config: SplitConfig, meta: dict[str, np.ndarray]) -> np.ndarray:
    subjects = config.subjects()
    if config.kind == "cross_subject":
        return cross_subject(meta["subject"], subjects or NTU60_XSUB_TRAIN, held_out=config.held_out)
    if config.kind == "cross_view":
        return cross_view(meta["camera"], config.train_cameras, held_out=config.held_out)
    if config.kind == "cross_setup":
        return cross_setup(meta["setup"], held_out=config.held_out)
    if config.kind == "merged":
        return merged_view_subject(
            meta["subject"],
            meta["camera"],
            test_camera=config.test_camera,
            train_subjects=subjects or NTU60_XSUB_TRAIN,
            held_out=config.held_out,
        )
    if config.kind == "leave_subjects_out":
        return leave_subjects_out(meta["subject"], subjects or (1, 2, 3, 4, 5), config.val_subjects)
    raise ValueError(f"unknown split kind {config.kind!r}")


def summarize(split: np.ndarray) -> dict[str, int]:
    """Counts per subset, e.g. {"train": 449, "val": 90}; unused samples under ""."""
    values, counts = np.unique(np.asarray(split, dtype=str), return_counts=True)
    return {str(value): int(count) for value, count in zip(values, counts)}
