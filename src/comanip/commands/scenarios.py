"""``comanip scenarios``: list the shipped scenarios, or print one as it is loaded (JSON) or as
its TOML file (a start for a scenario of one's own: ``comanip scenarios paper --toml > my.toml``)."""

from __future__ import annotations

import json

from comanip.scenarios import load_scenario, scenario_names, scenario_text


def add_arguments(p) -> None:
    p.add_argument("name", nargs="?", help="print this scenario (validated) as JSON")
    p.add_argument("--toml", action="store_true",
                   help="print the shipped scenario's TOML file instead, comments and all, to copy and edit "
                        "(then: comanip run --scenario my.toml)")


def run(args) -> int:
    from comanip.config import ConfigError
    if args.toml:
        if not args.name:
            raise ConfigError("--toml: name the scenario to print (comanip scenarios lists them)")
        print(scenario_text(args.name), end="")
        return 0
    if args.name:
        print(json.dumps(load_scenario(args.name).to_dict(), indent=2))
        return 0
    for name in scenario_names():
        print(f"{name:<24} {load_scenario(name).description}")
    return 0
