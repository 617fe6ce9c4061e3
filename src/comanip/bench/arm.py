"""A serial arm on the bench in a stage's place: the planner's increment -> joint increments ->
the tool's position by forward kinematics; its wrist sensor's reading rotated into the bench's
axes; joint encoders with noise.

Each end of the wire is carried by a Cartesian stage (:mod:`comanip.bench.stage`) or, when the
scenario says so (``[leader.arm]``/``[follower.arm]``), by an arm of :mod:`comanip.arms`. The
arm's record (:data:`BENCH_ARM`) is its kinematic model (:data:`~comanip.arms.kinematics.ARM_MODEL`'s
fields) and its mount: the base's pose in the bench frame (``base_rot``: base axes to bench
axes; ``base_pos``, um), the length unit (``unit``: um per model unit) and the encoders' noise
(rad). Its state (:data:`ARM_STATE`) holds the true joints, the orientation it holds, the last
encoder reading and what its last step did.

The engine calls three kernels, each of which, for an end without an arm, is exactly the stage's
code: :func:`arm_reading` (the sensor's reading: in the tool's axes, then rotated by the
encoders' joints into the bench's), :func:`arm_position` (the read-back, um, from the end's own
origin as a stage's: the leader's the bench's, the follower's ``frame_offset_um``, in the
bench's axes), and :func:`arm_move` (the increment, um, the bench's axes: rotated into the base
frame and scaled to the model's unit, one :func:`~comanip.arms.kinematics.ik_step`, the tool's
new true position by forward kinematics). An arm that can take no part of a step (a joint at
its limit, the manipulability at its floor) keeps still and marks itself stopped; the episode
then ends (``comanip.engine.ARM_STOPPED``) with the reason (:func:`arm_summary`).
"""

from __future__ import annotations

import math

import numpy as np

from comanip import vec3
from comanip.arms import kinematics as kin
from comanip.arms.models import ARM_MODELS, arm_model
from comanip.bench.sensor import sensor_read
from comanip.bench.stage import stage_move
from comanip.jit import kernel, records

__all__ = ["BENCH_ARM", "ARM_STATE", "ARM_INFO", "read_encoders", "arm_reading", "arm_position", "arm_move", "arms_stopped",
           "arm_parts", "no_arms", "arm_log", "arm_summary", "rotation_rpy", "arm_generators", "ArmBench"]

_J = kin.MAX_JOINTS
#: An arm on the bench: its kinematic model and its mount (see the module's docstring).
BENCH_ARM = np.dtype(kin.ARM_MODEL.descr + [
    ("active", "?"), ("base_rot", "f8", (3, 3)), ("base_pos", "f8", 3), ("unit", "f8"), ("encoder_noise", "f8"),
])
#: Its state: true joints (rad), the tool orientation held (base frame), the encoders' last
#: reading (rad), the last read-back (um), and its last step's share, reason and manipulability.
ARM_STATE = np.dtype([
    ("q", "f8", _J), ("hold", "f8", (3, 3)), ("q_meas", "f8", _J), ("readback", "f8", 3),
    ("fraction", "f8"), ("reason", "i8"), ("manipulability", "f8"), ("stopped", "?"),
])
#: The per-step columns of an arm's step in the log: share taken, reason code, manipulability.
ARM_INFO = ("fraction", "reason", "manipulability")


@kernel
def _tool_rotation(model, q):
    """The tool's orientation in the bench's axes (3x3) at joints ``q``, and its position (um, the
    bench frame)."""
    pose = np.empty((4, 4))
    kin.tool_pose(model, q, pose)
    rot = np.empty((3, 3))
    for r in range(3):
        for c in range(3):
            rot[r, c] = (model.base_rot[r, 0] * pose[0, c] + model.base_rot[r, 1] * pose[1, c]
                         + model.base_rot[r, 2] * pose[2, c])
    px, py, pz = pose[0, 3] * model.unit, pose[1, 3] * model.unit, pose[2, 3] * model.unit
    b = model.base_rot
    pos = (model.base_pos[0] + b[0, 0] * px + b[0, 1] * py + b[0, 2] * pz,
           model.base_pos[1] + b[1, 0] * px + b[1, 1] * py + b[1, 2] * pz,
           model.base_pos[2] + b[2, 0] * px + b[2, 1] * py + b[2, 2] * pz)
    return rot, pos


@kernel
def _times(rot, v):
    return (rot[0, 0] * v[0] + rot[0, 1] * v[1] + rot[0, 2] * v[2],
            rot[1, 0] * v[0] + rot[1, 1] * v[1] + rot[1, 2] * v[2],
            rot[2, 0] * v[0] + rot[2, 1] * v[1] + rot[2, 2] * v[2])


@kernel
def _times_transposed(rot, v):
    return (rot[0, 0] * v[0] + rot[1, 0] * v[1] + rot[2, 0] * v[2],
            rot[0, 1] * v[0] + rot[1, 1] * v[1] + rot[2, 1] * v[2],
            rot[0, 2] * v[0] + rot[1, 2] * v[1] + rot[2, 2] * v[2])


@kernel
def read_encoders(model, state, rng):
    """Read the arm's joint encoders: ``q_meas`` = the true joints plus ``encoder_noise`` (rad) of
    Gaussian noise each (none drawn without noise), and the tool's read-back position (um, the
    bench frame) by forward kinematics of them into ``readback``. Returns the tool's orientation
    in the bench's axes as the encoders give it (3x3)."""
    for j in range(model.n):
        noise = model.encoder_noise * rng.standard_normal() if model.encoder_noise > 0 else 0.0
        state.q_meas[j] = state.q[j] + noise
    meas_rot, pos = _tool_rotation(model, state.q_meas)
    vec3.store(state.readback, pos)
    return meas_rot


@kernel
def _sense(model, state, rng, sensor, sensor_state, sensor_rng, aux_rng, true_force_mN):
    """An arm's wrist sensor: the encoders are read (:func:`read_encoders`), the true force (mN,
    the bench's axes) is read in the tool's axes, and the reading is rotated back by the
    encoders' joints."""
    true_rot, _ = _tool_rotation(model, state.q)
    reading = sensor_read(sensor, sensor_state, sensor_rng, aux_rng, _times_transposed(true_rot, true_force_mN))
    return _times(read_encoders(model, state, rng), reading)


@kernel
def arm_reading(arms, i, sensor, sensor_state, sensor_rng, aux_rng, true_force_mN):
    """End ``i``'s (0 leader, 1 follower) sensor reading (mN, the bench's axes) of the true force:
    :func:`~comanip.bench.sensor.sensor_read` itself for a stage, the wrist sensor through the
    encoders' joints for an arm. An arm's encoders are read here, once a step."""
    models, states = arms[0], arms[1]
    if not models[i].active:
        return sensor_read(sensor, sensor_state, sensor_rng, aux_rng, true_force_mN)
    if i == 0:
        return _sense(models[0], states[0], arms[4], sensor, sensor_state, sensor_rng, aux_rng, true_force_mN)
    return _sense(models[1], states[1], arms[5], sensor, sensor_state, sensor_rng, aux_rng, true_force_mN)


@kernel
def arm_position(arms, i, x_true, stage_model):
    """End ``i``'s read-back position (um, its own frame): the true one less the stage's origin
    for a stage; for an arm, forward kinematics of this step's encoder reading, less the same
    origin."""
    m = arms[0][i]
    if not m.active:
        return vec3.sub(x_true, vec3.load(stage_model.origin))
    return vec3.sub(vec3.load(arms[1][i].readback), vec3.load(stage_model.origin))


@kernel
def arm_move(arms, i, k, stage_model, stage_state, increment_um):
    """Execute end ``i``'s increment (um, the bench's axes) at step ``k``; returns what was
    executed (um). A stage: :func:`~comanip.bench.stage.stage_move`. An arm: one IK step of the
    increment in its base frame (the model's unit), the joints moved, the tool's true position
    by forward kinematics; the joints before the step and the step's share, reason and
    manipulability are logged in row ``k``."""
    m, s = arms[0][i], arms[1][i]
    if not m.active:
        return stage_move(stage_model, stage_state, increment_um)
    n = m.n
    joints, info = arms[2], arms[3]
    if k < joints.shape[0]:
        for j in range(n):
            joints[k, i, j] = s.q[j]
    zero = (0.0, 0.0, 0.0)
    s.fraction, s.reason = 1.0, kin.IK_OK
    if stage_state.blocked or (increment_um[0] == 0.0 and increment_um[1] == 0.0 and increment_um[2] == 0.0):
        s.manipulability = kin.manipulability(m, s.q)
        executed = zero
    else:
        d = _times_transposed(m.base_rot, increment_um)
        dx = (d[0] / m.unit, d[1] / m.unit, d[2] / m.unit)
        dq = np.empty(n)
        q = np.empty(n)
        for j in range(n):
            q[j] = s.q[j]
        fraction, reason, w = kin.ik_step(m, q, dx, s.hold, dq)
        for j in range(n):
            s.q[j] = q[j] + dq[j]
        s.fraction, s.reason, s.manipulability = fraction, reason, w
        if fraction == 0.0 and (reason == kin.IK_LIMIT or reason == kin.IK_SINGULAR):
            s.stopped = True
        _, new = _tool_rotation(m, s.q[:n])
        old = vec3.load(stage_state.position)
        executed = vec3.sub(new, old)
        vec3.store(stage_state.position, new)
    if k < info.shape[0]:
        info[k, i, 0], info[k, i, 1], info[k, i, 2] = s.fraction, float(s.reason), s.manipulability
    return executed


@kernel
def arms_stopped(arms):
    """Whether an arm could take no part of its last step (and so keeps still)."""
    states = arms[1]
    return states[0].stopped or states[1].stopped


# ---------------------------------------------------------------------------------------------
# Building an episode's arms.
# ---------------------------------------------------------------------------------------------
def rotation_rpy(rpy_rad) -> np.ndarray:
    """The rotation (3x3) of roll, pitch, yaw (rad) about the fixed x, y, z axes: ``Rz Ry Rx``."""
    r, p, y = (float(v) for v in rpy_rad)
    cx, sx, cy, sy, cz, sz = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return rz @ ry @ rx


def arm_generators(seed: int) -> tuple:
    """The two arms' encoder-noise generators: children 5 and 6 of ``SeedSequence(seed)`` (the
    bench's other five are children 0-4, ``comanip.engine.bench_generators``, unchanged)."""
    return tuple(np.random.default_rng(ss) for ss in np.random.SeedSequence(seed).spawn(7)[5:])


def bench_arm_record(spec) -> np.ndarray:
    """A one-element :data:`BENCH_ARM` array of an :class:`~comanip.scenarios.ArmSpec`."""
    km = arm_model(spec.model, period_s=spec.period_s, margin_rad=spec.margin_rad, floor=spec.manipulability_floor,
                   threshold=spec.damping_threshold, damping=spec.damping)
    m = records(BENCH_ARM)
    for name in kin.ARM_MODEL.names:
        m[0][name] = km[0][name]
    m[0]["active"] = True
    m[0]["base_rot"] = rotation_rpy(spec.base_rpy_rad)
    m[0]["base_pos"] = np.asarray(spec.base_um, float)
    m[0]["unit"], m[0]["encoder_noise"] = spec.unit_um, spec.encoder_noise_rad
    return m


@kernel
def _reach(model, q, target, hold, iterations):
    """Joints (into ``q``) that put the tool at ``target`` (the model's unit, base frame) with the
    orientation ``hold``, by IK steps from ``q`` of at most a tenth of the model's unit each (no
    speed limit); returns the distance left (the model's unit)."""
    n = model.n
    dq = np.empty(n)
    pose = np.empty((4, 4))
    left = math.inf
    for _ in range(iterations):
        kin.tool_pose(model, q, pose)
        e = (target[0] - pose[0, 3], target[1] - pose[1, 3], target[2] - pose[2, 3])
        left = vec3.norm(e)
        if left < 1e-13:
            break
        if left > 0.1:
            e = vec3.scale(e, 0.1 / left)
        fraction, _, _ = kin.ik_step(model, q, e, hold, dq)
        if fraction == 0.0:
            break
        for j in range(n):
            q[j] += dq[j]
    return left


def _start(spec, role: str, model: np.ndarray, start_um) -> np.ndarray:
    """The arm's joints at the episode's start: its ``initial_joints_rad`` (or the model's home)
    moved by IK until the tool is at ``start_um`` (the bench frame), holding their orientation."""
    from comanip.config import ConfigError
    published = ARM_MODELS[spec.model]
    n = len(published.a)
    q0 = np.array(spec.initial_joints_rad or published.home, float)
    free = model.copy()
    free[0]["speed"][:n] = 1e9              # the start is set up, not driven: no speed limit
    free[0]["period"] = 1.0
    r = free[0]
    pose = np.empty((4, 4))
    kin.tool_pose(r, q0, pose)
    hold = np.ascontiguousarray(pose[:3, :3])
    target = r["base_rot"].T @ (np.asarray(start_um, float) - r["base_pos"]) / r["unit"]
    q = np.zeros(kin.MAX_JOINTS)
    q[:n] = q0
    qn = q[:n].copy()
    left = _reach(r, qn, target, hold, 2000)
    if not left * r["unit"] <= 1e-6:
        raise ConfigError(f"{role}.arm: the start {np.round(start_um, 3).tolist()} um is out of the "
                          f"{spec.model}'s reach from its initial joints (closest {left * r['unit']:.4g} um "
                          "away, or a joint limit or the manipulability floor on the way)")
    q[:n] = qn
    return q, hold


_NO_ARMS: tuple | None = None


def no_arms() -> tuple:
    """The arm parts of an episode without arms (both ends on stages): inactive records, which
    the kernels only read (one set shared by every such episode)."""
    global _NO_ARMS
    if _NO_ARMS is None:
        _NO_ARMS = (records(BENCH_ARM, 2), records(ARM_STATE, 2), np.zeros((0, 2, _J)), np.zeros((0, 2, 3)),
                    *arm_generators(0))
    return _NO_ARMS


def arm_parts(scenario, seed: int, stage_a: np.ndarray, stage_b: np.ndarray, rows: int) -> tuple:
    """An episode's arm parts for :mod:`comanip.engine`: ``(models, states, joints, info, rng_a,
    rng_b)`` (two records each, leader first; the joints logged (rows x 2 x 7, rad) and each
    step's share, reason and manipulability (rows x 2 x 3)), with each arm's joints set so that
    its tool is where the stage's state says the end starts (moved there, exactly, by forward
    kinematics). Without arms: :func:`no_arms`."""
    if not scenario.has_arms:
        return no_arms()
    models, states = records(BENCH_ARM, 2), records(ARM_STATE, 2)
    for i, (role, spec, stage) in enumerate((("leader", scenario.leader.arm, stage_a),
                                            ("follower", scenario.follower.arm, stage_b))):
        if spec is None:
            continue
        models[i] = bench_arm_record(spec)[0]
        q, hold = _start(spec, role, models[i:i + 1], stage[0]["position"])
        states[i]["q"], states[i]["q_meas"], states[i]["hold"] = q, q, hold
        states[i]["fraction"] = 1.0
        n = int(models[i]["n"])
        _, pos = _tool_rotation(models[i], q[:n])
        stage[0]["position"] = pos
        states[i]["readback"] = pos
        states[i]["manipulability"] = kin.manipulability(models[i], q[:n])
    joints = np.full((rows, 2, _J), np.nan)
    info = np.full((rows, 2, 3), np.nan)
    return (models, states, joints, info, *arm_generators(seed))


def arm_log(parts: tuple, n: int) -> dict[str, np.ndarray]:
    """The log columns of an episode's arms (first ``n`` rows): per arm (``_a`` the leader's,
    ``_b`` the follower's) its joints ``q_a_1``.. (rad), and its step's share ``arm_fraction_a``,
    reason ``arm_reason_a`` (text) and ``manipulability_a``. Empty without arms."""
    models, _, joints, info = parts[:4]
    out: dict[str, np.ndarray] = {}
    for i, tag in ((0, "a"), (1, "b")):
        if not models[i]["active"]:
            continue
        for j in range(int(models[i]["n"])):
            out[f"q_{tag}_{j + 1}"] = joints[:n, i, j].copy()
        out[f"arm_fraction_{tag}"] = info[:n, i, 0].copy()
        codes = np.nan_to_num(info[:n, i, 1]).astype(int)
        out[f"arm_reason_{tag}"] = np.asarray(kin.IK_REASONS, dtype=object)[codes]
        out[f"manipulability_{tag}"] = info[:n, i, 2].copy()
    return out


def arm_summary(parts: tuple, n: int) -> tuple[dict, dict]:
    """An episode's arm metrics (``arm_stopped`` 0/1, ``arm_cut_steps``: steps an arm took only
    part of, ``joint_limit_exceeded``: joint readings beyond a limit, ``min_manipulability``) and
    extras (``arm_reason``: one line when an arm stopped, else ""). Empty without arms."""
    models, states, joints, info = parts[:4]
    if not (models["active"].any()):
        return {}, {}
    cut, exceeded, least, reasons = 0, 0, math.inf, []
    for i, role in ((0, "leader"), (1, "follower")):
        m, s = models[i], states[i]
        if not m["active"]:
            continue
        nj = int(m["n"])
        frac = info[:n, i, 0]
        cut += int(np.count_nonzero(frac < 1.0))
        q = np.concatenate([joints[:n, i, :nj], s["q"][None, :nj]])
        exceeded += int(np.count_nonzero((q < m["lower"][:nj]) | (q > m["upper"][:nj])))
        w = info[:n, i, 2]
        if np.isfinite(w).any():
            least = min(least, float(np.nanmin(w)))
        if s["stopped"]:
            why = kin.reason_name(int(s["reason"]))
            detail = (f"manipulability {s['manipulability']:.4g} at its floor {m['floor']:.4g}" if why == "singularity"
                      else "a joint at its limit less the margin")
            reasons.append(f"{role} arm stopped: {why} ({detail}), no part of the step could be taken")
    metrics = {"arm_stopped": float(bool(states["stopped"].any())), "arm_cut_steps": float(cut),
               "joint_limit_exceeded": float(exceeded), "min_manipulability": least}
    return metrics, {"arm_reason": "; ".join(reasons)}


class ArmBench:
    """Python access to one arm of an episode (tests, figures): its model record, state, and
    forward kinematics in the bench frame."""

    def __init__(self, parts: tuple, i: int):
        self.model, self.state = parts[0][i:i + 1], parts[1][i:i + 1]
        self.n = int(self.model[0]["n"])

    def tool_position_um(self, q) -> np.ndarray:
        """The tool's position (um, the bench frame) at joints ``q`` (rad)."""
        _, pos = _tool_rotation(self.model[0], np.asarray(q, float)[: self.n])
        return np.array(pos)

    def joint_positions_um(self, q) -> np.ndarray:
        """The origins of the base, every link frame and the tool (um, the bench frame): (n + 2) x 3,
        the arm's skeleton for a drawing."""
        f = np.empty((self.n + 2, 4, 4))
        qq = np.asarray(q, float)[: self.n]
        kin.frames(self.model[0], qq, f)
        m = self.model[0]
        return (m["base_rot"] @ (f[:, :3, 3].T * m["unit"])).T + m["base_pos"]
