"""The wire model: a tension-only elastic spring between the two grippers.

This module is the single source of truth for the relation that the paper uses
everywhere (the relation behind eqs. 9, 13, 15 and 28-31)::

    x_a - x_b = F_b / K + l0 * F_b / |F_b|      when the wire is taut,
    F_b = 0                                      when |x_a - x_b| <= l0 (slack),

with ``F_b`` the pull of the wire on the follower's gripper (it points from the
follower ``b`` towards the leader ``a``), ``K`` the stiffness in mN/um and ``l0``
the natural length in um. The bench uses it as physics and the follower uses it
as its model of the wire; it holds no state, so sharing it shares nothing.

:func:`wire_vector3` and :func:`tension3` are the compiled kernels (3-vectors as tuples);
:func:`wire_vector`, :func:`tension` and :func:`unit` apply them to numpy arrays of any
shape ``(..., 3)``.
"""

from __future__ import annotations

import math

import numpy as np

from comanip import vec3
from comanip.jit import kernel

__all__ = ["wire_vector3", "tension3", "wire_vector", "tension", "unit", "norm3"]


@kernel
def wire_vector3(force_mN, stiffness, natural_length):
    """The vector (um) from follower to leader of a taut wire with this force (mN).

    ``d = F / K + l0 F / |F|`` (the relation behind eqs. 9 and 13). A vanishing force
    (below 1e-12 mN) has no direction: the result is ``F / K`` there, without the ``l0``
    term; callers that need a slack wire's geometry handle it themselves.
    """
    n = vec3.norm(force_mN)
    if n > 1e-12:
        return vec3.scale(force_mN, 1.0 / stiffness + natural_length / n)
    return (force_mN[0] / stiffness, force_mN[1] / stiffness, force_mN[2] / stiffness)


@kernel
def tension3(wire_um, stiffness, natural_length):
    """The force (mN) on the follower of a wire whose end-to-end vector is ``wire_um`` (um).

    ``F = K max(|d| - l0, 0) d / |d|``: the inverse of :func:`wire_vector3` for a taut wire
    and zero for a slack one. The wire never pushes.
    """
    n = vec3.norm(wire_um)
    if n > natural_length:
        return vec3.scale(wire_um, stiffness * (n - natural_length) / n)
    return (0.0, 0.0, 0.0)


@kernel
def _rows(kind, v, stiffness, natural_length, out):
    """Row by row into ``out``: kind 0 :func:`wire_vector3`, 1 :func:`tension3`, 2 ``unit``
    (``natural_length`` is then its ``tiny``)."""
    for i in range(v.shape[0]):
        r = (v[i, 0], v[i, 1], v[i, 2])
        if kind == 0:
            w = wire_vector3(r, stiffness, natural_length)
        elif kind == 1:
            w = tension3(r, stiffness, natural_length)
        else:
            w = vec3.unit(r, natural_length)
        out[i, 0], out[i, 1], out[i, 2] = w[0], w[1], w[2]


def _apply(kind: int, v, a: float, b: float) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    if v.shape[-1:] != (3,):
        raise ValueError(f"expected 3-vectors on the last axis, got shape {v.shape}")
    flat = np.ascontiguousarray(v.reshape(-1, 3))
    out = np.empty_like(flat)
    _rows(kind, flat, float(a), float(b), out)
    return out.reshape(v.shape)


def norm3(v) -> float:
    """``|v|`` of one 3-vector (a float)."""
    x, y, z = float(v[0]), float(v[1]), float(v[2])
    return math.sqrt(x * x + y * y + z * z)


def unit(v, tiny: float = 1e-12) -> np.ndarray:
    """``v / |v|`` along the last axis; zero where ``|v| <= tiny``."""
    return _apply(2, v, 0.0, tiny)


def wire_vector(force_mN, stiffness: float, natural_length: float) -> np.ndarray:
    """:func:`wire_vector3` on an array of forces (mN, shape ``(..., 3)``); um."""
    return _apply(0, force_mN, stiffness, natural_length)


def tension(wire_um, stiffness: float, natural_length: float) -> np.ndarray:
    """:func:`tension3` on an array of wire vectors (um, shape ``(..., 3)``); mN."""
    return _apply(1, wire_um, stiffness, natural_length)
