"""Declared, typed parameters (``--param key=value``) for matchers and trainers.

A plug-in declares its parameters as a dataclass (types and defaults in one place); the harness
checks every ``--param`` against it before any work starts: an unknown name fails with the closest
known names, a value that does not fit the declared type fails with the type it expected. This
module is the one caster of the project (``cast_value``); run.json records the cast values.

Accepted spellings: booleans ``true/false/1/0/yes/no``; integers and floats as numbers (no NaN or
infinity); tuples as ``a,b,c`` or a JSON list; ``none`` for an optional value.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import types
import typing
from typing import Any, Union


class ParamError(ValueError):
    """A ``--param`` that does not fit what the plug-in declares."""


_TRUE, _FALSE = ("true", "1", "yes", "on"), ("false", "0", "no", "off")


def _type_name(tp) -> str:
    if tp is type(None):
        return "none"
    origin = typing.get_origin(tp)
    if origin in (Union, types.UnionType):
        return " or ".join(_type_name(a) for a in typing.get_args(tp))
    if origin in (tuple, list):
        args = [a for a in typing.get_args(tp) if a is not Ellipsis]
        return f"comma-separated {args[0].__name__ if args else 'values'}s"
    return getattr(tp, "__name__", str(tp))


def cast_value(tp, value: Any, name: str = "value", prefix: str = "--param "):
    """``value`` (a string from the command line, or a JSON-parsed value) as type ``tp``.

    ``prefix`` starts the error message (``--param`` for command-line values; a protocol card
    passes its file and section so the message names where the value was written).

    Raises:
        ParamError: naming the parameter, the value and the expected type.
    """
    def bad(extra: str = "") -> ParamError:
        return ParamError(f"{prefix}{name}={value!r}: expected {_type_name(tp)}{extra}")

    origin = typing.get_origin(tp)
    if origin in (Union, types.UnionType):
        args = typing.get_args(tp)
        if type(None) in args and (value is None or str(value).strip().lower() in ("none", "null")):
            return None
        for a in (a for a in args if a is not type(None)):
            try:
                return cast_value(a, value, name, prefix)
            except ParamError:
                continue
        raise bad()
    if origin in (tuple, list):
        args = [a for a in typing.get_args(tp) if a is not Ellipsis]
        items = [v for v in value.split(",")] if isinstance(value, str) else value
        if not isinstance(items, (list, tuple)):
            raise bad()
        out = [cast_value(args[0] if args else str, v.strip() if isinstance(v, str) else v, name, prefix) for v in items]
        fixed = typing.get_args(tp)
        if origin is tuple and fixed and Ellipsis not in fixed and len(out) != len(fixed):
            raise bad(f" ({len(fixed)} values)")
        return tuple(out) if origin is tuple else out
    if tp in (tuple, list):   # an untyped sequence: numbers where they parse, else text
        items = value.split(",") if isinstance(value, str) else value
        if not isinstance(items, (list, tuple)):
            raise bad()
        out = []
        for v in items:
            v = v.strip() if isinstance(v, str) else v
            for kind in (int, float):
                try:
                    v = kind(v) if isinstance(v, str) else v
                    break
                except ValueError:
                    continue
            out.append(v)
        return tuple(out) if tp is tuple else out
    if tp is bool:
        if isinstance(value, bool):
            return value
        text = str(value).strip().lower()
        if text in _TRUE:
            return True
        if text in _FALSE:
            return False
        raise bad(" (true/false)")
    if tp is int:
        if isinstance(value, bool):
            raise bad()
        if isinstance(value, float) and value.is_integer():
            return int(value)
        try:
            return int(str(value).strip())
        except ValueError:
            raise bad() from None
    if tp is float:
        if isinstance(value, bool):
            raise bad()
        try:
            v = float(str(value).strip())
        except ValueError:
            raise bad() from None
        if not math.isfinite(v):
            raise bad(" (finite)")
        return v
    if tp is str:
        if isinstance(value, (dict, list)):
            raise bad()
        return str(value)
    if tp is Any:
        return value
    raise ParamError(f"{prefix}{name}: cannot cast to declared type {tp!r}")


def field_types(cls) -> dict[str, Any]:
    """Resolved type hints of a dataclass's fields (annotations may be strings)."""
    hints = typing.get_type_hints(cls)
    return {f.name: hints[f.name] for f in dataclasses.fields(cls)}


def unknown_name_error(name: str, known, owner: str) -> ParamError:
    close = difflib.get_close_matches(name, list(known), n=3, cutoff=0.5)
    hint = f"; did you mean {' or '.join(close)}?" if close else ""
    return ParamError(f"{owner} has no parameter {name!r}{hint} (known: {', '.join(sorted(known))})")


def validate(cls, params: dict, owner: str) -> dict:
    """The given ``params`` checked against dataclass ``cls`` and cast to its field types (only the
    given keys are returned; the dataclass holds the defaults)."""
    kinds = field_types(cls)
    out = {}
    for k, v in params.items():
        if k not in kinds:
            raise unknown_name_error(k, kinds, owner)
        out[k] = cast_value(kinds[k], v, k)
    try:
        cls(**out)   # the dataclass's own checks (ranges, choices) run here too
    except ParamError:
        raise
    except (TypeError, ValueError) as exc:
        raise ParamError(f"{owner}: {exc}") from None
    return out


def cast_fields(obj, params: dict):
    """``dataclasses.replace(obj, **params)`` with every value cast to its field's type (trainer
    presets); unknown names are the caller's to reject."""
    kinds = field_types(type(obj))
    return dataclasses.replace(obj, **{k: cast_value(kinds[k], v, k) for k, v in params.items()})


def describe(cls) -> list[dict]:
    """Name, type, default and help (``field(metadata={"help": ...})``) of each parameter."""
    kinds = field_types(cls)
    rows = []
    for f in dataclasses.fields(cls):
        default = f.default if f.default is not dataclasses.MISSING else (
            f.default_factory() if f.default_factory is not dataclasses.MISSING else None)
        rows.append({"name": f.name, "type": _type_name(kinds[f.name]), "default": default,
                     "help": f.metadata.get("help", "")})
    return rows
