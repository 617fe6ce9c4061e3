"""Fault injection into the episode loop."""

import numpy as np

from comanip.bench.sensor import ForceSensor

from comanip.bench.faults import FaultInjector
from comanip.scenarios import FaultSpec


def test_blocked_reversed_missed():
    fi = FaultInjector(FaultSpec(block_start=2, block_steps=2, reverse_start=5, reverse_steps=1),
                       np.random.default_rng(0))
    s = np.array([1.0, 2.0, 3.0])
    assert np.array_equal(fi.command(0, "leader", s), s)
    assert not fi.command(2, "leader", s).any() and not fi.command(3, "leader", s).any()
    assert np.array_equal(fi.command(4, "leader", s), s)
    assert np.array_equal(fi.command(5, "leader", s), -s)
    assert np.array_equal(fi.command(2, "follower", s), s)       # only the leader is blocked
    miss = FaultInjector(FaultSpec(missed_step_rate=1.0), np.random.default_rng(0))
    assert not miss.command(0, "follower", s).any()
    assert miss.events[0] == (0, "follower_missed_step")


def test_dropout_burst_and_freeze():
    fi = FaultInjector(FaultSpec(dropout_start=1, dropout_steps=2, freeze_start=4, freeze_steps=1),
                       np.random.default_rng(0))
    r = np.ones(3)
    assert np.isfinite(fi.reading(0, r)).all()
    assert np.isnan(fi.reading(1, r)).all() and np.isnan(fi.reading(2, r)).all()

    s = ForceSensor(0.0, np.random.default_rng(1))
    fi.before_read(4, s)
    assert s.freeze
    fi.before_read(5, s)
    assert not s.freeze
