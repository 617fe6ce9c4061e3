"""Benchmarks of comanip: one planner step, one paper episode, batched throughput, the compile
and cache times of the engine, `comanip evaluate` and `comanip paper` end to end.

    python benchmarks/run.py                 # print the tables
    python benchmarks/run.py --write         # and write benchmarks/RESULTS.md
    python benchmarks/run.py --evaluate      # with the 4,500-episode guarded evaluation (a minute or more)

Planner steps are timed on the inputs of a whole paper episode (every special
state in its share): each planner is replayed on the forces and positions it read
in ``run_episode("paper")`` and every ``step`` call is timed; the median and the
90th percentile are reported in us. Batched throughput is episode-steps per second of
:func:`comanip.batch.run_batch` (leader, follower, guards and bench together), wall time
including set-up, on the paper scenario and on ``comanip evaluate``'s random episodes with
the Nano-43 sensor model (50 samples of 1/128 N counts a reading), mild faults and the guard. Not collected by pytest (testpaths = tests).
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numba
import numpy as np

from comanip.batch import run_batch
from comanip.episode import METHODS, make_planners, run_episode
from comanip.executors import cores
from comanip.scenarios import load_scenario

HERE = Path(__file__).resolve().parent


def _replay_times(method: str, which: str, repeats: int = 5) -> list[float]:
    """Per-call times (us) of the leader's or follower's ``step`` over a whole paper episode."""
    scenario = load_scenario("paper")
    ref = run_episode(scenario, method)
    x_a = ref.log["x_a"]
    x_b_own = ref.log["x_b"] - np.asarray(scenario.follower.frame_offset_um)
    times: list[float] = []
    for _ in range(repeats):
        leader, follower = make_planners(scenario, method)
        planner = leader if which == "leader" else follower
        forces = ref.log["force_a_meas"] if which == "leader" else ref.log["force_b_meas"]
        positions = x_a if which == "leader" else x_b_own
        clock = time.perf_counter_ns
        for f, x in zip(forces, positions):
            t = clock()
            planner.step(f, x)
            times.append((clock() - t) / 1e3)
    return times


def planner_steps() -> list[tuple[str, float, float]]:
    rows = [("leader (paper)", *_stats(_replay_times("proposed", "leader")))]
    for method in METHODS:
        try:
            rows.append((f"follower ({method})", *_stats(_replay_times(method, "follower"))))
        except Exception as exc:  # a method in flux
            rows.append((f"follower ({method}): {exc}", float("nan"), float("nan")))
    return rows


def _stats(ts: list[float]) -> tuple[float, float]:
    return statistics.median(ts), float(np.percentile(ts, 90))


def paper_episode(repeats: int = 7) -> tuple[float, int]:
    run_episode("paper")
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        r = run_episode("paper")
        ts.append(time.perf_counter() - t)
    return statistics.median(ts) * 1e3, r.n_steps


def batched(n_large: int = 10_000) -> list[tuple]:
    """(what, method, guard, batch, episode-steps, wall s, steps/s wall, steps/s per CPU-second)."""
    from comanip.evaluate import random_scenario
    rows = []
    run_batch("paper", "robust", seeds=[0], max_steps=10, guard=True)
    evaluation = [random_scenario(0, i, 2.0, faults="mild")[0] for i in range(n_large)]
    cases = [("paper", "proposed", False, ["paper"] * 100), ("paper", "proposed", False, ["paper"] * n_large),
             ("paper", "robust", True, ["paper"] * n_large),
             ("evaluate: Nano-43, 2 mN, mild faults", "robust", True, evaluation)]
    for what, method, guard, scenarios in cases:
        seeds = list(range(len(scenarios))) if what == "paper" else None
        best = cpu = None
        for _ in range(2):
            t, c = time.perf_counter(), time.process_time()
            r = run_batch(scenarios, method, seeds=seeds, guard=guard)
            dt, dc = time.perf_counter() - t, time.process_time() - c
            if best is None or dt < best:
                best, cpu = dt, dc
        rows.append((what, method, guard, len(scenarios), r.episode_steps, best, r.episode_steps / best,
                     r.episode_steps / cpu))
    return rows


def sensor_readings(n: int = 200_000) -> list[tuple[str, float]]:
    """(sensor, ns per reading) of the engine's own :func:`~comanip.bench.sensor.sensor_read`
    in a compiled loop: the Nano-43 model of ``comanip evaluate`` at 2 mN (50 samples of
    14.1 mN noise rounded to 1/128 N counts), the same with the mild faults' sample spikes,
    and one sample a reading (the paper's bench)."""
    from comanip.bench.sensor import NANO43_QUANTUM_MN, SENSOR_STATE, sensor_model, sensor_read
    from comanip.jit import records

    @numba.njit(nogil=True)
    def loop(models, states, rng, aux_rng, n):
        total = 0.0
        for _ in range(n):
            total += sensor_read(models[0], states[0], rng, aux_rng, (100.0, 50.0, 20.0))[0]
        return total

    cases = [("Nano-43 model, 50 samples", (14.142, NANO43_QUANTUM_MN, 50)),
             ("the same with sample spikes (rate 0.002, 300 mN)", (14.142, NANO43_QUANTUM_MN, 50, 0.0, 0.002, 300.0)),
             ("one sample (0.05 mN, no counts)", (0.05, 0.0, 1))]
    rows = []
    for name, args in cases:
        models, states = sensor_model(*args), records(SENSOR_STATE)
        rng, aux_rng = np.random.default_rng(0), np.random.default_rng(1)
        loop(models, states, rng, aux_rng, 10)
        best = min(_timed(lambda: loop(models, states, rng, aux_rng, n)) for _ in range(3))
        rows.append((name, best / n * 1e9))
    return rows


def _timed(fn) -> float:
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def compile_times() -> tuple[float, float, float]:
    """(cold import + first episode with an empty cache, s; warm import, s; warm first episode, s), each in a
    fresh interpreter."""
    code = ("import time; t = time.perf_counter(); import comanip.episode as e; t1 = time.perf_counter(); "
            "e.run_episode('paper', 'robust', guard=True); e.run_episode('paper'); "
            "print(t1 - t, time.perf_counter() - t1)")
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        cold = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
        warm = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    c_import, c_first = (float(v) for v in cold.stdout.split())
    w_import, w_first = (float(v) for v in warm.stdout.split())
    return c_import + c_first, w_import, w_first


def _timed_command(*args: str) -> float | None:
    """Wall time (s) of ``comanip ARGS --out <a new folder>`` in a fresh interpreter; None if it failed."""
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, "-m", "comanip.cli", *args, "--out", tmp]
        t = time.perf_counter()
        p = subprocess.run(cmd, capture_output=True, text=True)
        dt = time.perf_counter() - t
        if p.returncode != 0:
            print(p.stdout[-500:], p.stderr[-1500:], file=sys.stderr)
            return None
        return dt


def evaluate_command() -> float | None:
    return _timed_command("evaluate", "--episodes", "500", "--noise", "0.05,0.5,2", "--seed", "0", "--guard",
                          "--faults", "mild")


def paper_command() -> float | None:
    return _timed_command("paper")


def machine() -> str:
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
        model = next((line.split(":", 1)[1].strip() for line in out.splitlines() if line.startswith("Model name")), "?")
    except OSError:
        model = platform.processor() or "?"
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    return (f"{model}, {os.cpu_count()} cores; Linux {platform.release()}; Python {platform.python_version()}, "
            f"numpy {np.__version__}, numba {numba.__version__}; load average at start {load:.2f}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--write", action="store_true", help="write benchmarks/RESULTS.md")
    ap.add_argument("--skip-paper", action="store_true", help="skip `comanip paper` end to end")
    ap.add_argument("--evaluate", action="store_true", help="also time the 4,500-episode guarded evaluation")
    args = ap.parse_args(argv)

    lines = ["# Benchmarks", "", f"Machine: {machine()}.", "",
             "Produced by `python benchmarks/run.py --write` "
             f"({time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}). Other processes share the machine; "
             "the numbers are indicative to a factor of about 1.5.", "",
             "## One planner step (replay of the paper episode's inputs, all states)", "",
             "| planner | median (us) | p90 (us) |", "|---|---:|---:|"]
    for name, med, p90 in planner_steps():
        lines.append(f"| {name} | {med:.1f} | {p90:.1f} |")
    ms, n = paper_episode()
    lines += ["", "Targets (issue 9): the follower of the paper's method at most 8 us median, the robust one 20 us, "
              "the leader 4 us (input checks included).", "",
              "## One paper episode (`run_episode(\"paper\")`: bench, leader, follower, full log)", "",
              f"{ms:.2f} ms for {n} steps ({ms * 1e3 / n:.1f} us per step). Target (issue 9): at most 5 ms.", "",
              "## Batched episodes (`run_batch`, threads over the compiled loop, wall time with set-up)", "",
              "| episodes | method | guard | batch | episode-steps | wall s | episode-steps/s (wall) | per CPU-second |",
              "|---|---|---|---:|---:|---:|---:|---:|"]
    for what, method, guard, n, steps, dt, rate, crate in batched():
        lines.append(f"| {what} | {method} | {'on' if guard else 'off'} | {n} | {steps} | {dt:.2f} | {rate:,.0f} | "
                     f"{crate:,.0f} |")
    lines += ["", f"Threads: one a core ({cores()}, `run_batch`'s default). Target (issue 9): >= 3,000,000 "
              "episode-steps/s at batch 10,000, robust, Nano-43 sensor model, mild faults, guard on.", "",
              "## One sensor reading (the engine's `sensor_read`, compiled, in a loop)", "",
              "| sensor | ns a reading |", "|---|---:|"]
    readings = sensor_readings()
    for name, ns in readings:
        lines.append(f"| {name} | {ns:,.0f} |")
    nano = readings[0][1]
    lines += ["", f"A step reads both sensors: {2 * nano / 1e3:.1f} us of the Nano-43 model's noise alone, so the "
              f"sensors by themselves cap the batch at {cores() / (2 * nano * 1e-9) / 1e6:.2f} M episode-steps/s "
              f"on {cores()} cores, before any planner or guard runs.", ""]
    cold, warm_import, warm_first = compile_times()
    lines += ["## The engine's compile and cache", "",
              f"A fresh interpreter with an empty cache (`NUMBA_CACHE_DIR` a new folder): import and the first "
              f"two episodes (robust with the guard, then the paper's method) {cold:.1f} s, almost all of it "
              f"compiling. With the cache written: import {warm_import:.2f} s, the same two episodes "
              f"{warm_first:.2f} s.", ""]
    if args.evaluate:
        dt = evaluate_command()
        lines += ["## `comanip evaluate --episodes 500 --noise 0.05,0.5,2 --seed 0 --guard --faults mild` "
                  "(4,500 episodes)", "",
                  (f"{dt:.1f} s wall. Target (issue 9): at most 60 s." if dt is not None else "failed (see stderr)."), ""]
    if not args.skip_paper:
        dt = paper_command()
        lines += ["## `comanip paper` end to end (episodes, logs, metrics and figures)", "",
                  f"{dt:.2f} s wall." if dt is not None else "failed (see stderr).", ""]
    text = "\n".join(lines)
    print(text)
    if args.write:
        path = HERE / "RESULTS.md"
        # Notes written by hand below this heading survive a rewrite of the measured tables.
        marker = "\n## Notes (by hand)"
        old = path.read_text() if path.exists() else ""
        if marker in old:
            text = text.rstrip("\n") + "\n" + old[old.index(marker):]
        path.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
