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

The robust method (``method="robust"``, docs/robust.md) replaces eqs. 13-14 by a Kalman
filter on the wire model (:mod:`comanip.planners.robust`), weighs a low reading against
the filter's prediction before it calls the wire slack, takes the leader to go on at its
step less eq. 29's shortfall on the first slack step (its repeats back away, doubling),
places its tracking moves on its stage's grid (:mod:`comanip.planners.grid`), tracks with
eq. 10 on the filter's force (``length_gain`` of its wire-length error a step, no P term), and
ends through an end game on the mean of its readings once two readings in a row find the
leader still (:mod:`comanip.planners.endgame`).

Timeline: at step k the planner reads ``F_b(k)`` and ``x_b(k)`` and returns
``Δx_b(k)``. The move it executed, ``Δx_b(k-1)`` of eq. 13, is taken from its own
stage's read-back positions, so a missed or rounded step is accounted for.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field as _field

import numpy as np

from comanip import vec3
from comanip.config import build, record_to_dict
from comanip.jit import kernel, records
from comanip.planners._inputs import FORCE_LIMIT_MN, POSITION_LIMIT_UM, PlannerInputError, positive, vector3, vector3_tuple
from comanip.planners.compensation import angle_to_desired, compensate, direction_compensation, rodrigues, rotate
from comanip.planners.endgame import average_in, carry_covariance, learn_stiffness, rescale_wire, still_residual
from comanip.planners.confidence import (EXPECTED_FORCE_MODELS, confidence_factor, expected_force, force_offset,
                                         update_confidence)
from comanip.planners.grid import grid_move, grid_step
from comanip.planners.estimation import estimator_update, following_motion, reconstruct_leader_step
from comanip.planners.params import FollowerParams
from comanip.planners.robust import (along_variance, kalman_confidence, kalman_done_tolerances, kalman_predict,
                                     kalman_reset, kalman_update, below_chance, predicted_force,
                                     taut_log_odds)
from comanip.planners.slack import EQ31, NO_RULE, REPEAT, RETREAT, SLACK_RULES, recovery_step
from comanip.wire import tension3, wire_vector3

__all__ = ["FollowerPlanner", "CompensationFollower", "FollowerDiagnostics", "cap_step", "follower_step",
           "FOLLOWER_MODEL", "FOLLOWER_STATE", "FOLLOWER_MODES", "follower_model", "follower_state"]

#: The follower's modes, as the state's ``mode`` code indexes them.
FOLLOWER_MODES = ("idle", "initial", "track", "slack", "resume", "done", "settle")
IDLE, INITIAL, TRACK, SLACK, RESUME, DONE, SETTLE = range(7)
#: The robust end game (planners/endgame.py): the weight of the still test's newest residual, the
#: test's limit, the clip of a residual (in its standard deviations; a reading beyond it is not
#: averaged), the tracking readings in a row that must find the leader still before it begins,
#: the readings in a row beyond the clip on one side that end it (a spike is one), and the
#: stiffness estimate's bounds (shares of the stiffness told).
STILL_WEIGHT = 0.2
STILL_LIMIT = 2.5
STILL_CLIP = 4.0
STILL_CONFIRM = 2
STILL_RUN = 2
STIFFNESS_RANGE = (0.5, 2.0)

#: What the follower knows and is tuned by: constant over an episode (mN, um, mN/um, rad).
FOLLOWER_MODEL = np.dtype([
    ("desired_force", "f8", 3), ("desired_norm", "f8"), ("stiffness", "f8"), ("natural_length", "f8"),
    ("max_force", "f8"), ("max_step", "f8"),
    ("following", "?"),        # the following motion (eqs. 12-21) on; off: the comparative method
    ("robust", "?"),           # the robust method: a Kalman filter replaces eqs. 13-14
    ("k_p1", "f8"), ("k_i1", "f8"), ("max_angle_step", "f8"), ("k_p2", "f8"), ("k_i2", "f8"),
    ("gamma1", "f8"), ("initial_confidence", "f8"), ("min_confidence", "f8"), ("eps_confidence", "f8"),
    ("k_xi1", "f8"), ("k_slow", "f8"), ("k_moderate", "f8"), ("k_quick", "f8"),
    ("expected_force", "i8"),  # a code of EXPECTED_FORCE_MODELS
    ("done_tolerance", "f8"), ("leader_still", "f8"), ("slack_force", "f8"), ("slack_repeat_step", "f8"),
    ("slack_min_away", "f8"), ("slack_confidence", "f8"),
    ("force_noise", "f8"), ("filter_force_noise", "f8"), ("leader_accel", "f8"), ("leader_accel_along", "f8"),
    ("stage_noise", "f8"), ("initial_velocity", "f8"), ("filter_confidence", "?"), ("slack_sigmas", "f8"),
    ("stage_resolution", "f8"), ("settle_readings", "i8"), ("settle_error", "f8"), ("direction_share", "f8"),
    ("direction_sigmas", "f8"), ("stiffness_learning", "?"), ("stiffness_prior", "f8"), ("leader_trend", "f8"),
    ("slack_prior", "f8"), ("settle_rise", "f8"), ("length_gain", "f8"),
])

#: What changes each step, and the last decision. The eq. 14 error history (n1 x 3) and the
#: eq. 25 error window (n2 + 1) are arrays of their own (:func:`follower_state`).
FOLLOWER_STATE = np.dtype([
    ("k", "i8"),
    ("force_prev", "f8", 3), ("has_force_prev", "?"),     # the last taut reading (none yet / after slack)
    ("wire_prev", "f8", 3),                               # its wire vector (eq. 13's d(k-1))
    ("position_prev", "f8", 3), ("has_position_prev", "?"),
    ("theta_prev", "f8"), ("compensation_prev", "f8", 3), ("following_prev", "f8", 3),
    ("confidence", "f8"), ("estimated", "?"),             # whether an estimate existed for the last leader move
    ("estimate", "f8", 3), ("history_count", "i8"),       # eq. 14
    ("errors_count", "i8"), ("errors_head", "i8"),        # eq. 25's window
    ("slack_active", "?"), ("slack_direction", "f8", 3), ("slack_length", "f8"),
    ("done", "?"),
    ("filter_x", "f8", 6), ("filter_P", "f8", (6, 6)), ("filter_work", "f8", (4, 6, 6)), ("filter_initialised", "?"), ("innovation", "f8", 3),
    # the robust end game: the leader believed still, the readings in the mean, the still test's
    # weighted mean, the mean force (mN) and its covariance (mN²), and the wire planned with
    # (stiffness mN/um as learned and its variance, natural length um as told)
    ("along_prev", "f8"), ("has_along_prev", "?"),   # the leader's step along the wire, last step (robust)
    ("slack_count", "i8"),                           # slack readings in a row (robust)
    ("still_votes", "i8"),                           # tracking readings in a row that found the leader still
    ("still_run", "i8"),                             # the end game's readings in a row beyond STILL_CLIP (+/-: side)
    ("still_moved", "?"),                            # a move of its own since the mean last took a reading
    ("still", "?"), ("still_count", "i8"), ("still_ewma", "f8"), ("still_mean", "f8", 3), ("still_P", "f8", (3, 3)),
    ("stiffness_est", "f8"), ("stiffness_var", "f8"), ("natural_length_est", "f8"),
    # the last decision (FollowerDiagnostics)
    ("mode", "i8"), ("compensation", "f8", 3), ("direction_compensation", "f8", 3),
    ("magnitude_compensation", "f8", 3), ("following", "f8", 3), ("reconstructed", "f8", 3),
    ("diag_estimate", "f8", 3), ("diag_confidence", "f8"), ("xi_c", "f8"), ("case", "i8"), ("theta", "f8"),
    ("angle_step", "f8"), ("expected", "f8", 3), ("prediction_error", "f8"), ("slack_rule", "i8"),
    ("step", "f8", 3), ("force_error_sd", "f8"),
])


@kernel
def cap_step(first_um, second_um, max_step):
    """``first + s * second`` with the largest ``s`` in [0, 1] that keeps the norm within ``max_step``.

    The follower's increment is capped with a priority: the following motion and the
    magnitude compensation (``first``, themselves scaled down if they alone are too long)
    before the direction compensation (``second``), which barely changes the force and can
    wait. Returns the step (um) and ``s``.
    """
    n1 = vec3.norm(first_um)
    if n1 >= max_step:
        return vec3.scale(first_um, max_step / n1), 0.0
    total = vec3.add(first_um, second_um)
    if vec3.norm(total) <= max_step:
        return total, 1.0
    # Solve |a + s b| = m for the positive root.
    a, b = first_um, second_um
    bb, ab, aa = vec3.dot(b, b), vec3.dot(a, b), vec3.dot(a, a)
    s = (-ab + math.sqrt(max(ab * ab - bb * (aa - max_step * max_step), 0.0))) / bb
    s = min(max(s, 0.0), 1.0)
    return vec3.axpy(s, b, a), s


@kernel
def _record(s, mode, compensation, direction, magnitude, following, reconstructed, estimate, xi_c, case,
            theta, dtheta, expected, prediction_error, slack_rule, step):
    """Record the decision in the state (what :class:`FollowerDiagnostics` reads): um, mN, rad."""
    s.mode = mode
    vec3.store(s.compensation, compensation)
    vec3.store(s.direction_compensation, direction)
    vec3.store(s.magnitude_compensation, magnitude)
    vec3.store(s.following, following)
    vec3.store(s.reconstructed, reconstructed)
    vec3.store(s.diag_estimate, estimate)
    s.diag_confidence = s.confidence
    s.xi_c, s.case, s.theta, s.angle_step = xi_c, case, theta, dtheta
    vec3.store(s.expected, expected)
    s.prediction_error, s.slack_rule = prediction_error, slack_rule
    vec3.store(s.step, step)


@kernel
def _leader_estimate(m, s):
    """The current estimate of the leader's step (um): eq. 14's, or the robust filter's."""
    if m.robust:
        return (s.filter_x[3], s.filter_x[4], s.filter_x[5])
    return vec3.load(s.estimate)


@kernel
def _taut_step(m, s, history, errors, f, executed):
    """The follower's step on a taut wire (um): the leader's move rebuilt and estimated
    (eqs. 13-14, or the robust filter), the confidence judged (eqs. 15-21), the following motion
    (eq. 12), the compensation (eqs. 6-11), the done test (eq. 25) and their capped sum (eq. 5).
    ``f``: the (filtered) force, mN; ``executed``: the follower's last executed move, um."""
    K, l0 = s.stiffness_est, s.natural_length_est
    fd = vec3.load(m.desired_force)
    zero = (0.0, 0.0, 0.0)
    s.slack_active = False
    if m.robust and m.following and s.has_force_prev and s.still:
        return _settle_step(m, s, f)
    reconstructed, xi_c, case, expected, prediction_error = zero, math.nan, -1, zero, math.nan
    d = wire_vector3(f, K, l0)                       # the wire vector, for eqs. 9, 13 and 15
    follow = zero
    if not s.has_force_prev:                         # start, or first reading after slack
        mode = INITIAL if s.k == 0 else RESUME
        f_prev, theta_prev = f, angle_to_desired(f, fd)    # no P term yet
        if mode == RESUME and m.robust and m.following:
            # Robust: the filter kept the leader's step through a wire slack for one reading;
            # follow it at once (eq. 12 with C = 1: a leader still moving away would otherwise
            # stretch the wire by its whole step). After a longer slack wire the step is zero.
            follow = _leader_estimate(m, s)
    else:
        mode = TRACK
        f_prev, theta_prev = vec3.load(s.force_prev), s.theta_prev
        follow_prev = vec3.load(s.following_prev)
        if m.following and m.robust:
            reconstructed = vec3.load(s.innovation)
            s.confidence = kalman_confidence(s.filter_x, s.filter_P) if m.filter_confidence else 1.0
            follow = following_motion(s.confidence, _leader_estimate(m, s), follow_prev)
            # The leader's pace law changes its step a little every step (eq. 3); the filter knows
            # the last step, so the follower adds the last change of its part along the wire (which
            # the filter knows to hundredths of a um): a steady acceleration is then followed
            # without the lag that would stretch the wire.
            u = vec3.unit(d)
            along = vec3.dot(_leader_estimate(m, s), u)
            if s.has_along_prev:        # at most leader_accel_along: a trend, never a runaway
                trend = min(max(m.leader_trend * (along - s.along_prev), -m.leader_accel_along),
                            m.leader_accel_along)
                follow = vec3.axpy(trend, u, follow)
            s.along_prev, s.has_along_prev = along, True
        elif m.following:
            reconstructed = reconstruct_leader_step(executed, f, f_prev, K, l0)                # eq. 13
            expected = expected_force(f_prev, vec3.load(s.compensation_prev), K, l0, m.expected_force,
                                      vec3.load(s.estimate), follow_prev)                          # eq. 15
            prediction_error = vec3.norm(vec3.sub(expected, f))                                # eq. 16
            xi_c, case = confidence_factor(prediction_error, force_offset(expected, m.desired_norm),
                                           force_offset(f, m.desired_norm), m.eps_confidence, m.k_xi1,
                                           m.k_slow, m.k_moderate, m.k_quick)                 # eqs. 17, 19, 20
            # eq. 18 with the newest factor (docs/readings.md): C(k) = ξ_C(k) C(k-1). Right after
            # the start or a slack wire there was no estimate to judge yet.
            if s.estimated:
                s.confidence = update_confidence(s.confidence, xi_c, m.min_confidence)
            s.estimated = True
            estimate, s.history_count = estimator_update(history, s.history_count, vec3.load(s.estimate),
                                                         reconstructed, m.gamma1)              # eq. 14
            vec3.store(s.estimate, estimate)
            follow = following_motion(s.confidence, estimate, follow_prev)                    # eq. 12
    max_angle = m.max_angle_step
    if m.robust and m.following:
        max_angle = _robust_angle_limit(m, s, f, fd)
    k_p2, k_i2 = m.k_p2, m.k_i2
    if m.robust and m.following and mode == TRACK:
        # Eq. 10 on the filter's force: its length error, a share length_gain of it corrected in
        # this step, and no proportional term (the filter's leader step already answers the
        # reading's innovation; eq. 10's P term answered it a second time).
        k_p2, k_i2 = 0.0, m.length_gain
    direction, magnitude, theta, dtheta = compensate(f, f_prev, theta_prev, fd, K, l0, m.k_p1, m.k_i1,
                                                     max_angle, k_p2, k_i2)                    # eqs. 6-11

    # eq. 25, with the trap guarded: the follower must also believe the leader stopped.
    done_tol, still_tol = m.done_tolerance, m.leader_still
    if m.robust:        # what the sensor's noise and the filter's uncertainty allow
        done_tol, still_tol = kalman_done_tolerances(s.filter_x, s.filter_P, m.filter_force_noise,
                                                     m.done_tolerance, m.leader_still)
    window = errors.shape[0]
    largest = -math.inf
    for i in range(s.errors_count):
        largest = max(largest, errors[i])
    force_held = s.errors_count >= window and largest < done_tol
    newest = errors[(s.errors_head - 1) % window]
    leader_still = (not m.following) or (vec3.norm(_leader_estimate(m, s)) < still_tol
                                         and vec3.norm(follow) < still_tol)
    if m.robust and m.following:
        # The robust follower ends only through the end game: once the leader seems still (and
        # the filter has run long enough to say so), the force is the mean of the readings and
        # the step is the wire law's (_settle_step).
        # Two readings in a row: a leader that moves on shows within a reading, and one reading's
        # noise that took its step for zero does not last.
        if mode == TRACK and s.k >= 2 * window and _leader_seems_still(m, s):
            s.still_votes += 1
            if s.still_votes >= STILL_CONFIRM:
                _enter_still(m, s)
        else:
            s.still_votes = 0
    elif s.done and newest > 2 * done_tol:
        s.done = False                               # the force left: resume
    elif force_held and leader_still and mode == TRACK:
        s.done = True

    if s.done:
        step, applied, mode, follow = zero, zero, DONE, zero
    else:
        first = vec3.add(follow, magnitude)
        step, share = cap_step(first, direction, m.max_step)                                  # eq. 5
        if m.robust and m.following and m.stage_resolution > 0.0 and mode == TRACK:
            step = _on_grid(m, s, step)
        n_first = vec3.norm(first)
        scale = min(1.0, m.max_step / n_first) if n_first > 0 else 1.0
        applied = vec3.add(vec3.scale(magnitude, scale), vec3.scale(direction, share))
        follow = vec3.scale(follow, scale)
    vec3.store(s.force_prev, f)
    s.has_force_prev = True
    vec3.store(s.wire_prev, d)
    s.theta_prev = theta
    vec3.store(s.compensation_prev, applied)
    vec3.store(s.following_prev, follow)
    _record(s, mode, applied, direction, magnitude, follow, reconstructed, _leader_estimate(m, s), xi_c, case,
            theta, dtheta, expected, prediction_error, NO_RULE, step)
    return step


@kernel
def _on_grid(m, s, step):
    """The robust follower's tracking step placed on its stage's grid (um): the move of whole
    stage steps that changes the filter's wire by the planned length (:func:`grid_move`)."""
    return grid_move(step, vec3.unit((s.filter_x[0], s.filter_x[1], s.filter_x[2])), m.stage_resolution,
                     m.max_step)


@kernel
def _robust_angle_limit(m, s, f, fd):
    """The robust follower's bound on eq. 7's angle step (rad) while the leader moves: the angle
    error less ``direction_sigmas`` of its standard deviation (the filter's across-wire spread over
    the wire's length), and a turn of at most ``direction_share`` of the leader's estimated step,
    so that the follower's path stays nearly straight (at least ``leader_still``'s share)."""
    u = vec3.unit((s.filter_x[0], s.filter_x[1], s.filter_x[2]))
    length = vec3.norm((s.filter_x[0], s.filter_x[1], s.filter_x[2]))
    across_var = s.filter_P[0, 0] + s.filter_P[1, 1] + s.filter_P[2, 2] - along_variance(s.filter_P, u)
    sd_theta = math.sqrt(max(across_var, 0.0) / 2.0) / length
    theta = angle_to_desired(f, fd)
    leader = vec3.norm((s.filter_x[3], s.filter_x[4], s.filter_x[5]))
    share = m.direction_share * max(leader, m.leader_still) / length
    return min(m.max_angle_step, max(theta - m.direction_sigmas * sd_theta, 0.0), share)


@kernel
def _leader_seems_still(m, s):
    """The robust follower's test that the leader stopped: its estimated step along the wire
    below ``leader_still`` and known to better than that (its standard deviation, which the
    filter brings to hundredths of a um once it has run a while), and the whole step within
    ``leader_still`` plus twice the filter's standard deviation of it (across the wire a noisy
    sensor knows the step only roughly)."""
    v = (s.filter_x[3], s.filter_x[4], s.filter_x[5])
    u = vec3.unit((s.filter_x[0], s.filter_x[1], s.filter_x[2]))
    along = abs(vec3.dot(v, u))
    along_sd = math.sqrt(max(along_variance(s.filter_P[3:, 3:], u), 0.0))   # u^T P_v u
    spread = math.sqrt(s.filter_P[3, 3] + s.filter_P[4, 4] + s.filter_P[5, 5])
    return (along < m.leader_still and along_sd < m.leader_still
            and vec3.norm(v) < m.leader_still + 2.0 * spread)


@kernel
def _enter_still(m, s):
    """The leader seems still: from the next reading on, the force is the mean of the readings
    (planners/endgame.py), carried through the follower's own moves by the wire law."""
    s.still, s.still_count, s.still_ewma, s.still_votes, s.still_run = True, 0, 0.0, 0, 0
    s.still_moved = False


@kernel
def _leave_still(m, s):
    """The leader moved after all: back to tracking (the filter has run all along). The reading
    that ended the end game does not count towards the next one (``still_votes`` -1: the
    tracking step on the same reading brings it to 0)."""
    s.still, s.done, s.still_votes = False, False, -1


@kernel
def _settle_step(m, s, f):
    """The robust follower's step while the leader is still (um): the wire-law correction of the
    mean force's (``f``) error beyond its uncertainty, on the stage's grid; done once the mean is
    known to ``settle_error`` and needs no move (planners/endgame.py)."""
    K, l0 = s.stiffness_est, s.natural_length_est
    fd = vec3.load(m.desired_force)
    zero = (0.0, 0.0, 0.0)
    d = wire_vector3(f, K, l0)                 # the mean force's wire
    u = vec3.unit(d)
    length = vec3.norm(d)
    fn = vec3.norm(f)
    # the mean's variance as the wire's length (um²) and across it (per axis, um²), and the
    # standard deviation of the mean force's error (mN)
    force_along = along_variance(s.still_P, u)
    total = s.still_P[0, 0] + s.still_P[1, 1] + s.still_P[2, 2]
    var_along = force_along / (K * K)
    var_across = max(0.5 * (total - force_along), 1e-12) * (length / fn) ** 2
    sd_force = math.sqrt(max(total, 0.0))
    # The correction: a turn towards the desired direction (eqs. 8-9: an arc, the length kept),
    # of the angle error less what the mean's spread explains and at most max_step long, then
    # the length's error less the same along the turned wire.
    sigmas = m.direction_sigmas
    theta = angle_to_desired(f, fd)
    # A move of t um across the mean's wire changes its length by t times the direction's error,
    # sqrt(var_across)/length: each turn is at most what keeps that rise of the force within
    # settle_rise of the desired force at two standard deviations (a turn planned on a mean of a
    # few raw readings would otherwise stretch the wire by tens of mN a move).
    # The room for that rise is what the mean's excess over the desired force leaves of it: a
    # turn planned on a mean already above the desired force may add only the rest.
    room = max(m.settle_rise * m.desired_norm - max(fn - m.desired_norm, 0.0), 0.0)
    across_limit = room * length / (2.0 * K * math.sqrt(var_across))
    turn_angle = min(max(theta - sigmas * math.sqrt(var_across) / length, 0.0), m.max_step / length,
                     across_limit / length)
    rot = rodrigues(f, fd, turn_angle)
    turn = direction_compensation(f, rot, K, l0)
    stretch = length - vec3.norm(wire_vector3(fd, K, l0))
    stretch = math.copysign(max(abs(stretch) - sigmas * math.sqrt(var_along), 0.0), stretch)
    correction = vec3.axpy(stretch, rotate(rot, u), turn)
    error = vec3.norm(vec3.sub(f, fd))
    known = s.still_count >= m.settle_readings and sd_force <= m.settle_error
    hold = s.still_count < m.settle_readings or error <= m.done_tolerance + sigmas * sd_force
    if hold:
        correction = zero       # hold and average: first whether the leader is still, then the force
    step, predicted = grid_step(d, correction, fd, K, l0, m.stage_resolution, m.max_step)
    # Done: the mean known well enough and within eq. 25's tolerance (give or take its standard
    # error), or off by more but with no reachable point nearby that is better (as near as the
    # stage allows). Between one and two standard errors off it holds and averages on.
    if known and vec3.norm(step) == 0.0 and (error <= m.done_tolerance + sd_force or not hold):
        s.done = True
    if s.done:
        step = zero
        mode = DONE
    else:
        mode = SETTLE
    vec3.store(s.force_prev, f)
    s.has_force_prev = True
    vec3.store(s.wire_prev, d)
    s.theta_prev = angle_to_desired(f, fd)
    vec3.store(s.compensation_prev, step)
    vec3.store(s.following_prev, zero)
    s.force_error_sd = sd_force
    _record(s, mode, step, zero, step, zero, vec3.load(s.innovation), zero, math.nan, -1, s.theta_prev, math.nan,
            zero, math.nan, NO_RULE, step)
    return step


@kernel
def _carried_mean(s, mean_mN, executed_um, K, l0, P):
    """The end game's mean force (mN) carried through the follower's own move by the wire law,
    and its covariance ``P`` (mN², in place) through the law's Jacobian: a move across the wire
    turns part of the direction's error into an error of the length. No move: the mean as it is."""
    if vec3.norm(executed_um) == 0.0:
        return mean_mN
    after = tension3(vec3.sub(wire_vector3(mean_mN, K, l0), executed_um), K, l0)
    carry_covariance(P, mean_mN, after, K, l0, s.filter_work[3])
    return after


@kernel
def _still_check(m, s, reading, executed):
    """While the leader is still: carry the mean force through the follower's own last move,
    learn the stiffness from that move (once the still phase has held for ``settle_readings``),
    test the reading against the mean (the still phase ends when the exponential mean of the
    clipped residuals passes STILL_LIMIT, or at STILL_RUN readings in a row beyond the clip on one
    side with the follower held), and average it in (a reading beyond the clip is left out).
    ``reading``: the raw force (mN); ``executed``: the last move (um)."""
    K, l0 = s.stiffness_est, s.natural_length_est
    sigma2 = m.filter_force_noise ** 2
    if s.still_count == 0:
        # The first reading of the still phase: the mean starts from the filter's force (just
        # updated with this reading), not from the reading, which may be a low one that only
        # the filter calls taut.
        vec3.store(s.still_mean, tension3((s.filter_x[0], s.filter_x[1], s.filter_x[2]), K, l0))
        for i in range(3):
            for j in range(3):
                s.still_P[i, j] = sigma2 if i == j else 0.0      # known as well as one reading
        s.still_count = 1
        return
    mean_before = vec3.load(s.still_mean)
    d = wire_vector3(mean_before, K, l0)
    u = vec3.unit(d)
    own = -vec3.dot(executed, u)                 # how much the follower's move lengthened the wire (um)
    mean = _carried_mean(s, mean_before, executed, K, l0, s.still_P)
    if vec3.norm(mean) == 0.0:
        # The move slackened the mean's wire, yet the reading is taut: the mean says nothing of
        # it any more (its Jacobian is zero there); the filter, run all along, takes over.
        _leave_still(m, s)
        return
    residual = vec3.norm(reading) - vec3.norm(mean)
    v = vec3.unit(mean)
    var = sigma2 + along_variance(s.still_P, v)   # the residual's (mN²)
    # Only a move that changes the force by several of the residual's standard deviations
    # teaches anything (a stage step's rounding across the wire does not), and only a residual
    # that a stiffness error of the size still believed possible could make.
    informative = (own * K) ** 2 >= 16.0 * var
    settled = s.still_count > m.settle_readings and abs(s.still_ewma) < 1.0
    if m.stiffness_learning and informative and settled:
        plausible = residual * residual <= 16.0 * (var + own * own * s.stiffness_var)
        if plausible:
            k_new, s.stiffness_var = learn_stiffness(K, s.stiffness_var, residual, own, var,
                                                     STIFFNESS_RANGE[0] * m.stiffness,
                                                     STIFFNESS_RANGE[1] * m.stiffness)
            rescale_wire(s.filter_x, K, k_new, l0)
            # the move's effect with the new stiffness (the mean before the move keeps its force)
            mean = tension3(vec3.sub(wire_vector3(vec3.load(s.still_mean), k_new, l0), executed), k_new, l0)
            s.stiffness_est = k_new
            residual = vec3.norm(reading) - vec3.norm(mean)
    # One wild reading (a spike) must neither end the still phase nor enter the mean: the test
    # takes each residual clipped to STILL_CLIP of its standard deviations (a real change of the
    # force still ends the phase within a few readings), and a reading beyond it is left out.
    sd = math.sqrt(var)
    clipped = min(max(residual, -STILL_CLIP * sd), STILL_CLIP * sd)
    s.still_ewma = still_residual(s.still_ewma, clipped, sd, STILL_WEIGHT)
    # A spike is one reading; STILL_RUN beyond the clip on the same side, with the follower held
    # since the mean last took a reading, are a leader that moves. After a move of its own the
    # mean is the wire law's prediction, which a stiffness told wrong misses, and a reading
    # beyond the clip is not averaged in: until one is, the exponential mean alone judges.
    if vec3.norm(vec3.load(s.step)) > 0.0:       # the follower's own last step (not its read-back:
        s.still_moved = True                     # an arm's encoders jitter)
    beyond = abs(residual) > STILL_CLIP * sd
    side = 0 if s.still_moved or not beyond else (1 if residual > 0.0 else -1)
    s.still_run = s.still_run + side if side != 0 and s.still_run * side >= 0 else side
    if abs(s.still_ewma) > STILL_LIMIT or abs(s.still_run) >= STILL_RUN:
        _leave_still(m, s)
        return
    if beyond:
        vec3.store(s.still_mean, mean)           # carried through the move, without this reading
        return
    s.still_moved = False
    # average the reading in (the linear update of a constant force: a reading is the force plus
    # noise, so the direction averages as the length does)
    vec3.store(s.still_mean, average_in(mean, s.still_P, reading, sigma2, s.filter_work[3]))
    s.still_count += 1


@kernel
def _taut_more_likely(m, s, reading, executed):
    """Whether a reading (mN) below the noise-aware slack level but above ``slack_force`` is
    likelier a taut wire's than a slack one's (:func:`~comanip.planners.robust.taut_log_odds`;
    ``executed``: the follower's last move, um):
    a raw Nano-43 reads a taut 40-60 mN wire below 3 sqrt(3) sigma (42 mN at 8 mN) now and then,
    and a slack recovery from such a reading steps the wire slack for real. The prediction is the
    end game's mean while the leader is still (known to a few mN), else the predicted filter's
    force (known to tens of mN at a raw Nano-43). A prediction of at most ``slack_sigmas`` sigma
    (the size of a slack wire's own noise, whose norm is about 1.6 sigma) vouches for nothing: a
    filter fed a slack wire's readings would otherwise call it taut at the noise's level for ever."""
    S = s.filter_work[0]
    sigma2 = m.filter_force_noise ** 2
    if s.still and s.still_count > 0:         # the mean, carried through the last move
        K, l0 = s.stiffness_est, s.natural_length_est
        for i in range(3):
            for j in range(3):
                S[i, j] = s.still_P[i, j]
        predicted = _carried_mean(s, vec3.load(s.still_mean), executed, K, l0, S)
        shorter = below_chance(vec3.norm(predicted), math.sqrt(max(along_variance(S, vec3.unit(predicted)), 0.0)))
        for i in range(3):
            S[i, i] += sigma2
    else:
        predicted, shorter = predicted_force(s.filter_x, s.filter_P, S, m.filter_force_noise, s.stiffness_est,
                                             s.natural_length_est)
    return taut_log_odds(predicted, S, reading, m.filter_force_noise, shorter, m.slack_prior,
                         m.slack_sigmas * m.filter_force_noise) > 0.0


@kernel
def _slack_step(m, s):
    """The follower's step on a slack wire (um): the first by eqs. 28-31 (or a retreat), then the
    same direction again, each at most ``slack_repeat_step`` and ``max_step`` um. Robust: the
    first is the last following motion plus that correction (the leader taken to go on at its
    step less the shortfall, at most ``max_step``), and each repeat is twice the last."""
    rule = REPEAT
    repeat = min(m.slack_repeat_step, m.max_step)     # no step on a slack wire exceeds max_step
    if not s.slack_active:
        if not s.has_force_prev:
            # Slack before any taut reading: nothing to reason from; back away slowly along the
            # desired force's opposite (away from where the leader should be).
            direction = vec3.scale(vec3.load(m.desired_force), -1.0 / m.desired_norm)
            length = repeat
            step = vec3.scale(direction, repeat)
            rule = RETREAT
        else:
            d = vec3.load(s.wire_prev)                     # the wire vector at the last taut reading
            # A retreat has no geometry behind it: it gets the short repeat length.
            step, rule, _ = recovery_step(d, vec3.load(s.following_prev), m.natural_length, m.max_step)  # eqs. 28-31
            if rule == RETREAT:
                step, rule, _ = recovery_step(d, vec3.load(s.following_prev), m.natural_length, repeat)
            n = vec3.norm(step)
            nd = vec3.norm(d)
            away = (-d[0] / nd, -d[1] / nd, -d[2] / nd)
            direction = (step[0] / n, step[1] / n, step[2] / n) if n > 0 else away
            # Eq. 30's step is repeated, as the paper says, when it points away from the leader.
            # Eq. 31's, and eq. 30's when the following motion ran nearly across the wire, barely
            # lengthen it: repeating them can leave the wire slack for ever. Then the repeats back
            # away along the wire (docs/readings.md).
            if rule == EQ31 or vec3.dot(direction, away) < m.slack_min_away:
                direction = away
            length = min(max(n, 1e-3), repeat)
            if m.robust:
                # Robust: the leader is taken to go on at its step less the shortfall (eqs. 29-31
                # say where it fell short, not that it stopped), so the first step is the last
                # following motion plus eq. 30's (or 31's) correction. A leader still moving away
                # at a few um a step would otherwise meet a follower stepping back: a stretch of
                # both steps at once. If the leader did stop, the repeats back away.
                step = vec3.add(vec3.load(s.following_prev), step)
                n = vec3.norm(step)
                if n > m.max_step:
                    step = vec3.scale(step, m.max_step / n)
        s.slack_active = True
        vec3.store(s.slack_direction, direction)
        s.slack_length = length
        s.confidence = max(s.confidence * m.slack_confidence, m.min_confidence)
        vec3.store(s.estimate, (0.0, 0.0, 0.0))             # eq. 14's estimator starts again
        s.history_count = 0
        s.estimated = False
    else:
        if m.robust:
            # Robust: each repeat doubles, from eq. 30's shortfall up to slack_repeat_step, so a
            # leader that walked into the follower faster than the shortfall is caught up with.
            s.slack_length = min(2.0 * s.slack_length, repeat)
        step = vec3.scale(vec3.load(s.slack_direction), s.slack_length)
    zero = (0.0, 0.0, 0.0)
    s.has_force_prev = False
    s.has_along_prev = False
    vec3.store(s.following_prev, zero)
    vec3.store(s.compensation_prev, zero)
    s.done = False
    _record(s, SLACK, zero, zero, zero, zero, zero, vec3.load(s.estimate), math.nan, -1, math.nan, math.nan, zero,
            math.nan, rule, step)
    return step


@kernel
def follower_step(model, state, history, errors, force, position):
    """One step of the follower (eqs. 5-21, 25, 28-31): the increment (um) from its own force
    (mN) and position (um). ``state``, the eq. 14 ``history`` (n1 x 3) and the eq. 25
    ``errors`` window (n2 + 1) are advanced in place; the state records why."""
    m, s = model, state
    f = force
    fn = vec3.norm(f)
    if s.has_position_prev:
        executed = vec3.sub(position, vec3.load(s.position_prev))
    else:
        executed = (0.0, 0.0, 0.0)
    vec3.store(s.position_prev, position)
    s.has_position_prev = True
    slack_level = m.slack_force
    if m.robust:                           # a noise-aware slack test
        slack_level = max(slack_level, m.slack_sigmas * math.sqrt(3.0) * m.force_noise)
    taut = fn > slack_level
    if m.robust:                           # a low reading weighed, and the filtered force
        if s.filter_initialised:
            kalman_predict(s.filter_x, s.filter_P, executed, m.leader_accel, m.leader_accel_along,
                           m.stage_noise)
            if not taut and fn > m.slack_force:
                taut = _taut_more_likely(m, s, f, executed)
        if taut:
            s.slack_count = 0
            vec3.store(s.innovation, kalman_update(s.filter_x, s.filter_P, s.filter_work, s.filter_initialised, f,
                                             m.filter_force_noise, s.stiffness_est, s.natural_length_est))
            s.filter_initialised = True
            if s.still:                  # the end game: the mean of the readings (_still_check)
                _still_check(m, s, f, executed)
            if s.still:
                f = vec3.load(s.still_mean)
            else:
                f = tension3((s.filter_x[0], s.filter_x[1], s.filter_x[2]), s.stiffness_est, s.natural_length_est)
            fn = vec3.norm(f)
        else:
            if s.still:
                _leave_still(m, s)
            # The first slack reading is a reading missed, for the filter: it keeps its state and
            # predicts through the follower's slack step (the leader taken to go on at its step,
            # less the shortfall of eqs. 29-31), so that a low next reading is weighed against
            # that prediction rather than taken for slack unheard. A wire still slack at the next
            # reading says the leader did not go on: the filter forgets the wire and the step.
            s.slack_count += 1
            if s.slack_count > 1 or not s.filter_initialised:
                kalman_reset(s.filter_x, s.filter_P, m.initial_velocity, m.leader_accel_along, False)
                s.filter_initialised = False
    window = errors.shape[0]
    errors[s.errors_head] = vec3.norm(vec3.sub(f, vec3.load(m.desired_force)))
    s.errors_head = (s.errors_head + 1) % window
    s.errors_count = min(s.errors_count + 1, window)
    if not taut or fn <= m.slack_force:
        step = _slack_step(m, s)
    else:
        step = _taut_step(m, s, history, errors, f, executed)
    s.k += 1
    return step


@kernel
def _follower_step_at(models, states, history, errors, force, position):
    return follower_step(models[0], states[0], history, errors, force, position)


def follower_model(desired_force_mN, stiffness: float, natural_length: float, max_force: float, max_step: float,
                   params: FollowerParams, following: bool) -> np.ndarray:
    """A one-element :data:`FOLLOWER_MODEL` array (inputs already checked)."""
    m = records(FOLLOWER_MODEL)
    r = m[0]
    r["desired_force"] = desired_force_mN
    r["desired_norm"] = math.sqrt(sum(float(v) * float(v) for v in desired_force_mN))
    r["stiffness"], r["natural_length"], r["max_force"], r["max_step"] = stiffness, natural_length, max_force, max_step
    r["following"], r["robust"] = bool(following), params.method == "robust"
    for name in ("k_p1", "k_i1", "max_angle_step", "k_p2", "k_i2", "gamma1", "initial_confidence",
                 "min_confidence", "eps_confidence", "k_xi1", "k_slow", "k_moderate", "k_quick", "done_tolerance",
                 "leader_still", "slack_force", "slack_repeat_step", "slack_min_away", "slack_confidence",
                 "force_noise", "leader_accel", "leader_accel_along", "stage_noise", "initial_velocity",
                 "slack_sigmas", "stage_resolution", "settle_readings", "settle_error", "direction_share",
                 "direction_sigmas", "stiffness_learning", "stiffness_prior", "leader_trend", "slack_prior",
                 "settle_rise", "length_gain"):
        r[name] = getattr(params, name)
    r["expected_force"] = EXPECTED_FORCE_MODELS.index(params.expected_force)
    r["filter_force_noise"] = max(float(params.force_noise), 1e-3)
    r["filter_confidence"] = params.robust_confidence == "filter"
    return m


def follower_state(params: FollowerParams, model: np.ndarray, n: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``n`` fresh follower states for ``model`` (a :func:`follower_model`): the records, the eq. 14
    histories (n x n1 x 3) and the eq. 25 windows (n x (n2 + 1)). The wire is as the model was
    told until the robust end game learns otherwise."""
    state = records(FOLLOWER_STATE, n)
    state["confidence"] = params.initial_confidence
    m = model[0]
    state["stiffness_est"], state["natural_length_est"] = m["stiffness"], m["natural_length"]
    state["stiffness_var"] = (m["stiffness_prior"] * m["stiffness"]) ** 2
    for name in ("xi_c", "theta", "angle_step", "prediction_error", "diag_confidence", "force_error_sd"):
        state[name] = np.nan
    state["case"] = -1
    state["filter_P"][:, 3:, 3:] = params.initial_velocity ** 2 * np.eye(3)
    return state, np.zeros((n, params.window, 3)), np.zeros((n, params.done_window + 1))


@dataclass(frozen=True)
class FollowerDiagnostics:
    """Why the follower took its last step (all vectors um, forces mN, angles rad).

    ``mode``: ``"initial"`` (compensation only), ``"track"`` (eq. 5), ``"slack"`` (eqs. 28-31;
    ``slack_rule`` names which), ``"resume"`` (first taut step after a slack wire:
    compensation only), ``"settle"`` (the robust end game: the leader seems still, the force is
    the mean of the readings, the step is the wire law's) or ``"done"``. ``case`` is 0 when the prediction was
    within ε (eq. 19, first branch), else the case 1-8 of Sec. III-C (9: none). ``stiffness``
    (mN/um) and ``natural_length`` (um) are the wire as the planner now believes it: the values
    told, and for the robust follower the stiffness as learned in its end game (the natural
    length is not learned); ``force_error_sd`` is the standard error (mN, the norm) of the end
    game's mean force.
    """

    step: int = -1
    mode: str = "idle"
    compensation: np.ndarray = _field(default_factory=lambda: np.zeros(3))
    direction_compensation: np.ndarray = _field(default_factory=lambda: np.zeros(3))
    magnitude_compensation: np.ndarray = _field(default_factory=lambda: np.zeros(3))
    following: np.ndarray = _field(default_factory=lambda: np.zeros(3))
    reconstructed: np.ndarray = _field(default_factory=lambda: np.zeros(3))
    estimate: np.ndarray = _field(default_factory=lambda: np.zeros(3))
    confidence: float = float("nan")
    xi_c: float = float("nan")
    case: int = -1
    theta: float = float("nan")
    angle_step: float = float("nan")
    expected_force: np.ndarray = _field(default_factory=lambda: np.zeros(3))
    prediction_error: float = float("nan")
    slack_rule: str = ""
    step_um: np.ndarray = _field(default_factory=lambda: np.zeros(3))
    stiffness: float = float("nan")
    natural_length: float = float("nan")
    force_error_sd: float = float("nan")

    @classmethod
    def of(cls, state) -> "FollowerDiagnostics":
        """The diagnostics recorded in a :data:`FOLLOWER_STATE` record."""
        s = state
        if s["mode"] == IDLE:
            return cls()
        return cls(step=int(s["k"]) - 1, mode=FOLLOWER_MODES[s["mode"]], compensation=s["compensation"].copy(),
                   direction_compensation=s["direction_compensation"].copy(),
                   magnitude_compensation=s["magnitude_compensation"].copy(), following=s["following"].copy(),
                   reconstructed=s["reconstructed"].copy(), estimate=s["diag_estimate"].copy(),
                   confidence=float(s["diag_confidence"]), xi_c=float(s["xi_c"]), case=int(s["case"]),
                   theta=float(s["theta"]), angle_step=float(s["angle_step"]), expected_force=s["expected"].copy(),
                   prediction_error=float(s["prediction_error"]), slack_rule=SLACK_RULES[s["slack_rule"]],
                   step_um=s["step"].copy(), stiffness=float(s["stiffness_est"]),
                   natural_length=float(s["natural_length_est"]), force_error_sd=float(s["force_error_sd"]))


class FollowerPlanner:
    """The follower: knows the desired force (mN, in its sensor's frame), never the leader's goal.

    ``step(force, position)`` takes the follower's own sensor reading (mN, the wire's pull on
    its gripper, pointing towards the leader) and its stage's read-back position (um, any
    fixed frame of its own) and returns the increment to execute (um, shape (3,)). Every
    parameter of :class:`~comanip.planners.params.FollowerParams` is a keyword.
    """

    #: Whether the following-the-leader motion (eqs. 12-21) is on. The comparative method of
    #: Sec. IV is this planner with it off.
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
        self.model = follower_model(self.desired_force, self.stiffness, self.natural_length, self.max_force,
                                    self.max_step, base, self.following)
        self.state, history, errors = follower_state(base, self.model)
        # the eq. 14 error history (n1 x 3, um) and the eq. 25 window of force errors (n2 + 1, mN)
        self.history, self.errors = history[0], errors[0]

    # -- read-only views -------------------------------------------------------------------
    @property
    def done(self) -> bool:
        """True while the force holds at the desired one and the leader seems stopped (eq. 25)."""
        return bool(self.state[0]["done"])

    @property
    def diagnostics(self) -> FollowerDiagnostics:
        """A read-only view of the last decision."""
        return FollowerDiagnostics.of(self.state[0])

    @property
    def confidence(self) -> float:
        """The current confidence C in the estimate of the leader's move (eqs. 18-21)."""
        return float(self.state[0]["confidence"])

    # -- the step ----------------------------------------------------------------------------
    def step(self, force, position) -> np.ndarray:
        """Plan one increment (um) from the follower's own force (mN) and position (um)."""
        f = vector3_tuple(force, "force", "mN", FORCE_LIMIT_MN)
        x = vector3_tuple(position, "position", "um", POSITION_LIMIT_UM)
        return np.array(_follower_step_at(self.model, self.state, self.history, self.errors, f, x))

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(desired_force={self.desired_force.tolist()}, "
                f"stiffness={self.stiffness}, natural_length={self.natural_length}, "
                f"max_force={self.max_force}, max_step={self.max_step}, method={self.params.method!r})")


class CompensationFollower(FollowerPlanner):
    """The comparative method of Sec. IV: the same follower with ``Δm_b ≡ 0``.

    It only compensates the current force error (eqs. 6-11), with no estimate of the leader
    and no confidence; the same arguments as :class:`FollowerPlanner`.
    """

    following = False
