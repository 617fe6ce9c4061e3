"""Batched episodes: many benches, leaders and followers advanced together with numpy.

:func:`run_batch` runs ``nbatch`` independent episodes in lock-step. Every state
variable of :mod:`comanip.episode`'s loop (the bench's stages and sensors, the
leader of eqs. 2-4, 22-27 and the follower of eqs. 5-31) becomes an array with a
leading batch axis: vectors are ``nbatch x 3``, scalars ``nbatch``, and the log
(``keep_log=True``) is ``nbatch x nstep x 3`` / ``nbatch x nstep``. An episode
that is over (both planners done for ``settle_steps`` steps, or ``max_steps``
reached) is frozen and dropped from the arrays, so the work follows the live
episodes only.

One source of truth per equation: the wire law (:mod:`comanip.wire`), eq. 12
(:func:`~comanip.planners.estimation.following_motion`), eq. 15
(:func:`~comanip.planners.confidence.expected_force`), eq. 10
(:func:`~comanip.planners.compensation.magnitude_compensation`), the estimator's
weights (eq. 14) and the case rates (Table I) are the plain planners' own
functions, called on arrays. The rest of the plain code is scalar Python; its
batched twin is below, function by function in the same order and with the same
names (``_leader_step`` mirrors ``LeaderPlanner.step``, ``_taut_step`` and
``_slack_step`` mirror ``FollowerPlanner``'s). ``tests/test_batch.py`` runs both
on the same scenarios and seeds and checks every logged signal of whole episodes
to 1e-9: a change to a planner that is not mirrored here fails it.

Noise: each episode draws from the same two generators as :func:`run_episode`
(the first two children of ``SeedSequence(seed).spawn(5)``, as ``spawn(2)`` gives them: leader's
sensor, follower's sensor), in blocks
of steps, so a batched episode reads exactly the forces the plain one reads.

Units: um, mN, mN/um, rad.
"""

from __future__ import annotations

from dataclasses import dataclass, field as _field
from typing import Iterable, Sequence

import numpy as np

from comanip.episode import LOG_SCALARS, LOG_VECTORS, METHODS, compute_metrics
from comanip.planners.compensation import magnitude_compensation
from comanip.planners.confidence import CASE_RATE
from comanip.planners.estimation import estimator_weights, following_motion
from comanip.planners.params import PlannerParams, load_params
from comanip.scenarios import Scenario, load_scenario

__all__ = ["run_batch", "BatchResult", "LEADER_MODES", "FOLLOWER_MODES", "SLACK_RULES",
           "METRIC_NAMES", "sweep", "run_chunk", "check_supported", "log_metrics",
           "random_scenario", "BATCH_METHODS"]

#: Mode codes of the batched log (``log["leader_mode"]`` etc. hold indices into these).
LEADER_MODES = ("idle", "initial", "transport", "approach", "hold", "done")
FOLLOWER_MODES = ("idle", "initial", "track", "slack", "resume", "done")
SLACK_RULES = ("", "retreat", "eq30", "eq31", "repeat")
METRIC_NAMES = ("peak_force_mN", "peak_force_measured_mN", "settle_step", "done_step", "steps",
                "final_force_error_mN", "final_position_error_um", "rms_force_error_mN",
                "slack_events", "over_limit_steps", "success")

_L = {m: i for i, m in enumerate(LEADER_MODES)}
_F = {m: i for i, m in enumerate(FOLLOWER_MODES)}
_R = {m: i for i, m in enumerate(SLACK_RULES)}

# Log columns, those of comanip.episode (modes as codes; "slack_rule" is extra).
_VECTORS, _SCALARS = LOG_VECTORS, LOG_SCALARS
_CODES = ("leader_mode", "follower_mode", "slack_rule")

_NOISE_BLOCK = 64   # steps of sensor noise drawn per generator call


def _norm(v: np.ndarray) -> np.ndarray:
    """``|v|`` over the last axis."""
    return np.sqrt(v[..., 0] * v[..., 0] + v[..., 1] * v[..., 1] + v[..., 2] * v[..., 2])   # as wire.norm3


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.vecdot(a, b)


# The wire law (comanip.wire), batched with the formulas of its one-vector path, so that a
# batched episode is the plain one bit for bit (its batched path rounds differently).
def unit(v: np.ndarray, tiny: float = 1e-12) -> np.ndarray:
    """comanip.wire.unit: ``v / |v|``, zero where ``|v| <= tiny``."""
    n = _c(_norm(v))
    return np.where(n > tiny, v / np.where(n > tiny, n, 1.0), 0.0)


def wire_vector(f: np.ndarray, K: np.ndarray, l0: np.ndarray, norm: np.ndarray | None = None) -> np.ndarray:
    """comanip.wire.wire_vector: ``F (1/K + l0/|F|)`` (um); ``F/K`` for a zero force. ``norm``: ``|F|`` if known."""
    n = _c(_norm(f) if norm is None else norm)
    return np.where(n > 1e-12, f * (1.0 / K + l0 / np.where(n > 1e-12, n, 1.0)), f / K)


def tension(d: np.ndarray, K: np.ndarray, l0: np.ndarray) -> np.ndarray:
    """comanip.wire.tension: ``d K (|d| - l0)/|d|`` (mN) for a taut wire, else 0."""
    n1 = _c(_norm(d))
    return np.where(n1 > l0, d * (K * (n1 - l0) / np.where(n1 > 0, n1, 1.0)), 0.0)


def _expected_force(force_prev, comp_prev, K, l0, model, estimate_prev, following_prev, wire_prev=None):
    """planners.confidence.expected_force (eq. 15) with the batched wire law.

    ``wire_prev``: ``wire_vector(force_prev)`` if known.
    """
    if model == "literal":
        return force_prev - K * comp_prev
    d = (wire_vector(force_prev, K, l0) if wire_prev is None else wire_prev) - comp_prev
    if model == "estimate":
        d = d + estimate_prev - following_prev
    return tension(d, K, l0)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a × b`` over the last axis (np.cross's formula, without its overhead)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack((a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0), axis=-1)


def _sel(mask: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.where(mask, a, b)`` for arrays ``a``, ``b`` of the result's shape; skips the work
    when the mask is uniform (the common case: every live episode in the same branch)."""
    if mask.all():
        return a
    if not mask.any():
        return b
    return np.where(mask, a, b)


def _c(x: np.ndarray) -> np.ndarray:
    """A batch of scalars as a column, to scale a batch of vectors."""
    return x[:, None]


class _State:
    """A bag of arrays with a leading batch axis; ``take(idx)`` keeps those rows."""

    _shared: tuple[str, ...] = ()      # arrays without a batch axis

    def take(self, idx: np.ndarray) -> None:
        for name, value in vars(self).items():
            if isinstance(value, np.ndarray) and value.ndim >= 1 and name not in self._shared:
                setattr(self, name, value[idx])


# ---------------------------------------------------------------------------------------------
# The bench: comanip.bench.{Wire, ForceSensor, SimStage}, batched.
# ---------------------------------------------------------------------------------------------
class _Bench(_State):
    _shared = ("_za", "_zb")

    def __init__(self, scenarios: Sequence[Scenario], seeds: Sequence[int], noise: str = "episode"):
        S = scenarios
        self.K = np.array([s.wire.stiffness for s in S], float)
        self.l0 = np.array([s.wire.natural_length for s in S], float)
        x_a0 = np.array([s.leader.start_um for s in S], float)
        f0 = np.array([s.follower.initial_force_mN for s in S], float)
        self.x_a = x_a0.copy()                                                   # Wire.follower_position_for
        self.x_b = x_a0 - wire_vector(f0, _c(self.K), _c(self.l0))
        slack0 = np.array([getattr(s.follower, "initial_slack_um", 0.0) for s in S], float)
        if np.any(slack0 > 0):                  # a slack start: |x_a - x_b| = l0 - slack
            xs = x_a0 - _c(self.l0 - slack0) * f0 / _c(np.linalg.norm(f0, axis=-1))
            self.x_b = np.where(_c(slack0 > 0), xs, self.x_b)
        self.origin_a = np.zeros((len(S), 3))
        self.origin_b = np.array([s.follower.frame_offset_um for s in S], float)
        self.res = np.array([s.stage.resolution_um for s in S], float)
        self.travel = np.array([s.stage.travel_um for s in S], float)
        self.noise = np.array([s.sensor.noise_mN for s in S], float)
        self.quantum = np.array([s.sensor.quantum_mN for s in S], float)
        self.bias = np.array([s.sensor.bias_mN for s in S], float)
        self.averaging = np.array([getattr(s.sensor, "samples", s.sensor.averaging) for s in S], int)
        self.amax = int(self.averaging.max())
        self.any_quantum = bool(np.any(self.quantum > 0))
        # comanip.episode._bench: (leader's sensor, follower's sensor) generators per episode.
        self.shared = noise == "batch"
        if self.shared:
            self.rngs = [None] * len(S)
            self.rng = np.random.default_rng(np.random.SeedSequence([int(x) for x in seeds]))
        else:
            self.rngs = [tuple(np.random.default_rng(ss) for ss in np.random.SeedSequence(int(seed)).spawn(2))
                         for seed in seeds]
        self._block_start = None

    def noise_for(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """The standard-normal samples of step k for sensor a and b: ``nbatch x amax x 3`` each.

        Drawn ``_NOISE_BLOCK`` steps at a time into ``block x nbatch x amax x 3`` arrays (step
        first, so that one step's samples are contiguous).
        """
        if self._block_start is None or k - self._block_start >= _NOISE_BLOCK:
            n = len(self.rngs)
            if self.shared:
                self._za = self.rng.standard_normal((_NOISE_BLOCK, n, self.amax, 3))
                self._zb = self.rng.standard_normal((_NOISE_BLOCK, n, self.amax, 3))
            else:
                za = np.zeros((_NOISE_BLOCK, n, self.amax, 3))
                zb = np.zeros((_NOISE_BLOCK, n, self.amax, 3))
                for i, (ra, rb) in enumerate(self.rngs):
                    a = self.averaging[i]
                    # Each ForceSensor.read draws (averaging, 3) from its own generator.
                    za[:, i, :a] = ra.standard_normal((_NOISE_BLOCK, a, 3))
                    zb[:, i, :a] = rb.standard_normal((_NOISE_BLOCK, a, 3))
                self._za, self._zb = za, zb
            self._block_start = k
        j = k - self._block_start
        return self._za[j], self._zb[j]

    def take(self, idx):
        super().take(idx)
        self.rngs = [self.rngs[i] for i in idx]
        if self._block_start is not None:               # the noise blocks: episodes on axis 1
            self._za, self._zb = self._za[:, idx], self._zb[:, idx]

    def force_on_follower(self) -> np.ndarray:
        """Wire.force_on_follower."""
        return tension(self.x_a - self.x_b, _c(self.K), _c(self.l0))

    def read(self, true_force: np.ndarray, z: np.ndarray) -> np.ndarray:
        """ForceSensor.read, with ``z`` the step's standard-normal draws (``nbatch x amax x 3``)."""
        if self.amax == 1 and not self.any_quantum:         # the common case, in two dimensions
            return (true_force + self.bias) + _c(self.noise) * z[:, 0]
        samples = (true_force + self.bias)[:, None, :] + self.noise[:, None, None] * z
        q = self.quantum[:, None, None]
        if self.any_quantum:
            with np.errstate(invalid="ignore", divide="ignore"):
                samples = np.where(q > 0, np.round(samples / np.where(q > 0, q, 1.0)) * q, samples)
        if self.amax == 1:
            return samples[:, 0]
        valid = np.arange(self.amax)[None, :, None] < self.averaging[:, None, None]
        return np.where(valid, samples, 0.0).sum(axis=1) / self.averaging[:, None]

    @staticmethod
    def _move(true, origin, res, travel, increment):
        """SimStage.move_by (never blocked here)."""
        own = true - origin + increment
        r = res[:, None]
        if (res > 0).all():
            own = np.round(own / r) * r
        else:
            own = np.where(r > 0, np.round(own / np.where(r > 0, r, 1.0)) * r, own)
        own = np.clip(own, -travel[:, None], travel[:, None])
        return own + origin

    def move(self, step_a, step_b):
        self.x_a = self._move(self.x_a, self.origin_a, self.res, self.travel, step_a)
        self.x_b = self._move(self.x_b, self.origin_b, self.res, self.travel, step_b)


# ---------------------------------------------------------------------------------------------
# The leader: LeaderPlanner.step, batched.
# ---------------------------------------------------------------------------------------------
class _Leader(_State):
    def __init__(self, scenarios, params):
        S = scenarios
        self.p = params
        self.goal = np.array([s.leader.goal_um for s in S], float)
        self.K = np.array([s.wire.stiffness for s in S], float)
        self.max_force = np.array([s.max_force_mN for s in S], float)
        self.max_step = np.array([s.leader.max_step_um for s in S], float)
        n = len(S)
        self.force_prev = np.zeros(n)
        self.step_prev = np.zeros((n, 3))
        self.done = np.zeros(n, bool)
        self.approaching = np.zeros(n, bool)
        self.started = np.zeros(n, bool)
        self.xi = np.full(n, np.nan)
        self.mode = np.zeros(n, np.int8)


def _pace_factor(fn, fn_prev, k_dF, k_F, reference_force):
    """planners.leader.pace_factor (eq. 3) on arrays."""
    return (1.0 - (fn - fn_prev) / k_dF) * np.exp(-(fn - reference_force) / k_F)


def _initial_step(remaining, fn, K, max_force, max_step, fraction):
    """planners.leader.initial_step (eqs. 22-23) on arrays."""
    bound = np.maximum(np.minimum((max_force - fn) / K, max_step), 0.0)
    n = _norm(remaining)
    safe = np.where(n == 0.0, 1.0, n)
    return np.where(_c(n == 0.0), 0.0, remaining * _c(np.minimum(fraction * bound, n) / safe))


def _approach_step(previous, remaining, fn, K, max_force, gain_min, gain_max):
    """planners.leader.approach_step (eqs. 26-27) on arrays."""
    diff = previous - remaining
    n = _norm(diff)
    with np.errstate(divide="ignore", invalid="ignore"):
        bound = np.where(n > 0, np.minimum(max_force - fn, fn) / (K * n), gain_max)
    gain = np.minimum(np.maximum(bound, gain_min), gain_max)
    return previous - _c(gain) * diff, gain


def _leader_step(L: _Leader, f, x, k: int) -> np.ndarray:
    """LeaderPlanner.step for every episode at once; returns ``nbatch x 3`` um."""
    p = L.p
    fn = _norm(f)
    remaining = L.goal - x
    dist = _norm(remaining)
    xi = np.full(len(fn), np.nan)
    step = np.zeros_like(remaining)
    done = L.done | (dist < p.goal_tolerance)                                   # eq. 24
    hold = ~done & (fn >= L.max_force)
    mode = np.where(done, _L["done"], np.where(hold, _L["hold"], 0)).astype(np.int8)
    moving = ~done & ~hold
    first = moving & ~L.started                                                 # eqs. 22-23
    rest = moving & L.started
    approach = np.zeros(len(fn), bool)
    if first.any():
        s0 = _initial_step(remaining, fn, L.K, L.max_force, L.max_step, p.initial_step_fraction)
        step = np.where(_c(first), s0, step)
        mode = np.where(first, _L["initial"], mode).astype(np.int8)
    if rest.any():
        x3 = _pace_factor(fn, L.force_prev, p.k_dF, p.k_F, p.reference_force)     # eq. 3
        x3 = np.minimum(np.maximum(x3, p.xi_min), p.xi_max)
        prev_len = _norm(L.step_prev)
        length = np.minimum(np.maximum(x3 * prev_len, p.min_step), L.max_step)   # eqs. 2, 4
        approach = rest & (L.approaching | (length > dist))                      # eqs. 26-27
        with np.errstate(divide="ignore", invalid="ignore"):
            s_tr = remaining * _c(length / np.where(dist > 0, dist, 1.0))
        s = s_tr
        if approach.any():
            s_ap, gain = _approach_step(L.step_prev, remaining, fn, L.K, L.max_force, p.approach_gain_min,
                                        p.approach_gain_max)
            s = np.where(_c(approach), s_ap, s_tr)
            x3 = np.where(approach, gain, x3)
        n = _norm(s)
        over = n > L.max_step                                                    # eq. 4
        s = np.where(_c(over), s * _c(L.max_step / np.where(over, n, 1.0)), s)
        step = _sel(_c(rest), s, step)
        xi = _sel(rest, x3, xi)
        mode = np.where(rest, np.where(approach, _L["approach"], _L["transport"]), mode).astype(np.int8)
    if p.method == "robust" and k < p.ramp_steps:
        # LeaderPlanner's robust ramp: the step length ramps up to x_am over ramp_steps steps.
        ramp = L.max_step * (k + 1) / (p.ramp_steps + 1)
        n = _norm(step)
        over = (mode != _L["hold"]) & (n > ramp)
        step = np.where(_c(over), step * _c(ramp / np.where(over, n, 1.0)), step)
    L.done = done
    L.started = L.started | first
    L.approaching = L.approaching | approach
    L.force_prev = fn
    L.step_prev = np.where(_c(mode != _L["done"]), step, L.step_prev)
    L.xi, L.mode = xi, mode
    return step


# ---------------------------------------------------------------------------------------------
# The follower: FollowerPlanner / CompensationFollower, batched.
# ---------------------------------------------------------------------------------------------
class _Follower(_State):
    _shared = ("weights", "rate_by_case")

    def __init__(self, scenarios, params, following: bool):
        S = scenarios
        p = self.p = params
        self.following = following
        n = len(S)
        self.desired = np.array([s.follower.desired_force_mN for s in S], float)
        self.desired_norm = _norm(self.desired)
        self.K = np.array([s.wire.stiffness for s in S], float)
        self.l0 = np.array([s.wire.natural_length for s in S], float)
        self.max_force = np.array([s.max_force_mN for s in S], float)
        self.max_step = np.array([s.follower.max_step_um for s in S], float)
        self.weights = np.zeros((p.window, p.window))                           # eq. 14, by count
        for m in range(1, p.window + 1):
            self.weights[m - 1, :m] = estimator_weights(m, p.gamma1)
        # LeaderStepEstimator
        self.estimate = np.zeros((n, 3))
        self.est_errors = np.zeros((n, p.window, 3))                             # newest first
        self.est_count = np.zeros(n, int)
        # FollowerPlanner
        self.has_prev = np.zeros(n, bool)            # _force_prev is not None
        self.force_prev = np.zeros((n, 3))
        self.wire_prev = np.zeros((n, 3))
        self.position_prev = np.zeros((n, 3))
        self.theta_prev = np.zeros(n)
        self.comp_prev = np.zeros((n, 3))
        self.follow_prev = np.zeros((n, 3))
        self.confidence = np.full(n, float(p.initial_confidence))
        self.xi_c_state = np.ones(n)
        self.estimated = np.zeros(n, bool)
        self.errors = np.zeros((n, p.done_window + 1))   # ring buffer of |F - F_d|
        self.slack_active = np.zeros(n, bool)            # _slack is not None
        self.slack_dir = np.zeros((n, 3))
        self.slack_len = np.zeros(n)
        self.slack_steps = np.zeros(n, int)
        self.done = np.zeros(n, bool)
        self.rate_by_case = np.array([0.0] + [{"slow": p.k_slow, "moderate": p.k_moderate,
                                               "quick": p.k_quick}[CASE_RATE[c]] for c in range(1, 10)])
        self.diag: dict[str, np.ndarray] = {}
        # method="robust": the filter, and the per-episode noise level make_planners gives it.
        self.robust = p.method == "robust"
        if self.robust:
            self.force_noise = np.array([max(s.sensor.reading_noise_mN, 0.01) for s in S], float)
            self.kf = _Kalman(self.K, self.l0, self.force_noise, p)
            self.innovation = np.zeros((n, 3))
            self.slack_level = np.maximum(p.slack_force, p.slack_sigmas * np.sqrt(3.0) * self.force_noise)
        else:
            self.slack_level = np.full(n, float(p.slack_force))

    def take(self, idx):
        super().take(idx)
        if self.robust:
            self.kf.take(idx)


def _angle_to_desired(f, fd, f_norm=None, fd_norm=None):
    """planners.compensation.angle_to_desired (eq. 6) on arrays: ``atan2(|F × F_d|, F · F_d)``."""
    f1, f2, f3 = f[:, 0], f[:, 1], f[:, 2]
    g1, g2, g3 = fd[:, 0], fd[:, 1], fd[:, 2]
    a1, a2, a3 = f2 * g3 - f3 * g2, f3 * g1 - f1 * g3, f1 * g2 - f2 * g1
    return np.arctan2(np.sqrt(a1 * a1 + a2 * a2 + a3 * a3), f1 * g1 + f2 * g2 + f3 * g3)


def _angle_step(theta, theta_prev, k_p1, k_i1, max_angle_step):
    """planners.compensation.angle_step (eq. 7) on arrays."""
    step = k_p1 * (theta - theta_prev) + k_i1 * theta
    return np.minimum(np.minimum(np.maximum(step, -max_angle_step), max_angle_step), theta)


def _rotate_towards(f, fd, angle, vectors):
    """planners.compensation.rodrigues (eq. 8), the matrix built as there, applied to ``vectors``.

    ``R = I + sin(α) [k]x + (1 - cos(α)) [k]x²`` about ``k = F × F_d / |F × F_d|``; the
    identity where ``|F × F_d| < 1e-12`` or the angle is 0.
    """
    f1, f2, f3 = f[:, 0], f[:, 1], f[:, 2]
    g1, g2, g3 = fd[:, 0], fd[:, 1], fd[:, 2]
    a1, a2, a3 = f2 * g3 - f3 * g2, f3 * g1 - f1 * g3, f1 * g2 - f2 * g1
    n = np.sqrt(a1 * a1 + a2 * a2 + a3 * a3)
    ident = (n < 1e-12) | (angle == 0.0)
    n = np.where(ident, 1.0, n)
    k1, k2, k3 = a1 / n, a2 / n, a3 / n
    s, c = np.sin(angle), np.cos(angle)
    v = 1.0 - c
    one, zero = np.where(ident, 1.0, 0.0), np.zeros(len(ident))
    rows = ((c + k1 * k1 * v, k1 * k2 * v - k3 * s, k1 * k3 * v + k2 * s),
            (k2 * k1 * v + k3 * s, c + k2 * k2 * v, k2 * k3 * v - k1 * s),
            (k3 * k1 * v - k2 * s, k3 * k2 * v + k1 * s, c + k3 * k3 * v))
    eye = ((one, zero, zero), (zero, one, zero), (zero, zero, one))
    R = [[np.where(ident, eye[r][q], rows[r][q]) for q in range(3)] for r in range(3)]
    out = []
    for x in vectors:             # planners.compensation.rotate: (R_i0 x_0 + R_i1 x_1) + R_i2 x_2
        x0, x1, x2 = x[:, 0], x[:, 1], x[:, 2]
        out.append(np.stack([R[r][0] * x0 + R[r][1] * x1 + R[r][2] * x2 for r in range(3)], -1))
    return out


def _compensate(F: _Follower, f, f_prev, theta_prev, theta, norm, d):
    """planners.compensation.compensate (eqs. 6-11) on arrays: (direction, magnitude, theta, dθ).

    ``theta`` (eq. 6), ``norm`` (``|F|``) and ``d`` (``wire_vector(F)``) are passed in:
    the caller has them already.
    """
    p = F.p
    fd = F.desired
    dtheta = _angle_step(theta, theta_prev, p.k_p1, p.k_i1, p.max_angle_step)
    rd, ru = _rotate_towards(f, fd, dtheta, (d, f / _c(np.where(norm > 0, norm, 1.0))))   # R d, R F/|F|
    c1 = d - rd                                                                  # eq. 9
    c2 = magnitude_compensation(_c(norm), _c(_norm(f_prev)), _c(F.desired_norm), ru, _c(F.K),
                                p.k_p2, p.k_i2)                                  # eq. 10
    return c1, c2, theta, dtheta


def _confidence_factor(err, fe, fm, p, rate_by_case):
    """planners.confidence.confidence_factor and confidence_case (eqs. 19-20) on arrays."""
    within = err <= p.eps_confidence
    slow = (fe * fm >= 0) & (np.abs(fe) > np.abs(fm))
    moderate = ~slow & (fe * fm <= 0) & (fe * (fe + fm) > 0)
    same = fe * fm >= 0
    other = np.where(same, np.where((fm > 0) | (fe > 0), 2, np.where((fm < 0) | (fe < 0), 4, 9)),
                     np.where(fe >= 0, 5, 8))
    case = np.where(slow, np.where((fe > 0) | ((fe == 0) & (fm >= 0)), 1, 3),
                    np.where(moderate, np.where(fe > 0, 6, 7), other))
    xi = np.where(within, np.exp(-p.k_xi1 * (err - p.eps_confidence)), np.exp(-rate_by_case[case] * err))
    return xi, np.where(within, 0, case)


def _estimator_update(F: _Follower, reconstructed, mask):
    """LeaderStepEstimator.update (eq. 14) for the episodes in ``mask``."""
    err = reconstructed - F.estimate
    errors = _sel(mask[:, None, None], np.concatenate([err[:, None], F.est_errors[:, :-1]], axis=1),
                  F.est_errors)
    count = np.where(mask, np.minimum(F.est_count + 1, F.p.window), F.est_count)
    w = F.weights[np.maximum(count, 1) - 1]                                      # nbatch x window
    correction = np.zeros_like(err)
    for i in range(F.p.window):
        correction = correction + w[:, i:i + 1] * errors[:, i]
    F.estimate = _sel(_c(mask), F.estimate + correction, F.estimate)
    F.est_errors, F.est_count = errors, count


def _cap_step(first, second, max_step):
    """planners.follower.cap_step on arrays: (step, s)."""
    n1 = _norm(first)
    over = n1 >= max_step
    total = first + second
    fits = _norm(total) <= max_step
    bb, ab, aa = _dot(second, second), _dot(first, second), _dot(first, first)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (-ab + np.sqrt(np.maximum(ab * ab - bb * (aa - max_step * max_step), 0.0))) / bb
        s = np.minimum(np.maximum(s, 0.0), 1.0)
        s = np.where(over, 0.0, np.where(fits, 1.0, s))
        step = np.where(_c(over), first * _c(max_step / np.where(over, n1, 1.0)),
                        np.where(_c(fits), total, first + _c(s) * second))
    return step, s


def _taut_step(F: _Follower, f, fn, executed, k: int, taut: np.ndarray):
    """FollowerPlanner._taut_step for every episode; the state changes only where ``taut``."""
    p = F.p
    n = len(fn)
    nan = np.full(n, np.nan)
    reconstructed, xi_c, case, pred_err = np.zeros((n, 3)), nan.copy(), np.full(n, -1), nan.copy()
    first = ~F.has_prev
    mode = np.where(first, _F["initial"] if k == 0 else _F["resume"], _F["track"])
    follow = np.zeros((n, 3))
    theta_now = _angle_to_desired(f, F.desired, fn, F.desired_norm)                  # eq. 6
    f_prev = _sel(_c(first), f, F.force_prev)
    theta_prev = _sel(first, theta_now, F.theta_prev)
    K, l0 = _c(F.K), _c(F.l0)
    d_now = wire_vector(f, K, l0, fn)
    track = taut & ~first
    if F.following and F.robust:                                                     # robust
        conf = F.kf.confidence() if p.robust_confidence == "filter" else np.ones(n)
        F.confidence = np.where(track, conf, F.confidence)
        fm = following_motion(_c(F.confidence), F.kf.x[:, 3:], F.follow_prev)
        follow = np.where(_c(track), fm, follow)
        reconstructed = np.where(_c(track), F.innovation, reconstructed)
    elif F.following and track.any():
        rec = executed + d_now - F.wire_prev                                          # eq. 13
        expected = _expected_force(F.force_prev, F.comp_prev, K, l0, p.expected_force,
                                   F.estimate, F.follow_prev, F.wire_prev)           # eq. 15
        error = expected - f                                                          # eq. 16
        pe = _norm(error)
        xi, cs = _confidence_factor(pe, _norm(expected) - F.desired_norm, fn - F.desired_norm,
                                    p, F.rate_by_case)                                # eqs. 17, 19, 20
        upd = track & F.estimated                                                     # eqs. 18, 21
        conf = np.minimum(np.maximum(xi * F.confidence, p.min_confidence), 1.0)
        F.confidence = _sel(upd, conf, F.confidence)
        F.xi_c_state = _sel(track, xi, F.xi_c_state)
        F.estimated = F.estimated | track
        _estimator_update(F, rec, track)                                              # eq. 14
        fm = following_motion(_c(F.confidence), F.estimate, F.follow_prev)            # eq. 12
        follow = _sel(_c(track), fm, follow)
        reconstructed = _sel(_c(track), rec, reconstructed)
        xi_c, case, pred_err = _sel(track, xi, xi_c), _sel(track, cs, case), _sel(track, pe, pred_err)
    c1, c2, theta, dtheta = _compensate(F, f, f_prev, theta_prev, theta_now, fn, d_now)   # eqs. 6-11

    # eq. 25, with the trap guarded.
    done_tol, still_tol = p.done_tolerance, p.leader_still
    if F.robust:                          # what the sensor's noise and the filter's uncertainty allow
        done_tol, still_tol = F.kf.done_tolerances(p.done_tolerance, p.leader_still)
    window_full = (k + 1) > p.done_window
    last = F.errors[:, k % (p.done_window + 1)]
    force_held = window_full & (F.errors.max(axis=1) < done_tol)
    if F.following:
        est = F.kf.x[:, 3:] if F.robust else F.estimate
        leader_still = (_norm(est) < still_tol) & (_norm(follow) < still_tol)
    else:
        leader_still = np.ones(n, bool)
    undone = F.done & (last > 2 * done_tol)
    newly = ~undone & force_held & leader_still & (mode == _F["track"])
    done = np.where(undone, False, np.where(newly, True, F.done))

    first_part = follow + c2
    step, s = _cap_step(first_part, c1, F.max_step)                                  # eq. 5
    n_first = _norm(first_part)
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(n_first > 0, np.minimum(1.0, F.max_step / np.where(n_first > 0, n_first, 1.0)), 1.0)
    comp_applied = c2 * _c(scale) + c1 * _c(s)
    follow = follow * _c(scale)
    if done.any():
        dd = _c(done)
        step = np.where(dd, 0.0, step)
        comp_applied = np.where(dd, 0.0, comp_applied)
        follow = np.where(dd, 0.0, follow)
        mode = np.where(done, _F["done"], mode)

    t = _c(taut)
    F.done = _sel(taut, done, F.done)
    F.slack_active = np.where(taut, False, F.slack_active)
    F.slack_steps = np.where(taut, 0, F.slack_steps)
    F.has_prev = F.has_prev | taut
    F.force_prev = _sel(t, f, F.force_prev)
    F.wire_prev = _sel(t, d_now, F.wire_prev)      # wire_vector(force_prev), kept for eq. 13
    F.theta_prev = _sel(taut, theta, F.theta_prev)
    F.comp_prev = _sel(t, comp_applied, F.comp_prev)
    F.follow_prev = _sel(t, follow, F.follow_prev)
    return step, dict(mode=mode, compensation=comp_applied, direction_compensation=c1,
                      magnitude_compensation=c2, following=follow, reconstructed=reconstructed,
                      xi_c=xi_c, case=case, theta=theta, angle_step=dtheta, prediction_error=pred_err)


def _recovery_step(d, m, l0, max_step):
    """planners.slack.recovery_step (eqs. 28-31) on arrays: (step, rule code)."""
    m_norm = _norm(m)
    retreat = m_norm < 1e-9
    e = m / _c(np.where(retreat, 1.0, m_norm))
    de, dd = _dot(d, e), _dot(d, d)
    across_sq = dd - de * de
    line = across_sq <= l0 * l0                                                  # eq. 28
    root = np.sqrt(np.maximum(de * de - dd + l0 * l0, 0.0))
    s = np.minimum(np.abs(de - root), np.abs(de + root))                         # eq. 29
    sign = np.where(np.sign(de) == 0, 1.0, np.sign(de))
    s30 = -_c(s) * e * _c(sign)                                                  # eq. 30
    w = d - _c(de) * e
    s31 = -(d - _c(l0) * unit(w))                                                # eq. 31: -Δm̃
    step = np.where(_c(retreat), -unit(d) * _c(max_step), np.where(_c(line), s30, s31))
    rule = np.where(retreat, _R["retreat"], np.where(line, _R["eq30"], _R["eq31"]))
    n = _norm(step)
    over = ~retreat & (n > max_step)
    step = np.where(_c(over), step * _c(max_step / np.where(over, n, 1.0)), step)
    return step, rule


def _slack_step(F: _Follower, slack: np.ndarray):
    """FollowerPlanner._slack_step for the episodes in ``slack``: (step, rule code)."""
    p = F.p
    n = len(slack)
    step = F.slack_dir * _c(F.slack_len)                                         # repeat
    rule = np.full(n, _R["repeat"])
    new = slack & ~F.slack_active
    if new.any():
        i = np.flatnonzero(new)
        none = ~F.has_prev[i]
        # Slack before any taut reading: back away along -F_d.
        d_ret = -F.desired[i] / _c(F.desired_norm[i])
        d = wire_vector(F.force_prev[i], _c(F.K[i]), _c(F.l0[i]))
        rs, rr = _recovery_step(d, F.follow_prev[i], F.l0[i], F.max_step[i])     # eqs. 28-31
        rs_short, _ = _recovery_step(d, F.follow_prev[i], F.l0[i], np.full(len(i), p.slack_repeat_step))
        rs = np.where(_c(rr == _R["retreat"]), rs_short, rs)
        nn = _norm(rs)
        with np.errstate(divide="ignore", invalid="ignore"):
            direction = np.where(_c(nn > 0), rs / _c(np.where(nn > 0, nn, 1.0)), -d / _c(_norm(d)))
        length = np.minimum(np.maximum(nn, 1e-3), p.slack_repeat_step)
        # After eq. 31's step, or one of eq. 30's that points too little away from the leader,
        # the follower backs away along the wire (FollowerPlanner._slack_step).
        away = -d / _c(_norm(d))
        across = (rr == _R["eq31"]) | (np.einsum("ij,ij->i", direction, away) < p.slack_min_away)
        direction = np.where(_c(across), away, direction)
        direction = np.where(_c(none), d_ret, direction)
        length = np.where(none, p.slack_repeat_step, length)
        st = np.where(_c(none), d_ret * p.slack_repeat_step, rs)
        rule[i] = np.where(none, _R["retreat"], rr)
        step[i] = st
        F.slack_dir[i], F.slack_len[i] = direction, length
        F.slack_active[i] = True
        F.confidence[i] = np.maximum(F.confidence[i] * p.slack_confidence, p.min_confidence)
        F.estimate[i] = 0.0                                                      # estimator.reset()
        F.est_errors[i] = 0.0
        F.est_count[i] = 0
        F.estimated[i] = False
    s = _c(slack)
    F.slack_steps = np.where(slack, F.slack_steps + 1, F.slack_steps)
    F.has_prev = F.has_prev & ~slack
    F.follow_prev = np.where(s, 0.0, F.follow_prev)
    F.comp_prev = np.where(s, 0.0, F.comp_prev)
    F.done = F.done & ~slack
    return step, rule


# ---------------------------------------------------------------------------------------------
# The robust follower's filter: planners.robust.WireKalmanFilter, batched.
# ---------------------------------------------------------------------------------------------
_I3 = np.eye(3)


def _outer(u):
    return u[:, :, None] * u[:, None, :]


class _Kalman(_State):
    """WireKalmanFilter for every episode: ``x`` nbatch x 6 (wire vector, leader step, um), ``P`` nbatch x 6 x 6."""

    def __init__(self, K, l0, force_noise, p):
        n = len(K)
        self.K, self.l0 = K, l0
        self.force_noise = np.maximum(force_noise, 1e-3)
        self.q_across = float(p.leader_accel)
        la = getattr(p, "leader_accel_along", None)
        self.q_along = float(p.leader_accel if la is None else la)
        self.q_d = float(p.stage_noise)
        self.v0 = float(p.initial_velocity)
        self.x = np.zeros((n, 6))
        self.P = np.zeros((n, 6, 6))
        self.P[:, 3:, 3:] = self.v0 ** 2 * _I3
        self.initialised = np.zeros(n, bool)

    def reset(self, mask, keep_velocity: bool):
        """WireKalmanFilter.reset for the episodes in ``mask``."""
        v, Pv = self.x[:, 3:].copy(), self.P[:, 3:, 3:].copy()
        x = np.zeros_like(self.x)
        P = np.zeros_like(self.P)
        P[:, 3:, 3:] = self.v0 ** 2 * _I3
        if keep_velocity:
            x[:, 3:] = v
            P[:, 3:, 3:] = Pv + self.q_along ** 2 * _I3
        self.x = np.where(_c(mask), x, self.x)
        self.P = np.where(mask[:, None, None], P, self.P)
        self.initialised = self.initialised & ~mask

    def predict(self, executed, mask):
        """WireKalmanFilter.predict for the initialised episodes in ``mask``."""
        m = mask & self.initialised
        x, P = self.x, self.P
        u = unit(x[:, :3])
        uu = _outer(u)
        qv = self.q_across ** 2 * (_I3 - uu) + self.q_along ** 2 * uu
        Q = np.zeros_like(P)
        Q[:, :3, :3] = self.q_d ** 2 * _I3 + qv / 4.0
        Q[:, 3:, 3:] = qv
        x3 = x[:, :3] + x[:, 3:] - executed
        F = np.eye(6)
        F[:3, 3:] = _I3
        Pn = F @ P @ F.T + Q
        self.x = np.where(_c(m), np.concatenate([x3, x[:, 3:]], axis=1), x)
        self.P = np.where(m[:, None, None], Pn, P)

    def update(self, f, mask):
        """WireKalmanFilter.update for the episodes in ``mask``; returns the innovation (nbatch x 3 um)."""
        K, l0, sig = _c(self.K), _c(self.l0), self.force_noise
        z = wire_vector(f, K, l0)
        fn = _norm(f)
        along = (sig / self.K) ** 2
        across = (sig * (1.0 / self.K + self.l0 / np.maximum(fn, 1e-9))) ** 2
        innov_out = np.zeros_like(f)
        init = mask & ~self.initialised
        if init.any():                                     # measurement_covariance
            uf = unit(f)
            uuf = _outer(uf)
            R = along[:, None, None] * uuf + across[:, None, None] * (_I3 - uuf)
            P0 = self.P.copy()
            P0[:, :3, :3] = R
            P0[:, :3, 3:] = 0.0
            P0[:, 3:, :3] = 0.0
            x0 = self.x.copy()
            x0[:, :3] = z
            self.x = np.where(_c(init), x0, self.x)
            self.P = np.where(init[:, None, None], P0, self.P)
        upd = mask & self.initialised
        if upd.any():
            i = np.flatnonzero(upd)
            x, P = self.x[i], self.P[i]
            u = unit(x[:, :3])
            axis = np.argmin(np.abs(u), axis=1)
            e1 = _cross(u, _I3[axis])
            e1 = e1 / _c(_norm(e1))
            e2 = _cross(u, e1)
            B = np.stack([u, e1, e2], axis=1)                  # rows: along, across, across
            H = np.zeros((len(i), 3, 6))
            H[:, :, :3] = B
            Rm = np.zeros((len(i), 3, 3))
            Rm[:, 0, 0], Rm[:, 1, 1], Rm[:, 2, 2] = along[i], across[i], across[i]
            zi = z[i]
            innovation = np.stack([_norm(zi) - _norm(x[:, :3]), _dot(e1, zi), _dot(e2, zi)], axis=1)
            HT = np.swapaxes(H, 1, 2)
            S = H @ P @ HT + Rm
            Kg = np.swapaxes(np.linalg.solve(S, H @ P), 1, 2)
            xn = x + (Kg @ innovation[:, :, None])[:, :, 0]
            IKH = np.eye(6) - Kg @ H
            Pn = IKH @ P @ np.swapaxes(IKH, 1, 2) + Kg @ Rm @ np.swapaxes(Kg, 1, 2)
            Pn = 0.5 * (Pn + np.swapaxes(Pn, 1, 2))
            self.x[i], self.P[i] = xn, Pn
            innov_out[i] = (np.swapaxes(B, 1, 2) @ innovation[:, :, None])[:, :, 0]
        self.initialised = self.initialised | mask
        return innov_out

    def done_tolerances(self, done_tolerance, leader_still):
        """WireKalmanFilter.done_tolerances: eq. 25's tolerances widened (mN, um), per episode."""
        v = self.x[:, 3:]
        along = np.abs(_dot(v, unit(self.x[:, :3])))
        var = self.P[:, 3, 3] + self.P[:, 4, 4] + self.P[:, 5, 5]
        still = leader_still + np.where(along < leader_still, np.sqrt(var), 0.0)
        return np.maximum(done_tolerance, 1.5 * np.sqrt(3.0) * self.force_noise), still

    def force(self):
        return tension(self.x[:, :3], _c(self.K), _c(self.l0))

    def confidence(self):
        v = self.x[:, 3:]
        v2 = _dot(v, v)
        tr = self.P[:, 3, 3] + self.P[:, 4, 4] + self.P[:, 5, 5]
        return v2 / (v2 + tr + 1e-12)


def _follower_step(F: _Follower, f, x, k: int, diagnostics: bool = True):
    """FollowerPlanner.step for every episode at once: (step ``nbatch x 3`` um, diagnostics)."""
    p = F.p
    fn = _norm(f)
    executed = np.zeros_like(x) if k == 0 else x - F.position_prev
    F.position_prev = x
    if F.robust:                          # noise-aware slack test, filtered force
        live = fn > F.slack_level
        F.kf.predict(executed, live)
        inn = F.kf.update(f, live)
        F.innovation = np.where(_c(live), inn, F.innovation)
        if (~live).any():
            F.kf.reset(~live, keep_velocity=k > 0)
        f = np.where(_c(live), F.kf.force(), f)
        fn = np.where(live, _norm(f), fn)
    F.errors[:, k % (p.done_window + 1)] = _norm(f - F.desired)
    slack = fn <= F.slack_level
    taut = ~slack
    n = len(fn)
    if taut.any():
        step_t, diag = _taut_step(F, f, fn, executed, k, taut)
    else:
        step_t, diag = np.zeros((n, 3)), None
    if slack.any():
        step_s, rule = _slack_step(F, slack)
        step = np.where(_c(slack), step_s, step_t)
    else:
        rule, step = np.zeros(n, int), step_t
    if not diagnostics:
        return step, None
    # FollowerDiagnostics of the step (slack: the defaults but confidence/estimate/rule).
    z, nan, s = np.zeros((n, 3)), np.full(n, np.nan), _c(slack)
    d = diag or dict(mode=np.zeros(n, int), compensation=z, direction_compensation=z,
                     magnitude_compensation=z, following=z, reconstructed=z, xi_c=nan, case=np.full(n, -1),
                     theta=nan, angle_step=nan, prediction_error=nan)
    out = {name: np.where(s if d[name].ndim == 2 else slack, z if d[name].ndim == 2 else nan, d[name])
           for name in ("compensation", "direction_compensation", "magnitude_compensation", "following",
                        "reconstructed", "xi_c", "theta", "angle_step", "prediction_error")}
    out["case"] = np.where(slack, -1, d["case"])
    out["follower_mode"] = np.where(slack, _F["slack"], d["mode"])
    out["slack_rule"] = np.where(slack, rule, _R[""])
    out["confidence"] = F.confidence.copy()
    out["estimate"] = (np.where(_c(slack), F.estimate, F.kf.x[:, 3:]) if F.robust else F.estimate.copy())
    return step, out


# ---------------------------------------------------------------------------------------------
# The episode loop: comanip.episode.run_episode, batched.
# ---------------------------------------------------------------------------------------------
@dataclass
class BatchResult:
    """The outcome of :func:`run_batch`.

    ``metrics[name]`` is an array of ``nbatch`` values, element i equal to
    ``run_episode(scenarios[i], method, params, seeds[i]).metrics[name]`` (forces mN,
    positions um, counts in steps; see :func:`comanip.episode.compute_metrics`).
    ``n_steps`` (``nbatch``) is each episode's logged steps. With ``keep_log`` the
    log holds arrays ``nbatch x nstep x 3`` (vectors) and ``nbatch x nstep``
    (scalars, mode codes), ``nstep`` the longest episode, NaN (-1 for codes) past
    each episode's end; :meth:`episode_log` gives one episode's log in
    :class:`~comanip.episode.EpisodeResult`'s form.
    """

    scenarios: list[Scenario]
    method: str
    params: PlannerParams
    seeds: np.ndarray
    metrics: dict[str, np.ndarray]
    n_steps: np.ndarray
    log: dict[str, np.ndarray] | None = None
    extras: dict = _field(default_factory=dict)

    @property
    def nbatch(self) -> int:
        return len(self.seeds)

    @property
    def episode_steps(self) -> int:
        """The total number of simulated episode-steps."""
        return int(self.n_steps.sum())

    def episode_metrics(self, i: int) -> dict[str, float]:
        return {name: float(v[i]) for name, v in self.metrics.items()}

    def episode_log(self, i: int) -> dict[str, np.ndarray]:
        """Episode i's log, truncated to its length, with modes as strings (as ``EpisodeResult.log``)."""
        if self.log is None:
            raise ValueError("run_batch(..., keep_log=True) keeps the log")
        n = int(self.n_steps[i])
        out = {}
        for name, arr in self.log.items():
            v = arr[i, :n]
            if name in _CODES:
                table = {"leader_mode": LEADER_MODES, "follower_mode": FOLLOWER_MODES,
                         "slack_rule": SLACK_RULES}[name]
                v = np.asarray([table[c] for c in v], dtype=object)
            out[name] = v
        return out

    def summary(self) -> dict[str, float]:
        """Means over the batch (success is then a rate)."""
        return {name: float(np.nanmean(v)) if np.isfinite(v).any() else float("nan")
                for name, v in self.metrics.items()}


#: Bench features the batched bench does not model (scenario key -> value that switches it off).
_UNSUPPORTED = {"sensor.drift_mN": 0.0, "sensor.spike_rate": 0.0, "sensor.dropout_rate": 0.0,
                "sensor.saturation_mN": 0.0, "belief.stiffness": 0.0, "belief.natural_length": 0.0}


#: Faults that run_batch applies (bench.faults.FaultInjector.command for the leader).
_FAULTS_MODELLED = ("block_start", "block_steps", "reverse_start", "reverse_steps")


def _active(k: int, start: np.ndarray, steps: np.ndarray) -> np.ndarray:
    """bench.faults._active on arrays."""
    return (steps > 0) & (start <= k) & (k < start + steps)


def check_supported(scenario: Scenario) -> None:
    """Raise ``NotImplementedError`` naming a feature of ``scenario`` that :func:`run_batch` lacks.

    The batched bench is the clean one: noise, rounding, bias and averaging, and of the
    faults only a blocked or reversed leader; no drift, spikes, dropouts, saturation,
    stale or missing readings or missed steps (use :func:`run_episode` for those).
    """
    d = scenario.to_dict()
    for key, off in _UNSUPPORTED.items():
        sec, name = key.split(".")
        if d.get(sec, {}).get(name, off) != off:
            raise NotImplementedError(f"{scenario.name}: {key} is not modelled by run_batch")
    for name, value in d.get("faults", {}).items():
        if value and name not in _FAULTS_MODELLED and name != "tare_arm":    # tare_arm: see tare_step
            raise NotImplementedError(f"{scenario.name}: faults.{name} is not modelled by run_batch")


#: Methods whose follower run_batch models.
BATCH_METHODS = tuple(m for m in ("proposed", "comparative", "robust") if m in METHODS)


def fp_method_unsupported(method: str) -> bool:
    return method not in BATCH_METHODS


def random_scenario(rng: np.random.Generator, base: Scenario | str = "paper", name: str = "random",
                    goal_um: tuple[float, float] = (100.0, 600.0), force_mN: tuple[float, float] = (30.0, 150.0),
                    max_turn_deg: float = 10.0, noise_mN: tuple[float, float] = (0.0, 0.5),
                    max_steps: int | None = None) -> Scenario:
    """A variant of ``base`` drawn from ``rng``: goal, desired and initial force, noise, seed.

    The goal lies ``goal_um`` (um) from the leader's start in a random direction; the
    desired and initial forces have magnitudes in ``force_mN`` (mN, kept below the limit)
    and directions within ``max_turn_deg`` of the base's initial force; the sensor noise
    (mN per axis) is uniform in ``noise_mN``.
    """
    base = base if isinstance(base, Scenario) else load_scenario(base)

    def turned(v, deg):
        u = np.asarray(v, float) / np.linalg.norm(v)
        w = np.cross(u, rng.standard_normal(3))
        w /= np.linalg.norm(w)
        a = np.radians(rng.uniform(0.0, deg))
        return u * np.cos(a) + w * np.sin(a)

    hi = min(force_mN[1], 0.9 * base.max_force_mN)
    direction = rng.standard_normal(3)
    goal = np.asarray(base.leader.start_um) + direction / np.linalg.norm(direction) * rng.uniform(*goal_um)
    f0 = turned(base.follower.initial_force_mN, max_turn_deg) * rng.uniform(force_mN[0], hi)
    fd = turned(base.follower.initial_force_mN, max_turn_deg) * rng.uniform(force_mN[0], hi)
    over = {"name": name, "seed": int(rng.integers(0, 2**31 - 1)), "leader.goal_um": tuple(goal.round(3)),
            "follower.initial_force_mN": tuple(f0.round(3)), "follower.desired_force_mN": tuple(fd.round(3)),
            "sensor.noise_mN": float(round(rng.uniform(*noise_mN), 4))}
    if max_steps is not None:
        over["max_steps"] = int(max_steps)
    return base.with_overrides(**over)


def _as_list(scenarios, seeds):
    if isinstance(scenarios, (Scenario, str)):
        scenarios = [scenarios]
    scenarios = [s if isinstance(s, Scenario) else load_scenario(s) for s in scenarios]
    if seeds is None:
        seeds = [s.seed for s in scenarios]
    elif isinstance(seeds, (int, np.integer)):
        seeds = [int(seeds)] * len(scenarios)
    seeds = [int(x) for x in seeds]
    if len(scenarios) == 1 and len(seeds) > 1:
        scenarios = scenarios * len(seeds)
    if len(scenarios) != len(seeds):
        raise ValueError(f"{len(scenarios)} scenarios but {len(seeds)} seeds")
    return scenarios, seeds


def run_batch(scenarios: Scenario | str | Sequence[Scenario | str] = "paper", method: str = "proposed",
              params: PlannerParams | str | None = None, seeds: int | Iterable[int] | None = None,
              max_steps: int | None = None, settle_steps: int = 0, keep_log: bool = False,
              noise: str = "episode") -> BatchResult:
    """Run ``nbatch`` episodes together; the same result as ``run_episode`` on each.

    ``scenarios``: one scenario (name, path or :class:`Scenario`), repeated for every
    seed, or one per episode. ``seeds``: one per episode (default: each scenario's
    seed). ``max_steps``: for all (default: each scenario's own). ``params``: one
    :class:`PlannerParams` for the whole batch. ``keep_log`` keeps the per-step log
    (``nbatch x nstep x 3``; memory grows with both).

    ``noise="episode"`` (default) draws each episode's sensor noise from its own two
    generators, exactly as :func:`run_episode` does; ``noise="batch"`` draws the whole
    batch's from one generator seeded by all the seeds: the same distribution, other
    draws, and much faster for large batches (one call instead of 2 x nbatch).
    """
    if noise not in ("episode", "batch"):
        raise ValueError(f"noise must be 'episode' or 'batch', got {noise!r}")
    from comanip.episode import canonical_method
    method = canonical_method(method)
    if fp_method_unsupported(method):
        raise NotImplementedError(f"run_batch does not model the {method!r} follower yet (use run_episode)")
    scenarios, seeds = _as_list(scenarios, seeds)
    for s in {id(s): s for s in scenarios}.values():
        check_supported(s)
    params = load_params(params)
    leader_method, follower_cls, follower_method = METHODS[method]
    from dataclasses import replace
    lp = replace(params.leader, method=leader_method)
    fp = replace(params.follower, method=follower_method)
    following = bool(follower_cls.following)

    N = len(scenarios)
    limit = np.array([s.max_steps if max_steps is None else int(max_steps) for s in scenarios])
    nstep = int(limit.max())
    bench = _Bench(scenarios, seeds, noise)
    leader = _Leader(scenarios, lp)
    follower = _Follower(scenarios, fp, following)
    states = (bench, leader, follower)

    # Streaming metrics (compute_metrics, one step at a time): a state like the others,
    # compacted with them; an episode's values are written out when it ends.
    acc = _State()
    acc.fd = np.array([s.follower.desired_force_mN for s in scenarios], float)
    acc.fmax = np.array([s.max_force_mN for s in scenarios], float)
    acc.tol_in = 0.1 * _norm(acc.fd)
    acc.limit = limit
    acc.idx = np.arange(N)
    acc.peak, acc.peak_meas, acc.err_sq, acc.err = (np.zeros(N) for _ in range(4))
    acc.last_out, acc.both_done_at = np.full(N, -1), np.full(N, -1)
    acc.slack_events, acc.over, acc.steps = (np.zeros(N, int) for _ in range(3))
    acc.prev_slack = np.zeros(N, bool)
    acc.retired = np.zeros(N, bool)
    acc.final_x_a = np.zeros((N, 3))
    fs = [getattr(s, "faults", None) for s in scenarios]
    acc.block = np.array([[f.block_start, f.block_steps] if f else [0, 0] for f in fs], int)
    acc.reverse = np.array([[f.reverse_start, f.reverse_steps] if f else [0, 0] for f in fs], int)
    faulty = bool(acc.block[:, 1].any() or acc.reverse[:, 1].any())
    keys = ("peak", "peak_meas", "err_sq", "err", "last_out", "both_done_at", "slack_events", "over",
            "steps", "final_x_a")
    out = {name: np.empty_like(getattr(acc, name)) for name in keys}
    states = (bench, leader, follower, acc)
    log = None
    if keep_log:
        log = {name: np.full((N, nstep, 3), np.nan) for name in _VECTORS}
        log.update({name: np.full((N, nstep), np.nan) for name in _SCALARS})
        log.update({name: np.full((N, nstep), -1, np.int8) for name in _CODES})

    with np.errstate(invalid="ignore", divide="ignore"):
        for k in range(nstep):
            if len(acc.idx) == 0:
                break
            xa, xb = bench.x_a, bench.x_b
            f_b = bench.force_on_follower()
            za, zb = bench.noise_for(k)
            f_b_meas = bench.read(f_b, zb)
            f_a_meas = bench.read(-f_b, za)
            step_a = _leader_step(leader, f_a_meas, xa - bench.origin_a, k)
            step_b, fdg = _follower_step(follower, f_b_meas, xb - bench.origin_b, k, diagnostics=keep_log)
            fnorm = _norm(f_b)
            slack_now = fnorm == 0.0
            if log is not None:
                row = {"x_a": xa, "x_b": xb, "force_b": f_b, "force_b_meas": f_b_meas,
                       "force_a_meas": f_a_meas, "step_a": step_a, "step_b": step_b,
                       "force_norm": fnorm, "xi_a": leader.xi, "leader_done": leader.done.astype(float),
                       "follower_done": follower.done.astype(float), "slack": slack_now.astype(float),
                       "leader_mode": leader.mode, **fdg}
                w = ~acc.retired                            # an ended episode's log stops with it
                for name, arr in log.items():
                    arr[acc.idx[w], k] = row[name][w]
            # compute_metrics, streamed
            e = _norm(f_b - acc.fd)
            acc.peak = np.maximum(acc.peak, fnorm)
            acc.peak_meas = np.maximum(acc.peak_meas, _norm(f_b_meas))
            acc.last_out = np.where(e <= acc.tol_in, acc.last_out, k)
            acc.err_sq = acc.err_sq + e * e
            acc.err = e
            if k > 0:
                acc.slack_events = acc.slack_events + (slack_now & ~acc.prev_slack)
            acc.prev_slack = slack_now
            acc.over = acc.over + (fnorm > acc.fmax)
            acc.steps = acc.steps + 1
            cmd_a = step_a
            if faulty:                                      # FaultInjector.command("leader")
                blocked = _active(k, acc.block[:, 0], acc.block[:, 1])
                reversed_ = ~blocked & _active(k, acc.reverse[:, 0], acc.reverse[:, 1])
                cmd_a = np.where(_c(blocked), 0.0, np.where(_c(reversed_), -step_a, step_a))
            bench.move(cmd_a, step_b)
            acc.final_x_a = bench.x_a                       # where the leader's stage ended up
            both = leader.done & follower.done
            acc.both_done_at = np.where(both, np.where(acc.both_done_at < 0, k, acc.both_done_at), -1)
            finished = ((both & (k - acc.both_done_at >= settle_steps)) | (k + 1 >= acc.limit)) & ~acc.retired
            if finished.any():
                gone = np.flatnonzero(finished)
                for name in keys:
                    out[name][acc.idx[gone]] = getattr(acc, name)[gone]
                # An ended episode is written out at once but stays in the arrays (its values
                # no longer count) until a tenth of them have ended: compacting costs a copy
                # of every array.
                acc.retired = acc.retired | finished
                if acc.retired.mean() > 0.1 or acc.retired.all():
                    keep = np.flatnonzero(~acc.retired)
                    for st in states:
                        st.take(keep)
    acc = out
    fmax = np.array([s.max_force_mN for s in scenarios], float)
    goal = np.array([s.leader.goal_um for s in scenarios], float)
    out_done_at = acc["both_done_at"]

    steps = acc["steps"]
    n = steps.astype(float)
    settle = np.where(acc["last_out"] < 0, 0.0,
                      np.where(acc["last_out"] + 1 < steps, acc["last_out"] + 1.0, np.nan))
    pos_err = _norm(acc["final_x_a"] - goal)
    done_at = out_done_at
    metrics = {
        "peak_force_mN": acc["peak"],
        "peak_force_measured_mN": acc["peak_meas"],
        "settle_step": settle,
        "done_step": np.where(done_at >= 0, done_at.astype(float), np.nan),
        "steps": n,
        "final_force_error_mN": acc["err"],
        "final_position_error_um": pos_err,
        "rms_force_error_mN": np.sqrt(acc["err_sq"] / n),
        "slack_events": acc["slack_events"].astype(float),
        "over_limit_steps": acc["over"].astype(float),
        "success": ((done_at >= 0) & (acc["err"] <= 10.0) & (pos_err <= 1.0)
                    & (acc["peak"] <= fmax)).astype(float),
    }
    result = BatchResult(scenarios=scenarios, method=method, params=params, seeds=np.asarray(seeds),
                         metrics=metrics, n_steps=steps, log=None)
    if log is not None:
        result.log = log
        result.extras["both_done_at"] = done_at
        result.extras["final_x_a"] = acc["final_x_a"]
    return result


def log_metrics(result: BatchResult, i: int) -> dict[str, float]:
    """Episode i's metrics recomputed from its batched log by :func:`comanip.episode.compute_metrics`."""
    lg = result.episode_log(i)
    at = int(result.extras["both_done_at"][i])
    return compute_metrics(lg, result.scenarios[i], at if at >= 0 else None,
                           final_leader_um=result.extras["final_x_a"][i])


# ---------------------------------------------------------------------------------------------
# Sweeps on an executor (local processes or Dask).
# ---------------------------------------------------------------------------------------------
def run_chunk(job: dict) -> dict[str, list]:
    """One chunk of a sweep, on a worker: ``job`` holds plain data (scenario dicts, seeds, ...).

    Returns the chunk's metrics as lists (picklable and small).
    """
    from comanip.scenarios import scenario_from_dict
    scen = [scenario_from_dict(d) for d in job["scenarios"]]
    res = run_batch(scen, job["method"], load_params(job.get("params")), job["seeds"],
                    max_steps=job.get("max_steps"), settle_steps=job.get("settle_steps", 0))
    return {name: v.tolist() for name, v in res.metrics.items()}


def sweep(scenarios, seeds, method: str = "proposed", params: PlannerParams | None = None,
          executor=None, chunk: int = 1000, max_steps: int | None = None, desc: str = "sweep",
          progress: bool = True) -> dict[str, np.ndarray]:
    """Many episodes, cut into chunks of ``chunk`` run by :func:`run_batch` on ``executor``.

    ``executor`` is one of :func:`comanip.executors.get_executor`'s (default: this
    process). Returns ``{metric: array over episodes}`` in the order of the episodes.
    """
    from comanip.config import record_to_dict
    from comanip.executors import SerialExecutor
    scenarios, seeds = _as_list(scenarios, seeds)
    p = load_params(params)
    pdict = {"leader": record_to_dict(p.leader), "follower": record_to_dict(p.follower)}
    jobs = []
    for lo in range(0, len(seeds), chunk):
        jobs.append({"scenarios": [s.to_dict() for s in scenarios[lo:lo + chunk]], "seeds": seeds[lo:lo + chunk],
                     "method": method, "params": pdict, "max_steps": max_steps})
    executor = executor or SerialExecutor()
    parts: list = [None] * len(jobs)
    for i, res in executor.map(run_chunk, jobs, desc=desc, progress=progress):
        parts[i] = res
    return {name: np.concatenate([np.asarray(r[name], float) for r in parts]) for name in METRIC_NAMES}


