"""Recordable settings: nested dataclasses to and from plain dicts, JSON and TOML.

Every settings class of navfuse is a dataclass whose fields are numbers,
strings, booleans, tuples, dicts or other settings dataclasses. This module
turns any of them into a plain dict (:func:`to_dict`, what ``config.json``
holds) and back (:func:`from_dict`), so that what a run used can be written in
full and read again to the same object: ``from_dict(C, to_dict(c)) == c``.

Reading is strict: an unknown key, a value of the wrong type or a nested table
where a number belongs is a :class:`ConfigError` naming the key's path
(``navigator.imu.accel_noise_mps2_rthz``). A partial dict is fine: what it does
not name keeps its default.

The schema is the fields' types. A field may carry its allowed values with
``typing.Annotated``: ``lag_s: Annotated[float, Range(0, 3600, lo_open=True)]``
(the aliases :data:`Positive`, :data:`NonNegative`, :data:`Probability`,
:data:`Count` name the common ones), ``OneOf("isam2", "batch")`` for a word,
``Items(...)`` for each entry of a list. Rules across fields are a method
``config_problems(self)`` returning ``[(field, what is wrong), ...]``.
:func:`schema` lists every key with its type, default and allowed values. A class may define ``from_config(value)`` (a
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
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Optional

try:  # Python 3.11+; tomli is the same parser for 3.10
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - Python 3.10
    import tomli as tomllib


class ConfigError(ValueError):
    """A settings file or dict that cannot be used; the text names the key (and the file) and what was expected."""


@dataclass(frozen=True)
class Range:
    """A number in [lo, hi] (an open end excludes its bound)."""
    lo: float = -math.inf
    hi: float = math.inf
    lo_open: bool = False
    hi_open: bool = False

    def problem(self, v) -> Optional[str]:
        below = v <= self.lo if self.lo_open else v < self.lo
        above = v >= self.hi if self.hi_open else v > self.hi
        return f"expected {self.text()}, got {v:g}" if below or above else None

    def text(self) -> str:
        lo = None if self.lo == -math.inf else f"{self.lo:g}"
        hi = None if self.hi == math.inf else f"{self.hi:g}"
        if hi is None:
            return f"{'more than' if self.lo_open else 'at least'} {lo}" if lo is not None else "a number"
        if lo is None:
            return f"{'less than' if self.hi_open else 'at most'} {hi}"
        if not (self.lo_open or self.hi_open):
            return f"from {lo} to {hi}"
        return f"in {'(' if self.lo_open else '['}{lo}, {hi}{')' if self.hi_open else ']'}"


@dataclass(frozen=True)
class OneOf:
    """A value among ``choices``."""
    choices: tuple

    def __init__(self, *choices):
        object.__setattr__(self, "choices", tuple(choices))

    def problem(self, v) -> Optional[str]:
        return None if v in self.choices else f"expected one of {', '.join(map(str, self.choices))}, got {v!r}"

    def text(self) -> str:
        return "one of " + ", ".join(map(str, self.choices))


@dataclass(frozen=True)
class Items:
    """A list whose every entry meets ``each`` (a number's Range, a word's OneOf); ``n``: its length, if fixed;
    ``min_n``: its least length; ``increasing``: each entry above the one before; ``whole``: whole numbers."""
    each: Any = None
    n: Optional[int] = None
    min_n: int = 0
    increasing: bool = False
    whole: bool = False

    def problem(self, v) -> Optional[str]:
        if self.n is not None and len(v) != self.n:
            return f"expected {self.n} entries, got {len(v)}"
        if len(v) < self.min_n:
            return f"expected at least {self.min_n} entries, got {len(v)}"
        for i, x in enumerate(v):
            if isinstance(self.each, Range) and (isinstance(x, bool) or not isinstance(x, (int, float))
                                                 or not math.isfinite(x)):
                return f"entry {i}: expected a finite number, got {_kind(x)}"
            if self.whole and not isinstance(x, int):
                return f"entry {i}: expected a whole number, got {_kind(x)}"
            msg = self.each.problem(x) if self.each is not None else None
            if msg:
                return f"entry {i}: {msg}"
        if self.increasing and any(b <= a for a, b in zip(v, v[1:])):
            return "expected increasing entries"
        return None

    def text(self) -> str:
        n = f"{self.n} " if self.n is not None else ""
        return f"a list of {n}entries, each {self.each.text() if self.each is not None else 'any'}"


Positive = Annotated[float, Range(0.0, lo_open=True)]
NonNegative = Annotated[float, Range(0.0)]
Probability = Annotated[float, Range(0.0, 1.0, lo_open=True, hi_open=True)]
Count = Annotated[int, Range(1)]
NonNegativeInt = Annotated[int, Range(0)]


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
    obj = table(data, where) if table is not None else cls(**field_values(cls, data, where))
    check_rules(obj, where)
    return obj


def check_rules(obj, where: str = "") -> None:
    """The first of ``obj.config_problems()`` (rules across its fields) as a ConfigError naming the key."""
    rules = getattr(obj, "config_problems", None)
    for name, what in (rules() if rules is not None else ()):
        raise ConfigError(f"{_join(where, name)}: {what}")


def field_values(cls, data: dict, where: str = "", extra: tuple = ()) -> dict:
    """The constructor arguments of the dataclass ``cls`` that ``data`` names, checked; keys in ``extra`` are
    left for the caller, any other unknown key is an error."""
    hints = typing.get_type_hints(cls, include_extras=True)
    fields = {f.name for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - fields - set(extra))
    if unknown:
        known = ", ".join(sorted(fields | set(extra)))
        raise ConfigError(f"{_join(where, unknown[0])}: unknown setting (known here: {known})")
    return {name: _value(hints[name], v, _join(where, name)) for name, v in data.items() if name in fields}


def _value(hint, v, where: str):
    """``v`` checked against the type ``hint`` (and converted: lists to tuples, ints to floats)."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin is Annotated:
        v = _value(args[0], v, where)
        for allowed in args[1:]:
            what = allowed.problem(v)
            if what:
                raise ConfigError(f"{where}: {what}")
        return v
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


def schema(cls, where: str = "") -> list[dict]:
    """Every key of the settings class ``cls``, nested classes flattened: ``{"key", "type", "default",
    "allowed", "checks"}`` (``allowed``: the checks in words, for the docs; ``checks``: the Range, OneOf or
    Items objects themselves). A class with ``schema_rows(where)`` (a table whose keys are not its fields)
    lists its own."""
    hints = typing.get_type_hints(cls, include_extras=True)
    out = []
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        key, hint = _join(where, f.name), hints[f.name]
        base, allowed = hint, []
        if typing.get_origin(hint) is Annotated:
            base, *allowed = typing.get_args(hint)
        optional = typing.get_origin(base) is typing.Union and type(None) in typing.get_args(base)
        if optional:
            inner = [a for a in typing.get_args(base) if a is not type(None)][0]
            if typing.get_origin(inner) is Annotated:
                inner, *allowed = typing.get_args(inner)
            base = inner
        if dataclasses.is_dataclass(base):
            rows = getattr(base, "schema_rows", None)
            out += rows(key) if rows is not None else schema(base, key)
            continue
        default = f.default if f.default is not dataclasses.MISSING else \
            (f.default_factory() if f.default_factory is not dataclasses.MISSING else None)
        name = getattr(base, "__name__", str(base))
        out.append({"key": key, "type": name + (" or null" if optional else ""), "default": to_dict(default),
                    "allowed": "; ".join(a.text() for a in allowed), "checks": tuple(allowed)})
    return out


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
