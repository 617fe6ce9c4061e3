"""The follower's planner, eqs. 5-21, 25 and 28-31, and the comparative method.

The follower knows the desired force, the wire's stiffness and natural length,
the force limit and its step limit; never the leader's goal. Each step it

1. rebuilds the leader's last move from its own move and the change of its force
   reading (eq. 13) and updates its estimate of the leader's next move (eq. 14);
2. checks how well the last step's prediction of the force came true and updates
   its confidence in that estimate (eqs. 15-21);
3. plans the compensation of the force's direction and magnitude (eqs. 6-11)
   and the following-the-leader motion (eq. 12), and adds them (eq. 5).

At the first step it compensates only (no estimate yet). When the wire goes
slack it steps back by eqs. 28-31 until a force is read again. It reports done
when the force has stayed at the desired one (eq. 25) and it believes the leader
has stopped.

Timeline: at step k the planner reads ``F_b(k)`` and ``x_b(k)`` and returns
``Δx_b(k)``. The move it executed, ``Δx_b(k-1)`` of eq. 13, is taken from its own
stage's read-back positions, so a missed or rounded step is accounted for.
"""

from __future__ import annotations

from dataclasses import dataclass, field as _field

import numpy as np

from comanip.config import build, record_to_dict
from comanip.planners._inputs import FORCE_LIMIT_MN, POSITION_LIMIT_UM, PlannerInputError, positive, vector3
from comanip.planners.compensation import angle_to_desired, compensate
from comanip.planners.confidence import (expected_force, confidence_factor, force_offset,
                                         update_confidence)
from comanip.planners.estimation import LeaderStepEstimator, following_motion, reconstruct_leader_step
from comanip.planners.params import FollowerParams
from comanip.planners.robust import WireKalmanFilter
from comanip.planners.slack import recovery_step
from comanip.wire import norm3, wire_vector


def _vec():
    return _field(default_factory=lambda: np.zeros(3))


__all__ = ["FollowerPlanner", "CompensationFollower", "FollowerDiagnostics", "cap_step"]

_Z = np.zeros(3)


def cap_step(first_um: np.ndarray, second_um: np.ndarray, max_step: float) -> tuple[np.ndarray, float]:
    """``first + s * second`` with the largest ``s`` in [0, 1] that keeps the norm within ``max_step``.

    The follower's increment is capped with a priority: the following motion and
    the magnitude compensation (``first``, themselves scaled down if they alone are
    too long) before the direction compensation (``second``), which barely changes
    the force and can wait. Returns the step (um) and ``s``.
    """
    n1 = norm3(first_um)
    if n1 >= max_step:
        return first_um * (max_step / n1), 0.0
    total = first_um + second_um
    if norm3(total) <= max_step:
        return total, 1.0
    # Solve |a + s b| = m for the positive root.
    a, b = first_um, second_um
    bb, ab, aa = float(b @ b), float(a @ b), float(a @ a)
    s = (-ab + np.sqrt(max(ab * ab - bb * (aa - max_step * max_step), 0.0))) / bb
    s = min(max(s, 0.0), 1.0)
    return a + s * b, s


@dataclass(frozen=True)
class FollowerDiagnostics:
    """Why the follower took its last step (all vectors um, forces mN, angles rad).

    ``mode``: ``"initial"`` (compensation only), ``"track"`` (eq. 5), ``"slack"``
    (eqs. 28-31; ``slack_rule`` names which), ``"resume"`` (first taut step after a
    slack wire: compensation only) or ``"done"``. ``case`` is 0 when the prediction
    was within ε (eq. 19, first branch), else the case 1-8 of Sec. III-C (9: none).
    """

    step: int = -1
    mode: str = "idle"
    compensation: np.ndarray = _vec()
    direction_compensation: np.ndarray = _vec()
    magnitude_compensation: np.ndarray = _vec()
    following: np.ndarray = _vec()
    reconstructed: np.ndarray = _vec()
    estimate: np.ndarray = _vec()
    confidence: float = float("nan")
    xi_c: float = float("nan")
    case: int = -1
    theta: float = float("nan")
    angle_step: float = float("nan")
    expected_force: np.ndarray = _vec()
    prediction_error: float = float("nan")
    slack_rule: str = ""
    step_um: np.ndarray = _vec()


class FollowerPlanner:
    """The follower: knows the desired force (mN, in its sensor's frame), never the leader's goal.

    ``step(force, position)`` takes the follower's own sensor reading (mN, the wire's
    pull on its gripper, pointing towards the leader) and its stage's read-back
    position (um, any fixed frame of its own) and returns the increment to execute
    (um, shape (3,)). Every parameter of
    :class:`~comanip.planners.params.FollowerParams` is a keyword.
    """

    #: Whether the following-the-leader motion (eqs. 12-21) is on. The comparative
    #: method of Sec. IV is this planner with it off.
    following = True

    def __init__(self, desired_force, stiffness: float, natural_length: float, max_force: float,
                 max_step: float, *, params: FollowerParams | None = None, **overrides):
        self.desired_force = vector3(desired_force, "desired_force", "mN")
        self.stiffness = positive(stiffness, "stiffness", "mN/um")
        self.natural_length = positive(natural_length, "natural_length", "um")
        self.max_force = positive(max_force, "max_force", "mN")
        self.max_step = positive(max_step, "max_step", "um")
        if np.linalg.norm(self.desired_force) == 0:
            raise PlannerInputError("desired_force must not be zero: a slack wire has no direction")
        if np.linalg.norm(self.desired_force) >= self.max_force:
            raise PlannerInputError(
                f"desired_force magnitude {np.linalg.norm(self.desired_force):.1f} mN must be below "
                f"max_force {self.max_force} mN")
        base = params or FollowerParams()
        if overrides:
            base = build(FollowerParams, {**record_to_dict(base), **overrides}, type(self).__name__)
        self.params = base
        self._desired_norm = norm3(self.desired_force)
        self._estimator = LeaderStepEstimator(base.window, base.gamma1)
        self._k = 0
        self._force_prev: np.ndarray | None = None   # last taut reading (None: none yet / after slack)
        self._wire_prev = _Z                           # its wire vector (eq. 13's d(k-1))
        self._position_prev: np.ndarray | None = None
        self._theta_prev = 0.0
        self._comp_prev = _Z
        self._follow_prev = _Z
        self._confidence = base.initial_confidence
        self._estimated = False          # whether an estimate existed for the last leader move
        self._errors: list[float] = []
        self._slack: tuple[np.ndarray, float] | None = None   # (recovery direction, repeat length)
        self._done = False
        self._diag = FollowerDiagnostics()
        # method="robust" (planners/robust.py): a Kalman filter on the wire model replaces
        # eqs. 13-14 and gives the filtered force used everywhere below.
        self._kf = (WireKalmanFilter(self.stiffness, self.natural_length, base.force_noise,
                                     base.leader_accel, base.stage_noise, base.initial_velocity,
                                     base.leader_accel_along)
                    if base.method == "robust" else None)
        self._innovation = _Z

    # -- read-only views -------------------------------------------------------------------
    @property
    def done(self) -> bool:
        """True while the force holds at the desired one and the leader seems stopped (eq. 25)."""
        return self._done

    @property
    def diagnostics(self) -> FollowerDiagnostics:
        """A read-only view of the last decision."""
        return self._diag

    @property
    def confidence(self) -> float:
        """The current confidence C in the estimate of the leader's move (eqs. 18-21)."""
        return self._confidence

    # -- the step ----------------------------------------------------------------------------
    def step(self, force, position) -> np.ndarray:
        """Plan one increment (um) from the follower's own force (mN) and position (um)."""
        f = vector3(force, "force", "mN", FORCE_LIMIT_MN)
        x = vector3(position, "position", "um", POSITION_LIMIT_UM)
        p = self.params
        fn = norm3(f)
        executed = _Z if self._position_prev is None else x - self._position_prev
        self._position_prev = x
        slack_level = p.slack_force
        if self._kf is not None:                          # robust: noise-aware slack test, filtered force
            slack_level = max(slack_level, p.slack_sigmas * np.sqrt(3.0) * p.force_noise)
            if fn > slack_level:
                self._kf.predict(executed)
                self._innovation = self._kf.update(f)
                f = self._kf.force_mN
                fn = norm3(f)
            else:
                self._kf.reset(keep_velocity=self._k > 0)
        self._errors.append(norm3(f - self.desired_force))
        del self._errors[: -(p.done_window + 1)]

        if fn <= slack_level:
            out = self._slack_step(executed)
        else:
            out = self._taut_step(f, fn, executed)
        self._k += 1
        return out.copy()

    def _taut_step(self, f: np.ndarray, fn: float, executed: np.ndarray) -> np.ndarray:
        p = self.params
        K, l0 = self.stiffness, self.natural_length
        self._slack = None
        reconstructed, xi_c, case, expected, pred_err = _Z, float("nan"), -1, _Z, float("nan")
        first = self._force_prev is None
        d = wire_vector(f, K, l0)                           # the wire vector, for eqs. 9, 13 and 15
        if first:                                         # start, or first reading after slack
            mode = "initial" if self._k == 0 else "resume"
            follow = _Z
            f_prev, theta_prev = f, angle_to_desired(f, self.desired_force)   # no P term yet
        else:
            mode = "track"
            f_prev = self._force_prev
            theta_prev = self._theta_prev
            if self.following and self._kf is not None:                              # robust
                reconstructed = self._innovation
                if p.robust_confidence == "filter":
                    self._confidence = self._kf.confidence
                else:
                    self._confidence = 1.0
                follow = following_motion(self._confidence, self._kf.velocity_um, self._follow_prev)
            elif self.following:
                reconstructed = reconstruct_leader_step(executed, f, f_prev, K, l0,
                                                        d, self._wire_prev)               # eq. 13
                expected = expected_force(f_prev, self._comp_prev, K, l0, p.expected_force,
                                          self._estimator.estimate, self._follow_prev,
                                          self._wire_prev)                               # eq. 15
                error = expected - f                                                     # eq. 16
                pred_err = norm3(error)
                xi_c, case = confidence_factor(pred_err, force_offset(expected, self._desired_norm),
                                               force_offset(f, self._desired_norm), p.eps_confidence,
                                               p.k_xi1, p.k_slow, p.k_moderate, p.k_quick)  # eqs. 17, 19, 20
                # eq. 18 with the newest factor (docs/readings.md): C(k) = ξ_C(k) C(k-1). Right
                # after the start or a slack wire there was no estimate to judge yet.
                if self._estimated:
                    self._confidence = update_confidence(self._confidence, xi_c, p.min_confidence)
                self._estimated = True
                estimate = self._estimator.update(reconstructed)                         # eq. 14
                follow = following_motion(self._confidence, estimate, self._follow_prev)  # eq. 12
            else:
                follow = _Z
        comp = compensate(f, f_prev, theta_prev, self.desired_force, K, l0, p.k_p1, p.k_i1,
                          p.max_angle_step, p.k_p2, p.k_i2, d)                           # eqs. 6-11

        # eq. 25, with the trap guarded: the follower must also believe the leader stopped.
        done_tol, still_tol = p.done_tolerance, p.leader_still
        if self._kf is not None:      # robust: what the sensor's noise and the filter's uncertainty allow
            done_tol, still_tol = self._kf.done_tolerances(p.done_tolerance, p.leader_still)
        window_full = len(self._errors) > p.done_window
        force_held = window_full and max(self._errors) < done_tol
        leader_still = (not self.following) or (
            norm3(self._estimate()) < still_tol
            and norm3(follow) < still_tol)
        if self._done and self._errors[-1] > 2 * done_tol:
            self._done = False                            # the force left: resume
        elif force_held and leader_still and mode == "track":
            self._done = True

        if self._done:
            step, comp_applied, mode = _Z, _Z, "done"
            follow = _Z
        else:
            step, s = cap_step(follow + comp.magnitude, comp.direction, self.max_step)   # eq. 5
            total_first = follow + comp.magnitude
            n_first = norm3(total_first)
            scale = min(1.0, self.max_step / n_first) if n_first > 0 else 1.0
            comp_applied = comp.magnitude * scale + comp.direction * s
            follow = follow * scale
        self._force_prev = f
        self._wire_prev = d
        self._theta_prev = comp.theta
        self._comp_prev = comp_applied
        self._follow_prev = follow
        self._diag = FollowerDiagnostics(
            step=self._k, mode=mode, compensation=comp_applied, direction_compensation=comp.direction,
            magnitude_compensation=comp.magnitude, following=follow, reconstructed=reconstructed,
            estimate=self._estimate(), confidence=self._confidence, xi_c=xi_c, case=case,
            theta=comp.theta, angle_step=comp.angle_step, expected_force=expected,
            prediction_error=pred_err, step_um=step)
        return step

    def _estimate(self) -> np.ndarray:
        """The current estimate of the leader's step (um): eq. 14's, or the robust filter's."""
        return self._kf.velocity_um if self._kf is not None else self._estimator.estimate.copy()

    def _slack_step(self, executed: np.ndarray) -> np.ndarray:
        p = self.params
        rule = "repeat"
        repeat = min(p.slack_repeat_step, self.max_step)      # no step on a slack wire exceeds max_step
        if self._slack is None:
            if self._force_prev is None:
                # Slack before any taut reading: nothing to reason from; back away slowly
                # along the desired force's opposite (away from where the leader should be).
                direction = -self.desired_force / self._desired_norm
                self._slack = (direction, repeat)
                step = direction * repeat
                rule = "retreat"
            else:
                d = self._wire_prev                      # the wire vector at the last taut reading
                # A retreat has no geometry behind it: it gets the short repeat length.
                rec = recovery_step(d, self._follow_prev, self.natural_length, self.max_step)  # eqs. 28-31
                if rec.rule == "retreat":
                    rec = recovery_step(d, self._follow_prev, self.natural_length, repeat)
                step = rec.step
                n = norm3(step)
                away = -d / norm3(d)
                direction = step / n if n > 0 else away
                # Eq. 30's step is repeated, as the paper says, when it points away from the
                # leader. Eq. 31's, and eq. 30's when the following motion ran nearly across
                # the wire, barely lengthen it: repeating them can leave the wire slack for
                # ever. Then the repeats back away along the wire (docs/readings.md).
                if rec.rule == "eq31" or float(direction @ away) < p.slack_min_away:
                    direction = away
                self._slack = (direction, min(max(n, 1e-3), repeat))
                rule = rec.rule
            self._confidence = max(self._confidence * p.slack_confidence, p.min_confidence)
            self._estimator.reset()
            self._estimated = False
        else:
            direction, length = self._slack
            step = direction * length
        self._force_prev = None
        self._follow_prev = _Z
        self._comp_prev = _Z
        self._done = False
        self._diag = FollowerDiagnostics(step=self._k, mode="slack", confidence=self._confidence,
                                         estimate=self._estimator.estimate.copy(), slack_rule=rule,
                                         step_um=step, theta=float("nan"))
        return step

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(desired_force={self.desired_force.tolist()}, "
                f"stiffness={self.stiffness}, natural_length={self.natural_length}, "
                f"max_force={self.max_force}, max_step={self.max_step}, method={self.params.method!r})")


class CompensationFollower(FollowerPlanner):
    """The comparative method of Sec. IV: the same follower with ``Δm_b ≡ 0``.

    It only compensates the current force error (eqs. 6-11), with no estimate of
    the leader and no confidence; the same arguments as :class:`FollowerPlanner`.
    """

    following = False
