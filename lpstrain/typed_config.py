"""Typed dataclass configs from plain data: a nested dict (read from YAML or JSON) checked
against a dataclass's field types, and ``key=value`` overrides from the command line.

:func:`from_dict` builds a dataclass from a dict, raising an :class:`LpsError` that names the
key (``policy.lr``) and where the data came from (a file, ``command line``) for an unknown key,
a missing one or a value of the wrong type; a field's range check (``__post_init__`` raising
:class:`lpstrain.ranges.FieldError`) is reported the same way. :func:`parse_overrides` turns
``a.b=1`` arguments into the nested dict :func:`deep_update` merges over the others.

Nothing here knows the experiment's own sections (:mod:`lpstrain.config`), so each stage's
modules can read their section back from a checkpoint with it.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from typing import Any, Literal, Union, get_args, get_origin

import yaml

from lpsdata.errors import LpsError
from lpstrain.ranges import FieldError


def parse_overrides(args: list[str]) -> dict[str, Any]:
    """``["a.b=1", "c=x,y"]`` -> ``{"a": {"b": 1}, "c": "x,y"}``; values parsed as YAML scalars."""
    out: dict[str, Any] = {}
    for arg in args:
        if "=" not in arg:
            raise LpsError(f"command line: expected key=value, got {arg!r}")
        key, raw = arg.split("=", 1)
        key = key.strip()
        if not key or any(not p for p in key.split(".")):
            raise LpsError(f"command line: bad key in {arg!r}")
        try:
            value = yaml.safe_load(raw) if raw.strip() else ""
        except yaml.YAMLError:
            value = raw
        if isinstance(value, (dict,)) and not raw.strip().startswith("{"):
            value = raw
        node = out
        parts = key.split(".")
        for p in parts[:-1]:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise LpsError(f"command line: {key!r} sets a field inside a value")
        node[parts[-1]] = value
    return out


def deep_update(dst: dict[str, Any], src: dict[str, Any]) -> dict[str, Any]:
    """Merge ``src`` into ``dst`` in place, nested mappings key by key (``src`` wins); returns ``dst``."""
    for k, v in src.items():
        if isinstance(v, dict) and isinstance(dst.get(k), dict):
            deep_update(dst[k], v)
        else:
            dst[k] = v
    return dst


def from_dict(cls: type, data: Any, where: str, prefix: str = "") -> Any:
    """Build dataclass ``cls`` from a dict, checking every key and type."""
    if isinstance(data, cls):
        return data
    if not isinstance(data, dict):
        raise LpsError(f"{where}: {prefix or 'manifest'}: expected a mapping, got {_show(data)}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    kwargs = {}
    for key, value in data.items():
        full = f"{prefix}{key}"
        if key not in fields:
            valid = ", ".join(sorted(fields))
            raise LpsError(f"{where}: unknown key {full!r} (valid keys here: {valid})")
        kwargs[key] = _coerce(hints[key], value, where, full)
    missing = [
        n for n, f in fields.items()
        if n not in kwargs and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
    ]
    if missing:
        raise LpsError(f"{where}: missing key {prefix + missing[0]!r}")
    try:
        return cls(**kwargs)  # each section's __post_init__ checks its ranges
    except FieldError as e:
        raise LpsError(f"{where}: {prefix}{e.field}: {e.message}") from None


def _show(v: Any) -> str:
    return f"{type(v).__name__} {v!r}"


def _coerce(tp: Any, value: Any, where: str, key: str) -> Any:
    origin = get_origin(tp)
    args = get_args(tp)
    if tp is Any:
        return value
    if origin in (Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors = []
        for a in args:
            if a is type(None):
                continue
            try:
                return _coerce(a, value, where, key)
            except LpsError as e:
                errors.append(str(e))
        raise LpsError(errors[0] if len(errors) == 1 else f"{where}: {key}: {_show(value)} matches none of {tp}")
    if origin is Literal:
        if value in args:
            return value
        raise LpsError(f"{where}: {key}: expected one of {list(args)}, got {value!r}")
    if dataclasses.is_dataclass(tp):
        return from_dict(tp, value, where, prefix=key + ".")
    if origin in (list, tuple):
        if isinstance(value, str):  # comma lists from the command line: methods=bc,lps
            value = [yaml.safe_load(v) if v.strip() else v for v in value.split(",")] if value else []
        elif isinstance(value, (int, float)) and origin is list:  # seeds=5: a list of one
            value = [value]
        if not isinstance(value, (list, tuple)):
            raise LpsError(f"{where}: {key}: expected a list, got {_show(value)}")
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(args) != len(value):
                raise LpsError(f"{where}: {key}: expected {len(args)} values, got {len(value)}")
            return tuple(_coerce(a, v, where, f"{key}[{i}]") for i, (a, v) in enumerate(zip(args, value)))
        inner = args[0] if args else Any
        items = [_coerce(inner, v, where, f"{key}[{i}]") for i, v in enumerate(value)]
        return tuple(items) if origin is tuple else items
    if origin is dict:
        if not isinstance(value, dict):
            raise LpsError(f"{where}: {key}: expected a mapping, got {_show(value)}")
        vt = args[1] if args else Any
        return {str(k): _coerce(vt, v, where, f"{key}.{k}") for k, v in value.items()}
    if tp is bool:
        if isinstance(value, bool):
            return value
        raise LpsError(f"{where}: {key}: expected true/false, got {_show(value)}")
    if tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        if isinstance(value, float) and value.is_integer():
            return int(value)
        raise LpsError(f"{where}: {key}: expected an integer, got {_show(value)}")
    if tp is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
        if isinstance(value, str):
            try:
                return float(value)  # YAML 1.1 reads 1e-3 as a string
            except ValueError:
                pass
        raise LpsError(f"{where}: {key}: expected a number, got {_show(value)}")
    if tp is str:
        if isinstance(value, str):
            return value
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return str(value)
        raise LpsError(f"{where}: {key}: expected a string, got {_show(value)}")
    raise LpsError(f"{where}: {key}: unsupported field type {tp}")
