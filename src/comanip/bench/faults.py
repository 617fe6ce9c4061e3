"""Faults of the bench, injected into the episode loop from a scenario's ``[faults]`` table.

* the leader blocked by an obstacle: its stage ignores commands for a while;
* the leader reversing: its stage moves opposite to its commands for a while;
* missed stage steps: each arm's stage drops a command with some probability;
* a stale follower sensor: it repeats its last reading (same sequence number);
* a follower sensor dropout: no reading at all (NaN) for a while;
* a stray tare: a sensor zeroes itself under load (what a Net F/T box does on a ``BIAS``
  command from any host), and from then on reads the force less the force it had then.

Spikes, random sample dropouts, drift and saturation are properties of the sensor
itself (:class:`~comanip.bench.sensor.ForceSensor`, the scenario's ``[sensor]``).
Everything random comes from the generator handed in (seeded from the scenario).
"""

from __future__ import annotations

import numpy as np

__all__ = ["FaultInjector"]


def _active(k: int, start: int, steps: int) -> bool:
    return steps > 0 and start <= k < start + steps


class FaultInjector:
    """Applies a :class:`~comanip.scenarios.FaultSpec` step by step (steps counted from 0)."""

    def __init__(self, spec, rng: np.random.Generator):
        self.spec = spec
        self.rng = rng
        self.events: list[tuple[int, str]] = []   # (step, what) for the log

    @property
    def any(self) -> bool:
        s = self.spec
        return bool(s.block_steps or s.reverse_steps or s.missed_step_rate or s.freeze_steps
                    or s.dropout_steps or s.tare_step)

    def before_read(self, k: int, sensor_b, sensor_a=None, force_b_mN=None) -> None:
        """Set the sensors' state for step ``k``: stale readings (the follower's), a stray tare
        just before this step's readings (``force_b_mN``: the true force on the follower, mN)."""
        sensor_b.freeze = _active(k, self.spec.freeze_start, self.spec.freeze_steps)
        if self.spec.tare_step and k == self.spec.tare_step and force_b_mN is not None:
            arm = self.spec.tare_arm
            f = np.asarray(force_b_mN, float)
            for name, sensor, force in (("leader", sensor_a, -f), ("follower", sensor_b, f)):
                if sensor is not None and arm in (name, "both"):
                    sensor.tare(force)
                    self.events.append((k, f"{name}_tared"))

    def reading(self, k: int, reading_mN: np.ndarray) -> np.ndarray:
        """The follower's reading at step ``k`` after a dropout burst (NaN while it lasts)."""
        if _active(k, self.spec.dropout_start, self.spec.dropout_steps):
            return np.full(3, np.nan)
        return reading_mN

    def command(self, k: int, arm: str, step_um: np.ndarray) -> np.ndarray:
        """What the stage of ``arm`` ("leader"/"follower") is actually asked to do at step ``k`` (um)."""
        s = self.spec
        u = self.rng.random()            # drawn every step, for both arms: faults do not shift the stream
        step = np.asarray(step_um, float)
        if arm == "leader":
            if _active(k, s.block_start, s.block_steps):
                self.events.append((k, "leader_blocked"))
                return np.zeros(3)
            if _active(k, s.reverse_start, s.reverse_steps):
                self.events.append((k, "leader_reversed"))
                step = -step
        if s.missed_step_rate > 0 and u < s.missed_step_rate:
            self.events.append((k, f"{arm}_missed_step"))
            return np.zeros(3)
        return step
