"""Typed, frozen, strict configuration: overrides by field name with type checks.

One rule for every frozen config dataclass of the project (``wire.physics.Physics``, the brain's
parameter groups in ``agent.core.params``): an override names an existing field and carries a
value of that field's type (an int is accepted for a float, a bool never for an int). A
violation raises ``KeyError(name)`` or ``TypeError`` naming the field, so loaders can turn it
into an error that names the file and the key.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Mapping, TypeVar

C = TypeVar("C")


def field_types(cls: type) -> dict[str, type]:
    """{field name: type of its default} of a frozen config dataclass whose fields all have defaults."""
    default = cls()
    return {f.name: type(getattr(default, f.name)) for f in dataclasses.fields(cls)}


def checked_value(name: str, typ: type, value: Any) -> Any:
    """``value`` as a ``typ`` field would hold it; TypeError when it is of another type."""
    if typ is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if not isinstance(value, typ) or (typ is int and isinstance(value, bool)):
        raise TypeError(f"{name}: expected {typ.__name__}, got {type(value).__name__}")
    return value


def with_overrides(config: C, overrides: Mapping[str, Any]) -> C:
    """A copy of the frozen dataclass ``config`` with ``{field: value}`` applied (checked)."""
    types = field_types(type(config))
    changes = {}
    for name, value in overrides.items():
        if name not in types:
            raise KeyError(name)
        changes[name] = checked_value(name, types[name], value)
    return dataclasses.replace(config, **changes)


def from_dict(cls: type[C], data: Mapping[str, Any]) -> C:
    """``cls`` from a mapping of all or some of its fields (``dataclasses.asdict`` output)."""
    return with_overrides(cls(), data)
