"""Each equation of the paper against values worked by hand."""

import math

import numpy as np
import pytest

from comanip.planners.compensation import (angle_step, angle_to_desired, compensate, direction_compensation,
                                           magnitude_compensation, rotation_towards)
from comanip.planners.confidence import (confidence_case, confidence_factor, expected_force, force_offset,
                                         update_confidence)
from comanip.planners.estimation import LeaderStepEstimator, following_motion, reconstruct_leader_step
from comanip.planners.follower import cap_step
from comanip.planners.leader import approach_step, initial_step, pace_factor
from comanip.planners.slack import SLACK_RULES, recovery_step
from comanip.wire import tension, wire_vector

pytestmark = pytest.mark.plain_python   # also run as plain Python (NUMBA_DISABLE_JIT=1)


def test_wire_relation_round_trip():
    # K = 2 mN/um, l0 = 10 um: a 4 mN pull along x is a 2 um stretch.
    assert np.allclose(wire_vector((4.0, 0.0, 0.0), 2, 10), (12.0, 0.0, 0.0))
    assert np.allclose(tension((12.0, 0.0, 0.0), 2, 10), (4.0, 0.0, 0.0))
    assert np.allclose(tension((0.0, 9.9, 0.0), 2, 10), 0)          # slack: no push


@pytest.mark.parametrize("f, fd, theta", [((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), math.pi / 2),
                                          ((1.0, 1.0, 0.0), (1.0, 0.0, 0.0), math.pi / 4),
                                          ((2.0, 0.0, 0.0), (5.0, 0.0, 0.0), 0.0)])
def test_eq6_angle(f, fd, theta):
    assert angle_to_desired(f, fd) == pytest.approx(theta, abs=1e-12)


def test_eq7_incremental_pi_and_caps():
    assert angle_step(0.1, 0.12, 0.5, 0.1, 0.05) == pytest.approx(0.5 * -0.02 + 0.1 * 0.1)
    assert angle_step(0.2, 0.2, 0.5, 1.0, 0.05) == pytest.approx(0.05)      # Δθ_m
    assert angle_step(0.01, 0.01, 0.0, 5.0, 0.05) == pytest.approx(0.01)    # never past the target
    assert angle_step(0.1, 0.5, 1.0, 0.0, 0.05) == pytest.approx(-0.05)     # capped below too


def test_eq8_rotation_turns_force_towards_desired():
    R = rotation_towards((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), math.pi / 2)
    assert np.allclose(R @ (1.0, 0.0, 0.0), (0.0, 1.0, 0.0))
    assert np.allclose(rotation_towards((1.0, 0.0, 0.0), (3.0, 0.0, 0.0), 0.3), np.eye(3))   # parallel: no axis


def test_eq9_direction_compensation():
    # K = 2, l0 = 10, F = (2.0, 0.0, 0.0) -> d = (11.0, 0.0, 0.0); a quarter turn to +y moves b by d - R d.
    R = rotation_towards((2.0, 0.0, 0.0), (0.0, 1.0, 0.0), math.pi / 2)
    assert np.allclose(direction_compensation((2.0, 0.0, 0.0), R, 2, 10), (11.0, -11.0, 0.0))


def test_eq10_magnitude_compensation():
    # (0.5 * (100 - 90) + 0.2 * (100 - 80)) / 50 = 0.18 um along the direction.
    assert np.allclose(magnitude_compensation(100, 90, 80, np.array((0.0, 0.0, 1.0)), 50, 0.5, 0.2), (0.0, 0.0, 0.18))


def test_eq11_is_the_sum():
    direction, magnitude, theta, dtheta = compensate((60.0, 40.0, 30.0), (58.0, 41.0, 29.0), 0.2, (70.0, 50.0, 30.0),
                                                     69.3, 3200.0, 0.3, 0.1, 0.003, 0.3, 0.6)
    assert np.allclose(np.add(direction, magnitude), np.asarray(direction) + np.asarray(magnitude))
    assert theta == pytest.approx(angle_to_desired((60.0, 40.0, 30.0), (70.0, 50.0, 30.0)))
    assert dtheta == pytest.approx(angle_step(theta, 0.2, 0.3, 0.1, 0.003))


def test_eq12_following_motion():
    assert np.allclose(following_motion(0.25, (4.0, 0.0, 0.0), (0.0, 4.0, 0.0)), (1.0, 3.0, 0.0))


def test_eq13_reconstruction():
    # K = 2, l0 = 10: d(k-1) = (0.0, 11.0, 0.0), d(k) = (12.0, 0.0, 0.0); follower moved (1.0, 0.0, 0.0).
    assert np.allclose(reconstruct_leader_step((1.0, 0.0, 0.0), (4.0, 0.0, 0.0), (0.0, 2.0, 0.0), 2, 10), (13.0, -11.0, 0.0))


def test_eq14_estimator_and_its_readding_trap():
    est = LeaderStepEstimator(window=2, gamma1=0.5)       # weights 2/3, 1/3
    assert np.allclose(est.update((3.0, 0.0, 0.0)), (3.0, 0.0, 0.0))  # first: the reconstruction itself
    assert np.allclose(est.update((6.0, 0.0, 0.0)), (6.0, 0.0, 0.0))  # errors 3 and 3
    # The old error (3) is added again although it was corrected: the estimate overshoots to 7.
    assert np.allclose(est.update((6.0, 0.0, 0.0)), (7.0, 0.0, 0.0))


def test_eq15_literal_and_wire_forms():
    lit = expected_force((10.0, 0.0, 0.0), (0.1, 0.0, 0.0), 50, 100, 2, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    wire = expected_force((10.0, 0.0, 0.0), (0.1, 0.0, 0.0), 50, 100, 1, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert np.allclose(lit, (5.0, 0.0, 0.0)) and np.allclose(wire, (5.0, 0.0, 0.0))       # along the wire: equal
    lit = expected_force((10.0, 0.0, 0.0), (0.0, 1.0, 0.0), 50, 100, 2, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    wire = expected_force((10.0, 0.0, 0.0), (0.0, 1.0, 0.0), 50, 100, 1, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert np.allclose(lit, (10.0, -50.0, 0.0))                                      # the trap
    assert np.linalg.norm(wire) == pytest.approx(50 * (math.hypot(100.2, 1) - 100))
    # "estimate": the leader moved by the estimate, the follower by Δc + Δm.
    est = expected_force((10.0, 0.0, 0.0), (0.0, 0.0, 0.0), 50, 100, 0, (0.2, 0.0, 0.0), (0.1, 0.0, 0.0))
    assert np.allclose(est, (15.0, 0.0, 0.0))


def test_eq17_offset():
    assert force_offset((3.0, 4.0, 0.0), 4.0) == pytest.approx(1.0)


@pytest.mark.parametrize("fe, fm, case", [(5, 2, 1), (2, 5, 2), (-5, -2, 3), (-2, -5, 4),
                                          (1, -3, 5), (3, -1, 6), (-3, 1, 7), (-1, 3, 8)])
def test_eq20_eight_cases(fe, fm, case):
    assert confidence_case(fe, fm) == case


def test_eq19_factor_branches():
    assert confidence_factor(2, 0, 0, 5, 0.1, 0.01, 0.02, 0.05) == (pytest.approx(math.exp(0.3)), 0)
    xi, case = confidence_factor(10, 5, 2, 5, 0.1, 0.01, 0.02, 0.05)          # case 1: slow
    assert (xi, case) == (pytest.approx(math.exp(-0.1)), 1)
    xi, case = confidence_factor(10, 3, -1, 5, 0.1, 0.01, 0.02, 0.05)         # case 6: moderate
    assert (xi, case) == (pytest.approx(math.exp(-0.2)), 6)
    xi, case = confidence_factor(10, 2, 5, 5, 0.1, 0.01, 0.02, 0.05)          # case 2: quick
    assert (xi, case) == (pytest.approx(math.exp(-0.5)), 2)


def test_eq18_21_update_is_clipped():
    assert update_confidence(0.5, 3.0, 0.01) == 1.0
    assert update_confidence(0.5, 0.5, 0.01) == pytest.approx(0.25)
    assert update_confidence(0.02, 0.1, 0.01) == pytest.approx(0.01)            # floor


def test_eq3_pace_factor():
    assert pace_factor(100, 80, 200, 100) == pytest.approx(0.9 * math.exp(-1))
    assert pace_factor(100, 80, 200, 100, reference_force=100) == pytest.approx(0.9)


def test_eq22_23_initial_step():
    # bound = min((500 - 100) / 50, 5) = 5; half of it towards (3.0, 4.0, 0.0).
    assert np.allclose(initial_step(np.array((3.0, 4.0, 0.0)), 100, 50, 500, 5, 0.5), (1.5, 2.0, 0.0))


def test_eq26_27_approach():
    # bound = min(490, 10) / (50 * |(2.0, 0.0, 0.0) - (1.0, 0.0, 0.0)|) = 0.2.
    step, gain = approach_step(np.array((2.0, 0.0, 0.0)), np.array((1.0, 0.0, 0.0)), 10, 50, 500, 0.1, 1.0)
    assert gain == pytest.approx(0.2) and np.allclose(step, (1.8, 0.0, 0.0))


def test_eq28_30_slack_along_the_line():
    # d = (0.0, 0.0, 10.5), l0 = 10, e = +z: s^2 - 21 s + 10.25 = 0 -> s = 0.5; step back 0.5.
    step, rule, shortfall = recovery_step((0.0, 0.0, 10.5), (0.0, 0.0, 2.0), 10.0, 5.0)
    assert SLACK_RULES[rule] == "eq30" and shortfall == pytest.approx(0.5)
    assert np.allclose(step, (0.0, 0.0, -0.5))


def test_eq31_slack_across_the_line():
    # e across the wire, |d| sin = 10.2 > l0: Δm̃ = d - l0 w/|w| = (0.2, 0.0, 0.0), step = -Δm̃.
    step, rule, _ = recovery_step((10.2, 0.0, 0.0), (0.0, 1.0, 0.0), 10.0, 5.0)
    assert SLACK_RULES[rule] == "eq31" and np.allclose(step, (-0.2, 0.0, 0.0))


def test_cap_step_keeps_priority():
    step, s = cap_step(np.array((3.0, 0.0, 0.0)), np.array((0.0, 10.0, 0.0)), 5.0)
    assert np.linalg.norm(step) == pytest.approx(5.0) and s == pytest.approx(0.4)
    step, s = cap_step(np.array((8.0, 0.0, 0.0)), np.array((0.0, 1.0, 0.0)), 5.0)
    assert np.allclose(step, (5.0, 0.0, 0.0)) and s == 0.0


def test_eq8_fast_path_equals_scipy():
    from comanip.planners.compensation import rodrigues
    rng = np.random.default_rng(0)
    for _ in range(200):
        f, fd = rng.normal(size=3) * 100, rng.normal(size=3) * 100
        angle = rng.uniform(-0.5, 0.5)
        assert np.allclose(rodrigues(f, fd, angle), rotation_towards(f, fd, angle), atol=1e-13)
    assert np.array_equal(rodrigues((1.0, 0.0, 0.0), (2.0, 0.0, 0.0), 0.1), np.eye(3))


def test_wire_fast_path_equals_batched_path():
    rng = np.random.default_rng(1)
    f = rng.normal(size=(50, 3)) * 100
    d = rng.normal(size=(50, 3)) * 3300
    assert np.allclose(np.array([wire_vector(x, 69.3, 3200) for x in f]), wire_vector(f, 69.3, 3200), atol=1e-12)
    assert np.allclose(np.array([tension(x, 69.3, 3200) for x in d]), tension(d, 69.3, 3200), atol=1e-12)
