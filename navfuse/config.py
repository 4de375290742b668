"""Recordable settings: nested dataclasses to and from plain dicts, JSON and TOML.

Every settings class of navfuse is a dataclass whose fields are numbers,
strings, booleans, tuples, dicts or other settings dataclasses. This module
turns any of them into a plain dict (:func:`to_dict`, what ``config.json``
holds) and back (:func:`from_dict`), so that what a run used can be written in
full and read again to the same object: ``from_dict(C, to_dict(c)) == c``.

Reading is strict: an unknown key, a value of the wrong type or a nested table
where a number belongs is a :class:`ConfigError` naming the key's path
(``navigator.imu.accel_noise_mps2_rthz``). A partial dict is fine: what it does
not name keeps its default. A class may define ``from_config(value)`` (a
classmethod) to accept other spellings of itself (an IMU grade by name), and
``from_table(data, where)`` with ``config_dict()`` for a table whose keys are
not its fields (the settings of each registered fix source, by name).

The run configuration itself (:class:`navfuse.pipeline.config.RunConfig`)
nests the settings of the rooms above this one, so it lives with the pipeline.
"""
from __future__ import annotations

import dataclasses
import json
import math
import typing
from pathlib import Path
from typing import Any

try:  # Python 3.11+; tomli is the same parser for 3.10
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - Python 3.10
    import tomli as tomllib


class ConfigError(ValueError):
    """A settings file or dict that cannot be used; the text names the key (and the file) and what was expected."""


def to_dict(obj) -> Any:
    """A settings dataclass (or a value inside one) as plain JSON-ready data; tuples become lists."""
    if hasattr(obj, "config_dict") and not isinstance(obj, type):
        return to_dict(obj.config_dict())
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (list, tuple)):
        return [to_dict(x) for x in obj]
    if isinstance(obj, dict):
        return {str(k): to_dict(v) for k, v in obj.items()}
    return obj


def from_dict(cls, data, where: str = ""):
    """An instance of the dataclass ``cls`` from ``data`` (a dict, or what ``cls.from_config`` accepts)."""
    custom = getattr(cls, "from_config", None)
    if custom is not None and not isinstance(data, dict):
        try:
            return custom(data)
        except (TypeError, ValueError) as e:
            raise ConfigError(f"{where or cls.__name__}: {e}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{where or cls.__name__}: expected a table of settings, got {_kind(data)}")
    table = getattr(cls, "from_table", None)
    if table is not None:
        return table(data, where)
    return cls(**field_values(cls, data, where))


def field_values(cls, data: dict, where: str = "", extra: tuple = ()) -> dict:
    """The constructor arguments of the dataclass ``cls`` that ``data`` names, checked; keys in ``extra`` are
    left for the caller, any other unknown key is an error."""
    hints = typing.get_type_hints(cls)
    fields = {f.name for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - fields - set(extra))
    if unknown:
        known = ", ".join(sorted(fields | set(extra)))
        raise ConfigError(f"{_join(where, unknown[0])}: unknown setting (known here: {known})")
    return {name: _value(hints[name], v, _join(where, name)) for name, v in data.items() if name in fields}


def _value(hint, v, where: str):
    """``v`` checked against the type ``hint`` (and converted: lists to tuples, ints to floats)."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin is typing.Union:
        if v is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        return _value(inner[0], v, where) if len(inner) == 1 else v
    if dataclasses.is_dataclass(hint):
        return from_dict(hint, v, where)
    if hint is bool:
        if not isinstance(v, bool):
            raise ConfigError(f"{where}: expected true or false, got {_kind(v)}")
        return v
    if hint is int:
        if isinstance(v, bool) or not isinstance(v, int):
            raise ConfigError(f"{where}: expected a whole number, got {_kind(v)}")
        return v
    if hint is float:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ConfigError(f"{where}: expected a number, got {_kind(v)}")
        if not math.isfinite(v):
            raise ConfigError(f"{where}: expected a finite number, got {v}")
        return float(v)
    if hint is str:
        if not isinstance(v, str):
            raise ConfigError(f"{where}: expected a string, got {_kind(v)}")
        return v
    if hint is tuple or origin is tuple:
        if not isinstance(v, (list, tuple)):
            raise ConfigError(f"{where}: expected a list, got {_kind(v)}")
        return tuple(v)
    if hint is dict or origin is dict:
        if not isinstance(v, dict):
            raise ConfigError(f"{where}: expected a table, got {_kind(v)}")
        return dict(v)
    return v


def read_file(path) -> dict:
    """The settings table in a JSON (``.json``) or TOML (``.toml``) file; a ConfigError naming the file."""
    p = Path(path)
    try:
        text = p.read_bytes()
    except FileNotFoundError:
        raise ConfigError(f"{p}: no such file") from None
    except IsADirectoryError:
        raise ConfigError(f"{p}: is a directory, expected a JSON or TOML settings file") from None
    try:
        if p.suffix.lower() == ".toml":
            data = tomllib.loads(text.decode("utf-8"))
        else:
            data = json.loads(text.decode("utf-8"))
    except UnicodeDecodeError:
        raise ConfigError(f"{p}: not text (expected JSON or TOML)") from None
    except json.JSONDecodeError as e:
        raise ConfigError(f"{p}: not valid JSON (line {e.lineno}, column {e.colno}: {e.msg})") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{p}: not valid TOML ({e})") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{p}: expected a table of settings at the top, got {_kind(data)}")
    return data


def _join(where: str, key: str) -> str:
    return f"{where}.{key}" if where else key


def _kind(v) -> str:
    if isinstance(v, bool):
        return f"{str(v).lower()}"
    if isinstance(v, (int, float)):
        return f"the number {v}"
    if isinstance(v, str):
        return f"the string {v!r}"
    if isinstance(v, (list, tuple)):
        return "a list"
    if isinstance(v, dict):
        return "a table"
    return type(v).__name__
