"""A force sensor of the bench: noise, quantisation, bias, drift, spikes, dropouts, saturation; seeded.

A reading is what a planner gets once per planning step: the mean of the samples
the sensor took since the last step (e.g. 1000 Hz sampling / 20 Hz planning = 50
samples). Each sample is the true force plus bias (which may drift) plus Gaussian
noise, occasionally a spike, clipped at the saturation level and rounded to the
sensor's counts (an ATI Nano-43 resolves 1/128 N = 7.8125 mN). A dropped sample is
missing; a reading whose every sample was dropped is a missing reading (NaN).

:func:`sensor_read` is the compiled kernel (a :data:`SENSOR_MODEL` and a
:data:`SENSOR_STATE` record, numpy generators); :class:`ForceSensor` holds one of each.
"""

from __future__ import annotations

import math

import numpy as np

from comanip.jit import kernel, records

__all__ = ["ForceSensor", "NANO43_QUANTUM_MN", "reading_noise", "rounding_bias", "SENSOR_MODEL", "SENSOR_STATE",
           "sensor_read", "sensor_tare", "sensor_model"]

#: One count of an ATI Nano-43 (1/128 N), in mN.
NANO43_QUANTUM_MN = 1000.0 / 128.0

#: A sensor's constants (mN, samples per reading, probabilities per sample).
SENSOR_MODEL = np.dtype([
    ("noise", "f8"), ("quantum", "f8"), ("averaging", "i8"), ("drift", "f8"), ("spike_rate", "f8"),
    ("spike", "f8"), ("dropout_rate", "f8"), ("saturation", "f8"),
])
#: What a sensor remembers: its bias (which may drift or be tared), its last reading, the
#: count of fresh readings, and whether a fault freezes it.
SENSOR_STATE = np.dtype([("bias", "f8", 3), ("last", "f8", 3), ("sequence", "i8"), ("freeze", "?")])


def reading_noise(sample_noise_mN: float, quantum_mN: float = 0.0, samples: int = 1) -> float:
    """The standard deviation (mN, per axis) of one reading's error: noise and rounding, averaged.

    Rounding is counted as uniform error ``q^2/12`` per sample; when the sample noise is well
    below a count (``sigma < q/2``) the rounding error no longer averages out (every sample
    rounds the same way), so it is then counted once, not divided by ``samples``. Bias, drift
    and spikes are not included.
    """
    s, q, n = float(sample_noise_mN), float(quantum_mN), max(int(samples), 1)
    if q <= 0:
        return s / math.sqrt(n)
    if s >= q / 2:
        return math.sqrt((s * s + q * q / 12.0) / n)
    return math.sqrt(s * s / n + q * q / 12.0)


def rounding_bias(sample_noise_mN: float, quantum_mN: float = 0.0) -> float:
    """The part (mN, per axis, a standard deviation) of :func:`reading_noise` that averaging
    readings does not reduce: an undithered sensor's rounding (``q/sqrt(12)`` when
    ``sigma < q/2``, every sample of a still force rounding the same way), else 0 (the sample
    noise dithers the rounding, which then averages out with it)."""
    s, q = float(sample_noise_mN), float(quantum_mN)
    if q <= 0 or s >= q / 2:
        return 0.0
    return q / math.sqrt(12.0)


@kernel
def sensor_tare(state, true_force_mN):
    """Zero the sensor under ``true_force_mN`` (mN), as a Net F/T box's ``BIAS`` does with its
    latest sample: later readings are the force less this one (its bias gone too)."""
    state.bias[0], state.bias[1], state.bias[2] = -true_force_mN[0], -true_force_mN[1], -true_force_mN[2]


@kernel
def _count(model, sample_mN):
    """One channel of a sample as the sensor reports it: clipped at saturation, rounded to counts."""
    v = sample_mN
    if model.saturation > 0:
        v = min(max(v, -model.saturation), model.saturation)
    if model.quantum > 0:
        v = np.round(v / model.quantum) * model.quantum
    return v


@kernel
def sensor_read(model, state, rng, aux_rng, true_force_mN):
    """One reading (mN, a 3-tuple; NaN when every sample was dropped) of ``true_force_mN``.

    The noise comes from ``rng`` (``averaging x 3`` standard normals a reading); the spikes,
    dropouts and drift from ``aux_rng``, drawn in a fixed order (spike chances, axes, signs,
    dropout chances, the drift step) whenever one of them is on, so that the noise is the same
    with and without them. A frozen sensor draws as usual and repeats its last reading.
    """
    m, s = model, state
    n = m.averaging
    use_aux = m.drift > 0 or m.spike_rate > 0 or m.dropout_rate > 0
    if use_aux:
        spike_u = aux_rng.random(n)
        spike_axis = aux_rng.integers(0, 3, n)
        spike_sign = aux_rng.integers(0, 2, n)      # 0: -1, 1: +1 (Generator.choice((-1, 1)) draws so)
        drop_u = aux_rng.random(n)
        drift = aux_rng.standard_normal(3)
    if use_aux and m.drift > 0 and not s.freeze:
        for j in range(3):
            s.bias[j] = s.bias[j] + m.drift * drift[j]
    sx, sy, sz = 0.0, 0.0, 0.0
    kept = 0
    if s.freeze:                  # the noise is drawn all the same: the stream does not shift
        for i in range(3 * n):
            rng.standard_normal()
        return (s.last[0], s.last[1], s.last[2])
    for i in range(n):            # one sample's noise: three normals, as standard_normal((n, 3)) fills them
        x = true_force_mN[0] + s.bias[0] + m.noise * rng.standard_normal()
        y = true_force_mN[1] + s.bias[1] + m.noise * rng.standard_normal()
        z = true_force_mN[2] + s.bias[2] + m.noise * rng.standard_normal()
        if use_aux and m.spike_rate > 0 and m.spike > 0 and spike_u[i] < m.spike_rate:
            spike = m.spike if spike_sign[i] == 1 else -m.spike
            if spike_axis[i] == 0:
                x += spike
            elif spike_axis[i] == 1:
                y += spike
            else:
                z += spike
        if use_aux and m.dropout_rate > 0 and drop_u[i] < m.dropout_rate:
            continue
        sx += _count(m, x)
        sy += _count(m, y)
        sz += _count(m, z)
        kept += 1
    s.sequence += 1
    if kept == 0:
        s.last[0] = s.last[1] = s.last[2] = math.nan
    else:
        s.last[0], s.last[1], s.last[2] = sx / kept, sy / kept, sz / kept
    return (s.last[0], s.last[1], s.last[2])


def sensor_model(noise_mN, quantum_mN=0.0, averaging=1, drift_mN=0.0, spike_rate=0.0, spike_mN=0.0,
                 dropout_rate=0.0, saturation_mN=0.0) -> np.ndarray:
    """A one-element :data:`SENSOR_MODEL` array, checked (ValueError naming the field)."""
    for name, v in (("noise_mN", noise_mN), ("quantum_mN", quantum_mN), ("drift_mN", drift_mN),
                    ("spike_mN", spike_mN), ("saturation_mN", saturation_mN)):
        v = float(v)
        if not (math.isfinite(v) and v >= 0):
            raise ValueError(f"ForceSensor.{name} must be finite and >= 0 mN, got {v!r}")
    for name, v in (("spike_rate", spike_rate), ("dropout_rate", dropout_rate)):
        if not 0 <= float(v) <= 1:
            raise ValueError(f"ForceSensor.{name} must be in [0, 1], got {float(v)!r}")
    if int(averaging) < 1:
        raise ValueError(f"ForceSensor.averaging must be >= 1 sample, got {averaging!r}")
    m = records(SENSOR_MODEL)
    r = m[0]
    r["noise"], r["quantum"], r["averaging"], r["drift"] = noise_mN, quantum_mN, int(averaging), drift_mN
    r["spike_rate"], r["spike"], r["dropout_rate"], r["saturation"] = spike_rate, spike_mN, dropout_rate, saturation_mN
    return m


@kernel
def _read_at(models, states, rng, aux_rng, true_force_mN):
    return sensor_read(models[0], states[0], rng, aux_rng, true_force_mN)


class ForceSensor:
    """What a planner reads of the true force (mN, shape (3,); NaN for a missing reading).

    ``noise_mN``: Gaussian noise per axis per sample. ``quantum_mN``: count size (0: no
    rounding). ``bias_mN``: constant offset per axis. ``averaging``: samples per reading.
    ``drift_mN``: per-reading random-walk step of the bias (std per axis).
    ``spike_rate``/``spike_mN``: probability per sample of a spike of that size on one random
    axis, random sign. ``dropout_rate``: probability per sample that it is missing.
    ``saturation_mN``: per-axis range (0: none); a sample beyond it reads the limit. ``rng``
    is a ``numpy.random.Generator`` seeded from the scenario.

    ``aux_rng`` draws the drift, spikes and dropouts (a separate stream, so the noise is the
    same with and without them; default: a fixed seed). ``sequence`` counts fresh readings;
    ``freeze`` (set by a fault) makes the sensor return its last reading with an unchanged
    sequence number: a stale reading.
    """

    def __init__(self, noise_mN: float, rng: np.random.Generator, quantum_mN: float = 0.0,
                 bias_mN=(0.0, 0.0, 0.0), averaging: int = 1, drift_mN: float = 0.0, spike_rate: float = 0.0,
                 spike_mN: float = 0.0, dropout_rate: float = 0.0, saturation_mN: float = 0.0,
                 aux_rng: np.random.Generator | None = None):
        self.model = sensor_model(noise_mN, quantum_mN, averaging, drift_mN, spike_rate, spike_mN, dropout_rate,
                                  saturation_mN)
        bias = np.asarray(bias_mN, float)
        if bias.shape != (3,) or not np.isfinite(bias).all():
            raise ValueError(f"ForceSensor.bias_mN must be 3 finite numbers in mN, got {bias_mN!r}")
        self.state = records(SENSOR_STATE)
        self.state[0]["bias"] = bias
        self.state[0]["last"] = np.nan
        self.rng = rng
        self.aux_rng = np.random.default_rng(0x5E5) if aux_rng is None else aux_rng
        m = self.model[0]
        self.noise_mN, self.quantum_mN, self.averaging = float(m["noise"]), float(m["quantum"]), int(m["averaging"])
        self.drift_mN, self.spike_rate, self.spike_mN = float(m["drift"]), float(m["spike_rate"]), float(m["spike"])
        self.dropout_rate, self.saturation_mN = float(m["dropout_rate"]), float(m["saturation"])
        self.bias_mN = tuple(bias.tolist())

    @property
    def sequence(self) -> int:
        """How many fresh readings the sensor has made."""
        return int(self.state[0]["sequence"])

    @property
    def freeze(self) -> bool:
        """Whether the sensor repeats its last reading (a stale-reading fault)."""
        return bool(self.state[0]["freeze"])

    @freeze.setter
    def freeze(self, value: bool) -> None:
        self.state[0]["freeze"] = bool(value)

    @property
    def reading_noise_mN(self) -> float:
        """Standard deviation (mN per axis) of a reading's noise and rounding (:func:`reading_noise`)."""
        return reading_noise(self.noise_mN, self.quantum_mN, self.averaging)

    def saturated(self, reading_mN) -> bool:
        """Whether any channel of a reading sits at the saturation level."""
        if self.saturation_mN <= 0:
            return False
        r = np.asarray(reading_mN, float)
        return bool(np.any(np.abs(r) >= self.saturation_mN - 1e-9))

    def tare(self, true_force_mN) -> None:
        """Zero the sensor under ``true_force_mN`` (mN), as a Net F/T box's ``BIAS`` does with
        its latest sample: later readings are the force less this one (its bias gone too)."""
        self.state[0]["bias"] = -np.asarray(true_force_mN, float)

    def read(self, true_force_mN) -> np.ndarray:
        """One reading (mN, shape (3,)) of ``true_force_mN`` (:func:`sensor_read`)."""
        f = tuple(float(v) for v in true_force_mN)
        return np.array(_read_at(self.model, self.state, self.rng, self.aux_rng, f))
