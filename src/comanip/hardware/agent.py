"""``comanip agent leader|follower``: one arm's program, alone with its own sensor and stage.

The agent reads only its own Net F/T endpoint (:class:`~comanip.hardware.netft.NetFTClient`)
and drives only its own stage endpoint (:class:`~comanip.hardware.stage.LineStageDriver`,
``socket://host:port`` or a serial device; with ``--stage-protocol ds102`` a Suruga Seiki
DS102/DS112 controller, :class:`~comanip.hardware.ds102.DS102Stage`; with ``--stage-protocol
arm-sim`` the scenario's ``[leader.arm]``/``[follower.arm]`` on simulated joints,
:class:`~comanip.hardware.arm_stage.ArmStage`). It shares nothing with the other arm.

Each cycle, on a deadline scheduler at ``--rate`` Hz (``time.monotonic``; it sleeps until the
next tick; after a cycle that overran, the next one starts at once if its tick is less than
``--catch-up`` periods past, else on the next tick to come, the missed ticks counted; never a
burst. A cycle on time reads before either arm moves, as in the in-process episode; a
caught-up one that starts later than ``--move-phase`` reads after the other arm's move of
that period, a fresher reading):

1. read the newest sensor record (:class:`~comanip.hardware.netft.SensorTimeout` after
   ``--sensor-timeout`` s stops the stage and ends the run);
2. read the stage position and run the arm cycle the in-process episode runs
   (:func:`comanip.cycle.cycle`): the :class:`~comanip.planners.guard.SafetyGuard` judges
   the reading (force limit, sensor faults), the arm's planner plans one increment from a
   reading it accepts, and the guard lets through what is safe of it;
3. command the move (``MOVA`` to position + increment) and wait until the stage reports it
   has stopped, then discard every sensor record already queued, so the next planning step
   uses a record sampled after the move: the timeline read, plan, execute, read of the
   in-process episode.

It stops its stage (``STOP``) on SIGINT/SIGTERM, on a sensor timeout, on a latched guard
(force above ``max_force``, saturation, repeated faults, held at the force limit for
``--held-cycles`` cycles: the other arm has stopped yielding) and on a reading above
``max_force``; it exits when its planner has been done for ``--done-cycles`` cycles in a
row, or after ``--max-steps`` cycles.

Log: JSON Lines, appended and flushed per line: a ``start`` line, one ``step`` line per cycle
(``k``, ``t`` (s since start), ``t_wall``, ``force`` (mN), ``seq``, ``status``, ``position``
(um, the stage's own frame), ``step`` (um, executed increment), ``planned`` (um, before the
guard), ``done``, ``guard``, ``mode``, ``work_ms``, ``late``), and an ``end`` line with the
reason and the timing. ``--mcap FILE`` records the same lines as they are written, as MCAP
(:class:`comanip.recording.AgentRecorder`: the pose and wrench as ROS 2 messages, the rest
on JSON channels, a chunk every :data:`~comanip.recording.FLUSH_STEPS` cycles, so that a
killed agent's file is readable up to its last chunk). The timing is printed on stdout as
one JSON line at the end:
``cycles``, ``rate_hz`` achieved, ``period_ms`` mean/std, ``jitter_ms`` (start lateness
against the schedule: mean, p99, max), ``work_ms`` mean/max, ``late_cycles`` (work overran
the period) and ``late_pct``.

The stage is watched too: a move that takes longer than ``--move-timeout`` (``stage_slow``)
and a read-back more than the arm's step limit from where the stage was told to be
(``stage_jump``: it lost its position, or something else moved it) stop the stage and end the
run as a stage error.

Exit codes: 0 done or ``--max-steps`` reached, 3 sensor timeout, 4 force limit or guard
stop, 5 stage error (``stage_error``, ``stage_slow``, ``stage_jump``), 130 SIGINT, 143 SIGTERM.
Any exit but 0 also prints its reason as one line on stderr.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import signal
import sys
import time
from pathlib import Path

import numpy as np

from comanip.cycle import cycle
from comanip.episode import HELD_STEPS
from comanip.files import FileTooLarge, read_bounded, read_json
from comanip.hardware.netft import NetFTClient, SensorTimeout, force_unit_scale_mN
from comanip.hardware.stage import LineStageDriver, StageError, shortening_first
from comanip.scenarios import Scenario

__all__ = ["make_planner", "make_guard", "make_sensor", "make_stage", "Agent", "add_arguments",
           "add_sensor_arguments", "add_stage_arguments", "run", "timing_report"]

ROLES = ("leader", "follower")
#: The agent's Net F/T clients (``--sensor-backend``): comanip's own and pyNetFT's.
SENSOR_BACKENDS = ("netft", "pynetft")
#: What the agent's stage is (``--stage-protocol``): a controller of
#: :data:`comanip.hardware.stage.STAGE_PROTOCOLS`, or ``arm-sim``, the scenario's arm of this
#: role on simulated joints (:class:`~comanip.hardware.arm_stage.ArmStage`, no connection).
ARM_SIM = "arm-sim"
EXIT_OK, EXIT_SENSOR, EXIT_FORCE, EXIT_STAGE = 0, 3, 4, 5
EXIT_SIGNAL = {signal.SIGINT: 130, signal.SIGTERM: 143}


def make_planner(role: str, scenario: Scenario, method: str = "proposed", params=None):
    """The planner of one arm, given only what that arm knows of ``scenario``
    (:func:`comanip.episode.make_leader` / :func:`~comanip.episode.make_follower`), with the
    parameters scaled to the scenario's ``[scale]`` as :func:`~comanip.episode.run_episode`
    scales them."""
    from comanip.episode import make_follower, make_leader
    from comanip.planners.params import load_params
    params = scenario.planner_params(load_params(params))
    if role == "leader":
        return make_leader(scenario, method, params)
    if role == "follower":
        return make_follower(scenario, method, params)
    raise ValueError(f"role must be leader or follower, got {role!r}")


#: The share of ``max_force`` an agent's guard holds in reserve (the simulated episode: 5 %).
RESERVE_FRACTION = 0.2
#: Cycles an agent's guard may hold its arm at the force limit before it latches (the same
#: rule as the simulated episode's guard).
HELD_CYCLES = HELD_STEPS
#: Seconds a move (``MOVW``'s round trip, or ``MOVA`` and the wait) may take before the agent
#: stops. The simulated bench answers in under a millisecond, but a busy machine stalls a
#: process for 100-200 ms now and then (docs/hardware.md); 0.5 s is past any of those.
MOVE_TIMEOUT_S = 0.5
#: Seconds an agent waits for a sensor record before it stops its stage (``--sensor-timeout``).
SENSOR_TIMEOUT_S = 0.1


def guard_options(scenario: Scenario, held_cycles: int | None = HELD_CYCLES) -> dict:
    """The :class:`SafetyGuard` keywords an agent adds to :func:`comanip.episode.make_guard`'s
    defaults: the reserve (mN) and ``max_held_steps``; ``run_episode(guard=...)`` takes the
    same dict, for an in-process episode behind the agents' guards."""
    return {"reserve_mN": RESERVE_FRACTION * scenario.max_force_mN, "max_held_steps": held_cycles}


def warm_up(planner, guard=None) -> None:
    """Load (or compile) the compiled arm cycle of ``planner`` and ``guard`` (None: unguarded):
    one cycle on copies of both, so that nothing of their state changes. Without it an arm's
    first cycle carries the load (half a second from numba's cache, seconds when it compiles)."""
    import copy
    force, position = np.ones(3), np.zeros(3)
    planner = copy.deepcopy(planner)
    if guard is None:
        planner.step(force, position)
    else:
        cycle(planner, copy.deepcopy(guard), force, 1, position)


def wait_for_ports_file(path: str | Path, seconds: float) -> None:
    """Wait up to ``seconds`` (s) for the ports file of a running bench, started beside this
    agent (it writes the file whole, by a rename): one a bench no longer running left behind
    (its ``pid`` gone) is waited past, for the new bench to replace. One-line ConfigError if
    none came."""
    from comanip.config import ConfigError
    deadline = time.monotonic() + seconds
    while not _bench_running(path):
        if time.monotonic() >= deadline:
            raise ConfigError(f"--ports-file {path}: no running bench wrote it within --ports-wait {seconds:g} s")
        time.sleep(0.02)


def _bench_running(path: str | Path) -> bool:
    """Whether ``path`` is the ports file of a bench process that is running now."""
    try:
        pid = int(read_json(path)["pid"])
        if pid <= 0:                       # 0 and below name process groups, not a bench
            return False
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True                        # another user's bench: running
    except (OSError, ValueError, KeyError, TypeError):
        return False                       # not there (yet), or not a ports file
    return True


def make_guard(role: str, scenario: Scenario, held_cycles: int | None = HELD_CYCLES, **options):
    """The arm's :class:`SafetyGuard`: :func:`comanip.episode.make_guard` with 20 % of
    ``max_force`` in reserve (the simulated episode holds 5 %): on a real bench the two arms
    do not move at the same instant, and the other arm's step lands before the next reading.

    ``held_cycles``: the guard latches (``held_at_limit``) once it has had to cut this many
    steps in a row with the force within 10 % of its limit: the arm is pressing the wire
    against the limit and the other end does not yield (its program died, or an obstacle);
    and (``unresolved_tare``) once a suspected tare has held it as many steps with no verdict
    from the slack probe (a blocked stage, no read-back). ``None`` never latches on either. ``options``: more SafetyGuard keywords (``tare_watch=False``)."""
    from comanip.episode import make_guard as episode_guard
    return episode_guard(role, scenario, {**guard_options(scenario, held_cycles), **options})


def timing_report(starts: list[float], scheduled: list[float], works: list[float], late: int,
                  period: float) -> dict:
    """Timing of a run: achieved rate, period spread, start jitter, work time, late cycles."""
    n = len(starts)
    out = {"cycles": n, "target_hz": round(1.0 / period, 3), "late_cycles": int(late),
           "late_pct": round(100.0 * late / n, 3) if n else 0.0}
    if n >= 2:
        periods = np.diff(starts)
        out["rate_hz"] = round((n - 1) / (starts[-1] - starts[0]), 3)
        out["period_ms"] = {"mean": round(1e3 * periods.mean(), 4), "std": round(1e3 * periods.std(), 4),
                            "max": round(1e3 * periods.max(), 4)}
    else:
        out["rate_hz"] = 0.0
    if n:
        lag = 1e3 * (np.asarray(starts) - np.asarray(scheduled))
        out["jitter_ms"] = {"mean": round(float(lag.mean()), 4), "p99": round(float(np.percentile(lag, 99)), 4),
                            "max": round(float(lag.max()), 4)}
    if works:     # a cycle cut short by an error has a start and no work time
        w = 1e3 * np.asarray(works)
        out["work_ms"] = {"mean": round(float(w.mean()), 4), "p99": round(float(np.percentile(w, 99)), 4),
                          "max": round(float(w.max()), 4)}
    return out


def _vec(v) -> list[float]:
    return [round(float(x), 6) for x in v]


_NAN3 = np.full(3, np.nan)     # what the guard is handed for a flagged or non-finite reading


class Agent:
    """One arm: its planner (through its guard) between its own sensor and stage.

    ``sensor`` is a started :class:`NetFTClient`-like object (``read(timeout)``), ``stage``
    a :class:`Stage`. ``stop_requested`` is polled each cycle (set it from a signal handler).
    ``clock`` (s) and ``sleep`` are the scheduler's time base, ``time.monotonic`` and
    ``time.sleep`` unless a test gives a simulated one. ``sensor_to_stage`` (3 x 3) takes
    the sensor's force into the stage's axes as the wire's pull on the gripper (a rotation,
    times -1 for a sensor that reads the gripper's pull on the wire); the planner, the guard
    and the log see the force in the stage's axes. Default: the identity. ``average``: plan
    from the mean of the records that arrived since the last move (``read_mean``), not the
    newest one.
    """

    def __init__(self, role: str, scenario: Scenario, sensor, stage, *, rate_hz: float = 100.0,
                 max_steps: int = 10_000, done_cycles: int = 1, sensor_timeout_s: float = SENSOR_TIMEOUT_S,
                 move_timeout_s: float = MOVE_TIMEOUT_S, log_path: str | Path | None = None, method: str = "proposed",
                 params=None, guard: bool | dict = True, move_phase: float = 0.3, held_cycles: int | None = HELD_CYCLES,
                 catch_up: float = 0.5, clock=time.monotonic, sleep=time.sleep, sensor_to_stage=None,
                 average: bool = False, max_jump_um: float | None = None, mcap_path: str | Path | None = None):
        if role not in ROLES:
            raise ValueError(f"role must be leader or follower, got {role!r}")
        self.role, self.scenario = role, scenario
        self.sensor, self.stage = sensor, stage
        self.rate_hz = float(rate_hz)
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ValueError(f"rate_hz: expected a positive number, got {rate_hz!r}")
        self.max_steps = int(max_steps)
        if self.max_steps < 1:
            raise ValueError(f"max_steps: expected at least 1, got {max_steps!r}")
        self.done_cycles = int(done_cycles)
        if self.done_cycles < 1:
            raise ValueError(f"done_cycles: expected at least 1, got {done_cycles!r}")
        self.sensor_timeout_s = float(sensor_timeout_s)
        if not (math.isfinite(self.sensor_timeout_s) and self.sensor_timeout_s > 0):
            raise ValueError(f"sensor_timeout_s: expected a positive number of seconds, got {sensor_timeout_s!r}")
        self.move_timeout_s = float(move_timeout_s)
        if not (math.isfinite(self.move_timeout_s) and self.move_timeout_s > 0):
            raise ValueError(f"move_timeout_s: expected a positive number of seconds, got {move_timeout_s!r}")
        # A read-back this far (um) from where the stage was told to be is no step of ours: by
        # default the arm's step limit (a stage that lost its position, or another program's move).
        arm = scenario.leader if role == "leader" else scenario.follower
        self.max_jump_um = float(arm.max_step_um if max_jump_um is None else max_jump_um)
        if not (math.isfinite(self.max_jump_um) and self.max_jump_um > 0):
            raise ValueError(f"max_jump_um: expected a positive number of um, got {max_jump_um!r}")
        self.planner = make_planner(role, scenario, method, params)
        # guard: True, False, or a dict of more SafetyGuard keywords (``{"tare_watch": False}``)
        self.guard = make_guard(role, scenario, held_cycles, **(guard if isinstance(guard, dict) else {})) \
            if guard else None
        self.max_force = float(scenario.max_force_mN)
        self.move_phase = float(move_phase)
        if not 0.0 <= self.move_phase < 1.0:
            raise ValueError(f"move_phase: expected a fraction of the period in [0, 1), got {move_phase!r}")
        self._clock, self._sleep = clock, sleep      # the scheduler's time (s): injectable for tests
        self.average = bool(average)                 # plan from the mean of the cycle's records
        self._movw = True                            # until the stage says it does not know MOVW
        self.sensor_to_stage = None
        if sensor_to_stage is not None:
            m = np.asarray(sensor_to_stage, dtype=float)
            if m.shape != (3, 3) or not np.isfinite(m).all() \
                    or not np.allclose(m @ m.T, np.eye(3), atol=1e-6):
                raise ValueError("sensor_to_stage: expected a 3 x 3 rotation (or minus one), "
                                 f"got {np.array2string(m, precision=3, separator=',')}")
            self.sensor_to_stage = m
        self.catch_up = float(catch_up)
        if not 0.0 <= self.catch_up < 1.0:
            raise ValueError(f"catch_up: expected a fraction of the period in [0, 1), got {catch_up!r}")
        self.log_path = Path(log_path) if log_path is not None else None
        self.mcap_path = Path(mcap_path) if mcap_path is not None else None   # MCAP of the log's lines
        self.method, self.params = method, params
        self.stop_requested: int | None = None   # a signal number once asked to stop
        self.reason = ""
        self.timing: dict = {}
        self.steps = 0
        self.skipped = 0
        self.schedule: list[float] = []
        self._last_raw_seq: int | None = None     # see _guard_sequence
        self._resyncs = 0
        self._seq_offset = 0

    def _stop_stage(self) -> None:
        try:
            self.stage.stop()
        except Exception as e:  # the stage may be gone; nothing else to do
            print(f"comanip agent {self.role}: STOP failed: {e}", file=sys.stderr)

    def _move(self, target: np.ndarray) -> np.ndarray | None:
        """Move to ``target`` (um) and wait until the stage stops: ``MOVW`` (one round trip; the
        position it answers with is returned) where the stage has it, else ``MOVA`` and ``MOV?``
        polls (None: the position is read at the next cycle). A controller that answers
        ``MOVW`` with an unknown-command error gets ``MOVA`` from then on."""
        if self._movw and hasattr(self.stage, "move_to_and_wait"):
            try:
                return self.stage.move_to_and_wait(target, self.move_timeout_s)
            except StageError as e:
                if "unknown command" not in str(e):
                    raise
                self._movw = False
        self.stage.move_to(target)
        self.stage.wait_move(self.move_timeout_s)
        return None

    def _sensor_note(self) -> str:
        """What the client saw, for a timeout's reason: records dropped as out of order (the box
        restarted its numbering?) or from elsewhere, when there were any."""
        st = getattr(self.sensor, "stats", None)
        if st is None or not (getattr(st, "out_of_order", 0) or getattr(st, "malformed", 0)):
            return ""
        return f" ({st.out_of_order} records out of order, {st.malformed} foreign or malformed datagrams so far)"

    def _stage_fault(self, position, expected) -> str:
        """Why a read-back ``position`` (um) cannot be where the stage is, or ``""``: not finite,
        or more than :attr:`max_jump_um` from ``expected`` (um; None: nothing to compare)."""
        p = np.asarray(position, float)
        if p.shape != (3,) or not np.isfinite(p).all():
            return f"stage_jump: the stage reports {np.array2string(p, precision=3)} um"
        if expected is None:
            return ""
        jump = float(np.linalg.norm(p - expected))
        if jump > self.max_jump_um:
            return (f"stage_jump: the stage reports {jump:.1f} um from where it was told to be "
                    f"(more than the step limit, {self.max_jump_um:g} um)")
        return ""

    def _guard_sequence(self, reading) -> int:
        """The reading's ``rdt_sequence`` for the guard's staleness check, kept increasing
        across a stream the box restarted (the client's ``stats.resyncs`` went up: a START from
        anyone numbers the stream from 1 again) and across the 32-bit wrap."""
        seq = int(reading.rdt_sequence)
        stats = getattr(self.sensor, "stats", None)
        resyncs = getattr(stats, "resyncs", 0)
        last = self._last_raw_seq
        if last is not None:
            if resyncs != self._resyncs:             # continue from the last one, as one stream
                self._seq_offset += last + 1 - seq
            elif seq < last and last - seq > (1 << 31):
                self._seq_offset += 1 << 32
        self._resyncs, self._last_raw_seq = resyncs, seq
        return seq + self._seq_offset

    def _step(self, reading, position) -> tuple[np.ndarray, np.ndarray]:
        """(planned, safe) increments (um) for one reading: the arm cycle of the simulated
        episode (:func:`comanip.cycle.cycle`: a latched guard gives zero steps, a reading the
        guard holds never reaches the planner, the planned step passes through the guard). A
        reading the box flags (status) or that is not finite reaches the guard as a missing one."""
        force = np.asarray(reading.force_mN, float)
        bad = (not reading.ok) or not np.isfinite(force).all()
        if self.guard is None:
            planned = np.zeros(3) if bad else self.planner.step(force, position)
            return planned, planned
        return cycle(self.planner, self.guard, _NAN3 if bad else force, self._guard_sequence(reading), position)

    def warm_up(self) -> None:
        """Load (or compile) the compiled arm cycle before tick 0 (:func:`warm_up`), so that
        the first cycle does not carry the load."""
        warm_up(self.planner, self.guard)

    def run(self, start_at_monotonic: float | None = None) -> int:
        """Run until done, ``max_steps``, a stop request or a fault; returns the exit code.

        Tick ``k`` is at ``start_at_monotonic + k / rate_hz`` (default: now). The sensor is read
        at the tick; the move is commanded ``move_phase`` periods after it (at once if planning
        took longer), so two arms on one time base both read before either moves, as in the
        in-process episode.
        """
        fh = None
        if self.log_path is not None:
            self.log_path.parent.mkdir(parents=True, exist_ok=True)
            fh = self.log_path.open("a", encoding="utf-8")
        recorder = None
        if self.mcap_path is not None:
            from comanip.recording import AgentRecorder
            recorder = AgentRecorder(self.mcap_path, self.role, self.scenario, self.method, self.params, self.rate_hz)
        t0 = self._clock()

        def log(row: dict, diagnostics=None) -> None:
            line = {"role": self.role, "t": round(self._clock() - t0, 6), **row}
            if fh is not None:
                fh.write(json.dumps(line) + "\n")
                fh.flush()
            if recorder is not None:          # the same line, as MCAP
                recorder.line(line, diagnostics)

        period = 1.0 / self.rate_hz
        starts: list[float] = []
        scheduled: list[float] = []      # the tick (s, scheduler clock) each cycle ran for
        self.schedule = scheduled
        works: list[float] = []
        late = 0
        done_in_row = 0
        code = EXIT_OK
        log({"event": "start", "t_wall": time.time(), "scenario": self.scenario.name, "rate_hz": self.rate_hz,
             "guard": self.guard is not None, "max_steps": self.max_steps})
        next_t = self._clock() if start_at_monotonic is None else float(start_at_monotonic)
        if not math.isfinite(next_t):
            raise ValueError(f"start_at_monotonic: expected a finite time (s), got {start_at_monotonic!r}")
        known_position = None
        expected = None                  # where the stage should be (um): the last target or read-back
        try:
            for k in range(self.max_steps):
                if self.stop_requested is not None:
                    break
                now = self._clock()
                if next_t > now:
                    self._sleep(next_t - now)
                    if self.stop_requested is not None:
                        break
                t_start = self._clock()
                starts.append(t_start)
                scheduled.append(next_t)
                if self.guard is not None and t_start > next_t + self.move_phase * period:
                    self.guard.partner_steps(1)     # reads after the other arm's move of this period
                try:
                    reading = (self.sensor.read_mean(self.sensor_timeout_s) if self.average
                               else self.sensor.read(self.sensor_timeout_s))
                except SensorTimeout as e:
                    self.reason, code = f"sensor_timeout: {e}{self._sensor_note()}", EXIT_SENSOR
                    break
                if self.sensor_to_stage is not None and not (
                        self.guard is not None and self.guard.saturated(reading.force_mN)):
                    # into the stage's axes, as the pull on the gripper (a saturated reading is
                    # left as the sensor gave it: the guard judges saturation per sensor channel)
                    f_stage = self.sensor_to_stage @ reading.force_mN
                    f_stage.setflags(write=False)
                    reading = dataclasses.replace(reading, force_mN=f_stage)
                # The read-back of the last move's MOVW reply is where the stage is; ask only
                # when there is none (the start, or a cycle without a move).
                position = known_position if known_position is not None else self.stage.get_position()
                known_position = None
                fault = self._stage_fault(position, expected)
                if fault:
                    self.reason, code = fault, EXIT_STAGE
                    break
                planned, step = self._step(reading, position)
                force_norm = float(np.linalg.norm(reading.force_mN)) if reading.ok else float("nan")
                if force_norm > self.max_force:
                    step = np.zeros(3)
                expected, fault = position, ""
                if np.any(step != 0):
                    wait = next_t + self.move_phase * period - self._clock()
                    if wait > 0:
                        self._sleep(wait)
                    t_move = self._clock()
                    expected = position + step
                    if hasattr(self.stage, "axis_order"):     # a controller that runs its axes in turn
                        self.stage.axis_order = shortening_first(step, reading.force_mN)
                    known_position = self._move(expected)
                    move_s = self._clock() - t_move
                    if move_s > self.move_timeout_s:
                        fault = (f"stage_slow: the move took {move_s:.3f} s "
                                 f"(--move-timeout {self.move_timeout_s:g} s)")
                    elif known_position is not None:
                        fault = self._stage_fault(known_position, expected)
                    try:   # records sampled before the move ended are stale now
                        self.sensor.read(0)
                    except SensorTimeout:
                        pass
                done = bool(self.planner.done)
                done_in_row = done_in_row + 1 if done else 0
                work = self._clock() - t_start
                works.append(work)
                is_late = self._clock() > next_t + period
                late += is_late
                diag = self.planner.diagnostics
                log({"event": "step", "k": k, "t_wall": time.time(), "force": _vec(reading.force_mN),
                     "seq": reading.rdt_sequence, "status": reading.status, "position": _vec(position),
                     "step": _vec(step), "planned": _vec(planned), "done": done,
                     "guard": self.guard.reason if self.guard is not None else "",
                     "mode": getattr(diag, "mode", ""), "work_ms": round(1e3 * work, 4), "late": bool(is_late)},
                    diag)
                self.steps = k + 1
                if fault:
                    self.reason, code = fault, EXIT_STAGE
                    break
                if self.guard is not None and self.guard.stopped:
                    self.reason, code = f"guard: {self.guard.reason}", EXIT_FORCE
                    break
                if force_norm > self.max_force:
                    self.reason, code = f"force_limit: |F| = {force_norm:.1f} mN > {self.max_force:g} mN", EXIT_FORCE
                    break
                if done_in_row >= self.done_cycles:
                    self.reason = "done"
                    break
                next_t += period
                now = self._clock()
                if now > next_t + self.catch_up * period:
                    # overran by more than the catch-up window: resume on the next tick of the
                    # time base, so that the phase with the other arm (read at the tick, move
                    # later) is kept; the missed ticks are counted, not burst through
                    missed = math.ceil((now - next_t) / period)
                    self.skipped += missed
                    next_t += missed * period
                    if self.guard is not None:
                        self.guard.partner_steps(missed)   # the other arm moved on meanwhile
                # else: a small overrun, this tick's cycle starts at once (late) and still
                # moves in the same period as the other arm: no step is lost
            else:
                self.reason = "max_steps"
            if self.stop_requested is not None:
                self.reason = f"signal {signal.Signals(self.stop_requested).name}"
                code = EXIT_SIGNAL.get(self.stop_requested, 1)
        except StageError as e:
            self.reason, code = f"stage_error: {e}", EXIT_STAGE
        finally:
            if self.reason != "done" and self.reason != "max_steps":
                self._stop_stage()
            self.timing = timing_report(starts, scheduled, works, late, period)
            self.timing["skipped_ticks"] = self.skipped
            log({"event": "end", "t_wall": time.time(), "reason": self.reason or "error", "code": code,
                 "steps": self.steps, "done": bool(self.planner.done), "timing": self.timing})
            if fh is not None:
                fh.close()
            if recorder is not None:
                recorder.close()
        return code


# --------------------------------------------------------------------------- CLI

def add_sensor_arguments(p) -> None:
    """The sensor's options, shared by ``comanip agent`` and ``comanip sensor``: its scale
    (:func:`make_sensor`) and its mounting (:func:`sensor_to_stage`)."""
    p.add_argument("--calibration", default=None, metavar="HOST[:PORT]|FILE",
                   help="scale the sensor's counts by the Net F/T box's own calibration: its web server "
                        "(http://HOST/netftapi2.xml; 'box' for --host) or a saved copy of that page; "
                        "default: --counts-per-force and --force-unit")
    p.add_argument("--counts-per-force", type=float, default=1e6,
                   help="counts per force unit of the box (default: %(default)g, the simulated box's)")
    p.add_argument("--force-unit", default="N", help="the box's force unit: N, mN, lbf, ... (default: %(default)s)")
    p.add_argument("--sensor-rotation", type=float, nargs=3, default=None, metavar=("RX", "RY", "RZ"),
                   help="the sensor's mounting: rotate its force into the stage's axes by these angles "
                        "(deg, about the stage's x, y, z in that order)")
    p.add_argument("--invert-force", action="store_true",
                   help="the sensor reads the gripper's pull on the wire: take minus its force")
    p.add_argument("--sensor-backend", choices=SENSOR_BACKENDS, default="netft",
                   help="the Net F/T client: comanip's own (netft, the default) or pyNetFT (pynetft, the "
                        "extra 'pynetft'; it ends the stream at a record flagged faulty: docs/hardware.md)")


def add_stage_arguments(p) -> None:
    """The stage's options (:func:`make_stage`): its protocol, link and, for a DS102, wiring."""
    from comanip.hardware.ds102 import add_arguments as add_ds102_arguments
    from comanip.hardware.stage import STAGE_PROTOCOLS
    p.add_argument("--stage-url", default=None, help="a pyserial URL of the stage instead (e.g. /dev/ttyUSB0)")
    p.add_argument("--stage-protocol", choices=(*STAGE_PROTOCOLS, ARM_SIM), default="line",
                   help="what the stage controller speaks: comanip's line protocol (default) or a Suruga "
                        "Seiki DS102/DS112's dialect (the --ds102-* options); arm-sim: no controller, the "
                        "scenario's [ROLE.arm] on simulated joints (docs/arms.md)")
    p.add_argument("--baud", type=int, default=None,
                   help="serial baud rate of --stage-url (default: 115200 for the line protocol, 9600 for a DS102)")
    p.add_argument("--stage-timeout", type=float, default=1.0,
                   help="seconds to wait for each reply of the stage controller (default: %(default)s)")
    add_ds102_arguments(p)


def check_stage_options(args) -> None:
    """The stage's options (:func:`add_stage_arguments`): one-line ConfigError for a bad one."""
    from comanip.hardware import options
    options.integer("--baud", args.baud, 1)
    options.number("--stage-timeout", args.stage_timeout, 0, 3600, low_open=True, unit="s")
    if args.stage_protocol == "ds102":
        from comanip.hardware.ds102 import settings_from_args
        settings_from_args(args)
    if args.stage_url is not None and not args.stage_url.strip():
        from comanip.config import ConfigError
        raise ConfigError("--stage-url: a pyserial URL (/dev/ttyUSB0, socket://HOST:PORT), got ''")
    if args.stage_protocol == ARM_SIM and args.stage_url is not None:
        from comanip.config import ConfigError
        raise ConfigError(f"--stage-url: not used with --stage-protocol {ARM_SIM} (the arm's joints are simulated)")


def arm_spec(args, scenario: Scenario):
    """The scenario's arm of ``args.role`` (an :class:`~comanip.scenarios.ArmSpec`) for
    ``--stage-protocol arm-sim``; a one-line ConfigError when its table is not set."""
    spec = getattr(scenario, args.role).arm
    if spec is None:
        from comanip.config import ConfigError
        raise ConfigError(f"--stage-protocol {ARM_SIM}: scenario {scenario.name!r} has no [{args.role}.arm] table")
    return spec


def make_arm_stage(args, scenario: Scenario):
    """``--stage-protocol arm-sim``: this role's arm of the scenario as an
    :class:`~comanip.hardware.arm_stage.ArmStage` on :class:`~comanip.hardware.arm_stage.SimulatedJoints`,
    its tool where the episode starts it (:func:`comanip.engine.initial_positions`, um), its
    positions from the stage's origin (the follower's ``frame_offset_um``), its encoders' noise
    from the role's child of ``SeedSequence(scenario.seed)``."""
    from comanip.engine import initial_positions
    from comanip.hardware.arm_stage import ArmStage
    spec = arm_spec(args, scenario)
    i = ROLES.index(args.role)
    origin = (0.0, 0.0, 0.0) if args.role == "leader" else scenario.follower.frame_offset_um
    rng = np.random.default_rng(np.random.SeedSequence(scenario.seed).spawn(2)[i])
    return ArmStage(spec, start_um=initial_positions(scenario)[i], origin_um=origin, rng=rng)


def make_stage(args, url: str, scenario: Scenario):
    """This arm's stage driver as the options say: a :class:`LineStageDriver`, or with
    ``--stage-protocol ds102`` a :class:`~comanip.hardware.ds102.DS102Stage` whose travel is
    the scenario's ``stage.travel_um`` (+- per axis, um), or with ``arm-sim`` the scenario's
    arm (:func:`make_arm_stage`; ``url`` unused). Connecting errors raise StageError."""
    if args.stage_protocol == ARM_SIM:
        return make_arm_stage(args, scenario)
    if args.stage_protocol == "ds102":
        from comanip.hardware.ds102 import DS102Stage, settings_from_args
        t = float(scenario.stage.travel_um)
        return DS102Stage(url, [[-t, t]] * 3, settings_from_args(args), timeout_s=args.stage_timeout,
                          baudrate=args.baud or 9600)
    return LineStageDriver(url, timeout_s=args.stage_timeout, baudrate=args.baud or 115200)


def add_arguments(p) -> None:
    from comanip.commands._common import add_method_argument, add_scenario_arguments
    p.add_argument("role", choices=ROLES, help="which arm this program drives")
    add_scenario_arguments(p)
    p.add_argument("--host", default="127.0.0.1", help="host of this arm's sensor and stage (default: %(default)s)")
    p.add_argument("--sensor-port", type=int, default=None, help="this arm's Net F/T (RDT, UDP) port")
    p.add_argument("--stage-port", type=int, default=None, help="this arm's stage (TCP) port")
    p.add_argument("--ports-file", default=None,
                   help="read this arm's ports from the file `comanip bench --ports-file` wrote")
    p.add_argument("--ports-wait", type=float, default=0.0, metavar="SECONDS",
                   help="wait up to this long for --ports-file to appear (a bench started beside this agent), "
                        "loading the engine meanwhile (default: %(default)s, the file must be there)")
    add_stage_arguments(p)
    add_sensor_arguments(p)
    p.add_argument("--average", action="store_true",
                   help="plan from the mean of the records that arrived since the last move, not the "
                        "newest (the noise falls by the square root of their number)")
    p.add_argument("--rate", type=float, default=100.0, help="planning rate in Hz (default: %(default)s)")
    p.add_argument("--max-steps", type=int, default=10_000, help="stop after this many cycles (default: %(default)s)")
    p.add_argument("--done-cycles", type=int, default=1,
                   help="exit once the planner has been done this many cycles in a row (default: %(default)s)")
    p.add_argument("--sensor-timeout", type=float, default=SENSOR_TIMEOUT_S,
                   help="seconds without a record before stopping (default: %(default)s)")
    p.add_argument("--move-timeout", type=float, default=MOVE_TIMEOUT_S,
                   help="seconds a move may take (MOVW's reply, or MOVA and the wait) before stopping "
                        "(default: %(default)s)")
    p.add_argument("--startup-timeout", type=float, default=5.0, help="seconds to wait for the first record")
    add_method_argument(p, "planner method",
                        "; on a sensor with 1/128 N counts (an ATI Nano-43) use robust (docs/robust.md)")
    p.add_argument("--realtime", action="store_true",
                   help="ask for SCHED_FIFO scheduling (best effort; needs the privilege)")
    p.add_argument("--no-guard", action="store_true", help="run without the safety guard (own checks only)")
    p.add_argument("--tare-watch", action=argparse.BooleanOptionalAction, default=True,
                   help="the guard suspects a tare when the reading falls to near zero (a stray BIAS to the "
                        "Net F/T box) and probes for a slack wire before it trusts the reading (docs/robust.md; "
                        "default: on)")
    p.add_argument("--held-cycles", type=int, default=HELD_CYCLES,
                   help="stop once the guard has held the arm at the force limit this many cycles in a row "
                        "(the other end of the wire is not yielding), or a suspected tare its slack probe cannot "
                        "settle for as many (0: never; default: %(default)s)")
    p.add_argument("--start-at", type=float, default=None,
                   help="wall-clock time (time.time(), s) of tick 0: arms on synchronised clocks then tick together")
    p.add_argument("--wait-start", action="store_true",
                   help="once connected and streaming, print a ready line and read the start time "
                        "(a number, time.time() s) from a line on stdin: the operator's common 'go'")
    p.add_argument("--move-phase", type=float, default=0.3,
                   help="command the move this fraction of a period after the tick's read (default: %(default)s)")
    p.add_argument("--catch-up", type=float, default=0.5,
                   help="a cycle that overran its tick by less than this fraction of a period starts at once "
                        "(beyond --move-phase its read comes after the other arm's move); later than that it "
                        "waits for the next tick (the missed ticks are counted) (default: %(default)s)")
    p.add_argument("--log", default=None, help="step log (JSON Lines, appended)")
    p.add_argument("--timing-file", default=None, help="also write the timing JSON to this file")
    p.add_argument("--mcap", default=None, metavar="FILE",
                   help="also record the run as MCAP as it goes (replaced; the extra 'mcap'): ROS 2 pose and "
                        "wrench, the log's values on JSON channels (docs/hardware.md)")


#: How far (s) from now a ``--start-at`` (or a start time read by ``--wait-start``) may lie.
MAX_START_OFFSET_S = 3600.0


def check_sensor_options(args) -> None:
    """The sensor's options (:func:`add_sensor_arguments`): one-line ConfigError for a bad one."""
    from comanip.hardware import options
    if getattr(args, "sensor_backend", "netft") == "pynetft":
        from comanip.config import ConfigError
        from comanip.hardware.pynetft_sensor import require
        try:
            require()
        except ImportError as e:
            raise ConfigError(f"--sensor-backend pynetft: {e}") from None
    options.number("--counts-per-force", args.counts_per_force, 0, low_open=True)
    try:
        force_unit_scale_mN(args.force_unit)
    except ValueError as e:
        from comanip.config import ConfigError
        raise ConfigError(f"--force-unit: {e}") from None
    if args.sensor_rotation is not None:
        for axis, angle in zip("XYZ", args.sensor_rotation):
            options.number(f"--sensor-rotation R{axis}", angle, -360, 360, unit="deg")
    check_sensor_timeout(args.sensor_timeout)


def check_sensor_timeout(seconds) -> None:
    """``--sensor-timeout`` (s): above 0, at most an hour; None (not given) passes. The agent's,
    calibrate's and the one ``comanip demo`` passes on to its agents."""
    from comanip.hardware import options
    if seconds is not None:
        options.number("--sensor-timeout", seconds, 0, 3600, low_open=True, unit="s")


#: The most cycles an agent's counts take (``--max-steps``, ``--done-cycles``, ``--held-cycles``):
#: about four months at 100 Hz.
CYCLES_MAX = 1_000_000_000


def check_cycle_options(args) -> None:
    """The options of the agent's cycle that ``comanip demo`` passes on to both agents (rate in
    Hz, cycle counts, the move phase and catch-up window as fractions of the period): one-line
    ConfigError for a bad one. A ``max_steps`` of None (not given) passes."""
    from comanip.hardware import options
    options.number("--rate", args.rate, 0, 10_000, low_open=True, unit="Hz")
    options.integer("--max-steps", args.max_steps, 1, CYCLES_MAX)
    options.integer("--done-cycles", args.done_cycles, 1, CYCLES_MAX)
    options.number("--move-phase", args.move_phase, 0, 1, high_open=True, unit="(a fraction of the period)")
    options.number("--catch-up", args.catch_up, 0, 1, high_open=True, unit="(a fraction of the period)")


def check_start(flag: str, start_at) -> float:
    """A start time (``time.time()`` s) within :data:`MAX_START_OFFSET_S` of now."""
    from comanip.config import ConfigError
    try:
        t = float(start_at)
    except (TypeError, ValueError):
        t = math.nan
    now = time.time()
    if not (math.isfinite(t) and abs(t - now) <= MAX_START_OFFSET_S):
        raise ConfigError(f"{flag}: expected a wall-clock time (time.time(), s) within {MAX_START_OFFSET_S:g} s "
                          f"of now ({now:.1f}), got {start_at!r}")
    return t


def check_arguments(args) -> None:
    """Every option of ``comanip agent``: one-line ConfigError for a bad one, before anything
    connects or moves."""
    from comanip.hardware import options
    check_sensor_options(args)
    options.connect_host("--host", args.host)
    options.port("--sensor-port", args.sensor_port)
    options.port("--stage-port", args.stage_port)
    check_stage_options(args)
    check_cycle_options(args)
    options.integer("--held-cycles", args.held_cycles, 0, CYCLES_MAX)
    options.number("--startup-timeout", args.startup_timeout, 0, 3600, low_open=True, unit="s")
    options.number("--ports-wait", args.ports_wait, 0, 3600, unit="s")
    if args.ports_wait > 0 and not args.ports_file:
        from comanip.config import ConfigError
        raise ConfigError("--ports-wait: give --ports-file, the file to wait for")
    options.number("--move-timeout", args.move_timeout, 0, 3600, low_open=True, unit="s")
    if args.start_at is not None:
        check_start("--start-at", args.start_at)
    options.output_file("--timing-file", args.timing_file)
    options.append_file("--log", args.log)
    if getattr(args, "mcap", None) is not None:
        from comanip.recording import require
        options.output_file("--mcap", args.mcap)
        require()


def _endpoints(args) -> tuple[str, int, str]:
    from comanip.config import ConfigError
    host, sensor_port, stage_port = args.host, args.sensor_port, args.stage_port
    if args.ports_file:
        try:
            ports = read_json(args.ports_file)
            info = ports[args.role]
            host = info["sensor"][0]
            sensor_port = sensor_port or int(info["sensor"][1])
            stage_port = stage_port or int(info["stage"][1])
            stage_host = info["stage"][0]
            served = ports.get("stage_protocol", "line")
        except OSError as e:
            raise ConfigError(f"--ports-file {args.ports_file}: {e.strerror or e}") from None
        except (ValueError, KeyError, IndexError, TypeError) as e:
            raise ConfigError(f"--ports-file {args.ports_file}: not a bench's ports file "
                              f"({e.__class__.__name__}: {e})") from None
        if served != args.stage_protocol and args.stage_url is None and args.stage_protocol != ARM_SIM:
            raise ConfigError(f"--stage-protocol: the bench of --ports-file {args.ports_file} serves its stages "
                              f"as {served!r}, not {args.stage_protocol!r}")
    else:
        stage_host = host
    if args.stage_protocol == ARM_SIM:
        if sensor_port is None:
            raise ConfigError("give --ports-file or --sensor-port")
        return host, int(sensor_port), ARM_SIM
    if sensor_port is None or (stage_port is None and args.stage_url is None):
        stage_given = stage_port is not None or args.stage_url is not None
        missing = ("--sensor-port" if stage_given else
                   "--stage-port (or --stage-url)" if sensor_port is not None else
                   "--sensor-port and --stage-port (or --stage-url)")
        raise ConfigError(f"give --ports-file, or {missing}: the agent needs both its sensor and its stage")
    url = args.stage_url or f"socket://{stage_host}:{stage_port}"
    return host, int(sensor_port), url


def sensor_to_stage(args) -> np.ndarray | None:
    """The 3 x 3 matrix of ``--sensor-rotation`` and ``--invert-force`` (None: neither given)."""
    rot, invert = getattr(args, "sensor_rotation", None), getattr(args, "invert_force", False)
    if rot is None and not invert:
        return None
    from scipy.spatial.transform import Rotation
    m = Rotation.from_euler("xyz", rot or (0.0, 0.0, 0.0), degrees=True).as_matrix()
    return -m if invert else m


#: The largest calibration file (bytes) read: a Net F/T box's page is a few KB.
CALIBRATION_MAX_BYTES = 1_000_000


def make_sensor(args, host: str, port: int) -> NetFTClient:
    """This arm's Net F/T client, scaled as the options say (``--calibration``, else
    ``--counts-per-force`` and ``--force-unit``). One-line ValueError on a bad calibration.
    With ``--sensor-backend pynetft`` a :class:`~comanip.hardware.pynetft_sensor.PyNetFTSensor`
    on the same scale (it reads as a NetFTClient does)."""
    from comanip.hardware.netft import fetch_calibration, read_calibration
    cal = getattr(args, "calibration", None)
    cpf = cpt = args.counts_per_force
    force_unit = args.force_unit
    if cal:
        path = Path(cal)
        if path.is_file():
            try:
                text = read_bounded(path, CALIBRATION_MAX_BYTES).decode("utf-8", errors="replace")
            except FileTooLarge as e:
                raise ValueError(f"{cal}: {e}, not a Net F/T calibration") from None
        elif path.exists() or cal.lower().endswith(".xml") or "/" in cal.split("://")[-1]:
            raise ValueError(f"{cal}: {'not a file' if path.exists() else 'no such file'} "
                             "(give the box's calibration page as a file, HOST[:PORT] or 'box')")
        else:
            text = fetch_calibration(host if cal == "box" else cal, timeout_s=2.0)
        cpf, cpt, force_unit, _ = read_calibration(text)
    if getattr(args, "sensor_backend", "netft") == "pynetft":
        from comanip.hardware.pynetft_sensor import PyNetFTSensor
        return PyNetFTSensor(host, port, counts_per_force=cpf, counts_per_torque=cpt,
                             force_unit_mN=force_unit_scale_mN(force_unit), timeout_s=args.sensor_timeout,
                             average=bool(getattr(args, "average", False)))
    return NetFTClient(host, port, counts_per_force=cpf, counts_per_torque=cpt,
                       force_unit_mN=force_unit_scale_mN(force_unit), timeout_s=args.sensor_timeout)


def set_realtime(priority: int = 10) -> str:
    """Best effort: run this process under SCHED_FIFO at ``priority``; returns what was done."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        return f"SCHED_FIFO {priority}"
    except (AttributeError, PermissionError, OSError) as e:
        return f"not realtime ({e.__class__.__name__})"


def run(args) -> int:
    from comanip.commands._common import scenario_from_args
    from comanip.lifeline import from_environment
    from_environment()       # started by `comanip demo`: SIGTERM (stop the stage, exit) once it is gone
    check_arguments(args)
    scenario = scenario_from_args(args)
    if args.stage_protocol == ARM_SIM:
        arm_spec(args, scenario)
    sched = set_realtime() if args.realtime else "normal"
    guard = (not args.no_guard) and {"tare_watch": args.tare_watch}     # the Agent's guard keywords
    if args.ports_wait > 0:
        # Beside a bench still starting: load the engine while it does, then read its ports.
        warm_up(make_planner(args.role, scenario, args.method, args.params),
                make_guard(args.role, scenario, args.held_cycles or None, **guard) if guard else None)
        wait_for_ports_file(args.ports_file, args.ports_wait)
    host, sensor_port, url = _endpoints(args)
    try:
        sensor = make_sensor(args, host, sensor_port)
    except (ValueError, OSError) as e:
        raise SystemExit(f"comanip agent {args.role}: sensor calibration: {e}") from None
    try:
        stage = make_stage(args, url, scenario)
    except ImportError as e:
        sensor.close()
        raise SystemExit(f"comanip agent {args.role}: {e}") from None
    except (StageError, OSError, ValueError) as e:      # serial.SerialException is an OSError
        sensor.close()
        print(f"comanip agent {args.role}: stage {url}: {e}", file=sys.stderr)
        return EXIT_STAGE
    with sensor, stage:
        agent = Agent(args.role, scenario, sensor, stage, rate_hz=args.rate, max_steps=args.max_steps,
                      done_cycles=args.done_cycles, sensor_timeout_s=args.sensor_timeout, log_path=args.log,
                      method=args.method, params=args.params,
                      guard=guard,
                      move_phase=args.move_phase, held_cycles=args.held_cycles or None,
                      catch_up=args.catch_up, sensor_to_stage=sensor_to_stage(args), average=args.average,
                      move_timeout_s=args.move_timeout, mcap_path=args.mcap)

        def on_signal(signum, _frame):
            agent.stop_requested = signum

        old = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
        try:
            agent.warm_up()
            sensor.start()
            try:
                sensor.read(args.startup_timeout)
            except SensorTimeout as e:
                print(f"comanip agent {args.role}: {e}", file=sys.stderr)
                agent._stop_stage()
                return EXIT_SENSOR
            start_at = args.start_at
            if args.wait_start:
                import select
                print(json.dumps({"event": "ready", "role": args.role}), flush=True)
                ready, _, _ = select.select([sys.stdin], [], [], args.startup_timeout * 12)
                line = sys.stdin.readline().strip() if ready else ""
                if not line:
                    print(f"comanip agent {args.role}: no start time on stdin", file=sys.stderr)
                    return EXIT_SENSOR
                start_at = check_start("the start time on stdin", line)
            start_mono = None
            if start_at is not None:
                start_mono = time.monotonic() + (start_at - time.time())
                while time.monotonic() < start_mono - 0.002 and agent.stop_requested is None:
                    time.sleep(min(0.01, max(start_mono - 0.002 - time.monotonic(), 0.0)))
            try:
                sensor.read(0)     # what was queued while waiting is stale
            except SensorTimeout:
                pass
            code = agent.run(start_mono)
        finally:
            for sig, handler in old.items():
                signal.signal(sig, handler)
    report = {"role": args.role, "reason": agent.reason, "code": code, "steps": agent.steps,
              "guard": agent.guard is not None, "scheduling": sched, **agent.timing}
    text = json.dumps(report)
    if args.timing_file:
        from comanip.files import write_text
        write_text(args.timing_file, text + "\n")
    try:
        print(text, flush=True)
    except BrokenPipeError:      # whoever read our stdout (the demo) is gone; the code still tells
        pass
    if code != EXIT_OK:
        print(f"comanip agent {args.role}: {agent.reason or 'error'}", file=sys.stderr)
    return code


if __name__ == "__main__":  # pragma: no cover
    from comanip.cli import main
    sys.exit(main(["agent", *sys.argv[1:]]))
