"""PYSKL / MMAction2 skeleton annotation pickles, read and written.

Format (what ``PoseDataset`` loads)::

    {"split": {"xsub_train": [frame_dir, ...], "xsub_val": [...], ...},
     "annotations": [{"frame_dir": str, "label": int, "total_frames": T,
                      "keypoint": (M, T, V, C) float, "keypoint_score": (M, T, V) float (optional), ...}]}

Reading: the option ``channels`` says what the keypoints are: ``xyz`` (C=3, 3D joints), ``xy`` (C=2,
2D keypoints kept as they are) or ``xy_score`` (C=2 plus ``keypoint_score`` as the third channel); by
default the pickle's own ``jaxshift.channels`` (which ``write_pyskl`` adds), else ``xyz`` for C=3, and a
C=2 pickle without it must say which (a pickle carries no depth images to lift 2D to 3D). A joint is
missing where its score is 0, its coordinates are all 0 (PYSKL's padding) or NaN; an infinite value is
an error. The layout is the option ``layout`` or, when only one
jaxshift layout has V joints, that one. Split ``NAME_train`` / ``NAME_val`` / ``NAME_test`` becomes split
NAME with that subset (``train`` alone -> split ``default``; ``train1`` -> split ``split1``); other keys are
listed in ``SourceData.skipped``. Metadata comes from the annotation's ``subject``/``camera``/``setup``/
``replication`` keys (which ``write_pyskl`` adds), else from an NTU name in ``frame_dir``, else -1.

Writing (``write_pyskl``): missing joints become 0 with keypoint_score 0, so a round trip keeps the mask;
2D datasets are written as PYSKL's 2D pickles (C=2, ``keypoint_score`` the score channel of ``xy_score``,
else 1 where observed); a ``jaxshift`` top-level key keeps layout, class names and channels (PYSKL
ignores keys it does not know).

The pickle is read with an unpickler that only builds numpy arrays and plain containers: a pickle
can run arbitrary code when loaded, and an annotation file needs none.
"""

from __future__ import annotations

import argparse
import io
import pickle
import re
from pathlib import Path
from typing import Any, Iterable, Literal

import numpy as np

from jaxshift.dataset import CHANNELS, META_FIELDS, DatasetInfo, Sequence, open_dataset
from jaxshift.files import atomic_write
from jaxshift.skeleton import LAYOUTS, get_layout

from data_tools.readers.common import (
    POSITIVE,
    ReadError,
    SourceData,
    at_least,
    collect,
    one_of,
    read_class_names,
    reader_options,
    reader_sequence,
    shown,
)
from data_tools.readers.ntu import NTU_NAME

_ALLOWED_GLOBALS = {
    ("numpy", "ndarray"),
    ("numpy", "dtype"),
    ("numpy.core.multiarray", "_reconstruct"),
    ("numpy.core.multiarray", "scalar"),
    ("numpy._core.multiarray", "_reconstruct"),
    ("numpy._core.multiarray", "scalar"),
    ("collections", "OrderedDict"),
    ("builtins", "slice"),
}
_SPLIT_KEY = re.compile(r"^(?:(?P<name>.+)_)?(?P<subset>train|val|test)(?P<number>\d*)$")


class _SafeUnpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str) -> Any:
        if (module, name) in _ALLOWED_GLOBALS:
            return super().find_class(module, name)
        raise pickle.UnpicklingError(f"refusing to load {module}.{name}: an annotation pickle holds only arrays and containers")


def load_annotation_pickle(path: str | Path) -> dict[str, Any]:
    """The ``{"split", "annotations"}`` dict of a PYSKL pickle, checked at the top level."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as error:
        raise ReadError(path, "", f"cannot read the file ({error.strerror or error})") from None
    if not raw:
        raise ReadError(path, "", "the file is empty; expected a PYSKL annotation pickle")
    try:
        document = _SafeUnpickler(io.BytesIO(raw)).load()
    except Exception as error:  # a damaged pickle can fail in many ways; all mean "not a readable pickle"
        raise ReadError(path, "", f"not a readable annotation pickle ({type(error).__name__}: {error})") from None
    if not isinstance(document, dict) or "annotations" not in document:
        raise ReadError(path, "top level", "expected a dict with 'annotations' (and 'split')")
    if not isinstance(document["annotations"], list):
        raise ReadError(path, "annotations", f"expected a list, got {type(document['annotations']).__name__}")
    split = document.get("split", {})
    if not isinstance(split, dict) or not all(isinstance(value, (list, tuple)) for value in split.values()):
        raise ReadError(path, "split", "expected a dict of split name -> list of frame_dir")
    return document


def _infer_layout(path: Path, num_joints: int) -> str:
    matches = sorted(name for name, layout in LAYOUTS.items() if layout.num_joints == num_joints)
    if len(matches) != 1:
        choice = f"one of {matches}" if matches else "a layout with that many joints"
        raise ReadError(path, "annotations", f"keypoints have V={num_joints}; pass the reader option layout ({choice})")
    return matches[0]


def _numeric(array: np.ndarray) -> bool:
    """Whether an array holds numbers (bool counts: a 0/1 score is a score)."""
    return array.dtype == bool or np.issubdtype(array.dtype, np.integer) or np.issubdtype(array.dtype, np.floating)


def _integer(value: Any) -> int | None:
    if isinstance(value, (bool, np.bool_)):
        return None
    if isinstance(value, (int, np.integer)):
        return int(value)
    return None


def pyskl_sequence(
    path: Path,
    index: int,
    annotation: Any,
    layout: str,
    num_persons: int,
    num_classes: int,
    fps: float | None,
    channels: str = "xyz",
) -> Sequence:
    """Annotation ``index`` of the pickle at ``path`` -> Sequence (T, num_persons, V, C) of ``channels``."""
    where = f"annotations[{index}]"
    if not isinstance(annotation, dict):
        raise ReadError(path, where, "expected a dict with frame_dir, label, keypoint")
    frame_dir = annotation.get("frame_dir")
    if not isinstance(frame_dir, str) or not frame_dir:
        raise ReadError(path, f"{where}.frame_dir", "expected a non-empty string")
    where = f"{where} ('{frame_dir}')"
    label = _integer(annotation.get("label"))
    if label is None or not 0 <= label < num_classes:
        raise ReadError(path, f"{where}.label", f"expected an integer in 0..{num_classes - 1}, got {shown(annotation.get('label'), 40)}")
    keypoint = annotation.get("keypoint")
    if not isinstance(keypoint, np.ndarray) or keypoint.ndim != 4:
        raise ReadError(path, f"{where}.keypoint", "expected an (M, T, V, C) array")
    persons, frames, joints, width = keypoint.shape
    expected_width = 3 if channels == "xyz" else 2
    if width != expected_width:
        if width == 2:
            hint = ("has 2D keypoints (C=2): read them with the reader option channels: xy (or xy_score, with "
                    "keypoint_score); a PYSKL pickle carries no depth images to lift them to 3D")
        else:
            hint = f"expected C={expected_width} for channels '{channels}', got C={width}"
        raise ReadError(path, f"{where}.keypoint", hint)
    expected_joints = get_layout(layout).num_joints
    if joints != expected_joints:
        raise ReadError(path, f"{where}.keypoint", f"expected V={expected_joints} (layout '{layout}'), got V={joints}")
    if frames == 0 or persons == 0:
        raise ReadError(path, f"{where}.keypoint", f"is empty (M={persons}, T={frames})")
    total = _integer(annotation.get("total_frames", frames))
    if total != frames:
        raise ReadError(path, f"{where}.total_frames", f"is {shown(annotation.get('total_frames'), 40)}; keypoint has T={frames}")
    if not np.issubdtype(keypoint.dtype, np.floating) and not np.issubdtype(keypoint.dtype, np.integer):
        raise ReadError(path, f"{where}.keypoint", f"expected numbers, got dtype {keypoint.dtype}")
    values = keypoint.astype(np.float64)
    if np.isinf(values).any():
        frame = int(np.argwhere(np.isinf(values))[0, 1])
        raise ReadError(path, f"{where} frame {frame}", "infinite coordinate; expected finite numbers (0 or NaN for missing)")
    mask = np.isfinite(values).all(axis=-1) & np.any(values != 0.0, axis=-1)
    score = annotation.get("keypoint_score")
    if score is None and channels == "xy_score":
        raise ReadError(path, f"{where}.keypoint_score", "missing; channels 'xy_score' takes the score channel from it")
    if score is not None:
        if not isinstance(score, np.ndarray) or score.shape != keypoint.shape[:3]:
            raise ReadError(path, f"{where}.keypoint_score", f"expected shape {keypoint.shape[:3]}")
        if not _numeric(score):
            raise ReadError(path, f"{where}.keypoint_score", f"expected numbers, got dtype {score.dtype}")
        score = np.nan_to_num(score.astype(np.float64), nan=0.0)
        mask &= score > 0
        if channels == "xy_score":
            values = np.concatenate([values, score[..., None]], axis=-1)
    if persons > num_persons:
        extra = mask[num_persons:].any(axis=(1, 2))
        if extra.any():
            raise ReadError(path, where, f"has {persons} persons with joints; the dataset keeps {num_persons} (option max_persons)")
        values, mask, persons = values[:num_persons], mask[:num_persons], num_persons
    padded = np.zeros((num_persons, frames, joints, len(CHANNELS[channels])))
    padded_mask = np.zeros((num_persons, frames, joints), dtype=bool)
    padded[:persons], padded_mask[:persons] = values, mask
    meta = {name: -1 for name in META_FIELDS}
    match = NTU_NAME.search(frame_dir)
    if match:
        setup, camera, subject, replication, _ = (int(group) for group in match.groups())
        meta.update(setup=setup, camera=camera, subject=subject, replication=replication)
    for name in META_FIELDS:
        if name in annotation:
            number = _integer(annotation[name])
            if number is None:
                raise ReadError(path, f"{where}.{name}", f"expected an integer, got {shown(annotation[name], 40)}")
            meta[name] = number
    frame_time = annotation.get("frame_time")
    if frame_time is not None:
        times = np.asarray(frame_time) if isinstance(frame_time, (np.ndarray, list, tuple)) else None
        if times is None or not _numeric(times) or times.dtype == bool:
            found = f"dtype {times.dtype}" if times is not None else type(frame_time).__name__
            raise ReadError(path, f"{where}.frame_time", f"expected {frames} finite times (numbers), got {found}")
        frame_time = times.astype(np.float64)
        if frame_time.shape != (frames,) or not np.isfinite(frame_time).all():
            raise ReadError(path, f"{where}.frame_time", f"expected {frames} finite times")
    else:
        frame_time = np.arange(frames, dtype=np.float64) / (fps or 1.0)
    source_file = annotation.get("source_file", str(path))
    return reader_sequence(
        frame_dir,
        padded.transpose(1, 0, 2, 3),
        padded_mask.transpose(1, 0, 2),
        path=path,
        layout=layout,
        where=where,
        frame_time=frame_time,
        label=label,
        source_file=str(source_file),
        channels=channels,
        **meta,
    )


def _convert_splits(path: Path, split: dict[str, Any]) -> tuple[dict[str, dict[str, str]], list[tuple[str, str]]]:
    splits: dict[str, dict[str, str]] = {}
    skipped = []
    for key, members in split.items():
        match = _SPLIT_KEY.match(str(key))
        if match is None:
            skipped.append((f"{path}:split/{key}", "split key is not NAME_train / NAME_val / NAME_test; not converted"))
            continue
        number = match.group("number")
        name = (match.group("name") or ("split" if number else "default")) + number
        subsets = splits.setdefault(name, {})
        for member in members:
            sample = str(member)
            if subsets.get(sample, match.group("subset")) != match.group("subset"):
                raise ReadError(path, f"split/{key}", f"'{sample}' is in both {subsets[sample]} and {match.group('subset')} of split '{name}'")
            subsets[sample] = match.group("subset")
    return splits, skipped


@reader_options(layout=one_of(sorted(LAYOUTS)), max_persons=at_least(1), fps=POSITIVE)
def read_pyskl(
    path: str | Path,
    *,
    channels: Literal["xyz", "xy", "xy_score"] | None = None,
    layout: str | None = None,
    max_persons: int | None = None,
    class_names: tuple[str, ...] | list[str] | None = None,
    label_map: str | Path | None = None,
    fps: float | None = None,
) -> SourceData:
    """A PYSKL annotation pickle as a stream of Sequences; bad annotations are failures, the rest are kept.

    max_persons: the M of the dataset (default: the largest M in the file; fewer persons are padded as missing).
    class_names / label_map: the class names (a ``jaxshift`` key written by ``write_pyskl`` also provides
    them); without any, the names are "class_0" .. "class_<max label>".
    channels: xyz, xy or xy_score (module docstring); None: the pickle's ``jaxshift.channels``, else xyz
    for C=3 keypoints (C=2 ones must be told).
    """
    path = Path(path)
    document = load_annotation_pickle(path)
    annotations = document["annotations"]
    if not annotations:
        raise ReadError(path, "annotations", "the list is empty")
    stored = document.get("jaxshift") if isinstance(document.get("jaxshift"), dict) else {}
    shapes = [a["keypoint"].shape for a in annotations
              if isinstance(a, dict) and isinstance(a.get("keypoint"), np.ndarray) and a["keypoint"].ndim == 4]
    if not shapes:
        raise ReadError(path, "annotations", "no annotation has an (M, T, V, C) keypoint array")
    layout = layout or stored.get("layout") or _infer_layout(path, max(shape[2] for shape in shapes))
    if layout not in LAYOUTS:
        raise ReadError(path, "jaxshift.layout", f"is {shown(layout, 40)}; expected one of {sorted(LAYOUTS)}")
    stored_persons = _integer(stored.get("num_persons", 0))
    if stored_persons is None or stored_persons < 0:
        raise ReadError(path, "jaxshift.num_persons", f"is {shown(stored.get('num_persons'), 40)}; expected an integer >= 1")
    num_persons = max_persons or stored_persons or max(shape[0] for shape in shapes)
    channels = channels or stored.get("channels")
    if channels is None:
        if max(shape[3] for shape in shapes) == 2:
            raise ReadError(path, "annotations", "has 2D keypoints (C=2); say what they are with the reader option "
                            "channels: xy (the keypoints) or xy_score (with keypoint_score as a third channel)")
        channels = "xyz"
    if channels not in CHANNELS:
        raise ReadError(path, "jaxshift.channels", f"is {shown(channels, 40)}; expected one of {', '.join(CHANNELS)}")
    if label_map is not None:
        names = read_class_names(label_map)
    elif class_names is not None:
        names = tuple(class_names)
    elif stored.get("class_names"):
        if not isinstance(stored["class_names"], (list, tuple)):
            raise ReadError(path, "jaxshift.class_names", f"expected a list of names, got {type(stored['class_names']).__name__}")
        names = tuple(str(name) for name in stored["class_names"])
    else:
        labels = [_integer(a.get("label")) for a in annotations if isinstance(a, dict)]
        names = tuple(f"class_{k}" for k in range(max((label for label in labels if label is not None), default=-1) + 1))
    splits, skipped = _convert_splits(path, document.get("split", {}))
    failures: list[tuple[str, str]] = []

    def read_one(index: int) -> Sequence:
        return pyskl_sequence(path, index, annotations[index], layout, num_persons, len(names), fps, channels)

    info = DatasetInfo(layout=layout, num_persons=num_persons, class_names=names,
                       source=str(stored.get("source") or f"data_tools.readers.pyskl: {path}"), channels=channels)
    sequences = collect(range(len(annotations)), read_one, failures, name=lambda index: f"{path}[{index}]")
    return SourceData(info=info, sequences=sequences, failures=failures, skipped=skipped, splits=splits)


def write_pyskl(
    path: str | Path,
    sequences: Iterable[Sequence],
    info: DatasetInfo,
    splits: dict[str, dict[str, str]] | None = None,
) -> Path:
    """Write sequences as a PYSKL annotation pickle (atomic: temp file, then rename).

    splits: split name -> {sample_id: "train" / "val" / "test" / ""}; written as ``NAME_<subset>`` lists
    (samples with "" are left out of that split).
    """
    path = Path(path)
    annotations = []
    for sequence in sequences:
        keypoint = np.where(sequence.mask[..., None], sequence.joints, 0.0).astype(np.float32)
        score = sequence.mask.astype(np.float32)
        if sequence.channels == "xy_score":
            keypoint, score = keypoint[..., :2], np.where(sequence.mask, keypoint[..., 2], 0.0).astype(np.float32)
        annotations.append({
            "frame_dir": sequence.sample_id,
            "label": int(sequence.label),
            "total_frames": sequence.num_frames,
            "keypoint": keypoint.transpose(1, 0, 2, 3).copy(),
            "keypoint_score": score.transpose(1, 0, 2).copy(),
            "frame_time": sequence.frame_time.astype(np.float64),
            "source_file": sequence.source_file,
            **{name: int(getattr(sequence, name)) for name in META_FIELDS},
        })
    split_lists: dict[str, list[str]] = {}
    for name, members in (splits or {}).items():
        for sample_id, subset in members.items():
            if subset:
                split_lists.setdefault(f"{name}_{subset}", []).append(sample_id)
    document = {
        "split": split_lists,
        "annotations": annotations,
        "jaxshift": {"layout": info.layout, "num_persons": info.num_persons,
                     "class_names": list(info.class_names), "source": info.source, "channels": info.channels},
    }
    with atomic_write(path) as partial, open(partial, "wb") as handle:
        pickle.dump(document, handle, protocol=4)
    return path


def export_dataset(dataset_path: str | Path, output: str | Path) -> Path:
    """A jaxshift HDF5 dataset (with its splits) -> a PYSKL annotation pickle."""
    with open_dataset(dataset_path) as dataset:
        splits = {name: dict(zip(dataset.sample_ids.tolist(), values.tolist())) for name, values in dataset.splits.items()}
        return write_pyskl(output, iter(dataset), dataset.info, splits)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m data_tools.readers.pyskl",
        description="Export a jaxshift HDF5 dataset as a PYSKL/MMAction2 annotation pickle.",
    )
    parser.add_argument("dataset", help="jaxshift dataset file (.h5)")
    parser.add_argument("output", help="annotation pickle to write (.pkl)")
    arguments = parser.parse_args(argv)
    written = export_dataset(arguments.dataset, arguments.output)
    print(f"wrote {written}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
