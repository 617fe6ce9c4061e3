"""The random search that chose the defaults in parameters.toml (docs/parameters.md).

    python docs/search_parameters.py SEED N [BASE_JSON]

Draws N parameter sets (log-uniform or uniform over the ranges below; with
BASE_JSON, log-normal perturbations of that set), runs each on the paper
scenario for both methods, and appends one JSON line per draw to
search-SEED.jsonl. `comanip tune` is the maintained tool for this; this script is
kept because it is what produced the shipped values.
"""

import json
import sys

import numpy as np

from comanip.episode import run_episode
from comanip.planners.params import load_params, replace

SPACE = {
    # The leader's two force gains are kept above 2 K x_am = 693 mN: its pace loop then has a
    # gain below 0.5 at full speed (docs/readings.md).
    "leader.k_F": (700.0, 3000.0, "log"), "leader.reference_force": (150.0, 320.0, "lin"),
    "leader.k_dF": (700.0, 3000.0, "log"),
    # k_p2 + k_i2 <= 0.9 (checked in sample): the magnitude loop's roots stay inside 0.6.
    "follower.k_i2": (0.3, 0.8, "lin"), "follower.k_p2": (0.0, 0.3, "lin"),
    "follower.k_i1": (0.03, 0.2, "log"), "follower.k_p1": (0.0, 0.5, "lin"),
    "follower.max_angle_step": (0.001, 0.005, "log"),
    "follower.initial_confidence": (0.05, 0.8, "lin"), "follower.eps_confidence": (3.0, 20.0, "log"),
    "follower.k_xi1": (0.01, 0.1, "log"), "follower.k_quick": (0.003, 0.03, "log"),
    "follower.window": (1, 3, "int"),
}


def sample(rng, base=None):
    if base:
        out = {k: v if k == "follower.window" else float(v * np.exp(rng.normal(0, 0.25)))
               for k, v in base.items()}
        out["follower.k_p2"] = min(out["follower.k_p2"], 0.9 - out["follower.k_i2"])
        return out
    out = {"follower.k_i2": 1.0, "follower.k_p2": 1.0}
    while out["follower.k_i2"] + out["follower.k_p2"] > 0.9:
        out = _draw(rng)
    return out


def _draw(rng):
    out = {}
    for k, (a, b, kind) in SPACE.items():
        if kind == "log":
            out[k] = float(np.exp(rng.uniform(np.log(a), np.log(b))))
        elif kind == "lin":
            out[k] = float(rng.uniform(a, b))
        else:
            out[k] = int(rng.integers(a, b + 1))
    out["follower.k_moderate"] = out["follower.k_quick"] / 2   # eq. 20: moderate and slow rates
    out["follower.k_slow"] = out["follower.k_quick"] / 5       # tied to the quick one
    return out


def main():
    seed, n = int(sys.argv[1]), int(sys.argv[2])
    base = json.loads(sys.argv[3]) if len(sys.argv) > 3 else None
    rng = np.random.default_rng(seed)
    with open(f"search-{seed}.jsonl", "a") as out:
        for i in range(n):
            over = sample(rng, base) if i else {}
            params = replace(load_params(), **over) if over else load_params()
            rec = {"params": over, "proposed": [], "comparative": []}
            for s in (0, 1, 2):
                for method in ("proposed", "comparative"):
                    rec[method].append(run_episode("paper", method, params=params, seed=s).metrics)
            out.write(json.dumps(rec) + "\n")
            out.flush()


if __name__ == "__main__":
    main()
