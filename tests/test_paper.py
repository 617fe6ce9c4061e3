"""The paper's experiment end to end: what Fig. 7 shows, and the comparison of Fig. 9."""

import numpy as np
import pytest

from comanip.episode import run_episode
from comanip.scenarios import load_scenario


@pytest.fixture(scope="module")
def runs():
    scenario = load_scenario("paper")
    return (run_episode(scenario, "proposed", seed=0), run_episode(scenario, "comparative", seed=0))


def test_proposed_succeeds(runs):
    m = runs[0].metrics
    assert m["success"] == 1.0
    assert m["final_position_error_um"] < 1.0 and m["final_force_error_mN"] < 10.0
    assert m["done_step"] < 1000 and m["peak_force_mN"] <= 291.0


def test_confidence_low_early_then_one(runs):
    c = runs[0].log["confidence"]
    slack = np.flatnonzero(runs[0].log["slack"])[0]
    assert np.count_nonzero(c[:20] < 1.0) >= 10 and c[:20].min() < 0.8   # relatively low at first
    assert np.mean(c[30:slack] == 1.0) >= 0.9                            # then one


def test_leader_increments_grow_to_x_am(runs):
    steps = np.linalg.norm(runs[0].log["step_a"], axis=1)
    assert steps[0] == pytest.approx(2.5, abs=0.01)        # half the eq. 22 bound
    first_full = int(np.argmax(steps >= 5.0 - 1e-9))
    assert 0 < first_full < 40 and steps.max() <= 5.0 + 1e-9


def test_direction_compensation_lasts_tens_of_steps(runs):
    theta = runs[0].log["theta"]
    assert theta[0] > 0.15                                 # 9.2 deg at the start
    aligned = int(np.argmax(theta < 0.01))
    assert 20 <= aligned <= 150


def test_leader_overshoots_a_little_and_returns(runs):
    L, s = runs[0].log, runs[0].scenario
    goal, start = np.asarray(s.leader.goal_um), np.asarray(s.leader.start_um)
    along = (L["x_a"] - goal) @ ((goal - start) / np.linalg.norm(goal - start))
    assert 0 < along.max() < 5.0                           # passed the goal, by less than a step
    assert np.linalg.norm(L["x_a"][-1] - goal) < 1.0


def test_follower_recovers_from_slack(runs):
    r = runs[0]
    slack = r.log["slack"].astype(bool)
    assert r.metrics["slack_events"] >= 1
    first = int(np.flatnonzero(slack)[0])
    assert set(r.log["follower_mode"][slack]) == {"slack"}   # it knew, and stepped back
    assert not slack[first + 30:].any()                      # taut again within 30 steps, for good
    assert r.metrics["final_force_error_mN"] < 10.0


def test_comparative_has_larger_forces(runs):
    p, c = runs[0].metrics, runs[1].metrics
    assert c["peak_force_mN"] > p["peak_force_mN"]
    assert c["rms_force_error_mN"] > p["rms_force_error_mN"]
    assert c["slack_events"] == 0                           # no prejudgement, no slack


def test_seed_runs_are_each_seeds_run_episode(tmp_path):
    """`comanip paper --seeds N` runs its seeds in batches: the metrics of one run_episode each, and a
    refused episode raises the error the episodes one by one would have raised first."""
    from comanip.commands.paper import seed_metrics, seed_table
    from comanip.planners import PlannerInputError

    def same(a, b):          # bit for bit, NaN (never done) included
        return list(a) == list(b) and all(x == y or (np.isnan(x) and np.isnan(y))
                                          for x, y in zip(a.values(), b.values()))

    scenario = load_scenario("paper").with_overrides(max_steps=300)
    got = seed_metrics(scenario, None, 3, threads=1)
    for seed, (p, c) in enumerate(got):
        assert same(p, run_episode(scenario, "proposed", seed=seed).metrics)
        assert same(c, run_episode(scenario, "comparative", seed=seed).metrics)
    for (p, c), (p2, c2) in zip(got, seed_metrics(scenario, None, 3, threads=2)):
        assert same(p, p2) and same(c, c2)
    table, _ = seed_table(scenario, None, 3, tmp_path / "seeds.csv")
    assert len(table.splitlines()) == 4 and table.splitlines()[1].split()[0] == "0"
    import csv
    rows = list(csv.DictReader((tmp_path / "seeds.csv").open()))
    assert [(r["seed"], r["method"]) for r in rows[:2]] == [("0", "proposed"), ("0", "comparative")] and len(rows) == 6
    assert float(rows[5]["peak_force_mN"]) == got[2][1]["peak_force_mN"]
    faulty = scenario.with_overrides(**{"faults.dropout_start": 20, "faults.dropout_steps": 3})
    with pytest.raises(PlannerInputError) as one_by_one:
        run_episode(faulty, "proposed", seed=0)
    with pytest.raises(PlannerInputError) as batched:
        seed_metrics(faulty, None, 2)
    assert str(batched.value) == str(one_by_one.value)
