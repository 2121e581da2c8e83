"""What every reader shares: the error type, the lazy result of a batch read, and small parse helpers.

A reader turns one source format into ``jaxshift.dataset.Sequence`` objects. Single-file functions
raise ``ReadError``; batch readers (``READERS``) catch it per file, record ``(file, message)`` in
``SourceData.failures`` and go on, so one bad file never costs the others.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator

import numpy as np

from jaxshift.dataset import DatasetError, DatasetInfo, Sequence


class ReadError(ValueError):
    """A source file that cannot be read; the message names the file, the line or frame, and what was expected."""

    def __init__(self, path: str | Path, where: str, message: str) -> None:
        self.path = str(path)
        self.where = where
        self.message = message
        location = f"{self.path}: {where}" if where else self.path
        super().__init__(f"{location}: {message}")

    def __reduce__(self) -> tuple[type, tuple[str, str, str]]:
        # The default would call ReadError(full_text) and fail: needed to cross process boundaries.
        return (type(self), (self.path, self.where, self.message))


@dataclass(frozen=True)
class SourceData:
    """The result of reading a whole source.

    info: layout, person count and class names every sequence follows.
    sequences: lazy; files are read one by one as it is iterated, so large sets stream.
    failures: (file, message) for every bad file that was skipped; filled in while ``sequences`` runs.
    skipped: (file, reason) for every file left out on purpose (e.g. an official missing-skeleton list).
    splits: split name -> {sample_id: subset} when the source itself defines splits (PYSKL pickles).
    """

    info: DatasetInfo
    sequences: Iterator[Sequence]
    failures: list[tuple[str, str]] = field(default_factory=list)
    skipped: list[tuple[str, str]] = field(default_factory=list)
    splits: dict[str, dict[str, str]] = field(default_factory=dict)


def collect(
    items: Iterable[Any],
    read_one: Callable[[Any], Sequence | None],
    failures: list[tuple[str, str]],
    name: Callable[[Any], str] = str,
) -> Iterator[Sequence]:
    """Yield ``read_one(item)`` for each item; a ReadError, a Sequence the schema rejects, or one in which
    no joint was observed at all is recorded in ``failures`` as (``name(item)``, message) and the item
    skipped. ``read_one`` may return None for an item it skips on purpose."""
    for item in items:
        try:
            sequence = read_one(item)
        except ReadError as error:
            failures.append((name(item), str(error)))
            continue
        except DatasetError as error:
            failures.append((name(item), f"{name(item)}: {error}"))
            continue
        if sequence is None:
            continue
        if not sequence.mask.any():
            # An empty recording would pass as a sample of nothing; say so instead of storing it.
            failures.append((name(item), f"{sequence.source_file or name(item)}: no joint observed in any of "
                             f"{sequence.num_frames} frames; expected at least one detected person"))
            continue
        yield sequence


def load_json(path: Path) -> Any:
    """Parse a JSON file; bad UTF-8 or syntax is a ReadError naming the line and column."""
    try:
        text = Path(path).read_bytes().decode("utf-8")
    except UnicodeDecodeError as error:
        raise ReadError(path, f"byte {error.start}", "expected UTF-8 text") from None
    except OSError as error:
        raise ReadError(path, "", f"cannot read the file ({error.strerror or error})") from None
    if not text.strip():
        raise ReadError(path, "line 1", "the file is empty; expected a JSON document")
    try:
        # NaN/Infinity are not JSON; refusing them here keeps non-finite values out of the coordinates.
        return json.loads(text, parse_constant=_reject_constant)
    except json.JSONDecodeError as error:
        raise ReadError(path, f"line {error.lineno} column {error.colno}", f"invalid JSON ({error.msg})") from None
    except _ConstantError as error:
        raise ReadError(path, "", f"'{error.args[0]}' is not a number JSON allows; expected finite numbers") from None
    except RecursionError:
        raise ReadError(path, "", "JSON nested too deeply") from None


class _ConstantError(ValueError):
    pass


def _reject_constant(name: str) -> float:
    raise _ConstantError(name)


def number_array(value: Any, path: Path, where: str, what: str) -> np.ndarray:
    """A (nested, rectangular) list of JSON numbers as float64; anything else is a ReadError."""
    if not isinstance(value, list):
        raise ReadError(path, where, f"{what}: expected a list of numbers, got {type(value).__name__}")
    try:
        objects = np.asarray(value, dtype=object)
    except ValueError:
        raise ReadError(path, where, f"{what}: expected a rectangular list of numbers") from None
    # JSON true/false would pass for 1/0 in a float conversion, so the element types are checked first.
    kinds = set(map(type, objects.ravel()))
    if not kinds <= {int, float}:
        found = ", ".join(sorted(kind.__name__ for kind in kinds - {int, float}))
        raise ReadError(path, where, f"{what}: expected numbers only (a rectangular list), found {found}")
    try:
        array = objects.astype(np.float64)
    except OverflowError:
        raise ReadError(path, where, f"{what}: a number is too large for a float") from None
    if not np.all(np.isfinite(array)):
        raise ReadError(path, where, f"{what}: expected finite numbers, found NaN or infinity")
    return array


def parse_float(token: str, path: Path, where: str, what: str) -> float:
    """One finite float from a text token."""
    try:
        number = float(token)
    except ValueError:
        raise ReadError(path, where, f"{what}: expected a number, got {token[:40]!r}") from None
    if not math.isfinite(number):
        raise ReadError(path, where, f"{what}: expected a finite number, got {token[:40]!r}")
    return number


def parse_int(token: str, path: Path, where: str, what: str, *, minimum: int | None = None) -> int:
    """One integer from a text token, optionally at least ``minimum``."""
    try:
        number = int(token)
    except ValueError:
        raise ReadError(path, where, f"{what}: expected an integer, got {token[:40]!r}") from None
    if minimum is not None and number < minimum:
        raise ReadError(path, where, f"{what}: expected an integer >= {minimum}, got {number}")
    return number


def read_class_names(path: str | Path) -> tuple[str, ...]:
    """Class names from a label map: one name per line, line k = class k (blank lines are an error)."""
    path = Path(path)
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as error:
        raise ReadError(path, "", f"cannot read the label map ({error})") from None
    while lines and not lines[-1].strip():
        lines.pop()
    if not lines:
        raise ReadError(path, "line 1", "the label map is empty; expected one class name per line")
    for number, line in enumerate(lines, start=1):
        if not line.strip():
            raise ReadError(path, f"line {number}", "blank line; expected one class name per line")
    return tuple(line.strip() for line in lines)


def require_dir(path: str | Path, what: str) -> Path:
    path = Path(path)
    if not path.is_dir():
        raise ReadError(path, "", f"expected a directory of {what}")
    return path
