"""A force sensor of the bench: noise, quantisation, bias, drift, spikes, dropouts, saturation; seeded.

A reading is what a planner gets once per planning step: the mean of the samples
the sensor took since the last step (e.g. 1000 Hz sampling / 20 Hz planning = 50
samples). Each sample is the true force plus bias (which may drift) plus Gaussian
noise, occasionally a spike, clipped at the saturation level and rounded to the
sensor's counts (an ATI Nano-43 resolves 1/128 N = 7.8125 mN). A dropped sample is
missing; a reading whose every sample was dropped is a missing reading (NaN).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["ForceSensor", "NANO43_QUANTUM_MN", "reading_noise"]

#: One count of an ATI Nano-43 (1/128 N), in mN.
NANO43_QUANTUM_MN = 1000.0 / 128.0


def reading_noise(sample_noise_mN: float, quantum_mN: float = 0.0, samples: int = 1) -> float:
    """The standard deviation (mN, per axis) of one reading's error: noise and rounding, averaged.

    Rounding is counted as uniform error ``q^2/12`` per sample; when the sample noise
    is well below a count (``sigma < q/2``) the rounding error no longer averages out
    (every sample rounds the same way), so it is then counted once, not divided by
    ``samples``. Bias, drift and spikes are not included.
    """
    s, q, n = float(sample_noise_mN), float(quantum_mN), max(int(samples), 1)
    if q <= 0:
        return s / math.sqrt(n)
    if s >= q / 2:
        return math.sqrt((s * s + q * q / 12.0) / n)
    return math.sqrt(s * s / n + q * q / 12.0)


@dataclass
class ForceSensor:
    """What a planner reads of the true force (mN, shape (3,); NaN for a missing reading).

    ``noise_mN``: Gaussian noise per axis per sample. ``quantum_mN``: count size (0: no
    rounding). ``bias_mN``: constant offset per axis. ``averaging``: samples per reading.
    ``drift_mN``: per-reading random-walk step of the bias (std per axis).
    ``spike_rate``/``spike_mN``: probability per sample of a spike of that size on one
    random axis, random sign. ``dropout_rate``: probability per sample that it is
    missing. ``saturation_mN``: per-axis range (0: none); a sample beyond it reads the
    limit. ``rng`` is a ``numpy.random.Generator`` seeded from the scenario.

    ``aux_rng`` draws the drift, spikes and dropouts (a separate stream, so the noise
    is the same with and without them; default: a fixed seed).
    ``sequence`` counts fresh readings; ``freeze`` (set by a fault) makes the sensor
    return its last reading with an unchanged sequence number: a stale reading.
    """

    noise_mN: float
    rng: np.random.Generator
    quantum_mN: float = 0.0
    bias_mN: tuple[float, float, float] = (0.0, 0.0, 0.0)
    averaging: int = 1
    drift_mN: float = 0.0
    spike_rate: float = 0.0
    spike_mN: float = 0.0
    dropout_rate: float = 0.0
    saturation_mN: float = 0.0
    aux_rng: np.random.Generator | None = None
    sequence: int = 0
    freeze: bool = False
    _bias: np.ndarray = field(default=None, repr=False)
    _last: np.ndarray = field(default=None, repr=False)

    def __post_init__(self):
        for name in ("noise_mN", "quantum_mN", "drift_mN", "spike_mN", "saturation_mN"):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"ForceSensor.{name} must be finite and >= 0 mN, got {v!r}")
        for name in ("spike_rate", "dropout_rate"):
            v = float(getattr(self, name))
            if not 0 <= v <= 1:
                raise ValueError(f"ForceSensor.{name} must be in [0, 1], got {v!r}")
        if int(self.averaging) < 1:
            raise ValueError(f"ForceSensor.averaging must be >= 1 sample, got {self.averaging!r}")
        self._bias = np.asarray(self.bias_mN, float).copy()
        if self._bias.shape != (3,) or not np.isfinite(self._bias).all():
            raise ValueError(f"ForceSensor.bias_mN must be 3 finite numbers in mN, got {self.bias_mN!r}")
        self._last = np.full(3, np.nan)
        if self.aux_rng is None:
            self.aux_rng = np.random.default_rng(0x5E5)

    @property
    def reading_noise_mN(self) -> float:
        """Standard deviation (mN per axis) of a reading's noise and rounding (:func:`reading_noise`)."""
        return reading_noise(self.noise_mN, self.quantum_mN, self.averaging)

    def saturated(self, reading_mN: np.ndarray) -> bool:
        """Whether any channel of a reading sits at the saturation level."""
        if self.saturation_mN <= 0:
            return False
        r = np.asarray(reading_mN, float)
        return bool(np.any(np.abs(r) >= self.saturation_mN - 1e-9))

    def tare(self, true_force_mN) -> None:
        """Zero the sensor under ``true_force_mN`` (mN), as a Net F/T box's ``BIAS`` does with
        its latest sample: later readings are the force less this one (its bias gone too)."""
        self._bias = -np.asarray(true_force_mN, float).copy()

    def read(self, true_force_mN: np.ndarray) -> np.ndarray:
        """One reading (mN, shape (3,)) of ``true_force_mN``: the mean of the samples not dropped.

        The noise comes from ``rng`` exactly as a plain noisy sensor draws it; the other
        draws come from ``aux_rng``, all made whatever the options and in a fixed order.
        """
        n = int(self.averaging)
        noise = self.rng.standard_normal((n, 3))
        aux = self.aux_rng
        spike_u = aux.random(n)
        spike_axis = aux.integers(0, 3, n)
        spike_sign = aux.choice((-1.0, 1.0), n)
        drop_u = aux.random(n)
        drift = aux.standard_normal(3)
        if self.freeze:
            return self._last.copy()
        if self.drift_mN > 0:
            self._bias = self._bias + self.drift_mN * drift
        samples = np.asarray(true_force_mN, float) + self._bias + self.noise_mN * noise
        if self.spike_rate > 0 and self.spike_mN > 0:
            hit = spike_u < self.spike_rate
            samples[np.flatnonzero(hit), spike_axis[hit]] += spike_sign[hit] * self.spike_mN
        if self.saturation_mN > 0:
            samples = np.clip(samples, -self.saturation_mN, self.saturation_mN)
        if self.quantum_mN > 0:
            samples = np.round(samples / self.quantum_mN) * self.quantum_mN
        keep = drop_u >= self.dropout_rate if self.dropout_rate > 0 else np.ones(n, bool)
        self.sequence += 1
        if not keep.any():
            self._last = np.full(3, np.nan)
        else:
            self._last = samples[keep].mean(axis=0)
        return self._last.copy()
