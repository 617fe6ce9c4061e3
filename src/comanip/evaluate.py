"""``comanip evaluate``: Monte Carlo evaluation of every method over random episodes.

Episode ``i`` is drawn from ``--seed`` alone (start force, goal, desired force, the
bench's seed and, with ``--faults``, a fault), and every method runs the *same*
episode at every noise level, so the methods are compared pairwise. The noise level
is the standard deviation (mN per axis) of one reading *before rounding*: the
sensor samples at 1000 Hz, the planners step at 20 Hz (50 samples a reading), so
each sample has ``level * sqrt(50)`` of noise, and every sample is rounded to
Nano-43 counts (``--quantum``, 7.8125 mN). The column ``reading_noise_mN`` gives
the resulting error of a reading, rounding included.

The episodes run in chunks (one method and noise level, up to :data:`CHUNK_MAX`
episode indices), each chunk one :func:`comanip.batch.run_batch`: one chunk a process on
``--workers`` local processes (default: one a core) or a Dask cluster (``--scheduler``),
or, with ``--workers 1``, in this process on a thread a core. Every record is the one
:func:`run_one` (one :func:`comanip.episode.run_episode`) gives for that episode.

Results are appended to ``<out>/episodes.jsonl`` one line per episode as each chunk
finishes (flushed line by line, never rewritten during a run), so a killed run keeps
every episode it finished (it loses at most the chunks that were running); ``--resume``
skips the episodes already there, dropping a last line cut by the kill (the log is then
compacted through a temporary file and a rename). A run without ``--resume`` refuses
a folder that holds results, unless ``--overwrite``. The summary table (one row per
method and noise level) is printed and written to ``summary.csv``, ``summary.json`` and
``summary.png``; every file but the log is written whole (:mod:`comanip.files`).
"""

from __future__ import annotations

import argparse
import csv
import functools
import json
import math
import os
import tempfile
from pathlib import Path

import numpy as np

from comanip.files import atomic_path, save_figure, write_text

__all__ = ["random_scenario", "run_one", "run_chunk", "evaluate", "evaluation_levels", "scenario_levels", "read_episodes",
           "summarise", "add_arguments", "run"]

SAMPLE_RATE_HZ = 1000.0
PLANNING_RATE_HZ = 20.0
NANO43_QUANTUM_MN = 1000.0 / 128.0
METHOD_ALIASES = {"paper": "proposed", "proposed": "proposed", "robust": "robust",
                  "comparative": "comparative"}
#: The most random episodes an evaluation runs, over every method and level (``--episodes``
#: times both): its list of jobs is held, about half a KB an episode.
EPISODES_MAX = 1_000_000
#: The most episodes a chunk of an evaluation runs (one run_batch); smaller for short runs.
CHUNK_MAX = 100


def _unit(rng) -> np.ndarray:
    v = rng.standard_normal(3)
    return v / np.linalg.norm(v)


def _tilt(u: np.ndarray, angle: float, rng) -> np.ndarray:
    """A unit vector at ``angle`` (rad) from ``u``, in a random plane."""
    w = np.cross(u, _unit(rng))
    w /= np.linalg.norm(w)
    return math.cos(angle) * u + math.sin(angle) * w


def random_scenario(seed: int, index: int, noise_mN: float, quantum_mN: float = NANO43_QUANTUM_MN,
                    faults: str = "none", around=None, stage_resolution_um: float | None = None,
                    belief_stiffness: float = 1.0, belief_length: float = 1.0):
    """Episode ``index`` of an evaluation seeded by ``seed``, at reading noise ``noise_mN`` (mN).

    ``around`` (a scenario's name or path, or a ``Scenario``; default: none): the episode is
    drawn around that scenario instead (:func:`_around`), its arms, wire, sensor and
    ``[scale]`` kept.

    ``stage_resolution_um`` (default: the scenario's) sets both stages' resolution (um); the
    goals are drawn at random, so they lie off any stage grid. ``belief_stiffness`` and
    ``belief_length`` are what the planners and guards are told of the wire, as factors on its
    true stiffness and natural length (the scenario's ``[belief]``); the bench keeps the truth.

    Geometry (identical at every noise level): the paper's wire and limits; a start
    force of 30-150 mN in a random direction; a goal 20-800 um from the leader's start
    in a random direction; a desired force of 40-150 mN within 25 deg of the start
    force's direction. ``faults="mild"`` adds one random fault to each episode
    (missed stage steps, spikes, a blocked or reversing leader, a short dropout).
    """
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), int(index)]))
    if around is not None:
        s, kind = _around(around, rng, noise_mN, quantum_mN, faults)
        return _bench_and_belief(s, stage_resolution_um, belief_stiffness, belief_length), kind
    u0 = _unit(rng)
    f0 = rng.uniform(30.0, 150.0) * u0
    goal = rng.uniform(20.0, 800.0) * _unit(rng)
    fd = rng.uniform(40.0, 150.0) * _tilt(u0, rng.uniform(0.0, math.radians(25.0)), rng)
    bench_seed = int(rng.integers(0, 2**31 - 1))
    n = int(round(SAMPLE_RATE_HZ / PLANNING_RATE_HZ))
    over = {
        "leader.goal_um": goal.tolist(), "follower.desired_force_mN": fd.tolist(),
        "follower.initial_force_mN": f0.tolist(), "follower.frame_offset_um": [0.0, 0.0, 0.0],
        "sensor.noise_mN": float(noise_mN) * math.sqrt(n), "sensor.quantum_mN": float(quantum_mN),
        "sensor.sample_rate_hz": SAMPLE_RATE_HZ, "sensor.planning_rate_hz": PLANNING_RATE_HZ,
        "seed": bench_seed, "max_steps": 1500,
    }
    kind, fault = _fault(rng, faults, spike_mN=300.0)
    s = _paper_scenario().with_overrides(**over, **fault)
    return _bench_and_belief(s, stage_resolution_um, belief_stiffness, belief_length), kind


def _bench_and_belief(s, stage_resolution_um, belief_stiffness, belief_length):
    """``s`` with its stages' resolution (um) and the planners' belief of the wire (factors on
    the truth) set as :func:`random_scenario` says; ``s`` itself when nothing is to change."""
    over = {}
    if stage_resolution_um is not None:
        over["stage.resolution_um"] = float(stage_resolution_um)
    if belief_stiffness != 1.0:
        over["belief.stiffness"] = s.wire.stiffness * float(belief_stiffness)
    if belief_length != 1.0:
        over["belief.natural_length"] = s.wire.natural_length * float(belief_length)
    return s.with_overrides(**over) if over else s


def _bench_keys(job: dict) -> dict:
    """A job's stage resolution and belief, as :func:`random_scenario` takes them."""
    return {"stage_resolution_um": job.get("resolution"), "belief_stiffness": job.get("belief_stiffness", 1.0),
            "belief_length": job.get("belief_length", 1.0)}


def _around(name, rng, noise_mN: float, quantum_mN: float, faults: str):
    """An episode drawn around the scenario ``name`` (a name, a path or a ``Scenario``): its
    start force turned by up to 20 deg and 0.6-1.4 times as large, its goal 0.3-1.2 times as
    far and turned by up to 25 deg, its desired force turned by up to 15 deg and 0.7-1.3 times
    as large (each below the force limit), its sensor's reading noise ``noise_mN`` (mN, the
    scenario's samples a reading) and counts ``quantum_mN`` (mN); ``faults="mild"`` as for the
    paper's, spikes scaled by its ``[scale]``."""
    base = _scenario(name)
    cap = 0.8 * base.max_force_mN
    f0, fd = (np.asarray(v, float) for v in (base.follower.initial_force_mN, base.follower.desired_force_mN))
    start, goal = np.asarray(base.leader.start_um, float), np.asarray(base.leader.goal_um, float)
    f0 = min(np.linalg.norm(f0) * rng.uniform(0.6, 1.4), cap) * _tilt(f0 / np.linalg.norm(f0),
                                                                      rng.uniform(0.0, math.radians(20.0)), rng)
    way = goal - start
    goal = start + np.linalg.norm(way) * rng.uniform(0.3, 1.2) * _tilt(way / np.linalg.norm(way),
                                                                         rng.uniform(0.0, math.radians(25.0)), rng)
    fd = min(np.linalg.norm(fd) * rng.uniform(0.7, 1.3), cap) * _tilt(fd / np.linalg.norm(fd),
                                                                      rng.uniform(0.0, math.radians(15.0)), rng)
    over = {"leader.goal_um": goal.tolist(), "follower.desired_force_mN": fd.tolist(),
            "follower.initial_force_mN": f0.tolist(), "seed": int(rng.integers(0, 2**31 - 1)),
            "sensor.noise_mN": float(noise_mN) * math.sqrt(base.sensor.samples), "sensor.quantum_mN": float(quantum_mN)}
    kind, fault = _fault(rng, faults, spike_mN=300.0 * base.force_scale)
    return base.with_overrides(**over, **fault), kind


def _fault(rng, faults: str, spike_mN: float) -> tuple[str, dict]:
    """The fault of an episode and its scenario overrides: none, or with ``faults="mild"`` one
    drawn from ``rng`` (missed stage steps, spikes of ``spike_mN`` mN, a leader blocked for 20 or
    reversing for 5 steps, or a 3-step sensor dropout, starting at step 5-59)."""
    if faults == "none":
        return "none", {}
    if faults != "mild":
        raise ValueError(f"faults must be none or mild, got {faults!r}")
    kind = ["missed", "spikes", "blocked", "reverse", "dropout"][int(rng.integers(0, 5))]
    start = int(rng.integers(5, 60))
    return kind, {
        "missed": {"faults.missed_step_rate": 0.05},
        "spikes": {"sensor.spike_rate": 0.002, "sensor.spike_mN": spike_mN},
        "blocked": {"faults.block_start": start, "faults.block_steps": 20},
        "reverse": {"faults.reverse_start": start, "faults.reverse_steps": 5},
        "dropout": {"faults.dropout_start": start, "faults.dropout_steps": 3},
    }[kind]


def _scenario(scenario):
    """A scenario given by name, by path (read once a process) or as a ``Scenario``."""
    return _load(scenario) if isinstance(scenario, (str, Path)) else scenario


@functools.lru_cache(maxsize=8)
def _load(name: str | Path):
    from comanip.scenarios import load_scenario
    return load_scenario(name)


def scenario_levels(scenario) -> tuple[float, float]:
    """The reading noise (mN per axis, before rounding) and counts (mN) of a scenario's own
    sensor (a name, a path or a ``Scenario``): the defaults of ``comanip evaluate --scenario``
    and ``comanip tune --scenario``."""
    sens = _scenario(scenario).sensor
    return float(sens.noise_mN / math.sqrt(sens.samples)), float(sens.quantum_mN)


def evaluation_levels(scenario, noise=None, quantum=None) -> tuple[tuple[float, ...], float]:
    """The reading noise levels (mN per axis, before rounding) and counts (mN) an evaluation
    runs at: those given, else ``scenario``'s own sensor's (:func:`scenario_levels`), else
    0.05, 0.5 and 2 mN in a Nano-43's counts (around the paper's set-up)."""
    own = scenario_levels(scenario) if scenario is not None else ((0.05, 0.5, 2.0), NANO43_QUANTUM_MN)
    if noise is None:
        noise = own[0]
    try:
        levels = tuple(float(n) for n in noise)           # a list, tuple, range, array, ... of levels
    except TypeError:
        levels = (float(noise),)                          # one level
    return levels, float(own[1] if quantum is None else quantum)


@functools.lru_cache(maxsize=1)
def _paper_scenario():
    """The shipped scenario ``paper`` (read once a process: a :class:`Scenario` is frozen)."""
    from comanip.scenarios import load_scenario
    return load_scenario("paper")


def run_one(job: dict) -> dict:
    """One episode (a job of the executor): a flat record of its metrics. Never raises."""
    from comanip.episode import run_episode
    scenario, kind = random_scenario(job["seed"], job["index"], job["noise"], job["quantum"], job["faults"],
                                     job.get("scenario"), **_bench_keys(job))
    rec = {"index": job["index"], "method": job["method"], "noise_mN": job["noise"], "fault": kind,
           "reading_noise_mN": scenario.sensor.reading_noise_mN, "guard": bool(job["guard"])}
    try:
        res = run_episode(scenario, METHOD_ALIASES[job["method"]], params=job.get("params"),
                          guard=job["guard"])
        m = dict(res.metrics)
        m["guard_reason"] = res.extras.get("guard_reason", "")
        m["error"] = ""
    except Exception as exc:   # recorded, not raised: one bad episode must not end the run
        m = {"success": 0.0, "error": f"{type(exc).__name__}: {exc}"}
    return _record(rec, m)


def _record(rec: dict, metrics: dict) -> dict:
    rec.update({k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in metrics.items()})
    return rec


def run_chunk(job: dict) -> list[dict]:
    """A chunk of episodes (a job of the executor): one method and noise level, the episode
    indices ``job["indices"]``, run by one :func:`comanip.batch.run_batch` on
    ``job["threads"]`` threads. Returns their records in that order, each equal to
    :func:`run_one`'s for that episode. Never raises.

    An episode that ``run_episode`` refuses (an unguarded planner given a missing reading)
    makes ``run_batch`` raise for the whole batch, so the episodes that may be refused (no
    guard, a sensor dropout) run one by one through :func:`run_one`, which records a refusal
    in that episode alone, and so do all the chunk's episodes if the batch of the others
    raises all the same.
    """
    from comanip.batch import run_batch
    episodes = [random_scenario(job["seed"], i, job["noise"], job["quantum"], job["faults"], job.get("scenario"),
                                **_bench_keys(job))
                for i in job["indices"]]
    alone = [k for k, (s, _) in enumerate(episodes) if not job["guard"] and _may_be_refused(s)]
    batched = sorted(set(range(len(episodes))) - set(alone))
    records: list = [None] * len(episodes)
    if batched:
        try:
            res = run_batch([episodes[k][0] for k in batched], METHOD_ALIASES[job["method"]],
                            params=job.get("params"), guard=job["guard"], threads=job.get("threads", 1))
        except Exception:           # refused after all: every episode on its own, as run_one does
            return _one_by_one(job, job["indices"])
        reasons = res.extras.get("guard_reason")
        for b, k in enumerate(batched):
            scenario, kind = episodes[k]
            rec = {"index": job["indices"][k], "method": job["method"], "noise_mN": job["noise"], "fault": kind,
                   "reading_noise_mN": scenario.sensor.reading_noise_mN, "guard": bool(job["guard"])}
            m = {name: float(v[b]) for name, v in res.metrics.items()}
            m["guard_reason"] = reasons[b] if reasons is not None else ""
            m["error"] = ""
            records[k] = _record(rec, m)
    if alone:
        for k, rec in zip(alone, _one_by_one(job, [job["indices"][k] for k in alone])):
            records[k] = rec
    return records


def _may_be_refused(scenario) -> bool:
    """Whether an unguarded episode of ``scenario`` may hand a planner a missing reading."""
    return scenario.faults.dropout_steps > 0 or scenario.sensor.dropout_rate > 0


def _one_by_one(job: dict, indices: list[int]) -> list[dict]:
    """:func:`run_one` on the episodes ``indices`` of the chunk ``job``, ``job["threads"]`` at once."""
    singles = [{**job, "index": i} for i in indices]
    threads = max(1, min(int(job.get("threads", 1)), len(singles)))
    if threads == 1:
        return [run_one(j) for j in singles]
    from concurrent.futures import ThreadPoolExecutor
    with ThreadPoolExecutor(threads) as pool:
        return list(pool.map(run_one, singles))


def _chunks(todo: list[dict], methods, noise, parallel: int) -> list[dict]:
    """The chunks of the episodes ``todo``: one method and noise level, up to :data:`CHUNK_MAX`
    indices each, and at least 8 chunks for each of the ``parallel`` that run at once (so that
    they all stay busy and the progress moves); ordered by episode index, then level and method,
    as the episodes were, so that a run killed midway has every method at every level as far."""
    if not todo:
        return []
    size = max(1, min(CHUNK_MAX, math.ceil(len(todo) / (8 * max(1, parallel)))))
    groups: dict[tuple, tuple[dict, list[int]]] = {}
    for j in todo:
        groups.setdefault((j["noise"], j["method"]), ({k: v for k, v in j.items() if k != "index"}, []))[1].append(
            j["index"])
    order = {(float(n), m): (a, b) for a, n in enumerate(noise) for b, m in enumerate(methods)}
    chunks = []
    for key, (common, indices) in groups.items():
        indices.sort()
        for c, lo in enumerate(range(0, len(indices), size)):
            chunks.append(((c, *order[key]), {**common, "indices": indices[lo:lo + size]}))
    return [job for _, job in sorted(chunks, key=lambda t: t[0])]


def _executor(scheduler: str | None, workers: int | None):
    """The executor of an evaluation, the threads of each chunk and how many chunks run at once:
    one chunk a process, single-threaded so that the cores are not oversubscribed (local
    processes, by default one a core, or a Dask cluster); with ``--workers 1`` every chunk in
    this process, on a thread a core."""
    from comanip.executors import SerialExecutor, cores, get_executor
    ex = get_executor(scheduler, workers)
    if type(ex) is SerialExecutor:
        return ex, cores(), 1
    return ex, 1, max(1, int(ex.workers))


def _key(rec) -> tuple:
    return (int(rec["index"]), rec["method"], float(rec["noise_mN"]))


def read_episodes(path: str | Path) -> tuple[list[dict], int]:
    """The whole records of an episodes log, in order, and how many lines were dropped.

    A line that is not a JSON record of an episode (the last one, cut by a kill; NUL
    bytes left by a crash) is dropped, never raised; so is a repeat of an episode
    already read. A missing file is an empty log.
    """
    try:
        data = Path(path).read_bytes()
    except FileNotFoundError:
        return [], 0
    records, seen, dropped = [], set(), 0
    for line in data.split(b"\n"):
        if not line.strip():
            continue
        try:
            rec = json.loads(line.decode("utf-8"))   # not json's guess of UTF-16/32 from NUL bytes
            key = _key(rec)
        except (ValueError, TypeError, KeyError):   # JSONDecodeError and UnicodeDecodeError are ValueErrors
            dropped += 1
            continue
        if key in seen:
            dropped += 1
            continue
        seen.add(key)
        records.append(rec)
    return records, dropped


def _ends_with_newline(path: Path) -> bool:
    with path.open("rb") as fh:
        fh.seek(-1, os.SEEK_END)
        return fh.read(1) == b"\n"


def _prepare_out(out: Path) -> None:
    """Make ``out`` and check that files can be created in it, before any episode runs."""
    from comanip.config import ConfigError
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out}: is a file, not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".write-test.", dir=out)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise ConfigError(f"--out {out}: cannot write there ({exc.strerror or exc})") from None


def _read_config(path: Path) -> dict | None:
    """The options of the evaluation in ``path`` (``config.json``), or None if there is none."""
    from comanip.config import ConfigError
    try:
        before = json.loads(path.read_bytes())
    except FileNotFoundError:
        return None
    except ValueError:
        before = None
    if not isinstance(before, dict):
        raise ConfigError(f"--resume: {path} is damaged (not a JSON object); delete it to resume with "
                          "these options, or use another --out")
    return before


def evaluate(episodes: int = 100, noise=None, methods=("paper", "robust", "comparative"),
             seed: int = 0, guard: bool = False, params=None, out: str | Path = "evaluation",
             faults: str = "none", quantum: float | None = None, workers: int | None = None,
             scheduler: str | None = None, resume: bool = False, progress: bool = True,
             overwrite: bool = False, scenario: str | None = None, stage_resolution_um: float | None = None,
             belief_stiffness: float = 1.0, belief_length: float = 1.0) -> list[dict]:
    """Run (or resume) an evaluation; return the summary rows (also written to ``out``).

    ``noise`` (mN per axis, before rounding; a level or several) and ``quantum`` (mN, the
    counts a reading is rounded to): by default the levels of ``scenario``'s own sensor
    (:func:`scenario_levels`), else 0.05, 0.5 and 2 mN in a Nano-43's counts.

    ``scenario`` (a name or path): draw the episodes around it (:func:`random_scenario`'s
    ``around``) instead of around the paper's. ``stage_resolution_um`` (um; default the
    scenario's), ``belief_stiffness`` and ``belief_length`` (what the planners are told, as
    factors on the bench's true wire): as :func:`random_scenario` takes them; every row of the
    summary says them.

    ``out`` must not hold results already unless ``resume`` (continue them: the same
    options are required) or ``overwrite`` (start again, deleting them).
    """
    from comanip.config import ConfigError, record_to_dict
    from comanip.executors import cores, progress_bar
    from comanip.planners.params import load_params
    out = Path(out)
    log = out / "episodes.jsonl"
    for m in methods:
        if m not in METHOD_ALIASES:
            raise ValueError(f"unknown method {m!r} (known: paper, robust, comparative)")
    noise, quantum = evaluation_levels(scenario, noise, quantum)
    if episodes * len(noise) * len(methods) > EPISODES_MAX:
        raise ConfigError(f"--episodes {episodes} x {len(noise)} noise level(s) x {len(methods)} method(s) is more "
                          f"than the {EPISODES_MAX:,} episodes an evaluation runs")
    p = load_params(params) if params is not None else None
    _prepare_out(out)
    # What the episodes depend on besides (index, method, noise): a resume must match it.
    config = json.loads(json.dumps({"seed": int(seed), "guard": bool(guard), "faults": faults,
                                    "quantum_mN": float(quantum), "params": record_to_dict(load_params(p))}))
    if scenario is not None:
        _scenario(scenario)                             # a bad name fails before any write
        config["scenario"] = str(scenario)
    bench = {"resolution": None if stage_resolution_um is None else float(stage_resolution_um),
             "belief_stiffness": float(belief_stiffness), "belief_length": float(belief_length)}
    if bench != {"resolution": None, "belief_stiffness": 1.0, "belief_length": 1.0}:
        config.update({"stage_resolution_um": bench["resolution"], "belief_stiffness": bench["belief_stiffness"],
                       "belief_length": bench["belief_length"]})
    config_path = out / "config.json"
    done: dict[tuple, dict] = {}
    if resume:
        before = _read_config(config_path) if log.exists() else None
        if before is not None and before != config:
            changed = sorted(k for k in config if before.get(k) != config[k])
            raise ConfigError(f"--resume: {out} holds an evaluation with other {', '.join(changed)}; "
                              "use another --out or the same options")
        records, dropped = read_episodes(log)
        done = {_key(r): r for r in records}
        if dropped or (records and not _ends_with_newline(log)):
            # whole records only, so that appending stays valid JSONL; a kill here leaves the old log
            write_text(log, "".join(json.dumps(r) + "\n" for r in records))
    elif log.exists() and log.stat().st_size and not overwrite:
        raise ConfigError(f"--out {out} already holds results ({log.name}): pass --resume to continue them, "
                          "--overwrite to replace them, or choose another --out")
    jobs = [{"index": i, "method": m, "noise": float(n), "seed": int(seed), "guard": bool(guard),
             "params": p, "faults": faults, "quantum": float(quantum), "scenario": scenario, **bench}
            for i in range(episodes) for n in noise for m in methods]
    todo = [j for j in jobs if (j["index"], j["method"], j["noise"]) not in done]
    # a bad --scheduler fails before any write
    # no more processes than episodes to run
    ex, threads, parallel = _executor(scheduler, min(workers or cores(), len(todo))) if todo else (None, 1, 1)
    try:
        write_text(config_path, json.dumps(config, indent=2))
        if not resume:
            write_text(log, "")                                  # --overwrite: a new, empty log
        if todo:
            chunks = [{**c, "threads": threads} for c in _chunks(todo, methods, noise, parallel)]
            # append-only: a kill loses at most the chunks running
            with log.open("a") as fh, progress_bar(total=len(todo), desc="episodes", progress=progress) as bar:
                for _, recs in ex.map(run_chunk, chunks, desc="episodes", progress=False):
                    for rec in recs:
                        fh.write(json.dumps(rec) + "\n")
                        fh.flush()
                        done[_key(rec)] = rec
                    bar.update(len(recs))
    finally:
        if ex is not None:
            ex.close()
    wanted = {(j["index"], j["method"], j["noise"]) for j in jobs}
    rows = summarise([r for k, r in done.items() if k in wanted], methods, noise)
    resolution = (stage_resolution_um if stage_resolution_um is not None
                  else _scenario(scenario or "paper").stage.resolution_um)
    for row in rows:
        row.update({"stage_resolution_um": float(resolution), "belief_stiffness": float(belief_stiffness),
                    "belief_length": float(belief_length)})
    _write_summary(rows, out)
    _draw_summary(rows, out, (f"around {scenario}: " if scenario else "") + f"{episodes} random episodes a method and level, seed {seed}"
                  + (", guard" if guard else "") + ("" if faults == "none" else f", faults {faults}")
                  + (f", counts of {quantum:g} mN" if quantum > 0 else ", no counts")
                  + f", {resolution:g} um stages"
                  + ("" if belief_stiffness == 1.0 else f", K told x{belief_stiffness:g}")
                  + ("" if belief_length == 1.0 else f", l0 told x{belief_length:g}"), scenario)
    return rows


def _draw_summary(rows: list[dict], out: Path, title: str, scenario: str | None = None) -> None:
    """``out/summary.png``: :func:`comanip.figures.evaluation_figure` of the rows."""
    if not rows:
        return
    import matplotlib.pyplot as plt

    from comanip.figures import evaluation_figure
    from comanip.scenarios import load_scenario
    fig = evaluation_figure(rows, max_force_mN=load_scenario(scenario or "paper").max_force_mN, title=title)
    save_figure(fig, out / "summary.png", dpi=100)
    plt.close(fig)


def _pct(values, q):
    return float(np.percentile(values, q)) if len(values) else float("nan")


def summarise(records: list[dict], methods, noise) -> list[dict]:
    """One row per method and noise level: success rate, peak force p50/p95/max (mN), and counts."""
    rows = []
    for n in noise:
        for m in methods:
            rs = [r for r in records if r["method"] == m and float(r["noise_mN"]) == float(n)]
            if not rs:
                continue
            peak = [r["peak_force_mN"] for r in rs if r.get("peak_force_mN") is not None]
            steps = [r["done_step"] for r in rs if r.get("done_step") is not None]
            g = lambda key: sum(float(r.get(key) or 0.0) for r in rs)
            rows.append({
                "method": m, "noise_mN": float(n),
                "reading_noise_mN": round(float(np.mean([r["reading_noise_mN"] for r in rs])), 3),
                "episodes": len(rs), "success_rate": g("success") / len(rs),
                "peak_p50_mN": _pct(peak, 50), "peak_p95_mN": _pct(peak, 95),
                "peak_max_mN": max(peak) if peak else float("nan"),
                "steps_to_done_p50": _pct(steps, 50), "not_done": len(rs) - len(steps),
                "slack_events": g("slack_events"),
                "limit_violations": sum(1 for r in rs if (r.get("over_limit_steps") or 0) > 0),
                # records written before the rename call the held steps guard_stops
                "guard_held_steps": sum(float(r.get("guard_held_steps", r.get("guard_stops")) or 0.0) for r in rs),
                "guard_stopped_episodes": g("guard_stopped"),
                "errors": sum(1 for r in rs if r.get("error")),
            })
    return rows


def _write_summary(rows: list[dict], out: Path) -> None:
    if not rows:
        return
    with atomic_path(out / "summary.csv") as tmp, tmp.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    # NaN (no episode done: no median of its steps) is written as null, which JSON has.
    clean = [{k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in r.items()} for r in rows]
    write_text(out / "summary.json", json.dumps(clean, indent=2, allow_nan=False))


#: The columns :func:`format_table` prints, in order; those that count (episodes, steps,
#: events) print as whole numbers.
TABLE_COLUMNS = ("method", "noise_mN", "reading_noise_mN", "stage_resolution_um", "episodes", "success_rate",
                 "peak_p50_mN", "peak_p95_mN", "peak_max_mN", "steps_to_done_p50", "not_done", "slack_events",
                 "limit_violations", "guard_held_steps", "guard_stopped_episodes", "errors")
_COUNTS = ("episodes", "steps_to_done_p50", "not_done", "slack_events", "limit_violations", "guard_held_steps",
           "guard_stopped_episodes", "errors")
TABLE_NOTE = ("success_rate: the share of episodes that succeeded; peaks in mN over the episodes; "
              "steps_to_done_p50: the median over the episodes that finished (- when none did); "
              "not_done: episodes that did not finish; slack_events, guard_held_steps: totals over the "
              "episodes; limit_violations: episodes with a force above max_force; guard_stopped_episodes: "
              "episodes a guard ended; errors: episodes that raised.")


def format_table(rows: list[dict]) -> str:
    """The rows of :func:`summarise` as a Markdown table (:data:`TABLE_COLUMNS` that every row has)."""
    cols = [c for c in TABLE_COLUMNS if all(c in r for r in rows)]

    def fmt(name, v):
        if isinstance(v, float) and math.isnan(v):
            return "-"
        if name == "success_rate":          # 100 % and 0 % only when every episode or none succeeded
            return "100 %" if v >= 1.0 else "0 %" if v <= 0.0 else f"{min(max(100 * v, 0.1), 99.9):.1f} %"
        if name in _COUNTS:
            return f"{v:.0f}"
        if name.endswith("_mN") and name.startswith("peak"):
            return f"{v:.1f}"
        return f"{v:g}" if isinstance(v, float) else str(v)
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(fmt(c, r[c]) for c in cols) + " |" for r in rows]
    return "\n".join(lines)


#: The largest reading noise level and count (mN) an evaluation takes: a hundred newtons.
LEVEL_MAX_MN = 1e5


def _floats(text: str) -> list[float]:
    try:
        vals = [float(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected numbers separated by commas, got {text!r}") from None
    if not vals or any(not (math.isfinite(v) and 0 <= v <= LEVEL_MAX_MN) for v in vals):
        raise argparse.ArgumentTypeError(f"noise levels must be within 0..{LEVEL_MAX_MN:g} mN, got {text!r}")
    return vals


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--episodes", type=int, default=100, help="random episodes per method and level (default 100)")
    parser.add_argument("--noise", type=_floats, default=None,
                        help="reading noise levels, mN per axis before rounding (default 0.05,0.5,2; with "
                             "--scenario, its sensor's)")
    parser.add_argument("--methods", default="paper,robust,comparative",
                        help="comma-separated (default paper,robust,comparative)")
    parser.add_argument("--seed", type=int, default=0, help="seeds every episode (default 0)")
    parser.add_argument("--guard", action="store_true", help="run every episode with the safety guard")
    parser.add_argument("--faults", choices=("none", "mild"), default="none",
                        help="mild: one random fault per episode")
    parser.add_argument("--quantum", type=float, default=None,
                        help="sensor count in mN (default: Nano-43, 7.8125; with --scenario, its sensor's; 0: none)")
    parser.add_argument("--scenario", default=None,
                        help="draw the episodes around this scenario (name or path) instead of the paper's")
    parser.add_argument("--stage-resolution", type=float, default=None, metavar="UM",
                        help="both stages' resolution (um; default: the scenario's, 0.05 for paper)")
    parser.add_argument("--belief-stiffness", type=float, default=1.0, metavar="FACTOR",
                        help="the planners are told the wire's stiffness times this (the bench keeps the truth; default 1)")
    parser.add_argument("--belief-length", type=float, default=1.0, metavar="FACTOR",
                        help="the planners are told the wire's natural length times this (default 1)")
    parser.add_argument("--params", default=None, help="a parameter file (load_params)")
    parser.add_argument("--out", default="evaluation", help="output directory (default ./evaluation)")
    parser.add_argument("--workers", type=int, default=None,
                        help="local processes (default: all cores); 1: this process, a thread a core")
    parser.add_argument("--scheduler", default=None, help="a Dask scheduler address")
    parser.add_argument("--resume", action="store_true", help="skip the episodes already in --out")
    parser.add_argument("--overwrite", action="store_true",
                        help="delete the results already in --out and start again")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args) -> int:
    from comanip.config import ConfigError, check_seed
    from comanip.executors import check_workers
    noise, args.quantum = evaluation_levels(args.scenario, args.noise, args.quantum)
    if args.episodes < 1:                 # the most: evaluate()'s bound on episodes x levels x methods
        raise ConfigError(f"--episodes must be >= 1, got {args.episodes}")
    if not (math.isfinite(args.quantum) and 0 <= args.quantum <= LEVEL_MAX_MN):
        raise ConfigError(f"--quantum must be within 0..{LEVEL_MAX_MN:g} mN, got {args.quantum!r}")
    check_seed("--seed", args.seed)
    check_workers(args.workers)
    if args.resume and args.overwrite:
        raise ConfigError("--resume and --overwrite: choose one")
    if args.stage_resolution is not None and not (math.isfinite(args.stage_resolution)
                                                  and 0 <= args.stage_resolution <= 1000):
        raise ConfigError(f"--stage-resolution must be finite and in [0, 1000] um, got {args.stage_resolution}")
    for flag, v in (("--belief-stiffness", args.belief_stiffness), ("--belief-length", args.belief_length)):
        if not (math.isfinite(v) and 0.1 <= v <= 10):
            raise ConfigError(f"{flag} must be a factor in [0.1, 10], got {v}")
    methods = tuple(m.strip() for m in args.methods.split(","))
    if not methods or "" in methods:
        raise ConfigError(f"--methods: method names separated by commas (paper, robust, comparative), got {args.methods!r}")
    for m in methods:
        if m not in METHOD_ALIASES:
            raise ConfigError(f"--methods: unknown method {m!r} (known: paper, robust, comparative)")
    rows = evaluate(episodes=args.episodes, noise=noise, methods=methods, seed=args.seed,
                    guard=args.guard, params=args.params, out=args.out, faults=args.faults,
                    quantum=args.quantum, workers=args.workers, scheduler=args.scheduler,
                    resume=args.resume, overwrite=args.overwrite, scenario=args.scenario,
                    stage_resolution_um=args.stage_resolution, belief_stiffness=args.belief_stiffness,
                    belief_length=args.belief_length, progress=not args.no_progress)
    print(format_table(rows))
    print("\n" + TABLE_NOTE)
    print(f"\nwritten: {Path(args.out) / 'episodes.jsonl'}, summary.csv, summary.json, summary.png")
    return 0
