"""The wire model: a tension-only elastic spring between the two grippers.

This module is the single source of truth for the relation that the paper uses
everywhere (the relation behind eqs. 9, 13, 15 and 28-31)::

    x_a - x_b = F_b / K + l0 * F_b / |F_b|      when the wire is taut,
    F_b = 0                                      when |x_a - x_b| <= l0 (slack),

with ``F_b`` the pull of the wire on the follower's gripper (it points from the
follower ``b`` towards the leader ``a``), ``K`` the stiffness in mN/um and ``l0``
the natural length in um. The bench uses it as physics and the follower uses it
as its model of the wire; it holds no state, so sharing it shares nothing.

Every function works on the last axis and broadcasts over any leading batch axes.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["wire_vector", "tension", "unit", "norm3"]


def norm3(v: np.ndarray) -> float:
    """``|v|`` of one 3-vector (a float), without the overhead of ``np.linalg.norm``.

    Summed as ``(x² + y²) + z²``, the order the batched code (:mod:`comanip.batch`) uses on
    whole arrays, so that the two agree to the last bit.
    """
    x, y, z = float(v[0]), float(v[1]), float(v[2])
    return math.sqrt(x * x + y * y + z * z)


def unit(v: np.ndarray, tiny: float = 1e-12) -> np.ndarray:
    """``v / |v|`` along the last axis; zero where ``|v| <= tiny``."""
    v = np.asarray(v, dtype=float)
    if v.ndim == 1:                     # one vector: the planners' hot path
        n = norm3(v)
        return v / n if n > tiny else np.zeros_like(v)
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return np.where(n > tiny, v / np.where(n > tiny, n, 1.0), 0.0)


def wire_vector(force_mN: np.ndarray, stiffness: float, natural_length: float) -> np.ndarray:
    """The vector from follower to leader (um) that a taut wire with this force has.

    ``d = F / K + l0 * F / |F|`` (the relation behind eqs. 9 and 13). A zero (or
    vanishing, below 1e-12 mN) force has no direction: the result is ``F / K`` there,
    without the ``l0`` term, and callers that need a slack wire's geometry must handle
    it themselves.
    """
    f = np.asarray(force_mN, dtype=float)
    if f.ndim == 1:
        n = norm3(f)
        return f * (1.0 / stiffness + natural_length / n) if n > 1e-12 else f / stiffness
    return f / stiffness + natural_length * unit(f)


def tension(wire_um: np.ndarray, stiffness: float, natural_length: float) -> np.ndarray:
    """The force (mN) on the follower of a wire whose end-to-end vector is ``wire_um``.

    ``F = K * max(|d| - l0, 0) * d / |d|``: the inverse of :func:`wire_vector` for a
    taut wire and zero for a slack one. The wire never pushes.
    """
    d = np.asarray(wire_um, dtype=float)
    if d.ndim == 1:
        n1 = norm3(d)
        return d * (stiffness * (n1 - natural_length) / n1) if n1 > natural_length else np.zeros(3)
    n = np.linalg.norm(d, axis=-1, keepdims=True)
    stretch = np.maximum(n - natural_length, 0.0)
    return stiffness * stretch * unit(d)
