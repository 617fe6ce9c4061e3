"""The follower's recovery from a slack wire, eqs. 28-31.

A slack wire reads zero force and so says nothing about where the leader is. The follower
assumes the leader stopped short of where it was expected to go. With ``d`` the wire
vector at the last taut reading κ and ``e`` the direction of the follower's following
motion then:

* if the line through the leader's last position along ``e`` comes within ``l0`` of the
  follower (eq. 28), the leader is put on that line, at the least shortfall ``s`` that
  explains the slack: the smallest root of ``s² - 2 s (d·e) + |d|² - l0² = 0`` (eq. 29);
  the follower steps back by ``s`` along ``e`` (eq. 30);
* otherwise the leader is put on the perpendicular through the follower's position across
  ``e``, ``l0`` away, and the vector from there to the leader's last known position is its
  error ``Δm̃ = d - l0 w/|w|`` (``w`` the part of ``d`` across ``e``); the follower repeats
  that error, ``Δx_b = -Δm̃`` (eq. 31).

The same step is repeated until a force is read again. Lengths in um; vectors 3-tuples.
"""

from __future__ import annotations

import math

from comanip import vec3
from comanip.jit import kernel

__all__ = ["recovery_step", "SLACK_RULES"]

#: The rules of a slack step, as codes: none, a retreat (no following motion to reason
#: along), eq. 30, eq. 31, a repeat of the first.
SLACK_RULES = ("", "retreat", "eq30", "eq31", "repeat")
NO_RULE, RETREAT, EQ30, EQ31, REPEAT = range(5)


@kernel
def recovery_step(wire_um, following_um, natural_length, max_step_um):
    """Eqs. 28-31: the step (um) that re-tensions a wire that went slack, capped at ``max_step_um``.

    ``wire_um`` is the wire vector ``d = F/K + l0 u`` at the last taut reading;
    ``following_um`` the following motion ``Δm_b`` of that step. Returns ``(step, rule,
    shortfall_um)``, ``rule`` a code of :data:`SLACK_RULES`. Without a following motion
    there is no line to reason along; the follower then retreats straight away from the
    leader's last position (``"retreat"``).
    """
    d, m = wire_um, following_um
    m_norm = vec3.norm(m)
    if m_norm < 1e-9:
        return vec3.scale(vec3.unit(d), -max_step_um), RETREAT, math.nan
    e = (m[0] / m_norm, m[1] / m_norm, m[2] / m_norm)
    de = vec3.dot(d, e)
    dd = vec3.dot(d, d)
    l0 = natural_length
    across_sq = dd - de * de                        # (|d| sin∠(d, e))²
    if across_sq <= l0 * l0:                        # eq. 28
        root = math.sqrt(max(de * de - dd + l0 * l0, 0.0))
        s = min(abs(de - root), abs(de + root))     # eq. 29: the smallest root in magnitude
        sign = 1.0 if de >= 0 else -1.0
        if de == 0:
            sign = 1.0
        step = vec3.scale(e, -s * sign)             # eq. 30
        rule = EQ30
        shortfall = s
    else:                                           # eq. 31
        w = vec3.sub(d, vec3.scale(e, de))          # e × (d × e): d across e
        error = vec3.sub(d, vec3.scale(vec3.unit(w), l0))   # Δm̃: the leader's error against the estimate
        step = vec3.neg(error)                      # the follower repeats it
        rule = EQ31
        shortfall = vec3.norm(error)
    n = vec3.norm(step)
    if n > max_step_um:
        step = vec3.scale(step, max_step_um / n)
    return step, rule, shortfall
