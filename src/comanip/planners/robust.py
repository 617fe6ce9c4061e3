"""The robust follower's estimate of the leader: a Kalman filter built on the wire model.

Eq. 13 rebuilds the leader's move from the change of the force *direction* times
``l0`` (~3200 um): at a few mN of sensor noise the reconstruction is noise. The
robust follower (``FollowerPlanner(..., method="robust")``) instead keeps a
Kalman filter whose state is the wire vector ``d = x_a - x_b`` (um) and the
leader's step per planning step ``v`` (um)::

    d(k+1) = d(k) + v(k) - Δx_b(k)     (Δx_b: the follower's own executed step, a known input)
    v(k+1) = v(k) + w,  w ~ N(0, Q_v),  Q_v = q_across^2 (I - u u^T) + q_along^2 u u^T

measured by ``z = wire_vector(F)`` with the anisotropic covariance of the wire law's
Jacobian ``J = I/K + l0/|F| (I - u u^T)``: along the wire ``sigma_F/K`` (hundredths
of a um), across it ``sigma_F (1/K + l0/|F|)`` (tens of um). So the wire's length,
which sets the force, is measured precisely, and its direction is smoothed. The
process noise is anisotropic too (``u``: the current wire direction): the leader's
pace law changes its step by up to ~1.5 um from one step to the next as the force
changes, and that change must be followed at once along the wire (where the
measurement allows it) while the direction of the leader's motion, seen only
through noisy directions, is averaged over many steps.

Each update keeps the length that its part along the predicted wire says (a turn across it
would also lengthen the wire by ``t²/2|d|``). A low reading (below the noise-aware slack level)
is fused only if the filter's prediction makes a taut wire its likelier cause
(:func:`predicted_force`, :func:`taut_log_odds`).

The filter gives the follower a filtered force ``tension(d̂)`` for its compensation
(eqs. 6-11) and its done test (eq. 25), the leader's step ``v̂`` for the following
motion (eq. 12), and a confidence from its own uncertainty:
``C = |v̂|^2 / (|v̂|^2 + tr P_v)`` (a shrinkage weight; 1 when the step is well known).

Units: um, mN, mN/um.
"""

from __future__ import annotations

import math

import numpy as np

from comanip import vec3
from comanip.jit import kernel
from comanip.wire import tension3, wire_vector3

__all__ = ["WireKalmanFilter", "measurement_covariance", "kalman_reset", "kalman_predict", "kalman_update",
           "kalman_confidence", "kalman_done_tolerances", "kalman_velocity_variance", "along_variance",
           "taut_log_odds", "predicted_force", "below_chance", "along_across"]


@kernel
def measurement_covariance(force_mN, force_noise_mN, stiffness, natural_length):
    """Covariance (um², 3x3) of ``wire_vector(F)`` for a reading with ``force_noise_mN`` per axis.

    ``J sigma^2 J^T`` with ``J = I/K + l0/|F| (I - u u^T)``: ``sigma/K`` along the wire,
    ``sigma (1/K + l0/|F|)`` across it.
    """
    fn = vec3.norm(force_mN)
    u = vec3.unit(force_mN)
    along = (force_noise_mN / stiffness) ** 2
    across = (force_noise_mN * (1.0 / stiffness + natural_length / max(fn, 1e-9))) ** 2
    R = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            R[i, j] = along_across(along, across, u, i, j)
    return R


@kernel
def kalman_reset(x, P, initial_velocity_um, accel_along_um, keep_velocity):
    """Forget the wire vector (the next :func:`kalman_update` takes it from its reading).

    With ``keep_velocity`` the leader's step and its uncertainty are kept, only widened by
    ``accel_along_um²`` (:meth:`WireKalmanFilter.reset`; the robust follower instead keeps the
    whole state through one slack reading and forgets all of it at the second).
    """
    for i in range(6):
        for j in range(6):
            if not (keep_velocity and i >= 3 and j >= 3):
                P[i, j] = 0.0
        if not (keep_velocity and i >= 3):
            x[i] = 0.0
    for i in range(3, 6):
        P[i, i] += accel_along_um ** 2 if keep_velocity else initial_velocity_um ** 2


@kernel
def along_variance(P, u):
    """``u^T P_d u`` (um²): the filter's variance of the wire vector (um) along the unit vector ``u``."""
    acc = 0.0
    for i in range(3):
        for j in range(3):
            acc += u[i] * P[i, j] * u[j]
    return acc


@kernel
def kalman_velocity_variance(P):
    """``tr P_v`` (um²): the uncertainty of the leader's step."""
    return P[3, 3] + P[4, 4] + P[5, 5]


@kernel
def kalman_confidence(x, P):
    """``|v̂|² / (|v̂|² + tr P_v)`` in [0, 1]."""
    v2 = x[3] * x[3] + x[4] * x[4] + x[5] * x[5]
    return v2 / (v2 + kalman_velocity_variance(P) + 1e-12)


@kernel
def kalman_done_tolerances(x, P, force_noise_mN, done_tolerance_mN, leader_still_um):
    """Eq. 25's tolerances widened to what this filter can tell apart (mN, um).

    The force: at least ``1.5 sqrt(3) sigma_F`` (a reading's error norm; rounding to counts
    leaves a bias that no filter removes). The leader's step: ``leader_still`` plus the
    filter's standard deviation of it, ``sqrt(tr P_v)``, but only while the step's component
    along the wire (which the filter knows to hundredths of a um) is itself below
    ``leader_still``; otherwise ``leader_still`` alone.
    """
    along = abs(vec3.dot((x[3], x[4], x[5]), vec3.unit((x[0], x[1], x[2]))))
    still = leader_still_um + (math.sqrt(kalman_velocity_variance(P)) if along < leader_still_um else 0.0)
    return max(done_tolerance_mN, 1.5 * math.sqrt(3.0) * force_noise_mN), still


@kernel
def kalman_predict(x, P, executed_um, accel_across_um, accel_along_um, stage_noise_um):
    """Propagate one step with the follower's executed step (um) as the known input:
    ``d += v - Δx_b``, ``P = F P F^T + Q`` (``F = [[I, I], [0, I]]``)."""
    u = vec3.unit((x[0], x[1], x[2]))
    qa, ql, qd = accel_across_um ** 2, accel_along_um ** 2, stage_noise_um ** 2
    for i in range(3):
        x[i] = x[i] + x[3 + i] - executed_um[i]
    # F P F^T by blocks: [[A + B + C + D, B + D], [C + D, D]] with P = [[A, B], [C, D]].
    for i in range(3):
        for j in range(3):
            a, b, c, d = P[i, j], P[i, 3 + j], P[3 + i, j], P[3 + i, 3 + j]
            uu = u[i] * u[j]
            qv = qa * ((1.0 if i == j else 0.0) - uu) + ql * uu
            P[i, j] = ((a + b) + c) + d + ((qd if i == j else 0.0) + qv / 4.0)
            P[i, 3 + j] = b + d
            P[3 + i, j] = c + d
            P[3 + i, 3 + j] = d + qv


@kernel
def _cholesky3(S, floor):
    """The Cholesky factor's entries ``(l00, l10, l20, l11, l21, l22)`` of a symmetric 3x3 ``S``
    that is a positive semi-definite matrix plus a diagonal of at least ``floor`` (a covariance
    plus a measurement's): each pivot, a Schur complement of ``S``, is then at least ``floor``,
    and is kept so where rounding would take it below (a filter told a process noise of 1e9 um
    adds 1e18 to entries whose difference is 1e-6)."""
    l00 = math.sqrt(max(S[0, 0], floor))
    l10 = S[1, 0] / l00
    l20 = S[2, 0] / l00
    l11 = math.sqrt(max(S[1, 1] - l10 * l10, floor))
    l21 = (S[2, 1] - l20 * l10) / l11
    l22 = math.sqrt(max(S[2, 2] - l20 * l20 - l21 * l21, floor))
    return l00, l10, l20, l11, l21, l22


@kernel
def _solve3(S, b, floor):
    """``S^-1 b`` for ``S`` as :func:`_cholesky3` takes it."""
    l00, l10, l20, l11, l21, l22 = _cholesky3(S, floor)
    y0 = b[0] / l00
    y1 = (b[1] - l10 * y0) / l11
    y2 = (b[2] - l20 * y0 - l21 * y1) / l22
    z2 = y2 / l22
    z1 = (y1 - l21 * z2) / l11
    z0 = (y0 - l10 * z1 - l20 * z2) / l00
    return (z0, z1, z2)


@kernel
def _product(A, B, out, transpose_b):
    """``out = A B`` (``A B^T`` when ``transpose_b``) for 6 x 6 matrices, each sum in index order."""
    for i in range(6):
        for j in range(6):
            acc = 0.0
            for m in range(6):
                acc += A[i, m] * (B[j, m] if transpose_b else B[m, j])
            out[i, j] = acc


@kernel
def kalman_update(x, P, work, initialised, force_mN, force_noise_mN, stiffness, natural_length):
    """Fuse a taut reading (mN); returns the innovation (um, in the bench frame; zero when the
    filter takes its first reading, ``initialised`` false).

    An extended update in the predicted wire's own frame: the wire's length ``|z|`` (precise)
    and the two components of ``z`` across the predicted direction (noisy). In a fixed frame
    the direction noise would also shorten the measured length by ``l0 θ²/2`` (~1 um at
    2 mN), a bias the length measurement must not carry; for the same reason the updated wire
    keeps the length its along part says (the across part alone would lengthen it by
    ``t²/2|d|``). Joseph form: ``P`` stays symmetric.
    """
    z = wire_vector3(force_mN, stiffness, natural_length)
    if not initialised:
        R = measurement_covariance(force_mN, force_noise_mN, stiffness, natural_length)
        for i in range(3):
            x[i] = z[i]
            for j in range(3):
                P[i, j] = R[i, j]
                P[i, 3 + j] = 0.0
                P[3 + i, j] = 0.0
        return (0.0, 0.0, 0.0)
    d_prev = (x[0], x[1], x[2])
    length_prev = vec3.norm(d_prev)
    u = vec3.unit(d_prev)
    a0, a1, a2 = abs(u[0]), abs(u[1]), abs(u[2])
    axis = (1.0, 0.0, 0.0) if (a0 <= a1 and a0 <= a2) else ((0.0, 1.0, 0.0) if a1 <= a2 else (0.0, 0.0, 1.0))
    e1 = vec3.cross(u, axis)
    n1 = vec3.norm(e1)
    e1 = (e1[0] / n1, e1[1] / n1, e1[2] / n1)
    e2 = vec3.cross(u, e1)
    B = (u, e1, e2)                                        # rows: along, across, across
    fn = vec3.norm(force_mN)
    along = (force_noise_mN / stiffness) ** 2
    across = (force_noise_mN * (1.0 / stiffness + natural_length / max(fn, 1e-9))) ** 2
    Rm = (along, across, across)
    innovation = (vec3.norm(z) - vec3.norm((x[0], x[1], x[2])), vec3.dot(e1, z), vec3.dot(e2, z))
    # Scratch (work: 4 x 6 x 6, kept by the caller so that a step allocates nothing):
    # PH = P H^T (6 x 3) with H = [B, 0], S = H P H^T + Rm (3 x 3), the gain G = P H^T S^-1
    # (6 x 3), IKH = I - G H (6 x 6), T = IKH P.
    PH, S, G, IKH = work[0], work[1], work[2], work[3]
    for i in range(6):
        for r in range(3):
            PH[i, r] = P[i, 0] * B[r][0] + P[i, 1] * B[r][1] + P[i, 2] * B[r][2]
    for r in range(3):
        for c in range(3):
            S[r, c] = B[r][0] * PH[0, c] + B[r][1] * PH[1, c] + B[r][2] * PH[2, c] + (Rm[r] if r == c else 0.0)
    for i in range(6):
        g = _solve3(S, (PH[i, 0], PH[i, 1], PH[i, 2]), min(along, across))
        G[i, 0], G[i, 1], G[i, 2] = g[0], g[1], g[2]
    for i in range(6):
        x[i] += G[i, 0] * innovation[0] + G[i, 1] * innovation[1] + G[i, 2] * innovation[2]
    # The wire keeps the length that the update's part along the predicted wire says: a turn of
    # t um across it would also lengthen it by t²/2|d| (a noisy reading turns the wire by tens of
    # um, which would stretch a 3 mm wire by tenths of a um, tens of mN on a stiff one).
    kept = length_prev + vec3.dot((x[0] - d_prev[0], x[1] - d_prev[1], x[2] - d_prev[2]), u)
    now = vec3.norm((x[0], x[1], x[2]))
    if kept > 0.0 and now > 0.0:
        for i in range(3):
            x[i] *= kept / now
    for i in range(6):
        for j in range(6):
            h = (G[i, 0] * B[0][j] + G[i, 1] * B[1][j] + G[i, 2] * B[2][j]) if j < 3 else 0.0
            IKH[i, j] = (1.0 if i == j else 0.0) - h
    # Joseph form: P = IKH P IKH^T + G Rm G^T, then symmetrised. T = IKH P goes into PH's slot
    # (PH is used up), the new P into S's.
    T = work[0]
    _product(IKH, P, T, False)
    Pn = work[1]
    _product(T, IKH, Pn, True)
    for i in range(6):
        for j in range(6):
            Pn[i, j] += G[i, 0] * Rm[0] * G[j, 0] + G[i, 1] * Rm[1] * G[j, 1] + G[i, 2] * Rm[2] * G[j, 2]
    for i in range(6):
        for j in range(6):
            P[i, j] = 0.5 * (Pn[i, j] + Pn[j, i])
    return (B[0][0] * innovation[0] + B[1][0] * innovation[1] + B[2][0] * innovation[2],
            B[0][1] * innovation[0] + B[1][1] * innovation[1] + B[2][1] * innovation[2],
            B[0][2] * innovation[0] + B[1][2] * innovation[1] + B[2][2] * innovation[2])


@kernel
def _log_det3(S, floor):
    """``log det S`` for ``S`` as :func:`_cholesky3` takes it (its factor's diagonal)."""
    l00, _, _, l11, _, l22 = _cholesky3(S, floor)
    return 2.0 * (math.log(l00) + math.log(l11) + math.log(l22))


@kernel
def below_chance(mean, sd):
    """The chance that a normal quantity of ``mean`` and standard deviation ``sd`` is below zero
    (``sd`` 0: 1 or 0)."""
    if sd <= 0.0:
        return 1.0 if mean <= 0.0 else 0.0
    return 0.5 * math.erfc(mean / (sd * math.sqrt(2.0)))


@kernel
def taut_log_odds(predicted_mN, S, reading_mN, force_noise_mN, shorter_chance, slack_prior, vouch_mN):
    """The log odds that a low reading (mN) came from a taut wire rather than a slack one.

    Taut: the reading is the predicted force plus noise, with the covariance ``S`` (mN², 3x3:
    the prediction's own and a reading's ``sigma² I``). Slack: the reading is noise about zero,
    ``sigma² I``. The prior chance of a slack wire: ``slack_prior``, or else the prediction's own
    chance that the wire is no longer than its natural length (``shorter_chance``). A prediction of
    at most ``vouch_mN`` vouches for nothing (-inf: slack).
    """
    if vec3.norm(predicted_mN) <= vouch_mN:
        return -math.inf
    sigma2 = force_noise_mN * force_noise_mN
    r = vec3.sub(reading_mN, predicted_mN)
    taut = -0.5 * (vec3.dot(r, _solve3(S, r, sigma2)) + _log_det3(S, sigma2))
    slack = -0.5 * (vec3.dot(reading_mN, reading_mN) / sigma2 + 3.0 * math.log(sigma2))
    prior = min(max(slack_prior + (1.0 - slack_prior) * shorter_chance, 1e-12), 1.0 - 1e-12)
    return taut - slack + math.log((1.0 - prior) / prior)


@kernel
def along_across(along, across, u, i, j):
    """Entry ``(i, j)`` of ``along u u^T + across (I - u u^T)``: a map that scales what lies
    along the unit vector ``u`` by ``along`` and what lies across it by ``across`` (the wire
    law's Jacobians have this form)."""
    return along * u[i] * u[j] + across * ((1.0 if i == j else 0.0) - u[i] * u[j])


@kernel
def predicted_force(x, P, S, force_noise_mN, stiffness, natural_length):
    """The filter's predicted force (mN) and its chance that the wire is no longer than
    ``natural_length``; fills ``S`` (3x3, mN²) with the covariance a reading then has:
    ``J P_d J^T + sigma² I``, ``J = dF/dd = K u u^T + |F̂|/|d̂| (I - u u^T)`` (the wire law's
    Jacobian; the length's variance is ``u^T P_d u``). um, mN, mN/um."""
    d = (x[0], x[1], x[2])
    length = vec3.norm(d)
    force = tension3(d, stiffness, natural_length)
    u = vec3.unit(d)
    a, b = stiffness, vec3.norm(force) / max(length, 1e-12)    # J along and across the wire
    sigma2 = force_noise_mN * force_noise_mN
    for i in range(3):
        for j in range(3):
            acc = 0.0
            for r in range(3):
                jr = along_across(a, b, u, i, r)
                for c in range(3):
                    jc = along_across(a, b, u, j, c)
                    acc += jr * P[r, c] * jc
            S[i, j] = acc + (sigma2 if i == j else 0.0)
    return force, below_chance(length - natural_length, math.sqrt(along_variance(P, u)))


class WireKalmanFilter:
    """State ``[d, v]``: the wire vector and the leader's step (um); see the module docstring.

    A holder of the filter's state for the kernels above (the follower keeps the same state
    in its own record). ``force_noise_mN``: standard deviation of one reading per axis (mN).
    ``leader_accel_um``: q_across, how much the leader's step may change per step across the
    wire (um). ``leader_accel_along_um``: q_along, the same along the wire (um).
    ``stage_noise_um``: process noise of ``d`` (unexecuted or rounded steps, um).
    ``initial_velocity_um``: prior standard deviation of the leader's step (um).
    """

    def __init__(self, stiffness: float, natural_length: float, force_noise_mN: float,
                 leader_accel_um: float, stage_noise_um: float, initial_velocity_um: float,
                 leader_accel_along_um: float | None = None):
        self.stiffness = float(stiffness)
        self.natural_length = float(natural_length)
        self.force_noise = max(float(force_noise_mN), 1e-3)
        self._q_across = float(leader_accel_um)
        self._q_along = float(leader_accel_um if leader_accel_along_um is None else leader_accel_along_um)
        self._q_d = float(stage_noise_um)
        self._v0 = float(initial_velocity_um)
        self.x = np.zeros(6)
        self.P = np.zeros((6, 6))
        self._work = np.zeros((4, 6, 6))
        self.reset()

    def reset(self, keep_velocity: bool = False) -> None:
        """Forget the wire vector; with ``keep_velocity`` keep the leader's step (widened)."""
        self.initialised = False
        kalman_reset(self.x, self.P, self._v0, self._q_along, bool(keep_velocity))

    @property
    def wire_um(self) -> np.ndarray:
        return self.x[:3].copy()

    @property
    def velocity_um(self) -> np.ndarray:
        """The estimated leader step (um per planning step)."""
        return self.x[3:].copy()

    @property
    def force_mN(self) -> np.ndarray:
        """The filtered force: the wire law applied to the estimated wire vector (mN)."""
        return np.array(tension3(tuple(self.x[:3].tolist()), self.stiffness, self.natural_length))

    @property
    def velocity_var_um2(self) -> float:
        """``tr P_v`` (um²): the uncertainty of the leader's step."""
        return float(kalman_velocity_variance(self.P))

    @property
    def confidence(self) -> float:
        """``|v̂|² / (|v̂|² + tr P_v)`` in [0, 1]."""
        return float(kalman_confidence(self.x, self.P))

    def done_tolerances(self, done_tolerance_mN: float, leader_still_um: float) -> tuple[float, float]:
        """Eq. 25's tolerances widened to what this filter can tell apart (mN, um)."""
        return kalman_done_tolerances(self.x, self.P, self.force_noise, done_tolerance_mN, leader_still_um)

    def predict(self, executed_um) -> None:
        """Propagate one step with the follower's executed step (um) as the known input."""
        if self.initialised:
            kalman_predict(self.x, self.P, tuple(float(v) for v in executed_um), self._q_across,
                           self._q_along, self._q_d)

    def update(self, force_mN) -> np.ndarray:
        """Fuse a taut reading (mN); return the innovation (um; zero at initialisation)."""
        out = kalman_update(self.x, self.P, self._work, self.initialised, tuple(float(v) for v in force_mN), self.force_noise,
                            self.stiffness, self.natural_length)
        self.initialised = True
        return np.array(out)
