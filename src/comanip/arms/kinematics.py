"""Kinematics of a serial arm of revolute joints: forward kinematics, the geometric Jacobian and
a damped-least-squares differential IK step, as compiled kernels on an :data:`ARM_MODEL` record.

A model is a table of Denavit-Hartenberg parameters, standard (``T_i = Rz(θ_i) Tz(d_i) Tx(a_i)
Rx(α_i)``, as Universal Robots publish theirs) or modified (Craig's: ``T_i = Rx(α_{i-1})
Tx(a_{i-1}) Rz(θ_i) Tz(d_i)``, as Franka Emika publish theirs), with ``θ_i = q_i + offset_i``, a
fixed transform from the last link to the tool, and the joints' position and speed limits.
Lengths are in the model's own unit (metres for the bundled models: ``comanip.arms.models``);
angles in rad; speeds in rad/s.

:func:`ik_step` turns a Cartesian increment of the tool (the model's length unit, in the arm's
base frame) into joint increments while it holds the tool's orientation, and takes only the
part of the step that keeps every joint within its speed and position limits and the arm's
manipulability above its floor; it says which limit cut the step (:data:`IK_REASONS`).
"""

from __future__ import annotations

import math

import numpy as np

from comanip.jit import kernel

__all__ = ["MAX_JOINTS", "ARM_MODEL", "IK_REASONS", "IK_OK", "IK_SPEED", "IK_LIMIT", "IK_SINGULAR",
           "frames", "tool_pose", "jacobian", "manipulability", "orientation_error", "ik_step", "reason_name"]

#: The most joints a model may have (a Franka Panda has 7).
MAX_JOINTS = 7

#: An arm's constants. ``n`` joints; ``modified``: Craig's DH convention (else standard);
#: ``a``, ``d`` (length unit), ``alpha``, ``offset`` (rad) per joint; ``tool`` the 4x4 transform
#: from the last link's frame to the tool; ``lower``/``upper`` joint limits (rad), ``speed``
#: (rad/s); the IK's settings: ``period`` (s, the time one step may take), ``margin`` (rad kept
#: from each limit), ``floor`` (the least manipulability a step may end at), ``threshold`` (the
#: manipulability below which the step is damped) and ``damping`` (the largest damping λ, in
#: the length unit).
ARM_MODEL = np.dtype([
    ("n", "i8"), ("modified", "?"),
    ("a", "f8", MAX_JOINTS), ("alpha", "f8", MAX_JOINTS), ("d", "f8", MAX_JOINTS), ("offset", "f8", MAX_JOINTS),
    ("tool", "f8", (4, 4)),
    ("lower", "f8", MAX_JOINTS), ("upper", "f8", MAX_JOINTS), ("speed", "f8", MAX_JOINTS),
    ("period", "f8"), ("margin", "f8"), ("floor", "f8"), ("threshold", "f8"), ("damping", "f8"),
])

#: Why a step was cut: "" (taken whole), the joints' speed, a joint's position limit, or the
#: manipulability floor (a singularity ahead).
IK_REASONS = ("", "joint_speed", "joint_limit", "singularity")
IK_OK, IK_SPEED, IK_LIMIT, IK_SINGULAR = range(4)


def reason_name(code: int) -> str:
    """The name of an IK reason code ("" when the step was taken whole)."""
    return IK_REASONS[int(code)]


@kernel
def _link(model, i, qi, out):
    """Joint ``i``'s DH transform at joint angle ``qi`` (rad) into ``out`` (4x4)."""
    th = qi + model.offset[i]
    ct, st = math.cos(th), math.sin(th)
    ca, sa = math.cos(model.alpha[i]), math.sin(model.alpha[i])
    a, d = model.a[i], model.d[i]
    if model.modified:          # Rx(alpha) Tx(a) Rz(theta) Tz(d)
        out[0, 0], out[0, 1], out[0, 2], out[0, 3] = ct, -st, 0.0, a
        out[1, 0], out[1, 1], out[1, 2], out[1, 3] = st * ca, ct * ca, -sa, -sa * d
        out[2, 0], out[2, 1], out[2, 2], out[2, 3] = st * sa, ct * sa, ca, ca * d
    else:                       # Rz(theta) Tz(d) Tx(a) Rx(alpha)
        out[0, 0], out[0, 1], out[0, 2], out[0, 3] = ct, -st * ca, st * sa, a * ct
        out[1, 0], out[1, 1], out[1, 2], out[1, 3] = st, ct * ca, -ct * sa, a * st
        out[2, 0], out[2, 1], out[2, 2], out[2, 3] = 0.0, sa, ca, d
    out[3, 0], out[3, 1], out[3, 2], out[3, 3] = 0.0, 0.0, 0.0, 1.0


@kernel
def _mul44(a, b, out):
    """``out = a @ b`` for 4x4 homogeneous transforms (``out`` distinct from both)."""
    for r in range(4):
        for c in range(4):
            out[r, c] = a[r, 0] * b[0, c] + a[r, 1] * b[1, c] + a[r, 2] * b[2, c] + a[r, 3] * b[3, c]


@kernel
def frames(model, q, out):
    """The base-frame poses of the link frames into ``out`` ((n + 2) x 4 x 4): ``out[0]`` the
    base (identity), ``out[i]`` the frame after joint ``i``, ``out[n + 1]`` the tool."""
    n = model.n
    link = np.empty((4, 4))
    for r in range(4):
        for c in range(4):
            out[0, r, c] = 1.0 if r == c else 0.0
    for i in range(n):
        _link(model, i, q[i], link)
        _mul44(out[i], link, out[i + 1])
    _mul44(out[n], model.tool, out[n + 1])


@kernel
def tool_pose(model, q, pose):
    """The tool's 4x4 pose in the base frame (lengths in the model's unit) into ``pose``."""
    f = np.empty((model.n + 2, 4, 4))
    frames(model, q, f)
    for r in range(4):
        for c in range(4):
            pose[r, c] = f[model.n + 1, r, c]


@kernel
def jacobian(model, q, jac, pose):
    """The geometric Jacobian of the tool (6 x n into ``jac``: linear velocity rows first, in the
    length unit per rad, then angular velocity, rad/rad), both in the base frame; the tool's pose
    into ``pose`` (4x4). Column i is ``[z_i x (p - o_i); z_i]`` for joint i's axis ``z_i`` through
    ``o_i``: the frame before the joint's DH transform (standard) or after it (modified)."""
    n = model.n
    f = np.empty((n + 2, 4, 4))
    frames(model, q, f)
    px, py, pz = f[n + 1, 0, 3], f[n + 1, 1, 3], f[n + 1, 2, 3]
    for i in range(n):
        j = i + 1 if model.modified else i
        zx, zy, zz = f[j, 0, 2], f[j, 1, 2], f[j, 2, 2]
        rx, ry, rz = px - f[j, 0, 3], py - f[j, 1, 3], pz - f[j, 2, 3]
        jac[0, i] = zy * rz - zz * ry
        jac[1, i] = zz * rx - zx * rz
        jac[2, i] = zx * ry - zy * rx
        jac[3, i], jac[4, i], jac[5, i] = zx, zy, zz
    for r in range(4):
        for c in range(4):
            pose[r, c] = f[n + 1, r, c]


@kernel
def _gram(jac, n, lam2, out):
    """``out = J J^T + lam2 I`` (6x6)."""
    for r in range(6):
        for c in range(r + 1):
            s = 0.0
            for k in range(n):
                s += jac[r, k] * jac[c, k]
            if r == c:
                s += lam2
            out[r, c] = s
            out[c, r] = s


@kernel
def _cholesky(a):
    """Cholesky factor of the 6x6 ``a`` in place (lower triangle); False if not positive definite."""
    for j in range(6):
        s = a[j, j]
        for k in range(j):
            s -= a[j, k] * a[j, k]
        if not s > 0.0:
            return False
        a[j, j] = math.sqrt(s)
        for i in range(j + 1, 6):
            t = a[i, j]
            for k in range(j):
                t -= a[i, k] * a[j, k]
            a[i, j] = t / a[j, j]
    return True


@kernel
def _manipulability_of(jac, n):
    """Yoshikawa's manipulability ``sqrt(det(J J^T))`` of a 6 x n Jacobian (0 when singular)."""
    g = np.empty((6, 6))
    _gram(jac, n, 0.0, g)
    if not _cholesky(g):
        return 0.0
    w = 1.0
    for j in range(6):
        w *= g[j, j]
    return w


@kernel
def manipulability(model, q):
    """Yoshikawa's manipulability ``sqrt(det(J J^T))`` at ``q`` (the model's length unit cubed:
    three rows of J are lengths); zero at a singularity."""
    jac = np.empty((6, model.n))
    pose = np.empty((4, 4))
    jacobian(model, q, jac, pose)
    return _manipulability_of(jac, model.n)


@kernel
def orientation_error(hold, pose):
    """The rotation vector (rad, base frame) that turns the pose's orientation into ``hold``'s
    (3x3): the axis times the angle of ``hold R^T``."""
    e = np.empty((3, 3))
    for r in range(3):
        for c in range(3):
            e[r, c] = hold[r, 0] * pose[c, 0] + hold[r, 1] * pose[c, 1] + hold[r, 2] * pose[c, 2]
    vx, vy, vz = e[2, 1] - e[1, 2], e[0, 2] - e[2, 0], e[1, 0] - e[0, 1]
    cos_angle = min(max(0.5 * (e[0, 0] + e[1, 1] + e[2, 2] - 1.0), -1.0), 1.0)
    angle = math.acos(cos_angle)
    sin_angle = math.sin(angle)
    k = 0.5 if sin_angle < 1e-9 else 0.5 * angle / sin_angle
    return (k * vx, k * vy, k * vz)


@kernel
def _manipulability_at(model, q, dq, t, trial):
    for i in range(model.n):
        trial[i] = q[i] + t * dq[i]
    return manipulability(model, trial)


@kernel
def ik_step(model, q, dx, hold, dq):
    """One damped-least-squares step of differential IK: joint increments (rad, into ``dq``) that
    move the tool by ``dx`` (3-tuple, the model's length unit, base frame) and turn it back to the
    orientation ``hold`` (3x3, base frame). Returns ``(fraction, reason, manipulability)``: the
    share of the step taken (0..1), why it was cut (:data:`IK_REASONS`) and the manipulability at
    ``q``.

    ``dq = J^T (J J^T + λ² I)^-1 [dx; ω]``, ω the orientation error (:func:`orientation_error`),
    with λ² = damping² (1 - w/threshold)² below the manipulability threshold, 0 above it
    (Nakamura and Hanafusa's damping, so that the step is exact away from singularities). The
    step is then scaled by one factor, its direction kept, to the largest share for which every
    joint moves at most ``speed period``, stays ``margin`` inside its limits, and the
    manipulability stays at least ``min(floor, w)`` (a step may always move away from a
    singularity, never further into it)."""
    n = model.n
    jac = np.empty((6, n))
    pose = np.empty((4, 4))
    jacobian(model, q, jac, pose)
    w = _manipulability_of(jac, n)
    for i in range(n):
        dq[i] = 0.0
    wx, wy, wz = orientation_error(hold, pose)
    twist = (dx[0], dx[1], dx[2], wx, wy, wz)
    lam2 = 0.0
    if w < model.threshold:
        lam2 = model.damping * model.damping * (1.0 - w / model.threshold) ** 2
    g = np.empty((6, 6))
    _gram(jac, n, max(lam2, 1e-18), g)
    if not _cholesky(g):
        return 0.0, IK_SINGULAR, w
    y = np.empty(6)
    for i in range(6):                      # forward substitution: L z = twist
        s = twist[i]
        for k in range(i):
            s -= g[i, k] * y[k]
        y[i] = s / g[i, i]
    for i in range(5, -1, -1):              # back substitution: L^T y = z
        s = y[i]
        for k in range(i + 1, 6):
            s -= g[k, i] * y[k]
        y[i] = s / g[i, i]
    full = np.empty(n)
    for i in range(n):
        s = 0.0
        for r in range(6):
            s += jac[r, i] * y[r]
        full[i] = s
    fraction, reason = 1.0, IK_OK
    for i in range(n):
        if not math.isfinite(full[i]):
            return 0.0, IK_SINGULAR, w
        step = abs(full[i])
        most = model.speed[i] * model.period
        if step * fraction > most:
            fraction, reason = most / step, IK_SPEED
    for i in range(n):
        if full[i] > 0.0:
            room = model.upper[i] - model.margin - q[i]
        elif full[i] < 0.0:
            room = q[i] - (model.lower[i] + model.margin)
        else:
            continue
        if room <= 0.0:
            fraction, reason = 0.0, IK_LIMIT
        elif abs(full[i]) * fraction > room:
            fraction, reason = room / abs(full[i]), IK_LIMIT
    if fraction > 0.0:
        least = min(model.floor, w)
        trial = np.empty(n)
        if _manipulability_at(model, q, full, fraction, trial) < least:
            lo, hi = 0.0, fraction
            for _ in range(40):
                mid = 0.5 * (lo + hi)
                if _manipulability_at(model, q, full, mid, trial) >= least:
                    lo = mid
                else:
                    hi = mid
                if hi - lo <= 1e-9 * fraction:
                    break
            fraction, reason = lo, IK_SINGULAR
    for i in range(n):
        dq[i] = fraction * full[i]
    return fraction, reason, w
