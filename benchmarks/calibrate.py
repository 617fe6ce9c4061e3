"""``comanip calibrate`` on the simulated paper bench, over seeds: how close K, l0 and the tare come.

    python benchmarks/calibrate.py --seeds 10
    python benchmarks/calibrate.py --seeds 10 --role leader --cases paper noisy

Each run is the command itself (``comanip calibrate --json --seed N`` and the case's ``--set``
options, in this process). Cases:

- ``paper``: the paper scenario as shipped (sensor noise 0.05 mN per axis, stage 0.05 um);
  criteria K within 1 %, l0 within 0.5 %;
- ``noisy``: 2 mN per axis and a 0.5 um stage; K within 3 %, l0 within 1 %;
- ``bias``: the paper bench with a sensor bias of 20 mN per axis; the tare within 1 mN;
- ``bias-noisy``: both; the tare within 1 mN, K and l0 as ``noisy``;
- ``belief``: the paper bench with the arms told a wire 30 % stiffer and 25 % shorter than
  it is (the calibration's first steps are sized from those); criteria as ``paper``.

Every case also checks that the bench's true peak force stayed at or under ``max_force``.
Prints one row a run and a summary a case; exits 1 if a criterion failed. Not collected by pytest.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import sys
import time

import numpy as np

from comanip.cli import main as comanip
from comanip.scenarios import load_scenario

#: case -> (--set options, K tolerance, l0 tolerance (relative), tare tolerance (mN) or None)
CASES = {
    "paper": ([], 0.01, 0.005, None),
    "noisy": (["sensor.noise_mN=2", "stage.resolution_um=0.5"], 0.03, 0.01, None),
    "bias": (["sensor.bias_mN=[20, 20, 20]"], 0.01, 0.005, 1.0),
    "bias-noisy": (["sensor.bias_mN=[20, 20, 20]", "sensor.noise_mN=2", "stage.resolution_um=0.5"], 0.03, 0.01, 1.0),
    "belief": (["belief.stiffness=90.09", "belief.natural_length=2400"], 0.01, 0.005, None),
}


def run_one(sets: list[str], seed: int, role: str, scenario: str) -> dict:
    argv = ["calibrate", "--json", "--scenario", scenario, "--role", role, "--seed", str(seed)]
    for item in sets:
        argv += ["--set", item]
    out = io.StringIO()
    t = time.perf_counter()
    with contextlib.redirect_stdout(out):
        code = comanip(argv)
    if code != 0:
        raise SystemExit(f"comanip {' '.join(argv)}: exit {code}")
    result = json.loads(out.getvalue())
    result["seconds"] = time.perf_counter() - t
    return result


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=10, help="seeds 0..N-1 (default: %(default)s)")
    ap.add_argument("--role", choices=("leader", "follower"), default="follower")
    ap.add_argument("--scenario", default="paper")
    ap.add_argument("--cases", nargs="+", choices=tuple(CASES), default=list(CASES))
    args = ap.parse_args(argv)
    failed = []
    for case in args.cases:
        sets, k_tol, l_tol, b_tol = CASES[case]
        s = load_scenario(args.scenario)
        if sets:
            from comanip.commands._common import parse_value
            s = s.with_overrides(**{k: parse_value(v) for k, v in (item.split("=", 1) for item in sets)})
        K, l0, bias = s.wire.stiffness, s.wire.natural_length, np.asarray(s.sensor.bias_mN, float)
        print(f"\n{case}: {args.scenario}, {args.role} arm; {' '.join('--set ' + x for x in sets) or 'as shipped'}")
        print(f"  bench: K {K:g} mN/um, l0 {l0:g} um, bias {bias.tolist()} mN, noise {s.sensor.noise_mN:g} mN, "
              f"stage {s.stage.resolution_um:g} um, max_force {s.max_force_mN:g} mN")
        print(f"  {'seed':>4} {'K mN/um':>9} {'err %':>7} {'std %':>6} {'l0 um':>9} {'err %':>7} {'std %':>6} "
              f"{'tare mN':>8} {'peak mN':>8} {'end um':>7} {'n':>4} {'readings':>8} {'moves':>6} {'s':>5}")
        rows = []
        for seed in range(args.seeds):
            r = run_one(sets, seed, args.role, args.scenario)
            k_err = r["stiffness"] / K - 1
            l_err = r["natural_length"] / l0 - 1
            b_err = float(np.linalg.norm(np.asarray(r["bias_mN"]) - bias))
            rows.append((k_err, l_err, b_err, r["true_peak_force_mN"], r["end_error_um"]))
            print(f"  {seed:>4} {r['stiffness']:>9.4f} {100 * k_err:>+7.3f} {100 * r['stiffness_std'] / K:>6.3f} "
                  f"{r['natural_length']:>9.2f} {100 * l_err:>+7.3f} {100 * r['natural_length_std'] / l0:>6.3f} "
                  f"{b_err:>8.3f} {r['true_peak_force_mN']:>8.1f} {r['end_error_um']:>7.3f} "
                  f"{r['readings_per_point']:>4} {r['readings']:>8} {r['moves']:>6} {r['seconds']:>5.2f}")
        a = np.array(rows)
        worst = {"K": float(np.abs(a[:, 0]).max()), "l0": float(np.abs(a[:, 1]).max()),
                 "tare": float(a[:, 2].max()), "peak": float(a[:, 3].max())}
        checks = [(f"|K err| <= {100 * k_tol:g} %", worst["K"] <= k_tol, f"{100 * worst['K']:.3f} %"),
                  (f"|l0 err| <= {100 * l_tol:g} %", worst["l0"] <= l_tol, f"{100 * worst['l0']:.3f} %"),
                  (f"peak <= max_force {s.max_force_mN:g} mN", worst["peak"] <= s.max_force_mN,
                   f"{worst['peak']:.1f} mN")]
        if b_tol is not None:
            checks.append((f"|tare - bias| < {b_tol:g} mN", worst["tare"] < b_tol, f"{worst['tare']:.3f} mN"))
        print(f"  over {args.seeds} seeds: " + "; ".join(
            f"{name}: worst {value} {'yes' if ok else 'NO'}" for name, ok, value in checks))
        print(f"  mean error: K {100 * a[:, 0].mean():+.3f} %, l0 {100 * a[:, 1].mean():+.3f} %; "
              f"sd K {100 * a[:, 0].std():.3f} %, l0 {100 * a[:, 1].std():.3f} %")
        failed += [f"{case}: {name}" for name, ok, _ in checks if not ok]
    if failed:
        print("\nfailed: " + "; ".join(failed))
        return 1
    print("\nevery criterion met")
    return 0


if __name__ == "__main__":
    sys.exit(main())
