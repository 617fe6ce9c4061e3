"""``comanip paper``: the paper's experiment (Sec. IV), proposed against comparative method.

Writes into ``--out``: fig7.png, fig8.png, fig9.png, the per-step log of each run
(``<method>.csv``), each run's metrics and scenario (``<method>.json``) and the
metrics table with the comparative/proposed ratios (``metrics.json``).
"""

from __future__ import annotations

import contextlib
import json
import shutil
import tempfile
from pathlib import Path

from comanip.commands._common import add_scenario_arguments, metrics_table, scenario_from_args, writable_folder
from comanip.config import ConfigError
from comanip.episode import run_episode
from comanip.files import atomic_path, write_text


def add_arguments(p) -> None:
    add_scenario_arguments(p)
    p.add_argument("--out", default="out/paper", help="output folder (default: %(default)s)")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    p.add_argument("--seeds", type=int, default=1, metavar="N",
                   help="also run seeds 0..N-1 and print one line each, with the ratios (default: 1)")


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
        with _staged(out) as stage:
            for name, res in results.items():
                res.save(stage, stem=name)
            if figures:
                from comanip.figures import save_paper_figures
                save_paper_figures(results["proposed"], results["comparative"], stage)
        write_text(out / "metrics.json", json.dumps(summary, indent=2))
    summary["_results"] = results
    return summary


@contextlib.contextmanager
def _staged(out: Path):
    """A temporary folder inside ``out`` to write into; each file it holds at the end is
    moved into ``out`` atomically, and none if the block fails (the old files stay whole)."""
    with tempfile.TemporaryDirectory(prefix=".paper-", dir=out) as stage:
        yield Path(stage)
        for src in sorted(Path(stage).iterdir()):
            with atomic_path(out / src.name) as tmp:
                shutil.copyfile(src, tmp)


#: Seeds a :func:`~comanip.batch.run_batch` of :func:`seed_table` runs (its memory stays small).
SEED_CHUNK = 200


def seed_metrics(scenario, params, n: int, threads: int | None = None) -> list[tuple[dict, dict]]:
    """The metrics of both methods on seeds 0..n-1, ``(proposed, comparative)`` a seed: each the
    ``run_episode(scenario, method, params=params, seed=seed).metrics``, run in chunks of
    :data:`SEED_CHUNK` seeds by :func:`~comanip.batch.run_batch` on ``threads`` threads (None:
    every core, the default: 1000 seeds took 3.6-3.7 s on one thread, 2.4-2.7 s on two, on 2
    cores; the paper's episodes are short, and setting one up is Python, which holds the
    GIL). An episode a planner refuses raises the error the episodes one by one (proposed,
    then comparative, seed after seed) would have raised first."""
    from comanip.batch import run_batch
    out: list[tuple[dict, dict]] = []
    for lo in range(0, n, SEED_CHUNK):
        seeds = list(range(lo, min(n, lo + SEED_CHUNK)))
        try:
            runs = [run_batch(scenario, m, params=params, seeds=seeds, threads=threads)
                    for m in ("proposed", "comparative")]
        except Exception:       # the first refusal in the order of the episodes one by one
            for seed in seeds:
                out.append(tuple(run_episode(scenario, m, params=params, seed=seed).metrics
                                 for m in ("proposed", "comparative")))
            continue
        out.extend((runs[0].episode_metrics(i), runs[1].episode_metrics(i)) for i in range(len(seeds)))
    return out


#: The most seeds ``--seeds`` runs (their metrics are held to print and write them).
SEEDS_MAX = 100_000


def seed_table(scenario, params, n: int, csv_path: str | Path | None = None) -> tuple[str, bool]:
    """Both methods on seeds 0..n-1: one line a seed; and whether every proposed run succeeded.
    ``csv_path``: also write every metric of both methods, one row a seed and method."""
    head = (f"{'seed':>4} {'ok':>3} {'peak':>7} {'done':>5} {'F err':>6} {'goal err':>8} {'RMS':>6} {'slack':>5}"
            f" | {'comp peak':>9} {'comp RMS':>8} | {'peak c/p':>8} {'RMS c/p':>7}")
    lines, all_ok = [head], True
    metrics = seed_metrics(scenario, params, n)
    if csv_path is not None:
        import csv
        names = list(metrics[0][0]) if metrics else []
        with atomic_path(Path(csv_path)) as tmp, tmp.open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["seed", "method", *names])
            for seed, pair in enumerate(metrics):
                for method, m in zip(("proposed", "comparative"), pair):
                    w.writerow([seed, method, *(m[k] for k in names)])
    for seed, (p, c) in enumerate(metrics):
        all_ok &= bool(p["success"])
        lines.append(f"{seed:>4} {'yes' if p['success'] else 'NO':>3} {p['peak_force_mN']:>7.1f} "
                     f"{p['done_step']:>5.0f} {p['final_force_error_mN']:>6.2f} {p['final_position_error_um']:>8.2f} "
                     f"{p['rms_force_error_mN']:>6.1f} {p['slack_events']:>5.0f} | {c['peak_force_mN']:>9.1f} "
                     f"{c['rms_force_error_mN']:>8.1f} | {c['peak_force_mN'] / p['peak_force_mN']:>8.2f} "
                     f"{c['rms_force_error_mN'] / p['rms_force_error_mN']:>7.2f}")
    return "\n".join(lines), all_ok


def run(args) -> int:
    if not 1 <= args.seeds <= SEEDS_MAX:
        raise ConfigError(f"--seeds must be within 1..{SEEDS_MAX:,}, got {args.seeds}")
    scenario = scenario_from_args(args)
    writable_folder(args.out)
    summary = run_paper(scenario, params=args.params, seed=args.seed, out=args.out,
                        figures=not args.no_figures)
    print(f"scenario {scenario.name!r}, seed {summary['seed']}")
    print(metrics_table({"proposed": summary["proposed"], "comparative": summary["comparative"]}))
    r = summary["ratios_comparative_over_proposed"]
    print(f"comparative / proposed: peak force x{r['peak_force']:.2f}, RMS force error x{r['rms_force_error']:.2f}")
    figs = "" if args.no_figures else "fig7.png fig8.png fig9.png, "
    print(f"wrote {args.out}/ ({figs}proposed.csv comparative.csv, proposed.json comparative.json, metrics.json)")
    if args.seeds > 1:
        table, all_ok = seed_table(scenario, args.params, args.seeds, Path(args.out) / "seeds.csv")
        print(f"\nseeds 0-{args.seeds - 1} (peak, F err, RMS in mN; goal err: the leader's, um; "
              "'c/p': comparative / proposed)")
        print(table)
        print(f"wrote {args.out}/seeds.csv (every metric of both methods, a row a seed and method)")
        return 0 if all_ok else 1
    return 0
