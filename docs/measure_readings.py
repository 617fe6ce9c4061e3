"""Measure what each reading of the paper changes: `python docs/measure_readings.py`.

Runs the paper scenario (noise 0.05 mN, stage 0.05 um) over ten seeds for the
project's defaults and for each alternative reading, and prints a Markdown table.
"""

import numpy as np

from comanip.episode import run_episode
from comanip.planners.estimation import estimator_weights
from comanip.planners.params import load_params, replace

# The hand-set parameters the project started from (before docs/search_parameters.py).
FIRST = {"leader.k_F": 400.0, "leader.reference_force": 150.0, "follower.k_p1": 0.2, "follower.k_i1": 0.08,
         "follower.max_angle_step": 0.003, "follower.k_p2": 0.3, "follower.k_i2": 0.6, "follower.window": 2,
         "follower.initial_confidence": 0.2, "follower.eps_confidence": 8.0, "follower.k_xi1": 0.03,
         "follower.k_slow": 0.002, "follower.k_moderate": 0.005, "follower.k_quick": 0.01}

VARIANTS = {
    "defaults": {},
    "eq. 15 'wire' form": {"follower.expected_force": "wire"},
    "eq. 15 literal": {"follower.expected_force": "literal"},
    "eq. 3 literal exponential (F_ref = 0)": {"leader.reference_force": 0.0},
    "k_dF = 250 mN (pace loop gain 1.4)": {"leader.k_dF": 250.0},
    "first hand-set parameters, k_dF = 250 mN": {**FIRST, "leader.k_dF": 250.0},
    "first hand-set parameters, k_dF = 800 mN": {**FIRST, "leader.k_dF": 800.0},
    "comparative method, defaults": {"method": "comparative"},
    "comparative method, k_dF = 250 mN": {"method": "comparative", "leader.k_dF": 250.0},
    "comparative method, k_F = 160 mN (level gain 2.2)": {"method": "comparative", "leader.k_F": 160.0},
    "eq. 14 with n1 = 1": {"follower.window": 1},
    "eq. 14 with n1 = 6": {"follower.window": 6},
    "eq. 25 alone (no leader-still check)": {"follower.leader_still": 1e9},
}


def _ripple(result) -> float:
    arrived = np.flatnonzero((result.log["leader_mode"] == "approach") | (result.log["leader_done"] > 0))
    end = int(arrived[0]) if arrived.size else result.n_steps
    return float(np.sqrt(np.mean(np.diff(result.log["force_norm"][30:end]) ** 2)))


def spectral_radius(window: int, gamma1: float) -> float:
    """Of the error recursion e(k) = e(k-1) - sum_i w_i e(k-i) of eq. 14 for a constant leader step."""
    w = estimator_weights(window, gamma1)
    coeffs = np.concatenate([[1.0, -(1 - w[0])], w[1:]])
    return float(max(abs(np.roots(coeffs))))


def main(seeds=range(10)):
    print("| variant | success | peak force (mN) mean / max | RMS force error (mN) | steps to done | slack events | force ripple in transport (mN) |")
    print("|---|---|---|---|---|---|---|")
    for name, over in VARIANTS.items():
        over = dict(over)
        method = over.pop("method", "proposed")
        params = replace(load_params(), **over) if over else load_params()
        runs = [run_episode("paper", method, params=params, seed=s, max_steps=1000) for s in seeds]
        ms = [r.metrics for r in runs]
        # Ripple in transport: RMS of the step-to-step change of |F| from step 30 to the leader's arrival.
        swing = max(_ripple(r) for r in runs)
        ok = sum(m["success"] for m in ms)
        peak = [m["peak_force_mN"] for m in ms]
        done = [m["done_step"] for m in ms if np.isfinite(m["done_step"])]
        print(f"| {name} | {ok:.0f}/{len(ms)} | {np.mean(peak):.0f} / {np.max(peak):.0f} | "
              f"{np.mean([m['rms_force_error_mN'] for m in ms]):.1f} | "
              f"{np.mean(done) if done else float('nan'):.0f} | {np.mean([m['slack_events'] for m in ms]):.1f} | "
              f"{swing:.0f} |")
    print()
    print("| n1 | spectral radius of eq. 14 (gamma1 = 0.9) |")
    print("|---|---|")
    for n in range(1, 9):
        print(f"| {n} | {spectral_radius(n, 0.9):.3f} |")


if __name__ == "__main__":
    main()
