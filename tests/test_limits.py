"""Every size-like or extreme input has a bound: one line naming it, and nothing runs.

A scenario or parameter entry beyond its bound is a one-line ConfigError; a planner input
beyond its bound a one-line PlannerInputError. No number, however "valid", reaches the
arithmetic as an overflow, a NaN step or a numpy warning; no entry asks for unbounded memory.
"""

import math
import tracemalloc
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

import comanip.commands.run as run_command
from comanip.cli import main
from comanip.config import INT_LIMIT, MAX_SAMPLES, MAX_STEPS, NUMBER_LIMIT, SEED_MAX, ConfigError
from comanip.episode import run_episode
from comanip.planners import CompensationFollower, FollowerPlanner, LeaderPlanner, PlannerInputError
from comanip.planners.params import FollowerParams, LeaderParams
from comanip.scenarios import load_scenario, scenario_from_dict

PAPER = load_scenario("paper")


def one_line(exc) -> str:
    text = str(exc.value if hasattr(exc, "value") else exc)
    assert text and "\n" not in text and len(text) < 400, text
    return text


def refused(message: str, **overrides):
    with pytest.raises(ConfigError) as exc:
        PAPER.with_overrides(**overrides)
    assert message in one_line(exc)


# -- sizes: steps, samples, seeds, windows -------------------------------------------------------

@pytest.mark.parametrize("seed", [SEED_MAX + 1, 10**400])
def test_seeds_are_bounded(seed):
    assert run_episode(PAPER.with_overrides(seed=SEED_MAX, max_steps=2)).seed == SEED_MAX == 2**63 - 1
    with pytest.raises(ConfigError) as exc:
        PAPER.with_overrides(seed=seed)
    assert "seed: must be at most 9,223,372,036,854,775,807" in one_line(exc)


@pytest.mark.parametrize("key, value, message", [
    ("window", 1001, "at most 1,000"),
    ("done_window", 10_001, "at most 10,000"),
    ("window", 10**30, "at most 1,000"),
])
def test_follower_windows_are_bounded(key, value, message):
    with pytest.raises(ConfigError) as exc:
        FollowerPlanner([70, 50, 30], 69.3, 3200, 500, 10, **{key: value})
    assert message in one_line(exc)


def test_ramp_steps_are_bounded():
    with pytest.raises(ConfigError) as exc:
        LeaderPlanner([400, 500, 100], 69.3, 500, 5, ramp_steps=200_001)
    assert "ramp_steps" in one_line(exc)


# -- extreme but "valid" numbers ----------------------------------------------------------------

@pytest.mark.parametrize("key, value, message", [
    ("wire.stiffness", 1e-200, "wire.stiffness: must be"),
    ("wire.stiffness", 2e9, "wire.stiffness"),
    ("wire.stiffness", 10**400, "wire.stiffness"),
    ("wire.natural_length", 1e300, "natural_length"),
    ("leader.goal_um", [1e300, 0.0, 0.0], "leader.goal_um[0]"),
    ("leader.goal_um", [10**400, 0, 0], "leader.goal_um[0]"),
    ("leader.max_step_um", 5e-324, "leader.max_step_um: must be at least"),
    ("max_force_mN", 10**309, "max_force_mN"),
    ("sensor.noise_mN", 1e20, "sensor.noise_mN"),
    ("stage.travel_um", 10**400, "stage.travel_um"),
])
def test_extreme_scenario_numbers_are_refused(key, value, message):
    refused(message, **{key: value})


@pytest.mark.parametrize("kwargs, message", [
    ({"stiffness": 1e-200}, "stiffness must be within [1e-06, 1e+09] mN/um"),
    ({"stiffness": 10**400}, "stiffness must be within"),
    ({"max_step": 1e300}, "max_step must be within"),
    ({"goal": [1e300, 0, 0]}, "goal"),
    ({"goal": [10**400, 0, 0]}, "goal must be 3 numbers"),
])
def test_extreme_planner_arguments_are_refused(kwargs, message):
    args = {"goal": [400, 500, 100], "stiffness": 69.3, "max_force": 500, "max_step": 5, **kwargs}
    with pytest.raises(PlannerInputError) as exc:
        LeaderPlanner(**args)
    assert message in one_line(exc)


@pytest.mark.parametrize("cls, overrides, message", [
    (LeaderPlanner, {"k_F": 1e-6}, "reference_force / k_F must be at most 700"),
    (FollowerPlanner, {"k_xi1": 1e9}, "k_xi1 * eps_confidence must be at most 700"),
    (FollowerPlanner, {"k_p1": 10**400}, "k_p1"),
])
def test_parameters_that_would_overflow_are_refused(cls, overrides, message):
    args = ([400, 500, 100], 69.3, 500, 5) if cls is LeaderPlanner else ([70, 50, 30], 69.3, 3200, 500, 10)
    with pytest.raises(ConfigError) as exc:
        cls(*args, **overrides)
    assert message in one_line(exc)


# -- property: any number gives a valid result or one line, never a warning ----------------------

numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(min_value=-(2**1100), max_value=2**1100),
    st.sampled_from([0, 1, -1, 1e-300, 5e-324, 1e-7, 1e-6, 1e9, 1.0000001e9, 1e300, 2**63, 2**63 - 1]),
)
moderate = st.one_of(st.floats(min_value=-1e9, max_value=1e9), st.sampled_from([0.0, 1e-9, 1e-6, 1e9, -1e9]))


def _numeric_keys(data, prefix=""):
    for key, value in data.items():
        if isinstance(value, dict):
            yield from _numeric_keys(value, f"{prefix}{key}.")
        elif isinstance(value, list):
            yield from (f"{prefix}{key}[{i}]" for i in range(len(value)))
        elif isinstance(value, (int, float)) and not isinstance(value, bool):
            yield f"{prefix}{key}"


SCENARIO_KEYS = sorted(_numeric_keys(PAPER.to_dict()))


def _set(data, dotted, value):
    *tables, last = dotted.split(".")
    for t in tables:
        data = data[t]
    if last.endswith("]"):
        name, index = last[:-1].split("[")
        data[name][int(index)] = value
    else:
        data[last] = value


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(changes=st.lists(st.tuples(st.sampled_from(SCENARIO_KEYS), numbers), min_size=1, max_size=3))
def test_any_number_in_a_scenario_loads_or_is_one_line(changes):
    data = PAPER.to_dict()
    for key, value in changes:
        _set(data, key, value)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        try:
            s = scenario_from_dict(data, where="t")
        except ConfigError as exc:
            one_line(exc)
            return
        assert 0 <= s.seed <= SEED_MAX
        for v in (_get(s.to_dict(), k) for k in SCENARIO_KEYS):
            assert (abs(v) <= INT_LIMIT) if isinstance(v, int) else (math.isfinite(v) and abs(v) <= NUMBER_LIMIT)


def _get(data, dotted):
    *tables, last = dotted.split(".")
    for t in tables:
        data = data[t]
    if last.endswith("]"):
        name, index = last[:-1].split("[")
        return data[name][int(index)]
    return data[last]


def _check_steps(planner, readings):
    for force, position in readings:
        try:
            out = planner.step(force, position)
        except PlannerInputError as exc:
            one_line(exc)
            continue
        assert out.shape == (3,) and np.isfinite(out).all(), out
        assert np.linalg.norm(out) <= planner.max_step * (1 + 1e-9)


vec = st.lists(numbers, min_size=3, max_size=3)
readings = st.lists(st.tuples(st.one_of(vec, st.lists(moderate, min_size=3, max_size=3)),
                              st.one_of(vec, st.lists(moderate, min_size=3, max_size=3))),
                    min_size=1, max_size=6)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(cls=st.sampled_from([LeaderPlanner, FollowerPlanner, CompensationFollower]),
       method=st.sampled_from(["paper", "robust"]),
       target=st.one_of(vec, st.lists(moderate, min_size=3, max_size=3)),
       constants=st.lists(st.one_of(numbers, moderate), min_size=4, max_size=4),
       readings=readings)
def test_any_number_to_a_planner_steps_finitely_or_is_one_line(cls, method, target, constants, readings):
    with warnings.catch_warnings(), np.errstate(all="warn", under="ignore"):
        warnings.simplefilter("error")
        try:
            if cls is LeaderPlanner:
                planner = cls(target, *constants[:3], method=method)
            else:
                planner = cls(target, *constants, method=method)
        except PlannerInputError as exc:
            one_line(exc)
            return
        _check_steps(planner, readings)


LEADER_KEYS = [f for f in LeaderParams.__dataclass_fields__ if f != "method"]
FOLLOWER_KEYS = [f for f in FollowerParams.__dataclass_fields__
                 if f not in ("method", "expected_force", "robust_confidence")]
F0 = np.array([55.1, 42.8, 37.4])


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(leader=st.booleans(), method=st.sampled_from(["paper", "robust"]), data=st.data(),
       scales=st.lists(st.sampled_from([0.0, 0.02, 0.5, 1.0, 1.3, 3.0, 9.0]), min_size=1, max_size=10))
def test_any_parameter_number_steps_finitely_or_is_one_line(leader, method, data, scales):
    keys = LEADER_KEYS if leader else FOLLOWER_KEYS
    overrides = data.draw(st.dictionaries(st.sampled_from(keys), st.one_of(numbers, moderate),
                                          min_size=1, max_size=3))
    with warnings.catch_warnings(), np.errstate(all="warn", under="ignore"):
        warnings.simplefilter("error")
        try:
            if leader:
                planner = LeaderPlanner([400, 500, 100], 69.3, 500, 5, method=method, **overrides)
            else:
                planner = FollowerPlanner([70, 50, 30], 69.3, 3200, 500, 10, method=method, **overrides)
        except ConfigError as exc:
            one_line(exc)
            return
        position = np.zeros(3)
        for scale in scales:       # forces from slack to far above the limit, moving as planned
            out = planner.step(scale * (F0 if not leader else -F0), position)
            assert out.shape == (3,) and np.isfinite(out).all(), out
            assert np.linalg.norm(out) <= planner.max_step * (1 + 1e-9)
            position = position + out


# -- a scenario's size-like entries bound its episode's memory -------------------------------------

def test_max_steps_is_bounded():
    assert PAPER.with_overrides(max_steps=MAX_STEPS).max_steps == MAX_STEPS == 200_000
    refused("max_steps: at most 200,000", max_steps=MAX_STEPS + 1)
    refused("max_steps: at most 200,000", max_steps=9_200_000_000_000_000_000)
    refused("650 MB", max_steps=10**6)


def test_fault_steps_are_bounded():
    refused("faults.block_start: at most 200,000 steps", **{"faults.block_start": MAX_STEPS + 1})
    refused("faults.dropout_steps", **{"faults.dropout_steps": 2**70})


@pytest.mark.parametrize("overrides", [
    {"sensor.averaging": MAX_SAMPLES + 1},
    {"sensor.averaging": 1_000_000_000},
    {"sensor.sample_rate_hz": 1e9, "sensor.planning_rate_hz": 1.0},
    {"sensor.sample_rate_hz": 1e6, "sensor.planning_rate_hz": 1e-300},
])
def test_samples_per_reading_are_bounded(overrides):
    assert PAPER.with_overrides(**{"sensor.averaging": MAX_SAMPLES}).sensor.samples == MAX_SAMPLES == 100_000
    s = PAPER.with_overrides(**{"sensor.sample_rate_hz": 1e6, "sensor.planning_rate_hz": 10.0})
    assert s.sensor.samples == MAX_SAMPLES
    with pytest.raises(ConfigError) as exc:
        PAPER.with_overrides(**overrides)
    assert "100,000" in one_line(exc)


# -- memory at the bounds ----------------------------------------------------------------------

def _peak_bytes(scenario) -> tuple[int, int]:
    tracemalloc.start()
    try:
        result = run_episode(scenario)
        return tracemalloc.get_traced_memory()[1], result.n_steps
    finally:
        tracemalloc.stop()


def test_sensor_memory_is_bounded_by_the_sample_bound():
    # The sensor draws every sample of a reading at once: the bound on samples bounds its memory.
    peak, steps = _peak_bytes(PAPER.with_overrides(**{"sensor.averaging": MAX_SAMPLES, "max_steps": 3}))
    assert steps == 3 and peak < 20e6
    with pytest.raises(ConfigError):
        PAPER.with_overrides(**{"sensor.averaging": 1_000_000_000})     # 24 GB a reading


def test_episode_memory_is_bounded_by_the_step_bound():
    # A leader that never arrives runs every step; the peak grows linearly with the steps, so a
    # short run gives the growth a step, and MAX_STEPS of it must stay under the stated 650 MB.
    with pytest.raises(ConfigError):
        PAPER.with_overrides(max_steps=MAX_STEPS + 1)
    blocked = PAPER.with_overrides(**{"faults.block_start": 0, "faults.block_steps": MAX_STEPS})
    short, n_short = _peak_bytes(blocked.with_overrides(max_steps=200))
    long, n_long = _peak_bytes(blocked.with_overrides(max_steps=600))
    assert (n_short, n_long) == (200, 600)
    per_step = (long - short) / (n_long - n_short)
    assert 500 < per_step < 3250, per_step
    assert long + per_step * (MAX_STEPS - n_long) < 650e6



@pytest.mark.parametrize("key, value, message", [
    ("wire.stiffness", 1e-7, "wire.stiffness: must be within [1e-06, 1e+09] mN/um"),
    ("leader.goal_um", [2e8, 0.0, 0.0], "leader.goal_um: must be within 1e+08 um"),
    ("leader.start_um", [0.0, 0.0, -1.5e8], "leader.start_um"),
    ("follower.frame_offset_um", [0.0, -5e8, 0.0], "frame_offset_um"),
])
def test_scenario_positions_and_stiffness_are_bounded(key, value, message):
    refused(message, **{key: value})


def test_a_start_beyond_any_bench_is_refused():
    refused("stretches the wire", **{"wire.stiffness": 1e-6, "follower.initial_force_mN": [200.0, 0.0, 0.0]})


@pytest.mark.parametrize("value, message", [
    ("max_steps=9200000000000000000", "max_steps: at most 200,000"),
    ("sensor.averaging=1000000000", "sensor.averaging: at most 100,000"),
    ("sensor.sample_rate_hz=1e9", "sample_rate_hz / planning_rate_hz (samples a reading) must be at most 100,000"),
])
def test_the_cli_refuses_sizes_before_the_episode(capsys, monkeypatch, value, message):
    def refuse(*args, **kwargs):
        raise AssertionError("the episode ran")
    monkeypatch.setattr(run_command, "run_episode", refuse)
    assert main(["run", "--set", value, "--set", "sensor.planning_rate_hz=1"
                 if "rate" in value else "sensor.noise_mN=0.05"]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.startswith("comanip: ") and err.count("\n") == 1 and message in err
