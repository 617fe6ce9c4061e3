"""The follower's confidence in its estimate of the leader, eqs. 15-21.

Before each step the follower predicts the force it would read if the leader moved exactly
as estimated (eq. 15); after the step it compares the prediction with the reading (eq. 16).
A small error raises the confidence (eq. 19, first branch); a large one lowers it, slowly,
moderately or quickly according to which of the eight cases of Sec. III-C holds (eqs. 17,
20). The confidence is updated multiplicatively and kept in [C_min, 1] (eqs. 18, 21).

Forces in mN, stiffness in mN/um, lengths in um; vectors are 3-tuples (compiled kernels).
"""

from __future__ import annotations

import math

from comanip import vec3
from comanip.jit import kernel
from comanip.wire import tension3, wire_vector3

__all__ = ["expected_force", "EXPECTED_FORCE_MODELS", "force_offset", "confidence_case", "CASE_RATE",
           "confidence_factor", "update_confidence"]

#: The forms of eq. 15, as :func:`expected_force`'s ``model`` code indexes them.
EXPECTED_FORCE_MODELS = ("estimate", "wire", "literal")


@kernel
def expected_force(force_prev_mN, compensation_prev_um, stiffness, natural_length, model,
                   estimate_prev_um, following_prev_um):
    """Eq. 15: the force expected now if the leader moved as the follower expected, in mN.

    Three forms (``model`` indexes :data:`EXPECTED_FORCE_MODELS`; docs/readings.md):

    * 2, ``"literal"``: the paper's ``F(k-1) - K Δc_b(k-1)``, a zero-length spring, stiff in
      every direction; a sideways direction compensation that changes the real force by a
      fraction of one mN changes this prediction by hundreds.
    * 1, ``"wire"``: the same statement with the wire relation: the wire vector
      ``F/K + l0 u`` shortened by the compensation, turned back into a force. It assumes
      the leader moved by the follower's own following motion ``Δm_b``.
    * 0, ``"estimate"`` (the default): the leader moved by the estimate ``Δx̂(k-1)`` and the
      follower by what it planned, ``Δc_b + Δm_b``. It equals ``"wire"`` when ``C = 1``
      (then ``Δm_b = Δx̂``); below that it still judges the estimate and not the share of it
      the follower dared to take, so a low confidence can rise again.
    """
    if model == 2:
        return vec3.sub(force_prev_mN, vec3.scale(compensation_prev_um, stiffness))
    d = vec3.sub(wire_vector3(force_prev_mN, stiffness, natural_length), compensation_prev_um)
    if model == 0:
        d = vec3.sub(vec3.add(d, estimate_prev_um), following_prev_um)
    return tension3(d, stiffness, natural_length)


@kernel
def force_offset(force_mN, desired_norm_mN):
    """Eq. 17: ``f(F) = |F| - |F_d|``, positive for a force above the desired one (mN)."""
    return vec3.norm(force_mN) - desired_norm_mN


#: The rate of each case of Sec. III-C (Table I): which of k_s, k_m, k_l applies.
CASE_RATE = {1: "slow", 2: "quick", 3: "slow", 4: "quick", 5: "quick", 6: "moderate",
             7: "moderate", 8: "quick", 9: "quick"}
#: The same, as codes 0 slow, 1 moderate, 2 quick, indexed by case (index 0 unused).
_RATE_CODE = (2, 0, 2, 0, 2, 2, 1, 1, 2, 2)


@kernel
def confidence_case(f_expected, f_measured):
    """Which of the eight cases of Sec. III-C the offsets fall in (eq. 20); 9 for none.

    ``f_expected = f(F̃)`` and ``f_measured = f(F)`` (eq. 17). Eq. 20 in words: the
    decrease is slow (cases 1, 3) when the real force lies on the same side of the desired
    one as the expected force and closer to it; moderate (cases 6, 7) when it lies on the
    other side but still closer; quick otherwise (2, 4, 5, 8, and any other
    configuration). Boundaries are resolved in the order of eq. 20.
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


@kernel
def confidence_factor(error_norm_mN, f_expected, f_measured, eps_mN, k_xi1, k_slow, k_moderate, k_quick):
    """Eqs. 19-20: the confidence factor ``ξ_C`` and the case that set it.

    ``ξ_C = exp(-k_ξ1 (|ΔF̃| - ε))`` (>= 1) when ``|ΔF̃| <= ε`` (case 0: well planned),
    else ``exp(-k_ξ2 |ΔF̃|)`` (< 1) with ``k_ξ2`` the rate of the case (eq. 20). The "2"
    printed before the ``e`` in the paper is the subscript of the norm.
    """
    if error_norm_mN <= eps_mN:
        return math.exp(-k_xi1 * (error_norm_mN - eps_mN)), 0
    case = confidence_case(f_expected, f_measured)
    code = _RATE_CODE[case]
    rate = k_slow if code == 0 else (k_moderate if code == 1 else k_quick)
    return math.exp(-rate * error_norm_mN), case


@kernel
def update_confidence(confidence_prev, factor, min_confidence):
    """Eqs. 18 and 21: ``C = min(ξ_C C(k-1), 1)``, and never below ``min_confidence``.

    The floor is not in the paper: the update is multiplicative, so a confidence that
    reached zero would stay there for good.
    """
    return min(max(factor * confidence_prev, min_confidence), 1.0)
