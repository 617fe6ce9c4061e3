"""The robust follower's end game: what it does once the leader seems still.

While the leader moves, the robust follower tracks it (eqs. 5-12 on the filtered force,
:mod:`comanip.planners.robust`). Once the filter believes the leader still, three things change
(``docs/robust.md``, "The end game"):

1. **The wire is still, so the follower averages.** Its force is the variance-weighted mean of
   its raw readings, carried through its own moves by the wire law (the follower's
   ``_still_check``); its standard error falls as ``sigma_F / sqrt(n)``. A reading that does not
   fit that mean (:func:`still_residual`, an exponentially weighted test of the normalised
   residual) ends the still phase: the leader moved after all.
2. **Moves by the wire law, onto the stage's grid.** The follower's step is the correction of
   the part of the error its uncertainty cannot explain (a turn by eqs. 8-9, then the length),
   placed on a point the stage can reach whose wire gives the desired force best
   (:func:`grid_step`): on a 0.5 um grid the lengths reachable nearby are
   dense, so some point gives the force to a few mN where plain rounding could miss by 35 mN.
3. **The stiffness is learned from the follower's own moves** (:func:`learn_stiffness`): with
   the leader still, the force's change after a move of ``p`` um along the wire is ``K p``
   exactly, so the residual of the mean's prediction measures the error of the stiffness it
   was told.

Units: um, mN, mN/um.
"""

from __future__ import annotations

import math

from comanip import vec3
from comanip.jit import kernel
from comanip.wire import tension3

__all__ = ["still_residual", "learn_stiffness", "rescale_wire", "grid_step", "GRID_REACH"]

#: The grid points tried around a correction: offsets of -GRID_REACH..GRID_REACH stage steps per axis.
GRID_REACH = 2


@kernel
def still_residual(ewma, residual_mN, sd_mN, weight):
    """The still phase's test: the exponentially weighted mean of the normalised residual
    ``residual / sd`` (weight ``weight`` on the newest). Returns the new mean; a mean beyond
    2.5 (7.5 of its own standard deviations at weight 0.2) says the leader moved."""
    return (1.0 - weight) * ewma + weight * residual_mN / sd_mN


@kernel
def learn_stiffness(stiffness, variance, residual_mN, own_along_um, residual_var_mN2, lowest, highest):
    """One scalar Kalman update of the stiffness (mN/um) from a move of the follower's own.

    With the leader still, a move that lengthens the wire by ``own_along_um`` changes the force by
    ``K own_along_um``; the filter predicted it with the stiffness it holds, so the residual
    ``r = (K - K_hat) own_along_um`` (mN, plus the reading's and the filter's own error of
    variance ``residual_var_mN2``) measures ``K - K_hat``. Returns the new ``(K_hat, var)``, the
    estimate kept within ``[lowest, highest]``.
    """
    if own_along_um == 0.0:
        return stiffness, variance
    observed = stiffness + residual_mN / own_along_um
    obs_var = residual_var_mN2 / (own_along_um * own_along_um)
    gain = variance / (variance + obs_var)
    new = stiffness + gain * (observed - stiffness)
    return min(max(new, lowest), highest), (1.0 - gain) * variance


@kernel
def rescale_wire(x, stiffness_old, stiffness_new, natural_length):
    """Keep the filter's force when its stiffness changes: the wire vector's stretch
    ``|d| - l0`` scales by ``K_old / K_new`` (um, in place)."""
    d = (x[0], x[1], x[2])
    n = vec3.norm(d)
    if n <= 0.0:
        return
    length = natural_length + (n - natural_length) * stiffness_old / stiffness_new
    for i in range(3):
        x[i] = d[i] * length / n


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
