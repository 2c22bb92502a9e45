"""Command-line flags generated from a config dataclass: one flag per field, with the field's help.

Used by ``stagegym rewards fit NAME`` (each reward plugin's own config dataclass), so a plugin's every
option is a flag without the CLI copying them by hand; :func:`parse_set` reads the ``--set KEY=VALUE``
pairs of the benchmark scripts into the same dataclasses. Help comes from a field's ``metadata["help"]`` or,
failing that, from the class docstring's ``Attributes:`` section (``name, other: text`` lines).
"""

from __future__ import annotations

import dataclasses
import json
import re
import types
import typing
from typing import Any

import click


def field_docs(cls: type) -> dict[str, str]:
    """Per-field help parsed from the ``Attributes:`` section of ``cls``'s docstring."""
    doc = cls.__doc__ or ""
    if "Attributes:" not in doc:
        return {}
    out: dict[str, str] = {}
    current: list[str] = []
    for line in doc.split("Attributes:", 1)[1].splitlines():
        m = re.match(r"^\s{4,8}([a-z_][a-z0-9_, ]*):\s*(.*)$", line)
        if m and not line.startswith(" " * 12):
            current = [n.strip() for n in m.group(1).split(",")]
            for name in current:
                out[name] = m.group(2).strip()
        elif line.strip() and current:
            for name in current:
                out[name] += " " + line.strip()
    return out


def _base(hint: Any) -> Any:
    """``X`` for ``X | None`` (and ``Optional[X]``), else the hint itself."""
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        return args[0] if len(args) == 1 else hint
    return hint


def _parser(hint: Any):
    """``(click type, converter from the flag's string)`` for a field's type."""
    base = _base(hint)
    origin = typing.get_origin(base)
    if origin in (list, tuple):
        return click.STRING, lambda s: [x.strip() for x in s.split(",") if x.strip()]
    if origin is dict or base is dict:
        def as_dict(s: str) -> dict:
            try:
                value = json.loads(s)
            except json.JSONDecodeError as exc:
                raise click.BadParameter(f"expected a JSON object such as '{{\"steps\": 100}}'; got {s!r} ({exc.msg}).") from exc
            if not isinstance(value, dict):
                raise click.BadParameter(f"expected a JSON object; got {s!r}.")
            return value
        return click.STRING, as_dict
    if base is bool:
        return click.BOOL, lambda v: v
    if base in (int, float, str):
        return {int: click.INT, float: click.FLOAT, str: click.STRING}[base], lambda v: v
    return click.STRING, lambda v: v


def dataclass_command(cls: type, name: str, *, skip: tuple[str, ...] = ()) -> click.Command:
    """A click command whose options are the init fields of dataclass ``cls``; invoked it returns the
    dict of the options given (fields left out keep the dataclass defaults)."""
    hints = typing.get_type_hints(cls)
    docs = field_docs(cls)
    params: list[click.Parameter] = []
    converters: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if not f.init or f.name in skip or f.name.isupper():
            continue
        typ, conv = _parser(hints[f.name])
        converters[f.name] = conv
        default = f.default if f.default is not dataclasses.MISSING else (f.default_factory() if f.default_factory is not dataclasses.MISSING else None)  # type: ignore[misc]
        flag = "--" + f.name.replace("_", "-")
        help_text = f"{f.metadata.get('help') or docs.get(f.name, '')} (default: {default})".strip()
        decls = [f"{flag}/--no-{flag[2:]}"] if _base(hints[f.name]) is bool else [flag]
        params.append(click.Option([*decls, f.name], type=typ, default=None, help=help_text, show_default=False))

    def callback(**values: Any) -> dict[str, Any]:
        return {k: converters[k](v) for k, v in values.items() if v is not None}

    return click.Command(name, params=params, callback=callback, help=(cls.__doc__ or "").split("\n")[0])


def parse_dataclass_args(cls: type, args: list[str], name: str) -> dict[str, Any] | None:
    """Parse ``args`` into ``cls`` field values; None when ``--help`` was asked for (the help is printed)."""
    cmd = dataclass_command(cls, name)
    try:
        result = cmd.main(args=list(args), prog_name=name, standalone_mode=False)
    except click.exceptions.Exit:
        return None
    return result if isinstance(result, dict) else None  # --help returns click's exit code


def parse_set(cls: type, pairs: list[str], *, fixed: tuple[str, ...] = (), fixed_why: str = "") -> dict[str, Any]:
    """``KEY=VALUE`` pairs (a script's repeated ``--set``) as fields of the dataclass ``cls``.

    Values are read as JSON (numbers, ``null``, lists, objects), anything else is kept as a string; the
    result is checked by building ``cls`` from it (and its ``validate()``, where it has one). ``fixed``: fields the caller sets itself (``fixed_why``
    says why). Raises ValueError naming the bad pair.
    """
    known = {f.name for f in dataclasses.fields(cls)}
    hints = typing.get_type_hints(cls)
    out: dict[str, Any] = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key:
            raise ValueError(f"--set {pair!r}: expected KEY=VALUE")
        if key not in known or key in fixed:
            why = f" this run leaves open ({fixed_why})" if fixed else ""
            raise ValueError(f"--set {key}: not a {cls.__name__} field{why}; choose from {sorted(known - set(fixed))}")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
        base, v = _base(hints.get(key)), out[key]
        if base in (int, float) and not (v is None and base is not hints.get(key)):
            if isinstance(v, bool) or not isinstance(v, (int, float)) or (base is int and not isinstance(v, int)):
                raise ValueError(f"--set {pair!r}: {cls.__name__}.{key} is {'an integer' if base is int else 'a number'}")
            out[key] = base(v)
    try:
        config = cls(**out)
        if callable(getattr(config, "validate", None)):  # configs that check themselves on request, not on construction
            config.validate()
    except (TypeError, ValueError) as exc:
        raise ValueError(f"--set: {exc}") from exc
    return out
