"""One arm's cycle: read -> guard -> plan -> execute, written once.

The simulated episode (:mod:`comanip.engine`), the batch and the agents on a bench
(:mod:`comanip.hardware.agent`) all hand an arm's reading to :func:`arm_cycle`, which asks
the arm's safety guard about the reading, lets the planner plan only from a reading the
guard accepts, and filters the planned increment through the guard. What the arm then
executes is the caller's business (a simulated stage, or a real one).

A planner is a tuple, and :func:`plan` steps it: ``(model, state)`` records for a leader,
``(model, state, history, errors)`` for a follower, or ``(increment, done)`` for an
increment planned elsewhere (a learned policy). Forces in mN, positions and increments in um.
"""

from __future__ import annotations

import numpy as np

from numba import types
from numba.extending import overload

from comanip.jit import kernel
from comanip.planners._inputs import FORCE_LIMIT_MN, POSITION_LIMIT_UM
from comanip.planners.follower import FollowerPlanner, follower_step
from comanip.planners.guard import NO_FAULT, guard_filter, reading_fault
from comanip.planners.leader import leader_step

__all__ = ["arm_cycle", "plan", "CYCLE_OK", "CYCLE_BAD_FORCE",
           "CYCLE_BAD_POSITION", "leader_cycle", "follower_cycle"]

#: What :func:`arm_cycle` says of an unguarded arm's inputs (a guarded arm is always OK:
#: its guard holds it on a bad reading).
CYCLE_OK, CYCLE_BAD_FORCE, CYCLE_BAD_POSITION = 0, 1, 2


def plan(planner, force, position):
    """The planner's step (um) from its reading (mN) and position (um), by what ``planner`` is:
    ``(model, state)`` a leader (:func:`~comanip.planners.leader.leader_step`), ``(model,
    state, history, errors)`` a follower (:func:`~comanip.planners.follower.follower_step`),
    three floats an increment planned elsewhere. Compiled, the choice is made by type (an
    overload), so the compiled callers cache."""
    if len(planner) == 4:
        return follower_step(planner[0], planner[1], planner[2], planner[3], force, position)
    if isinstance(planner[0], tuple):
        return planner[0]
    return leader_step(planner[0], planner[1], force, position)


@overload(plan, jit_options={"cache": True})
def _plan_by_type(planner, force, position):
    if len(planner) == 4:
        return lambda planner, force, position: follower_step(planner[0], planner[1], planner[2], planner[3],
                                                              force, position)
    if isinstance(planner[0], types.BaseTuple):
        return lambda planner, force, position: planner[0]
    return lambda planner, force, position: leader_step(planner[0], planner[1], force, position)


def checks_inputs(planner):
    """Whether an unguarded arm's reading and position are checked before planning: yes for a
    planner (it would refuse them), no for an increment planned elsewhere (whoever planned it
    saw the reading; nothing here plans from it)."""
    return not (len(planner) == 2 and isinstance(planner[0], tuple))


@overload(checks_inputs, jit_options={"cache": True})
def _checks_inputs_by_type(planner):
    given = len(planner) == 2 and isinstance(planner[0], types.BaseTuple)
    return lambda planner: not given


@kernel
def _within(v, limit):
    """Whether every component of ``v`` is within ``limit`` in magnitude (false for NaN)."""
    return abs(v[0]) <= limit and abs(v[1]) <= limit and abs(v[2]) <= limit     # false for NaN


@kernel
def arm_cycle(planner, guarded, guard_model, guard_state, force, sequence, position):
    """One arm's read -> guard -> plan: returns ``(planned, safe, status)`` increments (um).

    Without a guard (``guarded`` false) the planner plans from any reading it can take; a
    reading or position that is not finite (or beyond any bench) gives ``status``
    :data:`CYCLE_BAD_FORCE` / :data:`CYCLE_BAD_POSITION` and zero steps, and the caller
    refuses it as a planner would; an increment planned elsewhere passes unchecked
    (:func:`checks_inputs`). With a guard, a latched guard gives zero steps; a reading
    the guard would hold never reaches the planner (the guard records why); otherwise the
    planner's step passes through :func:`~comanip.planners.guard.guard_filter`.
    ``sequence`` is the reading's sequence number (stale readings).
    """
    zero = (0.0, 0.0, 0.0)
    if not guarded:
        if not checks_inputs(planner):
            planned = plan(planner, force, position)
            return planned, planned, CYCLE_OK
        if not _within(force, FORCE_LIMIT_MN):
            return zero, zero, CYCLE_BAD_FORCE
        if not _within(position, POSITION_LIMIT_UM):
            return zero, zero, CYCLE_BAD_POSITION
        planned = plan(planner, force, position)
        return planned, planned, CYCLE_OK
    if guard_state.stopped:
        return zero, zero, CYCLE_OK
    if reading_fault(guard_model, guard_state, force, True, sequence, False) != NO_FAULT:
        return zero, guard_filter(guard_model, guard_state, zero, True, force, NO_FAULT, True, sequence, True, position), CYCLE_OK
    planned = plan(planner, force, position)
    return planned, guard_filter(guard_model, guard_state, planned, True, force, NO_FAULT, True, sequence, True,
                                 position), CYCLE_OK


@kernel
def leader_cycle(models, states, guard_models, guard_states, force, sequence, position):
    """:func:`arm_cycle` for a leader and its guard held as one-element record arrays."""
    return arm_cycle((models[0], states[0]), True, guard_models[0], guard_states[0], force, sequence,
                     position)


@kernel
def follower_cycle(models, states, history, errors, guard_models, guard_states, force, sequence, position):
    """:func:`arm_cycle` for a follower and its guard held as one-element record arrays."""
    return arm_cycle((models[0], states[0], history, errors), True, guard_models[0],
                     guard_states[0], force, sequence, position)


@kernel
def given_cycle(step, guard_models, guard_states, force, sequence, position):
    """:func:`arm_cycle` for an increment planned elsewhere, through a guard held as arrays."""
    return arm_cycle((step, False), True, guard_models[0], guard_states[0], force, sequence, position)


def cycle(planner, guard, force, sequence: int, position) -> tuple[np.ndarray, np.ndarray]:
    """:func:`arm_cycle` for a :class:`~comanip.planners.LeaderPlanner` or
    :class:`~comanip.planners.FollowerPlanner` object and its
    :class:`~comanip.planners.guard.SafetyGuard` (both holders of records): ``(planned,
    safe)`` increments (um). ``force`` must be 3 numbers (NaN where missing)."""
    f = tuple(float(v) for v in force)
    x = tuple(float(v) for v in position)
    if isinstance(planner, FollowerPlanner):
        planned, safe, _ = follower_cycle(planner.model, planner.state, planner.history, planner.errors,
                                          guard.model, guard.state, f, int(sequence), x)
    else:
        planned, safe, _ = leader_cycle(planner.model, planner.state, guard.model, guard.state, f, int(sequence), x)
    return np.array(planned), np.array(safe)


__all__ += ["given_cycle", "cycle"]
