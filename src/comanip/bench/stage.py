"""A motorised stage of the bench: executes increments at a resolution, within travel limits.

:func:`stage_move` is the compiled kernel (a :data:`STAGE_MODEL` and a :data:`STAGE_STATE`
record); :class:`SimStage` holds one of each. :func:`round_to_resolution` is the stage's
rounding of a target to its step grid, the one rounding of every simulated stage (the
in-process bench's here, the socket bench's :class:`~comanip.hardware.stage.SimulatedStage`).
"""

from __future__ import annotations

import numpy as np

from comanip.jit import kernel, records

__all__ = ["SimStage", "STAGE_MODEL", "STAGE_STATE", "stage_move", "stage_model", "round_to_resolution"]

#: A stage's constants: where its own zero lies in the bench's frame (um), its resolution
#: (um; 0: exact) and its travel (um, half-range about its zero).
STAGE_MODEL = np.dtype([("origin", "f8", 3), ("resolution", "f8"), ("travel", "f8")])
#: Its state: the gripper's true position in the bench's frame (um), and whether an
#: obstacle blocks it.
STAGE_STATE = np.dtype([("position", "f8", 3), ("blocked", "?")])


@kernel
def round_to_resolution(position_um, resolution_um):
    """``position_um`` (um: a number, or an array of them) on the stage's step grid: the nearest
    multiple of ``resolution_um`` (um; ties to even), as it is for a resolution of 0."""
    if resolution_um > 0:
        return np.round(position_um / resolution_um) * resolution_um
    return position_um


@kernel
def stage_move(model, state, increment_um):
    """Execute an increment (um): the target in the stage's own frame, rounded to its
    resolution and clipped to its travel. Returns what was executed (um)."""
    if state.blocked:
        return (0.0, 0.0, 0.0)
    executed = [0.0, 0.0, 0.0]
    for i in range(3):
        own = round_to_resolution(state.position[i] - model.origin[i] + increment_um[i], model.resolution)
        own = min(max(own, -model.travel), model.travel)
        new = own + model.origin[i]
        executed[i] = new - state.position[i]
        state.position[i] = new
    return (executed[0], executed[1], executed[2])


def stage_model(resolution_um: float = 0.05, travel_um: float = 25_000.0, origin_um=(0.0, 0.0, 0.0)) -> np.ndarray:
    """A one-element :data:`STAGE_MODEL` array."""
    m = records(STAGE_MODEL)
    m[0]["origin"] = np.asarray(origin_um, float)
    m[0]["resolution"], m[0]["travel"] = float(resolution_um), float(travel_um)
    return m


@kernel
def _move_at(models, states, increment_um):
    return stage_move(models[0], states[0], increment_um)


class SimStage:
    """A 3-axis translation stage.

    ``origin_um`` is where the stage's own zero lies in the bench's frame: the stage reports
    positions in its own frame, as a real controller would. Targets are rounded to
    ``resolution_um`` and clipped to ``travel_um`` (half-range about the stage's zero).
    ``blocked`` makes it ignore commands.
    """

    def __init__(self, start_um, resolution_um: float = 0.05, travel_um: float = 25_000.0,
                 origin_um=(0.0, 0.0, 0.0)):
        self.model = stage_model(resolution_um, travel_um, origin_um)
        self.state = records(STAGE_STATE)
        self.state[0]["position"] = np.asarray(start_um, float)
        self.origin = self.model[0]["origin"].copy()
        self.resolution = float(resolution_um)
        self.travel = float(travel_um)

    @property
    def blocked(self) -> bool:
        return bool(self.state[0]["blocked"])

    @blocked.setter
    def blocked(self, value: bool) -> None:
        self.state[0]["blocked"] = bool(value)

    @property
    def true_position(self) -> np.ndarray:
        """The gripper's position in the bench's frame (um): the bench's truth, not a planner's."""
        return self.state[0]["position"].copy()

    def read_position(self) -> np.ndarray:
        """The read-back position in the stage's own frame (um)."""
        return self.state[0]["position"] - self.origin

    def move_by(self, increment_um) -> np.ndarray:
        """Execute an increment; return what was executed (um)."""
        return np.array(_move_at(self.model, self.state, tuple(float(v) for v in increment_um)))
