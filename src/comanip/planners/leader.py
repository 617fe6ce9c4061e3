"""The leader's planner, eqs. 2-4, 22-24 and 26-27.

The leader knows its goal, the wire's stiffness, the force limit and its step limit. It
reads its own sensor and its own stage, and sets its pace by the force alone: a rising
force means the follower lags, so it slows down; a falling force means the follower has
caught up, so it speeds up (eq. 3).

Timeline: at step k the planner reads ``F_a(k)`` and ``x_a(k)`` and returns ``Δx_a(k)``,
which the stage executes before step k + 1 is read.

The equations are compiled kernels on 3-tuples (:mod:`comanip.jit`): :func:`leader_step`
advances a :data:`LEADER_STATE` record under a :data:`LEADER_MODEL` record, and
:class:`LeaderPlanner` is a thin holder of the two that checks its inputs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field as _field

import numpy as np

from comanip import vec3
from comanip.config import build, record_to_dict
from comanip.jit import kernel, records
from comanip.planners._inputs import FORCE_LIMIT_MN, POSITION_LIMIT_UM, positive, vector3, vector3_tuple
from comanip.planners.grid import grid_move
from comanip.planners.params import LeaderParams

__all__ = ["LeaderPlanner", "LeaderDiagnostics", "pace_factor", "initial_step", "approach_step",
           "reachable_goal", "force_change", "grow_back", "GRID_DIRECTION_RAD",
           "leader_step", "LEADER_MODEL", "LEADER_STATE", "LEADER_MODES", "leader_model"]

#: The leader's modes, as the state's ``mode`` code indexes them.
LEADER_MODES = ("idle", "initial", "transport", "approach", "hold", "done")
IDLE, INITIAL, TRANSPORT, APPROACH, HOLD, DONE = range(6)

#: What the leader knows and is tuned by: constant over an episode (um, mN, mN/um).
LEADER_MODEL = np.dtype([
    ("goal", "f8", 3), ("stiffness", "f8"), ("max_force", "f8"), ("max_step", "f8"),
    ("initial_step_fraction", "f8"), ("k_dF", "f8"), ("k_F", "f8"), ("reference_force", "f8"),
    ("xi_min", "f8"), ("xi_max", "f8"), ("min_step", "f8"), ("goal_tolerance", "f8"),
    ("approach_gain_max", "f8"), ("approach_gain_min", "f8"), ("ramp_steps", "i8"), ("robust", "?"),
    ("stage_resolution", "f8"), ("force_noise", "f8"), ("step_growth", "f8"), ("brake", "f8"),
])

#: What changes each step, and the last decision (``mode`` a code into :data:`LEADER_MODES`).
LEADER_STATE = np.dtype([
    ("k", "i8"), ("force_prev", "f8"), ("step_prev", "f8", 3), ("done", "?"),
    ("approaching", "?"),      # eqs. 26-27 once begun, until the goal is reached
    ("started", "?"),          # the first step (eqs. 22-23) taken; a hold delays it
    ("mode", "i8"), ("xi", "f8"), ("force_norm", "f8"), ("remaining", "f8"), ("step", "f8", 3),
    ("position_prev", "f8", 3), ("has_position_prev", "?"),   # um: the read-back at the last step
])

#: The robust leader places a step on its stage's grid along its reading's direction only while
#: that direction is known to this much (rad: sqrt(2) sigma / |F|, a reading's error across the
#: wire); beyond it a move chosen for its length along a wrong direction errs more along the true
#: one than the stage's own rounding does.
GRID_DIRECTION_RAD = 0.25


@kernel
def pace_factor(force_norm, force_norm_prev, k_dF, k_F, reference_force=0.0):
    """Eq. 3: ``ξ_a = (1 - (|F(k)| - |F(k-1)|)/k_ΔF) exp(-(|F(k)| - F_ref)/k_F)``.

    Forces in mN. ``reference_force = 0`` is the paper's exponential; a positive one
    lets the step hold (or grow) while the force stays below it (docs/readings.md).
    """
    return (1.0 - (force_norm - force_norm_prev) / k_dF) * math.exp(-(force_norm - reference_force) / k_F)


@kernel
def initial_step(remaining_um, force_norm, stiffness, max_force, max_step, fraction):
    """Eqs. 22-23: the first step, towards the goal, ``fraction`` of ``min((Fm - |F_a(0)|)/K, x_am)``.

    Lengths in um, forces in mN, stiffness in mN/um. A force already at the limit gives a
    zero step.
    """
    bound = max(min((max_force - force_norm) / stiffness, max_step), 0.0)
    n = vec3.norm(remaining_um)
    if n == 0.0:
        return (0.0, 0.0, 0.0)
    return vec3.scale(remaining_um, min(fraction * bound, n) / n)


@kernel
def approach_step(previous_um, remaining_um, force_norm, stiffness, max_force, gain_min, gain_max):
    """Eqs. 26-27: the step when the planned one would pass the goal, and its gain ``ξ_a``.

    ``Δx_a(k) = Δx_a(k-1) - ξ_a (Δx_a(k-1) - r(k))`` with ``r(k)`` the current remaining
    vector (um), and ``ξ_a <= min(Fm - |F|, |F|) / (K |Δx_a(k-1) - r(k)|)`` (eq. 27),
    clipped into ``[gain_min, gain_max]``. With ``ξ_a < 1`` the leader passes the goal a
    little and comes back: the change of its velocity, ``ξ_a |Δx_a(k-1) - r(k)|``, is what
    eq. 27 bounds, so that it cannot change the force by more than ``min(Fm - |F|, |F|)``;
    ``gain_min`` keeps a leader near a slack wire (small ``|F|``, small bound) from coasting
    far past its goal.
    """
    diff = vec3.sub(previous_um, remaining_um)
    n = vec3.norm(diff)
    bound = min(max_force - force_norm, force_norm) / (stiffness * n) if n > 0 else gain_max
    gain = min(max(bound, gain_min), gain_max)
    return vec3.axpy(-gain, diff, previous_um), gain


@kernel
def reachable_goal(goal_um, position_um, resolution_um):
    """The point nearest ``goal_um`` that a stage of ``resolution_um`` (per axis) can reach from
    ``position_um`` (a point it reached): ``x + q round((g - x)/q)`` per axis; the goal itself on a
    continuous stage (``q = 0``). um."""
    if resolution_um <= 0.0:
        return goal_um
    q = resolution_um
    return (position_um[0] + q * round((goal_um[0] - position_um[0]) / q),
            position_um[1] + q * round((goal_um[1] - position_um[1]) / q),
            position_um[2] + q * round((goal_um[2] - position_um[2]) / q))


@kernel
def force_change(force_norm, force_norm_prev, force_noise):
    """The change of ``|F|`` (mN) that eq. 3 answers: the robust leader leaves out the part a
    difference of two readings with ``force_noise`` mN per axis makes by itself (2 sqrt(2) sigma),
    so noise is not taken for a lagging or a catching-up follower."""
    change = force_norm - force_norm_prev
    band = 2.0 * math.sqrt(2.0) * force_noise
    if change > band:
        return change - band
    if change < -band:
        return change + band
    return 0.0


@kernel
def grow_back(step_um, made_um, commanded_um, stage_resolution_um):
    """The robust leader's step (um; eqs. 2 and 4 planned it) after its last one was cut short:
    at most the step its stage made (``made_um``, from the read-back), so that a step its guard
    cut is held for a step rather than jumping back to the planned one (each such jump is a rise
    of the force its partner meets unannounced); the step after one made in full grows as eq. 3
    and ``step_growth`` allow. A step made in full (within the stage's rounding) or not at all (a
    stage that did not move says nothing of a cut) leaves ``step_um`` as planned."""
    made = vec3.norm(made_um)
    rounding = math.sqrt(3.0) * 0.5 * stage_resolution_um + 1e-9
    if made <= 0.0 or made >= vec3.norm(commanded_um) - rounding:
        return step_um
    n = vec3.norm(step_um)
    return vec3.scale(step_um, made / n) if n > made else step_um


@kernel
def leader_step(model, state, force, position):
    """One step of the leader (eqs. 2-4, 22-24, 26-27): the increment (um) from its own force
    (mN) and position (um); ``state`` is advanced in place and records why.

    The robust method aims at the nearest point its stage can reach (:func:`reachable_goal`) and
    is done there, takes no planned step shorter than one stage step, moves onto that point at
    once when it is within one stage step on each axis, and reads the change of the force
    through :func:`force_change`. Its step grows by at most ``step_growth`` a step, brakes along
    ``sqrt(2 brake r)`` near the goal, grows back gently after a cut (:func:`grow_back`), and in
    transport is placed on the stage's grid by its length along the wire
    (:func:`~comanip.planners.grid.grid_move`)."""
    m, s = model, state
    fn = vec3.norm(force)
    goal = vec3.load(m.goal)
    target = reachable_goal(goal, position, m.stage_resolution) if m.robust else goal
    remaining = (target[0] - position[0], target[1] - position[1], target[2] - position[2])
    dist = vec3.norm(remaining)
    off_goal = vec3.norm(vec3.sub(goal, position))
    reached = off_goal < m.goal_tolerance or (m.robust and dist < 0.5 * m.stage_resolution)
    min_step = max(m.min_step, m.stage_resolution) if m.robust else m.min_step
    xi = math.nan
    if s.done or reached:                                                   # eq. 24
        s.done = True
        step, mode = (0.0, 0.0, 0.0), DONE
    elif fn >= m.max_force:
        step, mode = (0.0, 0.0, 0.0), HOLD
    elif m.robust and s.started and dist <= math.sqrt(3.0) * m.stage_resolution * (1.0 + 1e-6):
        step, mode = remaining, APPROACH        # one stage step or less on each axis: onto the point
        s.approaching = True
    elif not s.started:                                                     # eqs. 22-23
        s.started = True
        step = initial_step(remaining, fn, m.stiffness, m.max_force, m.max_step, m.initial_step_fraction)
        mode = INITIAL
    else:
        if m.robust:
            xi = pace_factor(s.force_prev + force_change(fn, s.force_prev, m.force_noise), s.force_prev,
                             m.k_dF, m.k_F, m.reference_force)              # eq. 3
        else:
            xi = pace_factor(fn, s.force_prev, m.k_dF, m.k_F, m.reference_force)   # eq. 3
        xi = min(max(xi, m.xi_min), m.xi_max)
        previous = (s.step_prev[0], s.step_prev[1], s.step_prev[2])
        length = min(max(xi * vec3.norm(previous), min_step), m.max_step)     # eqs. 2, 4
        if m.robust:
            # Robust: the step grows by at most step_growth a step (eq. 3 lets it grow by up to
            # xi_max, 30 %, at once: a jump of the force the follower meets one step late), and
            # near the goal it brakes along sqrt(2 brake r).
            length = min(length, max(vec3.norm(previous) + m.step_growth, min_step),
                         max(math.sqrt(2.0 * m.brake * dist), min_step))
        # eqs. 26-27: from the first step that would pass the goal on, every step is planned by
        # eq. 26, so that passing the goal and coming back is one smooth change of velocity (a
        # re-aimed eq. 2 step would reverse it at once).
        if m.robust and (s.approaching or length > dist):
            # Robust: no pass and come back (eq. 26 with a gain below 1 reverses the leader past
            # its goal, and the reversal slackens the wire): each step goes approach_gain_max of
            # the way left, never longer than the planned one, so the leader slows to a stop.
            step = vec3.scale(remaining, min(length, m.approach_gain_max * dist) / dist)
            xi = math.nan
            mode = APPROACH
            s.approaching = True
        elif s.approaching or length > dist:
            step, xi = approach_step(previous, remaining, fn, m.stiffness, m.max_force,
                                     m.approach_gain_min, m.approach_gain_max)
            mode = APPROACH
            s.approaching = True
        else:
            step = vec3.scale(remaining, length / dist)
            mode = TRANSPORT
        n = vec3.norm(step)
        if n > m.max_step:                                                  # eq. 4
            step = vec3.scale(step, m.max_step / n)
    if m.robust and s.k < m.ramp_steps and mode != HOLD:
        # Robust: the step length ramps up linearly to x_am over ramp_steps steps, so the
        # follower's first, blind step (compensation only) meets a small force rise.
        ramp = m.max_step * (s.k + 1) / (m.ramp_steps + 1)
        n = vec3.norm(step)
        if n > ramp:
            step = vec3.scale(step, ramp / n)
    planned = step
    if m.robust and s.has_position_prev and (mode == TRANSPORT or mode == APPROACH):
        step = grow_back(step, vec3.sub(position, vec3.load(s.position_prev)), vec3.load(s.step),
                         m.stage_resolution)
        if vec3.norm(step) < vec3.norm(planned):
            planned = step        # eq. 2 goes on from the step grown back, not from the plan
    if m.robust and mode == TRANSPORT and math.sqrt(2.0) * m.force_noise <= GRID_DIRECTION_RAD * fn:
        # On the stage's grid, the move whose length along the wire (the reading's direction) is
        # the planned one's: the rounding the stage would do changes the wire's length by up to
        # sqrt(3)/2 of a stage step, a jump in the force the follower cannot foresee. (Not in the
        # approach: there the steps shrink to the goal, and the stage's own rounding gets there.)
        step = grid_move(step, vec3.unit(force), m.stage_resolution, m.max_step)
    s.mode, s.xi, s.force_norm, s.remaining = mode, xi, fn, dist
    s.step[0], s.step[1], s.step[2] = step[0], step[1], step[2]
    vec3.store(s.position_prev, position)
    s.has_position_prev = True
    s.force_prev = fn
    if mode != DONE:      # eq. 2 goes on from the planned step (or the one grown back)
        s.step_prev[0], s.step_prev[1], s.step_prev[2] = planned[0], planned[1], planned[2]
    s.k += 1
    return step


@kernel
def _leader_step_at(models, states, force, position):
    return leader_step(models[0], states[0], force, position)


def leader_model(goal_um, stiffness: float, max_force: float, max_step: float, params: LeaderParams) -> np.ndarray:
    """A one-element :data:`LEADER_MODEL` array (inputs already checked)."""
    m = records(LEADER_MODEL)
    r = m[0]
    r["goal"] = goal_um
    r["stiffness"], r["max_force"], r["max_step"] = stiffness, max_force, max_step
    for name in ("initial_step_fraction", "k_dF", "k_F", "reference_force", "xi_min", "xi_max", "min_step",
                 "goal_tolerance", "approach_gain_max", "approach_gain_min", "ramp_steps", "stage_resolution",
                 "step_growth", "brake",
                 "force_noise"):
        r[name] = getattr(params, name)
    r["robust"] = params.method == "robust"
    return m


@dataclass(frozen=True)
class LeaderDiagnostics:
    """Why the leader took its last step.

    ``mode`` is ``"initial"`` (eqs. 22-23), ``"transport"`` (eqs. 2-4), ``"approach"``
    (eqs. 26-27), ``"hold"`` (force at the limit) or ``"done"`` (eq. 24). ``xi`` is ξ_a of
    eq. 3 (or of eq. 27 in the approach), after its clip; ``remaining_um`` the distance to
    the goal before the step; ``step_um`` the step.
    """

    step: int = -1
    mode: str = "idle"
    xi: float = float("nan")
    force_norm: float = float("nan")
    remaining_um: float = float("nan")
    step_um: np.ndarray = _field(default_factory=lambda: np.zeros(3))


class LeaderPlanner:
    """The leader: knows its goal (um, its own frame), never the desired force.

    ``step(force, position)`` takes the leader's own sensor reading (mN, the wire's pull on
    its gripper) and its stage's read-back position (um) and returns the increment to
    execute (um, shape (3,)). ``done`` turns true when the goal is within
    ``goal_tolerance`` (eq. 24); from then on every increment is zero.

    Every parameter of :class:`~comanip.planners.params.LeaderParams` is a keyword.
    """

    def __init__(self, goal, stiffness: float, max_force: float, max_step: float, *,
                 params: LeaderParams | None = None, **overrides):
        self.goal = vector3(goal, "goal", "um")
        self.stiffness = positive(stiffness, "stiffness", "mN/um")
        self.max_force = positive(max_force, "max_force", "mN")
        self.max_step = positive(max_step, "max_step", "um")
        base = params or LeaderParams()
        if overrides:
            base = build(LeaderParams, {**record_to_dict(base), **overrides}, "LeaderPlanner")
        self.params = base
        self.model = leader_model(self.goal, self.stiffness, self.max_force, self.max_step, base)
        self.state = records(LEADER_STATE)
        self.state[0]["xi"] = self.state[0]["force_norm"] = self.state[0]["remaining"] = np.nan

    @property
    def done(self) -> bool:
        """True once the leader is within ``goal_tolerance`` um of its goal (eq. 24)."""
        return bool(self.state[0]["done"])

    @property
    def diagnostics(self) -> LeaderDiagnostics:
        """A read-only view of the last decision."""
        s = self.state[0]
        if s["mode"] == IDLE:
            return LeaderDiagnostics()
        return LeaderDiagnostics(step=int(s["k"]) - 1, mode=LEADER_MODES[s["mode"]], xi=float(s["xi"]),
                                 force_norm=float(s["force_norm"]), remaining_um=float(s["remaining"]),
                                 step_um=s["step"].copy())

    def step(self, force, position) -> np.ndarray:
        """Plan one increment (um) from the leader's own force (mN) and position (um)."""
        f = vector3_tuple(force, "force", "mN", FORCE_LIMIT_MN)
        x = vector3_tuple(position, "position", "um", POSITION_LIMIT_UM)
        return np.array(_leader_step_at(self.model, self.state, f, x))

    def __repr__(self) -> str:
        return (f"LeaderPlanner(goal={self.goal.tolist()}, stiffness={self.stiffness}, "
                f"max_force={self.max_force}, max_step={self.max_step}, method={self.params.method!r})")
