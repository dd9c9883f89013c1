"""JSON objects read back as typed dataclasses, checked field by field: a result written by
another process (a `tagrl train` summary, a reproduce run's result.json) is trusted only once
every field has the type its dataclass declares, and a bad or old file is one error naming the
field -- never a KeyError three functions later.

    record = read_record(Summary, json.loads(text), "summary.json", SummaryError)

Types understood: int, float (an int is accepted), str, bool, Any, `X | None`, list[X],
dict[str, X] and nested dataclasses. A field with a default may be missing."""

from __future__ import annotations

import dataclasses
import types
import typing
from typing import Any, TypeVar

T = TypeVar("T")


def read_record(cls: type[T], d: Any, source: str, error: type[Exception]) -> T:
    """`d` as a `cls`, or `error` naming the first field that does not fit."""
    return _record(cls, d, source, error)


def _record(cls: type, d: Any, where: str, error: type[Exception]) -> Any:
    if not isinstance(d, dict):
        raise error(f"{where}: not a JSON object")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(d) - set(fields))
    if unknown:
        raise error(f"{where}: unknown field {unknown[0]!r}")
    hints = typing.get_type_hints(cls)
    values = {}
    for name, f in fields.items():
        if name not in d:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise error(f"{where}: no field {name!r} (an older or foreign file?)")
            continue
        values[name] = _value(d[name], hints[name], f"{where}: field {name!r}", error)
    return cls(**values)


def _value(value: Any, hint: Any, where: str, error: type[Exception]) -> Any:
    """`value` as `hint` (a nested record built), or `error`."""
    if hint is Any:
        return value
    if isinstance(hint, types.UnionType) or typing.get_origin(hint) is typing.Union:
        options = typing.get_args(hint)
        if value is None and type(None) in options:
            return None
        rest = [h for h in options if h is not type(None)]
        if len(rest) == 1 and dataclasses.is_dataclass(rest[0]):  # its own error, deeper
            return _value(value, rest[0], where, error)
        for option in rest:
            try:
                return _value(value, option, where, error)
            except error:
                pass
        raise error(f"{where} is {value!r:.60}, not {_name(hint)}")
    origin = typing.get_origin(hint)
    if origin is list:
        if not isinstance(value, list):
            raise error(f"{where} is {value!r:.60}, not a list")
        (item,) = typing.get_args(hint)
        return [_value(v, item, f"{where}[{i}]", error) for i, v in enumerate(value)]
    if origin is dict:
        if not isinstance(value, dict) or not all(isinstance(k, str) for k in value):
            raise error(f"{where} is {value!r:.60}, not an object")
        _, item = typing.get_args(hint)
        return {k: _value(v, item, f"{where}[{k!r}]", error) for k, v in value.items()}
    if dataclasses.is_dataclass(hint):
        return _record(hint, value, where, error)
    if not _scalar_fits(value, hint):
        raise error(f"{where} is {value!r:.60}, not {_name(hint)}")
    return value


def _scalar_fits(value: Any, hint: Any) -> bool:
    if hint is float:
        return isinstance(value, int | float) and not isinstance(value, bool)
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool)
    return isinstance(value, hint)


def _name(hint: Any) -> str:
    return getattr(hint, "__name__", None) or str(hint)
