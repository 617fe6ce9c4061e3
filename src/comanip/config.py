"""Typed, validated records loaded from TOML.

Scenarios and parameters are data. Each record is a frozen dataclass whose fields
carry a check in their metadata; :func:`build` turns a mapping (from a TOML file or
from keywords) into the record and fails on the first bad entry with one line that
names it: an unknown key, a NaN, a negative stiffness, a vector of the wrong length.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from pathlib import Path
from typing import Any, Mapping

import numpy as np

__all__ = ["ConfigError", "field", "build", "load_toml", "record_to_dict"]


class ConfigError(ValueError):
    """A scenario or parameter entry is missing, unknown or out of range."""


def field(default: Any = dataclasses.MISSING, *, check: str = "finite", unit: str = "",
          doc: str = "", record: type | None = None, **kw: Any):
    """A dataclass field with a validity check.

    ``check`` is one of ``finite``, ``positive``, ``nonneg``, ``unit`` (in [0, 1]),
    ``unit_positive`` (in (0, 1]),
    ``int_positive``, ``int_nonneg``, ``vec3``, ``vec3_nonneg``, ``str``, ``bool``,
    ``choice:a|b|c``, ``pair`` (two finite numbers, low < high). ``record`` names a
    nested record type, filled from a nested table.
    """
    meta = {"check": check, "unit": unit, "doc": doc, "record": record}
    if record is not None and default is dataclasses.MISSING:
        return dataclasses.field(default_factory=record, metadata=meta, **kw)
    if isinstance(default, (list, tuple)):
        value = tuple(default)
        return dataclasses.field(default_factory=lambda: value, metadata=meta, **kw)
    return dataclasses.field(default=default, metadata=meta, **kw)


def _number(where: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise ConfigError(f"{where}: expected a number, got {value!r}")
    x = float(value)
    if not math.isfinite(x):
        raise ConfigError(f"{where}: must be finite, got {value!r}")
    return x


def _check(where: str, check: str, value: Any) -> Any:
    if check == "str":
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return value
    if check == "bool":
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {value!r}")
        return value
    if check.startswith("choice:"):
        options = check.split(":", 1)[1].split("|")
        if value not in options:
            raise ConfigError(f"{where}: must be one of {', '.join(options)}; got {value!r}")
        return value
    if check in ("vec3", "vec3_nonneg"):
        if isinstance(value, (str, bytes)) or not hasattr(value, "__len__") or len(value) != 3:
            raise ConfigError(f"{where}: expected 3 numbers [x, y, z], got {value!r}")
        out = tuple(_number(f"{where}[{i}]", v) for i, v in enumerate(value))
        if check == "vec3_nonneg" and min(out) < 0:
            raise ConfigError(f"{where}: every component must be >= 0, got {list(value)!r}")
        return out
    if check == "pair":
        if isinstance(value, (str, bytes)) or not hasattr(value, "__len__") or len(value) != 2:
            raise ConfigError(f"{where}: expected [low, high], got {value!r}")
        lo, hi = (_number(f"{where}[{i}]", v) for i, v in enumerate(value))
        if not lo < hi:
            raise ConfigError(f"{where}: low must be below high, got {list(value)!r}")
        return (lo, hi)
    if check in ("int_positive", "int_nonneg"):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
            raise ConfigError(f"{where}: expected a whole number, got {value!r}")
        if value < (1 if check == "int_positive" else 0):
            raise ConfigError(f"{where}: must be {'>= 1' if check == 'int_positive' else '>= 0'}, got {value!r}")
        return int(value)
    x = _number(where, value)
    if check == "positive" and not x > 0:
        raise ConfigError(f"{where}: must be > 0, got {value!r}")
    if check == "nonneg" and not x >= 0:
        raise ConfigError(f"{where}: must be >= 0, got {value!r}")
    if check == "unit" and not 0 <= x <= 1:
        raise ConfigError(f"{where}: must be in [0, 1], got {value!r}")
    if check == "unit_positive" and not 0 < x <= 1:
        raise ConfigError(f"{where}: must be in (0, 1], got {value!r}")
    return x


def build(cls: type, mapping: Mapping[str, Any] | None, where: str):
    """Build the dataclass ``cls`` from ``mapping``, checking every entry.

    Nested dataclass fields take nested tables. Missing entries take the field's
    default; a missing entry with no default, or any unknown key, is an error.
    """
    mapping = dict(mapping or {})
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(mapping) - set(fields))
    if unknown:
        raise ConfigError(f"{where}: unknown key {unknown[0]!r} (known: {', '.join(fields)})")
    values = {}
    for name, f in fields.items():
        key = f"{where}.{name}" if where else name
        if name not in mapping:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise ConfigError(f"{key}: missing")
            continue
        value = mapping[name]
        sub = f.metadata.get("record")
        if sub is not None:
            if not isinstance(value, Mapping):
                raise ConfigError(f"{key}: expected a table")
            values[name] = build(sub, value, key)
        else:
            values[name] = _check(key, f.metadata.get("check", "finite"), value)
    try:
        return cls(**values)
    except ConfigError:
        raise
    except (TypeError, ValueError) as exc:  # a cross-field check in __post_init__
        raise ConfigError(f"{where}: {exc}") from None


def record_to_dict(record) -> dict:
    """A record as plain nested dicts and lists (TOML- and JSON-friendly)."""
    out = {}
    for f in dataclasses.fields(record):
        v = getattr(record, f.name)
        if dataclasses.is_dataclass(v):
            out[f.name] = record_to_dict(v)
        elif isinstance(v, tuple):
            out[f.name] = list(v)
        else:
            out[f.name] = v
    return out


def load_toml(path: str | Path) -> dict:
    """Read a TOML file, turning a syntax error into a one-line :class:`ConfigError`."""
    path = Path(path)
    try:
        with path.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML ({exc})") from None
