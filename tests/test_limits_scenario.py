"""A scenario's size-like entries are bounded, so that its episode's memory is: one line each.

``max_steps`` bounds an episode's log (about 3.2 KB a step), the samples a reading
(``sensor.averaging`` or ``sample_rate_hz / planning_rate_hz``) what the sensor draws at once,
and the stiffness, positions and the wire's start what the planners are asked to plan from.
"""

import tracemalloc

import pytest

import comanip.commands.run as run_command
from comanip.cli import main
from comanip.config import MAX_SAMPLES, MAX_STEPS, ConfigError
from comanip.episode import run_episode
from comanip.scenarios import load_scenario

PAPER = load_scenario("paper")


def one_line(exc) -> str:
    text = str(exc.value)
    assert text and "\n" not in text and len(text) < 400, text
    return text


def refused(message: str, **overrides):
    with pytest.raises(ConfigError) as exc:
        PAPER.with_overrides(**overrides)
    assert message in one_line(exc)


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
