"""A bench run read back from its logs: each agent's step log and, on the simulated bench, its
true-state log (JSON Lines, as :mod:`comanip.hardware.agent` and :mod:`comanip.hardware.benchd`
write them; a torn last line is skipped).

:func:`load_run` gives a :class:`BenchRun` of plain arrays on one time axis (s since the
first agent's first cycle, from the logs' wall-clock stamps), which
:func:`comanip.figures.bench_run_figure` draws. Forces in mN, positions and steps in um, each
arm's in its own frame.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from comanip.hardware.benchd import read_log

__all__ = ["ArmLog", "BenchRun", "load_arm_log", "load_run"]


@dataclasses.dataclass(frozen=True)
class ArmLog:
    """One agent's cycles: ``t_wall`` (s, ``time.time()``), ``force_mN`` (n, 3) as read,
    ``position_um`` (n, 3) read back, ``step_um`` (n, 3) executed, ``planned_um`` (n, 3)
    before the guard, ``work_ms`` (n,), ``late`` (n,) bool, ``guard`` (n,) reason or "",
    ``mode`` (n,), ``done`` (n,) bool; ``start`` and ``end`` are the log's first and last
    lines (``end`` is None after a crash)."""

    role: str
    t_wall: np.ndarray
    force_mN: np.ndarray
    position_um: np.ndarray
    step_um: np.ndarray
    planned_um: np.ndarray
    work_ms: np.ndarray
    late: np.ndarray
    guard: np.ndarray
    mode: np.ndarray
    done: np.ndarray
    start: dict | None
    end: dict | None

    @property
    def cycles(self) -> int:
        return len(self.t_wall)


@dataclasses.dataclass(frozen=True)
class BenchRun:
    """Both arms' logs (either may be None) and the simulated bench's true state (``bench_t_wall``
    (m,) s, ``bench_force_norm_mN`` (m,) at that row, ``bench_peak_mN`` (m,) the largest
    since the previous row), or None on a real bench. ``t0_wall`` is the origin of ``t``."""

    leader: ArmLog | None
    follower: ArmLog | None
    bench_t_wall: np.ndarray | None
    bench_force_norm_mN: np.ndarray | None
    bench_peak_mN: np.ndarray | None
    scenario: str | None
    t0_wall: float

    def t(self, t_wall: np.ndarray) -> np.ndarray:
        """Seconds since the run's origin."""
        return np.asarray(t_wall, float) - self.t0_wall


def _vectors(rows, key) -> np.ndarray:
    out = np.full((len(rows), 3), np.nan)
    for i, r in enumerate(rows):
        v = r.get(key)
        if isinstance(v, list) and len(v) == 3:
            out[i] = [np.nan if x is None else float(x) for x in v]
    return out


def load_arm_log(path: str | Path) -> ArmLog:
    """One agent's log. ValueError (one line) when the file holds no agent log."""
    rows = read_log(path)
    starts = [r for r in rows if r.get("event") == "start" and "role" in r]
    if not starts:
        raise ValueError(f"{path}: not an agent log (no start line with a role)")
    steps = [r for r in rows if r.get("event") == "step"]
    ends = [r for r in rows if r.get("event") == "end"]
    return ArmLog(
        role=str(starts[0]["role"]),
        t_wall=np.array([float(r["t_wall"]) for r in steps]),
        force_mN=_vectors(steps, "force"),
        position_um=_vectors(steps, "position"),
        step_um=_vectors(steps, "step"),
        planned_um=_vectors(steps, "planned"),
        work_ms=np.array([float(r.get("work_ms", np.nan)) for r in steps]),
        late=np.array([bool(r.get("late", False)) for r in steps], dtype=bool),
        guard=np.array([str(r.get("guard") or "") for r in steps], dtype=object),
        mode=np.array([str(r.get("mode") or "") for r in steps], dtype=object),
        done=np.array([bool(r.get("done", False)) for r in steps], dtype=bool),
        start=starts[0], end=ends[-1] if ends else None)


def load_run(directory: str | Path | None = None, *, leader: str | Path | None = None,
             follower: str | Path | None = None, bench: str | Path | None = None) -> BenchRun:
    """A run from ``directory`` (``leader.jsonl``, ``follower.jsonl``, ``bench.jsonl`` as
    ``comanip demo --out`` writes them; each optional) or from the paths given. ValueError
    when no agent log is found."""
    d = Path(directory) if directory is not None else None

    def pick(given, name):
        if given is not None:
            return Path(given)
        if d is not None and (d / name).exists():
            return d / name
        return None

    paths = {"leader": pick(leader, "leader.jsonl"), "follower": pick(follower, "follower.jsonl"),
             "bench": pick(bench, "bench.jsonl")}
    arms = {role: load_arm_log(paths[role]) if paths[role] is not None else None for role in ("leader", "follower")}
    if arms["leader"] is None and arms["follower"] is None:
        where = d if d is not None else "the paths given"
        raise ValueError(f"no agent log (leader.jsonl or follower.jsonl) in {where}")
    bt = bf = bp = None
    scenario = next((a.start.get("scenario") for a in arms.values() if a is not None and a.start), None)
    if paths["bench"] is not None:
        rows = read_log(paths["bench"])
        start = next((r for r in rows if r.get("event") == "start"), None)
        states = [r for r in rows if r.get("event") in ("state", "stop") and "t" in r]
        if start is not None and "wall" in start and states:
            wall0 = float(start["wall"]) - float(start.get("t", 0.0))
            bt = np.array([wall0 + float(r["t"]) for r in states])
            bf = np.array([float(r.get("force_norm", np.nan)) for r in states])
            bp = np.array([float(r.get("peak_mN", r.get("force_norm", np.nan))) for r in states])
            scenario = scenario or start.get("scenario")
    firsts = [a.t_wall[0] for a in arms.values() if a is not None and a.cycles]
    t0 = min(firsts) if firsts else (float(bt[0]) if bt is not None else 0.0)
    return BenchRun(leader=arms["leader"], follower=arms["follower"], bench_t_wall=bt, bench_force_norm_mN=bf,
                    bench_peak_mN=bp, scenario=scenario, t0_wall=float(t0))
