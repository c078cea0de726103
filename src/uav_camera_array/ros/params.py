"""ROS parameters from the settings dataclasses, without rclpy.

Every node's parameters are the leaves of one or more settings dataclasses
(:func:`uav_camera_array.config.describe`). :func:`declarations` turns them into
what a ``ParameterDescriptor`` needs (type, description, range, read-only for
settings that cannot change while running); :class:`SettingsGroup` validates
the values a node was started with and each later change, with messages that
name the node and the parameter. :mod:`.common` does the rclpy side.
"""

from __future__ import annotations

import dataclasses
import typing
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

from ..config import ConfigError, describe, from_parameters, to_parameters

T = TypeVar("T")

# ROS parameter kinds (rcl_interfaces/ParameterType names without the prefix).
KINDS = (
    "bool",
    "integer",
    "double",
    "string",
    "bool_array",
    "integer_array",
    "double_array",
    "string_array",
)


@dataclass(frozen=True)
class Declaration:
    """One ROS parameter to declare."""

    name: str
    default: Any
    kind: str  # one of KINDS
    description: str
    min: float | None = None
    max: float | None = None
    choices: tuple | None = None
    dynamic: bool = False

    @property
    def read_only(self) -> bool:
        """Settings that cannot change at run time are declared read-only."""
        return not self.dynamic

    @property
    def constraints(self) -> str:
        """The ``additional_constraints`` text of the descriptor."""
        parts = []
        if self.choices is not None:
            parts.append("one of " + ", ".join(map(str, self.choices)))
        if self.min is not None:
            parts.append(f">= {self.min:g}")
        if self.max is not None:
            parts.append(f"<= {self.max:g}")
        parts.append("may change at run time" if self.dynamic else "fixed at start")
        return "; ".join(parts)


def _leaf_hint(cls: type, dotted: str) -> Any:
    hint: Any = cls
    for part in dotted.split("."):
        hints = typing.get_type_hints(hint)
        hint = hints[part]
    return hint


def _kind_of(hint: Any, default: Any) -> str:
    origin = typing.get_origin(hint)
    args = [a for a in typing.get_args(hint) if a is not type(None)]
    if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)) and args:
        return _kind_of(args[0], default)
    if hint is bool:
        return "bool"
    if hint is int:
        return "integer"
    if hint is float:
        return "double"
    if hint is str:
        return "string"
    if origin in (tuple, list, Sequence) or hint in (tuple, list):
        item = args[0] if args else None
        if item is None and default:
            item = type(default[0])
        return {bool: "bool_array", int: "integer_array", float: "double_array"}.get(
            item, "string_array"
        )
    # Fall back on the default's Python type.
    return {bool: "bool", int: "integer", float: "double"}.get(type(default), "string")


def declarations(cls: type, prefix: str = "") -> list[Declaration]:
    """What to declare for every leaf parameter of the settings class ``cls``.

    ``prefix`` (e.g. ``"selection."``) is put in front of every name.
    """
    out = []
    for info in describe(cls):
        kind = _kind_of(_leaf_hint(cls, info.name), info.default)
        default = info.default
        if kind == "double" and isinstance(default, int) and not isinstance(default, bool):
            default = float(default)
        if kind == "double_array":
            default = [float(v) for v in default]
        out.append(
            Declaration(
                name=prefix + info.name,
                default=list(default) if isinstance(default, tuple) else default,
                kind=kind,
                description=info.description,
                min=info.min,
                max=info.max,
                choices=info.choices,
                dynamic=info.dynamic,
            )
        )
    return out


class SettingsGroup(Generic[T]):
    """The parameters of one settings class under a name prefix, and their current value.

    ``load(values)`` builds the settings from the node's declared values at start;
    ``change(changes)`` validates a set of changed parameters against the current
    values and returns the new settings. Both raise :class:`ConfigError` naming
    ``source`` (the node) and the parameter.
    """

    def __init__(self, cls: type[T], source: str, prefix: str = "") -> None:
        self.cls = cls
        self.source = source
        self.prefix = prefix
        self.declarations = declarations(cls, prefix)
        self._by_name = {d.name: d for d in self.declarations}
        self.values: dict[str, Any] = {d.name: d.default for d in self.declarations}
        self.settings: T | None = None

    def owns(self, name: str) -> bool:
        return name in self._by_name

    def _build(self, values: Mapping[str, Any]) -> T:
        n = len(self.prefix)
        plain = {k[n:]: _plain(v) for k, v in values.items()}
        try:
            return from_parameters(self.cls, plain, self.source)
        except ConfigError as exc:
            if self.prefix:
                # Report the full ROS name (selection.policy, not policy).
                text = str(exc)
                head = f"{self.source}: "
                if text.startswith(head):
                    text = head + self.prefix + text[len(head) :]
                raise ConfigError(text) from exc
            raise

    def load(self, values: Mapping[str, Any]) -> T:
        """Settings from the declared values (missing names keep their defaults)."""
        merged = dict(self.values)
        merged.update({k: v for k, v in values.items() if k in self._by_name})
        self.settings = self._build(merged)
        self.values = merged
        return self.settings

    def change(self, changes: Mapping[str, Any]) -> T:
        """Validate and apply changed parameters of this group; returns the new settings.

        Raises :class:`ConfigError` for a read-only parameter or an invalid value;
        nothing is applied then.
        """
        mine = {k: v for k, v in changes.items() if k in self._by_name}
        for name in mine:
            if not self._by_name[name].dynamic:
                raise ConfigError(f"{self.source}: {name} cannot change while the node runs")
        merged = dict(self.values)
        merged.update(mine)
        settings = self._build(merged)
        self.values, self.settings = merged, settings
        return settings


def _plain(value: Any) -> Any:
    # rclpy hands arrays over as array.array or numpy arrays; from_parameters wants lists.
    if isinstance(value, str | bytes | bool | int | float) or value is None:
        return value
    if isinstance(value, Iterable):
        return [_plain(v) for v in value]
    return value


def check_disjoint(groups: Sequence[SettingsGroup]) -> None:
    """Raises :class:`ConfigError` if two groups of one node declare the same name."""
    seen: dict[str, str] = {}
    for g in groups:
        for d in g.declarations:
            if d.name in seen:
                raise ConfigError(
                    f"{g.source}: parameter {d.name} is declared by both {seen[d.name]} and {g.cls.__name__}"
                )
            seen[d.name] = g.cls.__name__


def yaml_section(node: str, groups: Sequence[Any]) -> dict[str, Any]:
    """``{node: {ros__parameters: ...}}`` of settings objects (for writing config files)."""
    params: dict[str, Any] = {}
    for obj in groups:
        if dataclasses.is_dataclass(obj):
            params.update(to_parameters(obj))
    return {node: {"ros__parameters": params}}
