"""An agent's MCAP recording against its JSONL log: an in-thread bench over real sockets, the
three-process demo, and a follower killed with SIGKILL mid-run (its file read up to its last chunk)."""

import dataclasses
import json
import math

import numpy as np
import pytest

pytest.importorskip("mcap")
pytest.importorskip("mcap_ros2")

from comanip.hardware.agent import Agent  # noqa: E402
from comanip.hardware.benchd import Bench, read_log  # noqa: E402
from comanip.hardware.netft import NetFTClient  # noqa: E402
from comanip.hardware.stage import LineStageDriver  # noqa: E402
from comanip.recording import AGENT_CHANNELS, FLUSH_STEPS, merge_steps, read_mcap  # noqa: E402


def _same(a, b) -> bool:
    """Equal, NaN equal to NaN (the JSONL log writes a missing reading as NaN)."""
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return type(a) is type(b) and a == b


def check_against_log(mcap_path, jsonl_path, role):
    """Every step the MCAP file holds equals the log's line field by field, exactly; the ROS
    pose and wrench print as the log does (its 6 decimals). Returns (recording, log steps, n)."""
    rec = read_mcap(mcap_path)
    steps = [r for r in read_log(jsonl_path) if r.get("event") == "step"]
    got = merge_steps(rec, [f"/{role}/{name}" for name in AGENT_CHANNELS], key="k")
    n = len(got)
    assert sorted(got) == list(range(n)) and n <= len(steps)
    for line in steps[:n]:
        m = got[line["k"]]
        fields = set(line) - {"role", "event"}
        assert fields == set(m) - {"diagnostics"}, fields ^ set(m)
        for f in fields:
            assert _same(m[f], line[f]), (line["k"], f, m[f], line[f])
    poses, wrenches = rec.messages.get(f"/{role}/pose", []), rec.messages.get(f"/{role}/wrench", [])
    assert len(poses) == len(wrenches) == n
    for line, (t_pose, pose), (_, wrench) in zip(steps, poses, wrenches):
        p, f = pose.pose.position, wrench.wrench.force
        assert [round(v * 1e6, 6) for v in (p.x, p.y, p.z)] == line["position"]       # m -> um, the log's digits
        assert _same([round(v * 1e3, 6) for v in (f.x, f.y, f.z)], line["force"])     # N -> mN
        assert pose.header.frame_id == wrench.header.frame_id == f"{role}_stage"
        assert t_pose == round(line["t_wall"] * 1e9)
    return rec, steps, n


def test_an_agent_records_every_cycle_as_its_log_does(tmp_path):
    log, mcap = tmp_path / "leader.jsonl", tmp_path / "leader.mcap"
    with Bench("paper") as bench:
        sensor = NetFTClient(*bench.addresses["leader"]["sensor"], timeout_s=0.1)
        sensor.start()
        sensor.read(5.0)          # the first record (a loaded machine takes its time)
        stage = LineStageDriver(bench.stage_url("leader"), timeout_s=1.0)
        agent = Agent("leader", bench.scenario, sensor, stage, rate_hz=100, max_steps=25, sensor_timeout_s=1.0,
                      log_path=log, mcap_path=mcap)
        with sensor, stage:
            assert agent.run() == 0
    rec, steps, n = check_against_log(mcap, log, "leader")
    assert rec.complete and n == len(steps) == 25 and rec.chunks == 3        # 10 + 10 + 5 cycles
    planner = rec.topic("/leader/planner")        # with the planner's diagnostics after each cycle's step
    assert [p["diagnostics"]["mode"] for p in planner] == [s["mode"] for s in steps]
    assert [p["diagnostics"]["step_um"] for p in planner] == [pytest.approx(s["planned"], abs=1e-6) for s in steps]
    assert set(planner[0]["diagnostics"]) == {f.name for f in dataclasses.fields(agent.planner.diagnostics)}
    assert json.loads(rec.metadata["end"]["reason"]) == "max_steps"
    assert json.loads(rec.metadata["start"]["scenario"]) == "paper" and rec.metadata["run"]["role"] == "leader"
    assert [e["event"] for e in rec.topic("/leader/events")] == ["start", "end"]


def test_a_demo_records_both_arms_and_every_step_matches_the_logs(demo_run):
    out, o = demo_run
    assert o["mcap"] == {role: str(out / "mcap" / f"{role}.mcap") for role in ("leader", "follower")}
    for role in ("leader", "follower"):
        rec, steps, n = check_against_log(o["mcap"][role], out / f"{role}.jsonl", role)
        assert rec.complete and n == len(steps) == o["agents"][role]["steps"] > 0     # every step of both arms


def test_a_killed_followers_file_reads_up_to_its_last_chunk(killed_demo_run):
    out, o = killed_demo_run
    assert o["killed"] == "follower" and o["criteria"]["all"]
    rec, steps, n = check_against_log(o["mcap"]["follower"], out / "follower.jsonl", "follower")
    assert not rec.complete                            # SIGKILL: no summary, no footer
    assert n % FLUSH_STEPS == 0 and n == FLUSH_STEPS * rec.chunks
    assert len(steps) - FLUSH_STEPS <= n <= len(steps) and n > 0      # at most one chunk lost
    assert "end" not in rec.metadata and rec.metadata["run"]["role"] == "follower"
    leader, lsteps, ln = check_against_log(o["mcap"]["leader"], out / "leader.jsonl", "leader")
    assert leader.complete and ln == len(lsteps)       # the survivor stopped by itself and closed its file
    assert json.loads(leader.metadata["end"]["reason"]) == "guard: held_at_limit"
