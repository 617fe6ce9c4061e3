"""A safety guard usable around any planner (leader or follower): force limit and sensor faults.

The guard sits between a planner and its stage. Each step it is given the arm's
own force reading (mN, the wire's pull on that arm's gripper) and the increment
the planner commands (um), and returns the increment that is safe to execute:

* a sensor fault stops motion (a zero increment) and names the fault in
  :attr:`SafetyGuard.reason`: a NaN, an inf, a missing reading (``None``), a stale
  reading (a sequence number that did not advance), a saturated channel, a
  reading above the force limit. A reading above the limit or a saturated channel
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
* a bad increment (wrong shape, NaN, inf) becomes a zero increment (reason
  ``"bad_step"``); one longer than ``max_step_um`` is scaled to it (no jumps).
* a stiffness known only roughly: the true stiffness may be up to ``1 + stiffness_margin``
  times the one the guard is told, or that much less (0.5: 0.67-1.5x), and every predicted
  rise of the force is made for the stiffest wire of that range.
* with ``tare_watch`` (off by default: docs/robust.md says what it costs), a reading that
  falls to near zero (within its noise, or to ``tare_fraction`` of what it
  was), or turns against the last pull (a wire never pushes), is not taken for a slack wire
  on its word: a sensor tared under load (a stray ``BIAS`` command to a Net F/T box, which
  accepts it from any host) reads the same. The guard keeps the force it read before, plus
  what this arm's own move may have added on the stiffest wire, as a *suspected offset*
  (:attr:`SafetyGuard.offset_mN`): the force is then ``|reading + offset|``, never less than
  the reading, and a step's stretch is taken for the worst direction between the reading
  and the offset (their sum lies in the cone they span). The offset shrinks as the wire
  shows itself slack: this arm's stage lengthens the wire along the last pull (judged by
  its read-back, ``position_um``) by enough to raise a taut wire's force well above the
  noise, and the reading stays at zero; a slack wire ignores such a move, a tared taut one
  does not. (A partner that moves towards this arm exactly as this arm moves away would
  fool the test; its own guard and planner then keep the force from rising.)
* an arm pressed against the limit: with ``max_held_steps`` set, the guard latches
  (reason ``"held_at_limit"``) once it has had to cut the commanded step, with the
  worst true force at or above ``held_fraction`` of ``L``, that many steps in a row. The
  force prediction lets the force approach the limit only step by step, so an arm whose
  partner has stopped yielding (a crashed program, an obstacle) would otherwise creep
  towards the limit for ever; its own force reading is all it needs to tell. Off by
  default.

Forces in mN, lengths in um, stiffness in mN/um.
"""

from __future__ import annotations

import math

import numpy as np

from comanip.planners._inputs import PlannerInputError, positive
from comanip.wire import tension, wire_vector

__all__ = ["SafetyGuard", "FAULT_REASONS"]

#: Every reason the guard can give for holding or stopping an arm.
FAULT_REASONS = ("missing_reading", "nan_reading", "inf_reading", "bad_reading", "stale_reading",
                 "saturated", "over_limit", "bad_step", "held_at_limit")
_LATCHING = ("saturated", "over_limit")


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


class SafetyGuard:
    """Keeps one arm's increments within the force limit and stops it on a sensor fault."""

    def __init__(self, stiffness: float, natural_length: float, max_force: float, *,
                 reserve_mN: float = 0.0, noise_mN: float = 0.0, margin_sigmas: float = 3.0,
                 saturation_mN: float = 0.0, max_step_um: float | None = None,
                 max_fault_steps: int = 5, share: float = 0.5, max_held_steps: int | None = None,
                 held_fraction: float = 0.9, stiffness_margin: float = 0.5, tare_watch: bool = False,
                 tare_fraction: float = 0.1):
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
        self.stiffness_high = self.stiffness * (1.0 + self.stiffness_margin)   # mN/um, the stiffest wire
        self.stiffness_low = self.stiffness / (1.0 + self.stiffness_margin)    # mN/um, the softest
        self.error_mN = self.margin_sigmas * math.sqrt(3) * self.noise_mN
        self.limit_mN = self.max_force - self.reserve_mN
        if self.limit_mN <= 0:
            raise PlannerInputError(f"max_force {self.max_force} mN leaves no room after reserve and "
                                    f"noise margin (limit {self.limit_mN:.1f} mN)")
        self._reason = ""
        self._stopped = False
        self._faults_in_row = 0
        self._held_in_row = 0
        self._last_seq = None
        self._offset = np.zeros(3)          # mN: force the sensor may have lost to a tare
        self._prev_reading = None           # mN: the last good reading, as read
        self._prev_position = None          # um: this arm's position then, when given
        self._last_out = np.zeros(3)        # um: the increment the guard let through last
        self.holds = 0        # steps zeroed by a fault
        self.scaled = 0       # steps scaled down by the force prediction
        self.last_scale = 1.0

    # -- read-only views ------------------------------------------------------------------
    @property
    def reason(self) -> str:
        """Why the last step was held or the guard stopped ("" when the step passed or was only scaled)."""
        return self._reason

    @property
    def offset_mN(self) -> np.ndarray:
        """The suspected offset (mN): force the sensor may have lost to a tare, added to each
        reading before it is judged (zero until a reading falls to near zero)."""
        return self._offset.copy()

    @property
    def stopped(self) -> bool:
        """True once the guard has latched: every later increment is zero."""
        return self._stopped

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
        return self._reading_fault(force_mN, sequence, update=False)[0]

    def _reading_fault(self, force, sequence, update: bool = True) -> tuple[str, np.ndarray | None]:
        if force is None:
            return "missing_reading", None
        try:
            f = np.asarray(force, dtype=float)
        except (TypeError, ValueError):
            return "bad_reading", None
        if f.shape != (3,):
            return "bad_reading", None
        if np.isnan(f).all():
            return "missing_reading", None
        if np.isnan(f).any():
            return "nan_reading", None
        if np.isinf(f).any():
            return "inf_reading", None
        if sequence is not None:
            if self._last_seq is not None and sequence <= self._last_seq:
                return "stale_reading", f
            if update:
                self._last_seq = sequence
        if self.saturated(f):
            return "saturated", f
        if not float(np.abs(f).max()) <= self.max_force:      # cheap first: no overflow in the norm
            return "over_limit", f
        if float(np.linalg.norm(f)) > self.max_force:
            return "over_limit", f
        return "", f

    def _track_offset(self, reading: np.ndarray, position_um) -> float:
        """Update the suspected offset from a good ``reading`` (mN); returns how much more
        force (mN, >= 0) than the reading the wire may carry: ``|reading + offset| - |reading|``."""
        prev = self._prev_reading
        moved = None                                             # um: what the stage did, if it says
        x = None if position_um is None else np.asarray(position_um, float)
        if x is not None and x.shape == (3,) and np.isfinite(x).all():
            if self._prev_position is not None:
                moved = x - self._prev_position
            self._prev_position = x
        else:
            self._prev_position = None                           # no read-back: no move to judge by
        if prev is not None:
            before = prev + self._offset                         # the worst force at the last reading
            nb = float(np.linalg.norm(before))
            near = max(1.0, self.error_mN)
            slack = False
            if np.any(self._offset) and nb > near and moved is not None:
                # Did this arm lengthen the wire enough that a taut wire would have shown it?
                # (Judged only by the stage's read-back: a commanded move a stage did not make
                # would look like a slack wire.)
                pull = before / nb                               # towards the other arm
                rise = self.stiffness_low * max(0.0, -float(moved @ pull))   # mN, the least a taut wire gives
                slack = (0.5 * rise > math.sqrt(2.0) * self.error_mN + 1.0
                         and float(np.linalg.norm(reading)) <= near
                         and float(np.linalg.norm(reading - prev)) < 0.5 * rise)
                if slack:       # slack, and the reading says so: a taut wire would have gained `rise`
                    left = float(np.linalg.norm(self._offset)) - rise
                    self._offset = self._offset * (left / (left + rise)) if left > near else np.zeros(3)
            # The reading turns against the last pull (a wire never pushes, whatever the size of
            # the reading), or it falls to near zero and the worst force with it: not yet slack.
            # The force is taken to be what it was, plus what this arm's own move may have added
            # on the stiffest wire. While an offset is suspected, a new fall does not add to it
            # (docs/robust.md says what that costs).
            pn = float(np.linalg.norm(prev))
            rn = float(np.linalg.norm(reading))
            fall = nb - float(np.linalg.norm(reading + self._offset))
            if not slack and pn > 2.0 * near and nb > near and not np.any(self._offset):
                against = float(reading @ before) / nb < -near
                if against or (fall > near and rn <= max(near, self.tare_fraction * pn)):
                    own = np.zeros(3) if moved is None else moved
                    expected = max(nb, self.predicted_force_norm(before, own))
                    if moved is None:                            # unknown move: the largest one let through
                        expected = max(expected, self.predicted_force_norm(before, self._last_out))
                    self._offset = before * (expected / nb) - reading
        self._prev_reading = reading
        # The offset stands for force the reading may have lost: never less than the reading says.
        return max(0.0, float(np.linalg.norm(reading + self._offset) - np.linalg.norm(reading)))

    def predicted_force_norm(self, force_mN: np.ndarray, step_um: np.ndarray, offset_mN=None) -> float:
        """The largest ``|F|`` (mN) after this arm moves by ``step_um``, the other arm still.

        By the wire law from the reading, its rise (or fall) taken for the stiffest (or softest)
        wire of the ``stiffness_margin`` range, plus the reading's error ``e`` and what a direction
        error of ``e/|F|`` does to the step's stretch (``K |step| e/|F|``). A reading within
        ``e`` (or 1 mN) has no reliable direction: then ``|F| + e + K |step|`` (the wire can be
        no longer than ``l0 + (|F| + e)/K``; the step lengthens it by at most ``|step|``).

        With a suspected ``offset_mN`` the force is ``F + offset``, at least ``|F|``, and the
        wire points somewhere between the reading and the offset (their sum lies in the cone
        they span): the step's stretch is taken for the worst direction of that cone.
        """
        f = np.asarray(force_mN, float)
        s = np.asarray(step_um, float)
        fn = float(np.linalg.norm(f))
        e = self.error_mN
        sn = float(np.linalg.norm(s))
        k_high = self.stiffness_high
        if offset_mN is not None and np.any(offset_mN):
            worst = max(fn, float(np.linalg.norm(f + offset_mN)))
            ends = [np.asarray(offset_mN, float)] + ([f] if fn > max(1.0, 2.0 * e) else [])
            stretch = _largest_component(-s, [v / np.linalg.norm(v) for v in ends])
            # Above the limit, a step that shortens the wire for every direction of the cone (the
            # only way down) is credited the softest wire's fall, so that it is not held; below
            # it a fall is not counted on (a suspected offset has no reliable geometry).
            if stretch > 0:
                change = k_high * stretch
            else:
                change = self.stiffness_low * stretch if worst >= self.limit_mN else 0.0
            return max(worst + change, 0.0) + e + k_high * sn * min(1.0, 2.0 * e / max(worst, 1e-9))
        if fn <= max(1.0, 2.0 * e):
            return fn + e + k_high * sn
        d = wire_vector(f, self.stiffness, self.natural_length)
        rise = float(np.linalg.norm(tension(d - s, self.stiffness, self.natural_length))) - fn
        rise *= (k_high if rise > 0 else self.stiffness_low) / self.stiffness   # the worst wire of the range
        return fn + rise + e + k_high * sn * min(1.0, 2.0 * e / fn)

    def filter(self, step_um, force_mN, sequence: int | None = None, position_um=None) -> np.ndarray:
        """The safe increment (um, shape (3,), always finite) for a commanded ``step_um``.

        ``position_um`` (optional): this arm's read-back position (um), so that the offset
        test knows what the stage did rather than what it was told.
        """
        out = self._filter(step_um, force_mN, sequence, position_um)
        self._last_out = out
        return out

    def _filter(self, step_um, force_mN, sequence, position_um) -> np.ndarray:
        self.last_scale = 1.0
        if self._stopped:
            return np.zeros(3)
        fault, f = self._reading_fault(force_mN, sequence)
        if fault:
            self._reason = fault
            self.holds += 1
            self._faults_in_row += 1
            self._held_in_row = 0
            if fault in _LATCHING or self._faults_in_row >= self.max_fault_steps:
                self._stopped = True
            return np.zeros(3)
        self._faults_in_row = 0
        lost = self._track_offset(f, position_um) if self.tare_watch else 0.0   # mN lost to a tare
        offset = self._offset if np.any(self._offset) else None
        try:
            s = np.asarray(step_um, dtype=float)
        except (TypeError, ValueError):
            s = None
        if s is None or s.shape != (3,) or not np.isfinite(s).all():
            self._reason = "bad_step"
            self._held_in_row = 0
            self.holds += 1
            return np.zeros(3)
        self._reason = ""
        with np.errstate(over="ignore"):                     # a huge step's norm is inf: scaled to zero
            n = float(np.linalg.norm(s))
        if self.max_step_um is not None and n > self.max_step_um:
            s = s * (self.max_step_um / n) if math.isfinite(n) else np.zeros(3)
        fn = float(np.linalg.norm(f)) + lost + self.error_mN     # the worst true force now
        target = fn + self.share * (self.limit_mN - fn) if fn < self.limit_mN else fn  # above: no rise
        if self.predicted_force_norm(f, s, offset) <= target:
            self._held_in_row = 0
            return s
        # |d - t s| is convex in t, so the allowed t form an interval from 0: bisect its end.
        lo, hi = 0.0, 1.0
        if self.predicted_force_norm(f, np.zeros(3), offset) > target:
            lo = hi = 0.0
        for _ in range(40):
            if hi - lo < 1e-6:
                break
            mid = 0.5 * (lo + hi)
            if self.predicted_force_norm(f, mid * s, offset) <= target:
                lo = mid
            else:
                hi = mid
        self.scaled += 1
        self.last_scale = lo
        near = fn >= self.held_fraction * self.limit_mN
        self._held_in_row = self._held_in_row + 1 if near else 0
        if self.max_held_steps is not None and self._held_in_row >= self.max_held_steps:
            self._stopped, self._reason = True, "held_at_limit"
            return np.zeros(3)
        return s * lo


def _largest_component(v: np.ndarray, directions: list[np.ndarray]) -> float:
    """The largest ``v @ u`` over unit vectors ``u`` in the cone of ``directions`` (one or two
    unit vectors: the arc between them)."""
    best = max(float(v @ u) for u in directions)
    if len(directions) == 2:
        a, b = directions
        c = float(a @ b)
        if c <= -1.0 + 1e-9:                      # opposite: the arc between them is any way round
            return float(np.linalg.norm(v))
        if c < 1.0 - 1e-12:                       # two distinct directions: v's projection on their plane
            va, vb = float(v @ a), float(v @ b)
            alpha = (va - c * vb) / (1.0 - c * c)  # v's plane part = alpha a + beta b
            beta = (vb - c * va) / (1.0 - c * c)
            if alpha >= 0 and beta >= 0:
                best = max(best, float(np.sqrt(max(alpha * va + beta * vb, 0.0))))
    return best
