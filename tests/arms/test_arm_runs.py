"""Arm runs in the evaluation (evaluate --scenario) and in the figures."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from comanip.arms.figures import arms_figure, joints_figure  # noqa: E402
from comanip.episode import run_episode  # noqa: E402
from comanip.evaluate import random_scenario, run_one, scenario_levels  # noqa: E402


def test_draws_around_a_scenario_keep_its_arms_and_scale():
    s, kind = random_scenario(0, 3, 60.0, 50.0, "none", around="cable-ur5e")
    again, _ = random_scenario(0, 3, 60.0, 50.0, "none", around="cable-ur5e")
    assert s == again and kind == "none"
    assert s.follower.arm.model == "ur5e" and s.leader.arm.model == "ur5e" and s.force_scale == 40.0
    assert 0.3 * 255e3 * 0.99 <= np.linalg.norm(s.leader.goal_um) <= 1.2 * 255e3 * 1.01
    assert np.linalg.norm(s.follower.desired_force_mN) < s.max_force_mN
    assert scenario_levels("cable-ur5e") == (60.0, 50.0)


def test_an_evaluation_episode_around_cable_ur5e_succeeds():
    rec = run_one({"index": 0, "method": "robust", "noise": 60.0, "seed": 0, "guard": True, "params": None,
                   "faults": "none", "quantum": 50.0, "scenario": "cable-ur5e"})
    assert rec["error"] == "" and rec["success"] == 1.0 and rec["over_limit_steps"] == 0


def test_arm_figures(tmp_path):
    res = run_episode("cable-ur5e", "robust", max_steps=80)
    joints_figure(res, tmp_path / "joints.png")
    arms_figure(res, tmp_path / "arms.png", instants=3)
    res.plot(tmp_path / "fig7.png")
    for name in ("joints.png", "arms.png", "fig7.png"):
        assert (tmp_path / name).stat().st_size > 10_000
    with pytest.raises(ValueError, match="has no arms"):
        joints_figure(run_episode("paper", "robust", max_steps=5))
