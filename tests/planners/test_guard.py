"""The safety guard: force-limit prediction, sensor faults, bad steps."""

import numpy as np
import pytest

from comanip.planners import PlannerInputError
from comanip.planners.guard import SafetyGuard
from comanip.wire import tension, wire_vector

pytestmark = pytest.mark.plain_python   # also run as plain Python (NUMBA_DISABLE_JIT=1)

K, L0, FM = 69.3, 3200.0, 500.0
F = np.array([55.1, 42.8, 37.4])


def guard(**kw):
    return SafetyGuard(K, L0, FM, **kw)


def test_small_step_passes_unchanged():
    g = guard()
    s = np.array([0.1, 0.0, 0.0])
    assert np.array_equal(g.filter(s, F), s) and g.reason == "" and not g.stopped


def test_step_that_would_pass_the_limit_is_scaled():
    g = guard(share=1.0)
    u = F / np.linalg.norm(F)
    step = -10.0 * u                                    # away from the other arm: +693 mN
    safe = g.filter(step, F)
    after = np.linalg.norm(tension(wire_vector(F, K, L0) - safe, K, L0))
    assert 0 < np.linalg.norm(safe) < 10 and after <= FM + 1e-6 and g.last_scale < 1


def test_above_limit_latches_and_zeroes():
    g = guard()
    out = g.filter(np.ones(3), F * 10)
    assert not out.any() and g.reason == "over_limit" and g.stopped
    assert not g.filter(np.ones(3), F).any()            # latched


@pytest.mark.parametrize("reading, reason", [(None, "missing_reading"), ([np.nan] * 3, "missing_reading"),
                                             ([1.0, np.nan, 2.0], "nan_reading"),
                                             ([np.inf, 0, 0], "inf_reading"), ([1.0, 2.0], "bad_reading")])
def test_faulty_readings_hold(reading, reason):
    g = guard(max_fault_steps=3)
    assert not g.filter(np.ones(3), reading).any() and g.reason == reason
    if reason in ("missing_reading", "nan_reading", "inf_reading", "bad_reading"):
        assert not g.stopped
        g.filter(np.ones(3), reading)
        g.filter(np.ones(3), reading)
        assert g.stopped                                 # three in a row latch


def test_stale_and_saturated():
    g = guard()
    g.filter(np.zeros(3), F, sequence=1)
    g.filter(np.zeros(3), F, sequence=1)
    assert g.reason == "stale_reading"
    s = guard(saturation_mN=50.0)
    s.filter(np.zeros(3), F)
    assert s.reason == "saturated" and s.stopped


def test_bad_step_is_zeroed_and_long_step_capped():
    g = guard(max_step_um=5.0)
    assert not g.filter([np.nan, 0, 0], F).any() and g.reason == "bad_step"
    assert not g.filter([1.0, 2.0], F).any()
    out = g.filter([0.0, 0.0, -1e9], F)
    assert np.isfinite(out).all() and np.linalg.norm(out) <= 5.0


@pytest.mark.parametrize("kw", [dict(stiffness=0), dict(natural_length=-1), dict(max_force=np.nan),
                                dict(reserve_mN=-1), dict(max_fault_steps=0), dict(share=0),
                                dict(reserve_mN=600.0), dict(max_held_steps=0), dict(max_held_steps=2.5),
                                dict(held_fraction=0), dict(held_fraction=1.5)])
def test_bad_guard_parameters(kw):
    args = dict(stiffness=K, natural_length=L0, max_force=FM)
    args.update({k: v for k, v in kw.items() if k in args})
    rest = {k: v for k, v in kw.items() if k not in args}
    with pytest.raises(PlannerInputError):
        SafetyGuard(args["stiffness"], args["natural_length"], args["max_force"], **rest)


def test_check_reading_names_the_fault_and_changes_nothing():
    from comanip.planners.guard import SafetyGuard
    g = SafetyGuard(69.3, 3200, 500, max_step_um=5.0)
    assert g.check_reading([600.0, 0, 0]) == "over_limit" and not g.stopped
    assert g.check_reading([float("nan"), 0, 0]) == "nan_reading"
    assert g.check_reading([50.0, 0, 0], sequence=3) == ""
    assert g.check_reading([50.0, 0, 0], sequence=3) == ""          # asking twice is not stale
    g.filter([1.0, 0, 0], [50.0, 0, 0], sequence=3)
    assert g.check_reading([50.0, 0, 0], sequence=3) == "stale_reading"


def _pull_against_a_fixed_end(g, steps):
    """An arm that asks for 5 um a step straight away from an other end that never moves
    (its program has died): the wire's force, read exactly, after each guarded step."""
    d = wire_vector(F, K, L0)                 # from this arm to the other end
    u = d / np.linalg.norm(d)
    forces = []
    for _ in range(steps):
        f = tension(d, K, L0)
        d = d - g.filter(-5.0 * u, f)
        forces.append(float(np.linalg.norm(tension(d, K, L0))))
        if g.stopped:
            break
    return forces


def test_an_arm_held_at_the_limit_latches_after_max_held_steps():
    g = guard(max_held_steps=20, reserve_mN=100.0)
    forces = _pull_against_a_fixed_end(g, 1000)
    assert g.stopped and g.reason == "held_at_limit"
    assert max(forces) <= g.limit_mN + 1e-6
    # the force enters the band (>= 0.9 of the 400 mN limit) within a few steps, then 20 held steps
    first_near = next(i for i, f in enumerate(forces) if f >= 0.9 * g.limit_mN)
    assert len(forces) - 1 - first_near <= 21


def test_without_max_held_steps_the_arm_creeps_below_the_limit_and_never_latches():
    g = guard(reserve_mN=100.0)
    forces = _pull_against_a_fixed_end(g, 1000)
    assert len(forces) == 1000 and not g.stopped
    assert forces[-1] <= g.limit_mN + 1e-6 and forces[-1] > 0.99 * g.limit_mN


def test_held_count_restarts_when_a_step_passes():
    g = guard(max_held_steps=3, reserve_mN=100.0)
    d = wire_vector(F, K, L0)
    near = tension(d * (1 + 380.0 / (K * np.linalg.norm(d))), K, L0)      # about 460 mN: past the 400 mN limit, under max_force
    away = d / np.linalg.norm(d) * -5.0
    for _ in range(2):
        g.filter(away, near)
    g.filter(np.zeros(3), near)              # a step that passes restarts the count
    for _ in range(2):
        g.filter(away, near)
    assert not g.stopped
    g.filter(away, near)
    assert g.stopped and g.reason == "held_at_limit"


# -- a sensor tared under load, a stiffness known only roughly ------------------------------------

def watching(**kw):
    """A guard with its tare rule on (``tare_watch``)."""
    return guard(tare_watch=True, **kw)


def _true_after(force, step, stiffness):
    """The force (mN) a wire of ``stiffness`` that pulls with ``force`` has after this arm's ``step``."""
    return np.linalg.norm(tension(wire_vector(force, stiffness, L0) - step, stiffness, L0))


@pytest.mark.parametrize("factor", [0.7, 1.0, 1.3, 1.5])
def test_both_arms_pulling_stay_within_the_limit_on_a_wire_up_to_half_as_stiff_again(factor):
    """Each arm's guard is told K; the wire is ``factor`` K. Both pull at once, away from each other."""
    f = 300.0 * F / np.linalg.norm(F)
    u = f / np.linalg.norm(f)                                    # the follower's pull: towards the leader
    step_b = guard().filter(-10.0 * u, f)                        # the follower backs away
    step_a = guard().filter(10.0 * u, -f)                        # so does the leader, the other way
    d = wire_vector(f, K * factor, L0) + step_a - step_b         # leader minus follower, after both moves
    assert np.linalg.norm(tension(d, K * factor, L0)) < FM
    assert min(np.linalg.norm(step_a), np.linalg.norm(step_b)) > 0.5         # cut, not stopped


def test_a_reading_that_falls_to_zero_keeps_the_force_it_had():
    """A stray tare: the sensor reads about zero while the wire still pulls with 300 mN."""
    f = 300.0 * F / np.linalg.norm(F)
    u = f / np.linalg.norm(f)
    g = watching()
    g.filter(np.zeros(3), f, position_um=np.zeros(3))
    safe = g.filter(-10.0 * u, np.array([0.2, -0.1, 0.0]), position_um=np.zeros(3))
    assert np.linalg.norm(g.offset_mN) >= 299.0
    assert _true_after(f, safe, 1.5 * K) < FM                    # the true force stays below the limit
    assert np.linalg.norm(safe) < 10.0


def test_a_reading_against_the_pull_is_an_offset_not_a_push():
    f = 300.0 * F / np.linalg.norm(F)
    g = watching()
    g.filter(np.zeros(3), f, position_um=np.zeros(3))
    g.filter(np.zeros(3), -0.2 * f, position_um=np.zeros(3))     # a wire never pushes
    assert np.linalg.norm(g.offset_mN) > 300.0


def test_a_wire_that_stays_slack_while_this_arm_pulls_clears_the_suspicion():
    """A real slack wire: this arm backs away along the last pull and the reading stays at zero."""
    f = 90.0 * F / np.linalg.norm(F)
    u = f / np.linalg.norm(f)
    g = watching(noise_mN=0.05)
    x = np.zeros(3)
    g.filter(np.zeros(3), f, position_um=x)
    for _ in range(8):
        x = x - 1.0 * u                                           # 1 um a step away from the other arm
        g.filter(-1.0 * u, np.array([0.01, -0.02, 0.0]), position_um=x)
    assert not np.any(g.offset_mN)


def test_a_taut_tared_wire_keeps_the_suspicion_while_this_arm_pulls():
    f = 90.0 * F / np.linalg.norm(F)
    u = f / np.linalg.norm(f)
    g = watching(noise_mN=0.05)
    x = np.zeros(3)
    g.filter(np.zeros(3), f, position_um=x)
    g.filter(np.zeros(3), np.zeros(3), position_um=x)             # tared: reads zero, still pulls 90 mN
    for k in range(1, 5):
        x = x - 1.0 * u
        g.filter(-1.0 * u, K * k * u, position_um=x)              # the reading rises as a taut wire's does
    assert np.linalg.norm(g.offset_mN) >= 89.0


def test_a_small_leftover_offset_is_cleared_and_a_later_tare_is_caught():
    """The slack test shrinks the offset; what is left within the noise is dropped, so that a
    later tare is suspected again (a leftover of 0.5 mN once kept every later tare unseen)."""
    g = watching(noise_mN=0.05)
    u = F / np.linalg.norm(F)
    x = np.zeros(3)
    g.filter(np.zeros(3), 90.0 * u, position_um=x)
    g.filter(np.zeros(3), np.zeros(3), position_um=x)             # a real slack wire: suspected first
    lost = float(np.linalg.norm(g.offset_mN))
    x = x - (lost - 0.5) / g.stiffness_low * u                    # backs away: all but 0.5 mN explained
    g.filter(np.zeros(3), np.zeros(3), position_um=x)
    assert not np.any(g.offset_mN)
    g.filter(np.zeros(3), 300.0 * u, position_um=x)               # taut again, read truly
    g.filter(np.zeros(3), np.zeros(3), position_um=x)             # then tared under 300 mN
    assert np.linalg.norm(g.offset_mN) >= 299.0


def test_without_a_read_back_position_the_offset_is_never_cleared():
    """A commanded move the stage did not make would look like a slack wire."""
    g = watching(noise_mN=0.05)
    u = F / np.linalg.norm(F)
    g.filter(np.zeros(3), 300.0 * u)
    g.filter(np.zeros(3), np.zeros(3))
    for _ in range(30):
        g.filter(-10.0 * u, np.zeros(3))                          # never executed: the reading stays
    assert np.linalg.norm(g.offset_mN) >= 299.0


def test_a_reversed_reading_of_the_same_size_is_an_offset():
    f = 300.0 * F / np.linalg.norm(F)
    g = watching()
    g.filter(np.zeros(3), f, position_um=np.zeros(3))
    safe = g.filter(-10.0 * f / 300.0, -f, position_um=np.zeros(3))   # away from the other arm
    assert np.linalg.norm(g.offset_mN) > 300.0
    assert _true_after(f, safe, 1.5 * K) < FM


def test_without_tare_watch_a_fall_to_zero_is_taken_as_it_reads():
    g = guard()
    g.filter(np.zeros(3), 300.0 * F / np.linalg.norm(F), position_um=np.zeros(3))
    g.filter(np.zeros(3), np.zeros(3), position_um=np.zeros(3))
    assert not np.any(g.offset_mN) and g.tare_watch is False
    with pytest.raises(PlannerInputError, match="tare_watch"):
        guard(tare_watch="yes")
