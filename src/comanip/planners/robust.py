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

The filter gives the follower a filtered force ``tension(d̂)`` for its compensation
(eqs. 6-11) and its done test (eq. 25), the leader's step ``v̂`` for the following
motion (eq. 12), and a confidence from its own uncertainty:
``C = |v̂|^2 / (|v̂|^2 + tr P_v)`` (a shrinkage weight; 1 when the step is well known).

Units: um, mN, mN/um.
"""

from __future__ import annotations

import numpy as np

from comanip.wire import norm3, tension, unit, wire_vector

__all__ = ["WireKalmanFilter", "measurement_covariance"]

_I3 = np.eye(3)


def measurement_covariance(force_mN: np.ndarray, force_noise_mN: float, stiffness: float,
                           natural_length: float) -> np.ndarray:
    """Covariance (um^2) of ``wire_vector(F)`` for a reading with ``force_noise_mN`` per axis.

    ``J sigma^2 J^T`` with ``J = I/K + l0/|F| (I - u u^T)``: ``sigma/K`` along the wire,
    ``sigma (1/K + l0/|F|)`` across it.
    """
    f = np.asarray(force_mN, float)
    fn = norm3(f)
    u = unit(f)
    uu = np.outer(u, u)
    along = (force_noise_mN / stiffness) ** 2
    across = (force_noise_mN * (1.0 / stiffness + natural_length / max(fn, 1e-9))) ** 2
    return along * uu + across * (_I3 - uu)


class WireKalmanFilter:
    """State ``[d, v]``: the wire vector and the leader's step (um); see the module docstring.

    ``force_noise_mN``: standard deviation of one reading per axis (mN).
    ``leader_accel_um``: q_across, how much the leader's step may change per step across the wire (um).
    ``leader_accel_along_um``: q_along, the same along the wire (um).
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
        self.reset()

    def reset(self, keep_velocity: bool = False) -> None:
        """Forget the wire vector (the next :meth:`update` takes it from its reading).

        With ``keep_velocity`` the leader's step and its uncertainty are kept (a slack
        wire says nothing new about the leader's motion), only widened by the prior.
        """
        self.initialised = False
        if keep_velocity:
            v, Pv = self.x[3:].copy(), self.P[3:, 3:].copy()
        self.x = np.zeros(6)
        self.P = np.zeros((6, 6))
        self.P[3:, 3:] = self._v0 ** 2 * _I3
        if keep_velocity:
            self.x[3:] = v
            self.P[3:, 3:] = Pv + self._q_along ** 2 * _I3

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
        return tension(self.x[:3], self.stiffness, self.natural_length)

    @property
    def velocity_var_um2(self) -> float:
        """``tr P_v`` (um^2): the uncertainty of the leader's step."""
        return float(np.trace(self.P[3:, 3:]))

    @property
    def confidence(self) -> float:
        """``|v̂|^2 / (|v̂|^2 + tr P_v)`` in [0, 1]."""
        v2 = float(self.x[3:] @ self.x[3:])
        return v2 / (v2 + self.velocity_var_um2 + 1e-12)

    def done_tolerances(self, done_tolerance_mN: float, leader_still_um: float) -> tuple[float, float]:
        """Eq. 25's tolerances widened to what this filter can tell apart (mN, um).

        The force: at least ``1.5 sqrt(3) sigma_F`` (a reading's error norm; rounding to
        counts leaves a bias that no filter removes). The leader's step: ``leader_still``
        plus the filter's standard deviation of it, ``sqrt(tr P_v)``, but only while the
        step's component along the wire (which the filter knows to hundredths of a um)
        is itself below ``leader_still``; otherwise ``leader_still`` alone.
        """
        along = abs(float(self.x[3:] @ unit(self.x[:3])))
        still = leader_still_um + (np.sqrt(self.velocity_var_um2) if along < leader_still_um else 0.0)
        return max(done_tolerance_mN, 1.5 * np.sqrt(3.0) * self.force_noise), still

    def predict(self, executed_um: np.ndarray) -> None:
        """Propagate one step with the follower's executed step (um) as the known input."""
        if not self.initialised:
            return
        x, P = self.x, self.P
        u = unit(x[:3])
        uu = np.outer(u, u)
        qv = self._q_across ** 2 * (_I3 - uu) + self._q_along ** 2 * uu
        Q = np.zeros((6, 6))
        Q[:3, :3] = self._q_d ** 2 * _I3 + qv / 4.0      # the step change acts within the step too
        Q[3:, 3:] = qv
        x[:3] = x[:3] + x[3:] - np.asarray(executed_um, float)
        F = np.eye(6)
        F[:3, 3:] = _I3
        self.P = F @ P @ F.T + Q

    def update(self, force_mN: np.ndarray) -> np.ndarray:
        """Fuse a taut reading (mN); return the innovation (um, in the bench frame; zero at initialisation)."""
        z = wire_vector(force_mN, self.stiffness, self.natural_length)
        R = measurement_covariance(force_mN, self.force_noise, self.stiffness, self.natural_length)
        if not self.initialised:
            self.x[:3] = z
            self.P[:3, :3] = R
            self.P[:3, 3:] = 0.0
            self.P[3:, :3] = 0.0
            self.initialised = True
            return np.zeros(3)
        # Extended update in the predicted wire's own frame: the wire's length |z| (precise) and
        # the two components of z across the predicted direction (noisy). In a fixed frame the
        # direction noise would also shorten the measured length by l0 theta^2 / 2 (~1 um at
        # 2 mN), a bias the length measurement must not carry.
        u = unit(self.x[:3])
        e1 = np.cross(u, _I3[int(np.argmin(np.abs(u)))])
        e1 /= norm3(e1)
        e2 = np.cross(u, e1)
        B = np.vstack([u, e1, e2])                            # rows: along, across, across
        H = np.zeros((3, 6))
        H[:, :3] = B
        fn = norm3(force_mN)
        along = (self.force_noise / self.stiffness) ** 2
        across = (self.force_noise * (1.0 / self.stiffness + self.natural_length / max(fn, 1e-9))) ** 2
        Rm = np.diag([along, across, across])
        innovation = np.array([norm3(z) - norm3(self.x[:3]), e1 @ z, e2 @ z])
        P = self.P
        S = H @ P @ H.T + Rm
        Kg = np.linalg.solve(S, H @ P).T                       # (6, 3): P H^T S^-1
        self.x = self.x + Kg @ innovation
        IKH = np.eye(6) - Kg @ H
        self.P = IKH @ P @ IKH.T + Kg @ Rm @ Kg.T             # Joseph form: stays symmetric positive
        self.P = 0.5 * (self.P + self.P.T)
        return B.T @ innovation
