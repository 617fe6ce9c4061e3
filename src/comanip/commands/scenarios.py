"""``comanip scenarios``: list the shipped scenarios, or print one as it is loaded."""

from __future__ import annotations

import json

from comanip.scenarios import load_scenario, scenario_names


def add_arguments(p) -> None:
    p.add_argument("name", nargs="?", help="print this scenario (validated) as JSON")


def run(args) -> int:
    if args.name:
        print(json.dumps(load_scenario(args.name).to_dict(), indent=2))
        return 0
    for name in scenario_names():
        print(f"{name:<24} {load_scenario(name).description}")
    return 0
