"""One arm's program against an in-thread bench over real sockets on 127.0.0.1."""

import json
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from comanip.hardware.agent import EXIT_SENSOR, Agent, timing_report
from comanip.hardware.benchd import Bench
from comanip.hardware.netft import NetFTClient
from comanip.hardware.stage import LineStageDriver
from comanip.scenarios import load_scenario


def _agent(bench, role, **kw):
    """A sensor client, a stage driver and an agent on the bench's ``role`` arm. The agent waits
    1 s for a record (``sensor_timeout_s``), not its 0.1 s default: the test machine's cores are
    shared, and a stalled bench thread would otherwise end a run on a sensor timeout."""
    sensor = NetFTClient(*bench.addresses[role]["sensor"], timeout_s=1.0)
    sensor.start()
    sensor.read(2.0)
    stage = LineStageDriver(bench.stage_url(role), timeout_s=1.0)
    return sensor, stage, Agent(role, bench.scenario, sensor, stage, **{"sensor_timeout_s": 1.0, **kw})


def _rows(path):
    return [json.loads(line) for line in path.read_text().splitlines()]


def test_leader_runs_a_few_cycles_and_logs_each(tmp_path):
    log = tmp_path / "leader.jsonl"
    with Bench("paper") as bench:
        sensor, stage, agent = _agent(bench, "leader", rate_hz=100, max_steps=5, log_path=log)
        with sensor, stage:
            assert agent.run() == 0
        assert bench.stages["leader"].move_count == 5
        assert bench.stages["follower"].move_count == 0
    rows = _rows(log)
    assert [r["event"] for r in rows] == ["start"] + ["step"] * 5 + ["end"]
    steps = [r for r in rows if r["event"] == "step"]
    assert [r["k"] for r in steps] == list(range(5))
    assert all(r["role"] == "leader" and len(r["force"]) == 3 and len(r["step"]) == 3 for r in steps)
    assert np.linalg.norm(steps[0]["step"]) > 0
    assert rows[-1]["reason"] == "max_steps" and rows[-1]["timing"]["cycles"] == 5
    # The rate is reported (a measurement, not asserted: on a loaded machine it can be far below 100 Hz).
    assert agent.timing["rate_hz"] > 0 and {"late_cycles", "jitter_ms"} <= set(agent.timing)


def test_agent_stops_its_stage_on_sensor_timeout(tmp_path):
    with Bench("paper") as bench:
        sensor, stage, agent = _agent(bench, "follower", rate_hz=100, max_steps=100_000, sensor_timeout_s=0.1,
                                      log_path=tmp_path / "f.jsonl")
        result = []
        with sensor, stage:
            t = threading.Thread(target=lambda: result.append(agent.run()))
            t.start()
            time.sleep(0.2)
            bench.netft["follower"].close()      # the sensor goes silent
            t.join(timeout=5)
            assert not t.is_alive()
        assert result == [EXIT_SENSOR]
        assert agent.reason.startswith("sensor_timeout")
        assert bench.stages["follower"].stop_count >= 1
        assert bench.stages["leader"].stop_count == 0
    assert _rows(tmp_path / "f.jsonl")[-1]["event"] == "end"


def test_agent_process_stops_its_stage_on_sigterm(tmp_path):
    log = tmp_path / "follower.jsonl"
    with Bench("paper") as bench:
        addr = bench.addresses["follower"]
        p = subprocess.Popen([sys.executable, "-m", "comanip.cli", "agent", "follower",
                              "--sensor-port", str(addr["sensor"][1]), "--stage-port", str(addr["stage"][1]),
                              "--max-steps", "100000", "--log", str(log)], stdout=subprocess.PIPE, text=True)
        try:
            deadline = time.monotonic() + 15
            while time.monotonic() < deadline and not (log.exists() and '"step"' in log.read_text()):
                time.sleep(0.05)
            assert '"step"' in log.read_text()
            p.send_signal(signal.SIGTERM)
            out, _ = p.communicate(timeout=10)
        finally:
            if p.poll() is None:
                p.kill()
                p.wait()
        assert p.returncode == 143
        assert bench.stages["follower"].stop_count >= 1
    report = json.loads(out.strip().splitlines()[-1])
    assert report["reason"] == "signal SIGTERM" and report["cycles"] >= 1
    assert _rows(log)[-1]["reason"] == "signal SIGTERM"


def test_timing_report_counts_late_cycles():
    starts = [0.0, 0.01, 0.02, 0.035]
    rep = timing_report(starts, [0.0, 0.01, 0.02, 0.03], [0.001, 0.001, 0.012, 0.001], late=1, period=0.01)
    assert rep["cycles"] == 4 and rep["late_cycles"] == 1 and rep["late_pct"] == 25.0
    assert rep["rate_hz"] == pytest.approx(3 / 0.035, rel=1e-3)
    assert rep["jitter_ms"]["max"] == pytest.approx(5.0)


class _Sensor:
    """A sensor that always has a fresh record of the same force."""

    def __init__(self):
        self.seq = 0

    def read(self, timeout):
        from comanip.hardware.netft import Reading
        self.seq += 1
        return Reading(np.array([55.1, 42.8, 37.4]), np.zeros(3), self.seq, self.seq, 0, time.monotonic())


class _Clock:
    """A simulated scheduler clock (s): ``sleep`` advances it; so does a slow stage."""

    def __init__(self):
        self.now = 100.0

    def __call__(self):
        return self.now

    def sleep(self, dt):
        self.now += max(float(dt), 0.0)


class _SlowStage:
    """A stage whose k-th move takes ``delays_s[k]`` seconds of ``clock`` (1 ms when not listed)."""

    def __init__(self, clock, delays_s):
        self.clock, self.delays, self.moves, self.pos = clock, dict(delays_s), 0, np.zeros(3)

    def get_position(self):
        return self.pos.copy()

    def move_to_and_wait(self, target, timeout_s=None):
        self.clock.sleep(self.delays.get(self.moves, 0.001))
        self.moves += 1
        self.pos = np.asarray(target, float)
        return self.pos.copy()

    def stop(self):
        pass


@pytest.mark.parametrize("delay_s, catch_up, skipped, starts_ms", [
    (0.009, 0.25, 0, [0, 10, 20, 30, 40, 50]),         # ends 2 ms after its period: next starts at once, 2 ms late
    (0.009, 0.0, 1, [0, 10, 20, 30, 50, 60]),          # the earlier policy: that tick is skipped
    (0.014, 0.25, 1, [0, 10, 20, 30, 50, 60]),         # 7 ms past the tick, beyond the 2.5 ms window: skipped
])
def test_an_overrun_within_the_catch_up_window_loses_no_tick(delay_s, catch_up, skipped, starts_ms):
    # 100 Hz, the move 3 ms after the tick; move 3 takes delay_s, the others 1 ms.
    from comanip.scenarios import load_scenario
    clock = _Clock()
    agent = Agent("leader", load_scenario("paper"), _Sensor(), _SlowStage(clock, {3: delay_s}), rate_hz=100,
                  max_steps=6, move_phase=0.3, guard=False, catch_up=catch_up, clock=clock, sleep=clock.sleep)
    assert agent.run(start_at_monotonic=100.0) == 0 and agent.steps == 6
    assert agent.skipped == skipped
    assert agent.timing["late_cycles"] == 1
    lateness = 2.0 if skipped == 0 else 0.0           # the caught-up cycle starts 2 ms after its tick
    assert agent.timing["jitter_ms"]["max"] == pytest.approx(lateness, abs=1e-6)
    assert [round(1e3 * (t - 100.0), 6) for t in agent.schedule] == starts_ms


def _agent_args(*argv):
    import argparse
    from comanip.hardware.agent import add_arguments
    p = argparse.ArgumentParser()
    add_arguments(p)
    return p.parse_args(["leader", *argv])


CALIBRATION = """<netft><cfgcpf>500</cfgcpf><cfgcpt>2000</cfgcpt><scfgfu>lbf</scfgfu><scfgtu>lbf-in</scfgtu></netft>"""


def test_sensor_scale_from_options_from_a_saved_page_and_from_the_box(tmp_path, box_page):
    from comanip.hardware.agent import make_sensor
    with make_sensor(_agent_args("--counts-per-force", "250", "--force-unit", "mN"), "127.0.0.1", 49152) as c:
        assert c.counts_per_force == 250 and c.force_unit_mN == 1.0
    page = tmp_path / "netftapi2.xml"
    page.write_text(CALIBRATION)
    with make_sensor(_agent_args("--calibration", str(page)), "127.0.0.1", 49152) as c:
        assert c.counts_per_force == 500 and c.counts_per_torque == 2000
        assert c.force_unit_mN == pytest.approx(4448.2216152605)

    with box_page(CALIBRATION) as where, \
            make_sensor(_agent_args("--calibration", where), "127.0.0.1", 49152) as c:
        assert c.counts_per_force == 500


def test_a_bad_calibration_stops_the_agent_before_it_moves(tmp_path):
    page = tmp_path / "bad.xml"
    page.write_text(CALIBRATION.replace("<cfgcpf>500", "<cfgcpf>-1"))
    p = subprocess.run([sys.executable, "-m", "comanip.cli", "agent", "leader", "--sensor-port", "1",
                        "--stage-port", "1", "--calibration", str(page)], capture_output=True, text=True, timeout=30)
    assert p.returncode == 1
    assert p.stderr.strip().splitlines()[-1] == \
        "comanip agent leader: sensor calibration: Net F/T calibration: <cfgcpf> must be positive, got '-1'"


def test_a_stage_that_cannot_be_opened_is_one_line_and_exit_5():
    p = subprocess.run([sys.executable, "-m", "comanip.cli", "agent", "leader", "--sensor-port", "1",
                        "--stage-url", "socket://127.0.0.1:1"], capture_output=True, text=True, timeout=30)
    assert p.returncode == 5
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("comanip agent leader: stage socket://127.0.0.1:1: ")


class _RotatedSensor(_Sensor):
    """The same force, read by a sensor mounted rotated by ``m`` (stage = m @ sensor)."""

    def __init__(self, m):
        super().__init__()
        self.m = np.asarray(m)

    def read(self, timeout):
        r = super().read(timeout)
        import dataclasses
        return dataclasses.replace(r, force_mN=self.m.T @ r.force_mN)


def test_a_rotated_and_inverted_sensor_plans_as_one_mounted_along_the_stage():
    from comanip.hardware.agent import sensor_to_stage
    from comanip.scenarios import load_scenario
    m = sensor_to_stage(_agent_args("--sensor-rotation", "10", "-35", "120", "--invert-force"))
    assert np.allclose(m @ m.T, np.eye(3)) and np.linalg.det(m) == pytest.approx(-1.0)
    ends = []
    for sensor, matrix in ((_Sensor(), None), (_RotatedSensor(m), m)):
        clock = _Clock()
        stage = _SlowStage(clock, {})
        agent = Agent("follower", load_scenario("paper"), sensor, stage, max_steps=5, guard=False,
                      clock=clock, sleep=clock.sleep, sensor_to_stage=matrix)
        assert agent.run(start_at_monotonic=100.0) == 0
        ends.append(stage.pos)
    assert np.linalg.norm(ends[0]) > 1.0
    np.testing.assert_allclose(ends[1], ends[0], atol=1e-9)
    with pytest.raises(ValueError, match="sensor_to_stage: expected a 3 x 3 rotation"):
        Agent("follower", load_scenario("paper"), _Sensor(), _SlowStage(_Clock(), {}), sensor_to_stage=np.ones((3, 3)))


def test_average_plans_from_the_mean_of_the_cycles_records():
    from comanip.scenarios import load_scenario

    class Counting(_Sensor):
        means = 0

        def read_mean(self, timeout):
            self.means += 1
            return self.read(timeout)

    sensor, clock = Counting(), _Clock()
    agent = Agent("follower", load_scenario("paper"), sensor, _SlowStage(clock, {}), max_steps=4, guard=False,
                  clock=clock, sleep=clock.sleep, average=True)
    assert agent.run(start_at_monotonic=100.0) == 0
    assert sensor.means == 4                        # one mean a cycle, for the plan


def test_the_catch_up_window_is_a_fraction_of_the_period():
    from comanip.scenarios import load_scenario
    with pytest.raises(ValueError, match=r"catch_up: expected a fraction of the period in \[0, 1\)"):
        Agent("leader", load_scenario("paper"), _Sensor(), _SlowStage(_Clock(), {}), catch_up=1.0)


class _OldStage(_SlowStage):
    """A controller that knows no MOVW: MOVA and MOV? only."""

    def __init__(self, clock):
        super().__init__(clock, {})
        self.movw_tries = self.movas = 0

    def move_to_and_wait(self, target, timeout_s=None):
        from comanip.hardware.stage import StageError
        self.movw_tries += 1
        raise StageError("stage refused 'MOVW 1 2 3': unknown command MOVW")

    def move_to(self, target):
        self.movas += 1
        self.pos = np.asarray(target, float)

    def wait_move(self, timeout_s):
        pass


def test_a_controller_without_movw_gets_mova_from_the_first_refusal_on():
    from comanip.scenarios import load_scenario
    clock = _Clock()
    stage = _OldStage(clock)
    agent = Agent("leader", load_scenario("paper"), _Sensor(), stage, max_steps=5, guard=False,
                  clock=clock, sleep=clock.sleep)
    assert agent.run(start_at_monotonic=100.0) == 0
    assert stage.movw_tries == 1 and stage.movas == 5 and np.linalg.norm(stage.pos) > 0


def test_a_saturated_channel_stops_the_arm_even_through_a_sensor_rotation():
    from comanip.hardware.agent import EXIT_FORCE
    from comanip.scenarios import load_scenario

    class Saturated(_Sensor):
        def read(self, timeout):
            import dataclasses
            return dataclasses.replace(super().read(timeout), force_mN=np.array([60.0, 0.0, 0.0]))

    s = load_scenario("fault-saturation")                 # saturation at 60 mN a channel
    c, si = np.cos(np.radians(45)), np.sin(np.radians(45))
    rot = np.array([[c, -si, 0.0], [si, c, 0.0], [0.0, 0.0, 1.0]])
    clock = _Clock()
    agent = Agent("follower", s, Saturated(), _SlowStage(clock, {}), max_steps=5, clock=clock,
                  sleep=clock.sleep, sensor_to_stage=rot)
    assert agent.run(start_at_monotonic=100.0) == EXIT_FORCE and agent.reason == "guard: saturated"


class _StoppableStage(_SlowStage):
    """A slow stage that counts STOPs; ``jump`` (um) is added to the read-back of move ``at``."""

    def __init__(self, clock, delays_s, jump=None, at=None):
        super().__init__(clock, delays_s)
        self.stops, self.jump, self.at = 0, jump, at

    def move_to_and_wait(self, target, timeout_s=None):
        pos = super().move_to_and_wait(target, timeout_s)
        if self.jump is not None and self.moves - 1 == self.at:
            self.pos = pos + np.asarray(self.jump, float)
            return self.pos.copy()
        return pos

    def stop(self):
        self.stops += 1


@pytest.mark.parametrize("stage_kw, reason", [
    (dict(delays_s={3: 0.9}), "stage_slow: the move took 0.900 s"),             # MOVW answered 0.9 s late
    (dict(delays_s={}, jump=[40_000.0, 0.0, 0.0], at=3), "stage_jump: the stage reports 40000.0 um"),
])
def test_a_slow_or_jumping_stage_is_stopped_and_ends_the_run(stage_kw, reason):
    from comanip.hardware.agent import EXIT_STAGE
    from comanip.scenarios import load_scenario
    clock = _Clock()
    stage = _StoppableStage(clock, **stage_kw)
    agent = Agent("leader", load_scenario("paper"), _Sensor(), stage, max_steps=50, clock=clock, sleep=clock.sleep)
    assert agent.run(start_at_monotonic=100.0) == EXIT_STAGE
    assert agent.reason.startswith(reason), agent.reason
    assert agent.steps == 4 and stage.moves == 4 and stage.stops == 1


def test_a_position_read_back_off_the_last_one_ends_the_run():
    """No move in a cycle (a zero step), then POS? reads 40 mm away: flagged before planning."""
    from comanip.hardware.agent import EXIT_STAGE
    from comanip.scenarios import load_scenario

    class Drifting(_StoppableStage):
        reads = 0

        def get_position(self):
            self.reads += 1
            return self.pos + (np.array([40_000.0, 0.0, 0.0]) if self.reads > 1 else 0.0)

        def move_to_and_wait(self, target, timeout_s=None):
            raise AssertionError("no move expected")

    class Held(_Sensor):                   # a faulty reading: the guard holds, the arm does not move
        def read(self, timeout):
            import dataclasses
            return dataclasses.replace(super().read(timeout), status=1)

    clock = _Clock()
    stage = Drifting(clock, {})
    agent = Agent("leader", load_scenario("paper"), Held(), stage, max_steps=5, clock=clock, sleep=clock.sleep)
    assert agent.run(start_at_monotonic=100.0) == EXIT_STAGE
    assert agent.reason.startswith("stage_jump") and agent.steps == 1 and stage.stops == 1


def test_agent_refuses_a_start_that_is_not_a_time_and_no_cycle_limit():
    from comanip.scenarios import load_scenario
    clock = _Clock()
    agent = Agent("leader", load_scenario("paper"), _Sensor(), _SlowStage(clock, {}), clock=clock, sleep=clock.sleep)
    for bad in (float("nan"), float("inf")):
        with pytest.raises(ValueError, match="start_at_monotonic: expected a finite time"):
            agent.run(start_at_monotonic=bad)
    with pytest.raises(ValueError, match="max_steps: expected at least 1"):
        Agent("leader", load_scenario("paper"), _Sensor(), _SlowStage(clock, {}), max_steps=-5)


def test_the_timing_file_is_replaced_whole_not_rewritten_in_place(tmp_path, capsys):
    """Written through comanip.files (a temporary file, then a rename): the old file's inode is
    left as it was, so a reader never sees half a report."""
    from comanip.cli import main
    timing = tmp_path / "timing.json"
    timing.write_text("old\n")
    before = timing.stat().st_ino
    with Bench("paper") as bench:
        addr = bench.addresses["leader"]
        assert main(["agent", "leader", "--sensor-port", str(addr["sensor"][1]), "--stage-port",
                     str(addr["stage"][1]), "--max-steps", "3", "--timing-file", str(timing)]) == 0
    report = json.loads(timing.read_text())
    assert report["reason"] == "max_steps" and report["steps"] == 3
    assert timing.stat().st_ino != before
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1]) == report


def test_a_stream_the_box_restarted_does_not_hold_the_guard():
    """A stray START renumbers the box's stream from 1 (the client counts a resync): the guard's
    staleness check still sees each new record as newer, and the arm keeps planning."""
    import dataclasses
    from comanip.scenarios import load_scenario

    class Restarted(_Sensor):
        stats = dataclasses.make_dataclass("Stats", [("resyncs", int), ("out_of_order", int),
                                                     ("malformed", int)])(0, 0, 0)

        def read(self, timeout):
            r = super().read(timeout)
            if self.seq == 4:                       # the box restarts its numbering here
                self.stats = dataclasses.replace(self.stats, resyncs=1)
            seq = self.seq if self.seq < 4 else self.seq - 3
            return dataclasses.replace(r, rdt_sequence=seq)

    clock = _Clock()
    stage = _StoppableStage(clock, {})
    agent = Agent("follower", load_scenario("paper"), Restarted(), stage, max_steps=8, clock=clock,
                  sleep=clock.sleep)
    assert agent.run(start_at_monotonic=100.0) == 0, agent.reason
    assert agent.guard.holds == 0 and stage.moves == 8


def _reading(force, seq, status=0):
    from comanip.hardware.netft import Reading
    f = np.asarray(force, float)
    f.setflags(write=False)
    return Reading(force_mN=f, torque=np.zeros(3), rdt_sequence=seq, ft_sequence=seq, status=status,
                   t_received=0.0)


@pytest.mark.parametrize("role", ["leader", "follower"])
def test_agent_runs_the_one_arm_cycle(role):
    """The agent's cycle is comanip.cycle.cycle, the simulated episode's: a twin planner and
    guard stepped by it give the same increments and end in the same state, through good
    readings, a flagged one, missing and partly missing ones, a stale one and one above the
    limit (which latches the guard)."""
    import copy

    from comanip.cycle import cycle
    from comanip.engine import initial_positions
    s = load_scenario("paper")
    agent = Agent(role, s, sensor=None, stage=None)
    planner, guard = copy.deepcopy(agent.planner), copy.deepcopy(agent.guard)
    x_a, x_b = initial_positions(s)
    position = x_a if role == "leader" else x_b - np.asarray(s.follower.frame_offset_um)
    f0 = np.asarray(s.follower.initial_force_mN, float) * (1.0 if role == "follower" else -1.0)
    readings = [(f0, 1, 0), (f0 * 1.01, 2, 0), (f0, 3, 1), ([np.nan] * 3, 4, 0), ([1.0, np.inf, 2.0], 5, 0),
                ([np.nan, 1.0, 2.0], 6, 0), (f0, 7, 0), (f0, 7, 0), (f0 * 0.99, 8, 0), (f0 * 20, 9, 0), (f0, 10, 0)]
    reasons = []
    for force, seq, status in readings:
        planned, safe = agent._step(_reading(force, seq, status), position)
        bad = status != 0 or not np.isfinite(force).all()
        want = cycle(planner, guard, np.full(3, np.nan) if bad else force, seq, position)
        np.testing.assert_array_equal(planned, want[0])
        np.testing.assert_array_equal(safe, want[1])
        reasons.append(agent.guard.reason)
        position = position + safe
    assert agent.guard.state.tobytes() == guard.state.tobytes()
    assert agent.planner.state.tobytes() == planner.state.tobytes()
    assert reasons[2:6] == ["missing_reading"] * 4 and reasons[7] == "stale_reading"
    assert agent.guard.stopped and reasons[-2:] == ["over_limit", "over_limit"]


@pytest.mark.parametrize("guard", [True, False])
def test_warm_up_leaves_the_arm_as_it_was(guard):
    agent = Agent("follower", load_scenario("paper"), sensor=None, stage=None, guard=guard)
    before = (agent.planner.state.tobytes(), agent.guard.state.tobytes() if guard else b"")
    agent.warm_up()
    assert (agent.planner.state.tobytes(), agent.guard.state.tobytes() if guard else b"") == before


def test_an_agent_plans_with_the_parameters_scaled_as_the_episode_does():
    """On a [scale] scenario (cable-ur5e) an agent's planners are run_episode's, scaled."""
    import dataclasses

    from comanip.episode import make_planners
    from comanip.hardware.agent import make_planner
    from comanip.planners.params import load_params
    from comanip.scenarios import load_scenario
    cable = load_scenario("cable-ur5e")
    leader, follower = make_planners(cable, "robust", cable.planner_params(load_params(None)))
    assert dataclasses.asdict(make_planner("leader", cable, "robust").params) == dataclasses.asdict(leader.params)
    ours = make_planner("follower", cable, "robust").params
    assert dataclasses.asdict(ours) == dataclasses.asdict(follower.params)
    assert ours != make_planners(cable, "robust")[1].params          # the scaling changes them


def test_the_ports_wait_passes_over_a_file_whose_bench_is_gone(tmp_path):
    import os

    from comanip.config import ConfigError
    from comanip.hardware.agent import _bench_running, wait_for_ports_file
    path = tmp_path / "ports.json"
    done = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    path.write_text(json.dumps({"pid": int(done.stdout)}))            # a bench that has ended
    assert not _bench_running(path)
    with pytest.raises(ConfigError, match="no running bench wrote it within --ports-wait 0.05 s"):
        wait_for_ports_file(path, 0.05)
    path.write_text(json.dumps({"pid": os.getpid()}))                 # a process that runs
    wait_for_ports_file(path, 0.05)
    path.write_text(json.dumps({"pid": 0}))
    assert not _bench_running(path)
