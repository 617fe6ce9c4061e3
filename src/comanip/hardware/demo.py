"""``comanip demo --processes``: the bench and both arms as three separate OS processes.

Starts ``comanip bench`` (ports to a file, true state to a JSONL log) and, beside it,
``comanip agent leader`` and ``comanip agent follower`` with ``--ports-wait`` (each loads the
engine while the bench starts, then connects to its own endpoints) and ``--wait-start``;
once both report ready, tells both the same start time on their stdin (the operator's "go";
with one clock the arms then tick together and share nothing else), waits for both to finish
(``--timeout``), stops the bench with SIGTERM and prints the outcome, from the bench's
true-state log and the agents' timing reports: the leader's final error to its goal (um), the
final force against the desired one (mN), the peak force (mN), each agent's achieved rate and
late cycles, and the same scenario's in-process simulation (``run_episode``) for comparison. Every process it
started is stopped before it returns, whatever happens, and ends by itself if the demo is
killed (:mod:`comanip.lifeline`).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from comanip.hardware.benchd import read_log
from comanip.lifeline import child_environment

__all__ = ["add_arguments", "run", "outcome"]


def add_arguments(p) -> None:
    from comanip.commands._common import add_scenario_arguments
    from comanip.hardware.agent import SENSOR_TIMEOUT_S
    add_scenario_arguments(p)
    p.add_argument("--processes", action="store_true", default=True,
                   help="run the bench and each arm as a separate OS process (the only mode; default)")
    from comanip.commands._common import add_method_argument
    add_method_argument(p, "both agents' planner method")
    p.add_argument("--rate", type=float, default=100.0, help="agents' planning rate in Hz (default: %(default)s)")
    p.add_argument("--bench-rate", type=float, default=200.0, help="bench physics/log rate in Hz")
    p.add_argument("--sensor-rate", type=float, default=1000.0, help="simulated Net F/T records per second")
    p.add_argument("--max-steps", type=int, default=None, help="agents' cycle limit (default: the scenario's max_steps)")
    p.add_argument("--done-cycles", type=int, default=1, help="agents exit after this many done cycles in a row")
    p.add_argument("--move-phase", type=float, default=0.3,
                   help="agents command their move this fraction of a period after the tick (default: %(default)s)")
    p.add_argument("--catch-up", type=float, default=0.5,
                   help="agents start an overrun cycle at once if its tick is less than this fraction of a "
                        "period past (default: %(default)s)")
    p.add_argument("--stage", choices=("line", "ds102"), default="line",
                   help="what the bench's stages speak and the agents drive: the line protocol (default) or "
                        "simulated Suruga Seiki DS102 controllers (bench and agent --stage-protocol ds102; the "
                        "agents pipeline their queries, --ds102-pipeline)")
    p.add_argument("--ds102-sequential", action="store_true",
                   help="with --stage ds102: the agents ask one query at a time (the driver's default), "
                        "not pipelined")
    p.add_argument("--tare-watch", action=argparse.BooleanOptionalAction, default=True,
                   help="the agents' guards suspect a tare when a reading falls to near zero (agent --tare-watch; "
                        "default: on)")
    p.add_argument("--sensor-timeout", type=float, default=None,
                   help="each agent stops its stage after this many seconds without a Net F/T record "
                        f"(default: the agent's, {SENSOR_TIMEOUT_S:g} s)")
    p.add_argument("--timeout", type=float, default=120.0, help="seconds to wait for the agents (default: %(default)s)")
    p.add_argument("--out", default=None, help="directory for the ports file and the logs (default: a temporary one)")
    p.add_argument("--realtime", action="store_true",
                   help="run the bench and the agents under SCHED_FIFO (best effort; needs the privilege)")
    p.add_argument("--kill", choices=("leader", "follower"), default=None,
                   help="SIGKILL this arm's agent --kill-after s into the run (a crashed arm: its stage is "
                        "left as it is); the outcome then reports how the other arm stopped")
    p.add_argument("--kill-after", type=float, default=1.0, help="seconds after the start for --kill (default: %(default)s)")
    p.add_argument("--mcap", default=None, metavar="DIR|PREFIX",
                   help="each agent records its run as MCAP (agent --mcap): DIR/leader.mcap and DIR/follower.mcap "
                        "for a folder (one that exists, or a path ending in /), else PREFIX-leader.mcap and "
                        "PREFIX-follower.mcap (the extra 'mcap')")
    p.add_argument("--no-figure", action="store_true", help="do not draw the run (OUT/run.png, as `comanip plot`)")
    p.add_argument("--json", action="store_true", help="print the outcome as one JSON line only")
    p.add_argument("--strict", action="store_true", help="exit 1 when the done-when criteria are not all met")


#: Seconds the bench may take to write its ports file (the agents wait as long for it).
BENCH_START_S = 20.0


def _cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "comanip.cli", *args]


def _stop(proc: subprocess.Popen, timeout: float = 5.0) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=timeout)


def _wait_file(path: Path, proc: subprocess.Popen, timeout: float) -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if path.exists():
            return json.loads(path.read_text())
        if proc.poll() is not None:
            raise RuntimeError(f"the bench exited ({proc.returncode}) before writing {path}")
        time.sleep(0.02)
    raise RuntimeError(f"the bench wrote no {path} within {timeout:g} s")


def _wait_ready(proc: subprocess.Popen, role: str, timeout: float) -> None:
    import selectors
    sel = selectors.DefaultSelector()
    sel.register(proc.stdout, selectors.EVENT_READ)
    deadline = time.monotonic() + timeout
    try:
        while time.monotonic() < deadline:
            if not sel.select(timeout=max(deadline - time.monotonic(), 0.0)):
                break
            line = proc.stdout.readline()
            if not line:
                raise RuntimeError(f"the {role} agent exited ({proc.wait()}) before it was ready")
            try:
                if json.loads(line).get("event") == "ready":
                    return
            except json.JSONDecodeError:
                continue
    finally:
        sel.close()
    raise RuntimeError(f"the {role} agent was not ready within {timeout:g} s")


def _read_peak(rows: list[dict]) -> float:
    """The largest force magnitude (mN) an agent read at its planning instants (its step log)."""
    norms = [float(np.linalg.norm(r["force"])) for r in rows
             if r.get("event") == "step" and r.get("force") is not None and np.all(np.isfinite(r["force"]))]
    return max(norms, default=float("nan"))


def _bench_peak(bench_rows: list[dict]) -> float:
    """The largest true force (mN) the bench logged at any instant (``peak_mN`` of each row,
    ``peak_force_mN`` of its stop line)."""
    states = [r for r in bench_rows if r.get("event") in ("state", "stop")]
    return float(max([r.get("peak_mN", r.get("force_norm", 0.0)) for r in states]
                     + [r["peak_force_mN"] for r in states if "peak_force_mN" in r], default=float("nan")))


def outcome(scenario, bench_rows: list[dict], timings: dict, codes: dict, seed: int | None = None,
            agent_rows: dict[str, list[dict]] | None = None, method: str = "proposed") -> dict:
    """The demo's outcome from the bench log, the agents' logs and timing, and exit codes.

    Two peaks are reported. ``peak_force_mN`` is the bench's truth between any two moves,
    including the instant after one arm has moved and before the other has: a state the
    in-process simulation, which moves both arms at once, never has. ``read_peak_force_mN``
    is the largest force either arm read at its planning instants, the quantity the
    simulation's ``peak_force_measured_mN`` is; the criterion compares these two.
    """
    from comanip.episode import run_episode
    states = [r for r in bench_rows if r.get("event") in ("state", "stop")]
    last = states[-1]
    goal = np.asarray(scenario.leader.goal_um, float)
    fd = np.asarray(scenario.follower.desired_force_mN, float)
    f = np.asarray(last["force_b"], float)
    peak = _bench_peak(bench_rows)
    sim = run_episode(scenario, method, seed=seed).metrics
    # the same episode with each arm behind the agents' guard: the bench's own reference
    from comanip.hardware.agent import guard_options
    sim_g = run_episode(scenario, method, seed=seed, guard=guard_options(scenario)).metrics
    read_peak = max((_read_peak(r) for r in (agent_rows or {}).values()), default=float("nan"))
    out = {
        "scenario": scenario.name,
        "method": method,
        "leader_position_error_um": float(np.linalg.norm(np.asarray(last["x_a"]) - goal)),
        "final_force_mN": [round(float(x), 3) for x in f],
        "desired_force_mN": fd.tolist(),
        "final_force_error_mN": float(np.linalg.norm(f - fd)),
        "peak_force_mN": float(peak),
        "sim_peak_force_mN": sim["peak_force_mN"],
        "sim_steps": sim["steps"],
        "peak_vs_sim_pct": 100.0 * (float(peak) - sim["peak_force_mN"]) / sim["peak_force_mN"],
        "read_peak_force_mN": read_peak,
        "sim_read_peak_force_mN": sim["peak_force_measured_mN"],
        "sim_guarded_read_peak_force_mN": sim_g["peak_force_measured_mN"],
        "sim_guarded_steps": sim_g["steps"],
        "agents": {role: {k: t.get(k) for k in ("code", "reason", "steps", "rate_hz", "late_cycles", "late_pct",
                                                "skipped_ticks", "jitter_ms", "work_ms", "guard", "scheduling")}
                   for role, t in timings.items()},
        "exit_codes": codes,
    }
    # The agents' read peak against the in-process episode run as they run: behind the same guard
    # when they are guarded (the guard lowers the peak), else without one.
    guarded = bool(timings) and all(t.get("guard") for t in timings.values())
    ref = sim_g["peak_force_measured_mN"] if guarded else sim["peak_force_measured_mN"]
    out["read_peak_reference"] = "guarded simulation" if guarded else "simulation"
    out["read_peak_vs_sim_pct"] = 100.0 * (read_peak - ref) / ref
    rates = [t.get("rate_hz") or 0.0 for t in timings.values()]
    lates = [t.get("late_pct", 100.0) for t in timings.values()]
    out["criteria"] = {
        "leader_within_1um": out["leader_position_error_um"] <= 1.0,
        "force_within_10mN": out["final_force_error_mN"] <= 10.0,
        "peak_within_10pct_of_sim": abs(out["read_peak_vs_sim_pct"]) <= 10.0,
        "rate_at_least_100Hz": bool(rates) and min(rates) >= 99.95 and len(rates) == 2,   # 100 Hz, to rounding
        "late_under_1pct": bool(lates) and max(lates) < 1.0 and len(lates) == 2,
    }
    out["criteria"]["all"] = all(out["criteria"].values())
    return out


def kill_outcome(scenario, bench_rows: list[dict], agent_rows: dict[str, list[dict]], killed: str,
                 killed_at_wall: float, codes: dict) -> dict:
    """How the surviving arm stopped after ``killed``'s program was killed at ``killed_at_wall``
    (``time.time()``, s): its exit reason and code, the seconds from the kill to the end of
    its last cycle that moved its stage and to its exit, and the bench's peak force (any
    instant) over the whole run."""
    other = "follower" if killed == "leader" else "leader"
    rows = agent_rows.get(other, [])
    steps = [r for r in rows if r.get("event") == "step"]
    # A move happens in the cycle that commands it: a step line whose executed step is nonzero
    # and (for all but the last) whose next read-back differs (a step below the stage's
    # resolution moves nothing).
    moves = [a["t_wall"] for a, b in zip(steps, steps[1:] + [None])
             if np.any(np.asarray(a.get("step", [0.0] * 3)) != 0) and (b is None or a["position"] != b["position"])]
    end = next((r for r in reversed(rows) if r.get("event") == "end"), None)
    peak = _bench_peak(bench_rows)
    out = {
        "killed": killed,
        "survivor": other,
        "survivor_code": codes.get(other),
        "survivor_reason": end["reason"] if end else "no end line",
        "last_move_after_kill_s": max(max(moves) - killed_at_wall, 0.0) if moves else 0.0,
        "stopped_after_kill_s": (end["t_wall"] - killed_at_wall) if end else float("nan"),
        "peak_force_mN": float(peak),
        "max_force_mN": float(scenario.max_force_mN),
    }
    out["criteria"] = {
        "survivor_stopped_by_itself": end is not None and (
            codes.get(other) == 4 or (codes.get(other) == 0 and end.get("reason") == "done")),
        "peak_below_max_force": float(peak) <= scenario.max_force_mN,
    }
    out["criteria"]["all"] = all(out["criteria"].values())
    return out


def _criteria_line(o: dict) -> str:
    return "  criteria: " + ", ".join(f"{k}={'yes' if v else 'NO'}" for k, v in o["criteria"].items())


def _print_human(o: dict) -> None:
    print(f"scenario {o['scenario']}: three processes over loopback")
    print(f"  leader's final error to goal   {o['leader_position_error_um']:.3f} um")
    print(f"  final force                    {o['final_force_mN']} mN (desired {o['desired_force_mN']}, "
          f"error {o['final_force_error_mN']:.2f} mN)")
    ref = o["sim_guarded_read_peak_force_mN"] if o["read_peak_reference"] == "guarded simulation" \
        else o["sim_read_peak_force_mN"]
    print(f"  peak force read by the arms    {o['read_peak_force_mN']:.1f} mN; in-process {o['read_peak_reference']} "
          f"{ref:.1f} mN ({o['read_peak_vs_sim_pct']:+.1f} %; unguarded {o['sim_read_peak_force_mN']:.1f} mN)")
    steps = {r: a.get("steps") for r, a in o["agents"].items()}
    print(f"  cycles                         leader {steps.get('leader')}, follower {steps.get('follower')}; "
          f"in-process simulation {o['sim_steps']:.0f} steps, {o['sim_guarded_steps']:.0f} with the agents' guard "
          f"(read peak {o['sim_guarded_read_peak_force_mN']:.1f} mN)")
    print(f"  peak force, bench, any instant {o['peak_force_mN']:.1f} mN (includes the instants between "
          f"one arm's move and the other's)")
    for role, a in o["agents"].items():
        jit = a.get("jitter_ms") or {}
        print(f"  {role:<8} exit {a['code']} ({a['reason']}), {a['steps']} cycles at {a['rate_hz']} Hz, "
              f"late {a['late_cycles']} ({a['late_pct']} %), skipped ticks {a.get('skipped_ticks')}, "
              f"start lateness p99 {jit.get('p99', float('nan')):.2f} ms")
    print(_criteria_line(o))
    print(f"  logs in {o['out_dir']}" + (f", figure {o['figure']}" if o.get("figure") else "")
          + (f", MCAP {', '.join(o['mcap'].values())}" if o.get("mcap") else "")
          + " (--json: this outcome as one JSON line)", flush=True)


def mcap_paths(spec: str | None) -> dict[str, Path]:
    """The agents' MCAP files of ``--mcap`` (none without it): in a folder (``spec`` an existing
    folder, or ending in a path separator) ``leader.mcap`` and ``follower.mcap``, else
    ``<spec>-leader.mcap`` and ``<spec>-follower.mcap`` (a ``.mcap`` suffix of ``spec`` dropped)."""
    if spec is None:
        return {}
    if spec.endswith(("/", os.sep)) or Path(spec).is_dir():
        return {role: Path(spec) / f"{role}.mcap" for role in ("leader", "follower")}
    stem = spec[:-5] if spec.endswith(".mcap") else spec
    return {role: Path(f"{stem}-{role}.mcap") for role in ("leader", "follower")}


def check_arguments(args) -> None:
    """One-line :class:`~comanip.config.ConfigError` for a bad option, before anything starts."""
    from comanip.hardware import options
    from comanip.hardware.agent import check_cycle_options, check_sensor_timeout
    check_cycle_options(args)                         # what both agents are given: their checks
    check_sensor_timeout(args.sensor_timeout)
    options.number("--bench-rate", args.bench_rate, 0, 10_000, low_open=True, unit="Hz")
    options.number("--sensor-rate", args.sensor_rate, 0, 100_000, low_open=True, unit="Hz")
    options.number("--timeout", args.timeout, 0, 86_400, low_open=True, unit="s")
    options.number("--kill-after", args.kill_after, 0, 3600, unit="s")
    if args.out is not None and Path(args.out).exists() and not Path(args.out).is_dir():
        from comanip.config import ConfigError
        raise ConfigError(f"--out {args.out}: not a directory")
    paths = mcap_paths(getattr(args, "mcap", None))
    if paths:
        from comanip.config import ConfigError
        from comanip.recording import require
        require()
        folder = paths["leader"].parent
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise ConfigError(f"--mcap {args.mcap}: cannot make {str(folder)!r}: {e.strerror or e}") from None
        for path in paths.values():
            options.output_file("--mcap", path)


def _draw(o: dict, args, out_dir: Path, scenario, events=None) -> None:
    """Draw the run into ``OUT/run.png`` (``comanip plot``; ``events`` as
    :func:`comanip.figures.bench_run_figure` takes them) unless ``--no-figure``; its path goes
    into the outcome as ``figure``."""
    if args.no_figure:
        return
    from comanip.commands.plot import plot_run
    try:
        o["figure"] = str(plot_run(out_dir, scenario=scenario, events=events))
    except (ValueError, OSError, KeyError) as e:      # a figure is a bonus: the outcome stands without it
        print(f"comanip demo: no figure: {e}", file=sys.stderr)


def run(args) -> int:
    from comanip.commands._common import scenario_from_args
    from comanip.config import ConfigError
    check_arguments(args)
    scenario = scenario_from_args(args)
    out_dir = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="comanip-demo-"))
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ConfigError(f"--out {out_dir}: {e.strerror or e}") from None
    ports_file, bench_log = out_dir / "ports.json", out_dir / "bench.jsonl"
    for stale in (ports_file, bench_log):
        stale.unlink(missing_ok=True)
    common = ["--scenario", args.scenario]
    for item in args.overrides:
        common += ["--set", item]
    if args.seed is not None:
        common += ["--seed", str(args.seed)]
    if args.params:
        common += ["--params", args.params]
    rt = ["--realtime"] if args.realtime else []
    max_steps = args.max_steps if args.max_steps is not None else scenario.max_steps
    mcap = mcap_paths(getattr(args, "mcap", None))
    procs: dict[str, subprocess.Popen] = {}
    codes: dict[str, int | None] = {}
    # The engine is compiled (or loaded) here first: on a cold cache the bench and both agents
    # would each compile it at once, and an agent would not be ready within its time.
    from comanip.episode import warm_up
    warm_up()
    try:
        procs["bench"] = subprocess.Popen(
            _cmd("bench", *common, "--ports-file", str(ports_file), "--log", str(bench_log),
                 "--rate", str(args.bench_rate), "--sensor-rate", str(args.sensor_rate),
                 "--stage-protocol", args.stage, *rt),
            stdout=subprocess.DEVNULL, env=child_environment())
        # The agents start beside the bench: each loads the engine while the bench starts, then
        # reads the bench's ports file once it is there.
        for role in ("leader", "follower"):
            (out_dir / f"{role}.jsonl").unlink(missing_ok=True)
            (out_dir / f"{role}-timing.json").unlink(missing_ok=True)
            procs[role] = subprocess.Popen(
                _cmd("agent", role, *common, "--ports-file", str(ports_file), "--ports-wait", str(BENCH_START_S),
                     "--rate", str(args.rate),
                     "--max-steps", str(max_steps), "--done-cycles", str(args.done_cycles), "--wait-start", *rt,
                     "--move-phase", str(args.move_phase), "--catch-up", str(args.catch_up),
                     "--method", args.method, "--tare-watch" if args.tare_watch else "--no-tare-watch",
                     "--stage-protocol", args.stage,
                     *(["--ds102-pipeline"] if args.stage == "ds102" and not args.ds102_sequential else []),
                     *(["--sensor-timeout", str(args.sensor_timeout)] if args.sensor_timeout is not None else []),
                     "--log", str(out_dir / f"{role}.jsonl"), "--timing-file", str(out_dir / f"{role}-timing.json"),
                     *(["--mcap", str(mcap[role])] if mcap else [])),
                stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=child_environment())
        _wait_file(ports_file, procs["bench"], BENCH_START_S)
        for role in ("leader", "follower"):
            _wait_ready(procs[role], role, 30.0)
        start_at = time.time() + 0.1      # the operator's "go": one start time, told to each arm
        for role in ("leader", "follower"):
            procs[role].stdin.write(f"{start_at!r}\n")
            procs[role].stdin.flush()
        deadline = time.monotonic() + args.timeout
        killed_at = None
        if args.kill:
            time.sleep(max(start_at + args.kill_after - time.time(), 0.0))
            procs[args.kill].kill()
            killed_at = time.time()
        for role in ("leader", "follower"):
            try:
                codes[role] = procs[role].wait(timeout=max(deadline - time.monotonic(), 0.1))
            except subprocess.TimeoutExpired:
                print(f"comanip demo: the {role} agent did not finish within {args.timeout:g} s; stopping it",
                      file=sys.stderr)
                _stop(procs[role])
                codes[role] = procs[role].returncode
        _stop(procs["bench"])
        codes["bench"] = procs["bench"].returncode
    except RuntimeError as e:
        print(f"comanip demo: {e}", file=sys.stderr)
        return 1
    finally:
        for p in procs.values():
            _stop(p)
            for pipe in (p.stdin, p.stdout):
                if pipe is not None:
                    pipe.close()
    timings = {}
    for role in ("leader", "follower"):
        path = out_dir / f"{role}-timing.json"
        timings[role] = json.loads(path.read_text()) if path.exists() else {"code": codes.get(role), "reason": "no report"}
    try:
        agent_rows = {role: read_log(out_dir / f"{role}.jsonl") for role in ("leader", "follower")
                      if (out_dir / f"{role}.jsonl").exists()}
        bench_rows = read_log(bench_log)
    except (OSError, ValueError) as e:     # the logs are the processes' own: this is no input of the user's
        print(f"comanip demo: cannot read the run's logs in {out_dir}: {e}", file=sys.stderr)
        return 1
    if args.kill:
        o = kill_outcome(scenario, bench_rows, agent_rows, args.kill, killed_at, codes)
        o["out_dir"] = str(out_dir)
        o["stage"] = args.stage + ("-sequential" if args.stage == "ds102" and args.ds102_sequential else "")
        if mcap:
            o["mcap"] = {role: str(path) for role, path in mcap.items()}
        _draw(o, args, out_dir, scenario, events={f"the {args.kill} killed": killed_at})
        if args.json:
            print(json.dumps(o), flush=True)
        else:
            print(f"scenario {scenario.name}: the {args.kill} agent killed {args.kill_after:g} s into the run")
            print(f"  {o['survivor']} exit {o['survivor_code']} ({o['survivor_reason']}): last move "
                  f"{o['last_move_after_kill_s']:.3f} s and exit {o['stopped_after_kill_s']:.3f} s after the kill")
            print(f"  peak force, bench, any instant {o['peak_force_mN']:.1f} mN (limit {o['max_force_mN']:g} mN)")
            print(_criteria_line(o))
            print(f"  logs in {o['out_dir']}" + (f", figure {o['figure']}" if o.get("figure") else "")
                  + (f", MCAP {', '.join(o['mcap'].values())}" if mcap else ""), flush=True)
        return 0 if o["criteria"]["all"] and codes.get("bench") == 0 else 1
    o = outcome(scenario, bench_rows, timings, codes, seed=args.seed, agent_rows=agent_rows, method=args.method)
    o["out_dir"] = str(out_dir)
    o["stage"] = args.stage + ("-sequential" if args.stage == "ds102" and args.ds102_sequential else "")
    if mcap:
        o["mcap"] = {role: str(path) for role, path in mcap.items()}
    _draw(o, args, out_dir, scenario)
    o["load_avg"] = os.getloadavg()
    if args.json:
        print(json.dumps(o), flush=True)
    else:
        _print_human(o)
    if any(codes.get(r) not in (0,) for r in ("leader", "follower")) or codes.get("bench") != 0:
        return 1
    return 1 if args.strict and not o["criteria"]["all"] else 0


if __name__ == "__main__":  # pragma: no cover
    from comanip.cli import main
    sys.exit(main(["demo", *sys.argv[1:]]))
