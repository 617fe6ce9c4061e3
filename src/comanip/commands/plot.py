"""``comanip plot``: draw a bench run (both agents as their own programs) from its logs.

``comanip plot DIR`` reads ``leader.jsonl``, ``follower.jsonl`` and, from the simulated
bench, ``bench.jsonl`` in DIR (what ``comanip demo --out DIR`` writes) and writes
``DIR/run.png``. On a real bench the two agents' logs may live on two machines: give them
with ``--leader-log`` and ``--follower-log``. The scenario (the desired force, the goal,
``max_force`` drawn as references) defaults to the one named in the logs.
"""

from __future__ import annotations

import sys
from pathlib import Path

from comanip.commands._common import scenario_from_args


def add_arguments(p) -> None:
    p.add_argument("directory", nargs="?", default=None, help="a folder with leader.jsonl, follower.jsonl, bench.jsonl")
    p.add_argument("--leader-log", default=None, help="the leader agent's log (default: DIR/leader.jsonl)")
    p.add_argument("--follower-log", default=None, help="the follower agent's log (default: DIR/follower.jsonl)")
    p.add_argument("--bench-log", default=None, help="the simulated bench's log (default: DIR/bench.jsonl)")
    p.add_argument("--out", default=None, help="the PNG to write (default: DIR/run.png, or run.png)")
    p.add_argument("--scenario", default=None,
                   help="the scenario for the reference lines (default: the one the logs name)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scenario entry (repeatable)")


def plot_run(directory=None, *, leader=None, follower=None, bench=None, scenario=None, out=None,
             events=None) -> Path:
    """Load a run (:func:`comanip.hardware.runlog.load_run`), draw it
    (:func:`comanip.figures.bench_run_figure`, with its ``events``) and write the PNG; returns
    its path."""
    import matplotlib.pyplot as plt

    from comanip.figures import bench_run_figure
    from comanip.files import save_figure
    from comanip.hardware.runlog import load_run
    from comanip.scenarios import load_scenario

    run = load_run(directory, leader=leader, follower=follower, bench=bench)
    if scenario is None and run.scenario:
        try:
            scenario = load_scenario(run.scenario)
        except ValueError:     # a scenario file that is not here (ConfigError): draw without references
            scenario = None
    fig = bench_run_figure(run, scenario, events=events)
    path = Path(out) if out else (Path(directory) if directory else Path(".")) / "run.png"
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        save_figure(fig, path, dpi=100)
    finally:
        plt.close(fig)
    return path


def run(args) -> int:
    if args.directory is None and args.leader_log is None and args.follower_log is None:
        print("comanip plot: give a folder of logs, or --leader-log / --follower-log", file=sys.stderr)
        return 2
    if args.overrides and not args.scenario:
        from comanip.config import ConfigError
        raise ConfigError("--set: give --scenario too (the overrides apply to it; the logs' own scenario "
                          "is drawn as it was run)")
    scenario = scenario_from_args(args) if args.scenario else None
    try:
        path = plot_run(args.directory, leader=args.leader_log, follower=args.follower_log, bench=args.bench_log,
                        scenario=scenario, out=args.out)
    except (ValueError, OSError) as e:
        print(f"comanip plot: {e}", file=sys.stderr)
        return 2
    print(f"wrote {path}")
    return 0
