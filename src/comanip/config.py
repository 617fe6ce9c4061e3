"""Typed, validated records loaded from TOML.

Scenarios and parameters are data. Each record is a frozen dataclass whose fields
carry a check in their metadata; :func:`build` turns a mapping (from a TOML file or
from keywords) into the record and fails on the first bad entry with one line that
names it: an unknown key, a NaN, a negative stiffness, a vector of the wrong length,
a number beyond its bound.

Every number is bounded, so that no file can ask for unbounded memory or time, or
for arithmetic that overflows: a float's magnitude is at most :data:`NUMBER_LIMIT`,
a ``positive`` float at least :data:`POSITIVE_MIN`, a whole number at most
:data:`INT_LIMIT`, unless its field sets a tighter ``low``/``high``.
"""

from __future__ import annotations

import dataclasses
import math
import reprlib
import tomllib
from pathlib import Path
from typing import Any, Mapping

import numpy as np

__all__ = ["ConfigError", "field", "build", "load_toml", "record_to_dict", "NUMBER_LIMIT", "POSITIVE_MIN",
           "INT_LIMIT", "SEED_MAX", "MAX_STEPS", "MAX_SAMPLES", "STIFFNESS_RANGE",
           "SCENARIO_POSITION_LIMIT_UM", "show", "check_seed", "parse_toml_value"]

#: The largest magnitude of any float in a scenario or parameter file (um, mN, Hz, ...): no bench
#: comes near it, and products of a few such numbers stay far from overflowing.
NUMBER_LIMIT = 1e9
#: The smallest value of a ``positive`` float (its reciprocal stays far from overflowing).
POSITIVE_MIN = 1e-9
#: The largest whole number in a file: numpy's int64, the range a seed may take.
INT_LIMIT = 2**63 - 1
#: Seeds are within 0..SEED_MAX (what ``numpy.random.SeedSequence`` and int64 take).
SEED_MAX = INT_LIMIT

#: The most steps an episode may be given (``max_steps``). An episode logs about 2.6 KB a
#: step while it runs (measured with tracemalloc; 3.2 KB with every column and the guard's),
#: so at most about 650 MB; 10^6 steps would be about 3 GB.
MAX_STEPS = 200_000
#: The most samples a sensor may average into one reading (``averaging``, or the ratio
#: ``sample_rate_hz / planning_rate_hz``). The simulated sensor draws every sample of a
#: reading at once, about 100 bytes a sample: at most about 10 MB a reading.
MAX_SAMPLES = 100_000
#: A scenario's wire stiffness (and the one the arms believe), mN/um: from a loose thread to
#: a steel rod; beyond it the wire law's products and quotients lose all precision.
STIFFNESS_RANGE = (1e-6, 1e9)
#: A scenario's positions (the leader's start and goal, the follower's frame offset) and the
#: wire's length at the start, um per axis: within it the follower's start, in its own frame,
#: stays within what a planner accepts (``planners._inputs.POSITION_LIMIT_UM``, 1e9 um).
SCENARIO_POSITION_LIMIT_UM = 1e8

_repr = reprlib.Repr()
_repr.maxlevel, _repr.maxstring, _repr.maxother, _repr.maxlist, _repr.maxdict = 2, 40, 40, 6, 4


def show(value: Any) -> str:
    """``repr(value)`` cut short: one short line even for a huge, deeply nested or binary value."""
    return _repr.repr(value)


def check_seed(where: str, value: Any) -> int:
    """``value`` as a seed (a whole number in 0..:data:`SEED_MAX`), or a one-line :class:`ConfigError`."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ConfigError(f"{where}: a seed is a whole number, got {show(value)}")
    if not 0 <= value <= SEED_MAX:
        raise ConfigError(f"{where}: a seed must be within 0..{SEED_MAX} (2**63 - 1), got {show(value)}")
    return int(value)


class ConfigError(ValueError):
    """A scenario or parameter entry is missing, unknown or out of range."""


def field(default: Any = dataclasses.MISSING, *, check: str = "finite", unit: str = "",
          doc: str = "", record: type | None = None, low: float | None = None,
          high: float | None = None, **kw: Any):
    """A dataclass field with a validity check.

    ``check`` is one of ``finite``, ``positive``, ``nonneg``, ``unit`` (in [0, 1]),
    ``unit_positive`` (in (0, 1]),
    ``int_positive``, ``int_nonneg``, ``vec3``, ``vec3_nonneg``, ``vector`` (up to 7 numbers), ``str``, ``bool``,
    ``choice:a|b|c``, ``pair`` (two finite numbers, low < high). ``record`` names a
    nested record type, filled from a nested table (with ``default=None``, an optional table:
    ``None`` when absent, and left out of :func:`record_to_dict`). ``low`` and ``high`` bound a number
    (each component of a vector, in magnitude) more tightly than the defaults
    (:data:`NUMBER_LIMIT`, :data:`POSITIVE_MIN`, :data:`INT_LIMIT`).
    """
    meta = {"check": check, "unit": unit, "doc": doc, "record": record, "low": low, "high": high}
    if record is not None and default is dataclasses.MISSING:
        return dataclasses.field(default_factory=record, metadata=meta, **kw)
    if isinstance(default, (list, tuple)):
        value = tuple(default)
        return dataclasses.field(default_factory=lambda: value, metadata=meta, **kw)
    return dataclasses.field(default=default, metadata=meta, **kw)


def _number(where: str, value: Any, high: float | None = None, unit: str = "") -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise ConfigError(f"{where}: expected a number, got {show(value)}")
    try:
        x = float(value)
    except OverflowError:                       # an int beyond any float
        x = math.inf
    if math.isnan(x) or (math.isinf(x) and isinstance(value, (float, np.floating))):
        raise ConfigError(f"{where}: must be finite, got {show(value)}")
    limit = NUMBER_LIMIT if high is None else high
    if not abs(x) <= limit:
        raise ConfigError(f"{where}: must be at most {limit:g}{_u(unit)} in magnitude, got {show(value)}")
    return x


def _u(unit: str) -> str:
    return f" {unit}" if unit else ""


def _check(where: str, check: str, value: Any, low: float | None = None, high: float | None = None,
           unit: str = "") -> Any:
    if check == "str":
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {show(value)}")
        return value
    if check == "bool":
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {show(value)}")
        return value
    if check.startswith("choice:"):
        options = check.split(":", 1)[1].split("|")
        if not isinstance(value, str) or value not in options:
            raise ConfigError(f"{where}: must be one of {', '.join(options)}; got {show(value)}")
        return value
    if check in ("vec3", "vec3_nonneg"):
        if isinstance(value, (str, bytes, Mapping)) or not hasattr(value, "__len__") or len(value) != 3:
            raise ConfigError(f"{where}: expected 3 numbers [x, y, z], got {show(value)}")
        out = tuple(_number(f"{where}[{i}]", v, high, unit) for i, v in enumerate(value))
        if check == "vec3_nonneg" and min(out) < 0:
            raise ConfigError(f"{where}: every component must be >= 0, got {show(list(value))}")
        return out
    if check == "vector":                       # up to 7 numbers (an arm's joint angles)
        if isinstance(value, (str, bytes, Mapping)) or not hasattr(value, "__len__") or len(value) > 7:
            raise ConfigError(f"{where}: expected a list of up to 7 numbers, got {show(value)}")
        return tuple(_number(f"{where}[{i}]", v, high, unit) for i, v in enumerate(value))
    if check == "pair":
        if isinstance(value, (str, bytes, Mapping)) or not hasattr(value, "__len__") or len(value) != 2:
            raise ConfigError(f"{where}: expected [low, high], got {show(value)}")
        lo, hi = (_number(f"{where}[{i}]", v, high, unit) for i, v in enumerate(value))
        if not lo < hi:
            raise ConfigError(f"{where}: low must be below high, got {show(list(value))}")
        return (lo, hi)
    if check in ("int_positive", "int_nonneg"):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
            raise ConfigError(f"{where}: expected a whole number, got {show(value)}")
        if value < (1 if check == "int_positive" else 0):
            raise ConfigError(f"{where}: must be {'>= 1' if check == 'int_positive' else '>= 0'}, got {show(value)}")
        limit = INT_LIMIT if high is None else high
        if value > limit:
            raise ConfigError(f"{where}: must be at most {int(limit):,}{_u(unit)}, got {show(value)}")
        return int(value)
    x = _number(where, value, high, unit)
    if check == "positive" and not x > 0:
        raise ConfigError(f"{where}: must be > 0, got {show(value)}")
    if check == "nonneg" and not x >= 0:
        raise ConfigError(f"{where}: must be >= 0, got {show(value)}")
    if check == "unit" and not 0 <= x <= 1:
        raise ConfigError(f"{where}: must be in [0, 1], got {show(value)}")
    if check == "unit_positive" and not 0 < x <= 1:
        raise ConfigError(f"{where}: must be in (0, 1], got {show(value)}")
    floor = low if low is not None else (POSITIVE_MIN if check in ("positive", "unit_positive") else None)
    if floor is not None and x < floor:
        raise ConfigError(f"{where}: must be at least {floor:g}{_u(unit)}, got {show(value)}")
    return x


def build(cls: type, mapping: Mapping[str, Any] | None, where: str):
    """Build the dataclass ``cls`` from ``mapping``, checking every entry.

    Nested dataclass fields take nested tables. Missing entries take the field's
    default; a missing entry with no default, or any unknown key, is an error.
    """
    if mapping is not None and not isinstance(mapping, Mapping):
        raise ConfigError(f"{where or 'record'}: expected a table, got {show(mapping)}")
    mapping = dict(mapping or {})
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(mapping) - set(fields), key=str)
    if unknown:
        raise ConfigError(f"{where}: unknown key {show(unknown[0])} (known: {', '.join(fields)})")
    values = {}
    for name, f in fields.items():
        key = f"{where}.{name}" if where else name
        sub = f.metadata.get("record")
        if name not in mapping:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise ConfigError(f"{key}: missing")
            if sub is not None and f.default is not None:   # a missing table: its required entries are missing
                values[name] = build(sub, {}, key)
            continue
        value = mapping[name]
        if sub is not None:
            if not isinstance(value, Mapping):
                raise ConfigError(f"{key}: expected a table, got {show(value)}")
            values[name] = build(sub, value, key)
        else:
            m = f.metadata
            values[name] = _check(key, m.get("check", "finite"), value, m.get("low"), m.get("high"),
                                  m.get("unit", ""))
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
        if v is None:                           # an optional table that is absent
            continue
        if dataclasses.is_dataclass(v):
            out[f.name] = record_to_dict(v)
        elif isinstance(v, tuple):
            out[f.name] = list(v)
        else:
            out[f.name] = v
    return out


#: The largest TOML file (bytes) comanip reads: scenarios, parameters and fragments are a few KB.
TOML_MAX_BYTES = 10_000_000


def load_toml(path: str | Path) -> dict:
    """Read a TOML file; any reason it cannot be read becomes a one-line :class:`ConfigError`.

    A missing file, a folder, an unreadable, binary or non-UTF-8 file, a syntax error and
    nesting too deep to parse are each reported by name (an empty file is an empty dict).
    """
    if not str(path).strip():
        raise ConfigError(f"{str(path)!r}: no file named (an empty path)")
    from comanip.files import FileTooLarge, read_bounded
    path = Path(path)
    try:
        data = tomllib.loads(read_bounded(path, TOML_MAX_BYTES).decode("utf-8"))
    except FileTooLarge:
        raise ConfigError(f"{path}: larger than {TOML_MAX_BYTES // 1_000_000} MB, not a scenario or parameter file") from None
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: is a folder, not a TOML file") from None
    except PermissionError:
        raise ConfigError(f"{path}: not readable (permission denied)") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not a text file (not UTF-8 at byte {exc.start})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML ({str(exc).splitlines()[0]})") from None
    except RecursionError:
        raise ConfigError(f"{path}: nested too deeply to read") from None
    except ValueError as exc:                   # a path open() refuses (an embedded NUL)
        raise ConfigError(f"{show(str(path))}: not a usable path ({exc})") from None
    return data


def parse_toml_value(text: str, where: str = "value") -> Any:
    """``text`` read as one TOML value (``2``, ``[1, 2, 3]``, ``"s"``, ``{a = 1}``); ``text`` itself
    if it is not one (a bare word). A value nested too deeply is a :class:`ConfigError`."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text
    except RecursionError:
        raise ConfigError(f"{where}: nested too deeply to read") from None
