"""The episode loop, compiled: the bench, both arms' cycles and the log, step after step.

A step ``k`` is two kernels. :func:`begin_step` reads the bench's true state, applies the
faults that act before a reading, reads both sensors and runs the leader's
:func:`~comanip.cycle.arm_cycle`; :func:`end_step` runs the follower's, logs the row,
executes both increments on the stages (through the faults that act on commands) and
decides whether the episode is over. :func:`run_steps` runs them for a range of steps. A
caller that plays the follower itself (:mod:`comanip.envs`) calls the two kernels one step
at a time and supplies the follower's increment between them; everything else is the same
code. :func:`comanip.episode.run_episode` and :func:`comanip.batch.run_batch` both drive
:func:`run_steps`, one episode a call (a batch spreads its episodes over threads: the
kernels release the GIL).

Timeline of step k: the bench's true state gives ``F_b(k)``; each sensor reads it; each
planner plans ``Δx(k)`` from its own reading and position; both stages execute; the next
step reads the new state. Units: um, mN, mN/um, rad.
"""

from __future__ import annotations

import math

import numpy as np
from numba.extending import overload

from comanip import vec3
from comanip.bench.arm import arm_log, arm_move, arm_parts, arm_position, arm_reading, arm_summary, arms_stopped
from comanip.bench.faults import FAULT_EVENTS, fault_command, fault_model, fault_reading, faults_before_read
from comanip.bench.sensor import SENSOR_STATE, sensor_model
from comanip.bench.stage import STAGE_STATE, stage_model
from comanip.bench.wire import Wire
from comanip.cycle import CYCLE_OK, arm_cycle
from comanip.jit import kernel, records, stacked
from comanip.planners.follower import FOLLOWER_MODES
from comanip.planners.guard import GUARD_MODEL, GUARD_STATE, reason_text
from comanip.planners.leader import LEADER_MODES
from comanip.wire import tension3

__all__ = ["LOG_VECTORS", "LOG_SCALARS", "LOG_CODES", "LOG_FOLLOWER_MODES", "WIRE", "STEP", "LOOP", "Episode",
           "LogBuffers", "begin_step", "end_step", "run_steps", "RUNNING", "SETTLED", "GUARD_STOPPED", "LEADER_BAD_FORCE",
           "LEADER_BAD_POSITION", "FOLLOWER_BAD_FORCE", "FOLLOWER_BAD_POSITION", "ARM_STOPPED", "episode_metrics", "log_text",
           "reasons_text"]

#: Log columns: vectors (n_steps x 3), scalars (n_steps) and codes (modes, guard reasons).
LOG_VECTORS = ("x_a", "x_b", "force_b", "force_b_meas", "force_a_meas", "step_a", "step_b", "compensation",
               "direction_compensation", "magnitude_compensation", "following", "estimate", "reconstructed")
LOG_SCALARS = ("force_norm", "xi_a", "confidence", "xi_c", "case", "theta", "angle_step", "prediction_error",
               "leader_done", "follower_done", "slack", "guard_hold", "guard_scaled", "stiffness_estimate")
LOG_CODES = ("leader_mode", "follower_mode", "leader_guard", "follower_guard")
# Their indices, as the kernels write them (compile-time constants).
(X_A, X_B, FORCE_B, FORCE_B_MEAS, FORCE_A_MEAS, STEP_A, STEP_B, COMPENSATION, DIRECTION_COMPENSATION,
 MAGNITUDE_COMPENSATION, FOLLOWING, ESTIMATE, RECONSTRUCTED) = range(len(LOG_VECTORS))
(FORCE_NORM, XI_A, CONFIDENCE, XI_C, CASE, THETA, ANGLE_STEP, PREDICTION_ERROR, LEADER_DONE, FOLLOWER_DONE, SLACK,
 GUARD_HOLD, GUARD_SCALED, STIFFNESS_ESTIMATE) = range(len(LOG_SCALARS))
LEADER_MODE, FOLLOWER_MODE, LEADER_GUARD, FOLLOWER_GUARD = range(len(LOG_CODES))
#: The follower modes of the log: a planner's, and "external" for a follower played from outside.
LOG_FOLLOWER_MODES = FOLLOWER_MODES + ("external",)
EXTERNAL_MODE = len(FOLLOWER_MODES)

#: The true wire of the bench (mN/um, um): the physics, whatever the planners believe.
WIRE = np.dtype([("stiffness", "f8"), ("natural_length", "f8")])
#: What a step's first kernel hands its second.
STEP = np.dtype([("force_b", "f8", 3), ("force_b_meas", "f8", 3), ("force_a_meas", "f8", 3),
                 ("x_a", "f8", 3), ("x_b", "f8", 3), ("step_a", "f8", 3)])
#: The loop's own state: the next step, the step since which both planners are done (-1:
#: not both), and why it ended (``status``, one of the codes below).
LOOP = np.dtype([("k", "i8"), ("both_done_at", "i8"), ("status", "i8")])
(RUNNING, SETTLED, GUARD_STOPPED, LEADER_BAD_FORCE, LEADER_BAD_POSITION, FOLLOWER_BAD_FORCE,
 FOLLOWER_BAD_POSITION, ARM_STOPPED) = range(8)

@kernel
def begin_step(parts, guarded, events, count):
    """Step ``loop.k``'s first half: the true force, the faults before the readings, both
    readings, and the leader's arm cycle; its results go into the ``step`` record.

    ``parts`` holds the episode's one-element record arrays (the guards' two) and its
    generators, in :class:`Episode`'s order (a compiled function may not return a record,
    so each kernel takes its records from the arrays itself; ``parts[16]`` are the arms':
    :func:`comanip.bench.arm.arm_parts`)."""
    wire, sensor, sensor_a, sensor_b = parts[0][0], parts[1][0], parts[2][0], parts[3][0]
    stage_a_model, stage_a, stage_b = parts[4][0], parts[5][0], parts[7][0]
    faults, rngs, leader_model, leader_state = parts[8][0], parts[9], parts[10][0], parts[11][0]
    guard_models, guard_states, loop, step = parts[12], parts[13], parts[14][0], parts[15][0]
    rng_a, rng_b, aux_a, aux_b, rng_faults = rngs
    leader = (leader_model, leader_state)
    guards = (guard_models[0], guard_states[0], guard_models[1], guard_states[1])
    k = loop.k
    x_a, x_b = vec3.load(stage_a.position), vec3.load(stage_b.position)
    force_b = tension3(vec3.sub(x_a, x_b), wire.stiffness, wire.natural_length)
    faults_before_read(faults, k, sensor_a, sensor_b, force_b, events, count)
    arms = parts[16]
    force_b_meas = fault_reading(faults, k, arm_reading(arms, 1, sensor, sensor_b, rng_b, aux_b, force_b))
    force_a_meas = arm_reading(arms, 0, sensor, sensor_a, rng_a, aux_a, vec3.neg(force_b))
    position_a = arm_position(arms, 0, x_a, stage_a_model)
    _, step_a, status = arm_cycle(leader, guarded, guards[0], guards[1], force_a_meas,
                                  sensor_a.sequence, position_a)
    if status != CYCLE_OK:
        loop.status = LEADER_BAD_FORCE if status == 1 else LEADER_BAD_POSITION
    vec3.store(step.force_b, force_b)
    vec3.store(step.force_b_meas, force_b_meas)
    vec3.store(step.force_a_meas, force_a_meas)
    vec3.store(step.x_a, x_a)
    vec3.store(step.x_b, x_b)
    vec3.store(step.step_a, step_a)


@kernel
def _log_follower_planner(follower, vectors, scalars, codes, k):
    """The follower planner's diagnostics into row ``k`` of the log."""
    s = follower[1]
    vec3.store(vectors[k, COMPENSATION], vec3.load(s.compensation))
    vec3.store(vectors[k, DIRECTION_COMPENSATION], vec3.load(s.direction_compensation))
    vec3.store(vectors[k, MAGNITUDE_COMPENSATION], vec3.load(s.magnitude_compensation))
    vec3.store(vectors[k, FOLLOWING], vec3.load(s.following))
    vec3.store(vectors[k, ESTIMATE], vec3.load(s.diag_estimate))
    vec3.store(vectors[k, RECONSTRUCTED], vec3.load(s.reconstructed))
    scalars[k, CONFIDENCE], scalars[k, XI_C], scalars[k, CASE] = s.diag_confidence, s.xi_c, s.case
    scalars[k, THETA], scalars[k, ANGLE_STEP], scalars[k, PREDICTION_ERROR] = s.theta, s.angle_step, s.prediction_error
    scalars[k, FOLLOWER_DONE] = 1.0 if s.done else 0.0
    scalars[k, STIFFNESS_ESTIMATE] = s.stiffness_est
    codes[k, FOLLOWER_MODE] = s.mode


@kernel
def _log_follower_external(follower, vectors, scalars, codes, k):
    """An external follower has no diagnostics: zeros and NaN, mode "external"; its ``done``
    is the caller's (``follower[1]``)."""
    zero = (0.0, 0.0, 0.0)
    for column in range(COMPENSATION, RECONSTRUCTED + 1):
        vec3.store(vectors[k, column], zero)
    scalars[k, CONFIDENCE], scalars[k, XI_C], scalars[k, CASE] = math.nan, math.nan, -1.0
    scalars[k, THETA], scalars[k, ANGLE_STEP], scalars[k, PREDICTION_ERROR] = math.nan, math.nan, math.nan
    scalars[k, FOLLOWER_DONE] = 1.0 if follower[1] else 0.0
    scalars[k, STIFFNESS_ESTIMATE] = math.nan
    codes[k, FOLLOWER_MODE] = EXTERNAL_MODE


def log_follower(follower, vectors, scalars, codes, k):
    """The follower's row ``k`` of the log: a planner's diagnostics, or an outside one's nothing."""
    if len(follower) == 4:
        _log_follower_planner(follower, vectors, scalars, codes, k)
    else:
        _log_follower_external(follower, vectors, scalars, codes, k)


def follower_done(follower):
    """Whether the follower (a planner's tuple, or an outside one's ``(increment, done)``) is done."""
    return follower[1].done if len(follower) == 4 else follower[1]


@overload(log_follower, jit_options={"cache": True})
def _log_follower_by_type(follower, vectors, scalars, codes, k):
    impl = _log_follower_planner if len(follower) == 4 else _log_follower_external
    return lambda follower, vectors, scalars, codes, k: impl(follower, vectors, scalars, codes, k)


@overload(follower_done, jit_options={"cache": True})
def _follower_done_by_type(follower):
    if len(follower) == 4:
        return lambda follower: follower[1].done
    return lambda follower: follower[1]


@kernel
def end_step(parts, follower, guarded, vectors, scalars, codes, events, count, settle_steps):
    """Step ``loop.k``'s second half: the follower's arm cycle (``follower`` a planner's tuple, or
    ``(increment, done)`` for one played from outside), the
    log's row, both stages' moves, and the end test (both planners done for ``settle_steps``
    more steps, or a latched guard); ``loop.k`` then moves on."""
    sensor_b = parts[3][0]
    stage_a_model, stage_a, stage_b_model, stage_b = parts[4][0], parts[5][0], parts[6][0], parts[7][0]
    faults, rngs, leader_model, leader_state = parts[8][0], parts[9], parts[10][0], parts[11][0]
    guard_models, guard_states, loop, step = parts[12], parts[13], parts[14][0], parts[15][0]
    rng_faults = rngs[4]
    leader = (leader_model, leader_state)
    guards = (guard_models[0], guard_states[0], guard_models[1], guard_states[1])
    k = loop.k
    x_b = vec3.load(step.x_b)
    force_b_meas = vec3.load(step.force_b_meas)
    arms = parts[16]
    position_b = arm_position(arms, 1, x_b, stage_b_model)
    _, step_b, status = arm_cycle(follower, guarded, guards[2], guards[3], force_b_meas, sensor_b.sequence,
                                  position_b)
    if status != CYCLE_OK:
        loop.status = FOLLOWER_BAD_FORCE if status == 1 else FOLLOWER_BAD_POSITION
        return
    force_b = vec3.load(step.force_b)
    step_a = vec3.load(step.step_a)
    vec3.store(vectors[k, X_A], vec3.load(step.x_a))
    vec3.store(vectors[k, X_B], x_b)
    vec3.store(vectors[k, FORCE_B], force_b)
    vec3.store(vectors[k, FORCE_B_MEAS], force_b_meas)
    vec3.store(vectors[k, FORCE_A_MEAS], vec3.load(step.force_a_meas))
    vec3.store(vectors[k, STEP_A], step_a)
    vec3.store(vectors[k, STEP_B], step_b)
    log_follower(follower, vectors, scalars, codes, k)
    ls = leader[1]
    norm = vec3.norm(force_b)
    scalars[k, FORCE_NORM], scalars[k, XI_A] = norm, ls.xi
    scalars[k, LEADER_DONE] = 1.0 if ls.done else 0.0
    scalars[k, SLACK] = 1.0 if norm == 0.0 else 0.0
    codes[k, LEADER_MODE] = ls.mode
    if guarded:
        ga, gb = guards[1], guards[3]
        scalars[k, GUARD_HOLD] = 1.0 if (ga.reason != 0 or gb.reason != 0) else 0.0
        scalars[k, GUARD_SCALED] = 1.0 if (ga.last_scale < 1 or gb.last_scale < 1) else 0.0
        codes[k, LEADER_GUARD], codes[k, FOLLOWER_GUARD] = ga.reason, gb.reason
    else:
        scalars[k, GUARD_HOLD] = scalars[k, GUARD_SCALED] = 0.0
        codes[k, LEADER_GUARD] = codes[k, FOLLOWER_GUARD] = 0
    arm_move(arms, 0, k, stage_a_model, stage_a, fault_command(faults, rng_faults, k, True, step_a, events, count))
    arm_move(arms, 1, k, stage_b_model, stage_b, fault_command(faults, rng_faults, k, False, step_b, events, count))
    loop.k = k + 1
    if guarded and (guards[1].stopped or guards[3].stopped):
        loop.status = GUARD_STOPPED                        # a latched guard ends the episode
        return
    if arms_stopped(arms):
        loop.status = ARM_STOPPED                          # an arm that can take no step ends it
        return
    if ls.done and follower_done(follower):
        if loop.both_done_at < 0:
            loop.both_done_at = k
        if k - loop.both_done_at >= settle_steps:
            loop.status = SETTLED
    else:
        loop.both_done_at = -1


@kernel
def run_steps(parts, follower, guarded, vectors, scalars, codes, events, count, settle_steps, k_stop):
    """Steps ``loop.k`` up to ``k_stop`` (or until the episode ends: ``loop.status``) with the
    follower planner ``(model, state, history, errors)``."""
    loop = parts[14][0]
    while loop.k < k_stop and loop.status == RUNNING:
        begin_step(parts, guarded, events, count)
        if loop.status != RUNNING:
            break
        end_step(parts, follower, guarded, vectors, scalars, codes, events, count, settle_steps)


@kernel
def episode_metrics(force_b, force_b_meas, force_norm, slack_log, n, desired_force_mN, max_force_mN, goal_um,
                    final_x_a):
    """The metrics of an episode's log (its first ``n`` rows of the true force, the follower's
    reading, the true force's norm and the slack flag): peak true and measured force
    (mN), the settle step (the first from which ``|F - F_d| <= 0.1 |F_d|`` holds to the end:
    0 when it always holds, NaN when it fails at the last step), the number of steps, the final
    force error (mN), the leader's
    distance to its goal (um), the RMS force error (mN), the slack events (taut-to-slack
    transitions of the true wire) and the steps above ``max_force_mN``."""
    tol = 0.1 * vec3.norm(desired_force_mN)
    peak, peak_measured, err_sq, err, last_out, slack_events, over = 0.0, 0.0, 0.0, 0.0, -1, 0, 0
    prev_slack = False
    for k in range(n):
        f = (force_b[k, 0], force_b[k, 1], force_b[k, 2])
        m = (force_b_meas[k, 0], force_b_meas[k, 1], force_b_meas[k, 2])
        peak = max(peak, force_norm[k])
        mn = vec3.norm(m)
        peak_measured = math.nan if (math.isnan(mn) or math.isnan(peak_measured)) else max(peak_measured, mn)
        err = vec3.norm(vec3.sub(f, desired_force_mN))
        if not err <= tol:
            last_out = k
        err_sq += err * err
        slack = slack_log[k] != 0.0
        if k > 0 and slack and not prev_slack:
            slack_events += 1
        prev_slack = slack
        if force_norm[k] > max_force_mN:
            over += 1
    if last_out < 0:
        settle = 0.0
    elif last_out + 1 < n:
        settle = float(last_out + 1)
    else:
        settle = math.nan
    return (peak, peak_measured, settle, float(n), err, vec3.norm(vec3.sub(final_x_a, goal_um)),
            math.sqrt(err_sq / n), float(slack_events), float(over))


# Entry points from Python: every array a top-level argument (numba types those fast; a tuple
# of structured arrays would be typed element by element in Python, at every call).
@kernel
def _run_at(wire, sensor, sensor_a, sensor_b, stage_a_model, stage_a, stage_b_model, stage_b, faults, rng_a, rng_b,
            aux_a, aux_b, rng_faults, leader_model, leader_state, guard_models, guard_states, loop, step,
            arm_models, arm_states, arm_joints, arm_info, arm_rng_a, arm_rng_b,
            follower_model, follower_state, history, errors, guarded, vectors, scalars, codes, events, count,
            settle_steps, k_stop):
    parts = (wire, sensor, sensor_a, sensor_b, stage_a_model, stage_a, stage_b_model, stage_b, faults,
             (rng_a, rng_b, aux_a, aux_b, rng_faults), leader_model, leader_state, guard_models, guard_states, loop,
             step, (arm_models, arm_states, arm_joints, arm_info, arm_rng_a, arm_rng_b))
    run_steps(parts, (follower_model[0], follower_state[0], history, errors), guarded, vectors, scalars, codes,
              events, count, settle_steps, k_stop)


@kernel
def _begin_external_at(wire, sensor, sensor_a, sensor_b, stage_a_model, stage_a, stage_b_model, stage_b, faults,
                       rng_a, rng_b, aux_a, aux_b, rng_faults, leader_model, leader_state, guard_models,
                       guard_states, loop, step, arm_models, arm_states, arm_joints, arm_info, arm_rng_a, arm_rng_b,
                       guarded, events, count):
    parts = (wire, sensor, sensor_a, sensor_b, stage_a_model, stage_a, stage_b_model, stage_b, faults,
             (rng_a, rng_b, aux_a, aux_b, rng_faults), leader_model, leader_state, guard_models, guard_states, loop,
             step, (arm_models, arm_states, arm_joints, arm_info, arm_rng_a, arm_rng_b))
    begin_step(parts, guarded, events, count)


@kernel
def _end_external_at(wire, sensor, sensor_a, sensor_b, stage_a_model, stage_a, stage_b_model, stage_b, faults,
                     rng_a, rng_b, aux_a, aux_b, rng_faults, leader_model, leader_state, guard_models, guard_states,
                     loop, step, arm_models, arm_states, arm_joints, arm_info, arm_rng_a, arm_rng_b,
                     follower_step_um, done, guarded, vectors, scalars, codes, events, count, settle_steps):
    parts = (wire, sensor, sensor_a, sensor_b, stage_a_model, stage_a, stage_b_model, stage_b, faults,
             (rng_a, rng_b, aux_a, aux_b, rng_faults), leader_model, leader_state, guard_models, guard_states, loop,
             step, (arm_models, arm_states, arm_joints, arm_info, arm_rng_a, arm_rng_b))
    end_step(parts, (follower_step_um, done), guarded, vectors, scalars, codes, events, count, settle_steps)


# ---------------------------------------------------------------------------------------------
# The bench builder and one episode's arrays.
# ---------------------------------------------------------------------------------------------
def initial_positions(scenario) -> tuple[np.ndarray, np.ndarray]:
    """Where the leader's and the follower's grippers start (um, the bench's frame): the
    follower where the wire pulls it with ``initial_force_mN``, or, for a slack start,
    ``l0 - initial_slack_um`` from the leader along that force."""
    s = scenario
    x_a0 = np.asarray(s.leader.start_um, float)
    x_b0 = Wire(s.wire.stiffness, s.wire.natural_length).follower_position_for(x_a0, s.follower.initial_force_mN)
    if s.follower.initial_slack_um > 0:       # a slack start: |x_a - x_b| = l0 - slack along that force
        u = np.asarray(s.follower.initial_force_mN, float)
        return x_a0, x_a0 - (s.wire.natural_length - s.follower.initial_slack_um) * u / np.linalg.norm(u)
    return x_a0, x_b0


def bench_generators(seed: int) -> tuple:
    """The bench's five generators, children of ``SeedSequence(seed)``: the leader's and the
    follower's sensor noise, their spikes/dropouts/drift, and the faults."""
    return tuple(np.random.Generator(np.random.PCG64(ss)) for ss in np.random.SeedSequence(seed).spawn(5))


def sensor_records(scenario) -> tuple[np.ndarray, np.ndarray]:
    """The scenario's sensor model (one element) and a fresh sensor state (one element)."""
    sens = scenario.sensor
    model = sensor_model(sens.noise_mN, sens.quantum_mN, sens.samples, sens.drift_mN, sens.spike_rate,
                         sens.spike_mN, sens.dropout_rate, sens.saturation_mN)
    state = records(SENSOR_STATE)
    state[0]["bias"] = np.asarray(sens.bias_mN, float)
    state[0]["last"] = np.nan
    return model, state


def reasons_text(leader_code: int, follower_code: int) -> str:
    """``"leader:<reason>,follower:<reason>"`` of two guards' reason codes ("" for none):
    the log's ``guard_reason`` and an episode's ``extras["guard_reason"]``."""
    return ",".join(f"{arm}:{reason_text(c)}" for arm, c in (("leader", leader_code), ("follower", follower_code)) if c)


def log_text(codes: np.ndarray) -> dict[str, np.ndarray]:
    """The log's text columns (``leader_mode``, ``follower_mode``, ``guard_reason``) of its
    code rows (n x :data:`LOG_CODES`)."""
    column = np.empty(len(codes), dtype=object)
    for k in range(len(codes)):
        column[k] = reasons_text(int(codes[k, LEADER_GUARD]), int(codes[k, FOLLOWER_GUARD]))
    return {"leader_mode": np.asarray(LEADER_MODES, dtype=object)[codes[:, LEADER_MODE]],
            "follower_mode": np.asarray(LOG_FOLLOWER_MODES, dtype=object)[codes[:, FOLLOWER_MODE]],
            "guard_reason": column}


class LogBuffers:
    """The arrays an episode logs into, grown as needed and reused by the next episode given
    the same buffers (a batch keeps one per thread: a fresh log of a thousand rows is half a
    MB that the system maps and unmaps each time, and threads contend for that)."""

    def __init__(self):
        self._rows = -1

    def take(self, rows: int):
        """(vectors, scalars, codes, events) views for ``rows`` rows (their contents undefined)."""
        if rows > self._rows:
            self._vectors = np.empty((rows, len(LOG_VECTORS), 3))
            self._scalars = np.empty((rows, len(LOG_SCALARS)))
            self._codes = np.empty((rows, len(LOG_CODES)), np.int64)
            self._events = np.empty((3 * rows + 4, 2), np.int64)
            self._rows = rows
        return self._vectors[:rows], self._scalars[:rows], self._codes[:rows], self._events[: 3 * rows + 4]


class Episode:
    """One episode's records and log, for the kernels above: the bench (true wire, sensors,
    stages, faults, generators seeded from ``seed``), the leader, the follower (``None``:
    played from outside), the two guards (``None``: unguarded) and the log of up to
    ``max_steps`` rows (into ``log``'s buffers when given). ``method`` and ``params`` are the
    planners' names for the result."""

    def __init__(self, scenario, seed: int, leader, follower, guards, max_steps: int, settle_steps: int = 0,
                 log: "LogBuffers | None" = None, *, method: str = "", params=None):
        s = scenario
        self.scenario, self.leader, self.follower, self.max_steps = scenario, leader, follower, int(max_steps)
        self.seed, self.method, self.params = int(seed), method, params      # what the result names
        self.settle_steps = int(settle_steps)
        x_a0, x_b0 = initial_positions(s)
        self.wire = records(WIRE)
        self.wire[0]["stiffness"], self.wire[0]["natural_length"] = s.wire.stiffness, s.wire.natural_length
        self.sensor, self.sensor_a = sensor_records(s)
        self.sensor_b = self.sensor_a.copy()
        self.stage_a_model = stage_model(s.stage.resolution_um, s.stage.travel_um)
        self.stage_b_model = stage_model(s.stage.resolution_um, s.stage.travel_um, s.follower.frame_offset_um)
        self.stage_a, self.stage_b = records(STAGE_STATE), records(STAGE_STATE)
        self.stage_a[0]["position"], self.stage_b[0]["position"] = x_a0, x_b0
        self.faults = fault_model(s.faults)
        self.rngs = bench_generators(seed)
        self.guarded = guards is not None
        if guards is None:
            self.guard_models, self.guard_states = records(GUARD_MODEL, 2), records(GUARD_STATE, 2)
        else:
            self.guard_models = stacked(guards[0].model, guards[1].model)
            self.guard_states = stacked(guards[0].state, guards[1].state)
        self.loop = records(LOOP)
        self.loop[0]["both_done_at"] = -1
        self.step = records(STEP)
        log = LogBuffers() if log is None else log
        self.vectors, self.scalars, self.codes, self.events = log.take(self.max_steps)
        self.count = np.zeros(1, np.int64)
        # the arms that carry an end instead of a stage (comanip.bench.arm; inactive records without)
        self.arms = arm_parts(s, seed, self.stage_a, self.stage_b, self.max_steps)
        self._parts = (self.wire, self.sensor, self.sensor_a, self.sensor_b, self.stage_a_model, self.stage_a,
                       self.stage_b_model, self.stage_b, self.faults, *self.rngs, leader.model, leader.state,
                       self.guard_models, self.guard_states, self.loop, self.step, *self.arms)

    # -- running -------------------------------------------------------------------------
    @property
    def k(self) -> int:
        """The next step (the number of steps logged)."""
        return int(self.loop[0]["k"])

    @property
    def status(self) -> int:
        """Why the loop stopped (:data:`RUNNING` while it has not)."""
        return int(self.loop[0]["status"])

    def run(self, k_stop: int | None = None) -> None:
        """Run the follower planner's episode up to step ``k_stop`` (default: ``max_steps``) or its end."""
        f = self.follower
        _run_at(*self._parts, f.model, f.state, f.history, f.errors, self.guarded, self.vectors, self.scalars,
                self.codes, self.events, self.count, self.settle_steps,
                self.max_steps if k_stop is None else min(int(k_stop), self.max_steps))

    def begin_external(self) -> None:
        """Step k's first half, for a follower played from outside."""
        _begin_external_at(*self._parts, self.guarded, self.events, self.count)

    def end_external(self, step_um, done: bool) -> None:
        """Step k's second half with the outside follower's increment (um) and ``done``."""
        s = tuple(float(v) for v in step_um)
        _end_external_at(*self._parts, s, bool(done), self.guarded, self.vectors, self.scalars, self.codes,
                         self.events, self.count, self.settle_steps)

    # -- what it did -------------------------------------------------------------------------
    def reading(self, arm: str) -> np.ndarray:
        """This step's reading of the ``arm``'s sensor (mN), once :meth:`begin_external` ran."""
        return self.step[0]["force_a_meas" if arm == "leader" else "force_b_meas"].copy()

    def true_force(self) -> np.ndarray:
        return self.step[0]["force_b"].copy()

    def position(self, arm: str) -> np.ndarray:
        """The ``arm``'s read-back position (um, its stage's own frame) at this step."""
        i = 0 if arm == "leader" else 1
        if self.arms[0][i]["active"]:
            return self.arms[1][i]["readback"] - (self.stage_a_model if i == 0 else self.stage_b_model)[0]["origin"]
        if arm == "leader":
            return self.step[0]["x_a"] - self.stage_a_model[0]["origin"]
        return self.step[0]["x_b"] - self.stage_b_model[0]["origin"]

    def final_leader_um(self) -> np.ndarray:
        """Where the leader's stage is now (um, the bench's frame)."""
        return self.stage_a[0]["position"].copy()

    def guard_reasons(self) -> str:
        """``"leader:<reason>,follower:<reason>"`` for the guards' current reasons ("" for none)."""
        if not self.guarded:
            return ""
        return reasons_text(int(self.guard_states[0]["reason"]), int(self.guard_states[1]["reason"]))

    def guard_stopped(self) -> bool:
        return self.guarded and bool(self.guard_states["stopped"].any())

    def fault_events(self) -> list[tuple[int, str]]:
        return [(int(k), FAULT_EVENTS[c]) for k, c in self.events[: self.count[0]]]

    def log(self, n: int | None = None) -> dict[str, np.ndarray]:
        """The first ``n`` rows (default: every step run) as an episode log: vectors (n x 3),
        scalars (n), and the modes and guard reasons as text."""
        n = self.k if n is None else n
        out: dict[str, np.ndarray] = {}
        for i, name in enumerate(LOG_VECTORS):
            out[name] = self.vectors[:n, i, :].copy()
        for i, name in enumerate(LOG_SCALARS):
            out[name] = self.scalars[:n, i].copy()
        out.update(log_text(self.codes[:n]))
        out.update(arm_log(self.arms, n))
        return out

    def row(self, k: int) -> dict:
        """Row ``k`` of the log, as ``run_episode``'s ``on_step`` hands it."""
        row: dict = {name: self.vectors[k, i, :].copy() for i, name in enumerate(LOG_VECTORS)}
        row.update({name: float(self.scalars[k, i]) for i, name in enumerate(LOG_SCALARS)})
        codes = self.codes[k]
        row["leader_mode"] = LEADER_MODES[codes[LEADER_MODE]]
        row["follower_mode"] = LOG_FOLLOWER_MODES[codes[FOLLOWER_MODE]]
        row["guard_reason"] = reasons_text(int(codes[LEADER_GUARD]), int(codes[FOLLOWER_GUARD]))
        return row

    def summary(self) -> tuple[dict, dict]:
        """The episode's metrics (with the guard's, when guarded) and extras (fault events, and
        the guard's reason when one latched)."""
        metrics = self.metrics()
        extras = {"fault_events": self.fault_events()}
        if self.guarded:
            hold, scaled = self.scalars[: self.k, GUARD_HOLD], self.scalars[: self.k, GUARD_SCALED]
            metrics["guard_held_steps"] = float(np.count_nonzero(hold))
            metrics["guard_scaled_steps"] = float(np.count_nonzero(scaled))
            metrics["guard_stopped"] = float(self.guard_stopped())
            extras["guard_reason"] = self.guard_reasons() if metrics["guard_stopped"] else ""
        arm_metrics, arm_extras = arm_summary(self.arms, self.k)
        metrics.update(arm_metrics)
        extras.update(arm_extras)
        return metrics, extras

    def metrics(self) -> dict[str, float]:
        """:func:`episode_metrics` of the log, with success (``comanip.episode.failed_criteria``)."""
        return metrics_of(self.vectors[:, FORCE_B, :], self.vectors[:, FORCE_B_MEAS, :], self.scalars[:, FORCE_NORM],
                          self.scalars[:, SLACK],
                          self.k, self.loop[0]["both_done_at"], self.scenario, self.final_leader_um())


METRICS = ("peak_force_mN", "peak_force_measured_mN", "settle_step", "steps", "final_force_error_mN",
           "final_position_error_um", "rms_force_error_mN", "slack_events", "over_limit_steps")


def metrics_of(force_b, force_b_meas, force_norm, slack, n: int, both_done_at: int, scenario, final_leader_um) -> dict:
    """An episode's metrics from its log's columns (:func:`episode_metrics`)."""
    from comanip.episode import failed_criteria
    s = scenario
    values = episode_metrics(force_b, force_b_meas, force_norm, slack, int(n),
                             tuple(float(v) for v in s.follower.desired_force_mN), float(s.max_force_mN),
                             tuple(float(v) for v in s.leader.goal_um),
                             tuple(float(v) for v in final_leader_um))
    m = dict(zip(METRICS, (float(v) for v in values)))
    metrics = {"peak_force_mN": m["peak_force_mN"], "peak_force_measured_mN": m["peak_force_measured_mN"],
               "settle_step": m["settle_step"],
               "done_step": float(both_done_at) if both_done_at >= 0 else float("nan")}
    metrics.update({k: m[k] for k in METRICS[3:]})
    metrics["success"] = float(not failed_criteria(metrics, s))
    return metrics
