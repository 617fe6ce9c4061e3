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
   (:func:`comanip.planners.grid.grid_step`): on a 0.5 um grid the lengths reachable nearby are
   dense, so some point gives the force to a few mN where plain rounding could miss by 35 mN.
3. **The stiffness is learned from the follower's own moves** (:func:`learn_stiffness`): with
   the leader still, the force's change after a move of ``p`` um along the wire is ``K p``
   exactly, so the residual of the mean's prediction measures the error of the stiffness it
   was told.

Units: um, mN, mN/um.
"""

from __future__ import annotations

from comanip import vec3
from comanip.jit import kernel

__all__ = ["still_residual", "learn_stiffness", "rescale_wire"]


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
