"""Arithmetic on 3-vectors held as tuples ``(x, y, z)``: the engine's vectors.

Compiled, a tuple of three floats lives in registers; a numpy array of three would be a
heap object with its own overhead on every operation. Every kernel works on these.
Norms are summed as ``(x² + y²) + z²``.
"""

from __future__ import annotations

import math

from comanip.jit import kernel

__all__ = ["ZERO", "add", "sub", "scale", "dot", "cross", "norm", "unit", "neg", "axpy", "load", "store"]

ZERO = (0.0, 0.0, 0.0)


@kernel
def add(a, b):
    """``a + b``."""
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


@kernel
def sub(a, b):
    """``a - b``."""
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


@kernel
def scale(a, s):
    """``s a`` for a scalar ``s``."""
    return (a[0] * s, a[1] * s, a[2] * s)


@kernel
def neg(a):
    """``-a``."""
    return (-a[0], -a[1], -a[2])


@kernel
def axpy(s, a, b):
    """``s a + b``."""
    return (s * a[0] + b[0], s * a[1] + b[1], s * a[2] + b[2])


@kernel
def dot(a, b):
    """``a · b``."""
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@kernel
def cross(a, b):
    """``a × b``."""
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


@kernel
def norm(a):
    """``|a|``."""
    return math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])


@kernel
def unit(a, tiny=1e-12):
    """``a / |a|``; zero where ``|a| <= tiny``."""
    n = math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])
    if n > tiny:
        return (a[0] / n, a[1] / n, a[2] / n)
    return (0.0, 0.0, 0.0)


@kernel
def load(field):
    """A record's 3-vector field (or any array of three) as a tuple."""
    return (field[0], field[1], field[2])


@kernel
def store(field, v):
    """Write the tuple ``v`` into a record's 3-vector field (or any array of three)."""
    field[0], field[1], field[2] = v[0], v[1], v[2]
