"""The one HDF5 schema every jaxshift dataset uses, its in-memory sequence, writer and lazy reader.

Schema ``jaxshift-skeleton/1`` (one file per dataset):

File attributes
    ``schema``       "jaxshift-skeleton/1"
    ``layout``       joint layout name (``jaxshift.skeleton.LAYOUTS``)
    ``num_persons``  M, the person axis of every sample
    ``class_names``  JSON list of class names; ``label`` indexes it
    ``source``       free text: where the data came from (reader, path, generator and seed)
    ``channels``     what the last axis C of ``joints`` holds (``CHANNELS``): "xyz" (3D, metres; the
                     default, and what a file without the attribute holds), "xy" (2D image coordinates)
                     or "xy_score" (2D plus the detector's confidence as the third channel). One file
                     holds one kind: the writer refuses to mix them.
    ``preprocess``   optional JSON: the ``PreprocessConfig`` fields a data_tools.build group dataset
                     was made with (what live recognition applies to its windows)

Ragged per-frame datasets, all samples concatenated along the first axis
    ``joints``       (sum T, M, V, C) float32 (C = 3 for xyz / xy_score, 2 for xy); NaN where missing
    ``mask``         (sum T, M, V) bool, True where the joint was observed
    ``filled``       optional (sum T, M, V) bool, True where gap filling inferred the value; a file
                     without it (written before gap filling, or with nothing filled) reads as all False
    ``frame_time``   (sum T,) float64, the frame's timestamp in seconds, or its index when unknown
    ``offsets``      (N + 1,) int64; sample i owns rows offsets[i]:offsets[i+1]

Per-sample datasets, shape (N,)
    ``sample_id``    str, unique within the file; the key every evaluation and fusion aligns on
    ``label``        int64, index into ``class_names``
    ``subject``, ``camera``, ``setup``, ``replication``   int64, -1 when unknown
    ``source_file``  str, the file the sample was read from ("" for generated data)

Named splits, group ``splits/``
    ``splits/<name>``  (N,) str per sample, e.g. "train" / "val" / "test" / "" (unused by that split)

A missing joint is never a coordinate at the origin: it is NaN with ``mask`` False. A finite value
beyond float32's range is an error (``CoordinateOverflow``), never "missing".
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
# channels name -> the meaning of each entry of the last axis of ``joints``.
CHANNELS: dict[str, tuple[str, ...]] = {"xyz": ("x", "y", "z"), "xy": ("x", "y"), "xy_score": ("x", "y", "score")}
FLOAT32_MAX = float(np.finfo(np.float32).max)
BEYOND_FLOAT32 = f"beyond float32 (largest {FLOAT32_MAX:.6g}), the precision the dataset stores; expected a real coordinate"
_STR = h5py.string_dtype(encoding="utf-8")


class DatasetError(ValueError):
    """A dataset file or sequence that does not follow the schema; the message names the file and sample."""


class CoordinateOverflow(DatasetError):
    """An observed coordinate that is finite but becomes infinite as float32 (it would otherwise pass for
    "missing"); frame, person, joint, channel index it in the (T, M, V, C) input."""

    def __init__(self, sample_id: str, frame: int, person: int, joint: int, channel: str, value: float) -> None:
        self.sample_id, self.frame, self.person, self.joint = sample_id, frame, person, joint
        self.channel, self.value = channel, value
        super().__init__(f"sample '{sample_id}': frame {frame} (0-based), person {person}, joint {joint}: "
                         f"{channel} = {value:.6g} is {BEYOND_FLOAT32}")

    def __reduce__(self) -> tuple[type, tuple[Any, ...]]:
        return (type(self), (self.sample_id, self.frame, self.person, self.joint, self.channel, self.value))


def overflows_float32(values: np.ndarray) -> np.ndarray:
    """Which of ``values`` (any shape) are finite but become infinite as float32."""
    values = np.asarray(values, dtype=np.float64)
    with np.errstate(over="ignore"):
        return np.isfinite(values) & ~np.isfinite(values.astype(np.float32))


def check_channels(channels: str, where: str) -> tuple[str, ...]:
    """The channel names of ``channels``; an unknown name is a DatasetError naming ``where``."""
    if channels not in CHANNELS:
        raise DatasetError(f"{where}: channels is {channels!r}; expected one of {', '.join(CHANNELS)}")
    return CHANNELS[channels]


@dataclass(frozen=True)
class Sequence:
    """One recorded sample.

    joints: (T, M, V, C) float32, NaN where ``mask`` is False; C and its meaning from ``channels``.
    mask: (T, M, V) bool, True where observed.
    frame_time: (T,) float64 seconds (or frame indices when the source gives no time).
    channels: a name of ``CHANNELS`` ("xyz", "xy" or "xy_score").
    filled: (T, M, V) bool, True where a value was inferred by gap filling (``jaxshift.gaps``), not
        measured; None when nothing was filled.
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
    channels: str = "xyz"
    filled: np.ndarray | None = None

    def __post_init__(self) -> None:
        where = f"sample '{self.sample_id}'"
        width = len(check_channels(self.channels, where))
        if self.joints.ndim != 4 or self.joints.shape[-1] != width:
            raise DatasetError(f"{where}: joints must be (T, M, V, {width}) for channels '{self.channels}', "
                               f"got {self.joints.shape}")
        if self.mask.shape != self.joints.shape[:3]:
            raise DatasetError(f"{where}: mask must be {self.joints.shape[:3]}, got {self.mask.shape}")
        if self.frame_time.shape != (self.joints.shape[0],):
            raise DatasetError(f"{where}: frame_time must be ({self.joints.shape[0]},), got {self.frame_time.shape}")
        if self.filled is not None and self.filled.shape != self.mask.shape:
            raise DatasetError(f"{where}: filled must be {self.mask.shape} like mask, got {self.filled.shape}")

    @property
    def num_frames(self) -> int:
        return int(self.joints.shape[0])

    @property
    def filled_mask(self) -> np.ndarray:
        """(T, M, V) bool ``filled``, all False when nothing was filled (``filled`` None)."""
        return np.zeros(self.mask.shape, bool) if self.filled is None else self.filled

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
    wherever the mask is False, so that a missing joint can never pass for a real coordinate.

    joints: (T, M, V, C), any float dtype; NaN (or mask False) means missing. An observed value that is
    finite but beyond float32 is a ``CoordinateOverflow`` naming sample, frame, person and joint: it
    would otherwise become infinite, i.e. "missing", without anyone being told.
    meta: label, subject, camera, setup, replication, source_file, channels (default "xyz").
    """
    values = np.asarray(joints)
    if values.dtype != np.float32:
        overflow = overflows_float32(values)
        if mask is not None and overflow.ndim == 4:
            overflow &= np.asarray(mask, dtype=bool)[..., None]
        if overflow.any():
            frame, person, joint, channel = (int(i) for i in np.argwhere(overflow)[0])
            names = CHANNELS.get(str(meta.get("channels", "xyz")), ())
            name = names[channel] if channel < len(names) else f"channel {channel}"
            raise CoordinateOverflow(sample_id, frame, person, joint, name, float(values[frame, person, joint, channel]))
    with np.errstate(over="ignore"):  # what overflows here is masked out, so it becomes NaN below
        joints = values.astype(np.float32)
    finite = np.all(np.isfinite(joints), axis=-1)
    mask = finite if mask is None else np.asarray(mask, dtype=bool) & finite
    joints = np.where(mask[..., None], joints, np.float32(np.nan)).astype(np.float32)
    if frame_time is None:
        frame_time = np.arange(joints.shape[0], dtype=np.float64)
    return Sequence(sample_id, joints, mask, np.asarray(frame_time, dtype=np.float64), **meta)


@dataclass(frozen=True)
class DatasetInfo:
    """preprocess: the ``jaxshift.preprocess.PreprocessConfig`` fields the samples were made with
    (attribute ``preprocess``, JSON; written by data_tools.build), None for raw or older files.
    channels: what every sample's last axis holds (``CHANNELS``)."""

    layout: str
    num_persons: int
    class_names: tuple[str, ...]
    source: str = ""
    preprocess: dict[str, Any] | None = None
    channels: str = "xyz"

    @property
    def num_channels(self) -> int:
        """C, the length of the last axis of ``joints``."""
        return len(CHANNELS[self.channels])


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
    check_channels(info.channels, str(path))
    sequences = list(sequences)
    ids = [sequence.sample_id for sequence in sequences]
    if len(set(ids)) != len(ids):
        duplicates = sorted({sample_id for sample_id in ids if ids.count(sample_id) > 1})
        raise DatasetError(f"{path}: duplicate sample ids {duplicates[:5]}")
    for sequence in sequences:
        if sequence.channels != info.channels:
            raise DatasetError(
                f"{path}: sample '{sequence.sample_id}' holds channels '{sequence.channels}' but the dataset "
                f"holds '{info.channels}'; one file holds one kind (build 2D and 3D into separate files)"
            )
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
        handle.attrs["channels"] = info.channels
        if info.preprocess is not None:
            handle.attrs["preprocess"] = json.dumps(info.preprocess)
        empty = np.zeros((0,) + shape_tail + (info.num_channels,), np.float32)

        def put(where: h5py.Group, name: str, data: object, dtype: object = None) -> None:
            # No modification times in the object headers: the same data gives the same bytes.
            where.create_dataset(name, data=data, dtype=dtype, track_times=False)

        put(handle, "joints", np.concatenate([s.joints for s in sequences]) if sequences else empty)
        put(handle, "mask", np.concatenate([s.mask for s in sequences]) if sequences else empty[..., 0].astype(bool))
        put(handle, "frame_time", np.concatenate([s.frame_time for s in sequences]) if sequences else np.zeros(0))
        put(handle, "offsets", offsets)
        if any(s.filled is not None for s in sequences):
            put(handle, "filled", np.concatenate([np.zeros(s.mask.shape, bool) if s.filled is None else s.filled.astype(bool)
                                                  for s in sequences]))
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

    def rows(self, start: int, stop: int) -> tuple[np.ndarray, np.ndarray]:
        """The concatenated frame rows ``start:stop`` of every sample: joints (R, M, V, C), mask (R, M, V)."""
        handle = self._file()
        return handle["joints"][start:stop], handle["mask"][start:stop]

    def sequence(self, index: int) -> Sequence:
        """Sample ``index`` as a Sequence (reads only its rows)."""
        start, stop = int(self.offsets[index]), int(self.offsets[index + 1])
        joints, mask = self.rows(start, stop)
        handle = self._file()
        return Sequence(
            sample_id=str(self.sample_ids[index]),
            joints=joints,
            mask=mask,
            frame_time=self._file()["frame_time"][start:stop],
            label=int(self.labels[index]),
            **{name: int(self.meta[name][index]) for name in META_FIELDS},
            source_file=str(self.meta["source_file"][index]),
            channels=self.info.channels,
            # Files written before gap filling (or without any filled value) hold no ``filled``: None.
            filled=handle["filled"][start:stop] if "filled" in handle else None,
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
        channels=str(handle.attrs.get("channels", "xyz")),
    )
    get_layout(info.layout)
    try:
        width = len(check_channels(info.channels, str(path)))
    except DatasetError:
        handle.close()
        raise
    if handle["joints"].ndim != 4 or handle["joints"].shape[-1] != width:
        shape = handle["joints"].shape
        handle.close()
        raise DatasetError(f"{path}: joints have shape {shape}; channels '{info.channels}' needs C={width}")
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
