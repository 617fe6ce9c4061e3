"""``comanip run``: one episode of any scenario and method; prints its metrics, saves its log.

Exit status: 0 if the episode succeeded, 1 if not (one line on stderr says which criterion
failed and, when an arm stopped, why: its ``arm_reason``), 2 for a bad scenario, option,
``--out`` or ``--mcap`` (checked before the episode runs).
"""

from __future__ import annotations

import sys

from comanip.commands._common import (add_method_argument, add_scenario_arguments, metrics_table, scenario_from_args,
                                      writable_folder)
from comanip.episode import failed_criteria, run_episode, success_tolerances


def add_arguments(p) -> None:
    add_scenario_arguments(p)
    add_method_argument(p)
    p.add_argument("--out", default=None, help="folder for <scenario>-<method>.csv/.json")
    p.add_argument("--mcap", default=None, metavar="FILE",
                   help="also write the episode as MCAP (ROS 2 poses and wrenches, JSON diagnostics: "
                        "Foxglove, PlotJuggler; the extra 'mcap')")
    p.add_argument("--guard", action="store_true",
                   help="a safety guard between each planner and its stage: the agents' rules, with 5 %% of "
                        "max_force in reserve (an agent holds 20 %%: on a bench the arms do not move in step)")


def run(args) -> int:
    scenario = scenario_from_args(args)
    if args.out:
        writable_folder(args.out)
    if args.mcap:
        from comanip.hardware.options import output_file
        from comanip.recording import require
        output_file("--mcap", args.mcap)
        require()
    result = run_episode(scenario, args.method, params=args.params, seed=args.seed, guard=args.guard)
    force_tol, position_tol = success_tolerances(scenario)
    print(f"scenario {scenario.name!r}, seed {result.seed}{', guard on' if args.guard else ''}")
    print(metrics_table({args.method: result.metrics}))
    print(f"(success: both done, final force error <= {force_tol:g} mN, leader within {position_tol:g} um "
          f"of its goal, no force above {scenario.max_force_mN:g} mN)")
    if result.extras.get("guard_reason"):
        print(f"guard stopped the episode: {result.extras['guard_reason']}")
    if args.out:
        paths = result.save(args.out)
        print(f"wrote {paths['log']} and {paths['metrics']}")
    if args.mcap:
        print(f"wrote {result.to_mcap(args.mcap)}")
    if result.metrics["success"]:
        return 0
    reasons = failed_criteria(result.metrics, scenario)
    if result.extras.get("arm_reason"):
        reasons.append(result.extras["arm_reason"])
    why = "; ".join(reasons) or "success is 0"
    print(f"comanip: the episode did not succeed: {why}", file=sys.stderr)
    return 1
