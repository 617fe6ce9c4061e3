"""Many episodes at once: :func:`run_batch` runs the compiled episode loop on threads.

Each episode of a batch is exactly :func:`comanip.episode.run_episode`'s: the same bench
builder, planners, guards and compiled loop (:mod:`comanip.engine`), one episode a call.
The calls release the GIL, so ``threads`` of them run at once on as many cores; every
scenario, method, fault and the guard work here as they do for a single episode.
:func:`sweep` cuts a long list of episodes into chunks for an executor (local processes or
Dask), each chunk a :func:`run_batch`.

Units: um, mN, mN/um, rad.
"""

from __future__ import annotations

import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field as _field
from typing import Iterable, Sequence

import numpy as np

from comanip.engine import LOG_CODES, LOG_SCALARS, LOG_VECTORS, LogBuffers, log_text
from comanip.episode import METHODS, EpisodeResult, canonical_method, compute_metrics, refuse_bad_input, simulate
from comanip.planners.params import PlannerParams, load_params
from comanip.scenarios import Scenario, as_scenario

__all__ = ["run_batch", "BatchResult", "METRIC_NAMES", "sweep", "run_chunk", "log_metrics", "BATCH_METHODS"]

#: The metrics every episode has (forces mN, positions um, counts in steps);
#: ``run_batch(..., guard=True)`` adds the guard's.
METRIC_NAMES = ("peak_force_mN", "peak_force_measured_mN", "settle_step", "done_step", "steps",
                "final_force_error_mN", "final_position_error_um", "rms_force_error_mN",
                "slack_events", "over_limit_steps", "success")
GUARD_METRIC_NAMES = ("guard_held_steps", "guard_scaled_steps", "guard_stopped")
#: Every method runs batched.
BATCH_METHODS = tuple(METHODS)


@dataclass
class BatchResult:
    """The outcome of :func:`run_batch`.

    ``metrics[name]`` is an array of ``nbatch`` values, element i equal to
    ``run_episode(scenarios[i], method, params, seeds[i], guard=guard).metrics[name]``.
    ``n_steps`` (``nbatch``) is each episode's logged steps. With ``keep_log`` the log holds
    arrays ``nbatch x nstep x 3`` (vectors) and ``nbatch x nstep`` (scalars; modes and guard
    reasons as codes), ``nstep`` the longest episode, NaN (-1 for codes) past each episode's
    end; :meth:`episode_log` gives one episode's log in :class:`EpisodeResult`'s form and
    :meth:`episode` the whole result.
    """

    scenarios: list[Scenario]
    method: str
    params: PlannerParams
    seeds: np.ndarray
    metrics: dict[str, np.ndarray]
    n_steps: np.ndarray
    log: dict[str, np.ndarray] | None = None
    extras: dict = _field(default_factory=dict)

    @property
    def nbatch(self) -> int:
        return len(self.seeds)

    @property
    def episode_steps(self) -> int:
        """The total number of simulated episode-steps."""
        return int(self.n_steps.sum())

    def episode_metrics(self, i: int) -> dict[str, float]:
        return {name: float(v[i]) for name, v in self.metrics.items()}

    def episode_log(self, i: int) -> dict[str, np.ndarray]:
        """Episode i's log, truncated to its length, as ``EpisodeResult.log`` holds it."""
        if self.log is None:
            raise ValueError("run_batch(..., keep_log=True) keeps the log")
        n = int(self.n_steps[i])
        out = {name: self.log[name][i, :n].copy() for name in (*LOG_VECTORS, *LOG_SCALARS)}
        out.update(log_text(self.log["codes"][i, :n]))
        return out

    def episode(self, i: int) -> EpisodeResult:
        """Episode i as an :class:`EpisodeResult` (needs ``keep_log``)."""
        return EpisodeResult(scenario=self.scenarios[i], method=self.method, params=self.params,
                             log=self.episode_log(i), metrics=self.episode_metrics(i), seed=int(self.seeds[i]),
                             extras={"fault_events": self.extras["fault_events"][i]})

    def summary(self) -> dict[str, float]:
        """Means over the batch (success is then a rate)."""
        return {name: float(np.nanmean(v)) if np.isfinite(v).any() else float("nan")
                for name, v in self.metrics.items()}

    def to_pandas(self):
        """One row an episode: scenario name, seed, steps and every metric (extra 'data')."""
        try:
            import pandas as pd
        except ImportError:
            raise ImportError("BatchResult.to_pandas needs pandas: install the extra 'data' "
                              "(pip install -e '.[data]' in a checkout)") from None
        return pd.DataFrame({"scenario": [s.name for s in self.scenarios], "seed": self.seeds,
                             "method": self.method, **self.metrics})

    def plot(self, path=None):
        """The batch's metrics at a glance (:func:`comanip.figures.batch_figure`)."""
        from comanip.figures import batch_figure
        return batch_figure(self, path)


def _as_list(scenarios, seeds):
    if isinstance(scenarios, (Scenario, str)):
        scenarios = [scenarios]
    scenarios = [as_scenario(s) for s in scenarios]
    if seeds is None:
        seeds = [s.seed for s in scenarios]
    elif isinstance(seeds, (int, np.integer)):
        seeds = [int(seeds)] * len(scenarios)
    seeds = [int(x) for x in seeds]
    if len(scenarios) == 1 and len(seeds) > 1:
        scenarios = scenarios * len(seeds)
    if len(scenarios) != len(seeds):
        raise ValueError(f"{len(scenarios)} scenarios but {len(seeds)} seeds")
    return scenarios, seeds


def run_batch(scenarios: Scenario | str | Sequence[Scenario | str] = "paper", method: str = "proposed",
              params: PlannerParams | str | None = None, seeds: int | Iterable[int] | None = None,
              max_steps: int | None = None, settle_steps: int = 0, keep_log: bool = False,
              guard: bool | dict = False, threads: int | None = None) -> BatchResult:
    """Run ``nbatch`` episodes; the same result as ``run_episode`` on each.

    ``scenarios``: one scenario (name, path or :class:`Scenario`), repeated for every seed,
    or one per episode. ``seeds``: one per episode (default: each scenario's seed).
    ``max_steps``: for all (default: each scenario's own). ``params``: one
    :class:`PlannerParams` for the whole batch. ``guard``: as ``run_episode``'s. ``keep_log``
    keeps the per-step log (``nbatch x nstep x 3``; memory grows with both). ``threads``:
    episodes run at once (default: one a core, :func:`comanip.executors.cores`). The
    compiled loop releases the GIL; an episode's set-up (planners, guards, records: about
    0.6 ms) is Python and holds it, so threads scale best on long episodes: two threads on 2
    cores ran 1,000 paper episodes 1.3-1.6 times as fast as one, the Nano-43 ones 1.7-2.3
    times. Processes scale too: :func:`sweep`, ``comanip evaluate --workers``.

    An episode whose planner refuses a reading (an unguarded run through a dropout) raises
    :class:`~comanip.planners.PlannerInputError` here as ``run_episode`` does.
    """
    method = canonical_method(method)
    scenarios, seeds = _as_list(scenarios, seeds)
    params = load_params(params)
    n = len(scenarios)
    if threads is None:
        from comanip.executors import cores
        threads = cores()
    threads = max(1, min(int(threads), n))

    local = threading.local()

    def one(i: int):
        # Without keep_log the log is read (metrics) and forgotten: each thread logs into its own
        # reused buffers.
        buffers = None
        if not keep_log:
            buffers = getattr(local, "buffers", None) or LogBuffers()
            local.buffers = buffers
        ep = simulate(scenarios[i], method, params, seeds[i], max_steps, settle_steps, guard, log=buffers)
        refuse_bad_input(ep)
        metrics, extras = ep.summary()
        return metrics, extras, (ep if keep_log else None)

    if threads == 1:
        outcomes = [one(i) for i in range(n)]
    else:
        with ThreadPoolExecutor(threads) as pool:
            outcomes = list(pool.map(one, range(n)))
    names = METRIC_NAMES + (GUARD_METRIC_NAMES if guard else ())
    metrics = {name: np.array([o[0][name] for o in outcomes], float) for name in names}
    steps = metrics["steps"].astype(int)
    result = BatchResult(scenarios=scenarios, method=method, params=params, seeds=np.asarray(seeds),
                         metrics=metrics, n_steps=steps)
    result.extras["fault_events"] = [o[1]["fault_events"] for o in outcomes]
    if guard:
        result.extras["guard_reason"] = [o[1]["guard_reason"] for o in outcomes]
    if keep_log:
        nstep = int(steps.max()) if n else 0
        log = {name: np.full((n, nstep, 3), np.nan) for name in LOG_VECTORS}
        log.update({name: np.full((n, nstep), np.nan) for name in LOG_SCALARS})
        log["codes"] = np.full((n, nstep, len(LOG_CODES)), -1, np.int64)
        for i, (_, _, ep) in enumerate(outcomes):
            k = ep.k
            for j, name in enumerate(LOG_VECTORS):
                log[name][i, :k] = ep.vectors[:k, j]
            for j, name in enumerate(LOG_SCALARS):
                log[name][i, :k] = ep.scalars[:k, j]
            log["codes"][i, :k] = ep.codes[:k]
        result.log = log
        result.extras["both_done_at"] = np.array([o[2].loop[0]["both_done_at"] for o in outcomes])
        result.extras["final_x_a"] = np.array([o[2].final_leader_um() for o in outcomes])
    return result


def log_metrics(result: BatchResult, i: int) -> dict[str, float]:
    """Episode i's metrics recomputed from its batched log by :func:`comanip.episode.compute_metrics`."""
    lg = result.episode_log(i)
    at = int(result.extras["both_done_at"][i])
    return compute_metrics(lg, result.scenarios[i], at if at >= 0 else None,
                           final_leader_um=result.extras["final_x_a"][i])


# ---------------------------------------------------------------------------------------------
# Sweeps on an executor (local processes or Dask).
# ---------------------------------------------------------------------------------------------
def run_chunk(job: dict) -> dict[str, list]:
    """One chunk of a sweep, on a worker: ``job`` holds plain data (scenario dicts, seeds, ...).

    Returns the chunk's metrics as lists (picklable and small).
    """
    from comanip.scenarios import scenario_from_dict
    scen = [scenario_from_dict(d) for d in job["scenarios"]]
    res = run_batch(scen, job["method"], load_params(job.get("params")), job["seeds"],
                    max_steps=job.get("max_steps"), settle_steps=job.get("settle_steps", 0),
                    guard=job.get("guard", False), threads=job.get("threads"))
    out = {name: v.tolist() for name, v in res.metrics.items()}
    if job.get("guard"):
        out["guard_reason"] = res.extras["guard_reason"]
    return out


def sweep(scenarios, seeds, method: str = "proposed", params: PlannerParams | None = None,
          executor=None, chunk: int = 1000, max_steps: int | None = None, desc: str = "sweep",
          progress: bool = True, guard: bool = False, threads: int | None = None) -> dict[str, np.ndarray]:
    """Many episodes, cut into chunks of ``chunk`` run by :func:`run_batch` on ``executor``.

    ``executor`` is one of :func:`comanip.executors.get_executor`'s (default: this process).
    ``threads``: each chunk's (default: one a core in this process, one on a pool's or a
    cluster's workers, which run chunks side by side).
    Returns ``{metric: array over episodes}`` in the order of the episodes.
    """
    from comanip.config import record_to_dict
    from comanip.executors import SerialExecutor
    scenarios, seeds = _as_list(scenarios, seeds)
    executor = executor or SerialExecutor()
    if threads is None and type(executor) is not SerialExecutor:
        threads = 1
    p = load_params(params)
    pdict = {"leader": record_to_dict(p.leader), "follower": record_to_dict(p.follower)}
    jobs = []
    for lo in range(0, len(seeds), chunk):
        jobs.append({"scenarios": [s.to_dict() for s in scenarios[lo:lo + chunk]], "seeds": seeds[lo:lo + chunk],
                     "method": method, "params": pdict, "max_steps": max_steps, "guard": bool(guard),
                     "threads": threads})
    parts: list = [None] * len(jobs)
    for i, res in executor.map(run_chunk, jobs, desc=desc, progress=progress):
        parts[i] = res
    names = METRIC_NAMES + (GUARD_METRIC_NAMES if guard else ())
    return {name: np.concatenate([np.asarray(r[name], float) for r in parts]) for name in names}
