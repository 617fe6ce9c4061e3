"""The three-process demo, short: a near goal so that it finishes in a few seconds.

The agents wait 1 s for a sensor record (``--sensor-timeout 1``), not the 0.1 s default: five
processes share the test machine's cores, and one stalled 100-200 ms now and then would end
a run on a sensor timeout (tests/hardware/test_agent.py tests that timeout itself)."""

import json
import subprocess
import sys


def test_demo_runs_three_processes_and_prints_the_outcome(tmp_path):
    p = subprocess.run([sys.executable, "-m", "comanip.cli", "demo", "--processes", "--json",
                        "--set", "leader.goal_um=[10.0, 12.0, 2.0]", "--max-steps", "400", "--timeout", "30",
                        "--sensor-timeout", "1", "--out", str(tmp_path)], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    o = json.loads(p.stdout.strip().splitlines()[-1])
    for key in ("leader_position_error_um", "final_force_error_mN", "peak_force_mN", "sim_peak_force_mN", "agents"):
        assert key in o
    assert set(o["agents"]) == {"leader", "follower"}
    assert o["exit_codes"] == {"leader": 0, "follower": 0, "bench": 0}
    assert o["leader_position_error_um"] <= 1.0
    # Rates are reported, not asserted (a loaded machine runs slower; the benchmark is docs/hardware.md).
    assert all(a["rate_hz"] > 0 and "late_pct" in a for a in o["agents"].values())
    for name in ("bench.jsonl", "leader.jsonl", "follower.jsonl"):
        assert (tmp_path / name).stat().st_size > 0
    assert o["figure"] == str(tmp_path / "run.png")
    assert (tmp_path / "run.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_killing_the_follower_makes_the_leader_stop_by_itself(tmp_path):
    """SIGKILL the follower mid-transport: nothing tells the leader but its own force reading.

    Its guard lets the force rise towards the limit step by step and latches once it has held
    the leader in the top 10 % below it for 50 cycles (0.5 s at 100 Hz): the bound asserted is
    that, plus the rise, plus room for a slower machine (cycles then take longer)."""
    p = subprocess.run([sys.executable, "-m", "comanip.cli", "demo", "--processes", "--json",
                        "--kill", "follower", "--kill-after", "0.6", "--timeout", "30", "--sensor-timeout", "1",
                        "--out", str(tmp_path)],
                       capture_output=True, text=True, timeout=90)
    assert p.returncode == 0, p.stderr
    o = json.loads(p.stdout.strip().splitlines()[-1])
    assert o["killed"] == "follower" and o["survivor"] == "leader"
    assert o["survivor_code"] == 4 and o["survivor_reason"] == "guard: held_at_limit"
    assert o["stopped_after_kill_s"] <= 3.0
    assert o["last_move_after_kill_s"] <= o["stopped_after_kill_s"]
    assert o["peak_force_mN"] <= o["max_force_mN"] == 500.0
    assert o["figure"] == str(tmp_path / "run.png")          # a killed run is drawn too
    assert (tmp_path / "run.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
