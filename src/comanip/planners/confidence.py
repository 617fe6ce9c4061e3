"""The follower's confidence in its estimate of the leader, eqs. 15-21.

Before each step the follower predicts the force it would read if the leader
moved exactly as estimated (eq. 15); after the step it compares the prediction
with the reading (eq. 16). A small error raises the confidence (eq. 19, first
branch); a large one lowers it, slowly, moderately or quickly according to which
of the eight cases of Sec. III-C holds (eqs. 17, 20). The confidence is updated
multiplicatively and kept in [C_min, 1] (eqs. 18, 21).

Forces in mN, stiffness in mN/um, lengths in um.
"""

from __future__ import annotations

import math

import numpy as np

from comanip.wire import norm3, tension, wire_vector

__all__ = [
    "expected_force",
    "force_offset",
    "confidence_case",
    "CASE_RATE",
    "confidence_factor",
    "update_confidence",
]


def expected_force(force_prev_mN: np.ndarray, compensation_prev_um: np.ndarray, stiffness: float,
                   natural_length: float, model: str = "estimate",
                   estimate_prev_um: np.ndarray | None = None,
                   following_prev_um: np.ndarray | None = None,
                   wire_prev_um: np.ndarray | None = None) -> np.ndarray:
    """Eq. 15: the force expected now if the leader moved as the follower expected, in mN.

    Three forms (docs/readings.md):

    * ``"literal"``: the paper's ``F(k-1) - K Δc_b(k-1)``, a zero-length spring, stiff
      in every direction; a sideways direction compensation that changes the real
      force by a fraction of one mN changes this prediction by hundreds.
    * ``"wire"``: the same statement with the wire relation: the wire vector
      ``F/K + l0 u`` shortened by the compensation, turned back into a force. It
      assumes the leader moved by the follower's own following motion ``Δm_b``.
    * ``"estimate"`` (the default): the leader moved by the estimate ``Δx̂(k-1)`` and
      the follower by what it planned, ``Δc_b + Δm_b``. It equals ``"wire"`` when
      ``C = 1`` (then ``Δm_b = Δx̂``); below that it still judges the estimate and not
      the share of it the follower dared to take, so a low confidence can rise
      again. With ``"wire"`` a follower that trusts little follows little, its
      prediction is off by the leader's whole step, and its confidence stays low.

    ``wire_prev_um``, if given, is ``wire_vector(force_prev_mN)`` already computed.
    """
    if model == "literal":
        return np.asarray(force_prev_mN, float) - stiffness * np.asarray(compensation_prev_um, float)
    d_prev = wire_vector(force_prev_mN, stiffness, natural_length) if wire_prev_um is None else wire_prev_um
    d = d_prev - compensation_prev_um
    if model == "estimate":
        d = d + np.asarray(estimate_prev_um, float) - np.asarray(following_prev_um, float)
    return tension(d, stiffness, natural_length)


def force_offset(force_mN: np.ndarray, desired_norm_mN: float) -> float:
    """Eq. 17: ``f(F) = |F| - |F_d|``, positive for a force above the desired one (mN)."""
    return norm3(np.asarray(force_mN, float)) - desired_norm_mN


# The rate of each case of Sec. III-C (Table I): which of k_s, k_m, k_l applies.
CASE_RATE = {1: "slow", 2: "quick", 3: "slow", 4: "quick", 5: "quick", 6: "moderate",
             7: "moderate", 8: "quick", 9: "quick"}


def confidence_case(f_expected: float, f_measured: float) -> int:
    """Which of the eight cases of Sec. III-C the offsets fall in (eq. 20); 9 for none.

    ``f_expected = f(F̃)`` and ``f_measured = f(F)`` (eq. 17). Eq. 20 in words: the
    decrease is slow (cases 1, 3) when the real force lies on the same side of the
    desired one as the expected force and closer to it; moderate (cases 6, 7) when
    it lies on the other side but still closer; quick otherwise (2, 4, 5, 8, and
    any other configuration). Boundaries are resolved in the order of eq. 20.
    """
    fe, fm = f_expected, f_measured
    if fe * fm >= 0 and abs(fe) > abs(fm):          # eq. 20, k_s
        return 1 if fe > 0 or (fe == 0 and fm >= 0) else 3
    if fe * fm <= 0 and fe * (fe + fm) > 0:         # eq. 20, k_m
        return 6 if fe > 0 else 7
    # eq. 20, "otherwise": k_l. Name the case for the diagnostics.
    if fe * fm >= 0:
        return 2 if (fm > 0 or fe > 0) else (4 if (fm < 0 or fe < 0) else 9)
    return 5 if fe >= 0 else 8


def confidence_factor(error_norm_mN: float, f_expected: float, f_measured: float, eps_mN: float,
                      k_xi1: float, k_slow: float, k_moderate: float, k_quick: float
                      ) -> tuple[float, int]:
    """Eqs. 19-20: the confidence factor ``ξ_C`` and the case that set it.

    ``ξ_C = exp(-k_ξ1 (|ΔF̃| - ε))`` (>= 1) when ``|ΔF̃| <= ε`` (case 0: well planned),
    else ``exp(-k_ξ2 |ΔF̃|)`` (< 1) with ``k_ξ2`` the rate of the case (eq. 20).
    The "2" printed before the ``e`` in the paper is the subscript of the norm.
    """
    if error_norm_mN <= eps_mN:
        return math.exp(-k_xi1 * (error_norm_mN - eps_mN)), 0
    case = confidence_case(f_expected, f_measured)
    rate = k_slow if CASE_RATE[case] == "slow" else k_moderate if CASE_RATE[case] == "moderate" else k_quick
    return math.exp(-rate * error_norm_mN), case


def update_confidence(confidence_prev: float, factor: float, min_confidence: float) -> float:
    """Eqs. 18 and 21: ``C = min(ξ_C C(k-1), 1)``, and never below ``min_confidence``.

    The floor is not in the paper: the update is multiplicative, so a confidence
    that reached zero would stay there for good.
    """
    return min(max(factor * confidence_prev, min_confidence), 1.0)
