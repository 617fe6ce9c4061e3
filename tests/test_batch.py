"""The batched episodes (comanip.batch) against the plain planners (run_episode), step by step.

Every logged signal of whole episodes must agree to 1e-9 (um, mN, rad), the modes
exactly, and the metrics to rounding. A change to a planner that is not mirrored in
comanip/batch.py fails here.
"""

from __future__ import annotations

import math
from collections import Counter

import numpy as np
import pytest

from comanip.batch import BATCH_METHODS, log_metrics, random_scenario, run_batch
from comanip.episode import METHODS, run_episode
from comanip.scenarios import load_scenario

TOL = 1e-9
# Columns that must be compared (the test is not allowed to become vacuous).
CORE = {"x_a", "x_b", "force_b", "force_b_meas", "force_a_meas", "step_a", "step_b", "compensation",
        "direction_compensation", "magnitude_compensation", "following", "estimate", "reconstructed",
        "force_norm", "xi_a", "confidence", "xi_c", "case", "theta", "angle_step", "prediction_error",
        "leader_done", "follower_done", "slack", "leader_mode", "follower_mode"}


def _scenarios():
    paper = load_scenario("paper")
    rng = np.random.default_rng(20261212)
    out = [paper]
    out += [random_scenario(rng, name=f"random{i}", max_steps=600) for i in range(6)]
    u = np.asarray(paper.follower.initial_force_mN) / np.linalg.norm(paper.follower.initial_force_mN)
    # The leader runs straight away from the follower at 8 um steps and stops at its goal: slack.
    out.append(paper.with_overrides(name="abrupt-stop", **{"leader.goal_um": tuple((u * 300).round(2)),
                                                           "leader.max_step_um": 8.0}))
    # A low force limit: the leader holds (force at the limit).
    out.append(paper.with_overrides(name="hold", max_force_mN=120.0, max_steps=300))
    # Rounded sensor, averaging, bias, coarse stages.
    out.append(paper.with_overrides(name="coarse", max_steps=500, **{
        "stage.resolution_um": 0.5, "sensor.quantum_mN": 7.8125, "sensor.averaging": 20,
        "sensor.noise_mN": 3.0, "sensor.bias_mN": (0.5, -0.3, 0.2)}))
    # The leader's stage blocked for a while, and moving opposite to its commands: slack.
    out += [load_scenario("fault-blocked"), load_scenario("fault-reverse")]
    return out


SCENARIOS = _scenarios()


@pytest.fixture(scope="module", params=BATCH_METHODS)
def pair(request):
    method = request.param
    plain = [run_episode(s, method) for s in SCENARIOS]
    batch = run_batch(SCENARIOS, method, keep_log=True)
    return method, plain, batch


def _close(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    same_nan = np.isnan(a) == np.isnan(b)
    diff = np.abs(np.where(np.isnan(a), 0.0, a) - np.where(np.isnan(b), 0.0, b))
    return same_nan & (diff <= TOL)


def test_every_signal_of_every_step_agrees(pair):
    method, plain, batch = pair
    for i, r in enumerate(plain):
        name = r.scenario.name
        assert batch.n_steps[i] == r.n_steps, f"{method}/{name}: {batch.n_steps[i]} != {r.n_steps} steps"
        lg = batch.episode_log(i)
        common = set(r.log) & set(lg)
        assert CORE <= common, f"columns missing: {CORE - common}"
        for col in sorted(common):
            a, b = r.log[col], lg[col]
            if a.dtype == object:
                bad = np.flatnonzero(a != b)
                assert bad.size == 0, f"{method}/{name}/{col}: step {bad[:1]}: {a[bad[:1]]} vs {b[bad[:1]]}"
            else:
                ok = _close(a, b).reshape(len(a), -1).all(axis=1)
                k = np.flatnonzero(~ok)
                assert k.size == 0, (f"{method}/{name}/{col}: first differs at step {k[0]} "
                                     f"({r.log['follower_mode'][k[0]]}): {a[k[0]]} vs {b[k[0]]}")


def test_metrics_equal_run_episode(pair):
    method, plain, batch = pair
    for i, r in enumerate(plain):
        got = batch.episode_metrics(i)
        again = log_metrics(batch, i)           # compute_metrics on the batched log
        for key, want in r.metrics.items():
            for value in (got[key], again[key]):
                assert (math.isnan(want) and math.isnan(value)) or value == pytest.approx(want, rel=1e-12, abs=1e-12), \
                    f"{method}/{r.scenario.name}/{key}: {value} vs {want}"


def test_the_scenarios_reach_every_special_state(pair):
    """Start, transport, approach, hold, done; track, slack (each rule) and resume: all compared above."""
    method, plain, batch = pair
    leader = Counter(m for r in plain for m in r.log["leader_mode"])
    follower = Counter(m for r in plain for m in r.log["follower_mode"])
    rules = Counter(batch.log["slack_rule"][batch.log["follower_mode"] >= 0].ravel().tolist())
    assert {"initial", "transport", "approach", "hold", "done"} <= set(leader), leader
    assert {"initial", "track", "slack", "resume", "done"} <= set(follower), follower
    assert sum(r.metrics["slack_events"] for r in plain) > 0
    assert rules.get(4, 0) > 0  # repeated recovery steps ("repeat")
    if method == "proposed":
        assert rules.get(2, 0) > 0  # eq. 30


def test_seeds_replicate_one_scenario_and_the_log_is_optional():
    seeds = [0, 1, 7]
    b = run_batch("paper", "proposed", seeds=seeds, max_steps=150)
    bl = run_batch("paper", "proposed", seeds=seeds, max_steps=150, keep_log=True)
    assert b.log is None and bl.log["x_a"].shape == (3, int(bl.n_steps.max()), 3)
    for i, seed in enumerate(seeds):
        r = run_episode("paper", "proposed", seed=seed, max_steps=150)
        assert b.n_steps[i] == r.n_steps
        for key, want in r.metrics.items():
            assert b.metrics[key][i] == pytest.approx(want, rel=1e-12, nan_ok=True)
            assert bl.metrics[key][i] == b.metrics[key][i] or math.isnan(want)
    # different seeds draw different noise
    assert len(set(b.metrics["peak_force_measured_mN"].tolist())) == 3


def test_settle_steps_and_early_stop():
    r = run_episode("paper", "comparative", settle_steps=7)
    b = run_batch("paper", "comparative", settle_steps=7)
    assert b.n_steps[0] == r.n_steps and r.metrics["done_step"] == b.metrics["done_step"][0]


def test_every_method_is_batched():
    assert set(BATCH_METHODS) == set(METHODS), f"not batched: {set(METHODS) - set(BATCH_METHODS)}"


def test_unsupported_features_are_refused():
    paper = load_scenario("paper")
    for key, value in (("sensor.drift_mN", 0.1), ("sensor.dropout_rate", 0.1), ("faults.missed_step_rate", 0.1),
                       ("faults.freeze_steps", 3)):
        with pytest.raises(NotImplementedError):
            run_batch(paper.with_overrides(**{key: value}), "proposed")
    with pytest.raises(ValueError):
        run_batch("paper", "no-such-method")
