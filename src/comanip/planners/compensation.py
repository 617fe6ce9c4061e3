"""The follower's compensation motion, eqs. 6-11.

Two incremental PI laws act on what the follower's own sensor reads: one turns the wire
towards the desired force's direction (eqs. 6-9), the other drives the force's magnitude to
the desired one (eq. 10). Eq. 11 adds them.

Forces in mN, stiffness in mN/um, lengths and increments in um, angles in rad. Vectors are
3-tuples and rotations 3x3 tuples of rows (compiled kernels, :mod:`comanip.jit`).
"""

from __future__ import annotations

import math

import numpy as np

from comanip import vec3
from comanip.jit import kernel
from comanip.wire import wire_vector3

__all__ = ["angle_to_desired", "angle_step", "rotation_towards", "rodrigues", "rotate",
           "direction_compensation", "magnitude_compensation", "compensate"]

IDENTITY = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))


@kernel
def angle_to_desired(force_mN, desired_force_mN):
    """Eq. 6: the angle (rad) between the measured and the desired force.

    Computed as ``atan2(|F × F_d|, F · F_d)``, the same angle as eq. 6's arccos but well
    conditioned near zero, where the wire ends up: arccos turns a rounding error of 1e-16
    in its argument into 1e-8 rad at an angle of 1e-8.
    """
    return math.atan2(vec3.norm(vec3.cross(force_mN, desired_force_mN)), vec3.dot(force_mN, desired_force_mN))


@kernel
def angle_step(theta, theta_prev, k_p1, k_i1, max_angle_step):
    """Eq. 7: the incremental PI law on the angle, ``k_p1 (θ(k) - θ(k-1)) + k_i1 θ(k)``.

    The paper caps the step above at ``Δθ_m``; it is capped below at ``-Δθ_m`` too, so that
    a fast fall of ``θ`` cannot command a large turn the other way, and never beyond ``θ``
    itself, so that one step never turns past the desired direction. Angles in rad.
    """
    step = k_p1 * (theta - theta_prev) + k_i1 * theta
    return min(max(step, -max_angle_step), max_angle_step, theta)


@kernel
def rodrigues(force_mN, desired_force_mN, angle):
    """Eq. 8: ``R = Rot(F × F_d / |F × F_d|, Δθ)``, the turn by ``angle`` rad towards ``F_d``.

    By Rodrigues' formula ``R = I + sin(α) [k]x + (1 - cos(α)) [k]x²`` with ``k`` the unit
    axis ``F × F_d``. Parallel (or zero) forces have no axis: the identity. Rows of a 3x3.
    """
    a = vec3.cross(force_mN, desired_force_mN)
    n = vec3.norm(a)
    if n < 1e-12 or angle == 0.0:
        return IDENTITY
    k1, k2, k3 = a[0] / n, a[1] / n, a[2] / n
    s, c = math.sin(angle), math.cos(angle)
    v = 1.0 - c
    return ((c + k1 * k1 * v, k1 * k2 * v - k3 * s, k1 * k3 * v + k2 * s),
            (k2 * k1 * v + k3 * s, c + k2 * k2 * v, k2 * k3 * v - k1 * s),
            (k3 * k1 * v - k2 * s, k3 * k2 * v + k1 * s, c + k3 * k3 * v))


def rotation_towards(force_mN, desired_force_mN, angle: float) -> np.ndarray:
    """Eq. 8 by scipy's ``Rotation``: the reference :func:`rodrigues` is tested against.

    scipy is imported here, not with the module: it is a third of a second of every process's
    start, and the planners never call this."""
    from scipy.spatial.transform import Rotation
    axis = np.cross(force_mN, desired_force_mN)
    n = np.linalg.norm(axis)
    if n < 1e-12 or angle == 0.0:
        return np.eye(3)
    return Rotation.from_rotvec(axis * (angle / n)).as_matrix()


@kernel
def rotate(rotation, v):
    """``R v`` for a 3x3 ``R`` (rows)."""
    return (vec3.dot(rotation[0], v), vec3.dot(rotation[1], v), vec3.dot(rotation[2], v))


@kernel
def direction_compensation(force_mN, rotation, stiffness, natural_length):
    """Eq. 9: ``Δc_b1 = (I - R)(F/K + l0 F/|F|) = d - R d``, in um (``d`` the wire vector).

    The follower moves so that the wire vector ``d`` becomes ``R d``: the wire turns by the
    angle of ``R`` and keeps its length, so the force keeps its magnitude.
    """
    d = wire_vector3(force_mN, stiffness, natural_length)
    return vec3.sub(d, rotate(rotation, d))


@kernel
def magnitude_compensation(force_norm, force_norm_prev, desired_norm, direction, stiffness, k_p2, k_i2):
    """Eq. 10: the incremental PI law on the force's magnitude, in um.

    ``[k_p2 (|F(k)| - |F(k-1)|) + k_i2 (|F(k)| - |F_d|)] / K`` along ``direction``, which is
    the rotated wire direction ``R F / |F|``. A force above the desired one gives a step
    towards the leader, which shortens the wire.
    """
    gain = (k_p2 * (force_norm - force_norm_prev) + k_i2 * (force_norm - desired_norm)) / stiffness
    return vec3.scale(direction, gain)


@kernel
def compensate(force_mN, force_prev_mN, theta_prev, desired_force_mN, stiffness, natural_length,
               k_p1, k_i1, max_angle_step, k_p2, k_i2):
    """Eqs. 6-11: the compensation ``Δc_b = Δc_b1 + Δc_b2`` for a taut wire.

    Returns ``(direction, magnitude, theta, angle_step)``: the two parts (um; their sum is
    eq. 11's total), ``θ`` of eq. 6 and ``Δθ`` of eq. 7 (rad). ``force_prev_mN`` and
    ``theta_prev`` are the previous step's force and angle; at the first step pass the
    current ones (no proportional term yet).
    """
    theta = angle_to_desired(force_mN, desired_force_mN)
    dtheta = angle_step(theta, theta_prev, k_p1, k_i1, max_angle_step)
    rot = rodrigues(force_mN, desired_force_mN, dtheta)
    direction = direction_compensation(force_mN, rot, stiffness, natural_length)
    norm = vec3.norm(force_mN)
    magnitude = magnitude_compensation(norm, vec3.norm(force_prev_mN), vec3.norm(desired_force_mN),
                                       rotate(rot, (force_mN[0] / norm, force_mN[1] / norm, force_mN[2] / norm)), stiffness, k_p2, k_i2)
    return direction, magnitude, theta, dtheta
