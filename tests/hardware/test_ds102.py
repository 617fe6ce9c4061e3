"""The DS102/DS112 driver against the simulated controller over TCP on 127.0.0.1.

Units and axis maps, status polls, limit switches and travel limits with the controller of
:mod:`comanip.hardware.ds102_sim`; then a fuzzed controller (hypothesis) whose replies are
garbage, late, missing or flag a limit switch: the driver raises one line, sends STOP and
sends no move after the fault. Nothing sleeps: a move that takes time is a number of status
polls, and only a reply that never comes waits (for the driver's own timeout).
"""

from __future__ import annotations

import re
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, event, given, settings
from hypothesis import strategies as st

from comanip.hardware.ds102 import DS102Settings, DS102Stage, parse_axes
from comanip.hardware.ds102_sim import DS102Controller, DS102Server
from comanip.hardware.stage import (
    SimulatedStage,
    Stage,
    StageError,
    StageLimitError,
    StageProtocolError,
    StageTimeout,
    TravelLimitError,
)

TRAVEL = ((-100.0, 100.0), (-200.0, 200.0), (-50.0, 50.0))


def _until(condition, timeout_s: float = 2.0) -> bool:
    """Poll ``condition`` until it holds or the deadline passes (the server is another thread)."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.001)
    return True


@pytest.fixture
def served():
    """A fresh stage behind a DS102 server with axes (2, -1, 3) and 20 pulses a um."""
    stage = SimulatedStage(position_um=(1.0, 2.0, 3.0), travel_um=TRAVEL, resolution_um=0.05)
    with DS102Server(stage, axes=(2, -1, 3), pulses_per_um=20.0) as server:
        yield stage, server


@pytest.mark.parametrize("unit, ppu", [("um", None), ("pulse", 20.0)])
def test_the_driver_moves_the_stage_through_the_axis_map(served, unit, ppu):
    stage, server = served
    cfg = DS102Settings(axes=(2, -1, 3), unit=unit, pulses_per_um=ppu)
    with DS102Stage(server.url, TRAVEL, cfg, timeout_s=1.0) as drv:
        assert isinstance(drv, Stage)
        c = server.controller
        assert all(c.unit[n] == (1 if unit == "um" else 0) for n in (1, 2, 3))   # UNIT sent on connecting
        np.testing.assert_array_equal(drv.get_position(), [1.0, 2.0, 3.0])
        # the controller's own axes: x on axis 2, y on axis 1 reversed
        assert c._value(2) == ("1.000" if unit == "um" else "20")
        assert c._value(1) == ("-2.000" if unit == "um" else "-40")
        back = drv.move_to_and_wait([10.05, -20.5, 3.0], 0.5)
        np.testing.assert_array_equal(back, [10.05, -20.5, 3.0])
        np.testing.assert_array_equal(stage.get_position(), [10.05, -20.5, 3.0])
        assert c.moves == 2              # z did not change: no GOABS for it
        drv.move_by([0.0, 0.0, -1.0])
        drv.wait_move(0.5)
        np.testing.assert_array_equal(stage.get_position(), [10.05, -20.5, 2.0])
        assert not drv.is_moving()
        drv.stop()
        assert _until(lambda: c.stops == 1) and c.stop_modes == [0]


@pytest.mark.parametrize("pipeline", [False, True])
def test_wait_move_polls_until_the_moving_bit_clears(served, pipeline):
    stage, server = served
    server.controller.moving_polls = 5
    with DS102Stage(server.url, TRAVEL, DS102Settings(axes=(2, -1, 3), pipeline=pipeline), timeout_s=1.0) as drv:
        q = server.controller.queries
        back = drv.move_to_and_wait([2.0, 2.0, 3.0], 1.0)
        np.testing.assert_array_equal(back, [2.0, 2.0, 3.0])
        # for the one axis moved: SB1? 5 times moving and once still, then SB2? once and POS? of
        # the three axes; pipelined, each poll asks all five at once
        assert server.controller.queries - q == (6 * 5 if pipeline else 6 + 1 + 3)
        assert stage.move_count == 1


def test_a_move_that_does_not_end_times_out_and_stops(served):
    stage, server = served
    server.controller.moving_polls = 10**9
    with DS102Stage(server.url, TRAVEL, DS102Settings(axes=(2, -1, 3)), timeout_s=1.0) as drv:
        with pytest.raises(StageTimeout, match="DS102 axis 2 still moving after 0.02 s"):
            drv.move_to_and_wait([2.0, 2.0, 3.0], 0.02)
        assert _until(lambda: server.controller.stops == 1)
        with pytest.raises(StageError, match="was stopped after an error"):
            drv.move_to([0.0, 0.0, 0.0])      # latched: nothing more is sent
        assert server.controller.move_requests == 1


def test_travel_is_checked_before_anything_is_sent(served):
    stage, server = served
    with DS102Stage(server.url, TRAVEL, DS102Settings(axes=(2, -1, 3)), timeout_s=1.0) as drv:
        with pytest.raises(TravelLimitError, match="axis y: target -200.5 um is below the travel limit -200 um"):
            drv.move_to([0.0, -200.5, 0.0])
        with pytest.raises(ValueError, match="must be finite"):
            drv.move_to([0.0, np.nan, 0.0])
        drv.get_position()                 # a round trip: the server has seen every line before it
        assert server.controller.move_requests == 0 and stage.move_count == 0
        assert drv.fault == ""             # a refusal before sending is no fault of the stage


def test_a_limit_switch_stops_the_stage_and_the_driver_refuses_to_go_on():
    """The driver is told a wider travel than the controller's switches: the switch stops the
    axis, the driver sees it in the status, sends STOP and moves no more."""
    stage = SimulatedStage(position_um=(0, 0, 0), travel_um=TRAVEL, resolution_um=0.05)
    with DS102Server(stage, switches_um=((-10, 10), (-200, 200), (-50, 50))) as server, \
            DS102Stage(server.url, ((-100, 100),) * 3, timeout_s=1.0) as drv:
        with pytest.raises(StageLimitError, match="DS102 axis 1 reached a mechanical limit"):
            drv.move_to_and_wait([12.0, 0.0, 0.0], 0.5)
        assert stage.get_position()[0] == 10.0           # at the switch, not past it
        assert _until(lambda: server.controller.stops == 1)
        with pytest.raises(StageError, match="stopped after an error"):
            drv.move_to([5.0, 0.0, 0.0])
        assert server.controller.move_requests == 1


@pytest.mark.parametrize("change, error, message", [
    (dict(identity="ZABER"), StageProtocolError, r"is not a DS102/DS112: '\*IDN\?' answered 'SURUGA"),
    (dict(axes=(1, 2, 5)), StageError, "has 4 axes; the axis map uses axis 5"),
    (dict(axes=(1, 2, 4)), StageError, "DS102 axis 4 \\(frame z\\): no stage connected \\(SB2\\? = 0x03\\)"),
])
def test_connecting_checks_identity_axes_and_stages(served, change, error, message):
    _stage, server = served
    cfg = DS102Settings(**{"axes": (2, -1, 3), **change})
    with pytest.raises(error, match=message):
        DS102Stage(server.url, TRAVEL, cfg, timeout_s=1.0)
    assert server.controller.move_requests == 0


def test_a_stage_resting_on_a_limit_or_outside_its_travel_is_refused_on_connecting(served):
    stage, server = served
    server.controller._latched[3] = 0x02
    with pytest.raises(StageLimitError, match=r"axis 3 \(frame z\) rests on a limit switch: CCW limit"):
        DS102Stage(server.url, TRAVEL, DS102Settings(axes=(2, -1, 3)), timeout_s=1.0)
    server.controller._latched[3] = 0
    with pytest.raises(TravelLimitError, match="the stage starts outside its travel: axis z: target 3 um"):
        DS102Stage(server.url, ((-5, 5), (-5, 5), (-1, 1)), DS102Settings(axes=(2, -1, 3)), timeout_s=1.0)


@pytest.mark.parametrize("axes, message", [
    ((1, 1, 2), "each controller axis at most once"),
    ((0, 1, 2), "three signed controller axes"),
    ((1, 2, 7), "three signed controller axes"),
    ("1,2", "three signed controller axes"),
    ("a b c", "three signed controller axes"),
])
def test_bad_axis_maps_are_one_line(axes, message):
    with pytest.raises(ValueError, match=message):
        parse_axes(axes)


def test_settings_refuse_what_they_cannot_do():
    with pytest.raises(ValueError, match="pulses_per_um: expected a positive number"):
        DS102Settings(unit="pulse")
    with pytest.raises(ValueError, match="unit: expected one of pulse, um"):
        DS102Settings(unit="mm")
    assert parse_axes("2,-1,3") == (2, -1, 3)
    cfg = DS102Settings(axes=(1, -2, 3), unit="pulse", pulses_per_um=20)
    assert cfg.to_controller(np.array([1.0, 2.0, -0.025])) == ["20", "-40", "0"]      # ties to even
    assert DS102Settings().to_controller(np.array([100.0, -0.0004, 1.25])) == ["100", "0", "1.25"]


# --------------------------------------------------------------------------- fuzzed controller

class _NoClose:
    """One pyserial connection shared by the fuzz examples (pyserial sleeps 0.3 s when a
    socket:// port closes): a new driver each example, on the same port."""

    def __init__(self, port):
        self._port = port

    def __getattr__(self, name):
        return getattr(self._port, name)

    def __setattr__(self, name, value):
        if name == "_port":
            object.__setattr__(self, name, value)
        else:
            setattr(self._port, name, value)

    def close(self):
        pass


class Fuzz:
    """The fuzzed controller's reply filter: from reply ``at`` on (counted from the first
    reply after connecting), the reply is spoilt as ``kind`` says."""

    def __init__(self):
        self.reset(None, 0, b"")

    def reset(self, kind, at, garbage):
        self.kind, self.at, self.garbage = kind, at, garbage
        self.n = 0
        self.stopped = False      # a STOP came: the driver gave up waiting
        self.held = b""
        self.spoilt = None        # the request whose reply was spoilt
        self.requests_at_spoil = None
        self.armed = False

    def __call__(self, request, reply):
        if request.startswith("STOP"):
            self.stopped = True
        if not self.armed or reply is None:
            return reply
        n, self.n = self.n, self.n + 1
        if self.kind is None or n < self.at:
            return reply
        if self.spoilt is None:
            if self.kind == "limit" and not re.search(r"SB[12]\?$", request):
                return reply                     # a limit shows in a status reply
            self.spoilt = request
            self.requests_at_spoil = self.controller.move_requests
            if self.kind == "garbage":
                return self.garbage
            if self.kind == "silent":
                return None
            if self.kind == "late":       # held until the driver has given up waiting
                self.held = reply
                return None
            if self.kind == "limit":
                return str(int(reply.strip()) | (0x04 if request.endswith("SB1?") else 0x01)).encode() + b"\r"
        if self.held and not self.stopped:
            return reply
        out, self.held = self.held + reply, b""
        return out


@pytest.fixture(scope="module")
def fuzzed():
    import serial
    stage = SimulatedStage(position_um=(0, 0, 0), travel_um=TRAVEL, resolution_um=0.05)
    fuzz = Fuzz()
    with DS102Server(stage, reply_filter=fuzz) as server:
        fuzz.controller = server.controller
        port = serial.serial_for_url(server.url, timeout=0.05, write_timeout=0.5)
        yield stage, server, fuzz, _NoClose(port)
        port.close()


def _valid(reply: bytes, unit: str) -> bool:
    """Whether the first line of ``reply`` would pass as a number (so it is no garbage)."""
    head = reply.split(b"\r")[0]
    try:
        text = head.decode("ascii").strip("\r\n").strip()
    except UnicodeDecodeError:
        return False
    return bool(re.fullmatch(r"[+-]?\d{1,12}" if unit == "pulse" else r"[+-]?(?:\d{1,12}(?:\.\d{0,9})?|\.\d{1,9})",
                             text)) and b"\r" in reply


MOVES = st.lists(st.tuples(st.floats(-60, 60), st.floats(-60, 60), st.floats(-40, 40)), min_size=2, max_size=4)
#: What a controller might say instead of the number asked for: any bytes, or a line of ASCII.
GARBAGE = st.one_of(st.binary(max_size=24),
                    st.text(st.characters(codec="ascii"), max_size=12).map(lambda t: t.encode() + b"\r"))


@pytest.mark.parametrize("kind", [None, "garbage", "silent", "late", "limit"])
@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(at=st.integers(0, 12), garbage=GARBAGE, unit=st.sampled_from(["um", "pulse"]), pipeline=st.booleans(),
       moves=MOVES)
def test_a_fuzzed_controller_gives_one_line_a_stop_and_no_move_after_it(fuzzed, kind, at, garbage, unit, pipeline,
                                                                          moves):
    stage, server, fuzz, port = fuzzed
    if kind == "garbage":
        assume(not _valid(garbage, unit))
    c = server.controller
    with server.filter_lock:
        fuzz.reset(kind, at, garbage)
    port.reset_input_buffer()
    cfg = DS102Settings(unit=unit, pulses_per_um=20.0 if unit == "pulse" else None, pipeline=pipeline)
    # A reply the fuzz withholds is waited for 0.15 s; where none is withheld the wait is never
    # reached, and 2 s keeps a loaded machine's stall from reading as a silent controller.
    wait_s = 0.15 if kind in ("garbage", "silent", "late") else 2.0
    drv = DS102Stage(port=port, travel_um=((-60, 60), (-60, 60), (-40, 40)), settings=cfg, timeout_s=wait_s)
    stops = c.stops
    fuzz.armed = True
    error = None
    try:
        for target in moves:
            back = drv.move_to_and_wait(target, 0.5)
            # no fault reached this move: it landed where the controller says the stage is
            np.testing.assert_array_equal(back, stage.get_position())
    except StageError as e:
        error = e
    finally:
        fuzz.armed = False
    event(f"{kind}: {'no spoilt reply read' if fuzz.spoilt is None else type(error).__name__}")
    if fuzz.spoilt is None:
        assert error is None, error
        return
    # the driver read a spoilt reply: one line of the right kind, a STOP, and no move after it
    assert error is not None, f"a {kind} reply to {fuzz.spoilt!r} was taken"
    assert "\n" not in str(error) and "\r" not in str(error) and len(str(error)) < 300
    expected = {"garbage": (StageProtocolError, StageTimeout), "silent": StageTimeout, "late": StageTimeout,
                "limit": StageLimitError}[kind]
    assert isinstance(error, expected), (kind, error)
    assert _until(lambda: c.stops == stops + 1), "no STOP reached the controller"
    assert drv.fault
    with pytest.raises(StageError, match="stopped after an error"):
        drv.move_to([0.0, 0.0, 0.0])
    drv.close()
    assert c.move_requests == fuzz.requests_at_spoil
    assert np.all(np.abs(stage.get_position()) <= [60, 60, 40])     # within the travel throughout


def test_the_controller_ignores_what_it_does_not_understand():
    c = DS102Controller(SimulatedStage(travel_um=TRAVEL, resolution_um=0.05))
    assert c.answer("*IDN?").startswith("SURUGA,DS102")
    assert c.answer("AXI1:POS?") == "0"
    assert c.answer("AXI1:GOABS nan") is None and c.answer("AXI9:POS?") is None
    assert c.answer("AXI1:GOABS 200:AXI1:POS?") == "200"        # chained on one line
    assert c.answer("AXI1:UNIT 1:AXI1:POS?") == "10.000"
    assert c.answer("AXI1:PULS 5:GO CCW:POS?") == "9.750"          # 5 pulses back, in um now
    assert c.ignored == 2 and c.moves == 2


# --------------------------------------------------------------------------- through the agent

def test_an_agent_whose_stage_hits_a_limit_switch_stops_it_and_ends_in_one_line(tmp_path):
    """The bench's leader behind a simulated DS102 whose switches sit 3 um around the start: the
    leader's first steps reach one, the driver stops the stage, the agent ends (exit 5)."""
    from comanip.engine import initial_positions
    from comanip.hardware.agent import EXIT_STAGE, Agent
    from comanip.hardware.benchd import Bench
    from comanip.hardware.netft import NetFTClient
    from comanip.scenarios import load_scenario
    s = load_scenario("paper")
    x_a0, _ = initial_positions(s)
    switches = np.stack([x_a0 - 3.0, x_a0 + 3.0], axis=1)
    with Bench(s, stage_protocol="ds102", ds102={"switches_um": switches}) as bench:
        sensor = NetFTClient(*bench.addresses["leader"]["sensor"], timeout_s=0.1)
        sensor.start()
        sensor.read(2.0)
        t = s.stage.travel_um
        with sensor, DS102Stage(bench.stage_url("leader"), [[-t, t]] * 3, DS102Settings(pipeline=True)) as stage:
            agent = Agent("leader", s, sensor, stage, rate_hz=100, max_steps=200, sensor_timeout_s=1.0,
                          log_path=tmp_path / "l.jsonl")
            assert agent.run() == EXIT_STAGE
        assert agent.reason.startswith("stage_error: DS102 axis ") and "limit" in agent.reason
        assert "\n" not in agent.reason
        controller = bench.stage_servers["leader"].controller
        assert _until(lambda: controller.stops >= 1)
        position = bench.stages["leader"].get_position()
        assert np.all(position >= switches[:, 0]) and np.all(position <= switches[:, 1])


def test_the_agent_command_on_a_ds102_that_replies_garbage_is_one_line_and_exit_5():
    import subprocess
    import sys

    from comanip.hardware.netft import NetFTServer
    fuzz = Fuzz()
    fuzz.reset("garbage", 14, b"ERR?\r")       # after connecting (11 replies) and the first POS? (3)
    stage = SimulatedStage(resolution_um=0.05)
    with NetFTServer(source=lambda: np.zeros(3)) as box, DS102Server(stage, reply_filter=fuzz) as server:
        fuzz.controller = server.controller
        fuzz.armed = True
        p = subprocess.run([sys.executable, "-m", "comanip.cli", "agent", "leader", "--sensor-port",
                            str(box.address[1]), "--stage-port", str(server.address[1]), "--stage-protocol", "ds102",
                            "--max-steps", "50", "--no-guard"], capture_output=True, text=True, timeout=60)
        assert _until(lambda: server.controller.stops >= 1)
    assert p.returncode == 5, p.stderr
    lines = p.stderr.strip().splitlines()
    assert "Traceback" not in p.stderr
    assert lines[-1] == ("comanip agent leader: stage_error: DS102 reply to 'AXI1:SB1?' should be an integer, "
                         "got 'ERR?'"), lines
    assert server.controller.move_requests == fuzz.requests_at_spoil


AGENT = ["agent", "leader", "--sensor-port", "1", "--stage-port", "1", "--stage-protocol", "ds102"]


@pytest.mark.parametrize("argv, says", [
    ([*AGENT, "--ds102-axes", "1", "1", "2"], "--ds102-axes: each controller axis at most once"),
    ([*AGENT, "--ds102-axes", "1", "2", "x"], "--ds102-axes: expected three signed controller axes"),
    ([*AGENT, "--ds102-unit", "pulse"], "--ds102-pulses-per-um: required with --ds102-unit pulse"),
    ([*AGENT, "--ds102-unit", "pulse", "--ds102-pulses-per-um", "-2"], "--ds102-pulses-per-um: expected"),
    ([*AGENT, "--ds102-poll", "nan"], "--ds102-poll: expected"),
    ([*AGENT, "--stage-timeout", "0"], "--stage-timeout: expected"),
    (["bench", "--stage-protocol", "ds102", "--ds102-axes", "1", "2", "9"], "--ds102-axes: expected"),
    (["bench", "--stage-protocol", "ds102", "--ds102-pulses-per-um", "inf"], "--ds102-pulses-per-um: expected"),
])
def test_bad_ds102_options_are_one_line_and_exit_2(argv, says, capsys):
    from comanip.cli import main
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"comanip: {says}"), err


def test_a_ports_file_of_a_bench_that_serves_the_other_protocol_is_one_line(tmp_path, capsys):
    import json

    from comanip.cli import main
    ports = tmp_path / "ports.json"
    ports.write_text(json.dumps({"pid": 1, "stage_protocol": "line",
                                 "leader": {"sensor": ["127.0.0.1", 1], "stage": ["127.0.0.1", 1]}}))
    assert main(["agent", "leader", "--ports-file", str(ports), "--stage-protocol", "ds102"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"comanip: --stage-protocol: the bench of --ports-file {ports} serves its stages as 'line', "
                   "not 'ds102'"]
