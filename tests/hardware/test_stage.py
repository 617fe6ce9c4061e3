"""Stages: the simulated stage, the line protocol, the driver against the TCP server.

The driver talks to a :class:`StageServer` over ``socket://127.0.0.1:PORT`` (real TCP on
an ephemeral port); hostile input goes in through a raw socket; reply parsing is
checked against a scripted port. Nothing sleeps.
"""

from __future__ import annotations

import socket
import threading

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from comanip.hardware.stage import (
    LineStageDriver,
    SimulatedStage,
    Stage,
    StageError,
    StageProtocolError,
    StageServer,
    StageTimeout,
    TravelLimitError,
    check_travel,
)

TRAVEL = ((-100.0, 100.0), (-200.0, 200.0), (0.0, 50.0))


# --------------------------------------------------------------------------- simulated stage

def test_simulated_stage_quantises_and_moves():
    stage = SimulatedStage(position_um=(0, 0, 10), travel_um=TRAVEL, resolution_um=0.05)
    assert isinstance(stage, Stage)
    stage.move_to([1.02, -1.03, 20.0])
    np.testing.assert_array_equal(stage.get_position(), [1.0, -1.05, 20.0])
    stage.move_by([0.1, 0.1, -0.01])
    np.testing.assert_array_equal(stage.get_position(), [1.1, -0.95, 20.0])
    assert stage.move_count == 2 and not stage.is_moving()
    stage.wait_move(0.0)
    stage.stop()
    np.testing.assert_array_equal(stage.travel_um, TRAVEL)


@pytest.mark.parametrize("target, message", [
    ([100.5, 0, 10], "axis x: target 100.5 um is above the travel limit 100 um"),
    ([0, -250, 10], "axis y: target -250 um is below the travel limit -200 um"),
    ([0, 0, -0.01], "axis z: target -0.01 um is below the travel limit 0 um"),
])
def test_travel_limits_refuse_the_move_and_nothing_moves(target, message):
    stage = SimulatedStage(position_um=(1, 2, 3), travel_um=TRAVEL)
    with pytest.raises(TravelLimitError, match=message):
        stage.move_to(target)
    with pytest.raises(TravelLimitError):
        stage.move_by(np.asarray(target, dtype=float) - [1, 2, 3])
    np.testing.assert_array_equal(stage.get_position(), [1, 2, 3])
    assert stage.move_count == 0


@pytest.mark.parametrize("bad, message", [
    ([np.nan, 0, 0], "must be finite"),
    ([0, np.inf, 0], "must be finite"),
    ([1, 2], r"shape \(3,\)"),
    ([[1, 2, 3]], r"shape \(3,\)"),
    ("abc", "expected 3 numbers"),
    (None, "expected 3 numbers|shape"),
])
def test_bad_vectors_raise_value_error_and_nothing_moves(bad, message):
    stage = SimulatedStage()
    for move in (stage.move_to, stage.move_by):
        with pytest.raises(ValueError, match=message):
            move(bad)
    assert stage.move_count == 0 and stage.get_position().tolist() == [0, 0, 0]


@pytest.mark.parametrize("kwargs, message", [
    (dict(position_um=(0, 0, 60), travel_um=TRAVEL), "position_um: axis z"),
    (dict(travel_um=((1, -1),) * 3), "axis x needs low < high"),
    (dict(travel_um=((0, 1),) * 2), r"shape \(3, 2\)"),
    (dict(resolution_um=0), "resolution_um"),
])
def test_simulated_stage_rejects_bad_settings(kwargs, message):
    with pytest.raises(ValueError, match=message):
        SimulatedStage(**kwargs)


@given(st.lists(st.floats(-300, 300), min_size=3, max_size=3))
def test_any_target_is_reached_within_half_a_step_or_refused(target):
    stage = SimulatedStage(travel_um=TRAVEL, resolution_um=0.05)
    inside = all(lo <= x <= hi for x, (lo, hi) in zip(target, TRAVEL))
    if inside:
        stage.move_to(target)
        p = stage.get_position()
        assert np.all(np.abs(p - target) <= 0.025 + 1e-9)
        check_travel(p, TRAVEL)
    else:
        with pytest.raises(TravelLimitError):
            stage.move_to(target)
        assert stage.get_position().tolist() == [0, 0, 0]


@settings(deadline=None)        # the first example loads the stage's kernels
@given(st.lists(st.floats(-90, 90), min_size=3, max_size=3), st.sampled_from([0.05, 0.1, 0.3, 1e-3]))
def test_simulated_stage_rounds_as_the_benchs_stage_does(target, resolution):
    """One stage model rounds: a target inside travel lands where the in-process bench's
    stage (comanip.bench.stage.stage_move) puts it, to the 1e-9 um of the read-back."""
    from comanip.bench.stage import SimStage, round_to_resolution
    target = np.asarray(target, float) * [1.0, 1.0, 0.25] + [0.0, 0.0, 25.0]   # inside TRAVEL
    stage = SimulatedStage(travel_um=TRAVEL, resolution_um=resolution)
    stage.move_to(target)
    sim = SimStage((0.0, 0.0, 0.0), resolution_um=resolution, travel_um=1e3)
    sim.move_by(target)
    np.testing.assert_array_equal(stage.get_position(), np.round(sim.read_position(), 9))
    np.testing.assert_array_equal(sim.read_position(), round_to_resolution(target, resolution))


# --------------------------------------------------------------------------- driver vs server over TCP

@pytest.fixture(scope="module")
def link():
    """One server and one connected driver for the module: pyserial sleeps 0.3 s in close()."""
    server = StageServer(SimulatedStage(travel_um=TRAVEL))
    driver = LineStageDriver(server.url, timeout_s=1.0)
    yield server, driver
    driver.close()
    server.close()


class Delta:
    """Server counters since the test began."""

    def __init__(self, server):
        self.server, self.start = server, server.stats

    def __getattr__(self, name):
        return getattr(self.server.stats, name) - getattr(self.start, name)


@pytest.fixture
def bench(link):
    """A fresh stage behind the shared server, the driver, and the counters since now."""
    server, driver = link
    stage = SimulatedStage(position_um=(0, 0, 10), travel_um=TRAVEL, resolution_um=0.05)
    server.stage = stage
    yield stage, Delta(server), driver


def test_driver_moves_the_stage_through_the_server(bench):
    stage, counts, driver = bench
    assert isinstance(driver, Stage)
    np.testing.assert_array_equal(driver.travel_um, TRAVEL)  # from LIM? at connect
    driver.move_to([10.02, -20.0, 5.0])
    np.testing.assert_array_equal(driver.get_position(), [10.0, -20.0, 5.0])
    driver.move_by([0.5, 0.5, 0.5])
    np.testing.assert_array_equal(driver.get_position(), [10.5, -19.5, 5.5])
    np.testing.assert_array_equal(stage.get_position(), [10.5, -19.5, 5.5])
    assert not driver.is_moving()
    driver.wait_move(1.0)
    driver.stop()
    assert counts.move_requests == 2 and counts.moves == 2 and counts.errors == 0
    assert counts.connections == 0  # the driver connected once, for the whole module


@pytest.mark.parametrize("move, vector", [
    ("move_to", [0, 0, 50.5]),
    ("move_to", [-101, 0, 10]),
    ("move_by", [0, 250, 0]),
    ("move_by", [0, 0, -10.01]),
])
def test_driver_enforces_travel_limits_before_sending(bench, move, vector):
    stage, counts, driver = bench
    with pytest.raises(TravelLimitError, match="travel limit"):
        getattr(driver, move)(vector)
    assert counts.move_requests == 0
    assert stage.move_count == 0 and stage.get_position().tolist() == [0, 0, 10]


@pytest.mark.parametrize("bad", [[np.nan, 0, 0], [1, 2], "x"])
def test_driver_refuses_bad_vectors_without_sending(bench, bad):
    _stage, counts, driver = bench
    with pytest.raises(ValueError):
        driver.move_to(bad)
    with pytest.raises(ValueError):
        driver.move_by(bad)
    assert counts.lines == 0


def test_server_side_travel_refusal_reaches_the_driver_as_travel_limit_error(link):
    # the stage now behind the server is narrower than the limits the driver read at connect
    server, driver = link
    stage = SimulatedStage(travel_um=((-50, 50),) * 3)
    server.stage = stage
    counts = Delta(server)
    with pytest.raises(TravelLimitError, match="^axis x: target 60 um is above the travel limit 50 um$"):
        driver.move_to([60, 0, 0])
    assert counts.move_requests == 1 and counts.moves == 0
    assert stage.move_count == 0


def test_driver_fails_cleanly_when_the_server_goes_away():
    server = StageServer(SimulatedStage())
    with LineStageDriver(server.url) as driver:
        server.close()
        with pytest.raises(StageError):
            driver.get_position()
    assert not any(t.name.startswith(f"StageServer:{server.address[1]}") and t.is_alive()
                   for t in threading.enumerate())


# --------------------------------------------------------------------------- hostile input

@pytest.fixture
def raw():
    stage = SimulatedStage(travel_um=TRAVEL)
    with StageServer(stage) as server:
        sock = socket.create_connection(server.address, timeout=1.0)
        with sock:
            yield stage, server, sock, sock.makefile("rb")


def ask(sock, reader, data: bytes, n: int = 1) -> list[str]:
    sock.sendall(data)
    return [reader.readline().decode("ascii").rstrip("\n") for _ in range(n)]


@pytest.mark.parametrize("line, reply", [
    (b"garbage", "ERR unknown command 'garbage'"),
    (b"", "ERR syntax empty line"),
    (b"   ", "ERR syntax empty line"),
    (b"movr 1 2 3", "ERR unknown command 'movr'"),
    (b"MOVA 1 2", "ERR syntax MOVA: expected 3 numbers, got 2"),
    (b"MOVA 1 2 3 4", "ERR syntax MOVA: expected 3 numbers, got 4"),
    (b"MOVA nan 0 0", "ERR syntax MOVA: not a number: 'nan'"),
    (b"MOVR inf 0 0", "ERR syntax MOVR: not a number: 'inf'"),
    (b"MOVA 1e999 0 0", "ERR syntax MOVA: numbers must be finite"),
    (b"MOVA 1_0 0 0", "ERR syntax MOVA: not a number: '1_0'"),
    (b"MOVA 0x10 0 0", "ERR syntax MOVA: not a number: '0x10'"),
    (b"MOVA 500 0 0", "ERR travel axis x: target 500 um is above the travel limit 100 um"),
    (b"MOVR 0 0 -1", "ERR travel axis z: target -1 um is below the travel limit 0 um"),
    (b"POS? now", "ERR syntax POS? takes no arguments"),
    (b"\xff\xfe", "ERR syntax not ASCII"),
    (b"MOVA 1\x002 3", "ERR syntax control characters"),
])
def test_hostile_lines_get_err_and_nothing_moves(raw, line, reply):
    stage, server, sock, reader = raw
    assert ask(sock, reader, line + b"\n") == [reply]
    assert ask(sock, reader, b"POS?\r\n") == ["POS 0.0 0.0 0.0"]
    assert stage.move_count == 0 and server.stats.moves == 0


def test_each_request_of_the_protocol(raw):
    stage, _server, sock, reader = raw
    replies = ask(sock, reader, b"LIM?\nMOVA 1 2 3\nMOVR 0.5 0.5 0.5\nPOS?\nMOV?\nSTOP\n", 6)
    assert replies == ["LIM -100.0 100.0 -200.0 200.0 0.0 50.0", "OK", "OK",
                       "POS 1.5 2.5 3.5", "MOV 0", "OK"]
    assert stage.move_count == 2


def test_long_lines_get_one_err_and_the_connection_goes_on(raw):
    stage, server, sock, reader = raw
    assert ask(sock, reader, b"A" * 1000 + b"\nPOS?\n", 2) == ["ERR line too long", "POS 0.0 0.0 0.0"]
    # a long line in pieces, and a huge one with no newline for a while: still one ERR each
    sock.sendall(b"MOVA " + b"1" * 200)
    sock.sendall(b"1" * 200)
    assert ask(sock, reader, b"\nPOS?\n", 2) == ["ERR line too long", "POS 0.0 0.0 0.0"]
    sock.sendall(b"B" * (1 << 20))
    assert ask(sock, reader, b"\nMOV?\n", 2) == ["ERR line too long", "MOV 0"]
    # 255 characters and the newline are still a line
    assert ask(sock, reader, b"POS?" + b" " * 251 + b"\n") == ["POS 0.0 0.0 0.0"]
    assert stage.move_count == 0 and server.stats.move_requests == 0


def test_a_failing_stage_answers_err_and_the_server_goes_on():
    class Broken(SimulatedStage):
        def get_position(self):
            raise RuntimeError("encoder lost")

    with StageServer(Broken()) as server:
        with socket.create_connection(server.address, timeout=1.0) as sock:
            reader = sock.makefile("rb")
            assert ask(sock, reader, b"POS?\nMOV?\n", 2) == ["ERR stage encoder lost", "MOV 0"]


def test_server_refuses_clients_beyond_max_clients():
    with StageServer(SimulatedStage(), max_clients=1) as server:
        with socket.create_connection(server.address, timeout=1.0) as first:
            reader = first.makefile("rb")
            assert ask(first, reader, b"MOV?\n") == ["MOV 0"]
            with socket.create_connection(server.address, timeout=1.0) as extra:
                assert extra.makefile("rb").readline() == b"ERR busy\n"
            assert ask(first, reader, b"POS?\n") == ["POS 0.0 0.0 0.0"]


def test_idle_connections_do_not_lock_a_new_client_out():
    """Four connections that send nothing fill the server; a driver still gets in, in place of
    the longest idle (after it has been idle a second), and that one is told why it was closed."""
    import time
    with StageServer(SimulatedStage()) as server:
        idle = [socket.create_connection(server.address, timeout=1.0) for _ in range(4)]
        try:
            deadline = time.monotonic() + 5.0
            driver = None
            while driver is None and time.monotonic() < deadline:
                try:
                    driver = LineStageDriver(server.url, timeout_s=1.0)
                except StageError:          # ERR busy, and the server hangs up
                    time.sleep(0.05)
            assert driver is not None, "locked out by four idle connections"
            with driver:
                np.testing.assert_allclose(driver.get_position(), [0.0, 0.0, 0.0])
            assert idle[0].makefile("rb").readline().startswith(b"ERR idle")
        finally:
            for sock in idle:
                sock.close()


def test_a_connection_idle_past_the_idle_timeout_is_closed():
    with StageServer(SimulatedStage(), idle_timeout_s=0.1) as server:
        with socket.create_connection(server.address, timeout=5.0) as sock:
            reader = sock.makefile("rb")
            assert reader.readline() == b"ERR idle timeout\n"
            assert reader.readline() == b""             # and closed


# --------------------------------------------------------------------------- reply parsing

class ScriptedPort:
    """A serial-like port that answers each request with the next scripted reply."""

    def __init__(self, *replies: bytes):
        self.replies = list(replies)
        self.written: list[bytes] = []
        self.closed = False

    def reset_input_buffer(self):
        pass

    def write(self, data):
        self.written.append(data)
        return len(data)

    def read_until(self, expected=b"\n", size=None):
        return self.replies.pop(0) if self.replies else b""  # b"": the timeout ran out

    def close(self):
        self.closed = True


LIM = b"LIM -10 10 -10 10 -10 10\n"


@pytest.mark.parametrize("reply, error, message", [
    (b"", StageTimeout, "no reply to 'LIM\\?'"),
    (b"LIM -10 10", StageTimeout, "no reply"),
    (b"POS 1 2 3\n", StageProtocolError, "should be 'LIM' and 6 values"),
    (b"LIM -10 10 -10 10 -10\n", StageProtocolError, "6 values"),
    (b"LIM 10 -10 -10 10 -10 10\n", StageProtocolError, "axis x needs low < high"),
    (b"LIM nan 10 -10 10 -10 10\n", StageProtocolError, "not a number"),
    (b"LIM \xff\n", StageProtocolError, "not ASCII"),
    (b"X" * 256, StageProtocolError, "longer than 256 bytes"),
    (b"ERR not ready\n", StageError, "stage refused 'LIM\\?': not ready"),
])
def test_driver_connect_rejects_bad_limit_replies(reply, error, message):
    port = ScriptedPort(reply)
    with pytest.raises(error, match=message):
        LineStageDriver(port=port)
    assert port.written == [b"LIM?\n"] and port.closed


def test_driver_sends_the_documented_requests():
    port = ScriptedPort(LIM, b"OK\n", b"POS 1 2 3\n", b"OK\n", b"POS 1.5 2 3\n", b"MOV 0\n", b"OK\n")
    with LineStageDriver(port=port) as driver:
        driver.move_to([1, 2, 3])
        driver.move_by([0.5, 0, 0])
        assert driver.get_position().tolist() == [1.5, 2, 3]
        assert driver.is_moving() is False
        driver.stop()
    assert port.written == [b"LIM?\n", b"MOVA 1.0 2.0 3.0\n", b"POS?\n", b"MOVR 0.5 0.0 0.0\n",
                            b"POS?\n", b"MOV?\n", b"STOP\n"]


@pytest.mark.parametrize("call, reply, error, message", [
    ("get_position", b"POS 1 2\n", StageProtocolError, "'POS' and 3 values"),
    ("get_position", b"POS 1 2 inf\n", StageProtocolError, "not a number"),
    ("get_position", b"", StageTimeout, "no reply to 'POS\\?'"),
    ("is_moving", b"MOV 2\n", StageProtocolError, "'MOV 0' or 'MOV 1'"),
    ("stop", b"DONE\n", StageProtocolError, "should be 'OK'"),
    ("stop", b"ERR\n", StageError, "no reason given"),
])
def test_driver_rejects_bad_replies(call, reply, error, message):
    with LineStageDriver(port=ScriptedPort(LIM, reply)) as driver:
        with pytest.raises(error, match=message):
            getattr(driver, call)()


def test_err_travel_reply_is_a_travel_limit_error():
    port = ScriptedPort(LIM, b"ERR travel axis y: target 5 um is above the travel limit 4 um\n")
    with LineStageDriver(port=port) as driver:
        with pytest.raises(TravelLimitError, match="^axis y: target 5 um is above the travel limit 4 um$"):
            driver.move_to([0, 5, 0])


def test_wait_move_polls_until_still_or_times_out():
    port = ScriptedPort(LIM, b"MOV 1\n", b"MOV 1\n", b"MOV 0\n")
    with LineStageDriver(port=port, poll_s=0.0) as driver:
        driver.wait_move(5.0)
    assert port.written.count(b"MOV?\n") == 3
    with LineStageDriver(port=ScriptedPort(LIM, b"MOV 1\n")) as driver:
        with pytest.raises(StageTimeout, match="still moving after 0 s"):
            driver.wait_move(0.0)


def test_driver_needs_exactly_one_of_url_and_port():
    with pytest.raises(ValueError, match="exactly one"):
        LineStageDriver()
    with pytest.raises(ValueError, match="exactly one"):
        LineStageDriver("loop://", port=ScriptedPort(LIM))


def test_driver_over_a_pyserial_loop_url_sees_its_own_echo_as_a_protocol_error():
    # loop:// hands back what was written: the driver must refuse it, not hang or crash
    with pytest.raises(StageProtocolError, match="should be 'LIM'"):
        LineStageDriver("loop://", timeout_s=0.2)


def test_movw_moves_waits_and_answers_with_the_position():
    from comanip.hardware.stage import LineStageDriver, SimulatedStage, StageServer, TravelLimitError
    with StageServer(SimulatedStage(resolution_um=0.05)) as server, LineStageDriver(server.url) as drv:
        pos = drv.move_to_and_wait([1.02, -2.0, 3.0])
        np.testing.assert_allclose(pos, [1.0, -2.0, 3.0])            # rounded to the stage's grid
        np.testing.assert_allclose(drv.get_position(), pos)
        with pytest.raises(TravelLimitError):
            drv.move_to_and_wait([1e9, 0, 0])                        # refused before sending
        assert server.stats.moves == 1 and server.stats.move_requests == 1
