"""The three-process demo, short: a near goal so that it finishes in a few seconds."""

import json
import subprocess
import sys


def test_demo_runs_three_processes_and_prints_the_outcome(tmp_path):
    p = subprocess.run([sys.executable, "-m", "comanip.cli", "demo", "--processes", "--json",
                        "--set", "leader.goal_um=[10.0, 12.0, 2.0]", "--max-steps", "400", "--timeout", "30",
                        "--out", str(tmp_path)], capture_output=True, text=True, timeout=60)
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
