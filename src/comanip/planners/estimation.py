"""The follower's estimate of the leader's intention, eqs. 12-14.

Eq. 13 rebuilds the leader's last move, one step late, from the follower's own executed
move and the change of the wire vector that its sensor implies. Eq. 14 smooths those
reconstructions into an estimate of the leader's next move, and eq. 12 blends that
estimate into the follower's following motion by its confidence.

Lengths in um, forces in mN, stiffness in mN/um; vectors are 3-tuples (compiled kernels).
"""

from __future__ import annotations

import numpy as np

from comanip import vec3
from comanip.jit import kernel
from comanip.wire import wire_vector3

__all__ = ["reconstruct_leader_step", "estimator_update", "LeaderStepEstimator", "following_motion",
           "estimator_weights"]


@kernel
def reconstruct_leader_step(follower_step_um, force_mN, force_prev_mN, stiffness, natural_length):
    """Eq. 13: the leader's move ``Δx_ba(k-1)`` between the last two readings, in um.

    ``Δx_b(k-1) + (F(k) - F(k-1))/K + l0 (F(k)/|F(k)| - F(k-1)/|F(k-1)|)``: the follower's
    executed move plus the change of the wire vector. Exact for a taut wire without noise;
    the ``l0`` term multiplies direction noise by about 3200 um.
    """
    d = wire_vector3(force_mN, stiffness, natural_length)
    d_prev = wire_vector3(force_prev_mN, stiffness, natural_length)
    return vec3.sub(vec3.add(follower_step_um, d), d_prev)


def estimator_weights(window: int, gamma1: float) -> np.ndarray:
    """The normalised weights ``γ1^i / Σ γ1^j`` (i = 1..n1) of eq. 14."""
    w = gamma1 ** np.arange(1, window + 1, dtype=float)
    return w / w.sum()


@kernel
def estimator_update(history, count, estimate_um, reconstructed_um, gamma1):
    """Eq. 14: ``Δx̂(k) = Δx̂(k-1) + Σ_i γ1^i (Δx_ba(k-i) - Δx̂(k-i)) / Σ_i γ1^i``.

    ``history`` (n1 x 3, um) holds the errors between the reconstructions of the leader's
    moves (eq. 13) and the estimates made for them, newest first, ``count`` of them valid.
    The new error ``reconstructed - estimate`` is pushed in front and the estimate corrected
    by the discounted mean of the errors held; while fewer than n1 exist, the weights of
    those present are renormalised, so the first estimate equals the first reconstruction.
    Returns the new estimate (um) and count.
    """
    window = history.shape[0]
    n = min(count + 1, window)
    for i in range(n - 1, 0, -1):
        history[i, 0], history[i, 1], history[i, 2] = history[i - 1, 0], history[i - 1, 1], history[i - 1, 2]
    e = vec3.sub(reconstructed_um, estimate_um)
    history[0, 0], history[0, 1], history[0, 2] = e[0], e[1], e[2]
    total = 0.0
    g = 1.0
    for i in range(n):
        g *= gamma1
        total += g
    g = gamma1
    cx, cy, cz = 0.0, 0.0, 0.0
    for i in range(n):
        w = g / total
        cx += w * history[i, 0]
        cy += w * history[i, 1]
        cz += w * history[i, 2]
        g *= gamma1
    return (estimate_um[0] + cx, estimate_um[1] + cy, estimate_um[2] + cz), n


class LeaderStepEstimator:
    """Eq. 14 as an object (:func:`estimator_update` on a history of its own)."""

    def __init__(self, window: int, gamma1: float):
        self.window = int(window)
        self.gamma1 = float(gamma1)
        self.reset()

    def reset(self) -> None:
        """Forget everything: the estimate is zero and there is no error history."""
        self.estimate = np.zeros(3)
        self._history = np.zeros((self.window, 3))
        self._count = 0

    def update(self, reconstructed_um) -> np.ndarray:
        """Take the reconstruction of the move the current estimate was made for; return the new estimate (um)."""
        r = tuple(float(v) for v in reconstructed_um)
        est, self._count = estimator_update(self._history, self._count, tuple(self.estimate.tolist()), r,
                                            self.gamma1)
        self.estimate = np.array(est)
        return self.estimate


@kernel
def following_motion(confidence, estimate_um, previous_um):
    """Eq. 12: ``Δm_b(k) = C(k) Δx̂(k) + (1 - C(k)) Δm_b(k-1)``, in um."""
    return vec3.add(vec3.scale(estimate_um, confidence), vec3.scale(previous_um, 1.0 - confidence))
