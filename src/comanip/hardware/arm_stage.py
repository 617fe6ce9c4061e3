"""A serial arm behind the :class:`~comanip.hardware.stage.Stage` protocol: Cartesian moves (um)
executed as joint-position targets, so that an agent drives an arm as it drives a stage.

:class:`ArmStage` turns each move into one differential IK step of :mod:`comanip.arms` (the
increment from the bench's axes into the arm's base frame and model unit, the tool's orientation
held, the joints' speed and position limits and the manipulability floor kept) and hands the new
joint targets to a :class:`JointController`: a real arm's joint-position interface (a UR's
``servoj`` over RTDE, a Panda's joint position control through libfranka) or
:class:`SimulatedJoints`, which moves at once and reads back through noisy encoders. Its
position is forward kinematics of the joints read back (um, the bench's axes, from
``origin_um``), as :mod:`comanip.bench.arm` reads an arm on the simulated bench: the same
record, kinematics and IK step.

A move of which the arm can take only part is taken in part (the read-back shows it; the reason
is :attr:`ArmStage.last_reason`); a move of which it can take none (a joint at its limit, the
manipulability at its floor) moves nothing and raises :class:`ArmStopped`, a
:class:`~comanip.hardware.stage.StageError` naming the reason in one line, on which an agent
stops and exits. Units: um, rad.
"""

from __future__ import annotations

import threading
from typing import Protocol, runtime_checkable

import numpy as np

from comanip.arms import kinematics as kin
from comanip.bench.arm import _start, _tool_rotation, bench_arm_record
from comanip.hardware.stage import StageError, as_vector

__all__ = ["JointController", "SimulatedJoints", "ArmStage", "ArmStopped"]


class ArmStopped(StageError):
    """The arm could take no part of a move (a joint limit, a singularity); nothing moved."""


@runtime_checkable
class JointController(Protocol):
    """An arm's joint-position interface (rad)."""

    def read_joints(self) -> np.ndarray:
        """The joints as the encoders read them (n,), rad."""
        ...

    def command_joints(self, q_rad) -> None:
        """Move to the joint positions ``q_rad`` (n,), rad."""
        ...


class SimulatedJoints:
    """Joints that reach each target at once; read back with ``encoder_noise_rad`` (rad) of
    Gaussian noise each from ``rng`` (a seeded ``numpy.random.Generator``). Thread-safe."""

    def __init__(self, q_rad, encoder_noise_rad: float = 0.0, rng: np.random.Generator | None = None):
        self._q = np.array(q_rad, float)
        self.noise = float(encoder_noise_rad)
        self.rng = np.random.default_rng(0) if rng is None else rng
        self._lock = threading.Lock()

    @property
    def true_joints(self) -> np.ndarray:
        """The joints' true positions (rad): the simulation's truth."""
        with self._lock:
            return self._q.copy()

    def read_joints(self) -> np.ndarray:
        with self._lock:
            if self.noise > 0:
                return self._q + self.noise * self.rng.standard_normal(len(self._q))
            return self._q.copy()

    def command_joints(self, q_rad) -> None:
        with self._lock:
            self._q = np.array(q_rad, float)


class ArmStage:
    """An arm of a scenario's ``[leader.arm]``/``[follower.arm]`` (an
    :class:`~comanip.scenarios.ArmSpec`) as a :class:`~comanip.hardware.stage.Stage`.

    ``start_um``: where the tool starts (um, the bench frame); the arm is moved there from its
    ``initial_joints_rad`` when ``joints`` is not given (then :class:`SimulatedJoints` with the
    spec's encoder noise, from ``rng``). ``origin_um``: the zero of the positions it reports (the
    bench frame; a follower's ``frame_offset_um``). ``travel_um``: the box (um, about the origin)
    outside which a target is refused as a stage's would be (default: the arm's reach).
    """

    def __init__(self, spec, start_um=None, origin_um=(0.0, 0.0, 0.0), joints: JointController | None = None,
                 rng: np.random.Generator | None = None, travel_um=None):
        from comanip.hardware.stage import as_travel
        self.spec = spec
        self.model = bench_arm_record(spec)
        self.n = int(self.model[0]["n"])
        self.origin = as_vector("origin_um", origin_um)
        if joints is None:
            if start_um is None:
                raise ValueError("ArmStage: start_um or joints must be given")
            q, hold = _start(spec, "arm", self.model, as_vector("start_um", start_um))
            joints = SimulatedJoints(q[: self.n], spec.encoder_noise_rad, rng)
        else:
            q = np.zeros(kin.MAX_JOINTS)
            q[: self.n] = np.asarray(joints.read_joints(), float)
            pose = np.empty((4, 4))
            kin.tool_pose(self.model[0], q, pose)
            hold = np.ascontiguousarray(pose[:3, :3])
        self.joints = joints
        self.hold = hold
        reach = float(np.sum(np.abs(self.model[0]["a"])) + np.sum(np.abs(self.model[0]["d"]))) * spec.unit_um
        self._travel = as_travel(np.array([[-reach, reach]] * 3) if travel_um is None else travel_um)
        self.last_fraction, self.last_reason, self.last_manipulability = 1.0, "", float("nan")
        self.move_count = 0

    @property
    def travel_um(self) -> np.ndarray:
        """(3, 2) the box of positions it accepts (um, about its origin), a copy."""
        return self._travel.copy()

    def _joints_now(self) -> np.ndarray:
        q = np.asarray(self.joints.read_joints(), float)
        if q.shape != (self.n,) or not np.isfinite(q).all():
            raise StageError(f"arm: the joint controller read {q.tolist()} rad, not {self.n} finite angles")
        return q

    def get_position(self) -> np.ndarray:
        """The tool's position (um, the bench's axes, from the origin): forward kinematics of the
        joints read back."""
        _, pos = _tool_rotation(self.model[0], self._joints_now())
        return np.array(pos) - self.origin

    def move_by(self, delta_um) -> None:
        """One IK step of ``delta_um`` (um, the bench's axes); :class:`ArmStopped` when no part of
        it can be taken."""
        from comanip.bench.arm import _times_transposed
        from comanip.hardware.stage import check_travel
        d = as_vector("delta_um", delta_um)
        check_travel(self.get_position() + d, self._travel)
        m = self.model[0]
        q = self._joints_now()
        local = _times_transposed(m["base_rot"], (float(d[0]), float(d[1]), float(d[2])))
        dx = tuple(v / m["unit"] for v in local)
        dq = np.empty(self.n)
        fraction, reason, w = kin.ik_step(m, np.ascontiguousarray(q), dx, self.hold, dq)
        self.last_fraction, self.last_reason, self.last_manipulability = float(fraction), kin.reason_name(reason), float(w)
        if fraction == 0.0 and reason in (kin.IK_LIMIT, kin.IK_SINGULAR) and np.any(d != 0):
            why = ("a joint at its limit less the margin" if reason == kin.IK_LIMIT
                   else f"manipulability {w:.4g} at its floor {m['floor']:.4g}")
            raise ArmStopped(f"arm stopped: {kin.reason_name(reason)} ({why}), no part of the move could be taken")
        self.joints.command_joints(q + dq)
        self.move_count += 1

    def move_to(self, target_um) -> None:
        """One IK step towards ``target_um`` (um, from the origin)."""
        self.move_by(as_vector("target_um", target_um) - self.get_position())

    def is_moving(self) -> bool:
        """False: a joint target is reached before the next request (a real controller's servo
        interface tracks it within its period)."""
        return False

    def wait_move(self, timeout_s: float = 0.0) -> None:
        """Returns at once (see :meth:`is_moving`)."""

    def stop(self) -> None:
        """Stop the joints: the controller's own ``stop()`` if it has one (a simulated joint
        target is reached at once: nothing is left to stop)."""
        stop = getattr(self.joints, "stop", None)
        if callable(stop):
            stop()

    def close(self) -> None:
        """The controller's own ``close()`` if it has one (simulated joints hold nothing)."""
        close = getattr(self.joints, "close", None)
        if callable(close):
            close()

    def __enter__(self) -> "ArmStage":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
