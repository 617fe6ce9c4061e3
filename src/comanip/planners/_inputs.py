"""Checks of what a planner is given: one line naming what is wrong, before anything moves."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["vector3", "positive", "PlannerInputError", "FORCE_LIMIT_MN", "POSITION_LIMIT_UM"]


class PlannerInputError(ValueError):
    """A planner was given a reading or a parameter it cannot plan from."""


def vector3(value, name: str, unit: str, limit: float = math.inf) -> np.ndarray:
    """``value`` as a float array of shape (3,), or :class:`PlannerInputError` naming ``name``.

    Every component must be finite and, when ``limit`` is given, below it in magnitude
    (no bench reads 1e300 mN; planning from it would overflow).
    """
    try:
        v = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise PlannerInputError(f"{name} must be 3 numbers in {unit}, got {value!r}") from None
    if v.shape != (3,):
        raise PlannerInputError(f"{name} must have shape (3,) in {unit}, got shape {v.shape}")
    if not (np.abs(v) < limit).all():         # also false for NaN
        if not np.isfinite(v).all():
            raise PlannerInputError(f"{name} must be finite, got {v.tolist()} {unit}")
        raise PlannerInputError(f"{name} {v.tolist()} {unit} is beyond any bench (limit {limit:g} {unit} per axis)")
    return v


#: What a planner accepts at most, per axis: forces in mN and positions in um.
FORCE_LIMIT_MN = 1e9
POSITION_LIMIT_UM = 1e12


def positive(value, name: str, unit: str = "") -> float:
    """``value`` as a finite float > 0, or :class:`PlannerInputError` naming ``name``."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise PlannerInputError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(x) or x <= 0:
        raise PlannerInputError(f"{name} must be finite and > 0{' ' + unit if unit else ''}, got {value!r}")
    return x
