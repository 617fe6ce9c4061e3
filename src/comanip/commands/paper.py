"""``comanip paper``: the paper's experiment (Sec. IV), proposed against comparative method.

Writes into ``--out``: fig7.png, fig8.png, fig9.png, the per-step log of each run
(``<method>.csv``), each run's metrics and scenario (``<method>.json``) and the
metrics table with the comparative/proposed ratios (``metrics.json``).
"""

from __future__ import annotations

import json
from pathlib import Path

from comanip.commands._common import add_scenario_arguments, metrics_table, scenario_from_args
from comanip.episode import run_episode


def add_arguments(p) -> None:
    add_scenario_arguments(p)
    p.add_argument("--out", default="out/paper", help="output folder (default: %(default)s)")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")


def run_paper(scenario, params=None, seed=None, out=None, figures=True) -> dict:
    """Run both methods, write everything into ``out`` (if given); return the metrics summary."""
    results = {m: run_episode(scenario, m, params=params, seed=seed) for m in ("proposed", "comparative")}
    p, c = results["proposed"].metrics, results["comparative"].metrics
    summary = {
        "scenario": scenario.name,
        "seed": results["proposed"].seed,
        "proposed": p,
        "comparative": c,
        "ratios_comparative_over_proposed": {
            "peak_force": c["peak_force_mN"] / p["peak_force_mN"],
            "rms_force_error": c["rms_force_error_mN"] / p["rms_force_error_mN"],
        },
    }
    if out is not None:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        for name, res in results.items():
            res.save(out, stem=name)
        (out / "metrics.json").write_text(json.dumps(summary, indent=2))
        if figures:
            from comanip.figures import save_paper_figures
            save_paper_figures(results["proposed"], results["comparative"], out)
    summary["_results"] = results
    return summary


def run(args) -> int:
    scenario = scenario_from_args(args)
    summary = run_paper(scenario, params=args.params, seed=args.seed, out=args.out,
                        figures=not args.no_figures)
    print(f"scenario {scenario.name!r}, seed {summary['seed']}")
    print(metrics_table({"proposed": summary["proposed"], "comparative": summary["comparative"]}))
    r = summary["ratios_comparative_over_proposed"]
    print(f"comparative / proposed: peak force x{r['peak_force']:.2f}, RMS force error x{r['rms_force_error']:.2f}")
    figs = "" if args.no_figures else "fig7.png fig8.png fig9.png, "
    print(f"wrote {args.out}/ ({figs}proposed.csv comparative.csv, metrics.json)")
    return 0
