"""The :class:`Stage` protocol every stage driver implements, its errors and its checks.

Positions, moves, limits and resolution are in um (micrometres). The method names are
pylablib's (``move_by``, ``move_to``, ``get_position``, ``is_moving``, ``wait_move``,
``stop``), so a pylablib stage object fits through a thin adapter
(:mod:`comanip.hardware.pylablib_stage`). Travel limits are checked before anything is
sent: a move whose target leaves the travel range raises :class:`TravelLimitError` and
nothing moves; a non-finite or wrongly shaped vector raises ValueError and nothing moves.
"""

from __future__ import annotations

import math
from typing import Any, Protocol, runtime_checkable

import numpy as np

__all__ = [
    "AXES",
    "DEFAULT_TRAVEL_UM",
    "Stage",
    "StageError",
    "TravelLimitError",
    "StageLimitError",
    "StageProtocolError",
    "StageTimeout",
    "as_vector",
    "as_travel",
    "check_travel",
    "check_timeout",
    "one_line",
    "shortening_first",
]

AXES = ("x", "y", "z")
#: (3, 2) travel range (um) of a stage built without one.
DEFAULT_TRAVEL_UM = ((-25000.0, 25000.0),) * 3


class StageError(Exception):
    """A stage refused a request or could not be reached."""


class TravelLimitError(StageError):
    """A move's target lies outside the stage's travel range; nothing moved."""


class StageLimitError(StageError):
    """The controller reports a limit switch (hard or soft) on an axis; the stage was stopped."""


class StageProtocolError(StageError):
    """A controller's reply did not follow its protocol."""


class StageTimeout(StageError, TimeoutError):
    """A controller did not answer, or a move did not end, within the timeout."""


@runtime_checkable
class Stage(Protocol):
    """What the planners and the bench need from a 3-axis stage (um throughout).

    A driver may also offer ``move_to_and_wait(target_um, timeout_s) -> (3,) position``
    (move, wait, read back in one call); the agent uses it where it is there.
    """

    @property
    def travel_um(self) -> np.ndarray:
        """(3, 2) travel range: low and high limit per axis (um)."""
        ...

    def move_by(self, delta_um) -> None:
        """Move by the (3,) vector ``delta_um`` (um)."""
        ...

    def move_to(self, target_um) -> None:
        """Move to the (3,) position ``target_um`` (um)."""
        ...

    def get_position(self) -> np.ndarray:
        """The (3,) position (um)."""
        ...

    def is_moving(self) -> bool:
        """True while an axis is moving."""
        ...

    def wait_move(self, timeout_s: float) -> None:
        """Return when no axis moves; :class:`StageTimeout` after ``timeout_s`` (s)."""
        ...

    def stop(self) -> None:
        """Stop all axes now."""
        ...


def as_vector(name: str, value: Any) -> np.ndarray:
    """``value`` as a finite (3,) float array (um); one-line ValueError naming ``name`` otherwise."""
    try:
        v = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected 3 numbers (um), got {value!r}") from None
    if v.shape != (3,):
        raise ValueError(f"{name}: expected shape (3,), got {v.shape}")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{name}: must be finite, got {v.tolist()}")
    return v


def as_travel(value: Any) -> np.ndarray:
    """``value`` as a (3, 2) travel range (um, low < high per axis); one-line ValueError otherwise."""
    try:
        t = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"travel_um: expected (3, 2) limits (um), got {value!r}") from None
    if t.shape != (3, 2):
        raise ValueError(f"travel_um: expected shape (3, 2), got {t.shape}")
    if not np.all(np.isfinite(t)):
        raise ValueError(f"travel_um: must be finite, got {t.tolist()}")
    for axis, (low, high) in zip(AXES, t):
        if not low < high:
            raise ValueError(f"travel_um: axis {axis} needs low < high, got {low:g} .. {high:g}")
    return t


def check_travel(target_um: Any, travel_um: Any) -> np.ndarray:
    """The target as a (3,) array (um) if it lies inside ``travel_um`` ((3, 2), um).

    ValueError for a non-finite or wrongly shaped target; :class:`TravelLimitError`
    naming the first axis and limit it crosses otherwise.
    """
    target = as_vector("target_um", target_um)
    travel = np.asarray(travel_um, dtype=float)
    for axis, x, (low, high) in zip(AXES, target, travel):
        if x < low:
            raise TravelLimitError(f"axis {axis}: target {x:g} um is below the travel limit {low:g} um")
        if x > high:
            raise TravelLimitError(f"axis {axis}: target {x:g} um is above the travel limit {high:g} um")
    return target


def check_timeout(name: str, value: Any, *, allow_zero: bool = True) -> float:
    """``value`` as a finite number of seconds (>= 0, or > 0 without ``allow_zero``)."""
    try:
        t = float(value)
    except (TypeError, ValueError):
        t = math.nan
    if not (math.isfinite(t) and (t >= 0 if allow_zero else t > 0)):
        want = "a finite number >= 0" if allow_zero else "a positive finite number"
        raise ValueError(f"{name}: expected {want} (s), got {value!r}")
    return t


def shortening_first(delta_um: Any, force_mN: Any) -> list[int]:
    """The order (axis indices 0-2) in which a controller that runs its axes one after another
    should move them by ``delta_um`` (um): the axes that shorten the wire first, that is those
    whose part of the move points along ``force_mN`` (the wire's pull on this gripper, towards
    the other arm), the ones that lengthen it last. Then no state on the way stretches the wire
    more than the start or the end of the move, which the guard judged."""
    delta = np.asarray(delta_um, float)
    force = np.asarray(force_mN, float)
    if not (np.all(np.isfinite(delta)) and np.all(np.isfinite(force))):
        return [0, 1, 2]
    return sorted(range(3), key=lambda j: -force[j] * delta[j])


def one_line(text: Any, limit: int = 200) -> str:
    """``text`` on one line (whitespace runs as one space), at most ``limit`` characters."""
    return " ".join(str(text).split())[:limit]
