"""Options and printing shared by the subcommands."""

from __future__ import annotations

import argparse
import math
import tempfile
from pathlib import Path

from comanip.config import ConfigError, check_seed, parse_toml_value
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
#: Metrics that count (steps, events, yes/no): printed as whole numbers.
COUNT_METRICS = {"settle_step", "done_step", "steps", "slack_events", "over_limit_steps", "success",
                 "guard_held_steps", "guard_scaled_steps", "guard_stopped"}


class _SetFile(argparse.Action):
    """``--set-file FILE``: one more item of ``--set``'s list, ``@FILE``, applied in its place."""

    def __call__(self, parser, namespace, value, option_string=None):
        setattr(namespace, self.dest, [*(getattr(namespace, self.dest, None) or []), "@" + value])


def add_scenario_arguments(p: argparse.ArgumentParser, default: str = "paper", params: bool = True) -> None:
    """``--scenario``, ``--set``, ``--set-file``, ``--params`` (unless ``params`` is false) and ``--seed``."""
    p.add_argument("--scenario", default=default, help="a shipped scenario name or a .toml path (default: %(default)s)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scenario entry, e.g. --set sensor.noise_mN=0.5 (repeatable)")
    p.add_argument("--set-file", dest="overrides", action=_SetFile, metavar="FILE",
                   help="override the scenario entries a TOML fragment holds (e.g. [wire] and [sensor] bias_mN, "
                        "as `comanip calibrate` writes them), in order with --set (repeatable)")
    if params:
        p.add_argument("--params", default=None, help="a parameter file (as written by `comanip tune`)")
    p.add_argument("--seed", type=int, default=None,
                   help="seed, 0..2**63-1 (default: the scenario's)")


def add_method_argument(p: argparse.ArgumentParser, what: str = "the method",
                        note: str = "") -> None:
    """``--method``: one of :data:`comanip.episode.METHODS` or an alias of one."""
    from comanip.episode import METHOD_ALIASES, METHODS
    p.add_argument("--method", default="proposed", choices=sorted((*METHODS, *METHOD_ALIASES)),
                   help=f"{what}: proposed (also: paper), comparative or robust{note} (default: %(default)s)")


def parse_value(text: str, where: str = "--set"):
    """A ``--set`` value: a TOML value (``2``, ``[1, 2, 3]``, ``"s"``), else the text itself."""
    return parse_toml_value(text, where)


def scenario_from_args(args) -> Scenario:
    """The scenario of ``--scenario`` with ``--set`` applied; ``--seed`` and ``--params`` (if
    any) checked too."""
    seed = getattr(args, "seed", None)
    if seed is not None:
        check_seed("--seed", seed)
    scenario = load_scenario(args.scenario)
    if args.overrides:
        pairs = {}
        for item in args.overrides:
            if item.startswith("@"):         # --set-file FILE (forwarded by `comanip demo` as --set @FILE)
                if not item[1:].strip():
                    raise ConfigError("--set-file: a file's name, got ''")
                pairs.update(fragment_overrides(item[1:], scenario))
                continue
            key, sep, value = item.partition("=")
            if not sep or not key.strip():
                raise ConfigError(f"--set {item}: expected KEY=VALUE")
            pairs[key.strip()] = parse_value(value.strip(), f"--set {key.strip()}")
        scenario = scenario.with_overrides(**pairs)
    params = getattr(args, "params", None)
    if params is not None and not str(params).strip():
        raise ConfigError("--params: a file's name, got ''")
    if params:                            # a bad --params file: one line now, before anything starts
        from comanip.planners.params import load_params
        scenario.planner_params(load_params(params))
    return scenario


def fragment_overrides(path: str | Path, scenario: Scenario | None = None) -> dict:
    """A scenario fragment (TOML: tables of scenario entries, e.g. ``[wire] stiffness = 69.3``) as
    ``--set`` pairs (``{"wire.stiffness": 69.3}``); with ``scenario``, every key must be one of
    its entries. A bad file or an unknown key is a one-line :class:`ConfigError` naming both."""
    from comanip.config import load_toml, show
    data = load_toml(path)
    if not data:
        raise ConfigError(f"--set-file {path}: no entries")
    known = scenario.to_dict() if scenario is not None else None
    pairs: dict = {}

    def walk(table, prefix, node):
        for key, value in table.items():
            name = f"{prefix}{key}"
            sub = node.get(key) if isinstance(node, dict) else None
            if node is not None and key not in node:
                raise ConfigError(f"--set-file {path}: {name}: no such scenario entry")
            if isinstance(value, dict) and (node is None or isinstance(sub, dict)):
                walk(value, f"{name}.", sub if node is not None else None)
            elif isinstance(value, dict):
                raise ConfigError(f"--set-file {path}: {name}: a table where the scenario has a value, "
                                  f"{show(value)}")
            else:
                pairs[name] = value

    walk(data, "", known)
    return pairs


def writable_folder(path: str | Path, option: str = "--out") -> Path:
    """``path`` as a folder this process can write into, made if missing; else a one-line
    :class:`ConfigError`. Called before any work, so that nothing runs whose result is lost."""
    if not str(path).strip():
        raise ConfigError(f"{option}: a folder's name, got {str(path)!r} (for this folder, give '.')")
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ConfigError(f"{option} {path}: is a file, not a folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=path):
            pass
    except OSError as exc:
        raise ConfigError(f"{option} {path}: cannot write there ({exc.strerror or exc})") from None
    return path


def metrics_table(columns: dict[str, dict]) -> str:
    """A plain-text table: one row a metric, one column a method."""
    names = list(columns)
    width = max(len(v) for v in METRIC_LABELS.values())
    lines = [f"{'':<{width}}  " + "  ".join(f"{n:>12}" for n in names)]
    for key, label in METRIC_LABELS.items():
        cells = []
        for n in names:
            v = columns[n].get(key, float("nan"))
            cells.append(_cell(key, v))
        lines.append(f"{label:<{width}}  " + "  ".join(cells))
    return "\n".join(lines)


def _cell(key: str, v) -> str:
    if isinstance(v, float) and math.isnan(v):
        return f"{'never':>12}"
    if key in COUNT_METRICS and float(v).is_integer():
        return f"{int(v):>12d}"
    return f"{v:>12.2f}"
