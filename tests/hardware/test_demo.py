"""The three-process demo, short: a near goal so that it finishes in a few seconds. Both runs are
shared with tests/hardware/test_recording_agent.py (``demo_run``, ``killed_demo_run`` in
conftest.py)."""


def test_demo_runs_three_processes_and_prints_the_outcome(demo_run):
    out, o = demo_run
    for key in ("leader_position_error_um", "final_force_error_mN", "peak_force_mN", "sim_peak_force_mN", "agents"):
        assert key in o
    assert set(o["agents"]) == {"leader", "follower"}
    assert o["exit_codes"] == {"leader": 0, "follower": 0, "bench": 0}
    assert o["leader_position_error_um"] <= 1.0
    # Rates are reported, not asserted (a loaded machine runs slower; the benchmark is docs/hardware.md).
    assert all(a["rate_hz"] > 0 and "late_pct" in a for a in o["agents"].values())
    for name in ("bench.jsonl", "leader.jsonl", "follower.jsonl"):
        assert (out / name).stat().st_size > 0
    assert o["figure"] == str(out / "run.png")
    assert (out / "run.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_killing_the_follower_makes_the_leader_stop_by_itself(killed_demo_run):
    """SIGKILL the follower mid-transport: nothing tells the leader but its own force reading.

    Its guard lets the force rise towards the limit step by step and latches once it has held
    the leader in the top 10 % below it for 50 cycles (0.5 s at 100 Hz): the bound asserted is
    that, plus the rise, plus room for a slower machine (cycles then take longer)."""
    out, o = killed_demo_run
    assert o["killed"] == "follower" and o["survivor"] == "leader"
    assert o["survivor_code"] == 4 and o["survivor_reason"] == "guard: held_at_limit"
    assert o["stopped_after_kill_s"] <= 3.0
    assert o["last_move_after_kill_s"] <= o["stopped_after_kill_s"]
    assert o["peak_force_mN"] <= o["max_force_mN"] == 500.0
    assert o["figure"] == str(out / "run.png")          # a killed run is drawn too
    assert (out / "run.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
