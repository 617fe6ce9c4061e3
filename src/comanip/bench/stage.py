"""A motorised stage of the bench: executes increments at a resolution, within travel limits."""

from __future__ import annotations

import numpy as np

__all__ = ["SimStage"]


class SimStage:
    """A 3-axis translation stage.

    ``origin_um`` is where the stage's own zero lies in the bench's frame: the
    stage reports positions in its own frame, as a real controller would.
    Targets are rounded to ``resolution_um`` and clipped to ``travel_um``
    (half-range about the stage's zero). ``blocked`` makes it ignore commands.
    """

    def __init__(self, start_um, resolution_um: float = 0.05, travel_um: float = 25_000.0,
                 origin_um=(0.0, 0.0, 0.0)):
        self.origin = np.asarray(origin_um, float)
        self.resolution = float(resolution_um)
        self.travel = float(travel_um)
        self._true = np.asarray(start_um, float).copy()   # bench frame
        self.blocked = False

    @property
    def true_position(self) -> np.ndarray:
        """The gripper's position in the bench's frame (um): the bench's truth, not a planner's."""
        return self._true.copy()

    def read_position(self) -> np.ndarray:
        """The read-back position in the stage's own frame (um)."""
        return self._true - self.origin

    def move_by(self, increment_um: np.ndarray) -> np.ndarray:
        """Execute an increment; return what was executed (um)."""
        if self.blocked:
            return np.zeros(3)
        own = self._true - self.origin + np.asarray(increment_um, float)
        if self.resolution > 0:
            own = np.round(own / self.resolution) * self.resolution
        own = np.clip(own, -self.travel, self.travel)
        new = own + self.origin
        executed = new - self._true
        self._true = new
        return executed
