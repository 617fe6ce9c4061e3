"""comanip.arms: forward kinematics, the Jacobian and the differential IK step of the bundled arms."""

from __future__ import annotations

import numpy as np
import pytest

from comanip.arms import ArmInputError, arm_names, load_arm

MODELS = ("ur5e", "panda")
N_CONFIGS = 1000


def _random_joints(arm, rng, n):
    lim = arm.joint_limits
    return rng.uniform(lim[:, 0], lim[:, 1], size=(n, arm.n_joints))


def _log_rotation(r):
    """The rotation vector of a rotation matrix near the identity (rad)."""
    angle = np.arccos(np.clip((np.trace(r) - 1) / 2, -1, 1))
    v = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    return v / 2 if angle < 1e-12 else v * angle / (2 * np.sin(angle))


def test_bundled_models():
    assert arm_names() == ["panda", "ur5e"]
    assert load_arm("ur5e").joint_limits.shape == (6, 2)
    assert load_arm("panda").joint_limits.shape == (7, 2)


def test_published_poses_at_zero():
    # UR5e, standard DH at q = 0: x = a2 + a3, y = -(d4 + d6), z = d1 - d5 (m).
    p = load_arm("ur5e").fk(np.zeros(6))
    np.testing.assert_allclose(p[:3, 3], [-0.425 - 0.3922, -(0.1333 + 0.0996), 0.1625 - 0.0997], atol=1e-12)
    # Panda at q = 0: the flange at [0.088, 0, 0.333 + 0.316 + 0.384 - 0.107] m, pointing down.
    p = load_arm("panda").fk(np.zeros(7))
    np.testing.assert_allclose(p[:3, 3], [0.088, 0.0, 0.926], atol=1e-12)
    np.testing.assert_allclose(p[:3, 2], [0.0, 0.0, -1.0], atol=1e-12)


@pytest.mark.parametrize("name", MODELS)
def test_jacobian_matches_central_differences(name):
    arm = load_arm(name)
    rng = np.random.default_rng(12)
    h = 1e-6
    worst = 0.0
    for q in _random_joints(arm, rng, N_CONFIGS):
        jac = arm.jacobian(q)
        fd = np.empty_like(jac)
        for i in range(arm.n_joints):
            e = np.zeros(arm.n_joints)
            e[i] = h
            plus, minus = arm.fk(q + e), arm.fk(q - e)
            fd[:3, i] = (plus[:3, 3] - minus[:3, 3]) / (2 * h)
            fd[3:, i] = _log_rotation(plus[:3, :3] @ minus[:3, :3].T) / (2 * h)
        worst = max(worst, float(np.abs(jac - fd).max()))
    assert worst < 1e-6, worst


@pytest.mark.parametrize("name", MODELS)
def test_pose_is_a_rigid_transform(name):
    arm = load_arm(name)
    for q in _random_joints(arm, np.random.default_rng(3), 50):
        p = arm.fk(q)
        np.testing.assert_allclose(p[:3, :3] @ p[:3, :3].T, np.eye(3), atol=1e-12)
        assert np.linalg.det(p[:3, :3]) == pytest.approx(1.0, abs=1e-12)
        np.testing.assert_array_equal(p[3], [0, 0, 0, 1])


def _rtb_model(name):
    rtb = pytest.importorskip("roboticstoolbox", reason="roboticstoolbox-python is not installed "
                              "(the test extra 'rtb': pip install -e '.[rtb]')")
    from spatialmath import SE3
    if name == "panda":
        robot = rtb.models.DH.Panda()           # Franka's modified DH with the flange in d7
        robot.tool = SE3()                      # the flange, without the hand
        return robot
    # roboticstoolbox ships no UR5e: its DHRobot built from Universal Robots' UR5e table
    import math
    a = [0.0, -0.425, -0.3922, 0.0, 0.0, 0.0]
    d = [0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996]
    alpha = [math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0]
    return rtb.DHRobot([rtb.RevoluteDH(a=a[i], d=d[i], alpha=alpha[i]) for i in range(6)], name="UR5e")


@pytest.mark.parametrize("name", MODELS)
def test_matches_robotics_toolbox(name):
    robot = _rtb_model(name)
    arm = load_arm(name)
    worst_pose = worst_jac = 0.0
    for q in _random_joints(arm, np.random.default_rng(5), N_CONFIGS):
        worst_pose = max(worst_pose, float(np.abs(arm.fk(q) - robot.fkine(q).A).max()))
        worst_jac = max(worst_jac, float(np.abs(arm.jacobian(q) - robot.jacob0(q)).max()))
    assert worst_pose < 1e-9 and worst_jac < 1e-9, (worst_pose, worst_jac)


@pytest.mark.parametrize("name", MODELS)
def test_ik_step_moves_the_tool_and_holds_its_orientation(name):
    arm = load_arm(name)
    q = arm.home
    start = arm.fk(q)
    dx = np.array([0.002, -0.001, 0.0015])
    step = arm.ik_step(q, dx)
    assert step.fraction == 1.0 and step.reason == ""
    end = arm.fk(q + step.dq)
    np.testing.assert_allclose(end[:3, 3] - start[:3, 3], dx, atol=2e-5)       # second order in |dx|
    assert np.abs(_log_rotation(end[:3, :3] @ start[:3, :3].T)).max() < 2e-5
    # many steps: the orientation error is corrected each step and does not accumulate
    x = q.copy()
    for _ in range(200):
        x = x + arm.ik_step(x, dx / 4, hold=start[:3, :3]).dq
    end = arm.fk(x)
    np.testing.assert_allclose(end[:3, 3] - start[:3, 3], 50 * dx, atol=5e-4)
    assert np.abs(_log_rotation(end[:3, :3] @ start[:3, :3].T)).max() < 1e-6


def test_ik_step_keeps_joint_speed():
    arm = load_arm("ur5e", period_s=0.01)
    step = arm.ik_step(arm.home, [0.05, 0.0, 0.0])             # 5 m/s: far beyond 180 deg/s
    assert step.reason == "joint_speed" and 0 < step.fraction < 1
    assert np.abs(step.dq).max() <= np.pi * 0.01 + 1e-12


def test_ik_step_stops_at_a_joint_limit():
    arm = load_arm("panda", margin_rad=0.02)
    q = arm.home.copy()
    q[3] = arm.joint_limits[3, 1] - 0.02               # joint 4 at its upper limit, less the margin
    # the step that bends joint 4 further up: along the Jacobian's column
    dx = arm.jacobian(q)[:3, 3] * 1e-3
    step = arm.ik_step(q, dx)
    assert step.reason == "joint_limit"
    assert np.all(q + step.dq <= arm.joint_limits[:, 1] - 0.02 + 1e-12)


def test_ik_step_keeps_the_manipulability_floor():
    arm = load_arm("ur5e", floor=0.01, threshold=0.02, damping=0.05)
    q = np.array([0.0, -1.2, 0.4, -1.57, -1.57, 0.0])
    # stretch the arm: move the tool away from the shoulder until the elbow is straight
    for _ in range(400):
        shoulder = np.array([0.0, 0.0, 0.1625])
        p = arm.fk(q)[:3, 3]
        away = (p - shoulder) / np.linalg.norm(p - shoulder)
        step = arm.ik_step(q, 0.01 * away)
        assert np.isfinite(step.dq).all()
        q = q + step.dq
        assert arm.manipulability(q) >= min(0.01, step.manipulability) - 1e-12
        if step.fraction == 0.0:
            break
    assert step.reason == "singularity" and step.fraction == 0.0
    # a step back towards the shoulder is taken
    back = arm.ik_step(q, -0.01 * away)
    assert back.fraction > 0


@pytest.mark.parametrize("bad, message", [
    (np.zeros(5), "expected 6 joint angles"), ([0, 0, 0, 0, 0, np.nan], "must be finite"), ("abc", "expected 6"),
])
def test_bad_joints_are_one_line(bad, message):
    with pytest.raises(ArmInputError, match=message) as err:
        load_arm("ur5e").fk(bad)
    assert "\n" not in str(err.value)


def test_unknown_model_and_bad_settings():
    with pytest.raises(ArmInputError, match="unknown arm model 'kuka'"):
        load_arm("kuka")
    with pytest.raises(ArmInputError, match="period_s"):
        load_arm("ur5e", period_s=0.0)
    with pytest.raises(ArmInputError, match="dx"):
        load_arm("ur5e").ik_step(np.zeros(6), [0.0, np.inf, 0.0])
