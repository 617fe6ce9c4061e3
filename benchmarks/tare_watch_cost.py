"""What the guard's stray-tare rule and its slack probe cost where no sensor is tared.

    python benchmarks/tare_watch_cost.py --episodes 400 --noise 2 8 --stage-resolution 0.5
    python benchmarks/tare_watch_cost.py --episodes 400 --noise 0.05 2 --faults mild --methods robust proposed

Each episode is one of ``comanip evaluate``'s random set-ups (seeded by ``--seed`` and its
index), run with the guard on, once with ``tare_watch`` and once without, by each method. It
prints, per method and noise level, the success rate, the median steps to done and the worst
true peak force with and without the rule, and how many episodes the rule changed the outcome
of. Not collected by pytest.
"""

from __future__ import annotations

import argparse
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from comanip.episode import run_episode
from comanip.evaluate import random_scenario


def one(job):
    seed, index, noise, resolution, faults, methods = job
    scenario, _ = random_scenario(seed, index, noise, stage_resolution_um=resolution, faults=faults)
    out = []
    for method in methods:
        for watch in (False, True):
            m = run_episode(scenario, method, guard={"tare_watch": watch}).metrics
            out.append((method, noise, watch, m["success"], m["done_step"], m["peak_force_mN"]))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--episodes", type=int, default=200, help="set-ups per noise level")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--noise", type=float, nargs="+", default=[2.0, 8.0], help="mN per axis")
    ap.add_argument("--stage-resolution", type=float, default=None, help="um (default: the set-up's, 0.05)")
    ap.add_argument("--faults", choices=("none", "mild"), default="none")
    ap.add_argument("--methods", nargs="+", default=["robust"], choices=("proposed", "comparative", "robust"))
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args(argv)
    if args.episodes < 1 or args.jobs < 1:
        ap.error("--episodes and --jobs must be >= 1")
    jobs = [(args.seed, i, noise, args.stage_resolution, args.faults, tuple(args.methods))
            for noise in args.noise for i in range(args.episodes)]
    with ProcessPoolExecutor(args.jobs) as pool:
        rows = [r for rs in pool.map(one, jobs, chunksize=8) for r in rs]
    print(f"{args.episodes} set-ups a level, guard on, stage {args.stage_resolution or 0.05} um, faults {args.faults}; "
          "without / with tare_watch")
    print(f"{'method':12s} {'noise':>6s} {'success %':>14s} {'steps p50':>12s} {'peak max mN':>16s} {'changed':>8s}")
    for method in args.methods:
        for noise in args.noise:
            off = [r for r in rows if r[0] == method and r[1] == noise and not r[2]]
            on = [r for r in rows if r[0] == method and r[1] == noise and r[2]]

            def p50(rs):
                d = [r[4] for r in rs if np.isfinite(r[4])]
                return f"{np.median(d):.0f}" if d else "-"

            changed = sum(a[3] != b[3] for a, b in zip(off, on))
            success = [100 * np.mean([r[3] for r in rs]) for rs in (off, on)]
            peak = [max(r[5] for r in rs) for rs in (off, on)]
            print(f"{method:12s} {noise:6g} {success[0]:6.1f} / {success[1]:5.1f}"
                  f" {p50(off):>5s} / {p50(on):>4s} {peak[0]:7.1f} / {peak[1]:6.1f} {changed:8d}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
