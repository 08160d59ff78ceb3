"""Small validators shared by the scenario and measurement parsers.

Each raises :class:`FieldError` carrying the dotted key and what was expected, so the
caller that knows the file (spec.py) can prefix it: ``fig8.yaml: limits.high: expected a
number, got 'abc'``. Kept apart so measurements.py parses a mapping on its own too.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import Any

__all__ = ["FieldError", "join"]


class FieldError(ValueError):
    """A value that does not fit its key: ``path`` (dotted) and ``message`` (expected/got)."""

    def __init__(self, path: str, message: str) -> None:
        super().__init__(f"{path}: {message}" if path else message)
        self.path = path
        self.message = message


def join(path: str, key: str | int) -> str:
    """The dotted key of ``key`` under ``path`` (list indices in brackets)."""
    if isinstance(key, int):
        return f"{path}[{key}]"
    return f"{path}.{key}" if path else key


def show(value: Any) -> str:
    """A short, quoted rendering of a bad value for a message."""
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def mapping(value: Any, path: str) -> Mapping[str, Any]:
    """``value`` as a mapping with string keys."""
    if not isinstance(value, Mapping):
        raise FieldError(path, f"expected a mapping, got {type(value).__name__} {show(value)}")
    for key in value:
        if not isinstance(key, str):
            raise FieldError(path, f"expected string keys, got {show(key)}")
    return value


def known_keys(
    data: Mapping[str, Any], path: str, allowed: Iterable[str], required: Iterable[str] = ()
) -> None:
    """Refuse unknown keys (a typo is an error, not a silent default) and missing ones."""
    allowed = tuple(allowed)
    for key in data:
        if key not in allowed:
            raise FieldError(
                join(path, key), f"unknown key; expected one of {', '.join(allowed)}"
            )
    for key in required:
        if key not in data:
            raise FieldError(join(path, key), "required key is missing")


def number(value: Any, path: str, *, low: float | None = None, high: float | None = None,
           low_open: bool = False) -> float:
    """A finite number (int or float, not bool), optionally in [low, high] (or (low, high])."""
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise FieldError(path, f"expected a number, got {show(value)}")
    out = float(value)
    if low is not None and (out <= low if low_open else out < low):
        raise FieldError(path, f"expected a number {'>' if low_open else '≥'} {low:g}, "
                               f"got {show(value)}")
    if high is not None and out > high:
        raise FieldError(path, f"expected a number ≤ {high:g}, got {show(value)}")
    return out


def optional_number(value: Any, path: str, **kwargs: Any) -> float | None:
    """``None`` or :func:`number`."""
    return None if value is None else number(value, path, **kwargs)


def integer(value: Any, path: str, *, low: int | None = None, high: int | None = None) -> int:
    """An int (not bool, not float), optionally in [low, high]."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise FieldError(path, f"expected an integer, got {show(value)}")
    if low is not None and value < low:
        raise FieldError(path, f"expected an integer ≥ {low}, got {show(value)}")
    if high is not None and value > high:
        raise FieldError(path, f"expected an integer ≤ {high}, got {show(value)}")
    return value


def boolean(value: Any, path: str) -> bool:
    """true or false (YAML 1.2: not yes/no/on/off, which the strict reader keeps as text)."""
    if not isinstance(value, bool):
        raise FieldError(path, f"expected true or false, got {show(value)}")
    return value


def string(value: Any, path: str, *, choices: Iterable[str] | None = None,
           nonempty: bool = True) -> str:
    """A string, optionally one of ``choices``."""
    if not isinstance(value, str) or (nonempty and not value):
        raise FieldError(path, f"expected {'a non-empty' if nonempty else 'a'} string, "
                               f"got {show(value)}")
    if choices is not None:
        choices = tuple(choices)
        if value not in choices:
            raise FieldError(path, f"expected one of {', '.join(choices)}, got {show(value)}")
    return value


def sequence(value: Any, path: str) -> list[Any]:
    """A YAML list."""
    if not isinstance(value, list | tuple):
        raise FieldError(path, f"expected a list, got {type(value).__name__} {show(value)}")
    return list(value)
