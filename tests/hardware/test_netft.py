"""The Net F/T RDT layer: codecs, the client against a raw socket and against the simulated box.

Everything runs on real UDP sockets on 127.0.0.1 with ephemeral ports. Nothing sleeps:
waits are socket timeouts, and loops that wait for a record are bounded.
"""

from __future__ import annotations

import itertools
import socket
import struct
import threading
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from comanip.hardware.netft import (
    CMD_BIAS,
    CMD_START_REALTIME,
    CMD_STOP,
    COMMANDS,
    STATUS_FAULT,
    STATUS_SATURATED,
    NetFTClient,
    NetFTServer,
    Record,
    SensorTimeout,
    decode_record,
    decode_request,
    encode_record,
    encode_request,
    fetch_calibration,
    force_unit_scale_mN,
    read_calibration,
)

U32 = st.integers(0, 2**32 - 1)
I32 = st.integers(-(2**31), 2**31 - 1)


# --------------------------------------------------------------------------- codecs

@given(U32, U32, U32, st.lists(I32, min_size=6, max_size=6))
def test_any_valid_record_round_trips(rdt, ft, status, counts):
    data = encode_record(rdt, ft, status, counts)
    assert len(data) == 36
    assert decode_record(data) == Record(rdt, ft, status, tuple(counts))
    assert decode_record(data).encode() == data


@given(st.binary(min_size=36, max_size=36))
def test_any_36_bytes_are_a_record_that_reencodes_to_itself(data):
    assert decode_record(data).encode() == data


@given(st.binary(max_size=200).filter(lambda b: len(b) != 36))
def test_record_of_wrong_length_is_rejected(data):
    with pytest.raises(ValueError, match="36 bytes"):
        decode_record(data)


@given(st.sampled_from(sorted(COMMANDS)), U32)
def test_any_valid_request_round_trips(command, count):
    data = encode_request(command, count)
    assert len(data) == 8 and data[:2] == b"\x12\x34"
    assert decode_request(data) == (command, count)


@given(st.binary(max_size=64).filter(lambda b: len(b) != 8))
def test_request_of_wrong_length_is_rejected(data):
    with pytest.raises(ValueError, match="8 bytes"):
        decode_request(data)


@given(st.binary(min_size=8, max_size=8))
def test_any_8_bytes_decode_to_a_valid_request_or_a_clear_error(data):
    try:
        command, count = decode_request(data)
    except ValueError as e:
        assert "header" in str(e) or "command" in str(e)
    else:
        assert encode_request(command, count) == data


def test_request_bytes_are_big_endian():
    assert encode_request(CMD_START_REALTIME) == bytes.fromhex("1234000200000000")
    assert encode_request(CMD_BIAS, 5) == bytes.fromhex("1234004200000005")
    assert encode_record(1, 2, 3, [1, -1, 0, 0, 0, 0])[:16] == bytes.fromhex(
        "00000001000000020000000300000001")


@pytest.mark.parametrize("command, count, message", [
    (0x0099, 0, "unknown Net F/T command 0x0099"),
    (-1, 0, "command"),
    (0x10000, 0, "command"),
    (CMD_STOP, -1, "sample_count"),
    (CMD_STOP, 2**32, "sample_count"),
    (1.5, 0, "command: expected an integer"),
    (True, 0, "command: expected an integer"),
])
def test_encode_request_rejects_bad_fields(command, count, message):
    with pytest.raises(ValueError, match=message):
        encode_request(command, count)


@pytest.mark.parametrize("data, message", [
    (bytes.fromhex("4321000200000000"), "header must be 0x1234, got 0x4321"),
    (bytes.fromhex("1234000700000000"), "unknown Net F/T command 0x0007"),
    ("1234000200000000", "expected bytes, got str"),
])
def test_decode_request_names_what_is_wrong(data, message):
    with pytest.raises(ValueError, match=message):
        decode_request(data)


@pytest.mark.parametrize("args, message", [
    ((0, 0, 0, [0] * 5), "expected six integers, got 5"),
    ((0, 0, 0, [0] * 5 + [2**31]), r"counts6\[5\]"),
    ((0, 0, -1, [0] * 6), "status"),
    ((2**32, 0, 0, [0] * 6), "rdt_sequence"),
    ((0, 0, 0, [0.5] * 6), "expected an integer"),
    ((0, 0, 0, None), "expected six integers"),
])
def test_encode_record_rejects_bad_fields(args, message):
    with pytest.raises(ValueError, match=message):
        encode_record(*args)


# --------------------------------------------------------------------------- client vs a raw socket

@pytest.fixture
def box():
    """A raw UDP socket standing in for the box, and a client pointed at it."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(1.0)
    client = NetFTClient(*sock.getsockname(), timeout_s=0.5)
    yield sock, client
    client.close()
    sock.close()


def send_records(sock, client, seqs, counts=(0, 0, 0, 0, 0, 0)):
    for s in seqs:
        sock.sendto(encode_record(s, s, 0, counts), client.local_address)


def read_until(client, predicate, tries=200, timeout_s=0.05):
    """Read until ``predicate(reading)``; the last reading. Bounded, never sleeps."""
    for _ in range(tries):
        r = client.read(timeout_s)
        if predicate(r):
            return r
    raise AssertionError("condition not reached")


def test_client_sends_the_documented_requests(box):
    sock, client = box
    client.start()
    client.bias()
    client.stop()
    got = [decode_request(sock.recvfrom(64)[0]) for _ in range(3)]
    assert got == [(CMD_START_REALTIME, 0), (CMD_BIAS, 0), (CMD_STOP, 0)]


def test_read_drains_the_socket_and_returns_the_newest_record(box):
    sock, client = box
    client.start()
    for s in range(1, 11):
        sock.sendto(encode_record(s, 100 + s, 0, [s * 1000, -2000, 3, 10, 20, -30]), client.local_address)
    reads = 1
    r = client.read()
    while r.rdt_sequence < 10:
        r = client.read()
        reads += 1
    assert reads < 10  # a read takes everything queued, not one record
    assert r.rdt_sequence == 10 and r.ft_sequence == 110 and r.ok
    # 1e6 counts per N and a box in N: 1 count is 1e-3 mN
    np.testing.assert_allclose(r.force_mN, [10.0, -2.0, 0.003])
    np.testing.assert_allclose(r.torque, [1e-5, 2e-5, -3e-5])
    s = client.stats
    assert (s.received, s.accepted, s.lost, s.out_of_order, s.malformed) == (10, 10, 0, 0, 0)


def test_force_unit_scales_counts_to_mN():
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    with sock, NetFTClient(*sock.getsockname(), counts_per_force=128, counts_per_torque=2,
                           force_unit_mN=force_unit_scale_mN("lbf"), timeout_s=0.5) as client:
        sock.sendto(encode_record(1, 1, 0, [128, 0, -64, 4, 0, 0]), client.local_address)
        r = client.read()
    np.testing.assert_allclose(r.force_mN, [4448.2216152605, 0.0, -2224.11080763025])
    np.testing.assert_allclose(r.torque, [2.0, 0.0, 0.0])


def test_out_of_order_late_and_hostile_datagrams_are_dropped_and_counted(box):
    sock, client = box
    intruder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    with intruder:
        intruder.bind(("127.0.0.1", 0))
        intruder.sendto(encode_record(100, 0, 0, [999] * 6), client.local_address)  # wrong source
    for junk in (b"", b"x" * 35, b"y" * 37, b"\xff" * 1000, encode_request(CMD_STOP)):
        sock.sendto(junk, client.local_address)
    send_records(sock, client, [1, 2, 5, 3, 4, 5, 6])
    r = read_until(client, lambda r: r.rdt_sequence == 6)
    assert r.force_mN.tolist() == [0.0, 0.0, 0.0]
    s = client.stats
    assert s.malformed == 6
    assert s.received == 7 and s.accepted == 4          # 1, 2, 5, 6
    assert s.out_of_order == 3                          # 3, 4 late and 5 repeated
    assert s.lost == 2                                  # the gap 2 -> 5


def test_sequence_wraps_around_without_loss(box):
    sock, client = box
    send_records(sock, client, [2**32 - 2, 2**32 - 1, 0, 1])
    read_until(client, lambda r: r.rdt_sequence == 1)
    s = client.stats
    assert (s.accepted, s.lost, s.out_of_order, s.resyncs) == (4, 0, 0, 0)


def test_a_jump_back_beyond_the_reorder_window_is_a_restarted_stream(box):
    sock, client = box
    send_records(sock, client, [5000, 1, 2])
    r = read_until(client, lambda r: r.rdt_sequence == 2)
    assert r.rdt_sequence == 2
    assert client.stats.resyncs == 1 and client.stats.out_of_order == 0


def test_a_stream_restarted_by_someone_elses_start_is_taken_at_once(box):
    """A START the client did not send (from another socket, or repeated) makes the box number
    its stream from 1 again, within the reorder window: its sample counter (ft_sequence) says
    those records are newer, so they are taken at once; a late record of the old stream is not."""
    sock, client = box
    for rdt, ft in ((40, 140), (41, 141), (1, 142), (40, 139), (2, 143)):
        sock.sendto(encode_record(rdt, ft, 0, [0] * 6), client.local_address)
    r = read_until(client, lambda r: r.rdt_sequence == 2)
    assert r.ft_sequence == 143
    s = client.stats
    assert (s.accepted, s.resyncs, s.out_of_order) == (4, 1, 1)      # 40, 41, 1, 2; the late 40 dropped


def test_start_forgets_the_previous_stream(box):
    sock, client = box
    send_records(sock, client, [40, 41])
    read_until(client, lambda r: r.rdt_sequence == 41)
    client.start()
    send_records(sock, client, [1, 2])
    assert read_until(client, lambda r: r.rdt_sequence == 2).rdt_sequence == 2
    assert client.stats.out_of_order == 0 and client.stats.resyncs == 0


def test_nonzero_status_is_carried_not_raised(box):
    sock, client = box
    sock.sendto(encode_record(1, 1, STATUS_FAULT, [0] * 6), client.local_address)
    r = client.read()
    assert r.status == STATUS_FAULT and not r.ok


def test_timeout_raises_sensor_timeout(box):
    _sock, client = box
    with pytest.raises(SensorTimeout, match="within 0.02 s"):
        client.read(timeout_s=0.02)
    with pytest.raises(SensorTimeout):
        client.read(timeout_s=0)
    assert isinstance(SensorTimeout("x"), TimeoutError)


def test_reading_arrays_are_read_only(box):
    sock, client = box
    send_records(sock, client, [1])
    r = client.read()
    with pytest.raises(ValueError):
        r.force_mN[0] = 1.0


def test_closed_client_refuses_and_close_is_idempotent(box):
    sock, client = box
    client.start()
    client.close()
    client.close()
    assert decode_request(sock.recvfrom(64)[0])[0] == CMD_START_REALTIME
    assert decode_request(sock.recvfrom(64)[0])[0] == CMD_STOP  # close stops the stream
    with pytest.raises(RuntimeError, match="closed"):
        client.read()


@pytest.mark.parametrize("kwargs, message", [
    (dict(counts_per_force=0), "counts_per_force"),
    (dict(force_unit_mN=float("nan")), "force_unit_mN"),
    (dict(timeout_s=-1), "timeout_s"),
    (dict(port=0), "port"),
])
def test_client_rejects_bad_settings(kwargs, message):
    with pytest.raises(ValueError, match=message):
        NetFTClient(**kwargs)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.binary(max_size=80), max_size=12))
def test_any_datagrams_from_the_box_never_crash_the_client(datagrams):
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    with sock, NetFTClient(*sock.getsockname(), timeout_s=0.0) as client:
        for d in datagrams:
            sock.sendto(d, client.local_address)
        for _ in range(100):
            s = client.stats
            if s.received + s.malformed == len(datagrams):
                break
            try:
                r = client.read(timeout_s=0.01)
                assert r.force_mN.shape == (3,) and np.all(np.isfinite(r.force_mN))
            except SensorTimeout:
                pass
        s = client.stats
        assert s.received + s.malformed == len(datagrams)
        assert s.malformed == sum(len(d) != 36 for d in datagrams)
        assert s.accepted + s.out_of_order == s.received


# --------------------------------------------------------------------------- client vs simulated box

FORCE_mN = np.array([100.0, -250.0, 3000.5])


@pytest.fixture
def server():
    with NetFTServer(source=lambda: FORCE_mN) as srv:
        yield srv


def test_server_listens_on_loopback_and_needs_start():
    srv = NetFTServer()
    with pytest.raises(RuntimeError, match="not started"):
        srv.address
    with srv:
        assert srv.address[0] == "127.0.0.1" and srv.address[1] > 0
    assert not any(t.name.startswith("NetFTServer") for t in threading.enumerate())


def test_start_read_bias_stop_against_the_simulated_box(server):
    with NetFTClient(*server.address, timeout_s=0.5) as client:
        client.start()
        r = client.read()
        assert r.ok and r.rdt_sequence >= 1
        np.testing.assert_allclose(r.force_mN, FORCE_mN, atol=1e-3)
        assert server.streaming

        client.bias()
        r = read_until(client, lambda r: np.all(np.abs(r.force_mN) < 1e-9))
        assert r.ok

        client.stop()
        with pytest.raises(SensorTimeout):
            for _ in range(2000):  # drain what was in flight, then silence
                client.read(timeout_s=0.05)
        assert not server.streaming
        s = client.stats
        assert s.lost == 0 and s.out_of_order == 0 and s.malformed == 0 and s.rate_hz > 0


def test_skipped_sequence_numbers_are_counted_as_lost(server):
    with NetFTClient(*server.address, timeout_s=0.5) as client:
        client.start()
        first = client.read().rdt_sequence
        server.skip_sequence(3)
        read_until(client, lambda r: r.rdt_sequence > first + 10)
        assert client.stats.lost == 3
        assert server.stats.skipped == 3


def test_dropped_samples_show_as_gaps():
    calls = iter(range(10**9))

    def every_fourth_lost():
        return None if next(calls) % 4 == 3 else FORCE_mN

    with NetFTServer(source=every_fourth_lost) as srv, NetFTClient(*srv.address, timeout_s=0.5) as client:
        client.start()
        for _ in range(40):
            r = client.read()
            np.testing.assert_allclose(r.force_mN, FORCE_mN, atol=1e-3)
        assert client.stats.lost > 0
        assert client.stats.lost <= srv.stats.dropped


@pytest.mark.parametrize("value, status, force", [
    ([np.nan, 0.0, 0.0], STATUS_FAULT, [0.0, 0.0, 0.0]),
    ([1.0, 2.0], STATUS_FAULT, [0.0, 0.0, 0.0]),
    ("not a force", STATUS_FAULT, [0.0, 0.0, 0.0]),
    ([1e12, -1e12, 1.0], STATUS_SATURATED, [(2**31 - 1) * 1e-3, -(2**31) * 1e-3, 1.0]),
])
def test_faults_and_saturation_set_status_bits(value, status, force):
    with NetFTServer(source=lambda: value) as srv, NetFTClient(*srv.address, timeout_s=0.5) as client:
        client.start()
        r = client.read()
        assert r.status == status and not r.ok
        np.testing.assert_allclose(r.force_mN, force)


def test_a_failing_source_gives_fault_records_not_a_dead_server():
    def broken():
        raise RuntimeError("sensor cable")

    with NetFTServer(source=broken) as srv, NetFTClient(*srv.address, timeout_s=0.5) as client:
        client.start()
        assert client.read().status == STATUS_FAULT
        assert client.read().status == STATUS_FAULT


def test_six_values_carry_torque():
    with NetFTServer(source=lambda: [1.0, 2.0, 3.0, 0.5, -0.25, 1.0], counts_per_torque=1000) as srv, \
            NetFTClient(*srv.address, counts_per_torque=1000, timeout_s=0.5) as client:
        client.start()
        r = client.read()
    np.testing.assert_allclose(r.force_mN, [1.0, 2.0, 3.0])
    np.testing.assert_allclose(r.torque, [0.5, -0.25, 1.0])


def test_sample_count_limits_the_stream(server):
    with NetFTClient(*server.address, timeout_s=0.5) as client:
        client.start(sample_count=5)
        seqs = []
        with pytest.raises(SensorTimeout):
            for _ in range(100):
                seqs.append(client.read(timeout_s=0.1).rdt_sequence)
        assert max(seqs) == 5 and client.stats.received == 5
        assert not server.streaming


def test_server_ignores_malformed_requests_and_serves_any_address(server):
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    with raw, NetFTClient(*server.address, timeout_s=0.5) as a, \
            NetFTClient(*server.address, timeout_s=0.5) as b:
        for junk in (b"hello", bytes.fromhex("4321000200000000"), bytes.fromhex("1234009900000000"),
                     b"\x00" * 5000):
            raw.sendto(junk, server.address)
        a.start()
        assert a.read().ok
        b.start()  # the box now streams to b only
        assert b.read().ok
        with pytest.raises(SensorTimeout):
            for _ in range(2000):
                a.read(timeout_s=0.05)
        assert b.read().ok
        assert server.stats.malformed_requests == 4
        assert server.stats.requests == 2


# --------------------------------------------------------------------------- calibration

NETFTAPI2 = """<?xml version="1.0" encoding="utf-8"?>
<netft><setserial>FT12345</setserial><cfgcalsel>0</cfgcalsel>
<cfgcpf>1000000</cfgcpf><cfgcpt>1000000</cfgcpt>
<scfgfu>N</scfgfu><scfgtu>Nm</scfgtu><comrdtrate>1000</comrdtrate></netft>"""


def test_read_calibration_parses_the_box_page():
    assert read_calibration(NETFTAPI2) == (1000000, 1000000, "N", "Nm")


@pytest.mark.parametrize("xml, message", [
    (NETFTAPI2.replace("<cfgcpt>1000000</cfgcpt>", ""), "<cfgcpt> not found"),
    (NETFTAPI2.replace("<cfgcpf>1000000", "<cfgcpf>-5"), "<cfgcpf> must be positive"),
    (NETFTAPI2.replace("<cfgcpf>1000000", "<cfgcpf>lots"), "<cfgcpf> is not a number"),
    (NETFTAPI2.replace("<scfgfu>N", "<scfgfu>"), "<scfgfu> is empty"),
    (b"<cfgcpf>1</cfgcpf>", "expected text"),
])
def test_read_calibration_names_the_bad_tag(xml, message):
    with pytest.raises(ValueError, match=message):
        read_calibration(xml)


def test_force_units():
    assert force_unit_scale_mN("N") == 1000.0
    assert force_unit_scale_mN(" mN ") == 1.0
    with pytest.raises(ValueError, match="unknown Net F/T force unit 'furlong'"):
        force_unit_scale_mN("furlong")


def test_fetch_calibration_over_http_and_build_a_client(box_page):
    body = NETFTAPI2.replace("<cfgcpf>1000000", "<cfgcpf>500").replace("<scfgfu>N", "<scfgfu>lbf")
    with box_page(body) as host:
        text = fetch_calibration(host, timeout_s=1.0)
    assert read_calibration(text) == (500, 1000000, "lbf", "Nm")
    with NetFTClient.from_box("127.0.0.1", xml_text=text) as client:
        assert client.counts_per_force == 500
        assert client.force_unit_mN == pytest.approx(4448.2216152605)


def test_record_layout_matches_struct():
    data = encode_record(7, 8, 9, [1, 2, 3, 4, 5, 6])
    assert struct.unpack(">3I6i", data) == (7, 8, 9, 1, 2, 3, 4, 5, 6)


def test_read_mean_averages_the_records_since_the_last_call():
    """The box's k-th sample is k mN along x and carries ft_sequence k, so the mean of the
    records since the last call is known exactly: (first + newest) / 2. Between calls the test
    waits until the box has sent five more records (how many of them have reached the socket
    when the client drains is up to the kernel), until five means of at least five records
    each were checked."""
    calls = itertools.count(1)
    with NetFTServer(source=lambda: [float(next(calls)), 0.0, 0.0], rate_hz=1000.0) as srv, \
            NetFTClient(*srv.address, timeout_s=1.0) as client:
        client.start()
        last = client.read(1.0).ft_sequence
        averaged, deadline = 0, time.monotonic() + 20.0
        while averaged < 5:
            assert time.monotonic() < deadline, f"{averaged} means of five records or more in 20 s"
            sent = srv.stats.sent
            while srv.stats.sent < sent + 5 and time.monotonic() < deadline:
                time.sleep(0.001)
            r = client.read_mean()
            assert r.ft_sequence > last
            assert r.force_mN[0] == pytest.approx((last + 1 + r.ft_sequence) / 2.0, abs=1e-3)
            assert r.force_mN[1] == r.force_mN[2] == 0.0
            averaged += r.ft_sequence - last >= 5
            single = client.read()                            # one record: the newest alone
            assert single.force_mN[0] == pytest.approx(single.ft_sequence, abs=1e-3)
            last = single.ft_sequence


def test_one_faulty_record_makes_the_mean_faulty():
    armed, fired = threading.Event(), []                      # the ft_sequence of the faulty sample

    def source():
        k = next(calls)
        if armed.is_set() and not fired:
            fired.append(k)
            return [np.nan, 0.0, 0.0]
        return [1.0, 2.0, 3.0]

    calls = itertools.count(1)
    with NetFTServer(source=source, rate_hz=1000.0) as srv, \
            NetFTClient(*srv.address, timeout_s=1.0) as client:
        client.start()
        client.read(1.0)
        armed.set()                                           # the stream runs: one sample goes bad
        while True:
            r = client.read_mean()
            if fired and r.ft_sequence >= fired[0]:
                break
            assert r.ok                                       # every record before the faulty one
        assert not r.ok and r.status & STATUS_FAULT
        r = client.read_mean()
        assert r.ok and r.force_mN == pytest.approx([1.0, 2.0, 3.0])   # the next period is clean
