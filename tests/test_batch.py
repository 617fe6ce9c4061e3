"""run_batch: each batched episode is run_episode's (the same compiled loop), on threads."""

import numpy as np
import pytest

from comanip.batch import BATCH_METHODS, log_metrics, run_batch, sweep
from comanip.episode import METHODS, run_episode
from comanip.evaluate import random_scenario
from comanip.planners import PlannerInputError
from comanip.scenarios import load_scenario


def _episodes(n=6, faults="mild"):
    return [random_scenario(3, i, 0.5, faults=faults)[0] for i in range(n)]


@pytest.mark.parametrize("method", ["proposed", "robust"])
@pytest.mark.parametrize("guard", [False, True])
def test_every_episode_equals_run_episode(method, guard):
    scenarios = _episodes(faults="mild" if guard else "none")
    res = run_batch(scenarios, method, keep_log=True, guard=guard, threads=2)
    for i, s in enumerate(scenarios):
        one = run_episode(s, method, guard=guard)
        assert res.episode_metrics(i) == pytest.approx(one.metrics, nan_ok=True, rel=0, abs=0)
        log = res.episode_log(i)
        for name, v in one.log.items():
            if v.dtype == object:
                assert list(log[name]) == list(v), name
            else:
                np.testing.assert_array_equal(log[name], v, err_msg=name)
        recomputed = log_metrics(res, i)         # from the log alone: no guard counts
        assert recomputed == pytest.approx({k: one.metrics[k] for k in recomputed}, nan_ok=True)
        assert res.extras["fault_events"][i] == one.extras["fault_events"]


def test_threads_do_not_change_results():
    scenarios = _episodes(8)
    one = run_batch(scenarios, "robust", guard=True, threads=1)
    two = run_batch(scenarios, "robust", guard=True, threads=2)
    for name in one.metrics:
        np.testing.assert_array_equal(one.metrics[name], two.metrics[name], err_msg=name)


def test_the_default_runs_a_thread_a_core(monkeypatch):
    import comanip.batch as batch
    import comanip.executors as executors
    made = []

    class Pool(batch.ThreadPoolExecutor):
        def __init__(self, workers):
            made.append(workers)
            super().__init__(workers)

    monkeypatch.setattr(batch, "ThreadPoolExecutor", Pool)
    monkeypatch.setattr(executors, "cores", lambda: 3)
    default = run_batch("paper", "proposed", seeds=range(4), max_steps=20)
    assert made == [3]
    one = run_batch("paper", "proposed", seeds=range(4), max_steps=20, threads=1)
    assert made == [3]                       # one thread: no pool
    for name in one.metrics:
        np.testing.assert_array_equal(one.metrics[name], default.metrics[name], err_msg=name)


def test_seeds_replicate_one_scenario_and_the_log_is_optional():
    res = run_batch("paper", "proposed", seeds=[0, 1, 2])
    assert res.nbatch == 3 and res.log is None and res.episode_steps == res.n_steps.sum()
    with pytest.raises(ValueError, match="keep_log"):
        res.episode_log(0)
    assert res.metrics["peak_force_mN"][0] == run_episode("paper", seed=0).metrics["peak_force_mN"]


def test_settle_steps_and_early_stop():
    res = run_batch("paper", "proposed", seeds=[0], settle_steps=5)
    one = run_episode("paper", settle_steps=5)
    assert res.n_steps[0] == one.n_steps
    assert run_batch("paper", seeds=[0], max_steps=10).n_steps[0] == 10


def test_every_method_is_batched():
    assert set(BATCH_METHODS) == set(METHODS)


def test_a_refused_reading_raises_as_run_episode_does():
    with pytest.raises(PlannerInputError, match="force must be finite"):
        run_batch(["fault-dropout"], "proposed")
    res = run_batch(["fault-dropout"], "proposed", guard=True)     # held by the guard instead
    assert res.metrics["guard_held_steps"][0] > 0


def test_sweep_matches_run_batch_and_to_pandas():
    scenarios = _episodes(5)
    swept = sweep(scenarios, [s.seed for s in scenarios], "robust", chunk=2, progress=False, guard=True)
    res = run_batch(scenarios, "robust", guard=True)
    for name in swept:
        np.testing.assert_array_equal(swept[name], res.metrics[name], err_msg=name)
    pytest.importorskip("pandas")
    df = res.to_pandas()
    assert len(df) == 5 and "success" in df and "guard_stopped" in df
