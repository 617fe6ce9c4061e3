"""The simulated bench: both arms served over real sockets on 127.0.0.1, force follows the stages."""

import json
import subprocess
import sys
import time

import numpy as np
import pytest

from comanip.bench import Wire
from comanip.hardware.benchd import Bench, read_log
from comanip.hardware.netft import NetFTClient
from comanip.hardware.stage import LineStageDriver
from comanip.scenarios import load_scenario


def _changed(client, before_mN, timeout_s=1.0):
    """The first record whose force differs from ``before_mN`` (mN): one sampled after the
    caller's move. The sensor is noiseless, so every record sampled before the move reads
    ``before_mN`` exactly, however late it arrives; a bench that never shows the move fails
    after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while True:
        record = client.read(max(deadline - time.monotonic(), 0.0))
        if not np.array_equal(record.force_mN, before_mN):
            return record


@pytest.mark.parametrize("sensor_processes", [False, True], ids=["sensor-threads", "sensor-processes"])
def test_bench_serves_both_arms_and_force_follows_the_stage(tmp_path, sensor_processes):
    log = tmp_path / "bench.jsonl"
    s = load_scenario("paper").with_overrides(**{"sensor.noise_mN": 0.0})
    with Bench(s, log_path=log, rate_hz=200, sensor_processes=sensor_processes) as bench:
        addr = bench.addresses
        ports = {tuple(addr[a][k]) for a in ("leader", "follower") for k in ("sensor", "stage")}
        assert len(ports) == 4
        assert {host for host, _ in ports} == {"127.0.0.1"}        # nothing listens beyond loopback
        with NetFTClient(*addr["follower"]["sensor"]) as fb, NetFTClient(*addr["leader"]["sensor"]) as fa, \
                LineStageDriver(bench.stage_url("leader"), timeout_s=1.0) as sa:
            fb.start()
            fa.start()
            f0, f0_leader = fb.read(1.0).force_mN, fa.read(1.0).force_mN
            np.testing.assert_allclose(f0, s.follower.initial_force_mN, atol=0.01)
            np.testing.assert_allclose(f0_leader, -f0, atol=0.01)
            np.testing.assert_allclose(sa.get_position(), s.leader.start_um)
            sa.move_to([2.0, 0.0, 0.0])           # away from the follower: the wire stretches
            f1 = _changed(fb, f0).force_mN
            xa, xb = bench.true_positions()
            np.testing.assert_allclose(f1, Wire(s.wire.stiffness, s.wire.natural_length).force_on_follower(xa, xb),
                                       atol=0.01)
            assert np.linalg.norm(f1) > np.linalg.norm(f0) + 50
            np.testing.assert_allclose(_changed(fa, f0_leader).force_mN, -f1, atol=0.01)
        time.sleep(0.05)
        assert bench.peak_force_mN == pytest.approx(np.linalg.norm(f1), abs=0.01)
    rows = read_log(log)
    assert rows[0]["event"] == "start" and rows[-1]["event"] == "stop"
    assert sum(r["event"] == "state" for r in rows) >= 5
    assert rows[-1]["moves_a"] == 1 and rows[-1]["x_a"] == [2.0, 0.0, 0.0]
    assert max(r.get("peak_mN", 0) for r in rows) == pytest.approx(np.linalg.norm(f1), abs=0.01)


def test_follower_stage_reads_its_own_frame():
    s = load_scenario("paper")
    with Bench(s) as bench, LineStageDriver(bench.stage_url("follower"), timeout_s=1.0) as sb:
        own = sb.get_position()
        _, xb = bench.true_positions()
        np.testing.assert_allclose(own + s.follower.frame_offset_um, xb, atol=s.stage.resolution_um)


@pytest.mark.parametrize("name", ["paper", "fault-slack-start", "fault-spikes"])
def test_bench_is_built_as_the_in_process_episode_is(name):
    """One bench builder: the start, the sensor records and the seeded streams of the engine's
    episode (comanip.engine), so that a seed gives the same readings in both."""
    from comanip.bench.sensor import sensor_read
    from comanip.engine import bench_generators, initial_positions, sensor_records
    s = load_scenario(name)
    bench = Bench(s, seed=11)                     # not started: nothing listens
    x_a0, x_b0 = initial_positions(s)
    xa, xb = bench.true_positions()
    np.testing.assert_array_equal(xa, x_a0)
    np.testing.assert_allclose(xb, x_b0, rtol=0, atol=1e-9)
    own = bench.stages["follower"].get_position()
    np.testing.assert_allclose(own, np.round((x_b0 - s.follower.frame_offset_um) / s.stage.resolution_um)
                               * s.stage.resolution_um, rtol=0, atol=1e-9)      # on its step grid
    model, state = sensor_records(s)
    rng_a, rng_b, aux_a, aux_b, _ = bench_generators(11)
    f = bench.true_force()
    for arm, rng, aux, sign in (("leader", rng_a, aux_a, -1.0), ("follower", rng_b, aux_b, 1.0)):
        sensor = bench.sensors[arm]
        assert sensor.model.tobytes() == model.tobytes()
        st = state.copy()
        for _ in range(3):
            expected = sensor_read(model[0], st[0], rng, aux, tuple(sign * f))
            np.testing.assert_array_equal(sensor.read(sign * f), expected)


def test_bench_process_prints_ports_and_stops_on_sigterm(tmp_path):
    ports_file = tmp_path / "ports.json"
    p = subprocess.Popen([sys.executable, "-m", "comanip.cli", "bench", "--ports-file", str(ports_file),
                          "--log", str(tmp_path / "b.jsonl")], stdout=subprocess.PIPE, text=True)
    try:
        line = json.loads(p.stdout.readline())
        assert set(line) >= {"leader", "follower"}
        assert {line[a][k][0] for a in ("leader", "follower") for k in ("sensor", "stage")} == {"127.0.0.1"}
        assert json.loads(ports_file.read_text()) == line
        with NetFTClient(*line["leader"]["sensor"]) as c:
            c.start()
            assert c.read(1.0).ok
        p.terminate()
        assert p.wait(timeout=10) == 0
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert read_log(tmp_path / "b.jsonl")[-1]["event"] == "stop"
