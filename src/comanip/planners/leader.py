"""The leader's planner, eqs. 2-4, 22-24 and 26-27.

The leader knows its goal, the wire's stiffness, the force limit and its step
limit. It reads its own sensor and its own stage, and sets its pace by the force
alone: a rising force means the follower lags, so it slows down; a falling force
means the follower has caught up, so it speeds up (eq. 3).

Timeline: at step k the planner reads ``F_a(k)`` and ``x_a(k)`` and returns
``Δx_a(k)``, which the stage executes before step k + 1 is read.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field as _field

import numpy as np

from comanip.wire import norm3

from comanip.planners._inputs import FORCE_LIMIT_MN, POSITION_LIMIT_UM, positive, vector3
from comanip.planners.params import LeaderParams
from comanip.config import build, record_to_dict


def _vec():
    return _field(default_factory=lambda: np.zeros(3))


__all__ = ["LeaderPlanner", "LeaderDiagnostics", "pace_factor", "initial_step", "approach_step"]


def pace_factor(force_norm: float, force_norm_prev: float, k_dF: float, k_F: float,
                reference_force: float = 0.0) -> float:
    """Eq. 3: ``ξ_a = (1 - (|F(k)| - |F(k-1)|)/k_ΔF) exp(-(|F(k)| - F_ref)/k_F)``.

    Forces in mN. ``reference_force = 0`` is the paper's exponential; a positive one
    lets the step hold (or grow) while the force stays below it (docs/readings.md).
    """
    return (1.0 - (force_norm - force_norm_prev) / k_dF) * math.exp(-(force_norm - reference_force) / k_F)


def initial_step(remaining_um: np.ndarray, force_norm: float, stiffness: float, max_force: float,
                 max_step: float, fraction: float) -> np.ndarray:
    """Eqs. 22-23: the first step, towards the goal, ``fraction`` of ``min((Fm - |F_a(0)|)/K, x_am)``.

    Lengths in um, forces in mN, stiffness in mN/um. A force already at the limit
    gives a zero step.
    """
    bound = max(min((max_force - force_norm) / stiffness, max_step), 0.0)
    n = norm3(remaining_um)
    if n == 0.0:
        return np.zeros(3)
    return remaining_um * (min(fraction * bound, n) / n)


def approach_step(previous_um: np.ndarray, remaining_um: np.ndarray, force_norm: float,
                  stiffness: float, max_force: float, gain_min: float, gain_max: float
                  ) -> tuple[np.ndarray, float]:
    """Eqs. 26-27: the step when the planned one would pass the goal, and its gain ``ξ_a``.

    ``Δx_a(k) = Δx_a(k-1) - ξ_a (Δx_a(k-1) - r(k))`` with ``r(k)`` the current remaining
    vector (um), and ``ξ_a <= min(Fm - |F|, |F|) / (K |Δx_a(k-1) - r(k)|)`` (eq. 27),
    clipped into ``[gain_min, gain_max]``. With ``ξ_a < 1`` the leader passes the goal a
    little and comes back: the change of its velocity, ``ξ_a |Δx_a(k-1) - r(k)|``, is what
    eq. 27 bounds, so that it cannot change the force by more than ``min(Fm - |F|, |F|)``;
    ``gain_min`` keeps a leader near a slack wire (small ``|F|``, small bound) from coasting
    far past its goal.
    """
    diff = previous_um - remaining_um
    n = norm3(diff)
    bound = min(max_force - force_norm, force_norm) / (stiffness * n) if n > 0 else gain_max
    gain = min(max(bound, gain_min), gain_max)
    return previous_um - gain * diff, gain


@dataclass(frozen=True)
class LeaderDiagnostics:
    """Why the leader took its last step.

    ``mode`` is ``"initial"`` (eqs. 22-23), ``"transport"`` (eqs. 2-4), ``"approach"``
    (eqs. 26-27), ``"hold"`` (force at the limit) or ``"done"`` (eq. 24). ``xi`` is
    ξ_a of eq. 3 (or of eq. 27 in the approach), after its clip; ``remaining_um`` the
    distance to the goal before the step; ``step_um`` the step.
    """

    step: int = -1
    mode: str = "idle"
    xi: float = float("nan")
    force_norm: float = float("nan")
    remaining_um: float = float("nan")
    step_um: np.ndarray = _vec()


class LeaderPlanner:
    """The leader: knows its goal (um, its own frame), never the desired force.

    ``step(force, position)`` takes the leader's own sensor reading (mN, the wire's
    pull on its gripper) and its stage's read-back position (um) and returns the
    increment to execute (um, shape (3,)). ``done`` turns true when the goal is
    within ``goal_tolerance`` (eq. 24); from then on every increment is zero.

    Every parameter of :class:`~comanip.planners.params.LeaderParams` is a keyword.
    """

    def __init__(self, goal, stiffness: float, max_force: float, max_step: float, *,
                 params: LeaderParams | None = None, **overrides):
        self.goal = vector3(goal, "goal", "um")
        self.stiffness = positive(stiffness, "stiffness", "mN/um")
        self.max_force = positive(max_force, "max_force", "mN")
        self.max_step = positive(max_step, "max_step", "um")
        base = params or LeaderParams()
        if overrides:
            base = build(LeaderParams, {**record_to_dict(base), **overrides}, "LeaderPlanner")
        self.params = base
        self._k = 0
        self._force_prev = 0.0
        self._step_prev = np.zeros(3)
        self._done = False
        self._approaching = False     # eqs. 26-27 once begun, until the goal is reached
        self._started = False         # the first step (eqs. 22-23) taken; a hold delays it
        self._diag = LeaderDiagnostics()

    @property
    def done(self) -> bool:
        """True once the leader is within ``goal_tolerance`` um of its goal (eq. 24)."""
        return self._done

    @property
    def diagnostics(self) -> LeaderDiagnostics:
        """A read-only view of the last decision."""
        return self._diag

    def step(self, force, position) -> np.ndarray:
        """Plan one increment (um) from the leader's own force (mN) and position (um)."""
        f = vector3(force, "force", "mN", FORCE_LIMIT_MN)
        x = vector3(position, "position", "um", POSITION_LIMIT_UM)
        p = self.params
        fn = norm3(f)
        remaining = self.goal - x
        dist = norm3(remaining)
        xi = float("nan")
        if self._done or dist < p.goal_tolerance:                         # eq. 24
            self._done = True
            step, mode = np.zeros(3), "done"
        elif fn >= self.max_force:
            step, mode = np.zeros(3), "hold"
        elif not self._started:                                            # eqs. 22-23
            self._started = True
            step = initial_step(remaining, fn, self.stiffness, self.max_force, self.max_step,
                                p.initial_step_fraction)
            mode = "initial"
        else:
            xi = pace_factor(fn, self._force_prev, p.k_dF, p.k_F, p.reference_force)   # eq. 3
            xi = min(max(xi, p.xi_min), p.xi_max)
            prev_len = norm3(self._step_prev)
            length = min(max(xi * prev_len, p.min_step), self.max_step)               # eqs. 2, 4
            # eqs. 26-27: from the first step that would pass the goal on, every step is planned
            # by eq. 26, so that passing the goal and coming back is one smooth change of
            # velocity (a re-aimed eq. 2 step would reverse it at once).
            if self._approaching or length > dist:
                step, xi = approach_step(self._step_prev, remaining, fn, self.stiffness,
                                         self.max_force, p.approach_gain_min, p.approach_gain_max)
                mode = "approach"
                self._approaching = True
            else:
                step = remaining * (length / dist)
                mode = "transport"
            n = norm3(step)
            if n > self.max_step:                                                     # eq. 4
                step = step * (self.max_step / n)
        if p.method == "robust" and self._k < p.ramp_steps and mode != "hold":
            # Robust: the step length ramps up linearly to x_am over ramp_steps steps, so the
            # follower's first, blind step (compensation only) meets a small force rise.
            ramp = self.max_step * (self._k + 1) / (p.ramp_steps + 1)
            n = norm3(step)
            if n > ramp:
                step = step * (ramp / n)
        self._diag = LeaderDiagnostics(step=self._k, mode=mode, xi=xi, force_norm=fn,
                                       remaining_um=dist, step_um=step.copy())
        self._force_prev = fn
        if mode != "done":
            self._step_prev = step
        self._k += 1
        return step.copy()

    def __repr__(self) -> str:
        return (f"LeaderPlanner(goal={self.goal.tolist()}, stiffness={self.stiffness}, "
                f"max_force={self.max_force}, max_step={self.max_step}, method={self.params.method!r})")

