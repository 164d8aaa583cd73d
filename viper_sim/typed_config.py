"""One config style: a config is a frozen dataclass tree; :func:`from_dict` builds it.

Every config in the project (training, missions, gains, worlds, networks) is a
``@dataclass(frozen=True)`` whose fields carry their type annotation and, where a
number has a range, ``field(metadata=bounds(...))``. :func:`from_dict` turns the
mapping read from YAML into that tree and refuses, in one sentence naming the dotted
path of the field (``train.yaml: sac.batch_size``), unknown keys, wrong types, NaN or
infinite numbers and out-of-range values. :func:`to_dict` gives the mapping back (for
writing a config next to its outputs).

A config built in code (not read from a file) is checked the same way when its class derives
from :class:`Checked`: the bounds and ``Literal`` choices of its fields hold on construction, so
there is no ``validate()`` to remember; rules across fields go in its ``__post_init__`` (after
``super().__post_init__()``).

Supported annotations: ``int``, ``float`` (ints accepted), ``bool``, ``str``,
``Optional[X]`` / ``X | None``, ``Literal[...]``, ``tuple[X, ...]``, ``tuple[X, Y]``,
``list[X]``, ``dict[str, X]``, nested dataclasses, and unions of those tried in order.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import types
import typing
from pathlib import Path
from typing import Any, Literal, Union

import yaml

from viper_sim.errors import ConfigError

_MISSING = dataclasses.MISSING


def bounds(lo: float | None = None, hi: float | None = None, *, lo_open: bool = False, hi_open: bool = False,
           doc: str = "") -> dict:
    """Field metadata: the value (or every element of a sequence) must lie in [lo, hi] (or open ends)."""
    return {"bounds": (lo, hi, lo_open, hi_open), "doc": doc}


def bounds_text(meta) -> str:
    """The range a field's :func:`bounds` metadata allows, as errors word it (``in [1, 16]``, ``>= 0``)."""
    return _range_text(*meta["bounds"])


def _range_text(lo, hi, lo_open, hi_open) -> str:
    if lo is not None and hi is not None:
        return f"in {'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"
    if lo is not None:
        return f"{'>' if lo_open else '>='} {lo:g}"
    return f"{'<' if hi_open else '<='} {hi:g}"


def _type_name(tp) -> str:
    origin = typing.get_origin(tp)
    if tp is type(None):
        return "null"
    if origin is Literal:
        return " or ".join(repr(a) for a in typing.get_args(tp))
    if origin in (Union, types.UnionType):
        return " or ".join(_type_name(a) for a in typing.get_args(tp))
    if origin in (tuple, list):
        return "a list"
    if origin is dict:
        return "a mapping"
    if dataclasses.is_dataclass(tp):
        return "a mapping"
    return {int: "an integer", float: "a number", bool: "true or false", str: "a string"}.get(tp, str(tp))


def _check_bounds(value, meta, where: str):
    b = meta.get("bounds") if meta else None
    if b is None:
        return
    lo, hi, lo_open, hi_open = b
    items = value if isinstance(value, (tuple, list)) else (value,)
    for v in items:
        if not isinstance(v, (int, float)) or isinstance(v, bool):
            continue
        bad = (lo is not None and (v < lo or (lo_open and v == lo))) or (
            hi is not None and (v > hi or (hi_open and v == hi)))
        if bad:
            raise ConfigError(f"{where} must be {_range_text(lo, hi, lo_open, hi_open)}, got {v!r}.")


@functools.lru_cache(maxsize=None)
def _field_checks(cls) -> tuple:
    """(name, Literal choices or None, field metadata) of each field of ``cls`` that has something to check."""
    hints = typing.get_type_hints(cls)
    out = []
    for f in dataclasses.fields(cls):
        tp = hints.get(f.name)
        choices = typing.get_args(tp) if typing.get_origin(tp) is Literal else None
        if choices is not None or (f.metadata and f.metadata.get("bounds")):
            out.append((f.name, choices, f.metadata))
    return tuple(out)


def check_fields(obj, what: str) -> None:
    """The bounds (finite numbers in range) and ``Literal`` choices of a config's fields; ``what`` names the
    config in the message (``IMU noise gyro_density must be >= 0, got -1.0.``)."""
    for name, choices, meta in _field_checks(type(obj)):
        value = getattr(obj, name)
        where = f"{what} {name}"
        if choices is not None and not any(value == c and type(value) is type(c) for c in choices):
            raise ConfigError(f"{where} must be one of {', '.join(repr(c) for c in choices)}; got {value!r}.")
        items = value if isinstance(value, (tuple, list)) else (value,)
        if meta.get("bounds") and any(isinstance(v, float) and not math.isfinite(v) for v in items):
            raise ConfigError(f"{where} must be a finite number, got {value!r}.")
        _check_bounds(value, meta, where)


class Checked:
    """Base of a config dataclass checked on construction (:func:`check_fields`); ``WHAT`` names it in errors."""

    WHAT: typing.ClassVar[str] = ""

    def __post_init__(self) -> None:
        check_fields(self, self.WHAT or type(self).__name__)


# the words YAML 1.1 reads as True / False
_YAML_BOOL_WORDS = {True: ("true", "yes", "on", "y"), False: ("false", "no", "off", "n")}


def _convert(tp, value, where: str, meta=None):
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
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
                return _convert(a, value, where, meta)
            except ConfigError as exc:
                errors.append(exc)
        if len(errors) == 1:
            raise errors[0]
        raise ConfigError(f"{where} must be {_type_name(tp)}, got {value!r}.")
    if origin is Literal:
        if any(value == a and type(value) is type(a) for a in args):
            return value
        if isinstance(value, bool):  # YAML 1.1 read a word choice as a boolean (attitude: true, noise: off)
            words = [a for a in args if isinstance(a, str) and a.lower() in _YAML_BOOL_WORDS[value]]
            if len(words) == 1:
                return words[0]
        raise ConfigError(f"{where} must be one of {', '.join(repr(a) for a in args)}; got {value!r}.")
    if dataclasses.is_dataclass(tp):
        return from_dict(tp, value, where)
    if tp is bool:
        if isinstance(value, bool):
            return value
        raise ConfigError(f"{where} must be true or false, got {value!r}.")
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer() and math.isfinite(value):
                value = int(value)
            else:
                raise ConfigError(f"{where} must be an integer, got {value!r}.")
        _check_bounds(value, meta, where)
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where} must be a number, got {value!r}.")
        value = float(value)
        if not math.isfinite(value):
            raise ConfigError(f"{where} must be a finite number, got {value!r}.")
        _check_bounds(value, meta, where)
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where} must be a string, got {value!r}.")
        return value
    if origin in (tuple, list):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where} must be a list, got {value!r}.")
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(value) != len(args):
                raise ConfigError(f"{where} must be a list of {len(args)} items, got {value!r}.")
            out = [_convert(a, v, f"{where}[{i}]") for i, (a, v) in enumerate(zip(args, value))]
        else:
            item = args[0] if args else Any
            out = [_convert(item, v, f"{where}[{i}]") for i, v in enumerate(value)]
        _check_bounds(out, meta, where)
        return tuple(out) if origin is tuple else out
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{where} must be a mapping, got {value!r}.")
        kt, vt = args if args else (Any, Any)
        return {_convert(kt, k, f"{where}"): _convert(vt, v, f"{where}.{k}") for k, v in value.items()}
    if isinstance(tp, type) and isinstance(value, tp):
        return value
    raise ConfigError(f"{where} must be {_type_name(tp)}, got {value!r}.")


def from_dict(cls, data, where: str = "config"):
    """Build the frozen dataclass ``cls`` from a mapping; every problem is one ConfigError naming the field.

    ``where`` prefixes every field path (use the file name, e.g. ``"mission.yaml"``).
    Missing keys take the field's default; a field without a default is required. For a nested
    dataclass field whose default is an instance, the keys missing from its mapping take that
    instance's values (a group's own defaults).
    The dataclass's own ``__post_init__`` may raise ConfigError for cross-field rules.
    """
    if data is None:
        data = {}
    if isinstance(data, cls):
        return data
    if not isinstance(data, dict):
        raise ConfigError(f"{where} must be a mapping of settings, got {data!r}.")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = [k for k in data if k not in fields]
    if unknown:
        raise ConfigError(f"{_join(where, unknown[0])} is not a known setting; "
                          f"expected one of {', '.join(sorted(fields))}.")
    kwargs = {}
    for name, f in fields.items():
        path = _join(where, name)
        if name in data:
            value = data[name]
            group_default = _group_default(f, hints[name])
            if group_default is not None and isinstance(value, dict):
                # A group's missing settings keep the group's own default, not the class's.
                value = {**to_dict(group_default), **value}
            kwargs[name] = _convert(hints[name], value, path, f.metadata)
        elif f.default is _MISSING and f.default_factory is _MISSING:
            raise ConfigError(f"{path} is required ({_type_name(hints[name])}).")
    try:
        return cls(**kwargs)
    except ConfigError as exc:
        msg = str(exc)
        raise ConfigError(msg if msg.startswith(where) else f"{where}: {msg}") from None
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{where}: {exc}.") from None


def _group_default(f: dataclasses.Field, tp):
    """The default instance of a nested-dataclass field (``default_factory=lambda: Net(embed_dim=64)``), else None."""
    if not dataclasses.is_dataclass(tp):
        return None
    if f.default_factory is not _MISSING:
        default = f.default_factory()
    elif f.default is not _MISSING:
        default = f.default
    else:
        return None
    return default if dataclasses.is_dataclass(default) else None


def _join(where: str, name) -> str:
    if where.endswith((".yaml", ".yml", ".json")):
        return f"{where}: {name}"
    return f"{where}.{name}"


def to_dict(obj) -> Any:
    """The plain mapping of a dataclass tree (tuples become lists), ready for YAML or JSON."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (list, tuple)):
        return [to_dict(v) for v in obj]
    if isinstance(obj, dict):
        return {k: to_dict(v) for k, v in obj.items()}
    if isinstance(obj, Path):
        return str(obj)
    return obj


def read_yaml_mapping(path: str | Path, what: str = "config") -> dict:
    """A YAML file's top-level mapping (safe_load); one ConfigError for missing, binary, invalid or non-mapping
    files."""
    path = Path(path)
    if not path.exists():
        raise ConfigError(f"{path}: no such {what} file.")
    if not path.is_file():
        raise ConfigError(f"{path}: expected a {what} file, found a directory.")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not a text file (expected YAML).") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot be read ({exc.strerror}).") from None
    try:
        raw = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML ({str(exc).splitlines()[0]}).") from None
    if raw is None:
        raw = {}
    if not isinstance(raw, dict):
        raise ConfigError(f"{path}: expected a mapping of settings at the top level, got {type(raw).__name__}.")
    return raw


def replace_path(obj, dotted: str, value):
    """A copy of the dataclass tree with the field at ``dotted`` (``a.b.c``) set to ``value``, re-validated."""
    data = to_dict(obj)
    node = data
    keys = dotted.split(".")
    for k in keys[:-1]:
        if not isinstance(node, dict) or k not in node:
            raise ConfigError(f"{dotted}: {k!r} is not a known setting.")
        if node[k] is None:
            node[k] = {}
        node = node[k]
    if not isinstance(node, dict):
        raise ConfigError(f"{dotted}: {keys[-2]!r} is not a group of settings.")
    node[keys[-1]] = value
    return from_dict(type(obj), data, "config")
