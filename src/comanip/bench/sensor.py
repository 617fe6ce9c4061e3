"""A force sensor of the bench: noise, quantisation, bias and averaging, seeded."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["ForceSensor"]


@dataclass
class ForceSensor:
    """What a planner reads of the true force (mN).

    Each reading averages ``averaging`` samples; each sample is the true force plus
    ``bias_mN`` plus Gaussian noise of ``noise_mN`` per axis, rounded to
    ``quantum_mN`` (0: no rounding; an ATI Nano-43 resolves 1/128 N = 7.8125 mN).
    ``rng`` is a ``numpy.random.Generator`` seeded from the scenario.
    """

    noise_mN: float
    rng: np.random.Generator
    quantum_mN: float = 0.0
    bias_mN: tuple[float, float, float] = (0.0, 0.0, 0.0)
    averaging: int = 1

    def read(self, true_force_mN: np.ndarray) -> np.ndarray:
        """One reading (mN, shape (3,)) of ``true_force_mN``."""
        samples = (np.asarray(true_force_mN, float) + np.asarray(self.bias_mN)
                   + self.noise_mN * self.rng.standard_normal((self.averaging, 3)))
        if self.quantum_mN > 0:
            samples = np.round(samples / self.quantum_mN) * self.quantum_mN
        return samples.mean(axis=0)
