"""The engine's compiler: numba's ``njit`` with the project's settings, and its records.

Every kernel of comanip (the equations, the wire law, the bench, the guard, the loop) is a
plain Python function decorated with :func:`kernel`: numba compiles it to machine code on
first use and caches the result next to the source (``cache=True``; a read-only install
caches under ``NUMBA_CACHE_DIR``, or not at all). ``NUMBA_DISABLE_JIT=1`` runs the very same
source as plain Python, which is how a kernel is debugged (breakpoints, prints) and how the
test suite checks the code that coverage cannot see.

A kernel's state lives in *records*: one element of a numpy structured array, with named
fields (``state.force_prev``, ``model.stiffness``). A model record holds what never changes
in an episode (the wire as the planner believes it, limits, parameters); a state record what
changes each step, as MuJoCo keeps ``MjModel`` apart from ``MjData``. A planner object holds
a one-element array of each; a batch holds arrays of ``nbatch``.
"""

from __future__ import annotations

import os

import numba
import numpy as np

__all__ = ["kernel", "parallel_kernel", "records", "JIT_ENABLED"]

#: False when ``NUMBA_DISABLE_JIT=1``: the kernels then run as plain Python.
JIT_ENABLED = os.environ.get("NUMBA_DISABLE_JIT", "0") in ("", "0")


def kernel(fn):
    """Compile ``fn`` in nopython mode, cached, with IEEE floating point (no fastmath: the
    golden logs are reproduced to 1e-9, and the order of sums is part of the result)."""
    return numba.njit(cache=True, nogil=True)(fn)


def parallel_kernel(fn):
    """:func:`kernel` with ``prange`` loops run on numba's threads (``NUMBA_NUM_THREADS``)."""
    return numba.njit(cache=True, nogil=True, parallel=True)(fn)


def records(dtype: np.dtype, n: int = 1) -> np.ndarray:
    """``n`` zeroed records of ``dtype`` (a structured array)."""
    return np.zeros(n, dtype)
