"""A safety guard usable around any planner (leader or follower): force limit and sensor faults.

The guard sits between a planner and its stage. Each step it is given the arm's
own force reading (mN, the wire's pull on that arm's gripper) and the increment
the planner commands (um), and returns the increment that is safe to execute:

* a sensor fault stops motion (a zero increment) and names the fault in
  :attr:`SafetyGuard.reason`: a NaN, an inf, a missing reading (``None``), a stale
  reading (a sequence number that did not advance), a saturated channel, a
  reading above the force limit (``max_force``, or ``L`` below plus the reading's error when
  that is lower: :func:`over_limit_at`). A reading above the limit or a saturated channel
  latches the guard (:attr:`stopped`); other faults latch after ``max_fault_steps``
  consecutive faulty steps, and clear if a good reading comes first.
* a step that the wire model says would carry the force past the limit is scaled
  down (or zeroed): the force after the step is predicted with :mod:`comanip.wire`
  from the current reading, assuming the other arm stays where it is; the limit is
  ``L = max_force - reserve_mN``; the prediction is made for the worst true force
  consistent with the reading (within ``e = margin_sigmas * sqrt(3) * noise_mN``, which
  also tilts the wire's direction by up to ``e/|F|``), and an arm may use only ``share`` of the room left below it:
  the predicted force may rise to ``|F| + share (L - |F|)``, never above ``max(L, |F|)``.
  With both arms guarded and ``share = 0.5`` their two rises add up to at most ``L``
  (to first order in the sideways motion), so the pair never passes the limit even
  though neither knows what the other does.
* an averaged direction (with ``partner_max_step_um``; off by default, on in the guards of
  :func:`comanip.episode.make_guard`): one reading's direction is uncertain by up to
  ``2e/|F|`` (0.8 rad for a raw Nano-43 at 100 mN), which cuts every sideways step. The guard
  keeps the other end's position (this arm's read-back plus the wire law's vector from the
  reading), averaged over its readings and carried through
  this arm's own moves by the read-back, with a bound of its error across the wire: each
  reading's in um at its own force (``|d| e/|F|``), its random part shrinking as readings are
  averaged (about ``1/sqrt(n)``), its systematic part (``systematic_noise_mN``: a bias, an
  undithered sensor's rounding) not, and the whole growing every step by the most the other
  arm may have moved since (``partner_max_step_um``, its stage's rounding included). Where
  that bound gives a tighter direction than the reading's own, the step's stretch is taken
  along the averaged direction within it (:func:`track_direction`,
  :func:`averaged_direction`); a strong reading that does not fit the average puts the other
  end farther than it can have moved: the arm is held (``"jumped_reading"``, a fault like the
  others: it latches after ``max_fault_steps`` in a row) and the reading is not averaged in
  (a tared sensor's first readings point anywhere); no
  read-back, or a suspected offset, keeps the single reading's rule. The force's size is
  still the reading's, within ``e``. (Even one reading's bound is then the chord of the cone
  its error allows, about ``e/|F|``, half the ``2e/|F|`` of the single reading's rule, which
  bounds the chord for any error vector, along the wire included.)
* a bad increment (wrong shape, NaN, inf) becomes a zero increment (reason
  ``"bad_step"``); one longer than ``max_step_um`` is scaled to it (no jumps).
* a stiffness known only roughly: the true stiffness may be up to ``1 + stiffness_margin``
  times the one the guard is told, or that much less (0.5: 0.67-1.5x), and every predicted
  rise of the force is made for the stiffest wire of that range.
* a stray tare (``tare_watch``, on by default): a reading that falls by more than two
  readings' errors can explain (``2e``) to near zero (within ``e``, or to ``tare_fraction`` of
  what it was), or turns against the last pull (a wire never pushes), is not taken for a slack
  wire on its word: a sensor tared under load (a stray ``BIAS`` command to a Net F/T box,
  which accepts it from any host) reads the same. The guard keeps the force it read before
  (with an offset already suspected: their sum, so that a second tare adds to the first), plus
  what this arm's own move may have added on the stiffest wire, plus what the other arm's
  guard may have let its move add (``share`` of the room left below ``L``), as a *suspected
  offset* (:attr:`SafetyGuard.offset_mN`): the force is then ``|reading + offset|``, never
  less than the reading, and a step's stretch is taken for the worst direction between the
  reading and the offset (their sum lies in the cone they span). The *slack probe* settles it
  (:attr:`SafetyGuard.probing`): in the planner's stead the arm moves towards the other one
  along the averaged far end (else the worst force, reading plus offset), by
  :data:`PROBE_REACH` ``d/K_low`` (``d`` = :func:`change_threshold`, at least one stage step),
  judged by its read-back. It begins at the suspicion, and again whenever the offset would cut
  the planner's step; each round is lengthened by what the other arm's moves meanwhile may
  undo (:func:`partner_reach`: a tared taut wire, the other arm backing away as fast as the
  probe comes, reads zero as a slack one does), and a fall the planner's own move towards the
  other arm explains, less that, is no suspicion. Shortening the wire can only lower a taut
  wire's force, so the probe is safe whatever the truth. A taut, tared wire's reading turns
  against the pull by ``K d`` of the move (a wire that pushes: the guard latches, reason
  ``"tared"``); a slack wire's stays at zero (the offset is dropped and the arm is brought
  back to where the probe began, each move judged as a planner's step, while the wire reads
  slack or its planner holds it still). A wire the other arm pulled taut meanwhile begins
  another round, long enough to slacken the reading plus the force read before the fall
  (``(|F| + |F_before|)/K_low``), up to :data:`PROBE_ROUNDS` (a wire still taut then is one
  the other arm keeps taut, by what its own sensor reads: the offset is dropped); a round its
  stage cannot finish leaves the suspicion as it stands, to be probed again at the next step
  it cuts. The offset also shrinks when this arm's own planner lengthens the wire along the
  last pull by enough to raise a taut wire's force by ``2d`` and the reading stays at zero. (A
  partner faster than :func:`partner_reach` allows, or one this arm's stage cannot outrun,
  that moves away exactly as far as the probe comes towards it would fool the probe; so would
  a tare in the very cycle a wire within ``2e`` of zero is pulled taut: to this arm that is a
  slack wire's re-tension.)
* an arm pressed against the limit: with ``max_held_steps`` set, the guard latches
  (reason ``"held_at_limit"``) once it has had to cut the commanded step, with the
  worst true force at or above ``held_fraction`` of ``L``, that many steps in a row. The
  force prediction lets the force approach the limit only step by step, so an arm whose
  partner has stopped yielding (a crashed program, an obstacle) would otherwise creep
  towards the limit for ever; its own force reading is all it needs to tell. Off by
  default. With it, a suspected tare that the slack probe cannot settle latches too
  (``"unresolved_tare"``), after that many steps held with no verdict: the moves of rounds
  that ended at their spare moves (a blocked stage, one at its travel) and the steps that
  only the offset cut, with no read-back to probe by.

Forces in mN, lengths in um, stiffness in mN/um. The rules are compiled kernels on a
:data:`GUARD_MODEL` and a :data:`GUARD_STATE` record (:func:`guard_filter`,
:func:`reading_fault`, :func:`predicted_force_norm`, :func:`track_offset`,
:func:`track_direction`); :class:`SafetyGuard` holds one of each and turns any input
(``None``, a wrong shape, text) into what the kernels take.
"""

from __future__ import annotations

import math

import numpy as np

from comanip import vec3
from comanip.jit import kernel, records
from comanip.planners._inputs import PlannerInputError, positive
from comanip.planners.grid import as_made, grid_move
from comanip.wire import tension3, wire_vector3

__all__ = ["SafetyGuard", "FAULT_REASONS", "GUARD_MODEL", "GUARD_STATE", "guard_filter", "reading_fault",
           "predicted_force_norm", "predicted_force_norm_along", "track_direction", "averaged_direction", "far_bound",
           "guard_model", "reason_text"]

#: Every reason the guard can give for holding or stopping an arm.
FAULT_REASONS = ("missing_reading", "nan_reading", "inf_reading", "bad_reading", "stale_reading",
                 "saturated", "over_limit", "bad_step", "held_at_limit", "tared", "jumped_reading",
                 "unresolved_tare")
#: The state's ``reason`` codes: 0 for none, else 1 + the index in FAULT_REASONS.
(NO_FAULT, MISSING_READING, NAN_READING, INF_READING, BAD_READING, STALE_READING, SATURATED, OVER_LIMIT,
 BAD_STEP, HELD_AT_LIMIT, TARED, JUMPED_READING, UNRESOLVED_TARE) = range(13)


def reason_text(code: int) -> str:
    """The reason of a ``reason`` code ("" for none)."""
    return FAULT_REASONS[code - 1] if code else ""


#: What the guard is told and tuned by (mN, um, mN/um); see :class:`SafetyGuard`.
GUARD_MODEL = np.dtype([
    ("stiffness", "f8"), ("natural_length", "f8"), ("max_force", "f8"), ("reserve", "f8"), ("noise", "f8"),
    ("margin_sigmas", "f8"), ("saturation", "f8"), ("max_step", "f8"),   # max_step 0: none
    ("max_fault_steps", "i8"), ("max_held_steps", "i8"),                 # max_held_steps 0: no latch
    ("held_fraction", "f8"), ("share", "f8"), ("stiffness_margin", "f8"), ("tare_watch", "?"),
    ("tare_fraction", "f8"),
    ("stiffness_high", "f8"), ("stiffness_low", "f8"),   # mN/um: the stiffest and the softest wire believed
    ("error", "f8"),                                     # mN: margin_sigmas sqrt(3) noise
    ("limit", "f8"),                                     # mN: max_force - reserve
    ("averaging", "?"),                                  # the averaged direction is on
    ("partner_step", "f8"),                              # um: the other arm's largest move a step
    ("direction_weight", "f8"),                          # the newest reading's share; 0: the tightest
    ("random_error", "f8"), ("systematic_error", "f8"),  # mN: the parts of `error` that do / do not average
    ("stage_resolution", "f8"),                          # um: this arm's stage's grid; 0: continuous
])

#: What the guard remembers from step to step.
GUARD_STATE = np.dtype([
    ("reason", "i8"), ("stopped", "?"), ("faults_in_row", "i8"), ("held_in_row", "i8"),
    ("has_last_sequence", "?"), ("last_sequence", "i8"),
    ("offset", "f8", 3),                                  # mN: force the sensor may have lost to a tare
    ("prev_reading", "f8", 3), ("has_prev_reading", "?"), # mN: the last good reading, as read
    ("prev_position", "f8", 3), ("has_prev_position", "?"),  # um: this arm's position then
    # The slack probe (tare_watch): towards the other arm along `probe_dir` (a unit vector), by
    # `probe_length` um from `probe_from` (this arm's read-back when it began), `probe_steps`
    # moves so far, `probe_rounds` rounds begun.
    ("probing", "?"), ("probe_dir", "f8", 3), ("probe_from", "f8", 3), ("probe_length", "f8"),
    ("probe_steps", "i8"), ("probe_rounds", "i8"), ("probe_sent", "f8"),   # um commanded this round
    # The round must shorten the wire by `probe_need` um net of what the other arm may have
    # lengthened it by its `probe_partner` moves since, within `probe_cap` moves.
    ("probe_need", "f8"), ("probe_partner", "i8"), ("probe_cap", "i8"),
    ("probe_reach", "f8"),                                # um: the other arm's undo a move
    ("returning", "?"), ("probe_home", "f8", 3),          # back to where the probe began (um)
    ("probe_lost", "f8"),                                 # mN: the force read just before the fall
    ("probe_held", "i8"),                                 # steps held by a suspicion with no verdict
    ("last_out", "f8", 3),                                # um: the increment let through last
    ("holds", "i8"), ("scaled", "i8"), ("last_scale", "f8"),
    # The averaged direction: the other end's position (um, this arm's frame) and the bound
    # of its error across the wire, in parts (um): the other arm's moves since, the systematic
    # reading error, the random one (squared); the along-wire error (um).
    ("far_end", "f8", 3), ("far_readings", "i8"), ("far_steps", "i8"),
    # The other arm's moves between this arm's last two readings: one a step, and those a
    # caller adds (``partner_extra``, SafetyGuard.partner_steps, counted at the next reading).
    ("far_moves", "i8"), ("partner_extra", "i8"),
    ("far_lag", "f8"), ("far_systematic", "f8"), ("far_random2", "f8"), ("far_along", "f8"),
    ("far_position", "f8", 3),                           # um: this arm's position at the last update
    ("far_tilt", "f8"),                                  # the direction error used last step (-1: none)
])


@kernel
def _nonzero(v):
    """Whether any component of ``v`` is nonzero."""
    return v[0] != 0.0 or v[1] != 0.0 or v[2] != 0.0


@kernel
def saturated(model, force):
    """Whether a finite channel of ``force`` (mN) is at the saturation level (never when it is 0)."""
    if model.saturation <= 0:
        return False
    for i in range(3):
        if math.isfinite(force[i]) and abs(force[i]) >= model.saturation - 1e-9:
            return True
    return False


@kernel
def reading_fault(model, state, force, has_sequence, sequence, update):
    """The fault code of a reading (mN, a 3-tuple; NaN where missing), 0 for none.

    A missing, NaN or inf reading; a sequence number that did not advance (stale); a
    saturated channel; a reading above the force limit (:func:`over_limit_at`). ``update``
    records the sequence.
    """
    nans = 0
    for i in range(3):
        if math.isnan(force[i]):
            nans += 1
    if nans == 3:
        return MISSING_READING
    if nans > 0:
        return NAN_READING
    for i in range(3):
        if math.isinf(force[i]):
            return INF_READING
    if has_sequence:
        if state.has_last_sequence and sequence <= state.last_sequence:
            return STALE_READING
        if update:
            state.has_last_sequence = True
            state.last_sequence = sequence
    if saturated(model, force):
        return SATURATED
    top = over_limit_at(model)
    if not max(abs(force[0]), abs(force[1]), abs(force[2])) <= top:   # cheap first: no overflow
        return OVER_LIMIT
    if vec3.norm(force) > top:
        return OVER_LIMIT
    return NO_FAULT


@kernel
def over_limit_at(model):
    """The reading (mN) above which the guard latches ``over_limit``: ``max_force``, or the
    limit ``L = max_force - reserve`` plus the reading's error (``e``, or 1 mN) when that is
    lower, with ``share`` at most 1/2. Two such guarded arms keep the true force within ``L``
    (each takes ``share`` of the room below it), so a reading past ``L`` by more than its error
    means the pair's bound no longer holds: the other arm's guard does not see the wire's force
    (a tared sensor, no guard) or the wire is stiffer than the stiffness margin allows. The
    reserve is then what is left to stop in."""
    if model.share > 0.5:                                 # the pair's bound needs share <= 1/2
        return model.max_force
    return min(model.max_force, model.limit + _near(model))


@kernel
def largest_component(v, a, b, two):
    """The largest ``v · u`` over unit vectors ``u`` in the cone of ``a`` (and ``b`` when
    ``two``: the arc between them)."""
    best = vec3.dot(v, a)
    if two:
        best = max(best, vec3.dot(v, b))
        c = vec3.dot(a, b)
        if c <= -1.0 + 1e-9:                      # opposite: the arc between them is any way round
            return vec3.norm(v)
        if c < 1.0 - 1e-12:                       # two distinct directions: v's projection on their plane
            va, vb = vec3.dot(v, a), vec3.dot(v, b)
            alpha = (va - c * vb) / (1.0 - c * c)  # v's plane part = alpha a + beta b
            beta = (vb - c * va) / (1.0 - c * c)
            if alpha >= 0 and beta >= 0:
                best = max(best, math.sqrt(max(alpha * va + beta * vb, 0.0)))
    return best


@kernel
def predicted_force_norm(model, force, step, offset):
    """The largest ``|F|`` (mN) after this arm moves by ``step`` (um), the other arm still.

    By the wire law from the reading, its rise (or fall) taken for the stiffest (or softest)
    wire of the ``stiffness_margin`` range, plus the reading's error ``e`` and what the
    direction's error does to the step's stretch (``K |step| min(1, 2e/|F|)``: the chord between
    the reading's direction and the true one, the angle being at most about ``e/|F|``). A reading
    within ``e`` (or 1 mN) has no reliable direction: then ``|F| + e + K |step|`` (the wire
    can be no longer than ``l0 + (|F| + e)/K``; the step lengthens it by at most ``|step|``).

    With a suspected ``offset`` (mN, nonzero) the force is ``F + offset``, at least ``|F|``,
    and the wire points somewhere between the reading and the offset (their sum lies in the
    cone they span): the step's stretch is taken for the worst direction of that cone.
    """
    return predicted_force_norm_along(model, force, step, offset, (0.0, 0.0, 0.0), -1.0)


@kernel
def _finite(has, v):
    """Whether ``v`` is given (``has``) and its three components are finite."""
    return has and math.isfinite(v[0]) and math.isfinite(v[1]) and math.isfinite(v[2])


@kernel
def _near(model):
    """The size (mN) a reading must not pass to be read as zero: ``e``, or 1 mN."""
    return max(1.0, model.error)


@kernel
def _weak(force_norm_mN, error_mN):
    """Whether a reading of ``force_norm_mN`` is within ``2e`` (``error_mN``) of zero, or 1 mN:
    it then has no direction of its own."""
    return force_norm_mN <= max(1.0, 2.0 * error_mN)


@kernel
def predicted_force_norm_along(model, force, step, offset, direction, tilt):
    """:func:`predicted_force_norm` with the wire along ``direction`` (a unit 3-tuple) within a
    chord of ``tilt`` (>= 0) of the true one, in place of the reading's own direction within
    ``min(1, 2e/|F|)``: the averaged direction of :func:`track_direction`. A ``tilt`` below 0
    or a suspected offset: :func:`predicted_force_norm`'s rule (for a reading within ``2e``:
    every step taken as along the wire).
    The force's size is still the reading's, within ``e``."""
    m = model
    fn = vec3.norm(force)
    e = m.error
    sn = vec3.norm(step)
    k_high = m.stiffness_high
    if _nonzero(offset):
        worst = max(fn, vec3.norm(vec3.add(force, offset)))
        no = vec3.norm(offset)
        a = (offset[0] / no, offset[1] / no, offset[2] / no)
        two = not _weak(fn, e)
        b = (force[0] / fn, force[1] / fn, force[2] / fn) if two else a
        stretch = largest_component(vec3.neg(step), a, b, two)
        # Above the limit, a step that shortens the wire for every direction of the cone (the only
        # way down) is credited the softest wire's fall, so that it is not held; below it a fall
        # is not counted on (a suspected offset has no reliable geometry).
        if stretch > 0:
            change = k_high * stretch
        else:
            change = m.stiffness_low * stretch if worst >= m.limit else 0.0
        return max(worst + change, 0.0) + e + k_high * sn * min(1.0, 2.0 * e / max(worst, 1e-9))
    if tilt < 0 and _weak(fn, e):
        return fn + e + k_high * sn
    if tilt >= 0:
        d = vec3.scale(direction, fn / m.stiffness + m.natural_length)
    else:
        d = wire_vector3(force, m.stiffness, m.natural_length)
        tilt = min(1.0, 2.0 * e / fn)
    rise = vec3.norm(tension3(vec3.sub(d, step), m.stiffness, m.natural_length)) - fn
    rise *= (k_high if rise > 0 else m.stiffness_low) / m.stiffness   # the worst wire of the range
    return fn + rise + e + k_high * sn * tilt


@kernel
def _gain(lag, systematic, random2, reading_systematic, reading_random):
    """The newest reading's share ``g`` of the average that makes the averaged bound
    ``(1-g)(lag + systematic) + g reading_systematic + sqrt((1-g)^2 random2 + g^2 reading_random^2)``
    (um) smallest, ``g`` in [0, 1]: the bound is convex in ``g``, and its slope is zero where the
    point ``((1-g) rho, g b)`` of the segment from ``(rho, 0)`` to ``(0, b)`` sees the segment at
    the angle whose cosine is ``c / D`` (``c`` the linear parts' fall per unit ``g``, ``D`` the
    segment's length)."""
    rho2, b2 = random2, reading_random * reading_random
    c = lag + systematic - reading_systematic
    d2 = rho2 + b2
    if d2 <= 1e-24:
        return 1.0 if c > 0 else 0.0
    dd = math.sqrt(d2)
    if c >= reading_random:
        return 1.0
    if c <= -math.sqrt(rho2):
        return 0.0
    g0 = rho2 / d2                                        # the segment's point nearest the origin
    h0 = math.sqrt(rho2) * reading_random / dd            # its distance
    g = g0 + h0 * c / (dd * math.sqrt(max(d2 - c * c, 1e-300)))
    return min(max(g, 0.0), 1.0)


@kernel
def far_bound(state):
    """The averaged other end's error bound across the wire (um): the other arm's moves since,
    the systematic reading error, and the random one (their squares' root)."""
    return state.far_lag + state.far_systematic + math.sqrt(state.far_random2)


@kernel
def track_direction(model, state, reading, has_position, position):
    """Update the averaged position of the other end of the wire (um, this arm's frame) from a
    good ``reading`` (mN) taken at this arm's read-back ``position`` (um); the bound of its
    error across the wire grows by the other arm's largest move each step since the last.

    A reading's other end is ``position + d`` (``d`` the wire law's vector from the reading):
    across the wire it is off by ``|d| n/|F|`` (``n`` the part of the reading's error across
    the wire, at most ``e``): so ``|d| e_r/|F|`` of random and ``|d| e_s/|F|`` of systematic
    error (um, at that reading's own force); along the wire by at most ``|d| (1 - cos)`` of
    the tilt plus the length the force's error and the stiffness range leave open. The average
    ``sum g_i p_i`` (shares ``g_i`` summing to 1) is then off across the wire by at most
    ``sum g_i lag_i + sum g_i sys_i + sqrt(sum g_i^2 rand_i^2)`` (the random parts add as
    independent errors), plus the along-wire errors turned across it by the moves since (at
    most their sum over ``l0``). This arm's own moves do not enter the position of the other
    end: it is carried by the read-back. No read-back restarts it. A reading within ``e`` (or
    1 mN) has no direction, and one taken while a tare is suspected no trusted one: they only
    age it. A reading that does not fit the average (farther from it than both bounds allow) is
    not averaged in, and the function returns True (the caller holds the arm:
    ``jumped_reading``)."""
    m, s = model, state
    steps = s.far_steps
    s.far_steps = 0
    if not _finite(has_position, position):
        s.far_readings = 0
        return False
    if s.far_readings > 0:
        moved = vec3.norm(vec3.sub(position, vec3.load(s.far_position)))
        partner = steps * m.partner_step
        s.far_lag += partner + s.far_along * (moved + partner) / m.natural_length
    vec3.store(s.far_position, position)
    fn = vec3.norm(reading)
    e = m.error
    if _weak(fn, e) or _nonzero(vec3.load(s.offset)):
        return False
    length = m.natural_length + fn / m.stiffness          # um, |d| of this reading
    p = vec3.add(position, wire_vector3(reading, m.stiffness, m.natural_length))
    b_r = length * m.random_error / fn                    # um across the wire, at this reading's force
    b_s = length * m.systematic_error / fn
    x = min(1.0, e / fn)
    stretch = max((fn + e) / m.stiffness_low - fn / m.stiffness, fn / m.stiffness - max(fn - e, 0.0) / m.stiffness_high)
    along = length * x * x / (1.0 + math.sqrt(1.0 - x * x)) + stretch    # |d| (1 - cos) + the length's
    g = 1.0
    if s.far_readings > 0:
        mean = vec3.load(s.far_end)
        bound = far_bound(s) + s.far_along
        if vec3.norm(vec3.sub(p, mean)) <= bound + b_r + b_s + along:    # it fits: averaged in
            if m.direction_weight > 0:
                g = m.direction_weight
            else:
                g = _gain(s.far_lag, s.far_systematic, s.far_random2, b_s, b_r)
        else:
            return True                                   # the other end cannot have jumped there
    if g >= 1.0:
        vec3.store(s.far_end, p)
        s.far_readings = 1
        s.far_lag, s.far_systematic, s.far_random2, s.far_along = 0.0, b_s, b_r * b_r, along
        return False
    h = 1.0 - g
    vec3.store(s.far_end, vec3.add(vec3.scale(vec3.load(s.far_end), h), vec3.scale(p, g)))
    s.far_readings += 1
    s.far_lag *= h
    s.far_systematic = h * s.far_systematic + g * b_s
    s.far_random2 = h * h * s.far_random2 + g * g * b_r * b_r
    s.far_along = h * s.far_along + g * along
    return False


@kernel
def averaged_direction(model, state, force, has_position, position):
    """``(direction, tilt)``: the wire's direction from the averaged other end (a unit 3-tuple)
    and the chord (>= 0) within which it holds the true one, when that is tighter than the
    reading's own ``min(1, 2e/|F|)`` (a reading within ``2e``, or 1 mN, has no direction of
    its own: then any chord below 1 is); else ``tilt`` -1 (the reading's own rule). A weak
    reading of a wire near slack does not tell where the other end went, but the average of
    the strong ones before it still does, within its bound.

    With the other end's error across the wire at most ``r`` and the end at ``a`` from this
    arm, the sine of the angle to the true direction is at most ``r/|a|``: the chord is at most
    ``sqrt(2 - 2 sqrt(1 - (r/|a|)^2))``."""
    m, s = model, state
    zero = (0.0, 0.0, 0.0)
    if not m.averaging or s.far_readings == 0 or not has_position:
        return zero, -1.0
    fn = vec3.norm(force)
    a = vec3.sub(vec3.load(s.far_end), position)
    na = vec3.norm(a)
    r = far_bound(s)
    if not na > 2.0 * r:
        return zero, -1.0
    x = r / na
    tilt = x * math.sqrt(2.0 / (1.0 + math.sqrt(1.0 - x * x)))     # sqrt(2 - 2 cos), no cancellation
    own = 1.0 if _weak(fn, m.error) else 2.0 * m.error / fn    # a weak reading has no direction
    if tilt >= own:
        return zero, -1.0
    return (a[0] / na, a[1] / na, a[2] / na), tilt


#: Rounds of the slack probe: a wire found taut at the end of one (the other arm pulled it taut
#: meanwhile) begins another, long enough to slacken it, up to this many in all; a wire still
#: taut then is one the other arm keeps taut, and the offset is dropped.
PROBE_ROUNDS = 3
#: The first round's length, in :func:`change_threshold` over the softest wire's stiffness: a
#: taut, tared wire then turns the reading against the pull by this many thresholds at least.
PROBE_REACH = 1.5
#: Moves a round may take beyond the ones its length needs (a stage that misses steps, a
#: grid that makes a shorter move); then the suspicion is kept as it stands.
PROBE_SPARE_MOVES = 5
#: Moves within which a round must outrun what the other arm may undo meanwhile, else it keeps
#: its plain length (a stage no faster than the other arm's reach).
PROBE_OUTRUN_MOVES = 3


@kernel
def change_threshold(model):
    """The least change of a reading (mN) that the errors of two readings cannot make
    together: ``sqrt(2) e + 1``."""
    return math.sqrt(2.0) * model.error + 1.0


@kernel
def _first_reach(model):
    """The slack probe's first round (um): :data:`PROBE_REACH` thresholds on the softest wire."""
    return PROBE_REACH * change_threshold(model) / model.stiffness_low


@kernel
def partner_reach(model):
    """The most (um) one move of the other arm may lengthen a wire whose force this arm's sensor
    lost to a tare, while the reading stays at zero: the other arm's guard sees that force, ``H``,
    and lets a move raise it by at most ``share`` of the room left, ``share (L - H)``, on the
    stiffest wire; its stage moves at most ``partner_max_step_um`` (when known). Only forces the
    reserve cannot take are sought: with ``H`` hidden, this arm's guard lets its reading rise to
    ``L`` at most, the true force to ``L + H``, so ``H <= reserve - e`` carries it past no
    ``max_force`` even once the other arm has stopped. Hence ``share (L - H_min) / K_high`` with
    ``H_min = reserve - e`` (none when ``e`` exceeds the reserve)."""
    m = model
    hidden = max(m.reserve - m.error, 0.0)
    reach = m.share * max(m.limit - hidden, 0.0) / m.stiffness_high
    return min(reach, m.partner_step) if m.averaging else reach


@kernel
def _partner_moves(model, state):
    """The other arm's moves since this arm's last reading, at least one: one a step and those
    a caller counts (one that reads after the other arm's move counts two,
    :meth:`SafetyGuard.partner_steps`), over the last interval between readings; with the
    averaged direction, those it counts since the reading it last took in, if more."""
    return max(state.far_steps if model.averaging else 0, state.far_moves, 1)


@kernel
def _begin_probe(model, state, pull, position, length):
    """Begin a round of the slack probe: ``length`` um towards the other arm along ``pull`` (a
    unit vector) from this arm's read-back ``position`` (um), net of what the other arm may
    undo meanwhile (:func:`partner_reach` a move of its own): the round is lengthened by that
    for each move it takes. A stage that cannot outrun the other arm within
    :data:`PROBE_OUTRUN_MOVES` moves (its step no more than the reach ahead) keeps the plain round:
    its verdict can then be undone, as before."""
    m, s = model, state
    need = max(length, m.stage_resolution)
    reach = partner_reach(m)
    ahead = _partner_moves(m, s) * reach                  # um it may undo a move of this arm's
    moves = 1
    if m.max_step > 0.0:
        if m.max_step * PROBE_OUTRUN_MOVES <= need + PROBE_OUTRUN_MOVES * ahead:
            reach = ahead = 0.0                           # it cannot outrun the other arm
        else:
            moves = int(math.ceil(need / (m.max_step - ahead)))
    s.probing = True
    vec3.store(s.probe_dir, pull)
    vec3.store(s.probe_from, position)
    s.probe_need = need
    s.probe_reach = reach
    s.probe_length = need + moves * ahead
    s.probe_partner = 0
    planned = int(math.ceil(s.probe_length / m.max_step)) if m.max_step > 0.0 else 1
    s.probe_cap = PROBE_SPARE_MOVES + planned
    s.probe_steps = 0
    s.probe_sent = 0.0


@kernel
def _probe_pull(model, state, worst, position):
    """The direction (a unit vector) the slack probe moves along: towards the averaged other end
    of the wire (:func:`track_direction`) when there is one, as the wire was before the reading
    fell (a tared reading's direction is not the wire's), when its bound leaves the direction
    within 30 degrees; else along ``worst`` (mN, the worst force: the reading plus the
    offset), or the offset's own direction when the reading cancels it."""
    s = state
    if model.averaging and s.far_readings > 0:
        a = vec3.sub(vec3.load(s.far_end), position)
        na = vec3.norm(a)
        if na > 2.0 * far_bound(s):                       # as averaged_direction: within 30 deg
            return (a[0] / na, a[1] / na, a[2] / na)
    nw = vec3.norm(worst)
    if nw > 1e-9:
        return (worst[0] / nw, worst[1] / nw, worst[2] / nw)
    o = vec3.load(s.offset)                               # a reading that cancels the offset
    no = vec3.norm(o)
    return (o[0] / no, o[1] / no, o[2] / no)


@kernel
def _start_probe(model, state, pull, position):
    """Begin the slack probe's first round along ``pull`` from ``position`` (um), where it will
    come back to once a slack wire lets it."""
    s = state
    s.probe_rounds = 0
    s.returning = False
    vec3.store(s.probe_home, position)
    _begin_probe(model, s, pull, position, _first_reach(model))


@kernel
def _judge_probe(model, state, reading, seen, position):
    """The slack probe's verdict from a good ``reading`` (mN) at this arm's read-back
    ``position`` (um; ``seen`` false: none). A reading against the probe's pull by more than
    :func:`change_threshold` is a wire that pushes: the sensor has lost force to a tare, and the
    guard latches (``tared``). Once the read-back has come the round's length towards the other
    arm, and its net of what the other arm's moves since may have undone (``probe_partner``
    moves of ``probe_reach``; short of it the round goes on, within its moves), a reading within
    ``e`` (or 1 mN) of zero is a slack wire (a taut one would now push):
    the offset is dropped and the arm goes back (``returning``); a taut reading (the other arm
    pulled the wire taut meanwhile) begins a round long enough to slacken, on the softest wire,
    the reading plus the force read just before the fall (``probe_lost``: a tared wire's force
    is at most about their sum). A wire still taut after :data:`PROBE_ROUNDS` rounds is one the
    other arm keeps taut, by the force its own sensor reads: the offset is dropped. A round the
    stage does not finish within its moves leaves the suspicion as it stands."""
    m, s = model, state
    u = vec3.load(s.probe_dir)
    if vec3.dot(reading, u) < -change_threshold(m):
        s.probing = False
        s.stopped = True
        s.reason = TARED
        return
    if seen:
        shortened = vec3.dot(vec3.sub(position, vec3.load(s.probe_from)), u)
        tolerance = m.stage_resolution if m.stage_resolution > 0.0 else 1e-9 * s.probe_length
        undone = s.probe_partner * s.probe_reach          # um the other arm may have lengthened it
        arrived = shortened >= s.probe_length - tolerance
        if arrived and shortened - undone < s.probe_need - tolerance:
            # The other arm may have undone the round: it goes on by as much (within its moves).
            s.probe_length = max(s.probe_length, s.probe_need + undone + s.probe_reach)
        elif arrived:
            s.probe_held = 0                              # a verdict: the suspicion was not stuck
            fn = vec3.norm(reading)
            if fn <= _near(m):
                vec3.store(s.offset, (0.0, 0.0, 0.0))
                s.probing = False
                s.returning = True                        # a slack wire: back to where it began
            elif s.probe_rounds + 1 < PROBE_ROUNDS:
                s.probe_rounds += 1
                _begin_probe(m, s, u, position, max((fn + s.probe_lost) / m.stiffness_low, _first_reach(m)))
            else:                                         # the other arm keeps the wire taut
                vec3.store(s.offset, (0.0, 0.0, 0.0))
                s.probing = False
            return
    if s.probe_steps >= s.probe_cap:
        s.probing = False
        _count_unresolved(m, s, s.probe_steps)            # a round with no verdict held the arm


@kernel
def probe_move(model, state, position):
    """The slack probe's next move (um): the rest of the round's length towards the other arm
    (at least one stage step, at most ``max_step``), on the stage's grid; never more in all
    than the round's length (a stage that moves the other way, or not at all, is not chased).
    Shortening the wire along its last pull can only lower a taut wire's force."""
    m, s = model, state
    u = vec3.load(s.probe_dir)
    s.probe_steps += 1
    rest = min(s.probe_length - vec3.dot(vec3.sub(position, vec3.load(s.probe_from)), u),
               s.probe_length - s.probe_sent)
    q = m.stage_resolution
    if rest <= 1e-9 * s.probe_length:
        return (0.0, 0.0, 0.0)
    length = max(rest, q)
    if m.max_step > 0.0:
        length = min(length, m.max_step)
    move = vec3.scale(u, length)
    if q > 0.0:
        move = grid_move(move, u, q, max(length, q) if m.max_step <= 0.0 else min(max(length, q), m.max_step))
    s.probe_sent += vec3.dot(move, u)
    return move


@kernel
def track_offset(model, state, reading, has_position, position):
    """Update the suspected offset from a good ``reading`` (mN); returns how much more force
    (mN, >= 0) than the reading the wire may carry: ``|reading + offset| - |reading|``. A
    suspicion begins the slack probe (:func:`probe_move`, judged by :func:`_judge_probe`);
    :func:`guard_filter` begins it again when the offset would cut a step. Its verdict may
    latch the guard (``tared``)."""
    m, s = model, state
    zero = (0.0, 0.0, 0.0)
    has_moved = False
    moved = zero                                          # um: what the stage did, if it says
    seen = _finite(has_position, position)
    if seen:
        if s.has_prev_position:
            moved = vec3.sub(position, vec3.load(s.prev_position))
            has_moved = True
        vec3.store(s.prev_position, position)
        s.has_prev_position = True
    else:
        s.has_prev_position = False                       # no read-back: no move to judge by
    probed = s.probing                                    # the last move was the probe's
    if s.has_prev_reading:
        if probed:
            _judge_probe(m, s, reading, seen, position)
            if s.stopped:
                vec3.store(s.prev_reading, reading)
                return 0.0
        prev = vec3.load(s.prev_reading)
        before = vec3.add(prev, vec3.load(s.offset))           # the worst force at the last reading
        nb = vec3.norm(before)
        near = _near(m)
        slack = False
        pull = zero
        if nb > 0.0:
            pull = (before[0] / nb, before[1] / nb, before[2] / nb)     # towards the other arm
        if _nonzero(vec3.load(s.offset)) and nb > near and has_moved:
            # Did this arm lengthen the wire enough that a taut wire would have shown it? (Judged
            # only by the stage's read-back: a commanded move a stage did not make would look
            # like a slack wire.)
            rise = m.stiffness_low * max(0.0, -vec3.dot(moved, pull))   # mN, the least a taut wire gives
            slack = (0.5 * rise > change_threshold(m) and vec3.norm(reading) <= near
                     and vec3.norm(vec3.sub(reading, prev)) < 0.5 * rise)
            if slack:      # slack, and the reading says so: a taut wire would have gained `rise`
                left = vec3.norm(vec3.load(s.offset)) - rise
                vec3.store(s.offset, vec3.scale(vec3.load(s.offset), left / (left + rise)) if left > near else zero)
        # The reading turns against the last pull (a wire never pushes, whatever the size of the
        # reading), or it falls by more than two readings' errors can explain (2e) to near zero,
        # and the worst force with it: not yet slack. The force is taken to be what it was (with
        # the offset already suspected: a second tare adds to the first), plus what this arm's
        # own move may have added on the stiffest wire, plus what the other arm's guard may have
        # let its move add: its share of the room left below the limit above the least force the
        # last reading allows. A fall the probe's own move towards the other arm explains (on
        # the stiffest wire) is no tare, nor one the planner's own move explains on the softest.
        pn = vec3.norm(prev)
        rn = vec3.norm(reading)
        fall = nb - vec3.norm(vec3.add(reading, vec3.load(s.offset)))
        if not slack and pn > 2.0 * near and nb > near:
            against = vec3.dot(reading, before) / nb < -near and not probed
            fallen = fall > 2.0 * near and rn <= max(near, m.tare_fraction * pn)
            if fallen and probed:
                fallen = fall > m.stiffness_high * max(0.0, vec3.dot(moved, pull)) + 2.0 * near
            elif fallen:
                # The planner's own move towards the other arm, less what the other arm's move may
                # have undone, would slacken even the softest wire: a tare then would hide no more
                # than the other arm's move of the same cycle, as on any slack wire.
                undone = _partner_moves(m, s) * partner_reach(m)
                fallen = m.stiffness_low * (vec3.dot(moved, pull) - undone) < nb - near
            if against or fallen:
                expected = max(nb, predicted_force_norm(m, before, moved, zero))
                if not has_moved:                         # unknown move: the largest one let through
                    expected = max(expected, predicted_force_norm(m, before, vec3.load(s.last_out), zero))
                expected += m.share * max(m.limit - max(pn - m.error, 0.0), 0.0)
                vec3.store(s.offset, vec3.sub(vec3.scale(before, expected / nb), reading))
                s.probe_lost = nb
                if not s.probing and seen:
                    _start_probe(m, s, _probe_pull(m, s, before, position), position)
    if not _nonzero(vec3.load(s.offset)):
        s.probing = False                                 # nothing left to probe for
        s.probe_held = 0
    vec3.store(s.prev_reading, reading)
    s.has_prev_reading = True
    # The offset stands for force the reading may have lost: never less than the reading says.
    return max(0.0, vec3.norm(vec3.add(reading, vec3.load(s.offset))) - vec3.norm(reading))


@kernel
def _count_unresolved(model, state, steps):
    """Count ``steps`` more steps a suspected tare held the arm with no verdict (a probe round
    that ended at its spare moves: a blocked stage, one at its travel; a step that only the
    offset cuts, with no read-back to probe by); after ``max_held_steps`` of them with no
    verdict between, whatever the steps between, the guard latches (``unresolved_tare``).
    Returns whether it did."""
    s = state
    s.probe_held += steps
    if model.max_held_steps > 0 and s.probe_held >= model.max_held_steps:
        s.probing = False
        s.stopped = True
        s.reason = UNRESOLVED_TARE
        return True
    return False


@kernel
def _rise_target(model, worst_mN):
    """The force (mN) a step may raise the wire to from a worst true force ``worst_mN``: ``share``
    of the room left below the limit ``L``; above ``L``, no rise."""
    m = model
    return worst_mN + m.share * (m.limit - worst_mN) if worst_mN < m.limit else worst_mN


@kernel
def _hold_fault(model, state, fault, at_once):
    """Hold the arm on a ``fault`` (a reason code): a zero increment (um); the guard latches at
    once (``at_once``) or after ``max_fault_steps`` faults in a row."""
    s = state
    s.reason = fault
    s.holds += 1
    s.faults_in_row += 1
    s.held_in_row = 0
    if at_once or s.faults_in_row >= model.max_fault_steps:
        s.stopped = True
    return (0.0, 0.0, 0.0)


@kernel
def _filter(model, state, step, step_ok, force, input_fault, has_sequence, sequence, has_position, position):
    """:func:`guard_filter` before the increment it lets through is remembered (um)."""
    m, s = model, state
    zero = (0.0, 0.0, 0.0)
    s.last_scale = 1.0
    if s.stopped:
        return zero
    s.far_steps += 1                                      # the other arm may move once a step, held or not
    s.probe_partner += 1
    s.far_moves = 1 + s.partner_extra
    s.partner_extra = 0
    fault = input_fault if input_fault != NO_FAULT else reading_fault(m, s, force, has_sequence, sequence, True)
    if fault != NO_FAULT:
        return _hold_fault(m, s, fault, fault == SATURATED or fault == OVER_LIMIT)
    lost = track_offset(m, s, force, has_position, position) if m.tare_watch else 0.0   # mN lost to a tare
    if s.stopped:                                         # the slack probe's verdict, or its held steps
        s.holds += 1
        s.held_in_row = 0
        return zero
    offset = vec3.load(s.offset)
    direction, tilt = zero, -1.0
    if m.averaging and track_direction(m, s, force, has_position, position):
        return _hold_fault(m, s, JUMPED_READING, False)  # held as any fault: not averaged in
    s.faults_in_row = 0
    if m.averaging:
        direction, tilt = averaged_direction(m, s, force, has_position, position)
    s.far_tilt = tilt
    if not _finite(step_ok, step):
        s.reason = BAD_STEP
        s.held_in_row = 0
        s.holds += 1
        return zero
    s.reason = NO_FAULT
    if s.probing:                                         # the slack probe moves in the planner's stead
        s.held_in_row = 0
        if _finite(has_position, position):
            return probe_move(m, s, position)
        if _count_unresolved(m, s, 1):                    # no read-back to judge a move by: held
            s.holds += 1
        return zero
    if s.returning:                                       # back where the probe began, judged as any step
        # While the wire reads slack, or as long as the planner holds its arm still (done: it
        # takes its arm to be where it left it); a planner that moves a taut wire's arm plans
        # from the read-back.
        home = vec3.sub(vec3.load(s.probe_home), position) if _finite(has_position, position) else zero
        taut = vec3.norm(force) > _near(m)
        if not _nonzero(as_made(home, m.stage_resolution)) or vec3.norm(home) <= 1e-9 or (taut and _nonzero(step)):
            s.returning = False
        else:
            step = home
    n = vec3.norm(step)                                   # a huge step's norm is inf: scaled to zero
    if m.max_step > 0 and n > m.max_step:
        step = vec3.scale(step, m.max_step / n) if math.isfinite(n) else zero
    fn = vec3.norm(force) + lost + m.error               # the worst true force now
    target = _rise_target(m, fn)
    made = as_made(step, m.stage_resolution)              # the step as the stage will make it (um)
    if predicted_force_norm_along(m, force, made, offset, direction, tilt) <= target:
        s.held_in_row = 0
        return step                                       # judged as the stage will make it
    if _nonzero(offset) and _finite(has_position, position):
        # A step a suspected tare would cut: the slack probe settles the suspicion first.
        _start_probe(m, s, _probe_pull(m, s, vec3.add(force, offset), position), position)
        s.held_in_row = 0
        return probe_move(m, s, position)
    if _nonzero(offset):                                  # no read-back to probe by
        unsuspecting = _rise_target(m, vec3.norm(force) + m.error)
        if predicted_force_norm_along(m, force, made, zero, direction, tilt) <= unsuspecting:
            if _count_unresolved(m, s, 1):               # the suspicion alone cuts this step
                s.holds += 1
                return zero
    # |d - t s| is convex in t, so the allowed t form an interval from 0: bisect its end.
    lo, hi = 0.0, 1.0
    if predicted_force_norm_along(m, force, zero, offset, direction, tilt) > target:
        lo = hi = 0.0
    for _ in range(40):
        if hi - lo < 1e-6:
            break
        mid = 0.5 * (lo + hi)
        if predicted_force_norm_along(m, force, vec3.scale(step, mid), offset, direction, tilt) <= target:
            lo = mid
        else:
            hi = mid
    s.scaled += 1
    cut = vec3.scale(step, lo)
    if m.stage_resolution > 0.0 and lo > 0.0:
        cut = _grid_cut(m, force, step, lo, offset, direction, tilt, target)
        if vec3.norm(cut) == 0.0:
            lo = 0.0                                      # not one stage step is safe: no move
    s.last_scale = lo
    near = fn >= m.held_fraction * m.limit
    s.held_in_row = s.held_in_row + 1 if near else 0
    if m.max_held_steps > 0 and s.held_in_row >= m.max_held_steps:
        s.stopped = True
        s.reason = HELD_AT_LIMIT
        return zero
    return cut


@kernel
def _grid_cut(model, force, step, scale, offset, direction, tilt, target):
    """A cut step (``scale`` of ``step``, um) as a move of whole stage steps that is itself
    safe: the stage would round ``scale * step`` to its grid, and on a 0.5 um stage that adds
    up to 0.43 um (45 mN on the stiffest wire of a 69.3 mN/um belief) to a stretch the guard
    has just bounded, and makes a step cut a little differently each time a jump of whole
    stage steps. The move is :func:`~comanip.planners.grid.grid_move`'s nearest to the cut
    along the wire (the averaged direction, else the reading's), shortened by one stage step
    at a time until the predicted force is within ``target``; none: no move."""
    m = model
    q = m.stage_resolution
    u = direction if tilt >= 0 else vec3.unit(force)
    n = vec3.norm(step)
    length = scale * n
    while length > 0.0:
        reach = max(length, q) if m.max_step <= 0.0 else min(max(length, q), m.max_step)   # never beyond max_step
        move = grid_move(vec3.scale(step, length / n), u, q, reach)
        if predicted_force_norm_along(m, force, move, offset, direction, tilt) <= target:
            return move
        length -= q
    return (0.0, 0.0, 0.0)


@kernel
def guard_filter(model, state, step, step_ok, force, input_fault, has_sequence, sequence, has_position, position):
    """The safe increment (um, a 3-tuple, always finite) for a commanded ``step`` (um).

    ``force``: this arm's reading (mN; NaN where missing). ``input_fault``: a fault found in
    the reading before it became numbers (``missing_reading``, ``bad_reading``), else
    :data:`NO_FAULT`. ``step_ok`` false: the planner's step was not 3 finite numbers
    (``bad_step``). ``has_sequence``/``sequence``: the
    reading's sequence number (stale readings). ``has_position``/``position``: this arm's
    read-back (um), so that the offset test knows what the stage did.
    """
    out = _filter(model, state, step, step_ok, force, input_fault, has_sequence, sequence, has_position, position)
    vec3.store(state.last_out, out)
    return out


def guard_model(stiffness, natural_length, max_force, reserve_mN, noise_mN, margin_sigmas, saturation_mN,
                max_step_um, max_fault_steps, max_held_steps, held_fraction, share, stiffness_margin, tare_watch,
                tare_fraction, partner_max_step_um=None, systematic_noise_mN=0.0,
                direction_weight=None, stage_resolution_um=0.0) -> np.ndarray:
    """A one-element :data:`GUARD_MODEL` array (inputs already checked; ``None`` for no step
    limit, no latch, no averaged direction, or the tightest averaging weight)."""
    g = records(GUARD_MODEL)
    r = g[0]
    r["stiffness"], r["natural_length"], r["max_force"] = stiffness, natural_length, max_force
    r["reserve"], r["noise"], r["margin_sigmas"], r["saturation"] = reserve_mN, noise_mN, margin_sigmas, saturation_mN
    r["max_step"] = 0.0 if max_step_um is None else max_step_um
    r["max_fault_steps"] = max_fault_steps
    r["max_held_steps"] = 0 if max_held_steps is None else max_held_steps
    r["held_fraction"], r["share"], r["stiffness_margin"] = held_fraction, share, stiffness_margin
    r["tare_watch"], r["tare_fraction"] = tare_watch, tare_fraction
    r["stiffness_high"] = stiffness * (1.0 + stiffness_margin)
    r["stiffness_low"] = stiffness / (1.0 + stiffness_margin)
    r["error"] = margin_sigmas * math.sqrt(3) * noise_mN
    r["limit"] = max_force - reserve_mN
    r["averaging"] = partner_max_step_um is not None
    r["partner_step"] = 0.0 if partner_max_step_um is None else partner_max_step_um
    r["direction_weight"] = 0.0 if direction_weight is None else direction_weight
    # The random part is what the systematic one leaves of the noise, in quadrature: never less
    # than the noise a reading's own averaging leaves, and the two parts add up to at least e.
    r["systematic_error"] = margin_sigmas * math.sqrt(3) * systematic_noise_mN
    r["random_error"] = margin_sigmas * math.sqrt(3) * math.sqrt(max(noise_mN ** 2 - systematic_noise_mN ** 2, 0.0))
    r["stage_resolution"] = stage_resolution_um
    return g


def _nonneg(value, name: str, unit: str) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise PlannerInputError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(x) or x < 0:
        raise PlannerInputError(f"{name} must be finite and >= 0 {unit}, got {value!r}")
    return x


def _fraction(value, name: str) -> float:
    """A number in (0, 1]."""
    x = _nonneg(value, name, "")
    if not 0 < x <= 1:
        raise PlannerInputError(f"{name} must be in (0, 1], got {value!r}")
    return x


def _whole(value, name: str) -> int:
    """A whole number >= 1."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise PlannerInputError(f"{name} must be a whole number >= 1, got {value!r}")
    return int(value)


_NAN3 = (math.nan, math.nan, math.nan)


def as_reading(force) -> tuple[tuple[float, float, float], int]:
    """``(force as a 3-tuple, fault code)`` for anything a sensor may hand over: ``None`` is a
    missing reading, anything not 3 numbers a bad one (the tuple is then NaN)."""
    if force is None:
        return _NAN3, MISSING_READING
    if type(force) is np.ndarray and force.shape == (3,) and force.dtype == np.float64:
        x, y, z = force.tolist()
        return (x, y, z), NO_FAULT
    try:
        f = np.asarray(force, dtype=float)
    except (TypeError, ValueError, OverflowError):
        return _NAN3, BAD_READING
    if f.shape != (3,):
        return _NAN3, BAD_READING
    x, y, z = f.tolist()
    return (x, y, z), NO_FAULT


def as_step(step) -> tuple[tuple[float, float, float], bool]:
    """``(step as a 3-tuple, whether it was 3 numbers)``."""
    if type(step) is np.ndarray and step.shape == (3,) and step.dtype == np.float64:
        x, y, z = step.tolist()
        return (x, y, z), True
    try:
        s = np.asarray(step, dtype=float)
    except (TypeError, ValueError, OverflowError):
        return _NAN3, False
    if s.shape != (3,):
        return _NAN3, False
    x, y, z = s.tolist()
    return (x, y, z), True


def as_position(position) -> tuple[tuple[float, float, float], bool]:
    """``(position as a 3-tuple, whether one was given as 3 numbers)``."""
    if position is None:
        return (0.0, 0.0, 0.0), False
    p, ok = as_step(position)
    return p, ok


@kernel
def _filter_at(models, states, step, step_ok, force, input_fault, has_sequence, sequence, has_position, position):
    return guard_filter(models[0], states[0], step, step_ok, force, input_fault, has_sequence, sequence, has_position,
                        position)


@kernel
def _fault_at(models, states, force, has_sequence, sequence):
    return reading_fault(models[0], states[0], force, has_sequence, sequence, False)


@kernel
def _predicted_at(models, force, step, offset):
    return predicted_force_norm(models[0], force, step, offset)


class SafetyGuard:
    """Keeps one arm's increments within the force limit and stops it on a sensor fault.

    The averaged direction (:func:`track_direction`) is on when ``partner_max_step_um`` is
    given: the most (um) the other arm's end may move between two of this arm's readings,
    its stage's rounding included (``sqrt(3) res/2`` for a resolution ``res``; the caller adds
    it: :func:`comanip.episode.make_guard` does). ``systematic_noise_mN`` (per axis, in the
    units of ``noise_mN``): the part of the reading error that averaging does not reduce (a
    bias, an undithered sensor's rounding). ``direction_weight`` (in (0, 1]): the share of the
    average the newest reading takes; ``None``: the share that makes the bound tightest.
    It needs ``filter``'s ``position_um`` (the read-back) each step: without one the guard
    keeps the single reading's rule, and a suspected tare is never probed nor cleared.
    ``tare_watch=False`` turns the stray-tare rule and its slack probe off.
    """

    def __init__(self, stiffness: float, natural_length: float, max_force: float, *,
                 reserve_mN: float = 0.0, noise_mN: float = 0.0, margin_sigmas: float = 3.0,
                 saturation_mN: float = 0.0, max_step_um: float | None = None,
                 max_fault_steps: int = 5, share: float = 0.5, max_held_steps: int | None = None,
                 held_fraction: float = 0.9, stiffness_margin: float = 0.5, tare_watch: bool = True,
                 tare_fraction: float = 0.1, partner_max_step_um: float | None = None,
                 systematic_noise_mN: float = 0.0, direction_weight: float | None = None,
                 stage_resolution_um: float = 0.0):
        self.stiffness = positive(stiffness, "stiffness", "mN/um")
        self.natural_length = positive(natural_length, "natural_length", "um")
        self.max_force = positive(max_force, "max_force", "mN")
        self.reserve_mN = _nonneg(reserve_mN, "reserve_mN", "mN")
        self.noise_mN = _nonneg(noise_mN, "noise_mN", "mN")
        self.margin_sigmas = _nonneg(margin_sigmas, "margin_sigmas", "")
        self.saturation_mN = _nonneg(saturation_mN, "saturation_mN", "mN")
        self.max_step_um = None if max_step_um is None else positive(max_step_um, "max_step_um", "um")
        self.max_fault_steps = _whole(max_fault_steps, "max_fault_steps")
        self.max_held_steps = None if max_held_steps is None else _whole(max_held_steps, "max_held_steps")
        self.held_fraction = _fraction(held_fraction, "held_fraction")
        self.share = _fraction(share, "share")
        self.stiffness_margin = _nonneg(stiffness_margin, "stiffness_margin", "")
        self.tare_fraction = _fraction(tare_fraction, "tare_fraction")
        if not isinstance(tare_watch, (bool, np.bool_)):
            raise PlannerInputError(f"tare_watch must be true or false, got {tare_watch!r}")
        self.tare_watch = bool(tare_watch)
        self.partner_max_step_um = (None if partner_max_step_um is None
                                    else _nonneg(partner_max_step_um, "partner_max_step_um", "um"))
        self.systematic_noise_mN = _nonneg(systematic_noise_mN, "systematic_noise_mN", "mN")
        self.direction_weight = None if direction_weight is None else _fraction(direction_weight, "direction_weight")
        self.stage_resolution_um = _nonneg(stage_resolution_um, "stage_resolution_um", "um")
        self.model = guard_model(self.stiffness, self.natural_length, self.max_force, self.reserve_mN,
                                 self.noise_mN, self.margin_sigmas, self.saturation_mN, self.max_step_um,
                                 self.max_fault_steps, self.max_held_steps, self.held_fraction, self.share,
                                 self.stiffness_margin, self.tare_watch, self.tare_fraction,
                                 self.partner_max_step_um, self.systematic_noise_mN, self.direction_weight,
                                 self.stage_resolution_um)
        m = self.model[0]
        self.stiffness_high = float(m["stiffness_high"])     # mN/um, the stiffest wire
        self.stiffness_low = float(m["stiffness_low"])       # mN/um, the softest
        self.error_mN = float(m["error"])
        self.limit_mN = float(m["limit"])
        if self.limit_mN <= 0:
            raise PlannerInputError(f"max_force {self.max_force} mN leaves no room after reserve and "
                                    f"noise margin (limit {self.limit_mN:.1f} mN)")
        self.state = records(GUARD_STATE)
        self.state[0]["last_scale"] = 1.0
        self.state[0]["far_tilt"] = -1.0

    # -- read-only views ------------------------------------------------------------------
    @property
    def reason(self) -> str:
        """Why the last step was held or the guard stopped ("" when the step passed or was only scaled)."""
        return reason_text(int(self.state[0]["reason"]))

    @property
    def offset_mN(self) -> np.ndarray:
        """The suspected offset (mN): force the sensor may have lost to a tare, added to each
        reading before it is judged (zero until a reading falls to near zero)."""
        return self.state[0]["offset"].copy()

    @property
    def probing(self) -> bool:
        """Whether the slack probe has the arm: its increments move it towards the other arm
        until the reading tells a slack wire from a tared taut one (``tare_watch``)."""
        return bool(self.state[0]["probing"])

    @property
    def direction_tilt(self) -> float:
        """The bound (a chord of unit vectors) on the wire direction's error that the last step
        was judged with, from the averaged direction; -1 when the single reading's rule was used."""
        return float(self.state[0]["far_tilt"])

    @property
    def direction_bound_um(self) -> float:
        """The averaged other end's error bound across the wire (um; inf with no average)."""
        s = self.state[0]
        if not s["far_readings"]:
            return math.inf
        return float(far_bound(s))

    @property
    def stopped(self) -> bool:
        """True once the guard has latched: every later increment is zero."""
        return bool(self.state[0]["stopped"])

    @property
    def holds(self) -> int:
        """Steps zeroed by a fault."""
        return int(self.state[0]["holds"])

    @property
    def scaled(self) -> int:
        """Steps scaled down by the force prediction."""
        return int(self.state[0]["scaled"])

    @property
    def last_scale(self) -> float:
        """The share of the last commanded step let through (1 when it passed whole)."""
        return float(self.state[0]["last_scale"])

    # -- the check ------------------------------------------------------------------------
    def saturated(self, force_mN) -> bool:
        """Whether a channel of ``force_mN`` (mN, the sensor's own axes) is at the saturation
        level (never, when ``saturation_mN`` is 0). Non-finite channels are not judged here."""
        if self.saturation_mN <= 0:
            return False
        f = np.asarray(force_mN, dtype=float)
        return bool(np.any(np.abs(f[np.isfinite(f)]) >= self.saturation_mN - 1e-9))

    def check_reading(self, force_mN, sequence: int | None = None) -> str:
        """The fault this reading would be held for (one of :data:`FAULT_REASONS`), or ``""``.

        Changes nothing: a caller asks it before handing the reading to its planner, so that
        a planner never plans from a reading its guard will refuse.
        """
        f, code = as_reading(force_mN)
        if code:
            return reason_text(code)
        return reason_text(_fault_at(self.model, self.state, f, sequence is not None,
                                     0 if sequence is None else int(sequence)))

    def predicted_force_norm(self, force_mN, step_um, offset_mN=None) -> float:
        """The largest ``|F|`` (mN) after this arm moves by ``step_um``, the other arm still
        (:func:`predicted_force_norm`)."""
        f = tuple(float(v) for v in force_mN)
        s = tuple(float(v) for v in step_um)
        o = (0.0, 0.0, 0.0) if offset_mN is None else tuple(float(v) for v in offset_mN)
        return float(_predicted_at(self.model, f, s, o))

    def partner_steps(self, steps: int) -> None:
        """The other arm may move ``steps`` more times before this arm's next reading than the
        once a step the averaged direction counts (a caller that skipped cycles, or reads late,
        after the other arm's move): its bound grows by that many of ``partner_max_step_um``, and
        the slack probe plans its rounds for them (:func:`partner_reach` each)."""
        self.state[0]["far_steps"] += max(int(steps), 0)
        self.state[0]["probe_partner"] += max(int(steps), 0)
        self.state[0]["partner_extra"] += max(int(steps), 0)

    def filter(self, step_um, force_mN, sequence: int | None = None, position_um=None) -> np.ndarray:
        """The safe increment (um, shape (3,), always finite) for a commanded ``step_um``.

        ``position_um`` (optional): this arm's read-back position (um), so that the offset
        test knows what the stage did rather than what it was told.
        """
        f, code = as_reading(force_mN)        # not 3 numbers: a fault the kernel holds as any other
        step, ok = as_step(step_um)
        x, has_x = as_position(position_um)
        return np.array(_filter_at(self.model, self.state, step, ok, f, code, sequence is not None,
                                   0 if sequence is None else int(sequence), has_x, x))
