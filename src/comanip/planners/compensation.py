"""The follower's compensation motion, eqs. 6-11.

Two incremental PI laws act on what the follower's own sensor reads: one turns
the wire towards the desired force's direction (eqs. 6-9), the other drives the
force's magnitude to the desired one (eq. 10). Eq. 11 adds them.

Forces in mN, stiffness in mN/um, lengths and increments in um, angles in rad.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from comanip.wire import norm3, wire_vector

__all__ = [
    "angle_to_desired",
    "angle_step",
    "rotation_towards",
    "rodrigues",
    "rotate",
    "direction_compensation",
    "magnitude_compensation",
    "Compensation",
    "compensate",
]


def angle_to_desired(force_mN: np.ndarray, desired_force_mN: np.ndarray) -> float:
    """Eq. 6: the angle (rad) between the measured and the desired force.

    Computed as ``atan2(|F × F_d|, F · F_d)``, the same angle as eq. 6's arccos but
    well conditioned near zero, where the wire ends up: arccos turns a rounding error
    of 1e-16 in its argument into 1e-8 rad at an angle of 1e-8.
    """
    f1, f2, f3 = float(force_mN[0]), float(force_mN[1]), float(force_mN[2])
    g1, g2, g3 = float(desired_force_mN[0]), float(desired_force_mN[1]), float(desired_force_mN[2])
    a1, a2, a3 = f2 * g3 - f3 * g2, f3 * g1 - f1 * g3, f1 * g2 - f2 * g1
    return math.atan2(math.sqrt(a1 * a1 + a2 * a2 + a3 * a3), f1 * g1 + f2 * g2 + f3 * g3)


def angle_step(theta: float, theta_prev: float, k_p1: float, k_i1: float,
               max_angle_step: float) -> float:
    """Eq. 7: the incremental PI law on the angle, ``k_p1 (θ(k) - θ(k-1)) + k_i1 θ(k)``.

    The paper caps the step above at ``Δθ_m``; it is capped below at ``-Δθ_m`` too,
    so that a fast fall of ``θ`` cannot command a large turn the other way, and
    never beyond ``θ`` itself, so that one step never turns past the desired
    direction. Angles in rad.
    """
    step = k_p1 * (theta - theta_prev) + k_i1 * theta
    return float(min(max(step, -max_angle_step), max_angle_step, theta))


def rotation_towards(force_mN: np.ndarray, desired_force_mN: np.ndarray, angle: float) -> np.ndarray:
    """Eq. 8: ``R = Rot(F × F_d / |F × F_d|, Δθ)``, the turn by ``angle`` rad towards ``F_d``.

    Parallel (or zero) forces have no rotation axis; the rotation is then the identity.
    Returns a 3x3 rotation matrix.
    """
    axis = np.cross(force_mN, desired_force_mN)
    n = np.linalg.norm(axis)
    if n < 1e-12 or angle == 0.0:
        return np.eye(3)
    return Rotation.from_rotvec(axis * (angle / n)).as_matrix()


def rodrigues(force_mN: np.ndarray, desired_force_mN: np.ndarray, angle: float) -> np.ndarray:
    """Eq. 8 by Rodrigues' formula: the same matrix as :func:`rotation_towards`, faster.

    ``R = I + sin(α) [k]x + (1 - cos(α)) [k]x²`` with ``k`` the unit axis ``F × F_d``.
    The planner's step uses this; a test holds it equal to scipy's ``Rotation``.
    """
    f1, f2, f3 = float(force_mN[0]), float(force_mN[1]), float(force_mN[2])
    g1, g2, g3 = float(desired_force_mN[0]), float(desired_force_mN[1]), float(desired_force_mN[2])
    a1, a2, a3 = f2 * g3 - f3 * g2, f3 * g1 - f1 * g3, f1 * g2 - f2 * g1
    n = math.sqrt(a1 * a1 + a2 * a2 + a3 * a3)
    if n < 1e-12 or angle == 0.0:
        return np.eye(3)
    k1, k2, k3 = a1 / n, a2 / n, a3 / n
    s, c = math.sin(angle), math.cos(angle)
    v = 1.0 - c
    return np.array([[c + k1 * k1 * v, k1 * k2 * v - k3 * s, k1 * k3 * v + k2 * s],
                     [k2 * k1 * v + k3 * s, c + k2 * k2 * v, k2 * k3 * v - k1 * s],
                     [k3 * k1 * v - k2 * s, k3 * k2 * v + k1 * s, c + k3 * k3 * v]])


def direction_compensation(force_mN: np.ndarray, rotation: np.ndarray, stiffness: float,
                           natural_length: float, wire_um: np.ndarray | None = None) -> np.ndarray:
    """Eq. 9: ``Δc_b1 = (I - R)(F/K + l0 F/|F|)``, in um.

    The follower moves so that the wire vector ``d`` becomes ``R d``: the wire turns
    by the angle of ``R`` and keeps its length, so the force keeps its magnitude.
    ``wire_um``, if given, is ``wire_vector(force_mN)`` already computed.
    """
    d = wire_vector(force_mN, stiffness, natural_length) if wire_um is None else wire_um
    return d - rotate(rotation, d)


def rotate(rotation: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``R v`` for a 3x3 ``R``, summed row by row as ``(R_i0 v_0 + R_i1 v_1) + R_i2 v_2``.

    The batched code sums in the same order on whole arrays, so the two agree to the last
    bit (``R @ v`` may use another order).
    """
    (a, b, c), (d, e, f), (g, h, i) = rotation.tolist()
    x, y, z = float(v[0]), float(v[1]), float(v[2])
    return np.array([a * x + b * y + c * z, d * x + e * y + f * z, g * x + h * y + i * z])


def magnitude_compensation(force_norm: float, force_norm_prev: float, desired_norm: float,
                           direction: np.ndarray, stiffness: float, k_p2: float,
                           k_i2: float) -> np.ndarray:
    """Eq. 10: the incremental PI law on the force's magnitude, in um.

    ``[k_p2 (|F(k)| - |F(k-1)|) + k_i2 (|F(k)| - |F_d|)] / K`` along ``direction``,
    which is the rotated wire direction ``R F / |F|``. A force above the desired one
    gives a step towards the leader, which shortens the wire.
    """
    gain = (k_p2 * (force_norm - force_norm_prev) + k_i2 * (force_norm - desired_norm)) / stiffness
    return gain * np.asarray(direction, float)


@dataclass(frozen=True)
class Compensation:
    """The parts of one compensation step (eq. 11): all in um except ``theta`` and ``angle_step`` (rad)."""

    total: np.ndarray
    direction: np.ndarray
    magnitude: np.ndarray
    theta: float
    angle_step: float


def compensate(force_mN: np.ndarray, force_prev_mN: np.ndarray, theta_prev: float,
               desired_force_mN: np.ndarray, stiffness: float, natural_length: float,
               k_p1: float, k_i1: float, max_angle_step: float, k_p2: float,
               k_i2: float, wire_um: np.ndarray | None = None) -> Compensation:
    """Eqs. 6-11: the compensation ``Δc_b = Δc_b1 + Δc_b2`` for a taut wire.

    ``force_prev_mN`` and ``theta_prev`` are the previous step's force and angle;
    at the first step pass the current ones (no proportional term yet).
    """
    f = np.asarray(force_mN, float)
    fd = np.asarray(desired_force_mN, float)
    theta = angle_to_desired(f, fd)
    dtheta = angle_step(theta, theta_prev, k_p1, k_i1, max_angle_step)
    rot = rodrigues(f, fd, dtheta)
    c1 = direction_compensation(f, rot, stiffness, natural_length, wire_um)
    norm = norm3(f)
    c2 = magnitude_compensation(norm, norm3(np.asarray(force_prev_mN, float)), norm3(fd),
                                rotate(rot, f / norm), stiffness, k_p2, k_i2)
    return Compensation(total=c1 + c2, direction=c1, magnitude=c2, theta=theta, angle_step=dtheta)
