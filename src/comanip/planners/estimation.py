"""The follower's estimate of the leader's intention, eqs. 12-14.

Eq. 13 rebuilds the leader's last move, one step late, from the follower's own
executed move and the change of the wire vector that its sensor implies. Eq. 14
smooths those reconstructions into an estimate of the leader's next move, and
eq. 12 blends that estimate into the follower's following motion by its confidence.

Lengths in um, forces in mN, stiffness in mN/um.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from comanip.wire import wire_vector

__all__ = ["reconstruct_leader_step", "LeaderStepEstimator", "following_motion", "estimator_weights"]


def reconstruct_leader_step(follower_step_um: np.ndarray, force_mN: np.ndarray,
                            force_prev_mN: np.ndarray, stiffness: float,
                            natural_length: float, wire_um: np.ndarray | None = None,
                            wire_prev_um: np.ndarray | None = None) -> np.ndarray:
    """Eq. 13: the leader's move ``Δx_ba(k-1)`` between the last two readings, in um.

    ``Δx_b(k-1) + (F(k) - F(k-1))/K + l0 (F(k)/|F(k)| - F(k-1)/|F(k-1)|)``: the
    follower's executed move plus the change of the wire vector. Exact for a taut
    wire without noise; the ``l0`` term multiplies direction noise by about 3200 um.
    ``wire_um``/``wire_prev_um``, if given, are the two wire vectors already computed.
    """
    d = wire_vector(force_mN, stiffness, natural_length) if wire_um is None else wire_um
    d_prev = wire_vector(force_prev_mN, stiffness, natural_length) if wire_prev_um is None else wire_prev_um
    return np.asarray(follower_step_um, float) + d - d_prev


def estimator_weights(window: int, gamma1: float) -> np.ndarray:
    """The normalised weights ``γ1^i / Σ γ1^j`` (i = 1..n1) of eq. 14."""
    w = gamma1 ** np.arange(1, window + 1, dtype=float)
    return w / w.sum()


class LeaderStepEstimator:
    """Eq. 14: ``Δx̂(k) = Δx̂(k-1) + Σ_i γ1^i (Δx_ba(k-i) - Δx̂(k-i)) / Σ_i γ1^i``.

    The correction is the discounted mean of the last ``window`` (n1) errors between
    the reconstruction of a leader move (eq. 13) and the estimate that was made for
    it. While fewer than ``window`` errors exist, the weights of those present are
    renormalised, so the first estimate equals the first reconstruction.
    """

    def __init__(self, window: int, gamma1: float):
        self.window = int(window)
        self.gamma1 = float(gamma1)
        self._weights = [estimator_weights(n, self.gamma1) for n in range(1, self.window + 1)]
        self.reset()

    def reset(self) -> None:
        """Forget everything: the estimate is zero and there is no error history."""
        self.estimate = np.zeros(3)
        self._errors: deque[np.ndarray] = deque(maxlen=self.window)  # newest first

    def update(self, reconstructed_um: np.ndarray) -> np.ndarray:
        """Take the reconstruction of the move the current estimate was made for; return the new estimate (um)."""
        self._errors.appendleft(np.asarray(reconstructed_um, float) - self.estimate)
        w = self._weights[len(self._errors) - 1]
        correction = w[0] * self._errors[0]
        for i in range(1, len(self._errors)):
            correction = correction + w[i] * self._errors[i]
        self.estimate = self.estimate + correction
        return self.estimate


def following_motion(confidence: float, estimate_um: np.ndarray, previous_um: np.ndarray) -> np.ndarray:
    """Eq. 12: ``Δm_b(k) = C(k) Δx̂(k) + (1 - C(k)) Δm_b(k-1)``, in um."""
    return confidence * np.asarray(estimate_um, float) + (1.0 - confidence) * np.asarray(previous_um, float)
