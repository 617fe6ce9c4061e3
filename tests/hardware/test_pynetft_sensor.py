"""pyNetFT as the agent's sensor backend, against the project's simulated Net F/T box on 127.0.0.1."""

from __future__ import annotations

import numpy as np
import pytest

from comanip.hardware.netft import NetFTClient, NetFTServer, SensorTimeout


def _poll(read, condition, tries: int = 200):
    """The first reading from ``read()`` that meets ``condition`` (each read waits for a new record)."""
    for _ in range(tries):
        r = read()
        if condition(r):
            return r
    raise AssertionError("no such reading")


def test_a_missing_pynetft_is_one_line_naming_the_extra(monkeypatch):
    import sys

    from comanip.config import ConfigError
    from comanip.hardware.agent import check_sensor_options
    from tests.hardware.test_agent import _agent_args
    monkeypatch.setitem(sys.modules, "pynetft", None)
    with pytest.raises(ConfigError, match=r"^--sensor-backend pynetft: .*pip install -e '\.\[pynetft\]'$"):
        check_sensor_options(_agent_args("--sensor-backend", "pynetft"))


pynetft = pytest.importorskip("pynetft")
from comanip.hardware.pynetft_sensor import PyNetFTSensor  # noqa: E402


@pytest.fixture
def box():
    force = {"mN": np.array([120.0, -45.5, 7.25])}
    server = NetFTServer(counts_per_force=500, counts_per_torque=2000, force_unit_mN=4448.2216152605,
                         source=lambda: force["mN"], rate_hz=1000).start()
    yield server, force
    server.close()


def test_pynetft_reads_the_box_in_mN_as_the_projects_client_does(box):
    server, force = box
    scale = dict(counts_per_force=500, counts_per_torque=2000, force_unit_mN=4448.2216152605)   # lbf, 500 counts
    with PyNetFTSensor(*server.address, **scale, timeout_s=1.0) as ours:
        ours.start()
        a = ours.read(2.0)
    with NetFTClient(*server.address, **scale, timeout_s=1.0) as theirs:
        theirs.start()
        b = theirs.read(2.0)
    # the same counts through either client (the box rounds mN to 1/500 lbf)
    np.testing.assert_allclose(a.force_mN, b.force_mN, rtol=1e-12)
    np.testing.assert_allclose(a.force_mN, force["mN"], atol=4448.2216 / 500 / 2)
    assert a.ok and a.status == 0 and a.rdt_sequence >= 1 and not a.force_mN.flags.writeable


def test_newest_record_mean_and_bias(box):
    server, force = box
    with PyNetFTSensor(*server.address, counts_per_force=500, force_unit_mN=4448.2216152605, timeout_s=1.0,
                       average=True) as sensor:
        sensor.start()
        first = sensor.read(2.0)
        later = sensor.read(1.0)
        assert later.rdt_sequence > first.rdt_sequence
        force["mN"] = np.array([0.0, 0.0, 1000.0])
        mean = _poll(lambda: sensor.read_mean(1.0), lambda r: r.force_mN[2] > 990)
        assert np.all(np.isfinite(mean.force_mN))
        sensor.bias()
        _poll(lambda: sensor.read(1.0), lambda r: abs(r.force_mN[2]) < 5)
        st = sensor.stats
        assert st.received >= st.accepted > 0 and st.malformed == 0


def test_a_record_flagged_faulty_ends_the_stream_as_a_timeout(box):
    server, force = box
    with PyNetFTSensor(*server.address, counts_per_force=500, force_unit_mN=4448.2216152605, timeout_s=1.0) as s:
        s.start()
        s.read(2.0)
        force["mN"] = np.array([np.nan, 0.0, 0.0])            # the box flags the record (status 0x80000000)
        with pytest.raises(SensorTimeout, match="pynetft stopped the stream .*: serious_status"):
            _poll(lambda: s.read(1.0), lambda r: False)


def test_a_silent_box_times_out():
    server = NetFTServer(source=lambda: np.zeros(3), rate_hz=1000).start()
    host, port = server.address
    server.close()                     # nobody answers there now
    with PyNetFTSensor(host, port, timeout_s=0.05) as s:
        s.start()
        with pytest.raises(SensorTimeout):
            s.read(0.2)


def test_an_agent_on_pynetft_drives_the_bench(tmp_path):
    from comanip.hardware.agent import Agent
    from comanip.hardware.benchd import Bench
    from comanip.hardware.stage import LineStageDriver
    with Bench("paper") as bench:
        sensor = PyNetFTSensor(*bench.addresses["leader"]["sensor"], timeout_s=0.1)
        sensor.start()
        sensor.read(2.0)
        with sensor, LineStageDriver(bench.stage_url("leader"), timeout_s=1.0) as stage:
            agent = Agent("leader", bench.scenario, sensor, stage, rate_hz=100, max_steps=5, sensor_timeout_s=1.0,
                          log_path=tmp_path / "leader.jsonl")
            assert agent.run() == 0, agent.reason
        assert bench.stages["leader"].move_count == 5
