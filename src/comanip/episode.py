"""One episode: the bench, a leader and a follower, stepped until both are done.

The loop reads each arm's own sensor and stage, hands each planner only those,
executes both increments, and logs every signal as it goes. It returns one
:class:`EpisodeResult` (the per-step log as arrays, the metrics and the scenario)
that the CLI, the figures and the evaluations all use.

Timeline of step k: the bench's true state gives ``F_b(k)``; each sensor reads
it; each planner plans ``Δx(k)`` from its own reading and position; both stages
execute; the next step reads the new state.

:func:`run_episode` drives :func:`episode_loop`, a generator; with an external follower
the same loop hands the follower's seat to a caller (a learned policy: :mod:`comanip.envs`).
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from comanip.bench.sensor import rounding_bias
from comanip.config import MAX_STEPS, ConfigError, check_seed
from comanip.engine import (FOLLOWER_BAD_FORCE, FOLLOWER_BAD_POSITION, LEADER_BAD_FORCE, LEADER_BAD_POSITION,
                            RUNNING, Episode, metrics_of)
from comanip.planners._inputs import FORCE_LIMIT_MN, POSITION_LIMIT_UM, PlannerInputError, vector3
from comanip.planners.guard import as_step
from comanip.files import atomic_path, write_text
from comanip.planners.follower import FollowerDiagnostics
from comanip.planners.guard import SafetyGuard
from comanip.planners import CompensationFollower, FollowerPlanner, LeaderPlanner
from comanip.planners.params import PlannerParams, load_params
from comanip.scenarios import Scenario, load_scenario

__all__ = ["EpisodeResult", "run_episode", "episode_loop", "ExternalFollower", "METHODS", "METHOD_ALIASES",
           "canonical_method", "make_planners", "make_leader", "make_follower", "make_guard", "make_guards",
           "compute_metrics", "failed_criteria", "simulate", "warm_up"]

#: Method name -> (leader method, follower class, follower method).
METHODS = {
    "proposed": ("paper", FollowerPlanner, "paper"),
    "comparative": ("paper", CompensationFollower, "paper"),
    "robust": ("robust", FollowerPlanner, "robust"),
}
#: Other names accepted for a method: "paper" is the paper's proposed method (the name
#: ``comanip evaluate`` and the planners' ``method=`` keyword use).
METHOD_ALIASES = {"paper": "proposed"}


def canonical_method(method: str) -> str:
    """The key of :data:`METHODS` for ``method`` (an alias resolved); ValueError if unknown."""
    m = METHOD_ALIASES.get(method, method)
    if m not in METHODS:
        raise ValueError(f"unknown method {method!r} (known: {', '.join((*METHODS, *METHOD_ALIASES))})")
    return m

@dataclass
class EpisodeResult:
    """An episode's log (arrays over steps), its metrics and where it came from.

    ``log[name]`` has shape (n_steps, 3) for vectors (um or mN) and (n_steps,) for
    scalars; row k is step k. Positions ``x_a``/``x_b`` and ``force_b`` are the
    bench's truth; ``force_*_meas`` what each sensor read.
    """

    scenario: Scenario
    method: str
    params: PlannerParams
    log: dict[str, np.ndarray]
    metrics: dict[str, float]
    seed: int = 0
    extras: dict = field(default_factory=dict)

    @property
    def n_steps(self) -> int:
        return len(self.log["force_norm"])

    def columns(self) -> dict[str, np.ndarray]:
        """The log flattened to 1-D columns (``x_a_x``, ``x_a_y``, ...), for CSV or a DataFrame."""
        out: dict[str, np.ndarray] = {"step": np.arange(self.n_steps)}
        for name, arr in self.log.items():
            if arr.ndim == 2:
                for i, axis in enumerate("xyz"):
                    out[f"{name}_{axis}"] = arr[:, i]
            else:
                out[name] = arr
        return out

    def to_pandas(self):
        """The log as a pandas DataFrame (the extra 'data': ``pip install -e '.[data]'`` in a checkout)."""
        try:
            import pandas as pd
        except ImportError:
            raise ImportError("EpisodeResult.to_pandas needs pandas: install the extra 'data' (pip install -e '.[data]' in a checkout)") from None
        return pd.DataFrame(self.columns())

    def to_csv(self, path: str | Path) -> Path:
        """Write the per-step log as CSV (one row a step)."""
        path = Path(path)
        cols = self.columns()
        with atomic_path(path) as tmp, tmp.open("w", newline="") as fh:     # whole, or not at all
            w = csv.writer(fh)
            w.writerow(cols)
            for row in zip(*cols.values()):
                w.writerow([_fmt(v) for v in row])
        return path

    def to_mcap(self, path: str | Path, rate_hz: float | None = None) -> Path:
        """Write the episode as MCAP (:func:`comanip.recording.write_episode`: each arm's pose and
        wrench as ROS 2 messages in m and N, the log's other columns on JSON channels in its own
        units, step k at ``k / rate_hz`` s; the scenario, method and parameters as metadata).
        Needs the extra 'mcap' (``pip install -e '.[mcap]'`` in a checkout)."""
        from comanip.recording import require, write_episode
        require()
        path = Path(path)
        with atomic_path(path) as tmp:          # whole, or not at all
            write_episode(self, tmp, rate_hz)
        return path

    def summary(self) -> dict:
        return {"scenario": self.scenario.name, "method": self.method, "seed": self.seed,
                **self.metrics}

    def plot(self, path: str | Path | None = None):
        """The episode as the paper's Fig. 7 draws it (forces, positions, the follower's parts,
        confidence); saved to ``path`` when given. Returns the matplotlib figure."""
        from comanip.figures import episode_figure
        return episode_figure(self, path)

    def save(self, directory: str | Path, stem: str | None = None) -> dict[str, Path]:
        """Write ``<stem>.csv`` (log) and ``<stem>.json`` (metrics, scenario) into ``directory``."""
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        stem = stem or f"{self.scenario.name}-{self.method}"
        csv_path = self.to_csv(directory / f"{stem}.csv")
        json_path = directory / f"{stem}.json"
        write_text(json_path, json.dumps({"metrics": self.metrics, "method": self.method, "seed": self.seed,
                                          "scenario": self.scenario.to_dict()}, indent=2, default=float))
        return {"log": csv_path, "metrics": json_path}


def _fmt(v) -> str:
    if isinstance(v, (float, np.floating)):
        return f"{v:.9g}"
    return str(v)


def make_leader(scenario: Scenario, method: str = "proposed", params: PlannerParams | None = None):
    """The leader of ``method`` for ``scenario``: its goal, the wire's stiffness (as the scenario's
    ``[belief]`` says it), ``max_force``, its step limit, its stage's resolution and its sensor's
    reading error (:func:`reading_error_mN`), nothing else."""
    method = canonical_method(method)
    from dataclasses import replace
    s = scenario
    lp = replace(load_params(params).leader, method=METHODS[method][0],
                 stage_resolution=s.stage.resolution_um, force_noise=reading_error_mN(s))
    return LeaderPlanner(goal=s.leader.goal_um, stiffness=s.believed_stiffness, max_force=s.max_force_mN,
                         max_step=s.leader.max_step_um, params=lp)


def make_follower(scenario: Scenario, method: str = "proposed", params: PlannerParams | None = None,
                  true_noise: bool = True):
    """The follower of ``method`` for ``scenario``: the desired force, the wire's stiffness and
    natural length (as the scenario's ``[belief]`` says them), ``max_force``, its step limit and
    its stage's resolution, nothing else.

    With ``true_noise`` the robust follower's ``force_noise`` is the scenario's true reading
    error (mN per axis, after averaging and rounding, spikes included: :func:`reading_error_mN`),
    the level a real follower would measure of its own sensor at rest.
    """
    method = canonical_method(method)
    from dataclasses import replace
    _, follower_cls, follower_method = METHODS[method]
    s = scenario
    fp = replace(load_params(params).follower, method=follower_method, stage_resolution=s.stage.resolution_um)
    if follower_method == "robust" and true_noise:
        fp = replace(fp, force_noise=max(reading_error_mN(scenario), 0.01))
    return follower_cls(desired_force=s.follower.desired_force_mN, stiffness=s.believed_stiffness,
                        natural_length=s.believed_natural_length, max_force=s.max_force_mN,
                        max_step=s.follower.max_step_um, params=fp)


def make_planners(scenario: Scenario, method: str = "proposed", params: PlannerParams | None = None,
                  true_noise: bool = True):
    """The leader and the follower of ``method`` for ``scenario``: each gets only what its arm knows."""
    return make_leader(scenario, method, params), make_follower(scenario, method, params, true_noise)


def reading_error_mN(scenario: Scenario) -> float:
    """The error scale (mN per axis) of one reading of the scenario's sensor: noise and rounding
    after averaging, plus, for a spiky sensor, a third of the shift one spike gives a reading."""
    sens = scenario.sensor
    noise = sens.reading_noise_mN
    if sens.spike_rate > 0:            # one spike in a reading shifts it by spike_mN / samples
        noise += sens.spike_mN / sens.samples / (3.0 * np.sqrt(3.0))
    return float(noise)


#: Steps a guard may hold its arm pressed near the force limit before it latches
#: (``held_at_limit``): the simulated episode's and the agents' guards alike.
HELD_STEPS = 50


def make_guard(role: str, scenario: Scenario, guard: bool | dict = True,
               reserve_fraction: float = 0.05) -> SafetyGuard:
    """The :class:`SafetyGuard` of one arm (``role`` is ``"leader"`` or ``"follower"``).

    Defaults: the reading noise of the scenario's sensor (with its bias), a reserve of
    ``reserve_fraction`` of ``max_force``, half the room below the limit for each arm, the
    sensor's saturation level, the arm's step limit, a latch after :data:`HELD_STEPS` steps
    held near the limit. It is told the ``[belief]`` stiffness and natural length and
    predicts for a wire up to 1.5 times as stiff. Its wire direction is averaged over its
    readings (``partner_max_step_um``: the other arm's ``max_step_um`` plus its stage's
    rounding, ``sqrt(3)/2`` of ``stage.resolution_um``), the sensor's bias and, for an
    undithered sensor, its rounding (:func:`~comanip.bench.sensor.rounding_bias`) kept out
    of the averaging (``systematic_noise_mN``); a drifting sensor's readings are not averaged
    (``sensor.drift_mN`` > 0). ``guard`` may be a dict of SafetyGuard
    keywords that override these (``partner_max_step_um=None``: the single reading's rule).
    """
    if role not in ("leader", "follower"):
        raise ValueError(f"role must be leader or follower, got {role!r}")
    s = scenario
    bias = np.linalg.norm(s.sensor.bias_mN) / (3.0 * np.sqrt(3.0))
    noise = reading_error_mN(s) + bias
    systematic = bias + rounding_bias(s.sensor.noise_mN, s.sensor.quantum_mN)
    step = s.leader.max_step_um if role == "leader" else s.follower.max_step_um
    partner = s.follower.max_step_um if role == "leader" else s.leader.max_step_um
    # A drifting sensor's bias differs from one reading to the next: its readings are not
    # averaged (their drift is no error the averaging knows of).
    averaged = s.sensor.drift_mN == 0.0
    kw = dict(noise_mN=noise, reserve_mN=reserve_fraction * s.max_force_mN,
              saturation_mN=s.sensor.saturation_mN, max_held_steps=HELD_STEPS,
              partner_max_step_um=partner + np.sqrt(3.0) / 2.0 * s.stage.resolution_um if averaged else None,
              systematic_noise_mN=systematic, stage_resolution_um=s.stage.resolution_um)
    if isinstance(guard, dict):
        kw.update(guard)
    return SafetyGuard(s.believed_stiffness, s.believed_natural_length, s.max_force_mN, max_step_um=step, **kw)


def make_guards(scenario: Scenario, guard: bool | dict) -> tuple[SafetyGuard, SafetyGuard]:
    """One :class:`SafetyGuard` per arm (:func:`make_guard`), leader first."""
    return make_guard("leader", scenario, guard), make_guard("follower", scenario, guard)


def run_episode(scenario: Scenario | str = "paper", method: str = "proposed",
                params: PlannerParams | str | None = None, seed: int | None = None,
                max_steps: int | None = None, settle_steps: int = 0,
                on_step: Callable[[int, dict], None] | None = None,
                guard: bool | dict = False) -> EpisodeResult:
    """Run one episode and return its :class:`EpisodeResult`.

    ``seed`` defaults to the scenario's; ``max_steps`` to its ``max_steps``. The run
    ends when both planners report done (then ``settle_steps`` more steps are
    logged, to show that they stay put) or at ``max_steps``. ``on_step(k, row)``
    is called with each logged row as it is made (for live logs).

    ``guard=True`` (or a dict of :class:`~comanip.planners.guard.SafetyGuard` keywords)
    puts a safety guard between each planner and its stage: a faulty reading holds that
    arm (its planner is not called), and a latched guard ends the episode
    (``metrics["guard_stopped"]``, reason in ``extras["guard_reason"]``). The scenario's
    ``[faults]`` are applied in either case; without a guard a missing reading reaches
    the planner, which refuses it with a :class:`~comanip.planners.PlannerInputError`.

    The loop is :mod:`comanip.engine`'s compiled one (the same as :func:`comanip.batch.run_batch`'s).
    """
    if on_step is None:
        ep = simulate(scenario, method, params, seed, max_steps, settle_steps, guard)
    else:
        ep = simulate(scenario, method, params, seed, max_steps, settle_steps, guard, run=False)
        while ep.status == RUNNING and ep.k < ep.max_steps:
            k = ep.k
            ep.run(k + 1)
            if ep.k > k:
                on_step(k, ep.row(k))
    return episode_result(ep)


def warm_up() -> None:
    """Compile, or load from the cache, the kernels that an episode, the bench and an agent run
    (every method, guard on and off, a follower played from outside, one arm-cycle of each
    planner). With a warm cache a fraction of a second; with a cold one (the first use after
    an install or an update) it is the compile, done once, here, before anything waits on it:
    ``comanip demo`` calls it before it starts its processes, the tests before the first test."""
    from comanip.cycle import cycle
    for method in METHODS:
        for guard in (False, True):
            run_episode("paper", method, max_steps=20, guard=guard)
    loop = episode_loop("paper", max_steps=3, guard=True, external_follower=True)
    try:
        next(loop)
        while True:
            loop.send(np.zeros(3))
    except StopIteration:
        pass
    scenario = load_scenario("paper")
    for method in METHODS:
        for role, planner in zip(("leader", "follower"), make_planners(scenario, method)):
            force = np.asarray(scenario.follower.initial_force_mN, float) * (-1.0 if role == "leader" else 1.0)
            planner.step(force, np.zeros(3))
            guard = make_guard(role, scenario)
            guard.check_reading(force, 1)
            guard.filter(np.zeros(3), force, 1, np.zeros(3))
            cycle(planner, guard, force, 2, np.zeros(3))


def episode_result(ep: Episode) -> EpisodeResult:
    """The :class:`EpisodeResult` of a run :class:`~comanip.engine.Episode`; raises the
    :class:`PlannerInputError` of a planner that refused a reading (:func:`refuse_bad_input`)."""
    refuse_bad_input(ep)
    metrics, extras = ep.summary()
    return EpisodeResult(scenario=ep.scenario, method=ep.method, params=ep.params, log=ep.log(), metrics=metrics,
                         seed=ep.seed, extras=extras)


def simulate(scenario: Scenario | str, method: str = "proposed", params: PlannerParams | str | None = None,
             seed: int | None = None, max_steps: int | None = None, settle_steps: int = 0,
             guard: bool | dict = False, run: bool = True, log=None) -> Episode:
    """One episode's :class:`~comanip.engine.Episode` (bench, planners, guards, log), run to
    its end unless ``run`` is false: what :func:`run_episode` and
    :func:`comanip.batch.run_batch` build their results from. ``log``: the
    :class:`~comanip.engine.LogBuffers` to log into (default: new ones). A planner's refusal of a
    reading is left in ``Episode.status`` (:func:`run_episode` raises it)."""
    scenario, method, params, seed, max_steps = _episode_arguments(scenario, method, params, seed, max_steps)
    leader, follower = make_planners(scenario, method, params)
    guards = make_guards(scenario, guard) if guard else None
    ep = Episode(scenario, seed, leader, follower, guards, max_steps, settle_steps, log, method=method, params=params)
    if run:
        ep.run()
    return ep


def _episode_arguments(scenario, method, params, seed, max_steps):
    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario)
    method = canonical_method(method)
    params = scenario.planner_params(load_params(params))      # scaled to the bench's [scale], if any
    seed = scenario.seed if seed is None else check_seed("seed", seed)
    if max_steps is None:
        max_steps = scenario.max_steps
    elif isinstance(max_steps, bool) or not isinstance(max_steps, (int, np.integer)) or not 1 <= max_steps <= MAX_STEPS:
        raise ConfigError(f"max_steps: a whole number within 1..{MAX_STEPS:,} (an episode's log is about "
                          f"3.2 KB a step), got {max_steps!r}")
    return scenario, method, params, seed, int(max_steps)


def refuse_bad_input(ep: Episode) -> None:
    """Raise the :class:`PlannerInputError` a planner gives for the reading or position that
    stopped an unguarded episode."""
    status = ep.status
    if status in (LEADER_BAD_FORCE, FOLLOWER_BAD_FORCE):
        arm = "leader" if status == LEADER_BAD_FORCE else "follower"
        vector3(ep.reading(arm), "force", "mN", FORCE_LIMIT_MN)
        raise PlannerInputError(f"force {ep.reading(arm).tolist()} mN cannot be planned from")  # pragma: no cover
    if status in (LEADER_BAD_POSITION, FOLLOWER_BAD_POSITION):
        arm = "leader" if status == LEADER_BAD_POSITION else "follower"
        vector3(ep.position(arm), "position", "um", POSITION_LIMIT_UM)
        raise PlannerInputError(f"position {ep.position(arm).tolist()} um cannot be planned from")  # pragma: no cover


class ExternalFollower:
    """The follower's place in :func:`episode_loop` when its steps come from outside (a
    learned policy, :mod:`comanip.envs`): no diagnostics of its own; ``done`` is whatever
    the caller sets (before it sends the step), and counts as the planner's ``done`` does
    for the episode's ``done_step`` and success."""

    diagnostics = FollowerDiagnostics(mode="external")

    def __init__(self):
        self.done = False


def episode_loop(scenario: Scenario | str = "paper", method: str = "proposed",
                 params: PlannerParams | str | None = None, seed: int | None = None,
                 max_steps: int | None = None, settle_steps: int = 0,
                 on_step: Callable[[int, dict], None] | None = None,
                 guard: bool | dict = False, external_follower: "bool | ExternalFollower" = False):
    """The episode loop of :func:`run_episode`, as a generator; returns (``StopIteration.value``)
    the :class:`EpisodeResult`.

    With ``external_follower`` (True, or an :class:`ExternalFollower` whose ``done`` the
    caller sets) the follower's planner is replaced: at each step the loop
    yields what the follower's own arm knows, ``{"k", "force_mN", "position_um"}`` (its
    sensor's reading and its stage's read-back, own frame) with the true state for a
    trainer's reward (``"true_force_mN"``, ``"leader_done"``), and takes the follower's
    increment (um, (3,)) by ``send``; the guard, if on, filters it as it would the planner's.
    Sending ``None`` ends the episode there.
    Everything else (bench, faults, leader, log, metrics) is the same compiled code as
    ``run_episode``'s (:mod:`comanip.engine`: the step's two halves, with the follower's
    increment supplied between them).
    """
    if not external_follower:
        return run_episode(scenario, method, params, seed, max_steps, settle_steps, on_step, guard)
        yield  # pragma: no cover  (a generator that never yields)
    scenario, method, params, seed, max_steps = _episode_arguments(scenario, method, params, seed, max_steps)
    follower = external_follower if isinstance(external_follower, ExternalFollower) else ExternalFollower()
    leader = make_leader(scenario, method, params)
    guards = make_guards(scenario, guard) if guard else None
    ep = Episode(scenario, seed, leader, None, guards, max_steps, settle_steps, method=method, params=params)
    while ep.status == RUNNING and ep.k < max_steps:
        k = ep.k
        ep.begin_external()
        if ep.status != RUNNING:
            break
        action = yield {"k": k, "force_mN": ep.reading("follower"), "position_um": ep.position("follower"),
                        "true_force_mN": ep.true_force(), "leader_done": bool(leader.done)}
        if action is None:              # the caller ends the episode here (steps 0..k-1 logged)
            break
        step, ok = as_step(action)
        if not ok:
            if guards is None:
                raise ValueError(f"the follower's increment must be 3 numbers in um, got {action!r}")
            step = (math.nan, math.nan, math.nan)      # the guard holds it: bad_step
        ep.end_external(step, follower.done)
        if on_step is not None and ep.k > k:
            on_step(k, ep.row(k))
    return episode_result(ep)


def compute_metrics(log: dict[str, np.ndarray], scenario: Scenario, both_done_at: int | None,
                    final_leader_um: np.ndarray | None = None) -> dict:
    """The metrics of one episode (forces mN, positions um, counts in steps).

    ``final_leader_um`` is where the leader's stage ended (bench frame, after the last
    move); without it, the last logged position plus the last commanded step, which a
    blocked, reversed or rounding stage does not execute as commanded.

    ``settle_step``: the first step from which the force stays within 10 % of the
    desired force (``|F - F_d| <= 0.1 |F_d|``) to the end; ``done_step``: the first
    step at which both planners report done and stay so (NaN if never);
    ``slack_events``: taut-to-slack transitions of the true wire. Computed by
    :func:`comanip.engine.episode_metrics`, as every episode's are.
    """
    final_x_a = (log["x_a"][-1] + log["step_a"][-1]) if final_leader_um is None else np.asarray(final_leader_um, float)
    return metrics_of(np.asarray(log["force_b"], float), np.asarray(log["force_b_meas"], float),
                      np.asarray(log["force_norm"], float), np.asarray(log["slack"], float), len(log["force_norm"]),
                      -1 if both_done_at is None else int(both_done_at), scenario, final_x_a)


def success_tolerances(scenario: Scenario) -> tuple[float, float]:
    """The final force error (mN) and the leader's final distance to its goal (um) a successful
    episode may end with: 10 mN and 1 um, times the scenario's ``[scale]``."""
    return 10.0 * scenario.force_scale, 1.0 * scenario.length_scale


def failed_criteria(metrics: dict, scenario: Scenario) -> list[str]:
    """Which of an episode's success criteria failed, one phrase each (empty if it succeeded):
    both planners done, final force error within 10 mN, the leader within 1 um of its goal,
    the peak force within ``max_force_mN`` (the tolerances times the scenario's ``[scale]``).
    ``metrics`` as :func:`compute_metrics` makes them."""
    out = []
    force_tol, position_tol = success_tolerances(scenario)
    if math.isnan(metrics.get("done_step", math.nan)):
        out.append(f"the planners were not both done within {metrics.get('steps', math.nan):.0f} steps")
    if not metrics["final_force_error_mN"] <= force_tol:
        out.append(f"final force error {metrics['final_force_error_mN']:.2f} mN > {force_tol:g} mN")
    if not metrics["final_position_error_um"] <= position_tol:
        out.append(f"leader {metrics['final_position_error_um']:.2f} um from its goal > {position_tol:g} um")
    if not metrics["peak_force_mN"] <= scenario.max_force_mN:
        out.append(f"peak force {metrics['peak_force_mN']:.2f} mN > max_force_mN {scenario.max_force_mN:g}")
    return out
