"""Guarded episodes with a stray tare of a sensor, and with a wire stiffer or softer than the arms are told."""

import numpy as np
import pytest

from comanip.episode import run_episode
from comanip.scenarios import ConfigError, load_scenario


@pytest.mark.parametrize("method", ["proposed", "robust"])
@pytest.mark.parametrize("arm, step, factor", [("follower", 2, 1.3), ("leader", 2, 1.3), ("both", 2, 1.3),
                                               ("follower", 30, 1.3), ("both", 150, 1.0), ("leader", 150, 1.0)])
def test_a_stray_tare_never_carries_the_true_force_past_the_limit(method, arm, step, factor):
    """``factor``: the bench's wire against the stiffness the arms are told (69.3 mN/um)."""
    s = load_scenario("paper").with_overrides(**{"faults.tare_step": step, "faults.tare_arm": arm,
                                                 "wire.stiffness": factor * 69.3, "belief.stiffness": 69.3})
    r = run_episode(s, method, guard={"tare_watch": True})
    arms = ("leader", "follower") if arm == "both" else (arm,)
    assert all((step, f"{a}_tared") in r.extras["fault_events"] for a in arms)
    assert r.metrics["peak_force_mN"] < s.max_force_mN
    assert np.isfinite(r.log["step_a"]).all() and np.isfinite(r.log["step_b"]).all()


@pytest.mark.parametrize("factor", [0.7, 1.5])
def test_a_wire_off_the_belief_stays_within_the_limit(factor):
    s = load_scenario("paper").with_overrides(**{"wire.stiffness": factor * 69.3, "belief.stiffness": 69.3})
    for method in ("proposed", "comparative", "robust"):
        r = run_episode(s, method, guard=True)
        assert r.metrics["peak_force_mN"] < s.max_force_mN, method


def test_the_planners_are_told_the_belief_and_the_bench_keeps_the_wire():
    from comanip.episode import make_follower, make_guard, make_leader
    s = load_scenario("paper").with_overrides(**{"belief.stiffness": 50.0, "belief.natural_length": 3232.0})
    assert make_leader(s).stiffness == 50.0
    assert (make_follower(s).stiffness, make_follower(s).natural_length) == (50.0, 3232.0)
    assert make_guard("follower", s).stiffness == 50.0
    assert s.wire.stiffness == 69.3
    assert load_scenario("paper").believed_stiffness == 69.3           # no belief: the wire's own
    with pytest.raises(ConfigError, match="belief.stiffness"):
        load_scenario("paper").with_overrides(**{"belief.stiffness": -1.0})


def test_run_takes_the_guard_and_the_belief_on_the_command_line(capsys):
    from comanip.cli import main
    code = main(["run", "--scenario", "paper", "--guard", "--set", "belief.stiffness=55.0",
                 "--set", "wire.stiffness=69.3"])
    out = capsys.readouterr().out
    assert code in (0, 1) and "peak force (mN)" in out            # 0 or 1: the episode's own outcome
    assert main(["run", "--scenario", "paper", "--set", "belief.stiffness=nan"]) == 2


def test_make_guard_tells_the_guard_the_partners_step_and_the_sensors_systematic_error():
    """The other arm's max_step_um plus its stage's rounding (sqrt(3)/2 of 0.5 um); the bias's
    norm at 3 sigma and, for a sensor whose noise is below half a count, its rounding."""
    from comanip.bench.sensor import rounding_bias
    from comanip.episode import make_guard
    from comanip.hardware.agent import make_guard as agent_guard
    s = load_scenario("paper").with_overrides(**{"stage.resolution_um": 0.5, "sensor.bias_mN": [3.0, 4.0, 0.0],
                                                 "sensor.noise_mN": 1.0, "sensor.quantum_mN": 7.8125})
    assert make_guard("leader", s).partner_max_step_um == pytest.approx(10.0 + 0.25 * np.sqrt(3.0))
    assert make_guard("follower", s).partner_max_step_um == pytest.approx(5.0 + 0.25 * np.sqrt(3.0))
    assert agent_guard("follower", s).partner_max_step_um == pytest.approx(5.0 + 0.25 * np.sqrt(3.0))
    assert make_guard("leader", s).systematic_noise_mN == pytest.approx(5.0 / (3.0 * np.sqrt(3.0)) + 7.8125 / np.sqrt(12.0))
    assert rounding_bias(14.14, 7.8125) == 0.0 and rounding_bias(1.0, 0.0) == 0.0      # dithered, or no counts
    assert make_guard("leader", s, {"partner_max_step_um": None}).partner_max_step_um is None
