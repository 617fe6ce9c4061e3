"""Arms on the simulated bench (comanip.bench.arm through the engine) and behind the Stage protocol
(comanip.hardware.arm_stage)."""

from __future__ import annotations

import numpy as np
import pytest

from comanip.arms import load_arm
from comanip.bench.arm import ArmBench
from comanip.config import ConfigError
from comanip.episode import run_episode, simulate
from comanip.hardware.arm_stage import ArmStage, ArmStopped, SimulatedJoints
from comanip.hardware.stage import Stage, StageError
from comanip.scenarios import load_scenario

ARM_SCENARIOS = ("paper-arms", "cable-ur5e")


def _joints(log, tag):
    n = sum(1 for k in log if k.startswith(f"q_{tag}_"))
    return np.stack([log[f"q_{tag}_{j + 1}"] for j in range(n)], axis=1)


@pytest.mark.parametrize("name", ARM_SCENARIOS)
def test_tool_position_is_forward_kinematics_of_the_joints(name):
    ep = simulate(name, "robust", max_steps=60)
    log = ep.log()
    for tag, i, column in (("a", 0, "x_a"), ("b", 1, "x_b")):
        if not ep.arms[0][i]["active"]:
            assert f"q_{tag}_1" not in log
            continue
        arm, q = ArmBench(ep.arms, i), _joints(log, tag)
        fk = np.array([arm.tool_position_um(row) for row in q])
        np.testing.assert_allclose(fk, log[column], rtol=0, atol=1e-6)
        lim = np.stack([ep.arms[0][i]["lower"][: arm.n], ep.arms[0][i]["upper"][: arm.n]], 1)
        assert np.all((q >= lim[:, 0]) & (q <= lim[:, 1]))


def test_wrist_reading_is_rotated_back_into_the_bench_axes():
    # without sensor or encoder noise the reading, taken in the tool's axes and rotated back, is the force
    s = load_scenario("cable-ur5e").with_overrides(**{"sensor.noise_mN": 0.0, "sensor.quantum_mN": 0.0,
                                                     "leader.arm.encoder_noise_rad": 0.0,
                                                     "follower.arm.encoder_noise_rad": 0.0})
    res = run_episode(s, "robust", max_steps=40)
    np.testing.assert_allclose(res.log["force_b_meas"], res.log["force_b"], rtol=0, atol=1e-6)
    np.testing.assert_allclose(res.log["force_a_meas"], -res.log["force_b"], rtol=0, atol=1e-6)
    # the tool turns while it carries (its orientation is held in the base frame, the base is
    # turned): the sensor's own axes are not the bench's
    rot = ArmBench(simulate(s, "robust", max_steps=1, run=False).arms, 1)
    assert not np.allclose(rot.model[0]["base_rot"], np.eye(3))


def test_encoder_noise_is_seeded_and_reaches_the_read_back():
    a = run_episode("cable-ur5e", "robust", max_steps=30)
    b = run_episode("cable-ur5e", "robust", max_steps=30)
    np.testing.assert_array_equal(a.log["force_b_meas"], b.log["force_b_meas"])
    c = run_episode("cable-ur5e", "robust", max_steps=30, seed=1)
    assert not np.array_equal(a.log["force_b_meas"], c.log["force_b_meas"])


def test_a_follower_stretched_straight_stops_with_a_reason():
    s = load_scenario("cable-ur5e-reach")
    res = run_episode(s, "robust")                     # its [scale] scales the parameters
    assert res.metrics["arm_stopped"] == 1.0
    reason = res.extras["arm_reason"]
    assert reason.startswith("follower arm stopped: singularity") and "\n" not in reason
    assert res.metrics["peak_force_mN"] < s.max_force_mN
    for column in ("force_b", "x_b", "step_b"):
        assert np.isfinite(res.log[column]).all()
    q = _joints(res.log, "b")
    assert np.abs(np.diff(q, axis=0)).max() <= np.pi * s.follower.arm.period_s + 1e-12   # the joints' speed
    assert res.metrics["min_manipulability"] >= s.follower.arm.manipulability_floor - 1e-12


def test_a_start_out_of_reach_is_one_line():
    with pytest.raises(ConfigError, match=r"follower.arm: the start .* out of the ur5e's reach") as err:
        simulate(load_scenario("cable-ur5e").with_overrides(**{"follower.arm.base_um": [5e6, 0.0, 0.0]}),
                 "robust", run=False)
    assert "\n" not in str(err.value)


# --------------------------------------------------------------------------- ArmStage


def _arm_stage(**kw):
    s = load_scenario("paper-arms")
    return ArmStage(s.follower.arm, start_um=[-2227.1, -1731.2, -1512.7], origin_um=s.follower.frame_offset_um,
                    rng=np.random.default_rng(1), **kw)


def test_arm_stage_is_a_stage_and_moves_as_the_bench_arm():
    st = _arm_stage()
    assert isinstance(st, Stage)
    start = st.get_position()
    np.testing.assert_allclose(start, [0, 0, 0], atol=0.05)        # encoder noise: about 0.02 um
    st.move_by([5.0, 5.0, 1.0])
    np.testing.assert_allclose(st.get_position() - start, [5.0, 5.0, 1.0], atol=0.1)
    assert st.last_fraction == 1.0 and st.last_reason == ""


def test_arm_stage_stops_at_a_singularity():
    spec = load_scenario("cable-ur5e-reach").follower.arm
    arm = load_arm("ur5e")
    st = ArmStage(spec, joints=SimulatedJoints(arm.home))          # manipulability 0.056: above the floor
    shoulder = np.array([0.0, 0.0, 0.1625])
    with pytest.raises(ArmStopped, match="singularity") as err:
        for _ in range(500):
            p = arm.fk(st.joints.true_joints)[:3, 3]
            away = (p - shoulder) / np.linalg.norm(p - shoulder)
            st.move_by(st.model[0]["base_rot"] @ away * 10_000.0)          # 10 mm a move, straight out
    assert isinstance(err.value, StageError) and "\n" not in str(err.value)
    assert st.move_count > 10                                         # it moved before it stopped
    assert arm.manipulability(st.joints.true_joints) >= spec.manipulability_floor - 1e-12


def test_arm_stage_over_the_line_protocol():
    from comanip.hardware.stage import LineStageDriver, StageServer
    st = _arm_stage()
    with StageServer(st) as server:
        driver = LineStageDriver(server.url, timeout_s=2.0)
        try:
            before = driver.get_position()
            driver.move_by([2.0, -3.0, 0.5])
            np.testing.assert_allclose(driver.get_position() - before, [2.0, -3.0, 0.5], atol=0.1)
        finally:
            driver.close()
