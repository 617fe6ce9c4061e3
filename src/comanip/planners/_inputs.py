"""Checks of what a planner is given: one line naming what is wrong, before anything moves.

Every number a planner takes is bounded, so that no input, however "valid", can make its
arithmetic overflow or lose all precision: forces within :data:`FORCE_LIMIT_MN` per axis,
positions and goals within :data:`POSITION_LIMIT_UM`, and every positive constant (stiffness
mN/um, natural length um, force limit mN, step limit um) within
[:data:`POSITIVE_MIN`, :data:`POSITIVE_MAX`]. No bench comes near these: the paper's wire
is 69.3 mN/um and 3200 um long, its forces are hundreds of mN and its stages travel 25 mm.
"""

from __future__ import annotations

import math

import numpy as np

from comanip.config import show as _show

__all__ = ["vector3", "vector3_tuple", "positive", "PlannerInputError", "FORCE_LIMIT_MN", "POSITION_LIMIT_UM",
           "POSITIVE_MIN", "POSITIVE_MAX"]


class PlannerInputError(ValueError):
    """A planner was given a reading or a parameter it cannot plan from."""


#: What a planner accepts at most, per axis: forces in mN and positions (and goals) in um.
FORCE_LIMIT_MN = 1e9
POSITION_LIMIT_UM = 1e9
#: The range of every positive constant a planner is built with (stiffness in mN/um, lengths
#: in um, forces in mN): a force of 1e9 mN over a stiffness of 1e-6 mN/um is 1e15 um, still far
#: from overflowing when squared.
POSITIVE_MIN = 1e-6
POSITIVE_MAX = 1e9


def vector3(value, name: str, unit: str, limit: float = POSITION_LIMIT_UM) -> np.ndarray:
    """``value`` as a float array of shape (3,), or :class:`PlannerInputError` naming ``name``.

    Every component must be finite and at most ``limit`` in magnitude (no bench reads
    1e300 mN or moves 1e300 um; planning from it would overflow).
    """
    try:
        with np.errstate(all="raise"):
            v = np.asarray(value, dtype=float)
    except (TypeError, ValueError, OverflowError, FloatingPointError, RecursionError):
        raise PlannerInputError(f"{name} must be 3 numbers in {unit}, got {_show(value)}") from None
    if v.shape != (3,):
        raise PlannerInputError(f"{name} must have shape (3,) in {unit}, got shape {v.shape}")
    if not (np.abs(v) <= limit).all():         # also false for NaN
        if not np.isfinite(v).all():
            raise PlannerInputError(f"{name} must be finite, got {v.tolist()} {unit}")
        raise PlannerInputError(f"{name} {v.tolist()} {unit} is beyond any bench (limit {limit:g} {unit} per axis)")
    return v


def positive(value, name: str, unit: str = "", low: float = POSITIVE_MIN, high: float = POSITIVE_MAX) -> float:
    """``value`` as a float in [``low``, ``high``], or :class:`PlannerInputError` naming ``name``."""
    u = f" {unit}" if unit else ""
    if isinstance(value, (bool, np.bool_)):
        raise PlannerInputError(f"{name} must be a number{' in ' + unit if unit else ''}, got {value!r}")
    try:
        x = float(value)
    except OverflowError:                      # an int beyond any float
        x = math.inf
    except (TypeError, ValueError):
        raise PlannerInputError(f"{name} must be a number{' in ' + unit if unit else ''}, got {_show(value)}") from None
    if math.isnan(x) or (x <= 0) or (math.isinf(x) and isinstance(value, (float, np.floating))):
        raise PlannerInputError(f"{name} must be finite and > 0{u}, got {_show(value)}")
    if not low <= x <= high:
        raise PlannerInputError(f"{name} must be within [{low:g}, {high:g}]{u}, got {_show(value)}")
    return x


_FLOAT = np.float64


def vector3_tuple(value, name: str, unit: str, limit: float = POSITION_LIMIT_UM) -> tuple[float, float, float]:
    """:func:`vector3`'s check, returning ``(x, y, z)`` floats: what the kernels take.

    A float array of shape (3,) or a tuple or list of three ints or floats is checked without
    numpy's overhead (a planner's step costs a few microseconds); anything else goes through
    :func:`vector3`, which names what is wrong.
    """
    t = type(value)
    if t is np.ndarray and value.shape == (3,) and value.dtype == _FLOAT:
        x, y, z = value.tolist()
    elif (t is tuple or t is list) and len(value) == 3 and all(type(e) is float or type(e) is int for e in value):
        try:
            x, y, z = float(value[0]), float(value[1]), float(value[2])
        except OverflowError:                  # an int beyond any float: let vector3 say so
            x = y = z = math.inf
    else:
        x, y, z = vector3(value, name, unit, limit).tolist()
        return x, y, z
    if abs(x) <= limit and abs(y) <= limit and abs(z) <= limit:     # false for NaN too
        return x, y, z
    vector3(value, name, unit, limit)          # raises with the message
    raise PlannerInputError(f"{name} {value!r} {unit} is beyond any bench (limit {limit:g} {unit} per axis)")
