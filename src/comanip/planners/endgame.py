"""The robust follower's end game: what it does once the leader seems still.

While the leader moves, the robust follower tracks it (eqs. 5-12 on the filtered force,
:mod:`comanip.planners.robust`). Once the filter believes the leader still, three things change
(``docs/robust.md``, "The end game"):

1. **The wire is still, so the follower averages.** Its force is the mean of its raw
   readings with a 3 x 3 covariance (:func:`average_in`, the linear update of a constant),
   carried through its own moves by the wire law and its Jacobian (:func:`carry_covariance`);
   its standard error falls as ``sigma_F / sqrt(n)``. A reading that does not fit that mean
   (:func:`still_residual`, an exponentially weighted test of the normalised residual) ends the
   still phase: the leader moved after all.
2. **Moves by the wire law, onto the stage's grid.** The follower's step is the correction of
   the part of the error its uncertainty cannot explain (a turn by eqs. 8-9, then the length),
   placed on a point the stage can reach whose wire gives the desired force best
   (:func:`comanip.planners.grid.grid_step`): on a 0.5 um grid the lengths reachable nearby are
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
from comanip.planners.robust import _solve3, along_across

__all__ = ["still_residual", "learn_stiffness", "rescale_wire", "carry_covariance", "average_in"]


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
def carry_covariance(P, before_mN, after_mN, stiffness, natural_length, work):
    """Carry the mean force's covariance ``P`` (3x3, mN², in place) through a move of the
    follower's own that took the wire law's force from ``before_mN`` to ``after_mN``:
    ``P = J P J^T`` with ``J = dF'/dF`` the Jacobian of ``F -> tension(wire(F) - move)``,
    ``J = (K v v^T + |F'|/|d'| (I - v v^T)) (u u^T / K + |d|/|F| (I - u u^T))`` (``u``, ``v``:
    the wire's direction before and after, ``d``, ``d'``: the wire vectors). A move across the
    wire makes part of the error of the direction an error of the length, with its sign: two
    turns the same way add their errors. ``after_mN`` must be a taut wire's (a slack one has a
    zero Jacobian). ``work``: a scratch of at least 6x3."""
    u = vec3.unit(before_mN)
    v = vec3.unit(after_mN)
    fb, fa = vec3.norm(before_mN), vec3.norm(after_mN)
    b = (fb / stiffness + natural_length) / max(fb, 1e-12)       # |d|/|F| before
    a = fa / (fa / stiffness + natural_length)                     # |F'|/|d'| after
    for i in range(3):
        for j in range(3):
            acc = 0.0
            for r in range(3):
                acc += along_across(stiffness, a, v, i, r) * along_across(1.0 / stiffness, b, u, r, j)
            work[i, j] = acc                                        # J
    for i in range(3):                                              # P = J P J^T, by rows of J P
        jp0 = work[i, 0] * P[0, 0] + work[i, 1] * P[1, 0] + work[i, 2] * P[2, 0]
        jp1 = work[i, 0] * P[0, 1] + work[i, 1] * P[1, 1] + work[i, 2] * P[2, 1]
        jp2 = work[i, 0] * P[0, 2] + work[i, 1] * P[1, 2] + work[i, 2] * P[2, 2]
        row = (jp0, jp1, jp2)
        for j in range(3):
            work[3 + i, j] = row[0] * work[j, 0] + row[1] * work[j, 1] + row[2] * work[j, 2]
    for i in range(3):
        for j in range(3):
            P[i, j] = 0.5 * (work[3 + i, j] + work[3 + j, i])


@kernel
def average_in(mean_mN, P, reading_mN, sigma2, work):
    """Average a reading (mN, noise ``sigma2`` mN² per axis) into the mean force: the linear
    Kalman update of a constant, ``G = P (P + sigma² I)^-1``, ``mean += G (reading - mean)``,
    ``P = (I - G) P`` (symmetrised). Returns the new mean; ``P`` in place; ``work``: a scratch
    of at least 6x3. A reading is linear in the force, so the mean's direction averages as its
    length does."""
    for i in range(3):
        for j in range(3):
            work[i, j] = P[i, j] + (sigma2 if i == j else 0.0)       # S
    r = vec3.sub(reading_mN, mean_mN)
    for i in range(3):                                               # rows of G: (S^-1 P_i)^T
        g = _solve3(work, (P[i, 0], P[i, 1], P[i, 2]), sigma2)
        work[3 + i, 0], work[3 + i, 1], work[3 + i, 2] = g[0], g[1], g[2]
    mean = (mean_mN[0] + work[3, 0] * r[0] + work[3, 1] * r[1] + work[3, 2] * r[2],
            mean_mN[1] + work[4, 0] * r[0] + work[4, 1] * r[1] + work[4, 2] * r[2],
            mean_mN[2] + work[5, 0] * r[0] + work[5, 1] * r[1] + work[5, 2] * r[2])
    for i in range(3):                                               # (I - G) P into S's slot
        for j in range(3):
            work[i, j] = P[i, j] - (work[3 + i, 0] * P[0, j] + work[3 + i, 1] * P[1, j] + work[3 + i, 2] * P[2, j])
    for i in range(3):
        for j in range(3):
            P[i, j] = 0.5 * (work[i, j] + work[j, i])
    return mean
