"""Frozen-dataclass configs loaded from YAML, validated field by field.

Every config in jaxshift (model, training, data building, synthesis, fusion) is a frozen dataclass
built through :func:`build` or :func:`load_yaml`. Errors name the file, the line and the dotted
field path, and say what was expected, e.g.::

    ConfigError: runs/body.yaml:7: field 'optim.lr': expected float, got str 'fast'

Supported field types: bool, int, float, str, ``Literal[...]``, ``X | None``, ``tuple[T, ...]``,
``tuple[A, B]``, ``dict[str, T]`` and nested dataclasses. A float field accepts an int; nothing
else is coerced (``"0.1"`` is not a float, ``1`` is not a bool).
"""

from __future__ import annotations

import dataclasses
import types
import typing
from pathlib import Path
from typing import Any, Callable, Iterable, Literal, TypeVar, get_args, get_origin, get_type_hints

import yaml
from yaml.constructor import SafeConstructor

T = TypeVar("T")


class ConfigError(ValueError):
    """A config value that does not fit its field; the message names where and what was expected."""


class _Source:
    """Where a config came from, and the YAML line of every key path (for error messages)."""

    def __init__(self, name: str, lines: dict[tuple[str, ...], int] | None = None) -> None:
        self.name = name
        self.lines = lines or {}

    def where(self, path: tuple[str, ...]) -> str:
        for depth in range(len(path), -1, -1):
            line = self.lines.get(path[:depth])
            if line is not None:
                return f"{self.name}:{line}"
        return self.name


def _fail(source: _Source, path: tuple[str, ...], message: str) -> typing.NoReturn:
    field_name = ".".join(path) if path else "<top level>"
    raise ConfigError(f"{source.where(path)}: field '{field_name}': {message}")


def _describe(value: Any) -> str:
    text = repr(value)
    if len(text) > 60:
        text = text[:57] + "..."
    return f"{type(value).__name__} {text}"


def _type_name(annotation: Any) -> str:
    if isinstance(annotation, type):
        return annotation.__name__
    return str(annotation).replace("typing.", "")


def _convert(annotation: Any, value: Any, source: _Source, path: tuple[str, ...]) -> Any:
    origin = get_origin(annotation)
    if annotation is Any:
        return value
    if dataclasses.is_dataclass(annotation):
        if isinstance(value, annotation):
            return value
        if not isinstance(value, dict):
            _fail(source, path, f"expected a mapping for {annotation.__name__}, got {_describe(value)}")
        return _build(annotation, value, source, path)
    if origin in (typing.Union, types.UnionType):
        options = get_args(annotation)
        if value is None and type(None) in options:
            return None
        present = [option for option in options if option is not type(None)]
        if len(present) == 1 and dataclasses.is_dataclass(present[0]):
            # An optional config section: its own error (which field, what rule) says more than "expected X | None".
            return _convert(present[0], value, source, path)
        errors = []
        for option in options:
            if option is type(None):
                continue
            try:
                return _convert(option, value, source, path)
            except ConfigError as error:
                errors.append(str(error).rsplit(": ", 1)[-1])
        _fail(source, path, f"expected {_type_name(annotation)}, got {_describe(value)}")
    if origin is Literal:
        allowed = get_args(annotation)
        if value not in allowed or type(value) is bool and True not in allowed and False not in allowed:
            _fail(source, path, f"expected one of {', '.join(repr(a) for a in allowed)}, got {_describe(value)}")
        return value
    if origin is tuple:
        args = get_args(annotation)
        if not isinstance(value, (list, tuple)):
            _fail(source, path, f"expected a list, got {_describe(value)}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], item, source, path + (str(i),)) for i, item in enumerate(value))
        if len(value) != len(args):
            _fail(source, path, f"expected a list of {len(args)} items, got {len(value)}")
        return tuple(_convert(arg, item, source, path + (str(i),)) for i, (arg, item) in enumerate(zip(args, value)))
    if origin is dict:
        key_type, value_type = get_args(annotation)
        if not isinstance(value, dict):
            _fail(source, path, f"expected a mapping, got {_describe(value)}")
        return {
            _convert(key_type, key, source, path): _convert(value_type, item, source, path + (str(key),))
            for key, item in value.items()
        }
    if annotation is bool:
        if not isinstance(value, bool):
            _fail(source, path, f"expected true or false, got {_describe(value)}")
        return value
    if annotation is int:
        if isinstance(value, bool) or not isinstance(value, int):
            _fail(source, path, f"expected int, got {_describe(value)}")
        return value
    if annotation is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            _fail(source, path, f"expected float, got {_describe(value)}")
        return float(value)
    if annotation is str:
        if not isinstance(value, str):
            _fail(source, path, f"expected str, got {_describe(value)}")
        return value
    raise TypeError(f"config field type {_type_name(annotation)} at '{'.'.join(path)}' is not supported")


def _build(cls: type[T], data: dict, source: _Source, path: tuple[str, ...]) -> T:
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    for key in data:
        if key not in fields:
            known = ", ".join(sorted(fields))
            _fail(source, path + (str(key),), f"unknown key for {cls.__name__}; known keys: {known}")
    kwargs = {}
    for name, spec in fields.items():
        if name in data:
            kwargs[name] = _convert(hints[name], data[name], source, path + (name,))
        elif spec.default is dataclasses.MISSING and spec.default_factory is dataclasses.MISSING:
            _fail(source, path + (name,), f"required by {cls.__name__} but missing")
    try:
        return cls(**kwargs)
    except ConfigError:
        raise
    except (ValueError, TypeError) as error:
        # __post_init__ checks (cross-field rules) report through the same channel.
        _fail(source, path, str(error))


def build(cls: type[T], data: dict, *, source: str = "<config>") -> T:
    """Build the frozen dataclass ``cls`` from a plain mapping, validating every field."""
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: expected a mapping at the top level, got {_describe(data)}")
    return _build(cls, data, _Source(source), ())


def _index_keys(node: yaml.Node, path: tuple[str, ...], lines: dict[tuple[str, ...], int],
                keys: SafeConstructor, where: Callable[[int | None], str]) -> None:
    """Record the line of every key path and refuse a key given twice in one mapping (YAML itself
    would keep the last value without a word)."""
    lines.setdefault(path, node.start_mark.line + 1)
    if isinstance(node, yaml.MappingNode):
        first_lines: dict[Any, int] = {}
        for key_node, value_node in node.value:
            child = path + (str(key_node.value),)
            line = key_node.start_mark.line + 1
            # Keys compare as constructed values, as the loaded dict would (`1` and `0x1` are one key);
            # merge keys (`<<: *anchor`) may be overridden by design.
            if isinstance(key_node, yaml.ScalarNode) and key_node.tag != "tag:yaml.org,2002:merge":
                key = keys.construct_object(key_node)
                if key in first_lines:
                    raise ConfigError(
                        f"{where(line)}: duplicate key '{'.'.join(child)}' (first at line {first_lines[key]}); "
                        "a key may appear only once in a mapping"
                    )
                first_lines[key] = line
            lines[child] = line
            _index_keys(value_node, child, lines, keys, where)
    elif isinstance(node, yaml.SequenceNode):
        for index, item in enumerate(node.value):
            _index_keys(item, path + (str(index),), lines, keys, where)


def _load_text(text: str, where: Callable[[int | None], str]) -> tuple[Any, dict[tuple[str, ...], int]]:
    """Parse YAML text; returns the data and the line of every key path. ``where(line)`` names the
    source (and the line, when known) in error messages."""
    try:
        node = yaml.compose(text, Loader=yaml.SafeLoader)
        lines: dict[tuple[str, ...], int] = {}
        if node is not None:
            _index_keys(node, (), lines, SafeConstructor(), where)
        data = yaml.safe_load(text)
    except yaml.YAMLError as error:
        mark = getattr(error, "problem_mark", None)
        line = mark.line + 1 if mark is not None else None
        raise ConfigError(f"{where(line)}: not valid YAML: {getattr(error, 'problem', None) or error}") from None
    return data, lines


def read_yaml(path: str | Path) -> tuple[Any, dict[tuple[str, ...], int]]:
    """Parse a YAML file; returns the data and the line number of every key path.

    A key given twice in one mapping is a ConfigError naming both lines."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as error:
        raise ConfigError(f"{path}: cannot read config: {error.strerror}") from None
    except UnicodeDecodeError as error:
        raise ConfigError(f"{path}: not a UTF-8 text file (byte {error.start}: {error.reason})") from None
    return _load_text(text, lambda line: f"{path}:{line}" if line is not None else str(path))


def load_yaml(cls: type[T], path: str | Path, overrides: dict | None = None) -> T:
    """Load ``cls`` from a YAML file; ``overrides`` (nested mapping) replaces values before validation."""
    data, lines = read_yaml(path)
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}:1: expected a mapping at the top level, got {_describe(data)}")
    if overrides:
        data = merge(data, overrides)
    return _build(cls, data, _Source(str(path), lines), ())


def merge(base: dict, overrides: dict) -> dict:
    """Recursive dict merge: mappings merge key by key, anything else is replaced."""
    merged = dict(base)
    for key, value in overrides.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict):
            merged[key] = merge(merged[key], value)
        else:
            merged[key] = value
    return merged


def to_dict(config: Any) -> Any:
    """A config as plain YAML/JSON-ready data (tuples become lists)."""
    if dataclasses.is_dataclass(config):
        return {f.name: to_dict(getattr(config, f.name)) for f in dataclasses.fields(config)}
    if isinstance(config, (list, tuple)):
        return [to_dict(item) for item in config]
    if isinstance(config, dict):
        return {key: to_dict(value) for key, value in config.items()}
    return config


def parse_overrides(texts: Iterable[str]) -> dict:
    """Several ``--set`` strings merged into one nested override mapping (later ones win)."""
    merged: dict = {}
    for text in texts:
        merged = merge(merged, parse_override(text))
    return merged


def parse_override(text: str) -> dict:
    """``a.b.c=VALUE`` (VALUE parsed as YAML) -> ``{'a': {'b': {'c': VALUE}}}``, for ``--set`` on CLIs."""
    if "=" not in text:
        raise ConfigError(f"override '{text}': expected KEY=VALUE, e.g. optim.lr=0.05")
    key, raw = text.split("=", 1)
    value = _load_text(raw, lambda line: f"override '{text}'")[0] if raw else None
    result: dict = {}
    cursor = result
    parts = key.strip().split(".")
    for part in parts[:-1]:
        cursor = cursor.setdefault(part, {})
    cursor[parts[-1]] = value
    return result
