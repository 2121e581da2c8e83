"""Nested-dict pytrees <-> flat ``{"a.b.c": leaf}`` mappings.

jaxshift's params, batch-norm state and optimiser state are nested dicts whose '.'-joined key
paths are the original PyTorch state_dict names (``params["l1"]["gcn1"]["Linear_weight"]`` is
``"l1.gcn1.Linear_weight"``). Weight-decay rules, freezing and checkpoints work on the flat form.
"""

from __future__ import annotations

from typing import Any, Mapping

Tree = dict[str, Any]


def flatten(tree: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"a": {"b": x}}`` -> ``{"a.b": x}``, in the tree's insertion order.

    Keys must be non-empty strings without '.', since '.' is the path separator and a key
    containing it could not be unflattened back to the same tree.
    """
    flat: dict[str, Any] = {}
    for key, value in tree.items():
        if not isinstance(key, str) or not key or "." in key:
            where = f" under '{prefix}'" if prefix else ""
            raise ValueError(f"tree key {key!r}{where} must be a non-empty string without '.'")
        name = f"{prefix}.{key}" if prefix else key
        if isinstance(value, Mapping):
            if not value:
                raise ValueError(f"tree node '{name}' is an empty dict; it would vanish when flattened")
            flat.update(flatten(value, name))
        else:
            flat[name] = value
    return flat


def unflatten(flat: Mapping[str, Any]) -> Tree:
    """``{"a.b": x}`` -> ``{"a": {"b": x}}``; a name that is both a leaf and a prefix is an error."""
    tree: Tree = {}
    for name, value in flat.items():
        parts = name.split(".")
        if not all(parts):
            raise ValueError(f"flat name '{name}' has an empty path component")
        node = tree
        for depth, part in enumerate(parts[:-1]):
            child = node.setdefault(part, {})
            if not isinstance(child, dict):
                raise ValueError(f"'{'.'.join(parts[: depth + 1])}' is a leaf but '{name}' treats it as a node")
            node = child
        if parts[-1] in node:
            raise ValueError(f"'{name}' is both a leaf and a node (or is given twice)")
        node[parts[-1]] = value
    return tree
