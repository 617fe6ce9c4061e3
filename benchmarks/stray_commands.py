"""Stray Net F/T commands: one RDT request from a foreign socket to a sensor box mid-run.

    python benchmarks/stray_commands.py --runs 20 --seed 0
    python benchmarks/stray_commands.py --runs 6 --commands STOP START --json

Each run is one ``comanip demo --processes`` (the paper scenario unless ``--scenario``).
Once the leader has logged its first cycle, at a random instant (``--window`` s after it,
uniform), one request datagram (``BIAS`` 0x0042, ``START`` 0x0002 or ``STOP`` 0x0000,
chosen at random) is sent from a new UDP socket on 127.0.0.1 to one of the two sensor boxes
(chosen at random); everything is drawn from ``--seed``. Per run it reports the command,
the arm, when it was sent, the bench's peak true force at any instant (the demo's
``peak_force_mN``), both agents' exit codes and reasons; then the worst peak over all runs
against ``max_force`` (500 mN in the paper scenario). Traffic goes to loopback only. Not
collected by pytest.
"""

from __future__ import annotations

import argparse
import json
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from comanip.files import write_text
from comanip.hardware.netft import CMD_BIAS, CMD_START_REALTIME, CMD_STOP, encode_request

COMMANDS = {"BIAS": CMD_BIAS, "START": CMD_START_REALTIME, "STOP": CMD_STOP}
ARMS = ("leader", "follower")


def _wait(condition, timeout_s: float, proc: subprocess.Popen):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        if proc.poll() is not None:
            return None
        time.sleep(0.005)
    return None


def _first_step_wall(log: Path) -> float | None:
    if not log.exists():
        return None
    for line in log.read_text().splitlines():
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue
        if row.get("event") == "step":
            return float(row["t_wall"])
    return None


def one_run(out: Path, command: str, arm: str, delay_s: float, demo_args: list[str]) -> dict:
    """One demo run with one stray ``command`` to ``arm``'s sensor ``delay_s`` after the
    leader's first cycle; the demo's outcome and what was sent."""
    out.mkdir(parents=True, exist_ok=True)
    proc = subprocess.Popen([sys.executable, "-m", "comanip.cli", "demo", "--processes", "--json", "--no-figure",
                             "--out", str(out), *demo_args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    sent_at = None
    try:
        t0 = _wait(lambda: _first_step_wall(out / "leader.jsonl"), 60.0, proc)
        if t0 is not None:
            ports = json.loads((out / "ports.json").read_text())
            host, port = ports[arm]["sensor"]
            time.sleep(max(t0 + delay_s - time.time(), 0.0))
            if proc.poll() is None:
                with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                    s.bind(("127.0.0.1", 0))
                    assert host == "127.0.0.1"
                    s.sendto(encode_request(COMMANDS[command]), (host, int(port)))
                sent_at = time.time() - t0
        stdout, stderr = proc.communicate(timeout=180)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    try:
        o = json.loads(stdout.strip().splitlines()[-1])
    except (IndexError, json.JSONDecodeError):
        o = {}
    agents = o.get("agents", {})
    return {"command": command, "arm": arm, "delay_s": round(delay_s, 3),
            "sent_after_s": None if sent_at is None else round(sent_at, 3),
            "peak_force_mN": o.get("peak_force_mN"), "read_peak_force_mN": o.get("read_peak_force_mN"),
            "exit_codes": o.get("exit_codes"), "demo_code": proc.returncode,
            "reasons": {r: a.get("reason") for r, a in agents.items()},
            "leader_position_error_um": o.get("leader_position_error_um"),
            "stderr": stderr.strip().splitlines()[-3:], "out": str(out)}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", type=int, default=20)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--commands", nargs="+", choices=sorted(COMMANDS), default=sorted(COMMANDS))
    p.add_argument("--window", type=float, nargs=2, default=(0.2, 2.5), metavar=("FROM", "TO"),
                   help="seconds after the leader's first cycle to send it in (default: 0.2 2.5)")
    p.add_argument("--scenario", default="paper")
    p.add_argument("--out", default=None, help="folder for the runs and results.json (default: a new temporary one)")
    p.add_argument("--tare-watch", action=argparse.BooleanOptionalAction, default=True,
                   help="the agents' guards with their tare rule and slack probe (demo --tare-watch; default: on)")
    p.add_argument("--json", action="store_true", help="print the results as one JSON line")
    args = p.parse_args(argv)
    if args.runs < 1 or not (0 <= args.window[0] <= args.window[1]):
        p.error("--runs >= 1 and 0 <= FROM <= TO")
    from comanip.scenarios import load_scenario
    max_force = load_scenario(args.scenario).max_force_mN
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="comanip-stray-"))
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(args.seed)
    rows = []
    for i in range(args.runs):
        command = str(rng.choice(args.commands))
        arm = str(rng.choice(ARMS))
        delay = float(rng.uniform(*args.window))
        demo_args = ["--scenario", args.scenario, "--tare-watch" if args.tare_watch else "--no-tare-watch"]
        row = one_run(out / f"run{i:02d}", command, arm, delay, demo_args)
        row["run"] = i
        rows.append(row)
        if not args.json:
            codes = row["exit_codes"] or {}
            peak = row["peak_force_mN"]
            print(f"{i:3d} {command:<5} -> {arm:<8} at {row['sent_after_s']} s: peak {peak if peak is None else round(peak, 1)} mN, "
                  f"exit leader {codes.get('leader')} ({row['reasons'].get('leader')}), follower {codes.get('follower')} "
                  f"({row['reasons'].get('follower')}), bench {codes.get('bench')}", flush=True)
    peaks = [r["peak_force_mN"] for r in rows if r["peak_force_mN"] is not None]
    worst = max(peaks, default=float("nan"))
    summary = {"runs": len(rows), "seed": args.seed, "max_force_mN": max_force, "worst_peak_mN": worst,
               "over_max_force": sum(pk > max_force for pk in peaks),
               "no_outcome": sum(r["peak_force_mN"] is None for r in rows),
               "by_command": {c: {"runs": sum(r["command"] == c for r in rows),
                                  "worst_peak_mN": max((r["peak_force_mN"] for r in rows
                                                        if r["command"] == c and r["peak_force_mN"] is not None),
                                                       default=None),
                                  "over_max_force": sum(r["command"] == c and (r["peak_force_mN"] or 0) > max_force
                                                        for r in rows)}
                              for c in args.commands}}
    write_text(out / "results.json", json.dumps({"summary": summary, "runs": rows}, indent=1) + "\n")
    if args.json:
        print(json.dumps({"summary": summary, "runs": rows}))
    else:
        print(f"worst peak force (bench, any instant) {worst:.1f} mN against max_force {max_force:g} mN; "
              f"{summary['over_max_force']} of {len(rows)} runs above it; by command: "
              + ", ".join(f"{c} {v['worst_peak_mN'] and round(v['worst_peak_mN'], 1)} mN "
                          f"({v['over_max_force']}/{v['runs']} over)" for c, v in summary["by_command"].items()))
        print(f"results in {out / 'results.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
