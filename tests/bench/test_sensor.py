"""The realistic sensor model: rates, counts, averaging, bias/drift, spikes, dropouts, saturation."""

import numpy as np
import pytest

from comanip.bench.sensor import NANO43_QUANTUM_MN, ForceSensor, reading_noise

F = np.array([55.1, 42.8, 37.4])


def sensor(**kw):
    kw.setdefault("noise_mN", 0.0)
    return ForceSensor(rng=np.random.default_rng(1), aux_rng=np.random.default_rng(2), **kw)


def test_plain_sensor_draws_like_before():
    # The noise stream is the one a plain sensor drew before the new options existed.
    s = ForceSensor(0.5, np.random.default_rng(3), 0.0, (0, 0, 0), 4)
    ref = (F + 0.5 * np.random.default_rng(3).standard_normal((4, 3))).mean(axis=0)
    assert np.allclose(s.read(F), ref)


def test_quantised_to_counts_and_averaged():
    s = sensor(noise_mN=0.0, quantum_mN=NANO43_QUANTUM_MN, averaging=50)
    r = s.read(F)
    assert np.allclose(r / NANO43_QUANTUM_MN, np.round(r / NANO43_QUANTUM_MN))   # no dither: one count


def test_reading_noise_matches_measured_spread():
    s = sensor(noise_mN=14.0, quantum_mN=NANO43_QUANTUM_MN, averaging=50)
    reads = np.array([s.read(F) for _ in range(400)])
    assert reads.std(axis=0).mean() == pytest.approx(s.reading_noise_mN, rel=0.15)
    assert reading_noise(14.0, NANO43_QUANTUM_MN, 50) == pytest.approx(2.005, abs=0.01)


def test_bias_drift_spikes_saturation():
    assert np.allclose(sensor(bias_mN=(1.0, -2.0, 3.0)).read(F), F + [1, -2, 3])
    d = sensor(drift_mN=0.5)
    r = np.array([d.read(F) for _ in range(200)])
    assert np.abs(r[-1] - F).max() > 1.0                      # the bias wandered
    sp = sensor(spike_rate=1.0, spike_mN=100.0, averaging=1)
    assert np.abs(np.abs(sp.read(F) - F).max() - 100.0) < 1e-9
    sat = sensor(saturation_mN=50.0)
    r = sat.read(F)
    assert r[0] == 50.0 and sat.saturated(r)


def test_dropouts_and_missing_reading():
    some = sensor(noise_mN=1.0, dropout_rate=0.5, averaging=50)
    assert np.isfinite(some.read(F)).all()
    none = sensor(dropout_rate=1.0, averaging=10)
    assert np.isnan(none.read(F)).all()


def test_freeze_returns_stale_reading_with_same_sequence():
    s = sensor(noise_mN=1.0)
    r1 = s.read(F)
    seq = s.sequence
    s.freeze = True
    assert np.array_equal(s.read(F + 100), r1) and s.sequence == seq


@pytest.mark.parametrize("kw", [dict(noise_mN=-1.0), dict(spike_rate=2.0), dict(averaging=0),
                                dict(bias_mN=(1.0, 2.0)), dict(saturation_mN=float("nan"))])
def test_bad_sensor_settings_are_refused(kw):
    with pytest.raises(ValueError):
        sensor(**kw)
