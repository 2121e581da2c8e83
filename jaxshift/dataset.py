"""The one HDF5 schema every jaxshift dataset uses, its in-memory sequence, writer and lazy reader.

Schema ``jaxshift-skeleton/1`` (one file per dataset):

File attributes
    ``schema``       "jaxshift-skeleton/1"
    ``layout``       joint layout name (``jaxshift.skeleton.LAYOUTS``)
    ``num_persons``  M, the person axis of every sample
    ``class_names``  JSON list of class names; ``label`` indexes it
    ``source``       free text: where the data came from (reader, path, generator and seed)

Ragged per-frame datasets, all samples concatenated along the first axis
    ``joints``       (sum T, M, V, 3) float32, metres; NaN where the joint is missing
    ``mask``         (sum T, M, V) bool, True where the joint was observed
    ``frame_time``   (sum T,) float64, the frame's timestamp in seconds, or its index when unknown
    ``offsets``      (N + 1,) int64; sample i owns rows offsets[i]:offsets[i+1]

Per-sample datasets, shape (N,)
    ``sample_id``    str, unique within the file; the key every evaluation and fusion aligns on
    ``label``        int64, index into ``class_names``
    ``subject``, ``camera``, ``setup``, ``replication``   int64, -1 when unknown
    ``source_file``  str, the file the sample was read from ("" for generated data)

Named splits, group ``splits/``
    ``splits/<name>``  (N,) str per sample, e.g. "train" / "val" / "test" / "" (unused by that split)

A missing joint is never a coordinate at the origin: it is NaN with ``mask`` False.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Iterator

import h5py
import numpy as np

from jaxshift.files import atomic_write
from jaxshift.skeleton import get_layout

SCHEMA = "jaxshift-skeleton/1"
META_FIELDS: tuple[str, ...] = ("subject", "camera", "setup", "replication")
_STR = h5py.string_dtype(encoding="utf-8")


class DatasetError(ValueError):
    """A dataset file or sequence that does not follow the schema; the message names the file and sample."""


@dataclass(frozen=True)
class Sequence:
    """One recorded sample.

    joints: (T, M, V, 3) float32, NaN where ``mask`` is False.
    mask: (T, M, V) bool, True where observed.
    frame_time: (T,) float64 seconds (or frame indices when the source gives no time).
    """

    sample_id: str
    joints: np.ndarray
    mask: np.ndarray
    frame_time: np.ndarray
    label: int = -1
    subject: int = -1
    camera: int = -1
    setup: int = -1
    replication: int = -1
    source_file: str = ""

    def __post_init__(self) -> None:
        where = f"sample '{self.sample_id}'"
        if self.joints.ndim != 4 or self.joints.shape[-1] != 3:
            raise DatasetError(f"{where}: joints must be (T, M, V, 3), got {self.joints.shape}")
        if self.mask.shape != self.joints.shape[:3]:
            raise DatasetError(f"{where}: mask must be {self.joints.shape[:3]}, got {self.mask.shape}")
        if self.frame_time.shape != (self.joints.shape[0],):
            raise DatasetError(f"{where}: frame_time must be ({self.joints.shape[0]},), got {self.frame_time.shape}")

    @property
    def num_frames(self) -> int:
        return int(self.joints.shape[0])

    @property
    def meta(self) -> dict[str, int | str]:
        return {name: getattr(self, name) for name in META_FIELDS + ("source_file",)}


def make_sequence(
    sample_id: str,
    joints: np.ndarray,
    mask: np.ndarray | None = None,
    frame_time: np.ndarray | None = None,
    **meta: int | str,
) -> Sequence:
    """Build a Sequence, deriving the mask from non-finite joints when none is given and putting NaN
    wherever the mask is False, so that a missing joint can never pass for a real coordinate."""
    joints = np.asarray(joints, dtype=np.float32)
    finite = np.all(np.isfinite(joints), axis=-1)
    mask = finite if mask is None else np.asarray(mask, dtype=bool) & finite
    joints = np.where(mask[..., None], joints, np.float32(np.nan)).astype(np.float32)
    if frame_time is None:
        frame_time = np.arange(joints.shape[0], dtype=np.float64)
    return Sequence(sample_id, joints, mask, np.asarray(frame_time, dtype=np.float64), **meta)


@dataclass(frozen=True)
class DatasetInfo:
    """preprocess: the ``jaxshift.preprocess.PreprocessConfig`` fields the samples were made with
    (attribute ``preprocess``, JSON; written by data_tools.build), None for raw or older files."""

    layout: str
    num_persons: int
    class_names: tuple[str, ...]
    source: str = ""
    preprocess: dict[str, Any] | None = None


def write_dataset(
    path: str | Path,
    sequences: Iterable[Sequence],
    info: DatasetInfo,
    splits: dict[str, list[str]] | None = None,
) -> Path:
    """Write ``sequences`` to ``path`` in the schema; atomic (temp file, then rename).

    splits: name -> one string per sequence, in the order given.
    """
    path = Path(path)
    layout = get_layout(info.layout)
    sequences = list(sequences)
    ids = [sequence.sample_id for sequence in sequences]
    if len(set(ids)) != len(ids):
        duplicates = sorted({sample_id for sample_id in ids if ids.count(sample_id) > 1})
        raise DatasetError(f"{path}: duplicate sample ids {duplicates[:5]}")
    for sequence in sequences:
        _, persons, joints, _ = sequence.joints.shape
        if persons != info.num_persons or joints != layout.num_joints:
            raise DatasetError(
                f"{path}: sample '{sequence.sample_id}' has M={persons}, V={joints}; "
                f"the dataset expects M={info.num_persons}, V={layout.num_joints} (layout '{layout.name}')"
            )
        if not -1 <= sequence.label < len(info.class_names):
            raise DatasetError(
                f"{path}: sample '{sequence.sample_id}' has label {sequence.label}; "
                f"expected 0..{len(info.class_names) - 1}"
            )
    offsets = np.zeros(len(sequences) + 1, dtype=np.int64)
    offsets[1:] = np.cumsum([sequence.num_frames for sequence in sequences])
    shape_tail = (info.num_persons, layout.num_joints)
    with atomic_write(path) as partial, h5py.File(partial, "w") as handle:
        handle.attrs["schema"] = SCHEMA
        handle.attrs["layout"] = info.layout
        handle.attrs["num_persons"] = info.num_persons
        handle.attrs["class_names"] = json.dumps(list(info.class_names))
        handle.attrs["source"] = info.source
        if info.preprocess is not None:
            handle.attrs["preprocess"] = json.dumps(info.preprocess)
        empty = np.zeros((0,) + shape_tail + (3,), np.float32)

        def put(where: h5py.Group, name: str, data: object, dtype: object = None) -> None:
            # No modification times in the object headers: the same data gives the same bytes.
            where.create_dataset(name, data=data, dtype=dtype, track_times=False)

        put(handle, "joints", np.concatenate([s.joints for s in sequences]) if sequences else empty)
        put(handle, "mask", np.concatenate([s.mask for s in sequences]) if sequences else empty[..., 0].astype(bool))
        put(handle, "frame_time", np.concatenate([s.frame_time for s in sequences]) if sequences else np.zeros(0))
        put(handle, "offsets", offsets)
        put(handle, "sample_id", ids, _STR)
        put(handle, "label", np.array([s.label for s in sequences], dtype=np.int64))
        for name in META_FIELDS:
            put(handle, name, np.array([getattr(s, name) for s in sequences], dtype=np.int64))
        put(handle, "source_file", [s.source_file for s in sequences], _STR)
        group = handle.create_group("splits")
        for name, values in (splits or {}).items():
            if len(values) != len(sequences):
                raise DatasetError(f"{path}: split '{name}' has {len(values)} entries for {len(sequences)} samples")
            put(group, name, list(values), _STR)
    return path


@dataclass
class Dataset:
    """A lazily read dataset file: per-sample metadata is in memory, joints are read on demand.

    Use as a context manager, or call ``close()``.
    """

    path: Path
    info: DatasetInfo
    sample_ids: np.ndarray
    labels: np.ndarray
    meta: dict[str, np.ndarray]
    offsets: np.ndarray
    splits: dict[str, np.ndarray] = field(default_factory=dict)
    _handle: h5py.File | None = None

    def __len__(self) -> int:
        return len(self.sample_ids)

    def __enter__(self) -> "Dataset":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self._handle is not None:
            self._handle.close()
            self._handle = None

    @property
    def num_frames(self) -> np.ndarray:
        """(N,) int64 frame count per sample."""
        return np.diff(self.offsets)

    def _file(self) -> h5py.File:
        if self._handle is None:
            self._handle = h5py.File(self.path, "r")
        return self._handle

    def sequence(self, index: int) -> Sequence:
        """Sample ``index`` as a Sequence (reads only its rows)."""
        start, stop = int(self.offsets[index]), int(self.offsets[index + 1])
        handle = self._file()
        return Sequence(
            sample_id=str(self.sample_ids[index]),
            joints=handle["joints"][start:stop],
            mask=handle["mask"][start:stop],
            frame_time=handle["frame_time"][start:stop],
            label=int(self.labels[index]),
            **{name: int(self.meta[name][index]) for name in META_FIELDS},
            source_file=str(self.meta["source_file"][index]),
        )

    def __iter__(self) -> Iterator[Sequence]:
        for index in range(len(self)):
            yield self.sequence(index)

    def split_indices(self, split: str, subset: str) -> np.ndarray:
        """Indices of the samples that split ``split`` assigns to ``subset`` (e.g. 'xsub', 'train')."""
        if split not in self.splits:
            known = ", ".join(sorted(self.splits)) or "none"
            raise DatasetError(f"{self.path}: no split '{split}'; the file has: {known}")
        indices = np.flatnonzero(self.splits[split] == subset)
        return indices


def open_dataset(path: str | Path) -> Dataset:
    """Open a dataset file and check its schema; joints stay on disk until asked for."""
    path = Path(path)
    if not path.exists():
        raise DatasetError(f"{path}: no such dataset file")
    try:
        handle = h5py.File(path, "r")
    except OSError as error:
        raise DatasetError(f"{path}: not a readable HDF5 file ({error})") from None
    schema = handle.attrs.get("schema")
    if schema != SCHEMA:
        handle.close()
        raise DatasetError(f"{path}: schema is {schema!r}, expected {SCHEMA!r}")
    missing = [name for name in ("joints", "mask", "frame_time", "offsets", "sample_id", "label") if name not in handle]
    if missing:
        handle.close()
        raise DatasetError(f"{path}: missing datasets {missing}")
    info = DatasetInfo(
        layout=str(handle.attrs["layout"]),
        num_persons=int(handle.attrs["num_persons"]),
        class_names=tuple(json.loads(handle.attrs["class_names"])),
        source=str(handle.attrs.get("source", "")),
        preprocess=json.loads(handle.attrs["preprocess"]) if "preprocess" in handle.attrs else None,
    )
    get_layout(info.layout)
    decode = np.vectorize(lambda value: value.decode() if isinstance(value, bytes) else str(value), otypes=[object])
    sample_ids = decode(handle["sample_id"][()]).astype(str) if len(handle["sample_id"]) else np.array([], str)
    meta = {name: handle[name][()] for name in META_FIELDS}
    source_file = handle["source_file"][()]
    meta["source_file"] = decode(source_file).astype(str) if len(source_file) else np.array([], str)
    splits = {
        name: (decode(values[()]).astype(str) if len(values) else np.array([], str))
        for name, values in handle.get("splits", {}).items()
    }
    return Dataset(
        path=path,
        info=info,
        sample_ids=sample_ids,
        labels=handle["label"][()],
        meta=meta,
        offsets=handle["offsets"][()],
        splits=splits,
        _handle=handle,
    )
