"""Typed checks of JSON documents against dataclasses: the one schema checker of stagegym.

Files stagegym reads back (reward model files, benchmark records) may have been edited by hand, damaged
or forged. Reading them into dataclasses through :func:`from_json` checks every field against its type
annotation first (``int``, ``float``, ``str``, ``bool``, ``X | None``, ``Literal[...]``, ``list[X]``,
``tuple[X, ...]``, ``dict[str, X]``, ``Any`` and nested dataclasses), so a wrong type is an error naming
the field (``model.json.meta.width must be an int, got '64'``) rather than an ``AttributeError`` or a
``TypeError`` wherever the value is first used.

A dataclass with ``SCHEMA_OPEN: ClassVar[bool] = True`` tolerates fields it does not declare (records
that newer code may extend); any other refuses them. Value ranges are the dataclass's own business:
its ``__post_init__`` raises ``ValueError``, which :func:`from_json` reports with the field's path.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from typing import Any, TypeVar

T = TypeVar("T")


class SchemaError(ValueError):
    """A JSON document that does not match the dataclass it should describe."""


def _type_name(hint: Any) -> str:
    names = {int: "an int", float: "a number", str: "a string", bool: "true/false", type(None): "null", dict: "an object", list: "a list"}
    if hint in names:
        return names[hint]
    if dataclasses.is_dataclass(hint):
        return "an object"
    return str(hint).replace("typing.", "")


def check_value(value: Any, hint: Any, where: str, error: type[ValueError] = SchemaError) -> Any:
    """``value`` (parsed JSON) checked against the type ``hint``; returns it with lists turned into the
    tuples and objects into the dataclasses the hint names. Raises ``error`` naming ``where`` otherwise."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if hint is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        others = [a for a in args if a is not type(None)]
        if value is not None and len(others) == 1:  # X | None given a value: X's own, more precise, error
            return check_value(value, others[0], where, error)
        for option in args:
            try:
                return check_value(value, option, where, error)
            except error:
                continue
        raise error(f"{where} must be {' or '.join(_type_name(a) for a in args)}, got {value!r:.80}.")
    if origin is typing.Literal:
        if value not in args:
            raise error(f"{where} must be one of {list(args)}, got {value!r:.80}.")
        return value
    if dataclasses.is_dataclass(hint):
        return from_json(hint, value, where, error=error)
    if hint is type(None):
        if value is not None:
            raise error(f"{where} must be null, got {value!r:.80}.")
        return None
    if hint is bool:
        if not isinstance(value, bool):
            raise error(f"{where} must be true or false, got {value!r:.80}.")
        return value
    if hint is int:
        if not isinstance(value, int) or isinstance(value, bool):
            raise error(f"{where} must be an int, got {value!r:.80}.")
        return value
    if hint is float:
        if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
            raise error(f"{where} must be a finite number, got {value!r:.80}.")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise error(f"{where} must be a string, got {value!r:.80}.")
        return value
    if origin in (list, tuple) or hint in (list, tuple):
        if not isinstance(value, list):
            raise error(f"{where} must be a list, got {value!r:.80}.")
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(value) != len(args):
                raise error(f"{where} must be a list of {len(args)} items, got {len(value)}.")
            return tuple(check_value(v, a, f"{where}[{i}]", error) for i, (v, a) in enumerate(zip(value, args)))
        item = args[0] if args else Any
        items = [check_value(v, item, f"{where}[{i}]", error) for i, v in enumerate(value)]
        return tuple(items) if tuple in (origin, hint) else items
    if origin is dict or hint is dict:
        if not isinstance(value, dict):
            raise error(f"{where} must be an object, got {value!r:.80}.")
        item = args[1] if len(args) == 2 else Any
        return {k: check_value(v, item, f"{where}.{k}", error) for k, v in value.items()}
    raise TypeError(f"check_value has no rule for the annotation {hint!r} (of {where})")


def from_json(cls: type[T], data: Any, where: str, *, error: type[ValueError] = SchemaError) -> T:
    """An instance of the dataclass ``cls`` from the JSON object ``data`` (see the module docstring):
    every field must have its annotated type; fields it lacks take their defaults, or are errors when
    they have none; errors of the dataclass's own checks name ``where``."""
    if not isinstance(data, dict):
        raise error(f"{where} must be an object, got {type(data).__name__} {data!r:.80}.")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - set(fields))
    if unknown and not getattr(cls, "SCHEMA_OPEN", False):
        raise error(f"{where} has unknown fields {unknown}; known: {sorted(fields)}.")
    missing = sorted(n for n, f in fields.items() if n not in data and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING)
    if missing:
        raise error(f"{where} lacks the fields {missing}.")
    values = {k: check_value(v, hints[k], f"{where}.{k}", error) for k, v in data.items() if k in fields}
    try:
        return cls(**values)
    except (ValueError, TypeError, KeyError) as exc:
        if isinstance(exc, error):
            raise
        raise error(f"{where}: {exc}") from exc


__all__ = ["SchemaError", "check_value", "from_json"]
