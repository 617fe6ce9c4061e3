"""Any pylablib stage object as a :class:`~comanip.hardware.stage.Stage` (um).

pylablib (https://pylablib.readthedocs.io) drives many stage controllers (Thorlabs Kinesis,
PI, SmarAct, Attocube, Standa, Newport, Trinamic, ...) with the method names the
:class:`~comanip.hardware.stage.Stage` protocol took (``move_by``, ``move_to``,
``get_position``, ``is_moving``, ``wait_move``, ``stop``), each in its own unit (m, deg or
steps) and, for a multi-axis controller, with an ``axis`` argument. :class:`PylablibStage`
is the thin layer between: a scale (device units per um) and a sign per frame axis, and the
device (and its axis) that drives each of the wire frame's x, y, z.

    from pylablib.devices import Thorlabs
    stage = PylablibStage([Thorlabs.KinesisMotor(sn) for sn in ("27000001", "27000002", "27000003")],
                          units_per_um=34.555, travel_um=[[-5000, 5000]] * 3)       # steps per um
    from pylablib.devices import SmarAct
    mcs = SmarAct.MCS2("network:sn:MCS2-00001234")
    stage = PylablibStage.multiaxis(mcs, axes=(0, 1, 2), units_per_um=1e-6, signs=(1, -1, 1))   # m per um

Nothing of pylablib is imported here: the adapter calls the object's methods by name (the
``pylablib`` extra installs pylablib itself for the device classes). An axis is passed as
the first argument where the device's method takes ``axis`` first (Attocube, Newport), as
``axis=`` otherwise (PI, SmarAct, Trinamic); a single-axis device gets none. Travel limits
(um, frame axes) are checked before anything is sent; a device's exception, or a position
that is not a finite number, is one line (:class:`~comanip.hardware.stage.StageError`,
:class:`~comanip.hardware.stage.StageProtocolError`).
"""

from __future__ import annotations

import inspect
import math
import time
from typing import Any, Sequence

import numpy as np

from comanip.hardware.stage.base import (
    AXES,
    DEFAULT_TRAVEL_UM,
    StageError,
    StageProtocolError,
    StageTimeout,
    as_travel,
    as_vector,
    check_timeout,
    check_travel,
    one_line,
)

__all__ = ["PylablibStage"]

_NO_AXIS = object()


def _three(name: str, value: Any) -> tuple[float, float, float]:
    if np.ndim(value) == 0:
        value = (value,) * 3
    try:
        v = tuple(float(x) for x in value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a number or three, got {value!r}") from None
    if len(v) != 3 or not all(math.isfinite(x) and x != 0 for x in v):
        raise ValueError(f"{name}: expected a nonzero finite number or three, got {value!r}")
    return v  # type: ignore[return-value]


class PylablibStage:
    """A :class:`~comanip.hardware.stage.Stage` over pylablib stage objects.

    ``axes``: three entries, the wire frame's x, y, z, each a single-axis device or a
    ``(device, axis)`` pair (see :meth:`multiaxis` for one device's three axes);
    ``units_per_um``: device units per um, one number or one per frame axis (1e-6 for a
    device in m, steps per um for a stepper); ``signs``: +1 or -1 per frame axis (-1: the
    device's axis points the other way); ``travel_um``: (3, 2) travel per frame axis (um),
    checked before any move; ``integer``: round device values to integers (an open-loop
    stepper that takes whole steps); ``poll_s``: pause (s) between ``is_moving`` polls in
    :meth:`wait_move`.
    """

    def __init__(self, axes: Sequence[Any], units_per_um: float | Sequence[float] = 1e-6, *,
                 signs: Sequence[float] = (1, 1, 1), travel_um=DEFAULT_TRAVEL_UM, integer: bool = False,
                 poll_s: float = 0.001):
        if len(axes) != 3:
            raise ValueError(f"axes: expected three entries (x, y, z), got {len(axes)}")
        self._axes = [tuple(a) if isinstance(a, tuple) else (a, _NO_AXIS) for a in axes]
        for name, (device, _axis) in zip(AXES, self._axes):
            for method in ("move_to", "get_position", "is_moving", "stop"):
                if not callable(getattr(device, method, None)):
                    raise ValueError(f"axes: the device of {name} ({type(device).__name__}) has no {method}()")
        self.units_per_um = _three("units_per_um", units_per_um)
        s = _three("signs", signs)
        if any(abs(x) != 1 for x in s):
            raise ValueError(f"signs: expected +1 or -1 per axis, got {signs!r}")
        self.signs = s
        self._travel = as_travel(travel_um)
        self.integer = bool(integer)
        self.poll_s = check_timeout("poll_s", poll_s)
        self._first_axis: dict[tuple[int, str], bool] = {}

    @classmethod
    def multiaxis(cls, device, axes: Sequence[Any] = ("x", "y", "z"), units_per_um=1e-6, **kwargs) -> "PylablibStage":
        """One multi-axis device: ``axes`` are its axis labels for the frame's x, y, z."""
        if len(axes) != 3:
            raise ValueError(f"axes: expected three axis labels (x, y, z), got {axes!r}")
        return cls([(device, a) for a in axes], units_per_um, **kwargs)

    # -- calls

    def _call(self, i: int, method: str, *args):
        device, axis = self._axes[i]
        fn = getattr(device, method)
        try:
            if axis is _NO_AXIS:
                return fn(*args)
            key = (id(device), method)
            first = self._first_axis.get(key)
            if first is None:
                try:
                    params = list(inspect.signature(fn).parameters)
                except (TypeError, ValueError):
                    params = []
                first = self._first_axis[key] = bool(params) and params[0] == "axis"
            return fn(axis, *args) if first else fn(*args, axis=axis)
        except StageError:
            raise
        except Exception as e:
            where = "" if axis is _NO_AXIS else f" axis {axis!r}"
            raise StageError(f"pylablib {type(device).__name__}.{method}{where} (frame {AXES[i]}): "
                             f"{one_line(e) or type(e).__name__}") from e

    def _to_device(self, i: int, um: float) -> float:
        v = self.signs[i] * self.units_per_um[i] * float(um)
        return float(round(v)) if self.integer else v

    # -- the Stage protocol

    @property
    def travel_um(self) -> np.ndarray:
        """(3, 2) travel range (um, frame axes), a copy."""
        return self._travel.copy()

    def get_position(self) -> np.ndarray:
        """The (3,) position (um): each axis' ``get_position`` over its scale and sign."""
        out = np.empty(3)
        for i in range(3):
            raw = self._call(i, "get_position")
            try:
                v = float(raw)
            except (TypeError, ValueError):
                v = math.nan
            if not math.isfinite(v):
                raise StageProtocolError(f"pylablib {type(self._axes[i][0]).__name__}.get_position (frame "
                                         f"{AXES[i]}) gave {one_line(repr(raw), 60)}, not a finite number")
            out[i] = v / (self.signs[i] * self.units_per_um[i])
        return out

    def move_to(self, target_um) -> None:
        """Each axis' ``move_to`` (device units) of the (3,) target (um), checked against the travel first."""
        target = check_travel(target_um, self._travel)
        for i in range(3):
            self._call(i, "move_to", self._to_device(i, target[i]))

    def move_by(self, delta_um) -> None:
        """Each moving axis' ``move_by`` (device units) of the (3,) delta (um); the target
        (the position now plus the delta) is checked against the travel first."""
        delta = as_vector("delta_um", delta_um)
        check_travel(self.get_position() + delta, self._travel)
        for i in range(3):
            if delta[i] != 0:
                device = self._axes[i][0]
                if callable(getattr(device, "move_by", None)):
                    self._call(i, "move_by", self._to_device(i, delta[i]))
                else:
                    position = self._call(i, "get_position")
                    self._call(i, "move_to", float(position) + self._to_device(i, delta[i]))

    def is_moving(self) -> bool:
        """True while an axis' ``is_moving`` is."""
        return any(bool(self._call(i, "is_moving")) for i in range(3))

    def wait_move(self, timeout_s: float) -> None:
        """Poll ``is_moving`` until no axis moves; after ``timeout_s`` (s) stop the axes and
        raise :class:`StageTimeout` (the devices' own ``wait_move`` differ in their timeouts)."""
        timeout = check_timeout("timeout_s", timeout_s)
        deadline = time.monotonic() + timeout
        while self.is_moving():
            if time.monotonic() >= deadline:
                try:
                    self.stop()
                except StageError:
                    pass
                raise StageTimeout(f"pylablib stage still moving after {timeout:g} s")
            if self.poll_s:
                time.sleep(self.poll_s)

    def move_to_and_wait(self, target_um, timeout_s: float = 1.0) -> np.ndarray:
        """:meth:`move_to`, :meth:`wait_move` (``timeout_s``, s), and the (3,) position (um) read back."""
        self.move_to(target_um)
        self.wait_move(timeout_s)
        return self.get_position()

    def stop(self) -> None:
        """Each axis' ``stop``; every axis is tried, the first failure is raised after."""
        first = None
        for i in range(3):
            try:
                self._call(i, "stop")
            except StageError as e:
                first = first or e
        if first is not None:
            raise first

    def __repr__(self) -> str:
        names = [type(d).__name__ + ("" if a is _NO_AXIS else f"[{a!r}]") for d, a in self._axes]
        return f"PylablibStage({', '.join(names)}, units_per_um={self.units_per_um})"
