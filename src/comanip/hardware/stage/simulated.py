"""An in-process stage for the simulated bench and tests: instant moves on a step grid (um)."""

from __future__ import annotations

import math
import threading

import numpy as np

from comanip.bench.stage import round_to_resolution
from comanip.hardware.stage.base import DEFAULT_TRAVEL_UM, TravelLimitError, as_travel, as_vector, check_travel

__all__ = ["SimulatedStage"]


class SimulatedStage:
    """An in-process stage that moves instantly to each target, quantised to ``resolution_um``.

    ``position_um``: (3,) start (um), inside ``travel_um``; ``travel_um``: (3, 2) low
    and high limit per axis (um); ``resolution_um``: the step (um) a target is rounded
    to (at least 1e-6 um). ``move_count`` counts the moves carried out. Safe to share
    between threads (a stage server's thread and the bench).
    """

    def __init__(self, position_um=(0.0, 0.0, 0.0), travel_um=DEFAULT_TRAVEL_UM,
                 resolution_um: float = 0.05):
        self._travel = as_travel(travel_um)
        res = float(resolution_um)
        if not (math.isfinite(res) and res >= 1e-6):
            raise ValueError(f"resolution_um: expected a finite number >= 1e-6 um, got {resolution_um!r}")
        self.resolution_um = res
        try:
            start = check_travel(as_vector("position_um", position_um), self._travel)
        except TravelLimitError as e:
            raise ValueError(f"position_um: {e}") from None
        self._lock = threading.Lock()
        self._position = self._quantise(start)
        self.move_count = 0

    @property
    def travel_um(self) -> np.ndarray:
        """(3, 2) travel range (um), a copy."""
        return self._travel.copy()

    def _quantise(self, target: np.ndarray) -> np.ndarray:
        # the bench's stage rounding (comanip.bench.stage, as the in-process episode's stages
        # round); the read-back to 1e-9 um, as a controller reports it, drops the float noise
        # of k * resolution (0.15000000000000002)
        q = np.round(round_to_resolution(np.asarray(target, dtype=float), self.resolution_um), 9)
        # a limit need not sit on the step grid: never round past it
        return np.clip(q, self._travel[:, 0], self._travel[:, 1])

    def move_to(self, target_um) -> None:
        """Move to ``target_um`` (3,) (um), rounded to the resolution."""
        target = check_travel(target_um, self._travel)
        with self._lock:
            self._position = self._quantise(target)
            self.move_count += 1

    def move_by(self, delta_um) -> None:
        """Move by ``delta_um`` (3,) (um) from the current position."""
        delta = as_vector("delta_um", delta_um)
        with self._lock:
            target = check_travel(self._position + delta, self._travel)
            self._position = self._quantise(target)
            self.move_count += 1

    def get_position(self) -> np.ndarray:
        """The (3,) position (um), a copy."""
        with self._lock:
            return self._position.copy()

    def is_moving(self) -> bool:
        """Always False: moves end as they start."""
        return False

    def wait_move(self, timeout_s: float = 0.0) -> None:
        """Returns at once: moves end as they start."""

    def stop(self) -> None:
        """Nothing to stop."""

    def __repr__(self) -> str:
        return f"SimulatedStage(position_um={self.get_position().tolist()}, resolution_um={self.resolution_um:g})"
