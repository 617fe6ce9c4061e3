"""``comanip run``: one episode of any scenario and method; prints its metrics, saves its log."""

from __future__ import annotations

from comanip.commands._common import add_method_argument, add_scenario_arguments, metrics_table, scenario_from_args
from comanip.episode import run_episode


def add_arguments(p) -> None:
    add_scenario_arguments(p)
    add_method_argument(p)
    p.add_argument("--out", default=None, help="folder for <scenario>-<method>.csv/.json")


def run(args) -> int:
    scenario = scenario_from_args(args)
    result = run_episode(scenario, args.method, params=args.params, seed=args.seed)
    print(metrics_table({args.method: result.metrics}))
    if args.out:
        paths = result.save(args.out)
        print(f"wrote {paths['log']} and {paths['metrics']}")
    return 0 if result.metrics["success"] else 1
