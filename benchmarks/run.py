"""Benchmarks of comanip: one planner step, one paper episode, batched throughput, `comanip paper`.

    python benchmarks/run.py                 # print the table
    python benchmarks/run.py --write         # and write benchmarks/RESULTS.md

Planner steps are timed on the inputs of a whole paper episode (every special
state in its share): each planner is replayed on the forces and positions it read
in ``run_episode("paper")`` and every ``step`` call is timed; the median and the
90th percentile are reported in us. Batched throughput is episode-steps per second
of :func:`comanip.batch.run_batch` on the paper scenario (leader, follower and bench
together), wall time including set-up. Not collected by pytest (testpaths = tests).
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

import numpy as np

from comanip.batch import run_batch
from comanip.episode import METHODS, make_planners, run_episode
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


def batched(sizes=(1, 100, 10_000), max_steps: int = 200) -> list[tuple]:
    rows = []
    run_batch("paper", "proposed", seeds=[0], max_steps=10)
    for n in sizes:
        for method in ("proposed", "comparative", "robust"):
            for noise in ("episode", "batch"):
                if method != "proposed" and n != sizes[-1]:
                    continue
                reps = 3 if n < 10_000 else 2
                best = cpu = None
                for _ in range(reps):
                    t, c = time.perf_counter(), time.process_time()
                    r = run_batch("paper", method, seeds=list(range(n)), max_steps=max_steps, noise=noise)
                    dt, dc = time.perf_counter() - t, time.process_time() - c
                    if best is None or dt < best:
                        best, cpu = dt, dc
                rows.append((n, method, noise, r.episode_steps, best, r.episode_steps / best,
                             r.episode_steps / cpu))
    return rows


def paper_command() -> float | None:
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, "-m", "comanip.cli", "paper", "--out", tmp]
        t = time.perf_counter()
        p = subprocess.run(cmd, capture_output=True, text=True)
        dt = time.perf_counter() - t
        if p.returncode != 0:
            print(p.stdout[-500:], p.stderr[-1500:], file=sys.stderr)
            return None
        return dt


def machine() -> str:
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
        model = next((line.split(":", 1)[1].strip() for line in out.splitlines() if line.startswith("Model name")), "?")
    except OSError:
        model = platform.processor() or "?"
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    return (f"{model}, {os.cpu_count()} cores; Linux {platform.release()}; Python {platform.python_version()}, "
            f"numpy {np.__version__}; load average at start {load:.2f}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--write", action="store_true", help="write benchmarks/RESULTS.md")
    ap.add_argument("--skip-paper", action="store_true", help="skip `comanip paper` end to end")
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
    lines += ["", "Target (issue 4): a follower step of the paper's method at most 50 us median.", "",
              "## One paper episode (`run_episode(\"paper\")`: bench, leader, follower, logging)", "",
              f"{ms:.1f} ms for {n} steps ({ms * 1e3 / n:.0f} us per step).", "",
              "## Batched episodes (`run_batch`, paper scenario, up to 200 steps, wall time with set-up)", "",
              "| batch | method | noise | episode-steps | wall s | episode-steps/s (wall) | per CPU-second |",
              "|---:|---|---|---:|---:|---:|---:|"]
    for n, method, noise, steps, dt, rate, crate in batched():
        lines.append(f"| {n} | {method} | {noise} | {steps} | {dt:.3f} | {rate:,.0f} | {crate:,.0f} |")
    lines += ["", "`noise=episode` draws each episode's noise from its own generators (identical to "
              "`run_episode`); `noise=batch` from one generator for the batch. Target (issue 4): "
              ">= 1,000,000 episode-steps/s at batch 10,000.", ""]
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
