"""Range checks of config fields.

Each section's dataclass states the ranges of its numeric fields in ``__post_init__`` with these
helpers. A value out of range raises :class:`FieldError` naming the field;
:func:`lpstrain.typed_config.from_dict` prefixes it with the section and with the manifest (or the
command line) the value came from, so ``policy.steps=0`` fails when the config is loaded, before
anything is trained or written.
"""

from __future__ import annotations

import math
from typing import Any

from lpsdata.errors import LpsError


class FieldError(LpsError):
    """A config field out of its range; ``field`` is its name within its section."""

    def __init__(self, field: str, message: str):
        self.field = field
        self.message = message
        super().__init__(f"{field}: {message}")

    def __reduce__(self):  # picklable (errors cross process boundaries in evaluation workers)
        return (type(self), (self.field, self.message))


def _number(obj: Any, name: str) -> float | int | None:
    v = getattr(obj, name)
    if v is None or isinstance(v, bool) or not isinstance(v, (int, float)):
        return None  # optional (None) or not a number: the type check reports the latter
    if isinstance(v, float) and not math.isfinite(v):
        raise FieldError(name, f"must be a finite number, got {v}")
    return v


def positive(obj: Any, *names: str) -> None:
    """Each named field is > 0 (and finite); ``None`` passes (an unset optional field)."""
    for name in names:
        v = _number(obj, name)
        if v is not None and v <= 0:
            raise FieldError(name, f"must be > 0, got {v}")


def non_negative(obj: Any, *names: str) -> None:
    """Each named field is >= 0 (and finite)."""
    for name in names:
        v = _number(obj, name)
        if v is not None and v < 0:
            raise FieldError(name, f"must be >= 0, got {v}")


def fraction(obj: Any, *names: str, zero: bool = True, one: bool = True) -> None:
    """Each named field lies in [0, 1]; ``zero=False`` / ``one=False`` exclude that end."""
    for name in names:
        v = _number(obj, name)
        if v is None:
            continue
        if v < 0 or v > 1 or (v == 0 and not zero) or (v == 1 and not one):
            interval = ("[" if zero else "(") + "0, 1" + ("]" if one else ")")
            raise FieldError(name, f"must lie in {interval}, got {v}")


def positive_items(obj: Any, *names: str) -> None:
    """Each named field is a non-empty list of numbers > 0 (layer widths)."""
    for name in names:
        items = getattr(obj, name)
        if not items:
            raise FieldError(name, "must list at least one value")
        for i, v in enumerate(items):
            if not isinstance(v, bool) and isinstance(v, (int, float)) and not (v > 0 and math.isfinite(v)):
                raise FieldError(f"{name}[{i}]", f"must be > 0, got {v}")


def non_negative_items(obj: Any, *names: str) -> None:
    """Each named field is a list of numbers >= 0 (seeds)."""
    for name in names:
        for i, v in enumerate(getattr(obj, name) or []):
            if not isinstance(v, bool) and isinstance(v, (int, float)) and v < 0:
                raise FieldError(f"{name}[{i}]", f"must be >= 0, got {v}")


NAME_MAX = 255
"""Bytes of one path component on the usual file systems (ext4, xfs, btrfs, APFS)."""
PATH_MAX = 4096
"""Bytes of a whole path (Linux)."""


def _path_problem(text: str) -> str | None:
    if "\0" in text:
        return "contains a NUL character"
    if len(text.encode()) > PATH_MAX:
        return f"is {len(text.encode())} bytes long (at most {PATH_MAX})"
    for part in text.replace("\\", "/").split("/"):
        if len(part.encode()) > NAME_MAX:
            return f"has a component of {len(part.encode())} bytes ({part[:20]}...; at most {NAME_MAX})"
    return None


def path_text(obj: Any, *names: str) -> None:
    """Each named field (a path, or ``None``) is one the file system can hold: no NUL, no
    component longer than ``NAME_MAX`` bytes, at most ``PATH_MAX`` bytes in all."""
    for name in names:
        v = getattr(obj, name)
        if isinstance(v, str) and (problem := _path_problem(v)):
            raise FieldError(name, f"the path {problem}")


def path_values(obj: Any, name: str) -> None:
    """Each value of the mapping field ``name`` is a non-empty path (see :func:`path_text`)."""
    for key, v in (getattr(obj, name) or {}).items():
        if not isinstance(v, str) or not v:
            raise FieldError(f"{name}.{key}", "must be a directory path")
        if problem := _path_problem(v):
            raise FieldError(f"{name}.{key}", f"the path {problem}")


def dir_name(obj: Any, *names: str) -> None:
    """Each named field is one directory name: it cannot lead out of the directory it is
    joined to (no ``/``, ``\\``, ``.`` or ``..``) and fits the file system."""
    for name in names:
        v = getattr(obj, name)
        if not isinstance(v, str):
            continue
        if not v.strip() or v in (".", "..") or any(c in v for c in "/\\\0"):
            raise FieldError(name, f"must be one directory name (no '/', '\\', '.' or '..'), got {v!r}")
        if len(v.encode()) > NAME_MAX:
            raise FieldError(name, f"is {len(v.encode())} bytes long (at most {NAME_MAX})")
