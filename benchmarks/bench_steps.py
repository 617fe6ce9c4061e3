"""pytest-benchmark versions of benchmarks/run.py (not collected by the test run: testpaths = tests).

    python -m pytest benchmarks/bench_steps.py --benchmark-only
"""

from __future__ import annotations

import numpy as np
import pytest

from comanip.batch import run_batch
from comanip.episode import METHODS, make_planners, run_episode
from comanip.scenarios import load_scenario

PAPER = load_scenario("paper")


def _inputs(method):
    ref = run_episode(PAPER, method)
    x_b = ref.log["x_b"] - np.asarray(PAPER.follower.frame_offset_um)
    return ref.log["force_a_meas"], ref.log["x_a"], ref.log["force_b_meas"], x_b


@pytest.mark.parametrize("method", list(METHODS))
def test_follower_step(benchmark, method):
    """One follower step, cycling through the paper episode's inputs (a fresh planner each pass)."""
    _, _, fb, xb = _inputs(method)
    state = {"i": 0, "planner": make_planners(PAPER, method)[1]}

    def step():
        i = state["i"]
        if i == len(fb):
            state["i"], i = 0, 0
            state["planner"] = make_planners(PAPER, method)[1]
        state["planner"].step(fb[i], xb[i])
        state["i"] = i + 1

    benchmark(step)


def test_leader_step(benchmark):
    fa, xa, _, _ = _inputs("proposed")
    state = {"i": 0, "planner": make_planners(PAPER, "proposed")[0]}

    def step():
        i = state["i"]
        if i == len(fa):
            state["i"], i = 0, 0
            state["planner"] = make_planners(PAPER, "proposed")[0]
        state["planner"].step(fa[i], xa[i])
        state["i"] = i + 1

    benchmark(step)


def test_paper_episode(benchmark):
    benchmark(run_episode, "paper")


@pytest.mark.parametrize("n", [1, 100, 10_000])
def test_batched(benchmark, n):
    res = benchmark.pedantic(run_batch, args=("paper", "proposed"), kwargs={"seeds": list(range(n)), "max_steps": 200},
                             rounds=1 if n >= 10_000 else 3)
    benchmark.extra_info["episode_steps"] = res.episode_steps
