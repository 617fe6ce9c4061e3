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
from pathlib import Path

import numba
import numpy as np
from numba.core import caching

__all__ = ["kernel", "records", "as_records", "stacked", "JIT_ENABLED"]

#: False when ``NUMBA_DISABLE_JIT=1``: the kernels then run as plain Python.
JIT_ENABLED = os.environ.get("NUMBA_DISABLE_JIT", "0") in ("", "0")


_PACKAGE = Path(__file__).resolve().parent


def _package_stamp() -> tuple:
    """The modification time and size of every source file of the package: a kernel's cache
    entry is valid only for the sources it was compiled from. (numba's own stamp is the
    kernel's file alone, so a kernel that calls an edited kernel of another module would
    keep running the old code.)"""
    return tuple(sorted((str(p.relative_to(_PACKAGE)), p.stat().st_mtime_ns, p.stat().st_size)
                        for p in _PACKAGE.rglob("*.py")))


_STAMP = _package_stamp()


class _PackageMixin:
    @classmethod
    def from_function(cls, py_func, py_file):
        if not Path(py_file).resolve().is_relative_to(_PACKAGE):
            return None
        return super().from_function(py_func, py_file)

    def get_source_stamp(self):
        return _STAMP


class _UserProvidedLocator(_PackageMixin, caching.UserProvidedCacheLocator):
    """Caches under ``NUMBA_CACHE_DIR`` when it is set."""


class _InTreeLocator(_PackageMixin, caching.InTreeCacheLocator):
    """Caches next to the sources (a checkout, a writable install)."""


class _UserWideLocator(_PackageMixin, caching.UserWideCacheLocator):
    """Caches in the user's cache directory (a read-only install)."""


caching.CacheImpl._locator_classes[:0] = [_UserProvidedLocator, _InTreeLocator, _UserWideLocator]


def kernel(fn):
    """Compile ``fn`` in nopython mode, cached, with IEEE floating point as numpy has it: no
    fastmath (the golden logs are reproduced to 1e-9, and the order of sums is part of the
    result), and a division by zero gives inf or NaN, as it did on numpy arrays, instead of
    raising (``error_model="numpy"``; the guard and the planners' input checks judge the result)."""
    return numba.njit(cache=True, nogil=True, error_model="numpy")(fn)


def records(dtype: np.dtype, n: int = 1) -> np.ndarray:
    """``n`` zeroed records of ``dtype`` (a structured array; :func:`as_records`)."""
    return as_records(np.zeros(n, dtype))


def as_records(array: np.ndarray) -> np.ndarray:
    """A structured array as the kernels take it: itself when compiled (numba types a plain
    ndarray at C speed, a subclass in Python at every call), a ``numpy.recarray`` view when
    they run as plain Python (``NUMBA_DISABLE_JIT=1``), whose elements take attribute access
    (``state.k``) as compiled records do."""
    return array if JIT_ENABLED else array.view(np.recarray)


def stacked(*arrays: np.ndarray) -> np.ndarray:
    """One-element record arrays of one dtype as one array of their records (a copy), in
    order: what ``np.concatenate`` gives, at a tenth of its cost (it promotes the fields of
    a structured dtype at every call, about 70 us for a guard's)."""
    out = np.empty(len(arrays), arrays[0].dtype)
    for i, a in enumerate(arrays):
        out[i] = a[0]
    return as_records(out)
