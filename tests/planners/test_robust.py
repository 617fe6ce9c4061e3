"""The robust variant: the wire-model Kalman filter and the planners' method="robust"."""

import numpy as np
import pytest

from comanip.episode import run_episode
from comanip.planners import FollowerPlanner, LeaderPlanner
from comanip.planners.robust import WireKalmanFilter, measurement_covariance
from comanip.scenarios import load_scenario
from comanip.wire import tension, unit, wire_vector

pytestmark = pytest.mark.plain_python   # also run as plain Python (NUMBA_DISABLE_JIT=1)

K, L0 = 69.3, 3200.0
F0 = np.array([55.1, 42.8, 37.4])


def test_measurement_covariance_is_anisotropic():
    R = measurement_covariance(F0, 2.0, K, L0)
    u = unit(F0)
    assert u @ R @ u == pytest.approx((2.0 / K) ** 2)
    w = np.cross(u, [0, 0, 1.0])
    w /= np.linalg.norm(w)
    assert np.sqrt(w @ R @ w) == pytest.approx(2.0 * (1 / K + L0 / np.linalg.norm(F0)))


def test_filter_tracks_a_leader_moving_with_the_follower():
    rng = np.random.default_rng(0)
    kf = WireKalmanFilter(K, L0, 2.0, 0.2, 0.05, 3.0, 2.0)
    d = wire_vector(F0, K, L0)
    v = np.array([3.0, 4.0, 1.0])
    for _ in range(80):
        f = tension(d, K, L0) + 2.0 * rng.standard_normal(3)
        kf.predict(v)                   # the follower moved as the leader did: d constant
        kf.update(f)
    err = kf.velocity_um - v
    u = unit(d)
    assert abs(err @ u) < 0.2                     # along the wire: the length is measured to 0.03 um
    assert np.linalg.norm(err - (err @ u) * u) < 3.0   # across: directions are seen through 81 um noise
    assert abs(np.linalg.norm(kf.force_mN) - np.linalg.norm(F0)) < 8.0   # 0.1 um of length
    assert 0 <= kf.confidence <= 1


def test_paper_method_unchanged_and_robust_differs():
    s = load_scenario("paper").with_overrides(**{"sensor.noise_mN": 0.5})
    a = run_episode(s, "proposed", max_steps=60)
    f = FollowerPlanner([70, 50, 30], K, L0, 500, 10, method="paper")
    assert not f.model[0]["robust"]
    b = run_episode(s, "robust", max_steps=60)
    assert not np.allclose(a.log["step_b"], b.log["step_b"])


def test_robust_leader_ramps_its_first_steps():
    paper = LeaderPlanner([400, 500, 100], K, 500, 5, method="paper")
    robust = LeaderPlanner([400, 500, 100], K, 500, 5, method="robust", ramp_steps=4)
    x = np.zeros(3)
    lp = [np.linalg.norm(paper.step(-F0, x)) for _ in range(1)]
    lr = [np.linalg.norm(robust.step(-F0, x)) for _ in range(1)]
    assert lr[0] <= 5 * 1 / 5 + 1e-9 < lp[0]


def test_robust_episode_low_noise_succeeds():
    r = run_episode("paper", "robust")
    assert r.metrics["success"] == 1.0 and r.metrics["over_limit_steps"] == 0
