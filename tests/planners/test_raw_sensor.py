"""The robust pair at a raw sensor (a Nano-43 read without averaging, about 8 mN per axis): each
rule that keeps a low reading of a taut wire from being taken for a slack one, and the rules
around it, against values worked by hand."""

import math

import numpy as np
import pytest

from comanip import FollowerPlanner, LeaderPlanner
from comanip.planners.endgame import average_in, carry_covariance
from comanip.planners.follower import _leader_seems_still
from comanip.planners.leader import GRID_DIRECTION_RAD, grow_back
from comanip.planners.params import LeaderParams
from comanip.planners.slack import SLACK_RULES, recovery_step
from comanip.planners.robust import WireKalmanFilter, _solve3, predicted_force, taut_log_odds
from comanip.wire import tension3, wire_vector3

pytestmark = pytest.mark.plain_python   # also run as plain Python (NUMBA_DISABLE_JIT=1)

K, L0 = 69.3, 3200.0
FD = [70.0, 50.0, 30.0]


# ------------------------------------------------------------ a low reading: taut or slack?

def test_taut_log_odds_by_hand():
    sigma, p = 8.0, 36.0                       # a reading's noise per axis; the prediction's variance
    S = np.eye(3) * (sigma ** 2 + p)
    predicted, reading = (45.0, 0.0, 0.0), (30.0, 5.0, 0.0)
    r2 = 15.0 ** 2 + 5.0 ** 2
    taut = -0.5 * (r2 / (sigma ** 2 + p) + 3 * math.log(sigma ** 2 + p))
    slack = -0.5 * ((30.0 ** 2 + 5.0 ** 2) / sigma ** 2 + 3 * math.log(sigma ** 2))
    prior = 0.01 + 0.99 * 0.02                 # slack_prior, or else the prediction's shorter wire
    want = taut - slack + math.log((1 - prior) / prior)
    got = taut_log_odds(predicted, S, reading, sigma, 0.02, 0.01, 24.0)
    assert got == pytest.approx(want, rel=1e-12)
    assert got > 0                             # 30 mN against a 45 mN prediction: taut
    # near zero against the same prediction: slack
    assert taut_log_odds(predicted, S, (3.0, -2.0, 1.0), sigma, 0.02, 0.01, 24.0) < 0
    # a prediction at or below the vouching level says nothing: slack whatever the reading
    assert taut_log_odds((20.0, 0.0, 0.0), S, (30.0, 0.0, 0.0), sigma, 0.0, 0.01, 24.0) == -math.inf


def test_predicted_force_by_hand():
    F = 50.0
    length = L0 + F / K
    x = np.array([length, 0.0, 0.0, 0.0, 0.0, 0.0])
    P = np.zeros((6, 6))
    P[0, 0], P[1, 1], P[2, 2] = 0.04, 900.0, 400.0      # um²: the length, and across it
    S = np.zeros((3, 3))
    force, shorter = predicted_force(x, P, S, 8.0, K, L0)
    assert force == pytest.approx((F, 0.0, 0.0))
    b = F / length                                       # the wire law's gain across the wire
    np.testing.assert_allclose(np.diag(S), [K * K * 0.04 + 64.0, b * b * 900.0 + 64.0, b * b * 400.0 + 64.0])
    assert shorter == pytest.approx(0.5 * math.erfc((F / K) / (0.2 * math.sqrt(2.0))))


def test_the_filter_update_keeps_the_length_its_along_part_says():
    """A reading of the predicted |F| turned 0.02 rad: the along innovation is zero, so the wire's
    length must stay; turning the wire vector by the update's across part alone would lengthen it
    by t²/2|d| (t: the turn in um)."""
    F = np.array([90.0, 0.0, 0.0])
    kf = WireKalmanFilter(K, L0, 8.0, 0.2, 0.05, 3.0, 0.2)
    kf.update(F)
    before = np.linalg.norm(kf.wire_um)
    a = 0.02
    turned = 90.0 * np.array([math.cos(a), math.sin(a), 0.0])
    kf.update(turned)
    d = kf.wire_um
    assert np.linalg.norm(d) == pytest.approx(before, abs=1e-9)
    t = before * math.atan2(d[1], d[0])              # how far the update turned it (um)
    assert t > 5.0                                   # it did turn: the across gain is not zero
    assert t * t / (2 * before) > 0.004              # what the length would have gained


def _tracked(planner, force, steps=40):
    """Feed ``planner`` the same force ``steps`` times from a still stage."""
    for _ in range(steps):
        planner.step(force, [0.0, 0.0, 0.0])


def test_a_low_reading_of_a_tracked_taut_wire_is_not_slack():
    f = FollowerPlanner(FD, K, L0, 500, 10, method="robust", force_noise=8.0)
    taut = np.array(FD) * 50.0 / np.linalg.norm(FD)      # 50 mN along the desired direction
    _tracked(f, taut)
    low = taut * 34.0 / 50.0                             # below 3 sqrt(3) 8 = 41.6 mN
    f.step(low, [0.0, 0.0, 0.0])
    assert f.diagnostics.mode != "slack"
    # the same reading to a follower that has seen nothing yet is slack: nothing vouches for it
    g = FollowerPlanner(FD, K, L0, 500, 10, method="robust", force_noise=8.0)
    g.step(low, [0.0, 0.0, 0.0])
    assert g.diagnostics.mode == "slack"
    # and a reading near zero after the same tracking is slack
    h = FollowerPlanner(FD, K, L0, 500, 10, method="robust", force_noise=8.0)
    _tracked(h, taut)
    h.step([2.0, -1.0, 0.5], [0.0, 0.0, 0.0])
    assert h.diagnostics.mode == "slack"


def test_on_a_slack_wire_the_robust_follower_goes_on_with_the_leader_then_backs_away_doubling():
    """The first slack step is the last following motion plus eq. 30's correction (the leader is
    taken to go on at its step less the shortfall), and the filter keeps its state through that
    reading (a reading missed: only predicted); a wire still slack at the next reading says the
    leader did not go on: its step is forgotten, and the repeats back away, each twice the last,
    up to slack_repeat_step."""
    f = FollowerPlanner(FD, K, L0, 500, 10, method="robust", force_noise=0.05, slack_repeat_step=8.0)
    fd = np.array(FD)
    d = wire_vector3(tuple(fd * 80.0 / np.linalg.norm(fd)), K, L0)
    x = np.zeros(3)
    lead = np.array([1.0, 0.5, 0.2])                  # the leader's step (um)
    for _ in range(30):                               # a taut wire, the leader moving
        step = f.step(tension3(tuple(d), K, L0), x)
        x, d = x + step, d + lead - step
    s = f.state[0]
    wire, following = tuple(s["wire_prev"]), tuple(s["following_prev"])
    velocity, pv = s["filter_x"][3:].copy(), np.diag(s["filter_P"])[3:].copy()
    correction, rule, _ = recovery_step(wire, following, L0, 10.0)
    lengths = []
    first = f.step([0.0, 0.0, 0.0], x)
    np.testing.assert_allclose(first, np.add(following, correction), atol=1e-12)
    s = f.state[0]
    np.testing.assert_allclose(s["filter_x"][3:], velocity, atol=1e-12)          # the leader's step kept
    # widened by the prediction before the slack reading alone (Q_v = 0.2² I: equal process
    # noise across and along)
    np.testing.assert_allclose(np.diag(s["filter_P"])[3:], pv + 0.2 ** 2, rtol=1e-9)
    assert f.diagnostics.slack_rule == SLACK_RULES[rule]
    length = f.state[0]["slack_length"]
    for _ in range(5):
        lengths.append(float(np.linalg.norm(f.step([0.0, 0.0, 0.0], x))))
    np.testing.assert_allclose(lengths, [min(length * 2 ** i, 8.0) for i in range(1, 6)], rtol=1e-9)
    s = f.state[0]
    assert np.all(s["filter_x"][3:] == 0.0)                               # then forgotten
    np.testing.assert_allclose(np.diag(s["filter_P"])[3:], 3.0 ** 2)     # initial_velocity²
    # the paper's follower steps back by eq. 30 and repeats the same step
    p = FollowerPlanner(FD, K, L0, 500, 10, slack_repeat_step=1.0)
    d = wire_vector3(tuple(fd * 80.0 / np.linalg.norm(fd)), K, L0)
    x = np.zeros(3)
    for _ in range(30):
        step = p.step(tension3(tuple(d), K, L0), x)
        x, d = x + step, d + lead - step
    steps = [np.linalg.norm(p.step([0.0, 0.0, 0.0], x)) for _ in range(4)]
    assert steps[1] == pytest.approx(steps[2]) and steps[2] == pytest.approx(steps[3])


def test_the_leader_is_still_only_once_its_along_step_is_known():
    f = FollowerPlanner(FD, K, L0, 500, 10, method="robust", force_noise=8.0)
    s = f.state[0]
    s["filter_x"][:3] = [L0 + 1.0, 0.0, 0.0]
    s["filter_x"][3:] = [0.1, 0.0, 0.0]          # 0.1 um along: below leader_still (0.3)
    P = np.zeros((6, 6))
    P[3, 3], P[4, 4], P[5, 5] = 0.2 ** 2, 1.0, 1.0   # along sd 0.2 < 0.3: known well enough
    s["filter_P"] = P
    assert _leader_seems_still(f.model[0], s)
    P[3, 3] = 0.4 ** 2                           # along sd 0.4: not known to better than 0.3
    s["filter_P"] = P
    assert not _leader_seems_still(f.model[0], s)


# ------------------------------------------------------------ the leader's grow-back

def test_a_cut_step_is_held_at_the_step_the_stage_made():
    # cut to 1 um: the next step is at most 1 um, on a fine stage and on a coarse one
    assert grow_back((5.0, 0.0, 0.0), (1.0, 0.0, 0.0), (5.0, 0.0, 0.0), 0.05) == pytest.approx((1.0, 0, 0))
    assert grow_back((3.0, 4.0, 0.0), (1.0, 0.0, 0.0), (5.0, 0.0, 0.0), 0.5) == pytest.approx((0.6, 0.8, 0.0))
    # a step made in full, within the stage's rounding (sqrt(3)/2 * 0.5 um = 0.43 um), is no cut;
    # nor is a stage that did not move
    assert grow_back((5.0, 0.0, 0.0), (4.6, 0.0, 0.0), (5.0, 0.0, 0.0), 0.5) == (5.0, 0.0, 0.0)
    assert grow_back((5.0, 0.0, 0.0), (4.5, 0.0, 0.0), (5.0, 0.0, 0.0), 0.5) == pytest.approx((4.5, 0, 0))
    assert grow_back((5.0, 0.0, 0.0), (0.0, 0.0, 0.0), (5.0, 0.0, 0.0), 0.5) == (5.0, 0.0, 0.0)
    # a planned step already short enough stays
    assert grow_back((0.9, 0.0, 0.0), (1.0, 0.0, 0.0), (5.0, 0.0, 0.0), 0.05) == (0.9, 0.0, 0.0)


def test_the_robust_leader_grows_a_cut_step_back_gently_over_several_steps():
    """A stage that made 1 um of a 5 um step (its guard cut it): the next step is held at 1 um,
    and the ones after it grow by eq. 3's factor, at most step_growth a step, not back to 5 um
    once one of them is made in full."""
    g = LeaderParams().step_growth                  # 0.2 um
    leader = LeaderPlanner([4000.0, 0.0, 0.0], K, 500, 5, method="robust", stage_resolution=0.0)
    force = np.array([-90.0, 0.0, 0.0])
    x = np.zeros(3)
    for _ in range(40):                              # up to x_am
        x = x + leader.step(force, x)
    assert np.linalg.norm(leader.diagnostics.step_um) == pytest.approx(5.0)
    x = x + 0.2 * leader.step(force, x)              # the stage makes a fifth of it
    lengths = []
    for _ in range(6):
        step = leader.step(force, x)
        lengths.append(float(np.linalg.norm(step)))
        x = x + step                                 # made in full from now on
    assert lengths[0] == pytest.approx(1.0)
    assert np.all(np.diff(lengths) > 0) and np.all(np.diff(lengths) <= g + 1e-9)
    assert lengths[-1] < 1.0 + 5 * g + 1e-9


def test_the_robust_leader_places_its_transport_step_on_the_grid_along_its_reading():
    """In transport on a 0.5 um stage, a whole number of stage steps (grid_move, tested in
    test_grid.py) while the reading's direction is known (sqrt(2) sigma / |F| below
    GRID_DIRECTION_RAD); beyond that, the planned step itself, left to the stage's rounding."""
    goal = np.array([400.0, 500.0, 100.0])
    force = -np.array([55.1, 42.8, 37.4]) * 1.2
    leader = LeaderPlanner(goal, K, 500, 5, method="robust", stage_resolution=0.5, force_noise=2.0)
    x = np.zeros(3)
    for _ in range(30):
        step = leader.step(force, x)
        assert leader.diagnostics.mode in ("initial", "transport")
        if leader.diagnostics.mode == "transport":
            np.testing.assert_allclose(step / 0.5, np.round(step / 0.5), atol=1e-9)
        x = x + step
    noisy = LeaderPlanner(goal, K, 500, 5, method="robust", stage_resolution=0.5, force_noise=60.0)
    assert math.sqrt(2) * 60.0 > GRID_DIRECTION_RAD * np.linalg.norm(force)
    x = np.zeros(3)
    off_grid = 0
    for _ in range(30):
        step = noisy.step(force, x)
        off_grid += not np.allclose(step / 0.5, np.round(step / 0.5), atol=1e-9)
        x = x + step
    assert off_grid > 0                              # left to the stage's rounding


def test_the_robust_follower_tracks_on_its_stage_grid():
    f = FollowerPlanner(FD, K, L0, 500, 10, method="robust", force_noise=2.0, stage_resolution=0.5)
    d = np.array(wire_vector3(tuple(np.array(FD) * 0.9), K, L0))
    x = np.zeros(3)
    lead = np.array([2.0, 1.5, 0.5])
    tracked = 0
    for _ in range(40):
        step = f.step(tension3(tuple(d), K, L0), x)
        if f.diagnostics.mode == "track":
            np.testing.assert_allclose(step / 0.5, np.round(step / 0.5), atol=1e-9)
            tracked += 1
        x, d = x + step, d + lead - step
    assert tracked > 30


# ------------------------------------------------------------ the end game's turns

def test_an_end_game_turn_risks_at_most_settle_rise_of_the_desired_force():
    """In the still phase with a mean of 5 readings, a turn of t um across the wire changes its
    length by t sqrt(var)/|F| at one standard deviation; the turn is at most what makes that
    settle_rise |F_d| at two."""
    step, bound = _a_turn_on_a_mean(np.linalg.norm(FD))
    assert 0.5 * bound < np.linalg.norm(step) <= bound + 1e-9    # the bound is what limits it
    assert bound < 10.0                                           # below max_step


def test_an_end_game_turn_on_a_mean_above_the_desired_force_has_only_the_room_left():
    """A mean 20 mN above the desired force leaves 0.5 |F_d| - 20 mN of the turn's room."""
    excess = 20.0
    step, bound = _a_turn_on_a_mean(np.linalg.norm(FD) + excess, room=0.5 * np.linalg.norm(FD) - excess)
    full = bound * (0.5 * np.linalg.norm(FD)) / (0.5 * np.linalg.norm(FD) - excess)
    # the turn is bounded by the room left; its part across the wire is the turn (the stretch,
    # which brings the force down, runs along it)
    u = np.array(wire_vector3(tuple(_turned_mean(np.linalg.norm(FD) + excess)), K, L0))
    u /= np.linalg.norm(u)
    across = step - (step @ u) * u
    assert 0.5 * bound < np.linalg.norm(across) <= bound + 1e-6
    assert bound < 0.6 * full


def test_an_end_game_turn_is_bounded_by_the_means_error_across_the_wire_alone():
    """A mean known to 40 mN² along its wire and 4 mN² across it (per axis): after a reading on
    it, the across variance is 4 sigma² / (4 + sigma²), and the turn's bound is set by that alone
    (the length's uncertainty does not widen or narrow a turn)."""
    sigma = 8.0
    for along, across in ((40.0, 4.0), (4.0, 40.0)):
        step, _ = _a_turn_on_a_mean(np.linalg.norm(FD), along_var=along, across_var=across)
        after = across * sigma ** 2 / (across + sigma ** 2)
        bound = 0.5 * np.linalg.norm(FD) * np.linalg.norm(FD) / (2 * K * math.sqrt(after))
        assert min(bound, 10.0) == pytest.approx(np.linalg.norm(step), rel=1e-5)


def _turned_mean(size_mN):
    fd = np.array(FD)
    turned = np.array([fd[0], fd[1] + 25.0, fd[2] - 20.0])     # far off the desired direction
    return turned * size_mN / np.linalg.norm(turned)


def _a_turn_on_a_mean(size_mN, room=None, along_var=None, across_var=None):
    """The first end-game step of a follower whose mean of 5 readings at 8 mN is ``size_mN``
    long and far off the desired direction, fed a reading on the mean; returns the step and
    the turn's bound (um) for ``room`` (mN; default 0.5 |F_d|)."""
    sigma = 8.0
    f = FollowerPlanner(FD, K, L0, 500, 10, method="robust", force_noise=sigma, settle_rise=0.5,
                       stage_resolution=0.0)   # a continuous stage: no grid rounding to allow for
    fd = np.array(FD)
    mean = _turned_mean(size_mN)
    s = f.state[0]
    s["k"] = 100
    s["has_force_prev"], s["has_position_prev"] = True, True
    s["filter_initialised"] = True
    s["filter_x"][:3] = wire_vector3(tuple(mean), K, L0)
    s["filter_P"] = np.eye(6) * 1e-4
    s["still"], s["still_count"], s["still_mean"] = True, 5, mean
    s["still_P"] = np.eye(3) * sigma ** 2 / 5                   # five readings' mean
    if along_var is not None:                                   # or as told, along and across the wire
        u = mean / np.linalg.norm(mean)
        s["still_P"] = along_var * np.outer(u, u) + across_var * (np.eye(3) - np.outer(u, u))
    step = f.step(mean, [0.0, 0.0, 0.0])      # a reading on the mean: the mean stays, its var falls
    var = (sigma ** 2 / 5) * sigma ** 2 / (sigma ** 2 / 5 + sigma ** 2)
    room = 0.5 * np.linalg.norm(fd) if room is None else room
    return step, room * np.linalg.norm(mean) / (2 * K * math.sqrt(var))


# ------------------------------------------------------------ the end game's mean

def test_average_in_with_a_full_covariance_is_the_kalman_update():
    A = np.array([[4.0, 1.0, -0.5], [1.0, 9.0, 2.0], [-0.5, 2.0, 3.0]])
    P = A.copy()
    sigma2 = 2.0
    mean, reading = np.array([10.0, 20.0, 30.0]), np.array([13.0, 14.0, 31.0])
    got = average_in(tuple(mean), P, tuple(reading), sigma2, np.zeros((6, 6)))
    G = A @ np.linalg.inv(A + sigma2 * np.eye(3))
    np.testing.assert_allclose(got, mean + G @ (reading - mean), atol=1e-12)
    np.testing.assert_allclose(P, (np.eye(3) - G) @ A, atol=1e-12)


def test_average_in_is_the_linear_update_of_a_constant_by_hand():
    P = np.diag([4.0, 9.0, 1.0])
    sigma2 = 2.0
    mean, reading = (10.0, 20.0, 30.0), (13.0, 14.0, 31.0)
    got = average_in(mean, P, reading, sigma2, np.zeros((6, 6)))
    gains = np.array([4.0, 9.0, 1.0]) / (np.array([4.0, 9.0, 1.0]) + sigma2)
    np.testing.assert_allclose(got, np.array(mean) + gains * (np.array(reading) - np.array(mean)), atol=1e-12)
    np.testing.assert_allclose(P, np.diag(np.array([4.0, 9.0, 1.0]) * sigma2 / (np.array([4.0, 9.0, 1.0]) + sigma2)),
                               atol=1e-12)


def test_carry_covariance_turns_the_directions_error_into_the_lengths_by_hand():
    force = np.array([91.0, 0.0, 0.0])                 # a wire along x
    d = np.array(wire_vector3(tuple(force), K, L0))
    P = np.diag([0.0, 4.0, 4.0])                       # the direction uncertain, the size exact (mN²)
    Q = P.copy()
    carry_covariance(Q, tuple(force), tuple(force), K, L0, np.zeros((6, 6)))   # no move: unchanged
    np.testing.assert_allclose(Q, P, atol=1e-12)
    t = 10.0                                           # a move across the wire (y), um
    after = np.array(tension3(tuple(d - np.array([0.0, t, 0.0])), K, L0))
    carry_covariance(P, tuple(force), tuple(after), K, L0, np.zeros((6, 6)))
    v = after / np.linalg.norm(after)
    # first order: a direction error of sqrt(4)/91 rad lengthens the wire by t times it
    np.testing.assert_allclose(v @ P @ v, (K * t * 2.0 / 91.0) ** 2, rtol=0.02)
    # and the direction stays as uncertain as it was (the error of the wire vector is unchanged)
    np.testing.assert_allclose(P[2, 2], 4.0 * (np.linalg.norm(after) / 91.0) ** 2
                               * (np.linalg.norm(d) / np.linalg.norm(d - [0, t, 0])) ** 2, rtol=1e-6)


def test_the_robust_leader_speeds_up_and_brakes_by_at_most_a_fixed_change_a_step():
    """Eq. 3 lets a step grow by xi_max (30 %) at once; the robust leader's grows by at most
    step_growth a step, and it brakes along sqrt(2 brake r) (r: the distance left), so that the
    follower's filter, whose model lets the leader's step change by 0.2 um a step, keeps up."""
    growth, brake = LeaderParams().step_growth, LeaderParams().brake
    leader = LeaderPlanner([400.0, 500.0, 100.0], K, 500, 5, method="robust", stage_resolution=0.0)
    x = np.zeros(3)
    lengths, left = [], []
    force = -np.array([55.1, 42.8, 37.4])        # a steady pull towards the follower
    for _ in range(400):
        r = np.linalg.norm(np.array([400.0, 500.0, 100.0]) - x)
        step = leader.step(force * (1.0 + 0.3 * np.sin(len(lengths))), x)   # a force that swings
        if leader.done:
            break
        lengths.append(float(np.linalg.norm(step)))
        left.append(r)
        x = x + step
    assert leader.done
    lengths, left = np.array(lengths), np.array(left)
    assert np.max(np.diff(lengths)) <= growth + 1e-9
    transport = left > lengths                    # not the last step onto the goal
    assert np.all(lengths[transport] <= np.maximum(np.sqrt(2 * brake * left[transport]), 0.2) + 1e-9)
    assert lengths.max() == pytest.approx(5.0)


def test_the_cholesky_pivots_hold_where_rounding_would_take_them_below_zero():
    """A covariance of 1e18 um² along one direction plus a measurement's 1e-6: rounding loses the
    measurement in every pivot, and the last goes negative; each is kept at least the measurement's
    variance (a Schur complement of S is at least it), and the solution is finite."""
    v = np.array([0.18881711923692265, -0.19839032737660414, 0.9617636786063786])   # rounds a pivot below 0
    S = 1e18 * np.outer(v, v) + 1e-6 * np.eye(3)
    l00 = math.sqrt(S[0, 0])
    assert S[1, 1] - (S[1, 0] / l00) ** 2 <= 0.0          # what the floor is for
    with np.errstate(invalid="raise"):
        x = _solve3(S, (1.0, -1.0, 0.5), 1e-6)
    assert np.all(np.isfinite(x))


def _tracking_a_moving_leader(f, lead, steps=30):
    """Feed the follower ``f`` a leader stepping ``lead`` (um) from 90 % of the desired force;
    returns its position, the wire vector and its last step (um)."""
    d = np.array(wire_vector3(tuple(np.array(FD) * 0.9), K, L0))
    x = np.zeros(3)
    for _ in range(steps):
        step = f.step(tension3(tuple(d), K, L0), x)
        x, d = x + step, d + lead - step
    return x, d, step


def test_one_slack_reading_is_a_missed_reading_for_the_filter():
    f = FollowerPlanner(FD, K, L0, 500, 10, method="robust", force_noise=0.05)
    lead = np.array([1.0, 0.5, 0.2])
    x, d, executed = _tracking_a_moving_leader(f, lead)
    before = f.state[0]["filter_x"].copy()
    slack_step = f.step([0.0, 0.0, 0.0], x)          # one slack reading: the filter only predicts
    assert f.diagnostics.mode == "slack"
    s = f.state[0]
    assert s["filter_initialised"]
    np.testing.assert_array_equal(s["filter_x"][3:], before[3:])                 # the leader's step
    np.testing.assert_allclose(s["filter_x"][:3], before[:3] + before[3:] - executed, atol=1e-9)
    assert np.linalg.norm(before[3:]) > 0.5
    # the leader went on: the first taut reading after it updates the filter from its
    # prediction, and is followed by the filter's leader step at once (eq. 12 with C = 1)
    x, d = x + slack_step, d + lead - slack_step
    f.step(tension3(tuple(d), K, L0), x)
    assert f.diagnostics.mode == "resume"
    after = f.state[0]["filter_x"][3:]
    np.testing.assert_allclose(f.diagnostics.following, after, atol=1e-12)
    np.testing.assert_allclose(after, lead, atol=0.05)
    # two slack readings in a row: the filter forgets the wire and the leader's step
    g = FollowerPlanner(FD, K, L0, 500, 10, method="robust", force_noise=0.05)
    x, d, _ = _tracking_a_moving_leader(g, lead)
    g.step([0.0, 0.0, 0.0], x)
    g.step([0.0, 0.0, 0.0], x)
    s = g.state[0]
    assert not s["filter_initialised"]
    np.testing.assert_array_equal(s["filter_x"], np.zeros(6))


def test_a_low_reading_after_one_slack_reading_is_weighed_against_the_prediction():
    """A raw sensor's taut 90 mN wire read once below slack_force, then at 35 mN (below the
    noise-aware slack level, 41.6 mN at 8 mN): the filter predicts a taut wire through the
    missed reading, so the 35 mN is taut; with nothing predicted it would be slack, and the
    follower would back away from a leader still moving away."""
    f = FollowerPlanner(FD, K, L0, 500, 10, method="robust", force_noise=8.0)
    fd = np.array(FD)
    _tracked(f, fd)
    f.step([0.5, 0.0, 0.0], [0.0, 0.0, 0.0])         # one slack reading
    assert f.diagnostics.mode == "slack"
    f.step(fd * 35.0 / np.linalg.norm(fd), [0.0, 0.0, 0.0])
    assert f.diagnostics.mode != "slack"


def test_the_end_games_mean_starts_from_the_filters_force_not_the_reading():
    f = FollowerPlanner(FD, K, L0, 500, 10, method="robust", force_noise=8.0)
    fd = np.array(FD)
    _tracked(f, fd)
    s = f.state[0]
    s["still"], s["still_count"] = True, 0           # the leader just seemed still
    low = fd * 0.6                                   # a low reading, within the noise of a taut wire
    f.step(low, [0.0, 0.0, 0.0])
    s = f.state[0]
    filtered = tension3(tuple(s["filter_x"][:3]), K, L0)
    np.testing.assert_allclose(s["still_mean"], filtered, atol=1e-9)
    assert np.linalg.norm(s["still_mean"] - low) > 1.0           # and not the reading
