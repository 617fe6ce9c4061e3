"""The follower's recovery from a slack wire, eqs. 28-31.

A slack wire reads zero force and so says nothing about where the leader is.
The follower assumes the leader stopped short of where it was expected to go.
With ``d`` the wire vector at the last taut reading κ and ``e`` the direction of
the follower's following motion then:

* if the line through the leader's last position along ``e`` comes within ``l0``
  of the follower (eq. 28), the leader is put on that line, at the least shortfall
  ``s`` that explains the slack: the smallest root of
  ``s² - 2 s (d·e) + |d|² - l0² = 0`` (eq. 29); the follower steps back by ``s``
  along ``e`` (eq. 30);
* otherwise the leader is put on the perpendicular through the follower's position
  across ``e``, ``l0`` away, and the vector from there to the leader's last known
  position is its error ``Δm̃ = d - l0 w/|w|`` (``w`` the part of ``d`` across ``e``);
  the follower repeats that error, ``Δx_b = -Δm̃`` (eq. 31).

The same step is repeated until a force is read again. Lengths in um.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from comanip.wire import norm3, unit

__all__ = ["SlackRecovery", "recovery_step"]


@dataclass(frozen=True)
class SlackRecovery:
    """A recovery step (um) and the equation that gave it (``"eq30"``, ``"eq31"`` or ``"retreat"``)."""

    step: np.ndarray
    rule: str
    shortfall_um: float


def recovery_step(wire_um: np.ndarray, following_um: np.ndarray, natural_length: float,
                  max_step_um: float) -> SlackRecovery:
    """Eqs. 28-31: the step that re-tensions a wire that went slack, capped at ``max_step_um``.

    ``wire_um`` is the wire vector ``d = F/K + l0 u`` at the last taut reading;
    ``following_um`` the following motion ``Δm_b`` of that step. Without a following
    motion there is no line to reason along; the follower then retreats straight
    away from the leader's last position (``"retreat"``).
    """
    d = np.asarray(wire_um, float)
    m = np.asarray(following_um, float)
    m_norm = norm3(m)
    if m_norm < 1e-9:
        step = -unit(d) * max_step_um
        return SlackRecovery(step=step, rule="retreat", shortfall_um=float("nan"))
    e = m / m_norm
    de = float(d @ e)
    dd = float(d @ d)
    l0 = natural_length
    across_sq = dd - de * de                        # (|d| sin∠(d, e))²
    if across_sq <= l0 * l0:                        # eq. 28
        root = np.sqrt(max(de * de - dd + l0 * l0, 0.0))
        s = min(abs(de - root), abs(de + root))     # eq. 29: the smallest root in magnitude
        step = -s * e * (np.sign(de) or 1.0)        # eq. 30
        rule = "eq30"
        shortfall = s
    else:                                           # eq. 31
        w = d - de * e                              # e × (d × e): d across e
        error = d - l0 * unit(w)                    # Δm̃: the leader's error against the estimate
        step = -error                               # the follower repeats it
        rule = "eq31"
        shortfall = norm3(error)
    n = norm3(step)
    if n > max_step_um:
        step = step * (max_step_um / n)
    return SlackRecovery(step=step, rule=rule, shortfall_um=shortfall)
