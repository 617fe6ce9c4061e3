"""Measure what each reading of the paper changes: `python docs/measure_readings.py`.

Runs the paper scenario (noise 0.05 mN, stage 0.05 um) over ten seeds for the
project's defaults and for each alternative reading, and prints a Markdown table.
"""

import numpy as np

from comanip.episode import run_episode
from comanip.planners.estimation import estimator_weights
from comanip.planners.params import load_params, replace

VARIANTS = {
    "defaults": {},
    "eq. 15 'wire' form": {"follower.expected_force": "wire"},
    "eq. 15 literal": {"follower.expected_force": "literal"},
    "eq. 3 literal exponential (F_ref = 0)": {"leader.reference_force": 0.0},
    "k_dF = 250 mN (pace loop gain 1.4)": {"leader.k_dF": 250.0},
    "eq. 14 with n1 = 1": {"follower.window": 1},
    "eq. 14 with n1 = 6": {"follower.window": 6},
    "eq. 25 alone (no leader-still check)": {"follower.leader_still": 1e9},
}


def spectral_radius(window: int, gamma1: float) -> float:
    """Of the error recursion e(k) = e(k-1) - sum_i w_i e(k-i) of eq. 14 for a constant leader step."""
    w = estimator_weights(window, gamma1)
    coeffs = np.concatenate([[1.0, -(1 - w[0])], w[1:]])
    return float(max(abs(np.roots(coeffs))))


def main(seeds=range(10)):
    print("| variant | success | peak force (mN) mean / max | RMS force error (mN) | steps to done | slack events |")
    print("|---|---|---|---|---|---|")
    for name, over in VARIANTS.items():
        params = replace(load_params(), **over) if over else load_params()
        ms = [run_episode("paper", "proposed", params=params, seed=s, max_steps=1000).metrics for s in seeds]
        ok = sum(m["success"] for m in ms)
        peak = [m["peak_force_mN"] for m in ms]
        done = [m["done_step"] for m in ms if np.isfinite(m["done_step"])]
        print(f"| {name} | {ok:.0f}/{len(ms)} | {np.mean(peak):.0f} / {np.max(peak):.0f} | "
              f"{np.mean([m['rms_force_error_mN'] for m in ms]):.1f} | "
              f"{np.mean(done) if done else float('nan'):.0f} | {np.mean([m['slack_events'] for m in ms]):.1f} |")
    print()
    print("| n1 | spectral radius of eq. 14 (gamma1 = 0.9) |")
    print("|---|---|")
    for n in range(1, 9):
        print(f"| {n} | {spectral_radius(n, 0.9):.3f} |")


if __name__ == "__main__":
    main()
