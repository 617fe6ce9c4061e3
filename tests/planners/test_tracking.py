"""The robust follower while its leader moves and as it stops: the tracking law (eq. 10 on the
wire filter's force, no proportional term) and the end game's way in and out, against values
worked by hand."""

import numpy as np
import pytest

from comanip import FollowerPlanner
from comanip.planners.follower import STILL_CLIP, STILL_CONFIRM, STILL_RUN
from comanip.wire import wire_vector3

pytestmark = pytest.mark.plain_python   # also run as plain Python (NUMBA_DISABLE_JIT=1)

K, L0 = 69.3, 3200.0
FD = np.array([70.0, 50.0, 30.0])
SIGMA = 8.0                              # mN per axis: a raw Nano-43


def _tracking(force_mN, leader_um, force_prev_mN=None, **keywords):
    """A robust follower on a continuous stage whose wire filter already holds the wire of
    ``force_mN`` and the leader's step ``leader_um`` (known to 1e-3 um): the next reading of
    ``force_mN`` from a stage that did not move is its prediction exactly."""
    f = FollowerPlanner(FD, K, L0, 500, 10, method="robust", force_noise=SIGMA, stage_resolution=0.0,
                       **keywords)
    s = f.state[0]
    s["k"] = 100
    s["has_force_prev"], s["has_position_prev"] = True, True
    s["force_prev"] = force_mN if force_prev_mN is None else force_prev_mN
    s["filter_initialised"] = True
    s["filter_x"][:3] = np.array(wire_vector3(tuple(force_mN), K, L0)) - leader_um   # predicted: + v
    s["filter_x"][3:] = leader_um
    s["filter_P"] = np.eye(6) * 1e-6
    return f


def test_the_tracking_step_is_the_leaders_plus_length_gain_of_the_filters_length_error():
    """On the desired direction, 100 mN against |F_d| = 91.1 mN: the step is the leader's step plus
    length_gain (0.7) of the stretch (100 - |F_d|)/K along the wire, and nothing for the change of
    the force since the last reading (eq. 10's P term: the filter's step already holds it)."""
    force = FD * 100.0 / np.linalg.norm(FD)
    leader = np.array([2.0, 1.5, 0.5])
    u = force / np.linalg.norm(force)
    expected = leader + 0.7 * (100.0 - np.linalg.norm(FD)) / K * u
    for before in (force, FD * 95.0 / np.linalg.norm(FD)):      # the last reading 100 or 95 mN
        f = _tracking(force, leader, force_prev_mN=before)
        step = f.step(force, [0.0, 0.0, 0.0])
        assert f.diagnostics.mode == "track"
        np.testing.assert_allclose(step, expected, atol=1e-6)
    # the gain is a keyword
    f = _tracking(force, leader, length_gain=0.4)
    np.testing.assert_allclose(f.step(force, [0.0, 0.0, 0.0]),
                               leader + 0.4 * (100.0 - np.linalg.norm(FD)) / K * u, atol=1e-6)


def test_the_end_game_begins_only_after_two_readings_in_a_row_find_the_leader_still():
    assert STILL_CONFIRM == 2
    force = FD * 1.0
    f = _tracking(force, np.zeros(3))
    f.step(force, [0.0, 0.0, 0.0])
    assert not f.state[0]["still"] and f.state[0]["still_votes"] == 1
    f.step(force, [0.0, 0.0, 0.0])
    assert f.state[0]["still"]
    # a reading in between that finds the leader moving starts the count again
    g = _tracking(force, np.zeros(3))
    g.step(force, [0.0, 0.0, 0.0])
    g.state[0]["filter_x"][3:] = [1.5, 1.0, 0.5]
    g.step(force, [0.0, 0.0, 0.0])
    assert not g.state[0]["still"] and g.state[0]["still_votes"] == 0


def _holding(count=10):
    """A follower in the end game: the mean of ``count`` readings is F_d, its covariance theirs."""
    f = _tracking(FD * 1.0, np.zeros(3))
    s = f.state[0]
    s["still"], s["still_count"], s["still_ewma"], s["still_mean"] = True, count, 0.0, FD
    s["still_P"] = np.eye(3) * SIGMA ** 2 / count
    return f


def _beyond(side):
    """A reading 6 of the residual's standard deviations (sqrt(1.1) sigma) off F_d along it:
    beyond STILL_CLIP."""
    u = FD / np.linalg.norm(FD)
    assert 6.0 > STILL_CLIP * np.sqrt(1.1)
    return FD + side * 6.0 * SIGMA * u


def test_two_readings_beyond_the_clip_on_one_side_end_the_end_game_one_does_not():
    f = _holding()
    f.step(_beyond(+1), [0.0, 0.0, 0.0])
    assert f.state[0]["still"]                   # one: a spike, left out of the mean
    f.step(_beyond(+1), [0.0, 0.0, 0.0])
    assert not f.state[0]["still"]               # two: the leader moves (the mean alone: five)
    g = _holding()
    g.step(_beyond(+1), [0.0, 0.0, 0.0])
    g.step(_beyond(-1), [0.0, 0.0, 0.0])
    assert g.state[0]["still"]                   # one on each side: two spikes


def test_a_reading_that_fits_between_two_beyond_the_clip_breaks_the_run():
    f = _holding()
    f.step(_beyond(+1), [0.0, 0.0, 0.0])
    f.step(FD * 1.0, [0.0, 0.0, 0.0])
    assert f.state[0]["still_run"] == 0
    f.step(_beyond(+1), [0.0, 0.0, 0.0])
    assert f.state[0]["still"]


def test_the_reading_that_ends_the_end_game_does_not_vote_for_the_next():
    """A leader estimated still on the very reading that ended the end game: the next end game
    still needs STILL_CONFIRM fresh readings."""
    assert STILL_RUN == 2
    f = _holding()
    f.step(_beyond(+1), [0.0, 0.0, 0.0])
    f.step(_beyond(+1), [0.0, 0.0, 0.0])          # ends it; the filter (v = 0) finds the leader still
    s = f.state[0]
    assert not s["still"] and s["still_votes"] == 0
    for _ in range(STILL_CONFIRM - 1):
        f.step(FD * 1.0, [0.0, 0.0, 0.0])
        assert not f.state[0]["still"]
    f.step(FD * 1.0, [0.0, 0.0, 0.0])
    assert f.state[0]["still"]


def test_after_its_own_move_no_reading_counts_towards_a_run_until_one_is_averaged_in():
    """After its own move the mean is the wire law's prediction (a stiffness told wrong misses
    it, and a reading beyond the clip is not averaged in): beyond-clip readings then start no run,
    held or not, until a reading that fits is averaged in. The move is the follower's own last
    step, not its read-back (an arm's encoders jitter)."""
    f = _holding()
    f.state[0]["step"] = [0.5, 0.0, 0.0]           # the follower's last step was a move
    for _ in range(3):                             # the stage read-back shows no move (a cut step)
        f.step(_beyond(+1), [0.0, 0.0, 0.0])
        assert f.state[0]["still_run"] == 0
    g = _holding()
    g.state[0]["step"] = [0.5, 0.0, 0.0]
    g.step(FD * 1.0, [0.0, 0.0, 0.0])              # fits: averaged in
    g.step(_beyond(+1), [0.0, 0.0, 0.0])
    assert g.state[0]["still_run"] == 1
    # and a read-back that jitters while the follower held counts for nothing
    h = _holding()
    h.state[0]["position_prev"] = [0.0, 0.0, 0.0]
    h.step(_beyond(+1), [0.01, -0.02, 0.0])
    assert h.state[0]["still_run"] == 1
