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
                                dict(held_fraction=0), dict(held_fraction=1.5),
                                dict(partner_max_step_um=-1.0), dict(partner_max_step_um=np.nan),
                                dict(partner_max_step_um="far"), dict(systematic_noise_mN=-0.1),
                                dict(systematic_noise_mN=np.inf), dict(direction_weight=0),
                                dict(direction_weight=1.5), dict(direction_weight="half")])
def test_bad_guard_parameters(kw):
    args = dict(stiffness=K, natural_length=L0, max_force=FM)
    args.update({k: v for k, v in kw.items() if k in args})
    rest = {k: v for k, v in kw.items() if k not in args}
    with pytest.raises(PlannerInputError) as info:
        SafetyGuard(args["stiffness"], args["natural_length"], args["max_force"], **rest)
    message = str(info.value)
    assert "\n" not in message
    for name in ("partner_max_step_um", "systematic_noise_mN", "direction_weight"):
        assert name not in rest or name in message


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
    near = tension(d * (1 + 310.0 / (K * np.linalg.norm(d))), K, L0)      # about 390 mN: within 0.9-1 of the 400 mN limit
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
    """A guard with its tare rule on (``tare_watch``, the default), said outright."""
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
    """A real slack wire: this arm backs away along the last pull and the reading stays at zero.

    The fall (the first step, 1 um away) is suspected at ``90 + 103.95 + 0.26 + 0.60 = 194.81`` mN
    (the stiffest wire's rise, ``e`` and the direction term), plus the other arm's share of the
    room, ``0.5 (500 - (90 - 0.26)) = 205.13``: 399.94 mN. Each later step away is a slack wire's
    proof of 46.2 mN (the softest wire's ``K/1.5`` over 1 um): 9 of them clear it, 10 steps in all
    (without the other arm's share, 194.81 mN took 5, 6 steps)."""
    f = 90.0 * F / np.linalg.norm(F)
    u = f / np.linalg.norm(f)
    g = watching(noise_mN=0.05)
    x = np.zeros(3)
    g.filter(np.zeros(3), f, position_um=x)
    for _ in range(10):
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


def test_a_second_tare_adds_to_the_offset_already_suspected():
    """Tared under 300 mN, the wire pulls on by 100 mN (the tared sensor reads just that), and
    the sensor is tared again: the 100 mN read since are lost too (the offset used to stay)."""
    g = watching(noise_mN=0.05)
    u = F / np.linalg.norm(F)
    x = np.zeros(3)
    g.filter(np.zeros(3), 300.0 * u, position_um=x)
    g.filter(np.zeros(3), np.zeros(3), position_um=x)             # the first tare
    first = float(np.linalg.norm(g.offset_mN))
    assert first >= 299.0
    g.filter(np.zeros(3), 100.0 * u, position_um=x)               # 100 mN more since
    g.filter(np.zeros(3), np.zeros(3), position_um=x)             # the second tare
    assert np.linalg.norm(g.offset_mN) >= first + 99.0


def test_a_tare_counts_what_the_other_arms_guard_let_it_add():
    """In the step of the tare the other arm backs away as far as its guard lets it (its share of
    the room: 300 -> 400 mN on the 1.5 K wire its guard allows for); this arm reads about zero.
    The force it keeps is at least the true one, not the 300 mN it read before."""
    f = 300.0 * F / np.linalg.norm(F)
    u = f / np.linalg.norm(f)
    step = guard().filter(10.0 * u, -f)                           # the other arm, away from this one
    true = np.linalg.norm(tension(wire_vector(f, 1.5 * K, L0) + step, 1.5 * K, L0))
    assert true > 390.0
    g = watching()
    g.filter(np.zeros(3), f, position_um=np.zeros(3))
    g.filter(np.zeros(3), np.array([0.2, -0.1, 0.0]), position_um=np.zeros(3))   # tared in that step
    assert np.linalg.norm(np.array([0.2, -0.1, 0.0]) + g.offset_mN) >= true - 1e-6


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
    g = guard(tare_watch=False)
    g.filter(np.zeros(3), 300.0 * F / np.linalg.norm(F), position_um=np.zeros(3))
    g.filter(np.zeros(3), np.zeros(3), position_um=np.zeros(3))
    assert not np.any(g.offset_mN) and g.tare_watch is False
    with pytest.raises(PlannerInputError, match="tare_watch"):
        guard(tare_watch="yes")


# -- the averaged direction ---------------------------------------------------------------------

E = 10.0                                   # mN: the reading error e of these guards
NOISE = E / (3.0 * np.sqrt(3.0))           # its noise_mN at 3 sigma
LENGTH = L0 + 100.0 / K                    # um: the wire at 100 mN


def _chord(x):
    """The chord between unit vectors at most ``asin(x)`` apart: ``sqrt(2 - 2 sqrt(1 - x^2))``."""
    return x * np.sqrt(2.0 / (1.0 + np.sqrt(1.0 - x * x)))


def _read(g, n, force, position=np.zeros(3)):
    for _ in range(n):
        g.filter(np.zeros(3), force, position_um=position)


@pytest.mark.parametrize("n", [1, 4, 16])
def test_the_averaged_bound_falls_as_one_over_the_root_of_the_readings(n):
    """A still partner (``partner_max_step_um`` 0) and the same reading of 100 mN: the other end
    is ``|d| = 3200 + 100/69.3 = 3201.443`` um away, one reading puts it within
    ``|d| e/|F| = 320.144`` um across the wire, and n readings (the tightest shares are then
    equal) within ``320.144/sqrt(n)``: 320.144, 160.072, 80.036 um. The direction's chord is
    ``_chord(0.1/sqrt(n))`` (0.1000, 0.0500, 0.0250) against one reading's ``2e/|F|`` = 0.2."""
    g = guard(noise_mN=NOISE, partner_max_step_um=0.0)
    _read(g, n, np.array([100.0, 0.0, 0.0]))
    assert g.direction_bound_um == pytest.approx(LENGTH * 0.1 / np.sqrt(n), rel=1e-9)
    assert g.direction_bound_um == pytest.approx({1: 320.144, 4: 160.072, 16: 80.036}[n], abs=1e-3)
    assert g.direction_tilt == pytest.approx(_chord(0.1 / np.sqrt(n)), rel=1e-9)


def test_the_averaged_bound_grows_by_the_partners_step():
    """Two readings of 100 mN, each taking half the average (``direction_weight`` 0.5), the
    partner moving up to 2 um a step. Between them the first reading's end may have moved
    2 um, and its along-wire error (the tilt's ``|d|(1 - cos)`` at sin 0.1,
    ``3201.443 x 0.01 / (1 + sqrt(0.99)) = 16.0474``, plus the length the force's error and the
    stiffness range leave, ``110/46.2 - 100/69.3 = 0.9380``: 16.9854 um) may have turned
    across it by the 2 um over 3200 um: lag ``2 + 16.9854 x 2/3200 = 2.010616`` um. The average
    is then within ``0.5 x 2.010616 + sqrt(0.25 + 0.25) x 320.1443 = 227.381`` um."""
    g = guard(noise_mN=NOISE, partner_max_step_um=2.0, direction_weight=0.5)
    _read(g, 2, np.array([100.0, 0.0, 0.0]))
    assert g.direction_bound_um == pytest.approx(227.381, abs=1e-3)
    assert g.direction_tilt == pytest.approx(_chord(227.381 / LENGTH), rel=1e-5)


def test_without_a_read_back_the_guard_keeps_the_single_readings_rule():
    rng = np.random.default_rng(3)
    today, averaging = guard(noise_mN=8.0, max_step_um=5.0), guard(noise_mN=8.0, max_step_um=5.0, partner_max_step_um=5.0)
    for _ in range(200):
        reading = F * 4.0 + rng.normal(0.0, 8.0, 3)
        step = rng.normal(0.0, 3.0, 3)
        assert np.array_equal(today.filter(step, reading), averaging.filter(step, reading))
        assert averaging.direction_tilt == -1.0
    without = guard(noise_mN=8.0, max_step_um=5.0)                # no partner_max_step_um: no averaging
    _read(without, 50, F * 4.0, position=np.zeros(3))
    assert without.direction_tilt == -1.0 and without.direction_bound_um == np.inf


def _biased(systematic, n=500):
    """A still wire of 100 mN along x read with a bias of 10 mN across it and 1 mN of noise
    (told as make_guard tells it: the bias as |b|/(3 sqrt 3) of noise): the chord between the
    averaged and the true direction, and the guard's bound on it."""
    rng = np.random.default_rng(5)
    bias = 10.0 / (3.0 * np.sqrt(3.0))
    g = guard(noise_mN=1.0 + bias, systematic_noise_mN=systematic * bias, partner_max_step_um=0.0)
    for _ in range(n):
        g.filter(np.zeros(3), np.array([100.0, 10.0, 0.0]) + rng.normal(0.0, 1.0, 3), position_um=np.zeros(3))
    a = g.state[0]["far_end"] / np.linalg.norm(g.state[0]["far_end"])
    return float(np.linalg.norm(a - [1.0, 0.0, 0.0])), g


def test_a_bias_is_not_averaged_away():
    error, g = _biased(1.0)                  # the bias told as systematic
    assert error == pytest.approx(0.0997, abs=1e-3)            # atan(10/100): averaging cannot remove it
    assert g.direction_bound_um >= LENGTH * 10.0 / 100.5       # what the bias alone gives, at least
    assert error <= g.direction_tilt
    error, g = _biased(0.0)                  # the bias taken for noise: the bound falls below the error
    assert 0 <= g.direction_tilt < error


def _circling(g, partner_step, steps=3000, noise=8.0, seed=0):
    """A partner that turns the wire about this arm at ``partner_step`` um a step (keeping its
    length) while this arm, seeded noise on its readings, asks every step for 10 um across the
    direction its guard believes, on the side that lengthens the true wire: the worst step for
    a direction error. The wire is 1.5 K (the stiffest the guard allows for). Returns the
    largest true force (mN) until the guard latches, if it does."""
    kt = 1.5 * K
    rng = np.random.default_rng(seed)
    x = np.zeros(3)
    partner = x + wire_vector(300.0 * np.array([1.0, 0.3, 0.2]) / np.linalg.norm([1.0, 0.3, 0.2]), kt, L0)
    worst = 0.0
    for _ in range(steps):
        d = partner - x
        u = d / np.linalg.norm(d)
        reading = tension(d, kt, L0) + rng.normal(0.0, noise, 3)
        far = g.state[0]["far_end"] - x
        believed = far / np.linalg.norm(far) if g.state[0]["far_readings"] else reading / np.linalg.norm(reading)
        across = u - np.dot(u, believed) * believed
        if np.linalg.norm(across) < 1e-9:
            across = np.cross(believed, [0.0, 0.0, 1.0])
        x = x + g.filter(-10.0 * across / np.linalg.norm(across), reading, position_um=x)
        if g.stopped:
            break
        worst = max(worst, float(np.linalg.norm(tension(partner - x, kt, L0))))
        d = partner - x                                           # the partner's chord about this arm
        phi = 2.0 * np.arcsin(partner_step / (2.0 * np.hypot(d[0], d[1])))
        c, s = np.cos(phi), np.sin(phi)
        partner = x + np.array([c * d[0] - s * d[1], s * d[0] + c * d[1], d[2]])
    return worst


def test_a_partner_circling_at_its_step_limit_never_carries_the_force_past_the_limit():
    """3,000 steps of a partner at 20 um a step, this arm at 8 mN of noise (limit 400 mN, the
    whole room this arm's: ``share`` 1). Truthful guards, with and without averaging, hold and
    never latch. One told the partner moves a hundredth of that finds the other end farther
    from its average than that allows and latches (``jumped_reading``) before the force passes
    the limit; without that rule its average lagged the turning wire while it believed it
    sharp, and the force passed the limit."""
    kw = dict(noise_mN=8.0, max_step_um=10.0, reserve_mN=100.0, share=1.0)
    g_single, g_truthful, g_lied_to = guard(**kw), guard(partner_max_step_um=20.0, **kw), \
        guard(partner_max_step_um=0.2, **kw)
    single, truthful, lied_to = (_circling(g, 20.0) for g in (g_single, g_truthful, g_lied_to))
    limit = g_single.limit_mN
    assert single < limit and truthful < limit, (single, truthful)
    assert not g_single.stopped and not g_truthful.stopped
    assert g_lied_to.stopped and g_lied_to.reason == "jumped_reading" and lied_to < limit, lied_to


def test_partner_steps_widen_the_bound_by_that_many_partner_steps():
    """A caller that skipped cycles: the other arm moved 3 more times before the next reading."""
    on_time, late = (guard(noise_mN=NOISE, partner_max_step_um=2.0, direction_weight=0.5) for _ in range(2))
    _read(on_time, 1, np.array([100.0, 0.0, 0.0]))
    _read(late, 1, np.array([100.0, 0.0, 0.0]))
    late.partner_steps(3)
    _read(on_time, 1, np.array([100.0, 0.0, 0.0]))
    _read(late, 1, np.array([100.0, 0.0, 0.0]))
    # half the lag survives the second reading: 0.5 x 3 x (2 + 16.9854 x 2/3200) = 3.0159 um more
    assert late.direction_bound_um - on_time.direction_bound_um == pytest.approx(1.5 * 2.010616, abs=1e-5)


def test_a_weak_reading_keeps_the_averaged_direction():
    """16 readings of 100 mN along x, then one of 15 mN (within 2e = 20 mN: no direction of its
    own, and not averaged in). The average still bounds the direction within the chord of
    ``0.1/sqrt(16)`` = 0.025, so a 10 um step across the wire is predicted at
    ``15 + 1.5 x 69.3 x 0.0156 + 10 + 103.95 x 10 x 0.025 = 52.6`` mN, within the target
    ``25 + 0.5 (500 - 25) = 262.5`` mN: it passes whole. Without the average every step of a weak
    reading is taken as along the wire: ``25 + 103.95 x 10 t <= 262.5`` cuts it to t = 0.2285."""
    weak = np.array([15.0, 0.0, 0.0])
    across = np.array([0.0, 10.0, 0.0])
    averaging = guard(noise_mN=NOISE, partner_max_step_um=0.0)
    _read(averaging, 16, np.array([100.0, 0.0, 0.0]))
    assert np.array_equal(averaging.filter(across, weak, position_um=np.zeros(3)), across)
    assert averaging.direction_tilt == pytest.approx(_chord(0.025), rel=1e-9)
    single = guard(noise_mN=NOISE)
    _read(single, 16, np.array([100.0, 0.0, 0.0]))
    assert single.filter(across, weak, position_um=np.zeros(3)) == pytest.approx([0.0, 2.285, 0.0], abs=1e-3)
    # along the wire the average helps little: 25 + 103.95 x 10 t (1 + 0.025) <= 262.5, t = 0.2229
    away = averaging.filter(np.array([-10.0, 0.0, 0.0]), weak, position_um=np.zeros(3))
    assert away == pytest.approx([-2.229, 0.0, 0.0], abs=1e-3)


# -- a cut step on the stage's grid -----------------------------------------------------------

def test_a_cut_step_is_a_whole_number_of_stage_steps_that_is_itself_safe():
    """100 mN along x, no noise, the whole room this arm's: a 10 um step away from the other arm
    is allowed ``400 / 103.95 = 3.848`` um (the stiffest wire, 1.5 K). A 0.5 um stage would
    round that to 4.0 um (515.8 mN): the guard that knows its stage commands 3.5 um
    (463.8 mN) instead. Near the limit, where not one stage step is safe, no move."""
    force, away = np.array([100.0, 0.0, 0.0]), np.array([-10.0, 0.0, 0.0])
    continuous = guard(share=1.0).filter(away, force)
    assert continuous == pytest.approx([-400.0 / (1.5 * K), 0.0, 0.0], rel=1e-5)
    on_grid = guard(share=1.0, stage_resolution_um=0.5).filter(away, force)
    assert np.array_equal(on_grid, [-3.5, 0.0, 0.0])
    near = guard(share=1.0, stage_resolution_um=0.5).filter(away, np.array([495.0, 0.0, 0.0]))
    assert np.array_equal(near, np.zeros(3))


def test_a_grid_cut_never_exceeds_max_step_and_no_move_reports_a_zero_scale():
    """A stage step (0.5 um) longer than the guard's max_step (0.3 um): a cut step has no safe
    whole-step move within max_step, so it is no move, and the guard says it scaled by 0."""
    g = guard(share=1.0, stage_resolution_um=0.5, max_step_um=0.3)
    out = g.filter(np.array([-0.3, 0.0, 0.0]), np.array([480.0, 0.0, 0.0]))
    assert np.linalg.norm(out) <= 0.3
    assert np.array_equal(out, np.zeros(3)) and g.last_scale == 0.0
    # near the limit on a 0.5 um stage within max_step: no stage step is safe, scale 0
    h = guard(share=1.0, stage_resolution_um=0.5)
    assert np.array_equal(h.filter(np.array([-10.0, 0.0, 0.0]), np.array([495.0, 0.0, 0.0])), np.zeros(3))
    assert h.last_scale == 0.0


def test_an_uncut_step_is_judged_as_the_stage_will_make_it():
    """100 mN along x as above: a 3.8 um step is within the 3.848 um allowed, but a 0.5 um stage
    makes 4.0 um of it (515.8 mN with the stiffest wire): the guard that knows its stage cuts it
    to 3.5 um. On a continuous stage it passes as it is."""
    force, away = np.array([100.0, 0.0, 0.0]), np.array([-3.8, 0.0, 0.0])
    assert np.array_equal(guard(share=1.0).filter(away, force), away)
    assert np.array_equal(guard(share=1.0, stage_resolution_um=0.5).filter(away, force), [-3.5, 0.0, 0.0])
    # a step the stage rounds down passes as commanded (the stage makes 3.5 um of 3.7)
    ok = np.array([-3.7, 0.0, 0.0])
    assert np.array_equal(guard(share=1.0, stage_resolution_um=0.5).filter(ok, force), ok)


def test_a_grid_cut_of_a_slanted_step_keeps_the_predicted_force_within_the_target():
    """Random readings and steps, no noise (the reading's direction exact): every cut step is on
    the 0.5 um grid and the force the guard predicts for it (the stiffest wire for a rise, the
    softest for a fall) is within the target ``fn + share (limit - fn)``, share 1."""
    rng = np.random.default_rng(11)
    cuts = 0
    for _ in range(300):
        g = guard(share=1.0, stage_resolution_um=0.5)
        force = rng.normal(0.0, 150.0, 3)
        step = rng.normal(0.0, 6.0, 3)
        out = g.filter(step, force)
        if np.array_equal(out, step):
            continue
        cuts += 1
        assert np.allclose(out / 0.5, np.round(out / 0.5), atol=1e-9)
        fn = np.linalg.norm(force)
        rise = np.linalg.norm(tension(wire_vector(force, K, L0) - out, K, L0)) - fn
        rise *= 1.5 if rise > 0 else 0.5
        assert fn + rise <= max(fn, g.limit_mN) + 1e-6
    assert cuts > 50


# -- the slack probe: a suspected tare settled by moving towards the other arm ------------------

class _Bench:
    """This arm on a wire of ``stiffness`` to a far end at ``far`` (um); its sensor reads the
    wire's pull (mN) less a ``bias`` (a tare). ``move`` executes a step (a ``blocked`` stage
    does not, a ``reversed`` one the other way)."""

    def __init__(self, force_mN, stiffness=K, blocked=False, reversed_=False):
        self.k = stiffness
        self.x = np.zeros(3)
        self.far = wire_vector(np.asarray(force_mN, float), stiffness, L0)
        self.bias = np.zeros(3)
        self.blocked, self.reversed = blocked, reversed_

    def force(self):
        return tension(self.far - self.x, self.k, L0)

    def reading(self):
        return self.force() - self.bias

    def tare(self):
        self.bias = self.force()

    def move(self, step):
        if not self.blocked:
            self.x = self.x + (-1.0 if self.reversed else 1.0) * np.asarray(step)

    def run(self, g, planned, steps, far_step=np.zeros(3)):
        """``steps`` cycles of read -> guard -> move with the planner commanding ``planned``;
        the far end moves by ``far_step`` a cycle. The true forces (mN) after each move, until
        the guard latches."""
        peaks = []
        for _ in range(steps):
            if g.stopped:
                break
            self.move(g.filter(planned, self.reading(), position_um=self.x.copy()))
            self.far = self.far + far_step
            peaks.append(float(np.linalg.norm(self.force())))
        return peaks


def test_a_tared_taut_wire_turns_the_probe_against_the_pull_and_the_guard_latches():
    """Tared under 300 mN while the planner asks to lengthen the wire (a slack wire's
    re-tension): the probe moves towards the other arm instead, the reading pushes, and the
    guard latches; the true force only ever falls."""
    u = F / np.linalg.norm(F)
    b = _Bench(300.0 * u)
    g = guard(noise_mN=0.5)
    b.run(g, np.zeros(3), 3)
    b.tare()
    forces = b.run(g, -2.0 * u, 12)
    assert g.stopped and g.reason == "tared"
    assert max(forces) <= 300.0 + 1e-6
    assert float(np.dot(b.x, u)) >= 0.0                    # never away from the other arm


def test_a_slack_wire_drops_the_suspicion_and_the_arm_comes_back():
    """The other arm jumps 10 um closer (a real slack wire, read as zero): the guard suspects a
    tare, probes, finds the wire slack, drops the offset and brings the arm back to where it was
    (a planner that holds its arm still, as a done one does)."""
    u = F / np.linalg.norm(F)
    b = _Bench(300.0 * u)
    g = guard(noise_mN=0.5, stage_resolution_um=0.05)
    b.run(g, np.zeros(3), 3)
    b.far = b.far - 10.0 * u
    b.run(g, np.zeros(3), 1)
    assert np.linalg.norm(g.offset_mN) > 250.0 and g.probing
    b.run(g, np.zeros(3), 12)
    assert not np.any(g.offset_mN) and not g.probing and not g.stopped
    assert np.linalg.norm(b.x) <= 0.05 + 1e-9               # home, to a stage step


def test_a_tare_while_the_other_arm_pulls_away_is_found_before_the_limit():
    """Tared under 236 mN on a wire 1.4 times as stiff as told while the other arm backs away
    1.8 um a cycle and this arm's planner asks for 10 um steps away (the case that reached
    1,280 mN when a taut round was sized by the reading alone): each round is long enough to
    slacken the worst force, the tare is found and the force stays below the limit."""
    u = F / np.linalg.norm(F)
    b = _Bench(236.0 * u, stiffness=1.4 * K)
    g = guard(noise_mN=2.0, max_step_um=10.0)
    b.run(g, np.zeros(3), 3)
    b.tare()
    forces = b.run(g, -10.0 * u, 20, far_step=1.8 * u)
    assert g.stopped and g.reason == "tared"
    assert max(forces) < FM


def test_a_tare_while_the_other_arm_backs_away_as_fast_as_it_may_is_not_taken_for_slack():
    """Tared under 196 mN on a wire 1.42 times as stiff as told (5 mN of noise) while the other
    arm backs away each cycle by as much as its guard would let it (``partner_reach``, 2.4 um;
    the probe's first reach alone is 1.23 um): a round of that length alone would leave the
    reading at zero, as a slack wire's. Lengthened by the other arm's reach, it finds the tare at
    the first reading after its move; the arm never moves away from the other one."""
    from comanip.planners.guard import partner_reach
    u = F / np.linalg.norm(F)
    b = _Bench(196.0 * u, stiffness=1.42 * K)
    g = guard(noise_mN=5.0, max_step_um=10.0)
    reach = float(partner_reach(g.model[0]))
    assert 2.0 < reach < 3.0
    b.run(g, np.zeros(3), 3)
    b.tare()
    forces = b.run(g, np.zeros(3), 12, far_step=reach * u)
    assert g.stopped and g.reason == "tared"
    assert len(forces) == 2 and forces[0] < 196.0            # the probe's move, then the verdict
    assert float(np.dot(b.x, u)) >= 0.0


def test_a_stage_that_cannot_outrun_the_other_arm_keeps_the_plain_round():
    """A stage whose step is no more than the other arm's reach ahead (here 1 um against 2.4 um)
    cannot outrun it within three moves: its round keeps the plain length, one move, and the
    arm does not travel on towards the other one (the allowance would have sent it 16 mm on an
    arm of 2 mm steps against 4 mm of reach)."""
    from comanip.planners.guard import partner_reach
    u = F / np.linalg.norm(F)
    b = _Bench(300.0 * u)
    g = guard(noise_mN=0.5, max_step_um=1.0)
    assert partner_reach(g.model[0]) > 2.0
    b.run(g, np.zeros(3), 3)
    b.far = b.far - 10.0 * u                                 # the other arm comes 10 um closer: slack
    sent = 0.0
    for _ in range(6):
        out = g.filter(np.zeros(3), b.reading(), position_um=b.x.copy())
        sent += float(np.dot(out, u))
        b.move(out)
    first = 1.5 * (np.sqrt(2.0) * g.error_mN + 1.0) / g.stiffness_low
    assert float(g.state[0]["probe_reach"]) == 0.0
    assert float(g.state[0]["probe_length"]) == pytest.approx(first)
    assert not np.any(g.offset_mN) and not g.stopped        # found slack, dropped
    assert float(np.dot(b.x, u)) <= first + 1e-9            # never farther than the plain round


def test_a_reading_past_the_reserve_by_more_than_its_error_latches():
    """Two guarded arms keep the force within ``L = max_force - reserve``: a reading past ``L``
    by more than its error means the pair's bound failed (the other arm's sensor tared, no
    guard there), and the guard stops then rather than at ``max_force``. With no reserve the
    line is ``max_force`` itself."""
    u = F / np.linalg.norm(F)
    g = guard(reserve_mN=25.0, noise_mN=0.5)
    top = g.limit_mN + g.error_mN
    g.filter(np.zeros(3), (top - 0.5) * u)
    assert not g.stopped
    g.filter(np.zeros(3), (top + 0.5) * u)
    assert g.stopped and g.reason == "over_limit"
    plain = guard(noise_mN=0.5)
    plain.filter(np.zeros(3), (FM - 0.5) * u)
    assert not plain.stopped
    plain.filter(np.zeros(3), (FM + 0.5) * u)
    assert plain.stopped and plain.reason == "over_limit"


def test_a_fall_two_readings_errors_can_make_is_no_suspicion():
    g = guard(noise_mN=2.0)
    e = g.error_mN
    u = F / np.linalg.norm(F)
    g.filter(np.zeros(3), 2.5 * e * u, position_um=np.zeros(3))
    g.filter(np.zeros(3), 0.6 * e * u, position_um=np.zeros(3))    # fell 1.9 e: within 2 e
    assert not np.any(g.offset_mN) and not g.probing
    g.filter(np.zeros(3), 3.5 * e * u, position_um=np.zeros(3))
    g.filter(np.zeros(3), 0.4 * e * u, position_um=np.zeros(3))    # fell 3.1 e, to within e
    assert np.any(g.offset_mN) and g.probing


@pytest.mark.parametrize("stage", ["blocked", "reversed"])
def test_a_stage_that_does_not_make_the_probe_is_not_chased(stage):
    """A blocked stage never arrives: after its spare moves the round ends with the offset kept.
    A reversed one moves away: the probe never commands more than its round's length."""
    u = F / np.linalg.norm(F)
    b = _Bench(300.0 * u, blocked=stage == "blocked", reversed_=stage == "reversed")
    g = guard(noise_mN=0.5, max_step_um=5.0)
    b.run(g, np.zeros(3), 3)
    b.tare()
    sent = 0.0
    for _ in range(4):
        out = g.filter(np.zeros(3), b.reading(), position_um=b.x.copy())
        sent += float(np.dot(out, u))
        b.move(out)
    length = float(g.state[0]["probe_length"])
    assert 0.0 < sent <= length + 1e-9
    if stage == "blocked":
        b.run(g, np.zeros(3), 10)
        assert not g.probing and np.linalg.norm(g.offset_mN) > 250.0 and not g.stopped


@pytest.mark.parametrize("read_back", ["always", "lost", "one_in_7_lost"])
def test_a_suspicion_the_probe_cannot_settle_latches_unresolved_tare(read_back):
    """Tared under 300 mN on a blocked stage while the planner asks to lengthen the wire, each
    of those steps cut by the offset: the probe's rounds end at their spare moves with no
    verdict and begin again at the next cut step; with the read-back gone (for good once the
    probe began, or one cycle in seven) steps are cut with no read-back to probe by. The held
    steps count with no verdict between them, and after ``max_held_steps`` the guard latches
    ``unresolved_tare``: the run ends by itself, far below the limit (the worst force the
    guard takes, about 404 mN, is outside ``held_at_limit``'s band). The true force never
    rises."""
    u = F / np.linalg.norm(F)
    b = _Bench(300.0 * u, blocked=True)
    g = guard(noise_mN=0.5, max_step_um=5.0, max_held_steps=20)
    b.run(g, np.zeros(3), 3)
    b.tare()
    forces, cycles = [], 0
    while not g.stopped and cycles < 200:
        lost = (read_back == "lost" and cycles > 0) or (read_back == "one_in_7_lost" and cycles % 7 == 6)
        b.move(g.filter(-2.0 * u, b.reading(), position_um=None if lost else b.x.copy()))
        forces.append(float(np.linalg.norm(b.force())))
        cycles += 1
    assert g.stopped and g.reason == "unresolved_tare"
    assert 20 <= cycles <= 40
    assert max(forces) <= 300.0 + 1e-6


def test_only_the_steps_the_suspicion_cuts_count_towards_unresolved_tare():
    """At 100 mN with no read-back, the planner's 5 um lengthening steps are cut by the share
    rule whether or not a (here tiny) offset is suspected: the suspicion holds nothing back, and
    sixty such steps do not latch (each counted would have latched after twenty)."""
    u = F / np.linalg.norm(F)
    g = guard(noise_mN=0.5, max_step_um=5.0, max_held_steps=20)
    f = 100.0 * u
    g.filter(np.zeros(3), f)
    g.state[0]["offset"] = 1e-3 * u
    for _ in range(60):
        assert np.dot(g.filter(-5.0 * u, f), u) < 0.0        # cut, yet moving
    assert not g.stopped and int(g.state[0]["probe_held"]) == 0


def test_a_stage_that_moves_again_settles_the_suspicion_and_is_not_latched():
    """Read late each cycle, as an agent reads (``partner_steps(1)``: two moves of the other
    arm between readings), the other arm comes 10 um closer (slack) while this arm's stage is
    blocked for eight cycles, then moves again. The rounds that ended with no verdict count,
    but the round that arrives judges the wire slack, the count begins again and the arm comes
    home: no latch, and it never travels farther towards the other arm than a round (a round
    begun again sized for one of the other arm's moves a reading never arrived: it ran on
    1.7 mm in 400 cycles)."""
    u = F / np.linalg.norm(F)
    b = _Bench(300.0 * u)
    g = guard(noise_mN=0.5, max_step_um=5.0, max_held_steps=50)
    b.run(g, np.zeros(3), 3)
    b.far = b.far - 10.0 * u
    travel = 0.0
    for cycle in range(120):
        b.blocked = cycle < 8
        g.partner_steps(1)
        b.move(g.filter(-2.0 * u if cycle < 30 else np.zeros(3), b.reading(), position_um=b.x.copy()))
        travel = max(travel, float(np.dot(b.x, u)))
    assert not g.stopped, g.reason
    assert not np.any(g.offset_mN) and not g.probing and int(g.state[0]["probe_held"]) == 0
    assert travel < 20.0


def test_a_reading_that_puts_the_other_end_where_it_cannot_be_is_held_and_not_averaged_in():
    """Ten readings of 100 mN along x, the other arm moving at most 1 um a step; then one along
    y (a sensor whose zero moved: the other end would have jumped some 4,500 um): the arm is
    held (``jumped_reading``) and the average keeps the wire's direction, so that the next true
    reading is judged as before. Five in a row latch, as any fault."""
    g = guard(noise_mN=NOISE, partner_max_step_um=1.0)
    x = np.zeros(3)
    along, across = np.array([100.0, 0.0, 0.0]), np.array([0.0, 100.0, 0.0])
    for _ in range(10):
        g.filter(np.zeros(3), along, position_um=x)
    bound = g.direction_bound_um
    step = np.array([0.0, 0.5, 0.0])
    assert np.array_equal(g.filter(step, across, position_um=x), np.zeros(3))
    assert g.reason == "jumped_reading" and not g.stopped
    assert np.array_equal(g.filter(step, along, position_um=x), step) and g.reason == ""
    assert g.direction_bound_um < bound + 3.0                   # aged two steps, not restarted
    for _ in range(5):
        g.filter(step, across, position_um=x)
    assert g.stopped and g.reason == "jumped_reading"
