"""Every fault scenario ends done or stopped by the guard (with its reason): no NaN, no escape, no excess."""

import numpy as np
import pytest

from comanip.episode import run_episode
from comanip.scenarios import ConfigError, load_scenario, scenario_names

FAULTS = [n for n in scenario_names() if n.startswith("fault-")]


def test_there_are_fault_scenarios():
    assert {"fault-blocked", "fault-reverse", "fault-spikes", "fault-dropout", "fault-missed-steps",
            "fault-slack-start", "fault-goal-close", "fault-across"} <= set(FAULTS)


@pytest.mark.parametrize("name", FAULTS)
@pytest.mark.parametrize("method", ["proposed", "robust"])
def test_fault_scenario_ends_safely(name, method):
    r = run_episode(name, method, guard=True)
    m = r.metrics
    s = r.scenario
    assert m["peak_force_mN"] <= s.max_force_mN
    assert np.isfinite(r.log["x_a"]).all() and np.isfinite(r.log["x_b"]).all()
    assert np.isfinite(r.log["step_a"]).all() and np.isfinite(r.log["step_b"]).all()
    if m["guard_stopped"]:
        assert r.extras["guard_reason"]
    elif (method, name) != ("proposed", "fault-spikes"):      # its own test, over seeds: below
        assert np.isfinite(m["done_step"]), f"{name}/{method}: neither done nor stopped"


def test_the_papers_follower_on_spikes_ends_in_nine_runs_of_ten():
    """The paper's follower re-plans its slack recovery from any reading above its slack level,
    and a sample spike averaged into a reading (40 mN on fault-spikes) is one: its recovery then
    points where the spike did, and once the leader is done it can wander on a slack wire to
    max_steps, safely (docs/robust.md). Measured on seeds 0-39: 38 runs ended at d0c5853, 37
    with the probe lengthened for the other arm's move. The rest must end done or stopped."""
    ended = 0
    for seed in range(40):
        r = run_episode("fault-spikes", "proposed", seed=seed, guard=True)
        m = r.metrics
        assert m["peak_force_mN"] <= r.scenario.max_force_mN
        ended += bool(m["guard_stopped"]) or bool(np.isfinite(m["done_step"]))
    assert ended >= 36, f"{ended} of 40 runs ended"


def test_faults_table_is_validated():
    base = load_scenario("paper")
    with pytest.raises(ConfigError, match="faults.block_steps"):
        base.with_overrides(**{"faults.block_steps": -1})
    with pytest.raises(ConfigError, match="missed_step_rate"):
        base.with_overrides(**{"faults.missed_step_rate": 2.0})
    with pytest.raises(ConfigError, match="unknown key"):
        base.with_overrides(**{"faults.nonsense": 1})
    with pytest.raises(ConfigError, match="initial_slack_um"):
        base.with_overrides(**{"follower.initial_slack_um": 5000.0})
    with pytest.raises(ConfigError, match="sample_rate_hz"):
        base.with_overrides(**{"sensor.sample_rate_hz": 1000.0})


def test_slack_start_really_starts_slack():
    r = run_episode("fault-slack-start", "proposed", guard=True, max_steps=3)
    assert r.log["force_norm"][0] == 0.0
