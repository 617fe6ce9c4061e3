"""The bundled arm models, from their makers' published kinematics and limits, and :class:`Arm`.

* ``ur5e``: Universal Robots UR5e, standard DH, lengths in m, from Universal Robots' support
  article "DH parameters for calculations of kinematics and dynamics" (UR5e row: d1 = 0.1625,
  a2 = -0.425, a3 = -0.3922, d4 = 0.1333, d5 = 0.0997, d6 = 0.0996 m; α = π/2, 0, 0, π/2,
  -π/2, 0). Joint ranges and speeds from the UR5e technical specifications: ±360° on every
  joint, 180°/s on every joint. The elbow is limited here to ±180°: beyond it the forearm
  folds through the upper arm. The tool is the flange (tool0).
* ``panda``: Franka Emika Panda, modified (Craig) DH, lengths in m, from Franka's "Robot and
  interface specifications" (a = 0, 0, 0, 0.0825, -0.0825, 0, 0.088 m; d = 0.333, 0, 0.316,
  0, 0.384, 0, 0 m; α = 0, -π/2, π/2, π/2, -π/2, π/2, π/2; the flange 0.107 m along the last
  z axis), with its joint limits (q_min, q_max) and speed limits (q̇_max = 2.175 rad/s for
  joints 1-4, 2.61 rad/s for 5-7). The tool is the flange.

Lengths are in the model's unit (m); angles in rad; speeds in rad/s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from comanip.arms import kinematics as kin
from comanip.jit import kernel, records

__all__ = ["ARM_MODELS", "arm_names", "arm_model", "load_arm", "Arm", "IKStep", "ArmInputError"]

_PI = math.pi


@dataclass(frozen=True)
class _Published:
    """An arm's published kinematics and limits (lengths in ``unit``, angles rad, speeds rad/s)."""

    maker: str
    modified: bool
    a: tuple
    alpha: tuple
    d: tuple
    lower: tuple
    upper: tuple
    speed: tuple
    flange_d: float = 0.0        # the flange along the last joint's z axis
    unit: str = "m"
    #: A comfortable posture away from limits and singularities (rad): the default initial joints.
    home: tuple = ()


ARM_MODELS: dict[str, _Published] = {
    "ur5e": _Published(
        maker="Universal Robots UR5e", modified=False,
        a=(0.0, -0.425, -0.3922, 0.0, 0.0, 0.0),
        alpha=(_PI / 2, 0.0, 0.0, _PI / 2, -_PI / 2, 0.0),
        d=(0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996),
        lower=(-2 * _PI, -2 * _PI, -_PI, -2 * _PI, -2 * _PI, -2 * _PI),
        upper=(2 * _PI, 2 * _PI, _PI, 2 * _PI, 2 * _PI, 2 * _PI),
        speed=(_PI,) * 6,
        home=(0.0, -1.9, 1.9, -1.57, -1.57, 0.0),
    ),
    "panda": _Published(
        maker="Franka Emika Panda", modified=True,
        a=(0.0, 0.0, 0.0, 0.0825, -0.0825, 0.0, 0.088),
        alpha=(0.0, -_PI / 2, _PI / 2, _PI / 2, -_PI / 2, _PI / 2, _PI / 2),
        d=(0.333, 0.0, 0.316, 0.0, 0.384, 0.0, 0.0),
        lower=(-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973),
        upper=(2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973),
        speed=(2.1750, 2.1750, 2.1750, 2.1750, 2.6100, 2.6100, 2.6100),
        flange_d=0.107,
        home=(0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785),
    ),
}


class ArmInputError(ValueError):
    """An arm was given joints, an increment or a setting it cannot use (one line naming it)."""


def arm_names() -> list[str]:
    """The bundled models' names."""
    return sorted(ARM_MODELS)


def arm_model(name: str, period_s: float = 0.05, margin_rad: float = 0.02, floor: float = 0.0,
              threshold: float = 0.0, damping: float = 0.0) -> np.ndarray:
    """A one-element :data:`~comanip.arms.kinematics.ARM_MODEL` array of the bundled model
    ``name`` with the IK's settings: the step's ``period_s`` (s, for the speed limits), the
    ``margin_rad`` kept from every joint limit, the manipulability ``floor`` a step may not go
    below, the ``threshold`` below which the step is damped and the largest ``damping`` (the
    model's length unit; 0: none)."""
    if name not in ARM_MODELS:
        raise ArmInputError(f"unknown arm model {name!r} (bundled: {', '.join(arm_names())})")
    for key, v in (("period_s", period_s), ("margin_rad", margin_rad), ("floor", floor),
                   ("threshold", threshold), ("damping", damping)):
        if not (isinstance(v, (int, float, np.floating, np.integer)) and not isinstance(v, bool)
                and math.isfinite(v) and v >= 0):
            raise ArmInputError(f"{key} must be a finite number >= 0, got {v!r}")
    if not period_s > 0:
        raise ArmInputError(f"period_s must be > 0 s, got {period_s!r}")
    p = ARM_MODELS[name]
    m = records(kin.ARM_MODEL)
    r = m[0]
    n = len(p.a)
    r["n"], r["modified"] = n, p.modified
    for key in ("a", "alpha", "d", "lower", "upper", "speed"):
        r[key][:n] = getattr(p, key)
    tool = np.eye(4)
    tool[2, 3] = p.flange_d
    r["tool"] = tool
    r["period"], r["margin"], r["floor"] = float(period_s), float(margin_rad), float(floor)
    r["threshold"], r["damping"] = float(max(threshold, floor)), float(damping)
    return m


class IKStep(NamedTuple):
    """One differential IK step: the joint increments (rad, (n,)), the share of the asked step
    taken (0..1), why it was cut (``""``, ``joint_speed``, ``joint_limit``, ``singularity``)
    and the manipulability where it started."""

    dq: np.ndarray
    fraction: float
    reason: str
    manipulability: float


@kernel
def _pose_at(models, q, pose):
    kin.tool_pose(models[0], q, pose)


@kernel
def _jacobian_at(models, q, jac, pose):
    kin.jacobian(models[0], q, jac, pose)


@kernel
def _manipulability_at(models, q):
    return kin.manipulability(models[0], q)


@kernel
def _ik_at(models, q, dx, hold, dq):
    return kin.ik_step(models[0], q, dx, hold, dq)


class Arm:
    """A serial arm of the bundled models (:func:`load_arm`): its limits, forward kinematics,
    Jacobian and differential IK, in its own length unit (:attr:`unit`, m) and rad.

    ``arm.fk(q)`` is the 4x4 pose of the tool (the flange) in the base frame; ``arm.jacobian(q)``
    the 6 x n geometric Jacobian (linear velocity rows first, m/rad; then angular, rad/rad), base
    frame; ``arm.ik_step(q, dx)`` one damped-least-squares step (:class:`IKStep`)."""

    def __init__(self, name: str, **ik_settings):
        self.name = name
        self.model = arm_model(name, **ik_settings)
        p = ARM_MODELS[name]
        self.maker, self.unit = p.maker, p.unit
        self.n_joints = len(p.a)
        self.home = np.array(p.home, float)

    def __repr__(self) -> str:
        return f"Arm({self.name!r}: {self.maker}, {self.n_joints} joints)"

    @property
    def joint_limits(self) -> np.ndarray:
        """(n, 2) lower and upper limit of each joint (rad)."""
        m = self.model[0]
        return np.stack([m["lower"][: self.n_joints], m["upper"][: self.n_joints]], axis=1)

    @property
    def speed_limits(self) -> np.ndarray:
        """(n,) the largest speed of each joint (rad/s)."""
        return self.model[0]["speed"][: self.n_joints].copy()

    def _joints(self, q, name: str = "q") -> np.ndarray:
        try:
            v = np.array(q, dtype=float)
        except (TypeError, ValueError):
            raise ArmInputError(f"{name}: expected {self.n_joints} joint angles (rad), got {q!r}") from None
        if v.shape != (self.n_joints,):
            raise ArmInputError(f"{name}: expected {self.n_joints} joint angles (rad), got shape {v.shape}")
        if not np.isfinite(v).all():
            raise ArmInputError(f"{name}: joint angles must be finite, got {v.tolist()}")
        return v

    def fk(self, q) -> np.ndarray:
        """The tool's pose in the base frame: a 4x4 homogeneous transform (m)."""
        pose = np.empty((4, 4))
        _pose_at(self.model, self._joints(q), pose)
        return pose

    def jacobian(self, q) -> np.ndarray:
        """The geometric Jacobian at ``q`` (6 x n: linear rows first, m/rad, then angular), base frame."""
        jac = np.empty((6, self.n_joints))
        _jacobian_at(self.model, self._joints(q), jac, np.empty((4, 4)))
        return jac

    def manipulability(self, q) -> float:
        """Yoshikawa's ``sqrt(det(J J^T))`` at ``q`` (m³; 0 at a singularity)."""
        return float(_manipulability_at(self.model, self._joints(q)))

    def ik_step(self, q, dx, hold=None) -> IKStep:
        """One differential IK step from ``q`` moving the tool by ``dx`` (3, m, base frame) and
        holding the orientation ``hold`` (3x3; default: the tool's at ``q``)."""
        qv = self._joints(q)
        d = np.array(dx, dtype=float)
        if d.shape != (3,) or not np.isfinite(d).all():
            raise ArmInputError(f"dx: expected 3 finite numbers (m), got {dx!r}")
        r = self.fk(qv)[:3, :3] if hold is None else np.array(hold, dtype=float)
        if r.shape != (3, 3) or not np.isfinite(r).all():
            raise ArmInputError(f"hold: expected a 3x3 rotation, got {hold!r}")
        dq = np.empty(self.n_joints)
        fraction, reason, w = _ik_at(self.model, qv, (float(d[0]), float(d[1]), float(d[2])),
                                     np.ascontiguousarray(r), dq)
        return IKStep(dq, float(fraction), kin.reason_name(reason), float(w))


def load_arm(name: str, **ik_settings) -> Arm:
    """The bundled arm ``name`` (``"ur5e"`` or ``"panda"``); keywords: :func:`arm_model`'s IK settings."""
    return Arm(name, **ik_settings)
