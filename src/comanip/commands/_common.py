"""Options and printing shared by the subcommands."""

from __future__ import annotations

import argparse
import math

from comanip.config import ConfigError
from comanip.scenarios import Scenario, load_scenario

METRIC_LABELS = {
    "peak_force_mN": "peak force (mN)",
    "settle_step": "steps until |F - F_d| stays within 10 %",
    "done_step": "steps until both done",
    "final_force_error_mN": "final force error (mN)",
    "final_position_error_um": "final leader position error (um)",
    "rms_force_error_mN": "RMS force error (mN)",
    "slack_events": "slack events",
    "over_limit_steps": "steps above max_force",
    "success": "success (1 = yes)",
}


def add_scenario_arguments(p: argparse.ArgumentParser, default: str = "paper") -> None:
    p.add_argument("--scenario", default=default, help="a shipped scenario name or a .toml path (default: %(default)s)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scenario entry, e.g. --set sensor.noise_mN=0.5 (repeatable)")
    p.add_argument("--params", default=None, help="a parameter file (as written by `comanip tune`)")
    p.add_argument("--seed", type=int, default=None, help="seed (default: the scenario's)")


def add_method_argument(p: argparse.ArgumentParser, what: str = "the method",
                        note: str = "") -> None:
    """``--method``: one of :data:`comanip.episode.METHODS` or an alias of one."""
    from comanip.episode import METHOD_ALIASES, METHODS
    p.add_argument("--method", default="proposed", choices=sorted((*METHODS, *METHOD_ALIASES)),
                   help=f"{what}: proposed (also: paper), comparative or robust{note} (default: %(default)s)")


def parse_value(text: str):
    import tomllib
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def scenario_from_args(args) -> Scenario:
    scenario = load_scenario(args.scenario)
    if args.overrides:
        pairs = {}
        for item in args.overrides:
            key, sep, value = item.partition("=")
            if not sep:
                raise ConfigError(f"--set {item}: expected KEY=VALUE")
            pairs[key.strip()] = parse_value(value.strip())
        scenario = scenario.with_overrides(**pairs)
    return scenario


def metrics_table(columns: dict[str, dict]) -> str:
    """A plain-text table: one row a metric, one column a method."""
    names = list(columns)
    width = max(len(v) for v in METRIC_LABELS.values())
    lines = [f"{'':<{width}}  " + "  ".join(f"{n:>12}" for n in names)]
    for key, label in METRIC_LABELS.items():
        cells = []
        for n in names:
            v = columns[n].get(key, float("nan"))
            cells.append(f"{'never':>12}" if isinstance(v, float) and math.isnan(v) else f"{v:>12.2f}")
        lines.append(f"{label:<{width}}  " + "  ".join(cells))
    return "\n".join(lines)
