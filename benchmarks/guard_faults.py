"""The safety guard against a sensor tared under load and a stiffness known only roughly.

    python benchmarks/guard_faults.py --episodes 300 --jobs 2

Each episode is one of ``comanip evaluate``'s random set-ups (seeded by ``--seed`` and its
index) at a reading noise drawn from ``--noise``, run with the guard on by every method,
with the bench's wire ``c`` times as stiff as the planners and guards are told (``c``
uniform in ``--stiffness``, the ``[belief]`` table keeping the told value) and, in all
but every fourth episode, one stray tare (a Net F/T ``BIAS``) of a random arm's sensor at
a random step. It prints the worst true peak force against ``max_force`` and the
episodes over it, per method and over all, with the success rate and the guard's stops.
Not collected by pytest.
"""

from __future__ import annotations

import argparse
import math
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from comanip.episode import run_episode
from comanip.evaluate import random_scenario


def one(job):
    seed, index, noise, lo, hi, args_tare_watch, averaging = job
    rng = np.random.default_rng(np.random.SeedSequence([seed, index, 0x7A5E]))
    scenario, _ = random_scenario(seed, index, noise)
    c = float(rng.uniform(lo, hi))
    over = {"wire.stiffness": scenario.wire.stiffness * c, "belief.stiffness": scenario.wire.stiffness}
    tare = index % 4 != 0
    if tare:
        over.update({"faults.tare_step": int(rng.integers(1, 300)),
                     "faults.tare_arm": ["leader", "follower", "both"][int(rng.integers(0, 3))]})
    scenario = scenario.with_overrides(**over)
    out = []
    for method in ("proposed", "comparative", "robust"):
        guard = {"tare_watch": args_tare_watch} if averaging else {"tare_watch": args_tare_watch,
                                                                   "partner_max_step_um": None}
        r = run_episode(scenario, method, guard=guard)
        out.append({"method": method, "index": index, "c": c, "tare": tare,
                    "tare_step": scenario.faults.tare_step, "tare_arm": scenario.faults.tare_arm,
                    "noise": noise, "peak": r.metrics["peak_force_mN"], "max_force": scenario.max_force_mN,
                    "success": r.metrics["success"], "stopped": r.metrics["guard_stopped"],
                    "reason": r.extras.get("guard_reason", "")})
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--noise", type=float, nargs="+", default=[0.05, 0.5, 2.0], help="mN per axis")
    ap.add_argument("--stiffness", type=float, nargs=2, default=[0.7, 1.5], help="bench / told, range")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--no-tare-watch", action="store_true", help="the guard without its tare rule")
    ap.add_argument("--single-reading", action="store_true",
                    help="the guard without its averaged direction (partner_max_step_um None)")
    args = ap.parse_args(argv)
    jobs = [(args.seed, i, args.noise[i % len(args.noise)], *args.stiffness, not args.no_tare_watch,
             not args.single_reading)
            for i in range(args.episodes)]
    with ProcessPoolExecutor(args.jobs) as pool:
        rows = [r for batch in pool.map(one, jobs, chunksize=4) for r in batch]
    print(f"{args.episodes} set-ups x 3 methods, guard on (tare_watch {not args.no_tare_watch}, averaged direction "
          f"{not args.single_reading}), bench stiffness {args.stiffness[0]}-"
          f"{args.stiffness[1]} x the told one, a stray tare in 3 of 4")
    print(f"{'method':12s} {'episodes':>8s} {'worst peak/Fm':>14s} {'over Fm':>8s} {'success':>8s} {'guard stops':>11s}")
    for method in ("proposed", "comparative", "robust", "all"):
        sel = [r for r in rows if method in ("all", r["method"])]
        worst = max(r["peak"] / r["max_force"] for r in sel)
        over = sum(r["peak"] > r["max_force"] for r in sel)
        succ = np.mean([r["success"] for r in sel])
        stops = int(sum(r["stopped"] for r in sel))
        print(f"{method:12s} {len(sel):8d} {worst:14.3f} {over:8d} {100 * succ:7.1f}% {stops:11d}")
    w = max(rows, key=lambda r: r["peak"] / r["max_force"])
    print(f"worst: index {w['index']} {w['method']} c={w['c']:.2f} tare={w['tare']} "
          f"(step {w['tare_step']}, {w['tare_arm']}) noise {w['noise']} peak {w['peak']:.1f} mN")
    for tare in (False, True):
        sel = [r for r in rows if r["tare"] == tare]
        print(f"  {'with' if tare else 'without'} a tare: success {100 * np.mean([r['success'] for r in sel]):.1f}%, "
              f"worst peak {max(r['peak'] for r in sel):.1f} mN")
    return 0 if not any(r["peak"] > r["max_force"] for r in rows) and not math.isnan(w["peak"]) else 1


if __name__ == "__main__":
    raise SystemExit(main())
