"""Dataclass configuration loaded from YAML: unknown keys are errors, never silently ignored."""

from __future__ import annotations

import dataclasses
import math
import typing
from pathlib import Path
from typing import Any, TypeVar

import yaml

T = TypeVar("T")


def documented(default: Any, doc: str) -> Any:
    """A dataclass field carrying its description (shown as the ROS parameter description)."""
    return dataclasses.field(default=default, metadata={"doc": doc})


class ConfigError(ValueError):
    """A configuration value or key that does not fit its dataclass."""


def from_dict(cls: type[T], data: dict[str, Any] | None, *, where: str = "") -> T:
    """Build dataclass ``cls`` from a mapping, recursing into nested dataclass fields.

    Tuples given as YAML lists are converted; a key the dataclass does not have raises
    ``ConfigError`` naming it (a typo in a YAML file must not fall back to a default).
    """
    data = dict(data or {})
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(
            f"{where or cls.__name__}: unknown key(s) {unknown}; known: {sorted(names)}"
        )
    kwargs: dict[str, Any] = {}
    for name, value in data.items():
        hint = hints[name]
        if dataclasses.is_dataclass(hint) and isinstance(value, dict):
            value = from_dict(hint, value, where=f"{where or cls.__name__}.{name}")
        elif typing.get_origin(hint) is tuple and isinstance(value, list):
            value = _as_tuple(value)
        kwargs[name] = value
    return cls(**kwargs)


def _as_tuple(value: Any) -> Any:
    """YAML/JSON lists -> (nested) tuples, so a loaded config equals the one it was saved from."""
    return tuple(_as_tuple(v) for v in value) if isinstance(value, list) else value


def to_dict(obj: Any) -> dict[str, Any]:
    """Plain-data view of a dataclass (tuples as lists), suitable for JSON/YAML."""

    def plain(v: Any) -> Any:
        if isinstance(v, (tuple, list)):
            return [plain(x) for x in v]
        if isinstance(v, dict):
            return {k: plain(x) for k, x in v.items()}
        return v

    return plain(dataclasses.asdict(obj))


def overlaid(obj: T, overrides: dict[str, Any], *, where: str = "") -> T:
    """Dataclass ``obj`` with the (nested) fields of ``overrides`` replaced, checked as
    :func:`from_dict` checks a file: an unknown key is an error."""
    def merge(base: dict[str, Any], top: dict[str, Any]) -> dict[str, Any]:
        out = dict(base)
        for key, value in top.items():
            both = isinstance(value, dict) and isinstance(base.get(key), dict)
            out[key] = merge(base[key], value) if both else value
        return out

    if not overrides:
        return obj
    return from_dict(type(obj), merge(to_dict(obj), overrides), where=where)


def interpolated(a: T, b: T, s: float) -> T:
    """The dataclass ``s`` of the way from ``a`` (s = 0) to ``b`` (s = 1): every number that
    differs goes linearly, each end of a (lo, hi) range on its own, a field declared an
    integer rounded half up; any other field that differs is an error, since it has no
    halfway."""
    def mix(x: Any, y: Any, integer: bool, where: str) -> Any:
        if x == y:
            return x
        if dataclasses.is_dataclass(x):
            hints = typing.get_type_hints(type(x))
            return dataclasses.replace(x, **{
                f.name: mix(getattr(x, f.name), getattr(y, f.name), _integer(hints[f.name]),
                            f"{where}.{f.name}") for f in dataclasses.fields(x)})
        if isinstance(x, tuple) and isinstance(y, tuple) and len(x) == len(y):
            return tuple(mix(u, v, integer, f"{where}[{i}]")
                         for i, (u, v) in enumerate(zip(x, y, strict=True)))
        numbers = (int, float)
        if (isinstance(x, numbers) and isinstance(y, numbers)
                and not isinstance(x, bool) and not isinstance(y, bool)):
            value = x + s * (y - x)
            return math.floor(value + 0.5) if integer else value
        raise ConfigError(f"{where}: no value between {x!r} and {y!r}")

    if not 0.0 <= s <= 1.0:
        raise ValueError(f"interpolated: s must be in [0, 1], not {s}")
    if s in (0.0, 1.0):  # the ends themselves, not a rounding of them
        return a if s == 0.0 else b
    return mix(a, b, isinstance(a, int) and isinstance(b, int), type(a).__name__)


def _integer(hint: Any) -> bool:
    """Whether a field's type hint is int, or a tuple of ints."""
    if typing.get_origin(hint) is tuple:
        return all(arg in (int, Ellipsis) for arg in typing.get_args(hint))
    return hint is int


def load_yaml(cls: type[T], path: str | Path, section: str | None = None) -> T:
    """Load ``cls`` from a YAML file, optionally from one top-level ``section`` of it."""
    with open(path) as fh:
        data = yaml.safe_load(fh) or {}
    if section is not None:
        data = data.get(section, {})
    return from_dict(cls, data, where=f"{path}:{section or cls.__name__}")
