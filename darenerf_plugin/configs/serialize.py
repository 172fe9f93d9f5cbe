"""Config <-> JSON without pickle or code execution.

A saved config is plain JSON. Polymorphic components (a plane parameterisation, a field, a dataparser ...) are
written with a ``"_type"`` key holding the name under which their config class is registered in an entry-point
group; loading resolves that name through the registry only, never through an import path taken from the file.
Everything else is rebuilt from the dataclass type annotations, so a tampered file can at worst produce a config
error, never run code.
"""

from __future__ import annotations

import dataclasses
import enum
import json
import types
import typing
from pathlib import Path
from typing import Any, Literal, Union, get_args, get_origin, get_type_hints

from darenerf_plugin.errors import ConfigError

TYPE_KEY = "_type"
SAVED_BEFORE_ATTR = "SAVED_BEFORE_DEFAULTS"
"""Name of an optional class attribute of a config dataclass: a dict from field name to the value a saved config
that lacks the field meant, for a field whose default changed after runs without it were written. Without the
entry such a config would take today's default and rebuild the run differently from how it trained."""


def _component_name(cls: type) -> str | None:
    from darenerf_plugin import registry  # lazy: the registry imports configs

    return registry.component_name_of(cls)


def _component_class(name: str, base: type, where: str) -> type:
    from darenerf_plugin import registry

    cls = registry.component_class(name)
    if cls is None:
        raise ConfigError(f"{where}: unknown component {name!r} (is the plugin that registers it installed?)")
    if not (isinstance(cls, type) and issubclass(cls, base)):
        raise ConfigError(f"{where}: component {name!r} is a {cls.__name__}, expected a {base.__name__}")
    return cls


def _declared_classes(tp: Any) -> tuple[type, ...] | None:
    """The classes a field annotation admits (the members of a union), or None when it names no class."""
    if get_origin(tp) is typing.Annotated:
        return _declared_classes(get_args(tp)[0])
    if _is_union(tp):
        out: list[type] = []
        for arg in get_args(tp):
            cls = _declared_classes(arg)
            if cls is None:
                return None
            out += cls
        return tuple(out)
    return (tp,) if isinstance(tp, type) else None


def to_dict(cfg: Any, declared: Any = None, where: str = "config") -> Any:
    """Turn a config dataclass (recursively) into JSON-compatible values.

    Raises:
        ConfigError: for a config of a class that its field's annotation does not name (a subclass: a
            polymorphic component) and that no ``darenerf.*`` entry point registers. Its saved form could not be
            rebuilt (loading would silently make the annotated base class), so the run refuses to start.
    """
    if dataclasses.is_dataclass(cfg) and not isinstance(cfg, type):
        out: dict[str, Any] = {}
        cls = type(cfg)
        name = _component_name(cls)
        if name is not None:
            out[TYPE_KEY] = name
        else:
            allowed = _declared_classes(declared) if declared is not None else None
            if allowed is not None and cls not in allowed:
                raise ConfigError(
                    f"{where}: {cls.__module__}.{cls.__qualname__} is not registered in any darenerf.* entry-point "
                    f"group, so a saved config cannot name it; register it (e.g. [project.entry-points."
                    f"\"darenerf.fields\"]) and reinstall the package that provides it")
        try:
            hints = get_type_hints(cls, include_extras=True)
        except Exception:  # an annotation that cannot be resolved at run time: no class check below it
            hints = {}
        for f in dataclasses.fields(cfg):
            out[f.name] = to_dict(getattr(cfg, f.name), hints.get(f.name), f"{where}.{f.name}")
        return out
    if isinstance(cfg, Path):
        return str(cfg)
    if isinstance(cfg, enum.Enum):
        return cfg.value
    if isinstance(cfg, (list, tuple)):
        return [to_dict(v, where=f"{where}[{i}]") for i, v in enumerate(cfg)]
    if isinstance(cfg, dict):
        return {str(k): to_dict(v, where=f"{where}.{k}") for k, v in cfg.items()}
    if cfg is None or isinstance(cfg, (bool, int, float, str)):
        return cfg
    raise ConfigError(f"cannot serialise config value of type {type(cfg).__name__}: {cfg!r}")


def _is_union(tp: Any) -> bool:
    return get_origin(tp) in (Union, types.UnionType)


def from_dict(tp: Any, value: Any, where: str = "config") -> Any:
    """Rebuild a value of annotated type ``tp`` from :func:`to_dict` output."""
    if tp is Any:
        return value
    if _is_union(tp):
        args = get_args(tp)
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return from_dict(arg, value, where)
            except ConfigError as exc:
                errors.append(str(exc))
        raise ConfigError(f"{where}: value {value!r} matches no option of {tp}: {'; '.join(errors)}")
    origin = get_origin(tp)
    if origin is Literal:
        if value not in get_args(tp):
            raise ConfigError(f"{where}: {value!r} is not one of {list(get_args(tp))}")
        return value
    if origin is typing.Annotated:
        return from_dict(get_args(tp)[0], value, where)
    if origin in (tuple,):
        args = get_args(tp)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where}: expected a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(from_dict(args[0], v, f"{where}[{i}]") for i, v in enumerate(value))
        if len(args) != len(value):
            raise ConfigError(f"{where}: expected {len(args)} items, got {len(value)}")
        return tuple(from_dict(a, v, f"{where}[{i}]") for i, (a, v) in enumerate(zip(args, value)))
    if origin in (list,):
        (arg,) = get_args(tp) or (Any,)
        if not isinstance(value, list):
            raise ConfigError(f"{where}: expected a list, got {value!r}")
        return [from_dict(arg, v, f"{where}[{i}]") for i, v in enumerate(value)]
    if origin in (dict,):
        key_t, val_t = get_args(tp) or (str, Any)
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected an object, got {value!r}")
        return {k: from_dict(val_t, v, f"{where}.{k}") for k, v in value.items()}
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected an object for {tp.__name__}, got {value!r}")
        cls = tp
        if TYPE_KEY in value:
            cls = _component_class(value[TYPE_KEY], tp, where)
        hints = get_type_hints(cls)
        kwargs = {}
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(value) - names - {TYPE_KEY}
        if unknown:
            raise ConfigError(f"{where}: unknown field(s) {sorted(unknown)} for {cls.__name__}")
        saved_before = getattr(cls, SAVED_BEFORE_ATTR, {})
        for f in dataclasses.fields(cls):
            if f.name in value:
                kwargs[f.name] = from_dict(hints[f.name], value[f.name], f"{where}.{f.name}")
            elif f.name in saved_before:
                kwargs[f.name] = saved_before[f.name]
        try:
            return cls(**kwargs)
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"{where}: {exc}") from None
    if tp is Path:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a path string, got {value!r}")
        return Path(value)
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        return tp(value)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true/false, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return value
    if tp is type(None):
        if value is not None:
            raise ConfigError(f"{where}: expected null, got {value!r}")
        return None
    raise ConfigError(f"{where}: unsupported annotation {tp!r}")


def save_json(cfg: Any, path: Path) -> None:
    """Write ``cfg`` as indented JSON (atomically: temporary file, then rename)."""
    from darenerf_plugin.utils.io import atomic_write_text

    atomic_write_text(path, json.dumps(to_dict(cfg), indent=2, sort_keys=False) + "\n")


def read_json(path: Path) -> Any:
    """The JSON in a saved config file, undecoded (the errors name the file)."""
    try:
        return json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise ConfigError(f"{path}: no saved config (is this a run folder?)") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: not valid JSON ({exc})") from None


def load_json(tp: type, path: Path) -> Any:
    """Read a config of type ``tp`` written by :func:`save_json`."""
    return from_dict(tp, read_json(path), where=str(path))
