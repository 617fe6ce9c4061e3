"""``comanip tune``: search the planners' parameters with Optuna over a set of scenarios.

The objective of one parameter set is measured on the scenario "paper" (as shipped)
plus ``--scenarios`` random episodes drawn from ``--seed`` exactly as ``comanip evaluate``
draws its episodes (:func:`comanip.evaluate.random_scenario`, the distribution the
evaluation reports on: a start force of 30-150 mN in a random direction, a goal 20-800 um
away, a desired force of 40-150 mN within 25 deg of the start force, ``--noise`` mN of
reading noise per axis, sensor counts of ``--quantum`` mN, Nano-43's by default), all
run at once by :func:`comanip.batch.run_batch`. ``--guard`` runs every episode with the
safety guard, as ``comanip evaluate --guard`` does, so the parameters are tuned for
guarded runs; ``--faults mild`` gives each random episode one of evaluate's mild faults
(missed stage steps, force spikes, a blocked or reversing leader, a short dropout) and
needs ``--guard``: without it the planners refuse a dropout's missing readings and the
trial stops. The settings are part of the study (a resume with others is refused) and
of the parameter file's ``[meta]``. ``--scenario NAME|FILE`` tunes for another bench: that
scenario (its wire, sensor, arms and limits) instead of "paper", and random episodes drawn
around it as ``comanip evaluate --scenario`` draws them (its sensor's noise and counts unless
``--noise``/``--quantum`` say otherwise). The objective is minimised and lexicographic in effect::

    J = 1000 * (1 - success rate) + mean(peak force / Fm) + 0.1 * mean(steps / max_steps)

One more successful episode out of fewer than ~500 outweighs any change of the other
two terms; then a lower peak force (each episode's peak over its force limit, in
[0, ~1]) outweighs a shorter episode (steps over the step budget, in [0, 1]).
"Success" is :func:`comanip.episode.compute_metrics`'s: both planners done, final
force error <= 10 mN, leader within 1 um of its goal, force never over the limit.

The study lives in an Optuna storage (SQLite by default), so a run that is killed
resumes where it stopped: ``--trials N`` is the total number of finished trials
wanted. Trials that were running when a process died are marked failed and their
parameters queued again. Trial 0 is always the defaults (``parameters.toml``), so
the best trial is never worse than them. Trials run ``--workers`` at a time on
:func:`comanip.executors.get_executor` (local processes, or Dask with
``--scheduler tcp://...``). The best parameters are written with
:func:`~comanip.planners.params.params_to_toml`; ``load_params(FILE)``,
``comanip paper --params FILE`` and ``comanip evaluate --params FILE`` read them.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from comanip.batch import run_batch
from comanip.evaluate import evaluation_levels, random_scenario
from comanip.config import ConfigError, record_to_dict
from comanip.episode import canonical_method
from comanip.files import atomic_path
from comanip.planners.params import PlannerParams, default_params, load_params, params_to_toml, replace
from comanip.scenarios import Scenario, as_scenario, load_scenario, scenario_from_dict

#: the values of ``--faults`` (those of :func:`comanip.evaluate.random_scenario`)
FAULTS = ("none", "mild")

__all__ = ["tune", "TuneResult", "objective", "tuning_scenarios", "search_space", "suggest",
           "evaluate_params", "add_arguments", "run"]

#: name -> (low, high, log scale?, integer?) for each tuned field (units as in params.py).
SEARCH_SPACE: dict[str, tuple[float, float, bool, bool]] = {
    "leader.initial_step_fraction": (0.2, 1.0, False, False),
    "leader.k_dF": (400.0, 5000.0, True, False),          # mN; below ~350 the pace oscillates
    "leader.k_F": (100.0, 5000.0, True, False),           # mN
    "leader.reference_force": (0.0, 300.0, False, False),  # mN
    "leader.xi_min": (0.1, 0.9, False, False),
    "leader.xi_max": (1.0, 2.0, False, False),
    "leader.min_step": (0.05, 1.0, True, False),          # um
    "leader.approach_gain_max": (0.3, 1.0, False, False),  # >= approach_gain_min (0.3)
    "follower.k_p1": (0.0, 1.0, False, False),
    "follower.k_i1": (0.01, 0.5, True, False),
    "follower.max_angle_step": (5e-4, 0.02, True, False),  # rad
    "follower.k_p2": (0.0, 1.0, False, False),
    "follower.k_i2": (0.1, 1.0, False, False),
    "follower.window": (1, 4, False, True),
    "follower.gamma1": (0.3, 1.0, False, False),
    "follower.initial_confidence": (0.05, 1.0, False, False),
    "follower.min_confidence": (1e-3, 0.2, True, False),
    "follower.eps_confidence": (1.0, 30.0, True, False),   # mN
    "follower.k_xi1": (3e-3, 0.3, True, False),            # 1/mN
    "follower.k_slow": (1e-4, 0.02, True, False),          # 1/mN
    "follower.k_moderate": (1e-4, 0.05, True, False),      # 1/mN
    "follower.k_quick": (1e-4, 0.1, True, False),          # 1/mN
    "follower.done_tolerance": (1.0, 8.0, False, False),   # mN
    "follower.leader_still": (0.05, 1.0, True, False),     # um
    "follower.slack_repeat_step": (0.2, 3.0, False, False),  # um
    "follower.slack_confidence": (0.05, 1.0, False, False),
}

#: Fields of the robust variant, searched only for method "robust" (and only if present).
ROBUST_SPACE: dict[str, tuple[float, float, bool, bool]] = {
    "leader.ramp_steps": (0, 10, False, True),
    "follower.leader_accel": (0.02, 2.0, True, False),     # um
    "follower.leader_accel_along": (0.02, 2.0, True, False),  # um
    "follower.stage_noise": (0.01, 0.5, True, False),      # um
    "follower.initial_velocity": (0.5, 10.0, True, False),  # um
    "follower.slack_sigmas": (1.0, 6.0, False, False),
    "follower.length_gain": (0.2, 1.0, False, False),
    "follower.leader_trend": (0.0, 1.0, False, False),
}


def search_space(method: str = "proposed", params: PlannerParams | None = None) -> dict:
    """The fields searched for ``method``: those of :data:`SEARCH_SPACE` present in the params."""
    p = load_params(params)
    present = {f"leader.{k}" for k in record_to_dict(p.leader)} | {f"follower.{k}" for k in record_to_dict(p.follower)}
    space = dict(SEARCH_SPACE)
    if method == "robust":
        space.update(ROBUST_SPACE)
    if method == "comparative":       # no estimate, no confidence
        space = {k: v for k, v in space.items() if k.startswith("leader.") or k.split(".")[1] in
                 ("k_p1", "k_i1", "max_angle_step", "k_p2", "k_i2", "done_tolerance", "slack_repeat_step")}
    return {k: v for k, v in space.items() if k in present}


def suggest(trial, space: dict) -> dict:
    """Ask an Optuna trial for one value of each field of ``space``."""
    out = {}
    for name, (lo, hi, log, integer) in space.items():
        if integer:
            out[name] = trial.suggest_int(name, int(lo), int(hi), log=log)
        else:
            out[name] = trial.suggest_float(name, float(lo), float(hi), log=log)
    return out


def tuning_scenarios(n_random: int = 20, seed: int = 0, base: str | Scenario | None = None,
                     max_steps: int | None = None, noise_mN: float | None = None, quantum_mN: float | None = None,
                     faults: str = "none") -> list[Scenario]:
    """The scenario set of a study: ``base`` plus ``n_random`` episodes of ``comanip evaluate``
    drawn from ``seed`` (:func:`comanip.evaluate.random_scenario`, at reading noise
    ``noise_mN`` mN per axis, counts of ``quantum_mN``, ``faults`` "none" or "mild"): the
    distribution the evaluation reports on is the one tuned for.

    ``base`` None: the shipped "paper" and evaluate's own episodes; a scenario (name, path or
    :class:`Scenario`): it, and episodes drawn around it (as ``evaluate --scenario``). The
    noise and counts default to the base scenario's own sensor's, else 0.5 mN in a Nano-43's
    counts (:func:`_levels`)."""
    around = None if base is None else as_scenario(base)
    noise_mN, quantum_mN = _levels(around, noise_mN, quantum_mN)
    out = [around if around is not None else load_scenario("paper")]
    for i in range(n_random):
        s, _ = random_scenario(seed, i, noise_mN, quantum_mN, faults, around=around)
        out.append(s.with_overrides(name=f"random{i}"))
    if max_steps is not None:
        out = [s.with_overrides(max_steps=int(max_steps)) for s in out]
    return out


def objective(metrics: dict[str, np.ndarray], scenarios: list[Scenario]) -> tuple[float, dict]:
    """``J`` of the module docstring from per-episode metrics, and its parts."""
    fm = np.array([s.max_force_mN for s in scenarios], float)
    budget = np.array([s.max_steps for s in scenarios], float)
    success = float(np.mean(metrics["success"]))
    peak = float(np.mean(metrics["peak_force_mN"] / fm))
    steps = float(np.mean(metrics["steps"] / budget))
    j = 1000.0 * (1.0 - success) + peak + 0.1 * steps
    return j, {"success_rate": success, "peak_over_limit": peak, "steps_over_budget": steps,
               "objective": j}


def evaluate_params(params: PlannerParams, scenarios: list[Scenario], method: str = "proposed",
                    seeds_per_scenario: int = 1, guard: bool = False) -> tuple[float, dict]:
    """Run every scenario (``seeds_per_scenario`` seeds each) as one batch (with the safety
    guard when ``guard``); return ``objective``."""
    scen = [s for s in scenarios for _ in range(seeds_per_scenario)]
    seeds = [s.seed + j for s in scenarios for j in range(seeds_per_scenario)]
    res = run_batch(scen, method, params, seeds, guard=guard, threads=1)
    return objective(res.metrics, scen)


def _evaluate_job(job: dict) -> tuple[float, dict]:
    """One trial on a worker: plain data in, (J, parts) out."""
    scen = [scenario_from_dict(d) for d in job["scenarios"]]
    try:
        params = replace(default_params(), **job["overrides"])
    except (ConfigError, ValueError) as exc:
        return float("inf"), {"error": str(exc)}
    return evaluate_params(params, scen, job["method"], job["seeds_per_scenario"], guard=job.get("guard", False))


@dataclass
class TuneResult:
    """The outcome of :func:`tune`: best and default objective (lower is better) and their parts."""

    study_name: str
    storage: str
    n_trials: int
    best_params: PlannerParams
    best_value: float
    best_parts: dict
    default_value: float
    default_parts: dict
    best_trial: int
    out: Path | None
    settings: dict = field(default_factory=dict)    #: the study's config (scenario set, guard, faults)

    def report(self) -> str:
        where = "in memory, not kept" if self.storage == "memory" else self.storage
        lines = [f"study {self.study_name!r} ({where}): {self.n_trials} complete trials"]
        if self.settings:
            lines.append(_settings(self.settings))
        lines += [f"default  J = {self.default_value:.4f}  {_parts(self.default_parts)}",
                  f"best     J = {self.best_value:.4f}  {_parts(self.best_parts)}  (trial {self.best_trial})"]
        if self.best_value < self.default_value:
            lines.append(f"best beats the defaults by {self.default_value - self.best_value:.4f}")
        else:
            lines.append("no trial beat the defaults (trial 0): the defaults are kept. With few trials the "
                         "sampler has not left its random start-up; the defaults were searched on the paper "
                         "scenario (docs/parameters.md), and a random draw of every searched field rarely beats "
                         "them on success rate, the first term.")
        if self.out:
            lines.append(f"wrote {self.out}")
        return "\n".join(lines)


def _settings(c: dict) -> str:
    """One line of a study's config: its scenario set and how the episodes run."""
    steps = "" if c.get("max_steps") is None else f", max_steps {c['max_steps']}"
    return (f"scenarios: {c.get('scenario', 'paper')} + {c['n_random']} random (seed {c['seed']}, noise {c['noise_mN']:g} mN, "
            f"quantum {c['quantum_mN']:g} mN, faults {c['faults']}){steps}, method {c['method']}, "
            f"{c['seeds_per_scenario']} seed(s) each, guard {'on' if c['guard'] else 'off'}")


def _digest(scenario: Scenario) -> str:
    """A scenario's fingerprint (its validated content, not its file's bytes): a study resumed
    with an edited scenario file is refused."""
    text = json.dumps(scenario.to_dict(), sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


#: A study's config keys as the options that set them.
_OPTION = {"n_random": "--scenarios", "seed": "--seed", "method": "--method", "max_steps": "--max-steps",
           "seeds_per_scenario": "--seeds-per-scenario", "guard": "--guard", "faults": "--faults",
           "noise_mN": "--noise", "quantum_mN": "--quantum", "scenario": "--scenario",
           "scenario_sha256": "the --scenario file's content"}


def _differences(was: dict, now: dict) -> str:
    """What differs between a study's stored config and this run's, in the options' names."""
    out = []
    for key in [*was, *(k for k in now if k not in was)]:
        a, b = was.get(key, "(none)"), now.get(key, "(none)")
        if a != b:
            name = _OPTION.get(key, key)
            out.append(f"{name} was {a}, now {b}" if key != "scenario_sha256" else f"{name} changed")
    return ", ".join(out) or "(none)"


def _levels(base: Scenario | None, noise_mN, quantum_mN) -> tuple:
    """The reading noise and counts (mN) of a study's random episodes: as given (checked by
    :func:`_check_settings`), else as :func:`comanip.evaluate.evaluation_levels` gives them, a
    study's one level 0.5 mN where there is no base scenario."""
    (own_noise,), own_quantum = evaluation_levels(base, None if base is not None else 0.5)
    return (own_noise if noise_mN is None else noise_mN), (own_quantum if quantum_mN is None else quantum_mN)


def _check_base(base: Scenario | None, guard: bool) -> None:
    """One ``ConfigError`` line for a ``--scenario`` that cannot be tuned unguarded: one whose
    sensor drops readings (an unguarded planner refuses a missing reading)."""
    if base is not None and not guard and (base.sensor.dropout_rate > 0 or base.faults.dropout_steps > 0):
        raise ConfigError(f"--scenario {base.name}: its sensor drops readings ([sensor] dropout_rate or "
                          "[faults] dropout_steps), which needs --guard: without the guard the planners "
                          "refuse a missing reading and every trial stops")


def _check_settings(noise_mN: float, quantum_mN: float, faults: str, guard: bool) -> None:
    """One ``ConfigError`` line for a scenario setting ``tune`` cannot run with."""
    if faults not in FAULTS:
        raise ConfigError(f"--faults must be one of {', '.join(FAULTS)}, got {faults!r}")
    for name, value in (("--noise", noise_mN), ("--quantum", quantum_mN)):
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
            raise ConfigError(f"{name} must be finite and >= 0 mN, got {value!r}")
    if faults != "none" and not guard:
        raise ConfigError(f"--faults {faults} needs --guard: without the guard the planners refuse a "
                          "dropout's missing readings and every trial stops")


def _parts(p: dict) -> str:
    if "error" in p:
        return p["error"]
    return (f"success {p.get('success_rate', float('nan')):.3f}, peak/Fm {p.get('peak_over_limit', float('nan')):.4f}, "
            f"steps/budget {p.get('steps_over_budget', float('nan')):.4f}")


def _recover_stale(study) -> int:
    """Mark trials left RUNNING by a dead process as failed and queue their parameters again."""
    from optuna.trial import TrialState
    stale = study.get_trials(deepcopy=False, states=(TrialState.RUNNING,))
    storage = study._storage
    for t in stale:
        storage.set_trial_state_values(t._trial_id, TrialState.FAIL)
        if t.params:
            study.enqueue_trial(t.params, user_attrs={"requeued_from": t.number}, skip_if_exists=False)
    return len(stale)


def _open_study(optuna, storage: str | None, **kw):
    """``optuna.create_study`` with one-line errors; the folder of a SQLite file is made first."""
    from sqlalchemy.engine import make_url
    from sqlalchemy.exc import SQLAlchemyError
    try:
        url = make_url(storage) if isinstance(storage, str) else None
        if url is not None and url.get_backend_name() == "sqlite" and url.database not in (None, "", ":memory:") \
                and not url.database.startswith("file:"):
            Path(url.database).parent.mkdir(parents=True, exist_ok=True)
        return optuna.create_study(storage=storage, **kw)
    except (SQLAlchemyError, OSError, ImportError) as exc:     # ImportError: the URL's database driver
        reason = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise ConfigError(f"--storage {storage}: cannot open it ({reason})") from None


def tune(trials: int = 100, storage: str | None = "sqlite:///comanip-tune.db", study_name: str = "comanip",
         n_random: int = 20, seed: int = 0, method: str = "proposed", max_steps: int | None = None,
         seeds_per_scenario: int = 1, scheduler: str | None = None, workers: int | None = None,
         out: str | Path | None = None, progress: bool = True, sampler_seed: int | None = None,
         guard: bool = False, faults: str = "none", noise_mN: float | None = None,
         quantum_mN: float | None = None, scenario: str | Scenario | None = None) -> TuneResult:
    """Run (or resume) an Optuna study until it holds ``trials`` finished trials.

    ``storage``: any Optuna storage URL (None: in memory). ``scenario``/``n_random``/``seed``/
    ``noise_mN``/``quantum_mN``/``faults``: the scenario set (:func:`tuning_scenarios`;
    ``scenario`` None: "paper"; ``noise_mN`` and ``quantum_mN`` default to the scenario's own
    sensor, or 0.5 mN and a Nano-43's counts for "paper"'s evaluate episodes; ``faults="mild"``
    needs ``guard``); ``max_steps`` caps every episode; ``guard``: every episode with the
    safety guard. All of them are the study's: a resume with others is refused.
    ``workers``/``scheduler``: as :func:`comanip.executors.get_executor`; that many
    trials are evaluated at a time. ``out``: write the best parameters there.
    """
    try:
        import optuna
    except ImportError:
        raise ImportError("comanip tune needs optuna: install the extra 'tune' (pip install -e '.[tune]' in a checkout)") from None
    from optuna.trial import TrialState

    from comanip.executors import get_executor, progress_bar

    try:
        method = canonical_method(method)              # "paper" is "proposed"
    except ValueError as e:
        raise ConfigError(f"tune: {e}") from None
    guard = bool(guard)
    base = None if scenario is None else as_scenario(scenario)
    noise_mN, quantum_mN = _levels(base, noise_mN, quantum_mN)
    _check_base(base, guard)
    _check_settings(noise_mN, quantum_mN, faults, guard)
    noise_mN, quantum_mN = float(noise_mN), float(quantum_mN)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    scenarios = tuning_scenarios(n_random, seed, base=base, max_steps=max_steps, noise_mN=noise_mN,
                                 quantum_mN=quantum_mN, faults=faults)
    space = search_space(method)
    # the sampler takes a 32-bit seed
    sampler = optuna.samplers.TPESampler(seed=(sampler_seed if sampler_seed is not None else seed) % 2 ** 32,
                                         n_startup_trials=min(20, max(trials // 5, 5)))
    study = _open_study(optuna, storage, study_name=study_name, direction="minimize", sampler=sampler,
                        load_if_exists=True)
    config = {"n_random": n_random, "seed": seed, "method": method, "max_steps": max_steps,
              "seeds_per_scenario": seeds_per_scenario, "guard": guard, "faults": faults,
              "noise_mN": noise_mN, "quantum_mN": quantum_mN}
    if base is not None:              # a study of "paper" keeps the config it always had
        config["scenario"] = base.name
        config["scenario_sha256"] = _digest(base)
    if "config" in study.user_attrs and study.user_attrs["config"] != config:
        raise ConfigError(f"study {study_name!r} was run with other settings: "
                          f"{_differences(study.user_attrs['config'], config)}; use another --study")
    study.set_user_attr("config", config)
    _recover_stale(study)
    if not study.get_trials(deepcopy=False):
        defaults = default_params()
        flat = {f"{sec}.{k}": v for sec, rec in (("leader", defaults.leader), ("follower", defaults.follower))
                for k, v in record_to_dict(rec).items()}
        study.enqueue_trial({k: flat[k] for k in space}, user_attrs={"defaults": True})

    def finished() -> int:
        return len(study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)))

    scen_dicts = [s.to_dict() for s in scenarios]
    executor = get_executor(scheduler, workers)
    per_round = max(int(getattr(executor, "workers", 1) or 1), 1)      # trials evaluated at a time
    t0 = time.perf_counter()
    failed = 0
    try:
        with progress_bar(total=trials, initial=min(finished(), trials), desc=f"tune {study_name}",
                          progress=progress) as bar:
            while finished() < trials:
                n = min(per_round, trials - finished())
                asked = [study.ask() for _ in range(n)]
                jobs = [{"overrides": suggest(t, space), "scenarios": scen_dicts, "method": method,
                         "seeds_per_scenario": seeds_per_scenario, "guard": guard} for t in asked]
                for i, (value, parts) in executor.map(_evaluate_job, jobs, progress=False):
                    for key, v in parts.items():
                        asked[i].set_user_attr(key, v)
                    if math.isfinite(value):
                        study.tell(asked[i], value)
                        bar.update(1)
                    else:
                        study.tell(asked[i], state=TrialState.FAIL)
                        failed += 1
                if failed > trials:
                    raise RuntimeError(f"tune: {failed} trials failed (see the study's user attrs 'error')")
    finally:
        executor.close()
    elapsed = time.perf_counter() - t0
    study.set_user_attr("last_run_s", elapsed)

    done = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    best = study.best_trial
    default_trial = next((t for t in done if t.user_attrs.get("defaults")), None)
    if default_trial is None:
        dv, dp = evaluate_params(default_params(), scenarios, method, seeds_per_scenario, guard=guard)
    else:
        dv, dp = default_trial.value, dict(default_trial.user_attrs)
    best_params = replace(default_params(), **{k: v for k, v in best.params.items()})
    path = None
    if out is not None:
        path = Path(out)
        header = (f"Written by `comanip tune`: study {study_name!r}, {len(done)} trials, best trial {best.number}\n"
                  f"objective J = {best.value:.6g} (defaults: {dv:.6g}); {_settings(config)}")
        text = params_to_toml(best_params, header)
        meta = {"study": study_name, "best_trial": best.number, "objective": best.value,
                "default_objective": dv, "trials": len(done), "method": method, "scenarios": n_random,
                "seed": seed, "seeds_per_scenario": seeds_per_scenario, "noise_mN": noise_mN,
                "quantum_mN": quantum_mN, "faults": faults, "guard": guard}
        if base is not None:
            meta["scenario"] = base.name
        if max_steps is not None:
            meta["max_steps"] = int(max_steps)
        text += "\n[meta]\n" + "".join(f"{k} = {_toml_value(v)}\n" for k, v in meta.items())
        with atomic_path(path) as tmp:     # a kill, or a file that does not read back, keeps the old one
            tmp.write_text(text)
            load_params(tmp)
    shown = "memory" if storage is None else str(storage)
    return TuneResult(study_name=study_name, storage=shown, n_trials=len(done), best_params=best_params,
                      best_value=best.value, best_parts=dict(best.user_attrs), default_value=dv,
                      default_parts=dp, best_trial=best.number, out=path, settings=dict(config))


def _toml_value(v) -> str:
    """A TOML scalar: a string in JSON's escapes (a subset of TOML's basic string), a bool, a number."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    return repr(v)


# -- the CLI ---------------------------------------------------------------------------------
def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--trials", type=int, default=100,
                        help="total finished trials wanted (resume continues to it; default 100)")
    parser.add_argument("--storage", default="sqlite:///comanip-tune.db",
                        help="Optuna storage URL (default: sqlite:///comanip-tune.db; 'memory': none)")
    parser.add_argument("--study", default="comanip", help="study name in the storage (default comanip)")
    parser.add_argument("--scenario", default=None, metavar="NAME|FILE",
                        help="tune for this scenario (your wire, sensor and arms), with the random episodes drawn "
                             "around it as evaluate --scenario does (default: paper, and evaluate's own episodes)")
    parser.add_argument("--scenarios", type=int, default=20,
                        help="random episodes besides the scenario itself (default 20)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the random scenarios and the sampler (default 0)")
    parser.add_argument("--seeds-per-scenario", type=int, default=1, help="noise seeds per scenario (default 1)")
    from comanip.commands._common import add_method_argument
    add_method_argument(parser, "the method tuned")
    parser.add_argument("--max-steps", type=int, default=None, help="cap of every episode (default: scenario's)")
    parser.add_argument("--guard", action="store_true",
                        help="tune with the safety guard on in every episode (as comanip evaluate --guard)")
    parser.add_argument("--faults", default="none", metavar="none|mild",
                        help="mild: one random fault in each random episode, as comanip evaluate (needs --guard)")
    parser.add_argument("--noise", default=None, metavar="MN",
                        help="reading noise of the random episodes, mN per axis before rounding "
                             "(default 0.5; with --scenario, its sensor's)")
    parser.add_argument("--quantum", default=None, metavar="MN",
                        help="sensor count of the random episodes in mN "
                             "(default: Nano-43, 7.8125; with --scenario, its sensor's; 0: none)")
    parser.add_argument("--workers", type=int, default=None, help="trials at a time (local processes; 1: serial)")
    parser.add_argument("--scheduler", default=None, help="Dask scheduler address tcp://host:port")
    parser.add_argument("--out", default=None, help="parameter file to write (default: tuned-<study>.toml)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def _check_writable(path: Path) -> None:
    """Fail now, not after the trials, if the parameter file cannot be written at ``path``
    (its folder is made if need be)."""
    if path.is_dir():
        raise ConfigError(f"--out {path}: is a folder, not a file")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise ConfigError(f"--out {path}: cannot write there ({exc.strerror or exc})") from None


#: The most trials a study runs, random scenarios it draws and noise seeds a scenario gets; a
#: trial's batch (scenarios x seeds) is at most TRIAL_EPISODES_MAX episodes.
TRIALS_MAX, SCENARIOS_MAX, SEEDS_PER_SCENARIO_MAX, TRIAL_EPISODES_MAX = 100_000, 100_000, 10_000, 1_000_000


def run(args: argparse.Namespace) -> int:
    from comanip.config import MAX_STEPS, check_seed
    from comanip.executors import check_workers
    for name, value, least, most in (("--trials", args.trials, 1, TRIALS_MAX),
                                     ("--scenarios", args.scenarios, 0, SCENARIOS_MAX),
                                     ("--seeds-per-scenario", args.seeds_per_scenario, 1, SEEDS_PER_SCENARIO_MAX),
                                     ("--max-steps", args.max_steps, 1, MAX_STEPS)):
        if value is not None and not least <= value <= most:
            raise ConfigError(f"{name} must be within {least}..{most:,}, got {value}")
    if (args.scenarios + 1) * args.seeds_per_scenario > TRIAL_EPISODES_MAX:
        raise ConfigError(f"--scenarios and --seeds-per-scenario: a trial would run ({args.scenarios} + 1) x "
                          f"{args.seeds_per_scenario} episodes, more than {TRIAL_EPISODES_MAX:,}")
    check_seed("--seed", args.seed)
    check_workers(args.workers)
    base = load_scenario(args.scenario) if args.scenario is not None else None
    noise = None if args.noise is None else _mN("--noise", args.noise)
    quantum = None if args.quantum is None else _mN("--quantum", args.quantum)
    _check_base(base, args.guard)
    _check_settings(*_levels(base, noise, quantum), args.faults, args.guard)
    storage = None if args.storage in ("memory", "") else args.storage
    out = args.out or f"tuned-{args.study}.toml"
    _check_writable(Path(out))
    res = tune(trials=args.trials, storage=storage, study_name=args.study, n_random=args.scenarios,
               seed=args.seed, method=args.method, max_steps=args.max_steps,
               seeds_per_scenario=args.seeds_per_scenario, scheduler=args.scheduler, workers=args.workers,
               out=out, progress=not args.no_progress, guard=args.guard, faults=args.faults,
               noise_mN=noise, quantum_mN=quantum, scenario=base)
    print(res.report())
    return 0


def _mN(name: str, text) -> float:
    """A force option's value as a float (parsed here, not by argparse, so that a bad one is
    one line): finite and >= 0 is checked by :func:`_check_settings`."""
    try:
        return float(text)
    except (TypeError, ValueError):
        raise ConfigError(f"{name} must be a number of mN, got {text!r}") from None
