"""What every reader shares: the error type, the lazy result of a batch read, and small parse helpers.

A reader turns one source format into ``jaxshift.dataset.Sequence`` objects. Single-file functions
raise ``ReadError``; batch readers (``READERS``) catch it (and any other exception) per file, record
``(file, message)`` in ``SourceData.failures`` and go on, so one bad file never costs the others.

Coordinates are stored as float32: a number that is finite as text but beyond float32's range would
become infinite, i.e. "missing", so ``number_array``, ``parse_float(..., float32=True)`` and
``reader_sequence`` refuse it with the place it came from. Batch readers check their options
against their signatures (``reader_options``) before they read anything.
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
import json
import math
import os
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Mapping, TypeVar

import numpy as np

from jaxshift.dataset import (  # the float32 names are used here and by the format modules
    BEYOND_FLOAT32,
    CoordinateOverflow,
    DatasetError,
    DatasetInfo,
    Sequence,
    make_sequence,
    overflows_float32,
)
from jaxshift.skeleton import get_layout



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
        except Exception as error:  # noqa: BLE001 - one file's surprise must not cost the others; it is listed
            failures.append((name(item), unexpected_failure(name(item), error)))
            continue
        if sequence is None:
            continue
        if not sequence.mask.any():
            # An empty recording would pass as a sample of nothing; say so instead of storing it.
            failures.append((name(item), f"{sequence.source_file or name(item)}: no joint observed in any of "
                             f"{sequence.num_frames} frames; expected at least one detected person"))
            continue
        yield sequence


def unexpected_failure(name: str, error: Exception) -> str:
    """The bad-list message for an exception no reader check anticipated: its type and message, so a
    reader bug is visible in the list instead of hidden behind "bad file"."""
    return (f"{name}: unexpected {type(error).__name__}: {error} (no reader check caught this input; "
            "please report it with the file)")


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


def number_array(
    value: Any, path: Path, where: str, what: str, describe: Callable[[tuple[int, ...]], str] | None = None
) -> np.ndarray:
    """A (nested, rectangular) list of JSON numbers as float64; anything else, or a number beyond
    float32, is a ReadError (``describe(index)`` names an element, see ``require_float32``)."""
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
    require_float32(array, path, where, what, describe)
    return array


def require_float32(
    values: np.ndarray,
    path: str | Path,
    where: str,
    what: str,
    describe: Callable[[tuple[int, ...]], str] | None = None,
) -> None:
    """A ReadError naming the first value of ``values`` that overflows float32 (its index through
    ``describe``, default ``item [i][j]...``); nothing when all fit."""
    bad = overflows_float32(values)
    if not bad.any():
        return
    index = tuple(int(i) for i in np.argwhere(bad)[0])
    place = describe(index) if describe else "item " + "".join(f"[{i}]" for i in index)
    raise ReadError(path, where, f"{what}: {place} is {float(np.asarray(values)[index]):.6g}, {BEYOND_FLOAT32}")


def reader_sequence(
    sample_id: str,
    joints: np.ndarray,
    mask: np.ndarray,
    *,
    path: str | Path,
    layout: str,
    where: str = "",
    **fields: Any,
) -> Sequence:
    """``make_sequence`` for readers: its ``CoordinateOverflow`` (an observed value beyond float32) becomes
    a ReadError naming the file, frame, person and joint (with the layout's joint name).

    joints: (T, M, V, C) float64; mask: (T, M, V); fields: frame_time and the metadata of make_sequence.
    """
    try:
        return make_sequence(sample_id, np.asarray(joints, dtype=np.float64), mask, **fields)
    except CoordinateOverflow as error:
        name = get_layout(layout).joint_names[error.joint]
        place = f"{where}, " if where else ""
        raise ReadError(path, f"{place}frame {error.frame} (0-based), person {error.person}, joint {error.joint} ({name})",
                        f"{error.channel} = {error.value:.6g} is {BEYOND_FLOAT32}") from None


def parse_float(token: str, path: Path, where: str, what: str, *, float32: bool = False) -> float:
    """One finite float from a text token; with ``float32``, also one that float32 can hold."""
    try:
        number = float(token)
    except ValueError:
        raise ReadError(path, where, f"{what}: expected a number, got {shown(token, 40)}") from None
    if not math.isfinite(number):
        raise ReadError(path, where, f"{what}: expected a finite number, got {shown(token, 40)}")
    if float32 and overflows_float32(np.float64(number)):
        raise ReadError(path, where, f"{what}: {shown(token, 40)} is {BEYOND_FLOAT32}")
    return number


def parse_int(token: str, path: Path, where: str, what: str, *, minimum: int | None = None) -> int:
    """One integer from a text token, optionally at least ``minimum``."""
    try:
        number = int(token)
    except ValueError:
        raise ReadError(path, where, f"{what}: expected an integer, got {shown(token, 40)}") from None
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


def shown(value: Any, limit: int = 40) -> str:
    """``repr(value)`` for an error message, cut at ``limit`` characters with a visible ``...`` (never
    silently), so that a huge token cannot flood the message; a string that names a path is kept whole."""
    text = repr(value)
    if len(text) <= limit or isinstance(value, (str, Path)) and ("/" in str(value) or "\\" in str(value)):
        return text
    return f"{text[:limit]}... ({len(text)} characters)"


class OptionError(ValueError):
    """A reader option with a value the reader cannot use; ``name`` is the keyword, ``expected`` what is allowed."""

    def __init__(self, name: str, value: Any, expected: str) -> None:
        self.name = name
        self.value = value
        self.expected = expected
        super().__init__(f"option {name}: got {shown(value, 80)}; expected {expected}")

    def __reduce__(self) -> tuple[type, tuple[str, Any, str]]:
        return (type(self), (self.name, self.value, self.expected))


@dataclass(frozen=True)
class Rule:
    """A condition on an option's value beyond its type hint; ``expected`` completes "expected ..."."""

    holds: Callable[[Any], bool]
    expected: str


def at_least(minimum: int) -> Rule:
    return Rule(lambda value: value >= minimum, f"an integer >= {minimum}")


POSITIVE = Rule(lambda value: value > 0, "a number > 0")
ODD_WINDOW = Rule(lambda value: value >= 1 and value % 2 == 1, "an odd number of pixels >= 1")


def one_of(values: Iterable[str]) -> Rule:
    allowed = tuple(values)
    return Rule(lambda value: value in allowed, "one of " + ", ".join(repr(value) for value in allowed))


def _matches(value: Any, hint: Any) -> bool:
    """Whether ``value`` (as YAML or Python gives it) has the type ``hint`` describes."""
    origin = typing.get_origin(hint)
    arguments = typing.get_args(hint)
    if hint is Any:
        return True
    if hint is None or hint is type(None):
        return value is None
    if origin is typing.Literal:
        return any(type(value) is type(allowed) and value == allowed for allowed in arguments)
    if origin in (typing.Union, types.UnionType):
        return any(_matches(value, argument) for argument in arguments)
    if hint is bool:
        return isinstance(value, bool)
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if hint is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if hint is str:
        return isinstance(value, str)
    if hint is Path:
        return isinstance(value, (str, os.PathLike))
    if origin in (tuple, list):
        items = arguments[:1] if origin is list or arguments[1:] == (Ellipsis,) else ()
        return isinstance(value, (tuple, list)) and all(_matches(item, items[0]) for item in value if items)
    if origin is dict:
        key, item = arguments or (Any, Any)
        return isinstance(value, dict) and all(_matches(k, key) and _matches(v, item) for k, v in value.items())
    return isinstance(value, origin or hint) if isinstance(origin or hint, type) else True


def _is_option_type(hint: Any) -> bool:
    """An options object (e.g. ``data_tools.lift.LiftOptions``): a dataclass with a ``parse(mapping)``
    classmethod whose errors carry ``field``, ``value`` and ``expected``."""
    return isinstance(hint, type) and dataclasses.is_dataclass(hint) and callable(getattr(hint, "parse", None))


def _option_type(hint: Any) -> Any:
    """The options-object type ``hint`` allows (alone or in a union), or None."""
    if _is_option_type(hint):
        return hint
    return next((argument for argument in typing.get_args(hint) if _is_option_type(argument)), None)


def _describe(hint: Any) -> str:
    """What ``hint`` allows, in words, for an error message."""
    origin = typing.get_origin(hint)
    arguments = typing.get_args(hint)
    if hint is None or hint is type(None):
        return "null"
    if origin is typing.Literal:
        return "one of " + ", ".join(repr(allowed) for allowed in arguments)
    if origin in (typing.Union, types.UnionType):
        # A path option also takes a string; "a path" says it.
        shown = [argument for argument in arguments if not (argument is str and Path in arguments)]
        return " or ".join(dict.fromkeys(_describe(argument) for argument in shown))
    if origin in (tuple, list):
        return f"a list of {_plural(arguments[0])}" if arguments else "a list"
    if origin is dict:
        return f"a mapping of {_plural(arguments[0])} to {_plural(arguments[1])}" if arguments else "a mapping"
    words = {int: "an integer", float: "a finite number", str: "a string", bool: "true or false", Path: "a path"}
    return words.get(hint, getattr(hint, "__name__", str(hint)))


def _plural(hint: Any) -> str:
    return _describe(hint).removeprefix("a ").removeprefix("an ") + "s"


F = TypeVar("F", bound=Callable[..., SourceData])


def _parse_option(kind: Any, name: str, value: Any) -> Any:
    """``kind.parse(value)``; its error (which carries ``field``, ``value``, ``expected``) becomes an
    OptionError named ``name.field`` (``name`` alone for the value as a whole)."""
    try:
        return kind.parse(value)
    except ValueError as error:
        if not hasattr(error, "field"):
            raise
        raise OptionError(f"{name}.{error.field}" if error.field else name, error.value, error.expected) from None


def refuse_retired(reader: Callable[..., Any], options: Mapping[str, Any]) -> None:
    """An ``OptionError`` for the first option in ``options`` that ``reader`` (decorated with
    ``reader_options(retired=...)``) no longer takes, saying how it is spelled now."""
    retired = getattr(reader, "retired_options", {})
    for name, value in options.items():
        if name in retired:
            raise OptionError(name, value, f"no such option any more; it is spelled {retired[name]}")


def reader_options(*, retired: Mapping[str, str] | None = None, **rules: Rule) -> Callable[[F], F]:
    """Decorate a batch reader so every keyword option is checked against the reader's type hints, and
    ``rules[name]`` when given, before anything is read; a bad one is an ``OptionError``.

    Types follow what YAML gives: an integer is also a float, a string is also a path, a list is a tuple,
    and a mapping is an options object (a hint such as ``LiftOptions | None``), which is parsed here: its
    errors name the option and the field (``depth.intrinsics``).
    retired: old option name -> its new spelling; giving one is an OptionError that says the new spelling.
    """

    def decorate(reader: F) -> F:
        signature = inspect.signature(reader)
        unknown = set(rules) - set(signature.parameters)
        if unknown:
            raise TypeError(f"reader_options: {reader.__name__} has no option {sorted(unknown)}")

        @functools.wraps(reader)
        def checked(*args: Any, **options: Any) -> SourceData:
            refuse_retired(checked, options)
            hints = typing.get_type_hints(reader)
            bound = signature.bind(*args, **options)
            for name in options:
                value = bound.arguments[name]
                hint = hints.get(name, Any)
                kind = _option_type(hint)
                if kind is not None and value is not None:
                    options[name] = _parse_option(kind, name, value)
                    continue
                if not _matches(value, hint):
                    raise OptionError(name, value, _describe(hint))
                rule = rules.get(name)
                if rule is not None and value is not None and not rule.holds(value):
                    raise OptionError(name, value, rule.expected)
            return reader(*args, **options)

        checked.retired_options = dict(retired or {})  # type: ignore[attr-defined]
        return checked  # type: ignore[return-value]

    return decorate
