"""ROS 2 parameter files as the one source of truth for every stage's settings.

``config/*.yaml`` are ordinary ROS 2 parameter files
(``node_name: {ros__parameters: {...}}``, ``/**`` for every node). The live nodes
get them through ``--params-file``; the offline commands read the same files with
:func:`load_parameters`. Each stage describes its settings as a frozen dataclass
whose fields are made with :func:`param` (default, description, range, whether it
may change at run time); :func:`from_parameters` validates a parameter dict
against it, and :func:`describe` lists the dotted names the ROS nodes declare.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import yaml

from .errors import UserError


class ConfigError(UserError, ValueError):
    """A parameter file or value is unusable; the message names the file and parameter.

    ``parameter``: the dotted name of the offending parameter, when there is one
    (:func:`located` then finds the file that set it).
    """

    def __init__(self, message: str, parameter: str | None = None) -> None:
        super().__init__(message)
        self.parameter = parameter


T = TypeVar("T")

_META = "uav_camera_array.param"


@dataclass(frozen=True)
class ParamInfo:
    """What a node needs to declare one parameter."""

    name: str  # dotted, e.g. "spot.threshold"
    default: Any
    description: str
    min: float | None = None
    max: float | None = None
    choices: tuple | None = None
    dynamic: bool = False


def param(
    default: Any,
    description: str,
    *,
    min: float | None = None,  # noqa: A002 - mirrors ROS ParameterDescriptor ranges
    max: float | None = None,  # noqa: A002
    choices: Sequence | None = None,
    dynamic: bool = False,
) -> Any:
    """A dataclass field carrying a documented, range-checked parameter.

    List defaults become tuples (the dataclasses are frozen and hashable, and a
    value read from a file is a tuple too); nested parameter groups are
    dataclasses used as the default.
    """
    meta = {
        _META: {
            "description": description,
            "min": min,
            "max": max,
            "choices": tuple(choices) if choices is not None else None,
            "dynamic": dynamic,
        }
    }
    if isinstance(default, list):
        default = tuple(default)
    if isinstance(default, dict):
        return dataclasses.field(default_factory=lambda: dict(default), metadata=meta)
    if dataclasses.is_dataclass(default):
        return dataclasses.field(default_factory=lambda: default, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


class _UniqueKeyLoader(yaml.SafeLoader):
    """Safe loader that refuses duplicate keys (PyYAML keeps the last one silently)."""


def _construct_mapping(
    loader: _UniqueKeyLoader, node: yaml.MappingNode, deep: bool = False
) -> dict:
    seen = set()
    for key_node, _ in node.value:
        key = loader.construct_object(key_node, deep=deep)
        if key in seen:
            raise yaml.constructor.ConstructorError(
                None, None, f"duplicate key {key!r}", key_node.start_mark
            )
        seen.add(key)
    return loader.construct_mapping(node, deep=deep)


_UniqueKeyLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping)


def load_yaml(text: str) -> Any:
    """``yaml.safe_load`` that refuses a key repeated in one mapping (a typo, not a value).

    Raises ``yaml.YAMLError`` (the duplicate's line in its mark) like ``safe_load``.
    """
    return yaml.load(text, Loader=_UniqueKeyLoader)  # noqa: S506 - a SafeLoader subclass


def yaml_problem(exc: yaml.YAMLError) -> str:
    """One line for a YAML syntax error: `` (line N): problem`` (PyYAML's first line when it has no mark).

    For the messages ``<file>: not valid YAML<this>`` of every YAML reader
    (parameter files, calibration, scenarios).
    """
    mark = getattr(exc, "problem_mark", None)
    where = f" (line {mark.line + 1})" if mark is not None else ""
    problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
    return f"{where}: {problem}"


def load_parameter_files(paths: Iterable[str | Path]) -> dict[str, dict[str, Any]]:
    """Read ROS 2 parameter files; returns ``{node_name: ros__parameters}``.

    Later files override earlier ones key by key. Node names keep their leading
    slash-less form (``/detector`` and ``detector`` are the same node).
    """
    merged: dict[str, dict[str, Any]] = {}
    for path in _expand(paths):
        try:
            doc = load_yaml(path.read_text())
        except OSError as exc:
            raise ConfigError(f"{path}: cannot read: {exc.strerror or exc}") from exc
        except yaml.YAMLError as exc:
            raise ConfigError(f"{path}: not valid YAML{yaml_problem(exc)}") from exc
        if doc is None:
            continue
        if not isinstance(doc, dict):
            raise ConfigError(
                f"{path}: expected a mapping of node names to {{ros__parameters: ...}}"
            )
        for node, body in doc.items():
            if not isinstance(body, dict) or "ros__parameters" not in body:
                raise ConfigError(f"{path}: {node}: expected a 'ros__parameters' mapping")
            params = body["ros__parameters"] or {}
            if not isinstance(params, dict):
                raise ConfigError(f"{path}: {node}.ros__parameters: expected a mapping")
            key = str(node).lstrip("/")
            merged[key] = _deep_merge(merged.get(key, {}), params)
    return merged


def parameter_origin(paths: Iterable[str | Path], node_name: str, dotted: str) -> Path | None:
    """The parameter file whose value of ``dotted`` node ``node_name`` gets (None: none sets it).

    As :func:`load_parameters` merges: the last file whose node section sets it,
    else the last whose ``/**`` section does.
    """
    node = node_name.lstrip("/")
    own = shared = None
    for path in _expand(paths):
        sections = load_parameter_files([path])
        if dotted in flatten(sections.get(node, {})):
            own = path
        if dotted in flatten(sections.get("**", {})):
            shared = path
    return own or shared


def located(exc: ConfigError, paths: Iterable[str | Path], node_name: str) -> ConfigError:
    """``exc`` with the file that set its parameter in front (``exc`` itself if none did)."""
    name = getattr(exc, "parameter", None)
    if not name:
        return exc
    origin = parameter_origin(paths, node_name, name)
    if origin is None or str(exc).startswith(str(origin)):
        return exc
    return ConfigError(f"{origin}: {exc}", parameter=name)


def load_parameters(paths: Iterable[str | Path], node_name: str) -> dict[str, Any]:
    """The parameters a node named ``node_name`` would get from these files.

    ``/**`` (every node) applies first, then the node's own section.
    """
    return node_parameters(load_parameter_files(paths), node_name)


def node_parameters(files: Mapping[str, Mapping[str, Any]], node_name: str) -> dict[str, Any]:
    """:func:`load_parameters` from files already read by :func:`load_parameter_files`."""
    out = _deep_merge({}, files.get("**", {}))
    return _deep_merge(out, files.get(node_name.lstrip("/"), {}))


def from_parameters(
    cls: type[T], params: Mapping[str, Any] | None, source: str = "parameters"
) -> T:
    """Build the dataclass ``cls`` from a (nested or dotted) parameter mapping.

    Unknown names, wrong types and out-of-range values raise :class:`ConfigError`
    naming ``source`` and the dotted parameter name.
    """
    return _build(cls, unflatten(dict(params or {})), source, prefix="")


def to_parameters(obj: Any) -> dict[str, Any]:
    """Nested plain-dict form of a parameter dataclass (for writing YAML or reports)."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value):
            value = to_parameters(value)
        elif isinstance(value, tuple):
            value = list(value)
        out[f.name] = value
    return out


def describe(cls: type, prefix: str = "") -> list[ParamInfo]:
    """Every leaf parameter of ``cls`` with its dotted name, for ROS declaration."""
    infos: list[ParamInfo] = []
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        name = f"{prefix}{f.name}"
        default = _default_of(f)
        if dataclasses.is_dataclass(hints.get(f.name)) or dataclasses.is_dataclass(default):
            sub = (
                hints.get(f.name) if dataclasses.is_dataclass(hints.get(f.name)) else type(default)
            )
            infos.extend(describe(sub, prefix=name + "."))
            continue
        meta = f.metadata.get(_META, {})
        infos.append(
            ParamInfo(
                name=name,
                default=list(default) if isinstance(default, tuple) else default,
                description=meta.get("description", ""),
                min=meta.get("min"),
                max=meta.get("max"),
                choices=meta.get("choices"),
                dynamic=bool(meta.get("dynamic", False)),
            )
        )
    return infos


def flatten(params: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"a": {"b": 1}}`` -> ``{"a.b": 1}`` (ROS 2 parameter names)."""
    out: dict[str, Any] = {}
    for key, value in params.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            out.update(flatten(value, name + "."))
        else:
            out[name] = value
    return out


def unflatten(params: Mapping[str, Any]) -> dict[str, Any]:
    """``{"a.b": 1}`` -> ``{"a": {"b": 1}}``; nested input passes through."""
    out: dict[str, Any] = {}
    for key, value in params.items():
        parts = str(key).split(".")
        node = out
        for part in parts[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError(f"parameter {key}: '{part}' is both a value and a group")
        if isinstance(value, Mapping):
            value = unflatten(value)
            if isinstance(node.get(parts[-1]), dict):
                value = _deep_merge(node[parts[-1]], value)
        node[parts[-1]] = value
    return out


# --------------------------------------------------------------------------- internals


def _expand(paths: Iterable[str | Path]) -> list[Path]:
    out: list[Path] = []
    for p in paths:
        path = Path(p)
        if path.is_dir():
            out.extend(sorted(path.glob("*.yaml")))
        elif path.exists():
            out.append(path)
        else:
            raise ConfigError(f"{path}: no such parameter file or directory")
    return out


def _deep_merge(base: dict[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), dict):
            out[key] = _deep_merge(out[key], value)
        else:
            out[key] = value
    return out


def _default_of(f: dataclasses.Field) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
        return f.default_factory()  # type: ignore[misc]
    return None


def _build(cls: type, params: dict[str, Any], source: str, prefix: str) -> Any:
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(params) - names)
    if unknown:
        raise ConfigError(
            f"{source}: unknown parameter {prefix}{unknown[0]} (known: {', '.join(sorted(names))})",
            parameter=f"{prefix}{unknown[0]}",
        )
    kwargs: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if f.name not in params:
            continue
        name = f"{prefix}{f.name}"
        value = params[f.name]
        hint = hints.get(f.name)
        if dataclasses.is_dataclass(hint):
            if not isinstance(value, Mapping):
                raise ConfigError(
                    f"{source}: {name}: expected a group of parameters", parameter=name
                )
            kwargs[f.name] = _build(hint, dict(value), source, name + ".")
            continue
        try:
            value = _coerce(value, hint, f"{source}: {name}")
            _check_range(value, f.metadata.get(_META, {}), f"{source}: {name}")
        except ConfigError as exc:
            exc.parameter = exc.parameter or name
            raise
        kwargs[f.name] = value
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as exc:
        if isinstance(exc, ConfigError):
            raise
        raise ConfigError(f"{source}: {prefix.rstrip('.') or cls.__name__}: {exc}") from exc


def _coerce(value: Any, hint: Any, where: str) -> Any:
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _coerce(value, arg, where)
            except ConfigError as exc:
                errors.append(str(exc))
        raise ConfigError(errors[0] if errors else f"{where}: unusable value {value!r}")
    if hint is Any or hint is None:
        return value
    if hint is bool:
        if isinstance(value, bool):
            return value
        raise ConfigError(f"{where}: expected true or false, got {value!r}")
    if hint is int:
        if (
            isinstance(value, bool)
            or not isinstance(value, int | float)
            or float(value) != int(value)
        ):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return int(value)
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        value = float(value)
        if value != value or value in (float("inf"), float("-inf")):
            raise ConfigError(f"{where}: expected a finite number, got {value!r}")
        return value
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return value
    if origin in (tuple, list, Sequence) or hint in (tuple, list):
        if isinstance(value, str) or not isinstance(value, Sequence):
            raise ConfigError(f"{where}: expected a list, got {value!r}")
        item = args[0] if args else Any
        return tuple(_coerce(v, item, f"{where}[{i}]") for i, v in enumerate(value))
    return value


def _check_range(value: Any, meta: Mapping[str, Any], where: str) -> None:
    choices = meta.get("choices")
    if choices is not None and value not in choices:
        raise ConfigError(f"{where}: {value!r} is not one of {', '.join(map(repr, choices))}")
    items = value if isinstance(value, tuple) else (value,)
    lo, hi = meta.get("min"), meta.get("max")
    for v in items:
        if isinstance(v, bool) or not isinstance(v, int | float):
            continue
        if lo is not None and v < lo:
            raise ConfigError(f"{where}: {v} is below the minimum {lo}")
        if hi is not None and v > hi:
            raise ConfigError(f"{where}: {v} is above the maximum {hi}")
