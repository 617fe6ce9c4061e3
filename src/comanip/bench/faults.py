"""Faults of the bench, injected into the episode loop from a scenario's ``[faults]`` table.

* the leader blocked by an obstacle: its stage ignores commands for a while;
* the leader reversing: its stage moves opposite to its commands for a while;
* missed stage steps: each arm's stage drops a command with some probability;
* a stale follower sensor: it repeats its last reading (same sequence number);
* a follower sensor dropout: no reading at all (NaN) for a while;
* a stray tare: a sensor zeroes itself under load (what a Net F/T box does on a ``BIAS``
  command from any host), and from then on reads the force less the force it had then.

Spikes, random sample dropouts, drift and saturation are properties of the sensor itself
(:func:`~comanip.bench.sensor.sensor_read`, the scenario's ``[sensor]``). Everything random
comes from the generator handed in (seeded from the scenario). The rules are compiled
kernels on a :data:`FAULT_MODEL` record; :class:`FaultInjector` holds one.
"""

from __future__ import annotations

import numpy as np

from comanip.bench.sensor import SENSOR_STATE, sensor_tare
from comanip.jit import kernel, records

__all__ = ["FaultInjector", "FAULT_MODEL", "FAULT_EVENTS", "fault_model", "faults_before_read",
           "fault_reading", "fault_command"]

#: A scenario's ``[faults]`` (steps counted from 0; ``tare_arm`` 0 leader, 1 follower, 2 both).
FAULT_MODEL = np.dtype([
    ("block_start", "i8"), ("block_steps", "i8"), ("reverse_start", "i8"), ("reverse_steps", "i8"),
    ("missed_step_rate", "f8"), ("freeze_start", "i8"), ("freeze_steps", "i8"), ("dropout_start", "i8"),
    ("dropout_steps", "i8"), ("tare_step", "i8"), ("tare_arm", "i8"),
])
#: What the event codes of a run's fault log mean.
FAULT_EVENTS = ("leader_tared", "follower_tared", "leader_blocked", "leader_reversed", "leader_missed_step",
                "follower_missed_step")
LEADER_TARED, FOLLOWER_TARED, LEADER_BLOCKED, LEADER_REVERSED, LEADER_MISSED, FOLLOWER_MISSED = range(6)
TARE_ARMS = ("leader", "follower", "both")


@kernel
def _active(k, start, steps):
    """Whether a fault of ``steps`` steps from step ``start`` is on at step ``k``."""
    return steps > 0 and start <= k < start + steps


@kernel
def _event(events, count, k, code):
    """Append ``(k, code)`` to ``events`` (an n x 2 array; ``count[0]`` entries used)."""
    if count[0] < events.shape[0]:
        events[count[0], 0] = k
        events[count[0], 1] = code
        count[0] += 1


@kernel
def faults_before_read(faults, k, sensor_a, sensor_b, force_b_mN, events, count):
    """Set the sensors' state for step ``k``: stale readings (the follower's), a stray tare just
    before this step's readings (``force_b_mN``: the true force on the follower, mN)."""
    sensor_b.freeze = _active(k, faults.freeze_start, faults.freeze_steps)
    if faults.tare_step > 0 and k == faults.tare_step:
        if faults.tare_arm != 1:
            sensor_tare(sensor_a, (-force_b_mN[0], -force_b_mN[1], -force_b_mN[2]))
            _event(events, count, k, LEADER_TARED)
        if faults.tare_arm != 0:
            sensor_tare(sensor_b, force_b_mN)
            _event(events, count, k, FOLLOWER_TARED)


@kernel
def fault_reading(faults, k, reading_mN):
    """The follower's reading at step ``k`` after a dropout burst (NaN while it lasts)."""
    if _active(k, faults.dropout_start, faults.dropout_steps):
        return (np.nan, np.nan, np.nan)
    return reading_mN


@kernel
def fault_command(faults, rng, k, leader, step_um, events, count):
    """What the stage of the leader (``leader`` true) or the follower is actually asked to do at
    step ``k`` (um). One uniform draw a call, for both arms every step: faults do not shift the
    stream."""
    u = rng.random()
    step = step_um
    if leader:
        if _active(k, faults.block_start, faults.block_steps):
            _event(events, count, k, LEADER_BLOCKED)
            return (0.0, 0.0, 0.0)
        if _active(k, faults.reverse_start, faults.reverse_steps):
            _event(events, count, k, LEADER_REVERSED)
            step = (-step[0], -step[1], -step[2])
    if faults.missed_step_rate > 0 and u < faults.missed_step_rate:
        _event(events, count, k, LEADER_MISSED if leader else FOLLOWER_MISSED)
        return (0.0, 0.0, 0.0)
    return step


def fault_model(spec) -> np.ndarray:
    """A one-element :data:`FAULT_MODEL` array of a :class:`~comanip.scenarios.FaultSpec`."""
    m = records(FAULT_MODEL)
    for name in FAULT_MODEL.names:
        m[0][name] = TARE_ARMS.index(spec.tare_arm) if name == "tare_arm" else getattr(spec, name)
    return m


@kernel
def _before_read_at(faults, k, sensor_a, sensor_b, force_b_mN, events, count):
    faults_before_read(faults[0], k, sensor_a[0], sensor_b[0], force_b_mN, events, count)


@kernel
def _reading_at(faults, k, reading_mN):
    return fault_reading(faults[0], k, reading_mN)


@kernel
def _command_at(faults, rng, k, leader, step_um, events, count):
    return fault_command(faults[0], rng, k, leader, step_um, events, count)


class FaultInjector:
    """Applies a :class:`~comanip.scenarios.FaultSpec` step by step (steps counted from 0)."""

    def __init__(self, spec, rng: np.random.Generator):
        self.spec = spec
        self.rng = rng
        self.model = fault_model(spec)
        self._events = np.zeros((8, 2), np.int64)
        self._count = np.zeros(1, np.int64)
        self.events: list[tuple[int, str]] = []   # (step, what) for the log

    @property
    def any(self) -> bool:
        s = self.spec
        return bool(s.block_steps or s.reverse_steps or s.missed_step_rate or s.freeze_steps
                    or s.dropout_steps or s.tare_step)

    def _drain(self, skip: tuple[str, ...] = ()) -> None:
        for k, code in self._events[: self._count[0]]:
            if FAULT_EVENTS[code] not in skip:
                self.events.append((int(k), FAULT_EVENTS[code]))
        self._count[0] = 0

    def before_read(self, k: int, sensor_b, sensor_a=None, force_b_mN=None) -> None:
        """Set the sensors' state for step ``k``: stale readings (the follower's), a stray tare
        just before this step's readings (``force_b_mN``: the true force on the follower, mN)."""
        model = self.model
        if force_b_mN is None:                     # no true force given: no tare
            model = model.copy()
            model[0]["tare_step"] = 0
        f = (0.0, 0.0, 0.0) if force_b_mN is None else tuple(float(v) for v in force_b_mN)
        # Without the leader's sensor, its tare falls on a spare state and is not an event.
        a = sensor_a.state if sensor_a is not None else records(SENSOR_STATE)
        _before_read_at(model, k, a, sensor_b.state, f, self._events, self._count)
        self._drain(skip=() if sensor_a is not None else ("leader_tared",))

    def reading(self, k: int, reading_mN) -> np.ndarray:
        """The follower's reading at step ``k`` after a dropout burst (NaN while it lasts)."""
        return np.array(_reading_at(self.model, k, tuple(float(v) for v in reading_mN)))

    def command(self, k: int, arm: str, step_um) -> np.ndarray:
        """What the stage of ``arm`` ("leader"/"follower") is actually asked to do at step ``k`` (um)."""
        out = _command_at(self.model, self.rng, k, arm == "leader", tuple(float(v) for v in step_um), self._events,
                          self._count)
        self._drain()
        return np.array(out)
