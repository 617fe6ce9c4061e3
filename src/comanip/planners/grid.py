"""Moves on a stage's grid: a stage of resolution ``q`` (um per axis) moves by whole steps.

A stage rounds each commanded increment to its grid, so the length it adds to or takes from the
wire differs from the planned one by up to ``sqrt(3) q / 2`` (0.43 um on a 0.5 um stage: 30 mN on
a 69.3 mN/um wire). The part of a move that matters to the force is its component along the
wire; among the moves of whole steps near the planned one, some match that component to within
hundredths of a um while erring a little across the wire, which barely changes the force and
which the next step corrects. A planner that picks that move itself knows what its stage will
do: :func:`grid_move` for a tracking step, :func:`grid_step` (by the wire law) for the end game's last moves.

Units: um. Vectors are 3-tuples.
"""

from __future__ import annotations

import math

from comanip import vec3
from comanip.jit import kernel
from comanip.wire import tension3

__all__ = ["as_made", "grid_move", "grid_step", "ACROSS_WEIGHT", "GRID_REACH"]

#: The grid points :func:`grid_step` tries around a correction: offsets of -GRID_REACH..GRID_REACH
#: stage steps per axis.
GRID_REACH = 2

#: How much an error across the wire (um) counts against one along it in :func:`grid_move`:
#: a 1 um sideways error weighs as 0.05 um along the wire (3.5 mN on a 69.3 mN/um wire).
ACROSS_WEIGHT = 0.05


@kernel
def as_made(step_um, resolution_um):
    """The move a stage of ``resolution_um`` (um per axis; 0: continuous) makes of ``step_um``
    (um) from a point of its grid: each axis rounded to whole stage steps, ties to even (the
    bench's stage, :func:`comanip.bench.stage.round_to_resolution`, rounds so)."""
    if resolution_um <= 0.0:
        return step_um
    q = resolution_um
    return (round(step_um[0] / q) * q, round(step_um[1] / q) * q, round(step_um[2] / q) * q)


@kernel
def grid_move(step_um, direction, resolution_um, max_step_um):
    """The move of whole stage steps nearest ``step_um`` along the unit vector ``direction`` (the
    wire, um). The moves within one stage step of the per-axis rounding of ``step_um`` and within
    ``max_step_um`` are tried; the cost is the error along ``direction`` plus
    :data:`ACROSS_WEIGHT` times the whole error. A continuous stage (``resolution_um`` 0) moves
    by the step itself; a zero step is no move."""
    if resolution_um <= 0.0 or vec3.norm(step_um) == 0.0:
        return step_um
    q = resolution_um
    c0, c1, c2 = round(step_um[0] / q), round(step_um[1] / q), round(step_um[2] / q)
    best = (0.0, 0.0, 0.0)          # kept only when no move near the rounding is within max_step
    best_cost = math.inf
    for i in range(-1, 2):
        for j in range(-1, 2):
            for k in range(-1, 2):
                move = ((c0 + i) * q, (c1 + j) * q, (c2 + k) * q)
                if vec3.norm(move) > max_step_um:
                    continue
                error = vec3.sub(move, step_um)
                cost = abs(vec3.dot(error, direction)) + ACROSS_WEIGHT * vec3.norm(error)
                if cost < best_cost:
                    best, best_cost = move, cost
    return best


@kernel
def grid_step(wire_um, step_um, desired_mN, stiffness, natural_length, resolution_um, max_step):
    """The move (um) onto a reachable point near ``x + step_um`` whose wire gives the desired force best.

    A stage of ``resolution_um`` per axis moves by whole stage steps. Around ``step_um`` (first
    scaled to ``max_step``) every move of whole steps within :data:`GRID_REACH` of its rounding
    per axis, and within ``max_step``, is tried: the wire after it, ``d - move``, gives by the
    wire law a force, and the move whose force is nearest ``desired_mN`` wins (the shorter move
    on a tie). A zero ``step_um`` is no move; on a continuous stage the step itself. Returns the
    move and the force error it predicts (mN).
    """
    n = vec3.norm(step_um)
    if n == 0.0:
        return (0.0, 0.0, 0.0), vec3.norm(vec3.sub(tension3(wire_um, stiffness, natural_length), desired_mN))
    if n > max_step:
        step_um = vec3.scale(step_um, max_step / n)
    if resolution_um <= 0.0:
        moved = vec3.sub(wire_um, step_um)
        return step_um, vec3.norm(vec3.sub(tension3(moved, stiffness, natural_length), desired_mN))
    q = resolution_um
    c0, c1, c2 = round(step_um[0] / q), round(step_um[1] / q), round(step_um[2] / q)
    best = (0.0, 0.0, 0.0)
    best_cost = math.inf
    best_len = math.inf
    r = GRID_REACH
    for i in range(-r, r + 1):
        for j in range(-r, r + 1):
            for k in range(-r, r + 1):
                move = ((c0 + i) * q, (c1 + j) * q, (c2 + k) * q)
                length = vec3.norm(move)
                if length > max_step:
                    continue
                force = tension3(vec3.sub(wire_um, move), stiffness, natural_length)
                cost = vec3.norm(vec3.sub(force, desired_mN))
                if cost < best_cost - 1e-9 or (abs(cost - best_cost) <= 1e-9 and length < best_len):
                    best, best_cost, best_len = move, cost, length
    return best, best_cost
