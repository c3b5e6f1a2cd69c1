"""Typed, frozen, strict configuration: overrides by field name with type and range checks.

One rule for every frozen config dataclass of the project (``wire.physics.Physics``, the brain's
parameter groups in ``agent.core.params``): an override names an existing field and carries a
value of that field's type (an int is accepted for a float, a bool never for an int); a float is
always finite (never NaN or infinite); and a value lies in the field's meaningful range, declared
beside its default with ``param(default, gt=..., ge=..., le=..., lt=..., choices=...)``. A
violation raises ``KeyError(name)``, ``ParamTypeError`` (a ``TypeError``) naming the field, or
``ParamError`` (a ``ValueError``) naming the field, the expectation and the value, so loaders
can turn it into an error that names the file and the key.

The checks live here and only here: ``check_fields(config)`` (every dataclass calls it from its
``__post_init__``, so a config built directly is checked too) and ``checked_value``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Mapping, Optional, TypeVar

C = TypeVar("C")


class ParamError(ValueError):
    """A parameter value outside its range (or a non-finite float): names the field, the
    expectation and the value."""

    def __init__(self, name: str, expected: str, got: Any):
        self.name, self.expected, self.got = name, expected, got
        super().__init__(f"{name}: expected {expected}, got {got!r}")


class ParamTypeError(TypeError):
    """A parameter value of the wrong type: names the field, the type expected and the type got."""

    def __init__(self, name: str, expected: str, got: str):
        self.name, self.expected, self.got = name, expected, got
        super().__init__(f"{name}: expected {expected}, got {got}")


@dataclass(frozen=True)
class Range:
    """A field's meaningful values: bounds (``gt``/``ge`` below, ``lt``/``le`` above) for
    numbers, ``choices`` for strings."""

    gt: Optional[float] = None
    ge: Optional[float] = None
    lt: Optional[float] = None
    le: Optional[float] = None
    choices: Optional[tuple] = None

    def admits(self, value: Any) -> bool:
        if self.choices is not None:
            return value in self.choices
        return ((self.gt is None or value > self.gt) and (self.ge is None or value >= self.ge)
                and (self.lt is None or value < self.lt) and (self.le is None or value <= self.le))

    def describe(self, kind: str) -> str:
        """``"a finite number > 0"``, ``"an integer in [1, 1000]"``, ``"one of 'a', 'b'"``."""
        if self.choices is not None:
            return "one of " + ", ".join(repr(c) for c in self.choices)
        lo = (self.ge, "[") if self.ge is not None else (self.gt, "(") if self.gt is not None else None
        hi = (self.le, "]") if self.le is not None else (self.lt, ")") if self.lt is not None else None
        if lo is not None and hi is not None:
            return f"{kind} in {lo[1]}{lo[0]:g}, {hi[0]:g}{hi[1]}"
        if lo is not None:
            return f"{kind} {'>=' if lo[1] == '[' else '>'} {lo[0]:g}"
        if hi is not None:
            return f"{kind} {'<=' if hi[1] == ']' else '<'} {hi[0]:g}"
        return kind


def param(default: Any, *, gt: Optional[float] = None, ge: Optional[float] = None,
          lt: Optional[float] = None, le: Optional[float] = None, choices: Optional[tuple] = None) -> Any:
    """A config field with its default and its meaningful range (``Range``)."""
    return dataclasses.field(default=default, metadata={"range": Range(gt, ge, lt, le, choices)})


def field_types(cls: type) -> dict[str, type]:
    """{field name: type of its default} of a frozen config dataclass whose fields all have defaults."""
    out = {}
    for f in dataclasses.fields(cls):
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()  # type: ignore[misc]
        out[f.name] = type(default)
    return out


def field_ranges(cls: type) -> dict[str, Optional[Range]]:
    """{field name: its declared ``Range`` or None}."""
    return {f.name: f.metadata.get("range") for f in dataclasses.fields(cls)}


def _kind(typ: type) -> str:
    return {float: "a finite number", int: "an integer", bool: "true or false", str: "a string"}.get(
        typ, f"a {typ.__name__}")


def checked_value(name: str, typ: type, value: Any, rng: Optional[Range] = None) -> Any:
    """``value`` as a ``typ`` field would hold it: TypeError when it is of another type,
    ``ParamError`` when it is a non-finite float or outside ``rng``."""
    if typ is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if not isinstance(value, typ) or (typ is int and isinstance(value, bool)):
        raise ParamTypeError(name, typ.__name__, type(value).__name__)
    if typ is float and not math.isfinite(value):
        raise ParamError(name, rng.describe(_kind(typ)) if rng is not None else _kind(typ), value)
    if rng is not None and not rng.admits(value):
        raise ParamError(name, rng.describe(_kind(typ)), value)
    return value


def check_fields(config: Any) -> None:
    """Every field of the dataclass instance ``config`` against its type and declared range (call
    from ``__post_init__``)."""
    types = field_types(type(config))
    for f in dataclasses.fields(config):
        checked_value(f.name, types[f.name], getattr(config, f.name), f.metadata.get("range"))


def with_overrides(config: C, overrides: Mapping[str, Any]) -> C:
    """A copy of the frozen dataclass ``config`` with ``{field: value}`` applied (checked)."""
    types = field_types(type(config))
    ranges = field_ranges(type(config))
    changes = {}
    for name, value in overrides.items():
        if name not in types:
            raise KeyError(name)
        changes[name] = checked_value(name, types[name], value, ranges[name])
    return dataclasses.replace(config, **changes)


def from_dict(cls: type[C], data: Mapping[str, Any]) -> C:
    """``cls`` from a mapping of all or some of its fields (``dataclasses.asdict`` output)."""
    return with_overrides(cls(), data)
