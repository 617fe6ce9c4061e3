"""`comanip sensor` against the simulated bench's sensor endpoint, over a real socket."""

import json

import numpy as np

from comanip.cli import main
from comanip.hardware.benchd import Bench
from comanip.scenarios import load_scenario


def test_sensor_command_measures_the_reading_at_rest_and_its_noise(capsys):
    s = load_scenario("paper").with_overrides(**{"sensor.noise_mN": 0.5})
    with Bench(s) as bench:
        host, port = bench.addresses["follower"]["sensor"]
        assert main(["sensor", "--host", host, "--port", str(port), "--seconds", "0.6", "--json"]) == 0
        out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
        assert main(["sensor", "--host", host, "--port", str(port), "--seconds", "0.4", "--bias", "--json"]) == 0
        biased = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["readings"] >= 30 and out["faulty_readings"] == 0
    np.testing.assert_allclose(out["mean_mN"], s.follower.initial_force_mN, atol=0.5)
    assert 0.35 < out["noise_mN"] < 0.65                    # 0.5 mN per axis, from ~60 readings
    # Tared at one noisy record: the mean keeps that record's noise (0.5 mN per axis). Every
    # axis within 5 sigma (3 sigma, 1.5 mN, failed about one run in a hundred: three axes at
    # 0.27 % each, the record taken where the wall clock falls); untared, 37-55 mN an axis.
    assert biased["biased"] and np.all(np.abs(biased["mean_mN"]) < 5 * 0.5)


def test_sensor_command_without_a_box_times_out_in_one_line(capsys):
    assert main(["sensor", "--port", "9", "--seconds", "0.2", "--sensor-timeout", "0.2"]) == 3
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("comanip sensor: no Net F/T record from 127.0.0.1:9")
