"""The robust pair on a coarse stage, a noisy sensor and a rough stiffness: each new rule against
values worked by hand, the invariants for any input, and a small seeded end-to-end check."""

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from comanip import FollowerPlanner, LeaderPlanner
from comanip.planners.endgame import learn_stiffness, rescale_wire, still_residual
from comanip.planners.grid import GRID_REACH, grid_step
from comanip.planners.leader import force_change, reachable_goal
from comanip.wire import tension3, wire_vector3

K, L0 = 69.3, 3200.0


# --------------------------------------------------------------------- the leader's new rules

def test_reachable_goal_is_the_nearest_grid_point_from_where_the_stage_is():
    # (g - x)/q = (1.6, -1.4, 0.52) rounds to (2, -1, 1): x + q (2, -1, 1)
    got = reachable_goal((1.3, -0.7, 0.26), (0.5, 0.0, 0.0), 0.5)
    assert got == pytest.approx((1.5, -0.5, 0.5))
    assert reachable_goal((1.3, -0.7, 0.26), (0.5, 0.0, 0.0), 0.0) == (1.3, -0.7, 0.26)


def test_force_change_leaves_out_what_two_readings_make_by_themselves():
    band = 2 * math.sqrt(2) * 1.0                 # sigma = 1 mN per axis
    assert force_change(105.0, 100.0, 1.0) == pytest.approx(5.0 - band)
    assert force_change(95.0, 100.0, 1.0) == pytest.approx(-(5.0 - band))
    assert force_change(101.0, 100.0, 1.0) == 0.0
    assert force_change(101.0, 100.0, 0.0) == pytest.approx(1.0)


def test_robust_leader_ends_on_the_grid_point_nearest_its_goal():
    goal = np.array([10.3, -4.1, 2.72])            # off a 0.5 um grid
    leader = LeaderPlanner(goal, K, 500, 5, method="robust", stage_resolution=0.5, force_noise=2.0)
    x = np.zeros(3)
    for _ in range(200):
        step = leader.step([60.0, 0.0, 0.0], x)
        x = 0.5 * np.round((x + step) / 0.5)         # the stage executes on its grid
        if leader.done:
            break
    assert leader.done
    np.testing.assert_allclose(x, [10.5, -4.0, 2.5], atol=1e-9)   # the nearest reachable point


def test_paper_leader_is_unchanged_by_the_new_keywords():
    a = LeaderPlanner([400, 500, 100], K, 500, 5)
    b = LeaderPlanner([400, 500, 100], K, 500, 5, stage_resolution=0.5, force_noise=8.0)
    rng = np.random.default_rng(0)
    x = np.zeros(3)
    for _ in range(50):
        f = rng.normal(80, 5, 3)
        np.testing.assert_array_equal(a.step(f, x), b.step(f, x))
        x = x + a.diagnostics.step_um


# --------------------------------------------------------------------- the follower's end game

def test_learn_stiffness_by_hand():
    # residual 20 mN after a 1 um lengthening: the wire is 20 mN/um stiffer than believed
    k, var = learn_stiffness(50.0, 100.0, 20.0, 1.0, 0.0, 10.0, 200.0)
    assert (k, var) == pytest.approx((70.0, 0.0))
    # an observation as uncertain as the prior: half way, half the variance
    k, var = learn_stiffness(50.0, 100.0, 20.0, 1.0, 100.0, 10.0, 200.0)
    assert (k, var) == pytest.approx((60.0, 50.0))
    assert learn_stiffness(50.0, 100.0, 500.0, 1.0, 0.0, 10.0, 100.0)[0] == 100.0   # bounded
    assert learn_stiffness(50.0, 100.0, 20.0, 0.0, 1.0, 10.0, 200.0) == (50.0, 100.0)  # no move, no news


def test_rescale_wire_keeps_the_force():
    x = np.array([3300.0, 0.0, 0.0, 1.0, 2.0, 3.0])       # 100 um stretch at K = 50: 5000 mN... any
    before = np.array(tension3(tuple(x[:3]), 50.0, 3200.0))
    rescale_wire(x, 50.0, 100.0, 3200.0)
    np.testing.assert_allclose(x[:3], [3250.0, 0.0, 0.0])
    np.testing.assert_allclose(tension3(tuple(x[:3]), 100.0, 3200.0), before)
    assert list(x[3:]) == [1.0, 2.0, 3.0]


def test_still_residual_is_an_exponential_mean_of_normalised_residuals():
    assert still_residual(0.0, 10.0, 2.0, 0.2) == pytest.approx(1.0)
    assert still_residual(1.0, -10.0, 2.0, 0.2) == pytest.approx(0.8 - 1.0)


def test_grid_step_on_a_continuous_stage_is_the_step_and_zero_is_no_move():
    d = wire_vector3((60.0, 80.0, 0.0), K, L0)
    move, err = grid_step(d, (0.1, -0.2, 0.05), (60.0, 80.0, 0.0), K, L0, 0.0, 10.0)
    assert move == (0.1, -0.2, 0.05)
    assert err == pytest.approx(np.linalg.norm(np.subtract(tension3(np.subtract(d, move), K, L0), (60, 80, 0))))
    move, err = grid_step(d, (0.0, 0.0, 0.0), (60.0, 80.0, 0.0), K, L0, 0.5, 10.0)
    assert move == (0.0, 0.0, 0.0) and err == pytest.approx(0.0, abs=1e-9)


def test_grid_step_finds_a_grid_point_that_plain_rounding_misses():
    # The wire pulls along (0.6, 0.8, 0); the force is 10 mN above the desired one, so the
    # wire must shorten by 10/K = 0.144 um. Rounding that move to a 0.5 um grid gives no move
    # (10 mN off). Moves of whole steps shorten it by 0.5 (0.6 i + 0.8 j) um: i = 1, j = -1
    # lengthens by 0.1 um, i = -1, j = 1 shortens by 0.1 um (3.1 mN off), the best of the
    # 5 x 5 x 5 points around the rounding.
    u = np.array([0.6, 0.8, 0.0])
    desired = 100.0 * u
    d = np.array(wire_vector3(tuple(110.0 * u), K, L0))
    ideal = tuple(u * (10.0 / K))
    rounded = 0.5 * np.round(np.array(ideal) / 0.5)
    plain = np.linalg.norm(np.array(tension3(tuple(d - rounded), K, L0)) - desired)
    move, err = grid_step(tuple(d), ideal, tuple(desired), K, L0, 0.5, 10.0)
    move = np.array(move)
    np.testing.assert_allclose(move / 0.5, np.round(move / 0.5), atol=1e-12)       # on the grid
    assert np.all(np.abs(move / 0.5) <= GRID_REACH + 1)
    assert err == pytest.approx(np.linalg.norm(np.array(tension3(tuple(d - move), K, L0)) - desired))
    assert plain == pytest.approx(10.0, abs=0.01)
    assert err == pytest.approx(10.0 - K * 0.1, abs=0.01)     # 3.07 mN, against 10 for rounding
    np.testing.assert_allclose(np.abs(move), [0.5, 0.5, 0.0])


# --------------------------------------------------------------------- invariants, any input

force = st.tuples(*[st.floats(-400, 400, allow_nan=False)] * 3).map(np.array)
position = st.tuples(*[st.floats(-1e4, 1e4, allow_nan=False)] * 3).map(np.array)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(force, position), min_size=1, max_size=40), st.sampled_from([0.0, 0.05, 0.5]),
       st.sampled_from([0.05, 2.0, 8.0]))
def test_robust_pair_never_nan_never_beyond_its_step(readings, resolution, noise):
    leader = LeaderPlanner([400, 500, 100], K, 500, 5, method="robust", stage_resolution=resolution,
                           force_noise=noise)
    follower = FollowerPlanner([70, 50, 30], K, L0, 500, 10, method="robust", stage_resolution=resolution,
                               force_noise=noise)
    for f, x in readings:
        a, b = leader.step(f, x), follower.step(f, x)
        assert np.all(np.isfinite(a)) and np.all(np.isfinite(b))
        assert np.linalg.norm(a) <= 5 + 1e-9
        assert np.linalg.norm(b) <= 10 + 1e-9
        assert math.isfinite(follower.diagnostics.stiffness)


# --------------------------------------------------------------------- end to end, seeded

@pytest.mark.parametrize("resolution, noise", [(0.5, 2.0), (0.05, 2.0)])
def test_random_setups_succeed_on_a_coarse_stage(resolution, noise):
    """A small seeded copy of the evaluation's rows: 12 of evaluate's random set-ups, guard on."""
    from comanip.batch import run_batch
    from comanip.evaluate import random_scenario
    scenarios = [random_scenario(0, i, noise, stage_resolution_um=resolution)[0] for i in range(12)]
    res = run_batch(scenarios, "robust", guard=True)
    assert res.metrics["success"].sum() >= 11
    assert (res.metrics["over_limit_steps"] == 0).all()


@pytest.mark.parametrize("resolution", [0.5, 0.05])
def test_random_setups_succeed_at_a_raw_nano43(resolution):
    """The 8 mN rows (a raw Nano-43, counts of 7.8125 mN) as a seeded copy: 24 of evaluate's
    random set-ups, guard on; the rows ask 90 % (0.5 um) and 93 % (0.05 um) of 500."""
    from comanip.batch import run_batch
    from comanip.evaluate import random_scenario
    scenarios = [random_scenario(0, i, 8.0, stage_resolution_um=resolution)[0] for i in range(24)]
    res = run_batch(scenarios, "robust", guard=True)
    assert res.metrics["success"].sum() >= 22
    assert (res.metrics["over_limit_steps"] == 0).all()


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_paper_scenario_peak_and_steps(seed):
    """The paper scenario's row: a peak of at most 120 mN (|F_d| is 91 mN) and both done within
    170 steps."""
    from comanip.episode import run_episode
    r = run_episode("paper", "robust", seed=seed)
    assert r.metrics["success"] == 1.0
    assert r.metrics["peak_force_mN"] <= 120.0
    assert r.metrics["done_step"] <= 170


def test_paper_scenario_path_is_nearly_straight():
    from comanip.episode import run_episode
    r = run_episode("paper", "robust")
    x = r.log["x_b"]
    path = np.linalg.norm(np.diff(x, axis=0), axis=1).sum()
    assert r.metrics["success"] == 1.0
    assert path <= 1.1 * np.linalg.norm(x[-1] - x[0])
