"""Measure the wire as the bench sees it: stiffness K, natural length l0 and the sensor's bias.

One arm moves, the other stays still. The arm is anything with three methods
(:class:`Arm`): ``read_force()`` (one reading, mN, shape (3,): the wire's pull on this
arm's gripper in its stage's axes), ``read_position()`` (um, (3,), its own frame) and
``move_by(delta_um)``. :class:`SimulatedArm` is one arm of the simulated bench (the
engine's builders: start, wire, sensor records and generators, stage);
:class:`SensorStageArm` is an agent's own Net F/T client and :class:`~comanip.hardware.stage.Stage`.
Every move goes through a :class:`~comanip.planners.guard.SafetyGuard`, and the arm ends
where it started.

The wire law (:mod:`comanip.wire`): ``F = K (|d| - l0) d / |d|`` when ``|d| > l0``, else 0,
with ``d`` the vector from this arm's gripper to the other's. The procedure
(:func:`calibrate`), in this order:

1. *Tare.* Step towards the other arm, along the force read at the start, until the reading
   stops changing with position: the wire is slack. The readings against the displacement
   are fitted by a hinge, ``F(s) = b + g max(k - s, 0)`` (bias ``b``, knee ``k``, slope ``g``,
   least squares; :func:`fit_hinge`): ``b``, the mean reading of the slack stretch, is the
   sensor's bias, and ``|g|`` a first stiffness that sizes the later steps. Then back to
   the start. From here on every reading is corrected by ``b``.
2. *Along the wire.* Step along the force, both directions about a centre, several
   amplitudes, repeated: from ``low_fraction`` to ``force_fraction`` of ``max_force`` in
   tension.
3. *Across the wire.* At a tension of ``across_fraction`` of the highest, step sideways in
   two directions across the wire, out to ``turn_rad`` of the wire's length, on the sphere
   about the other end that the points measured so far predict (so that the tension stays
   about the same): the force turns by about the sideways step over the wire's length.
4. *Fits.* The force directions of every point along and across the wire give the wire
   vector ``d0`` at the start (:func:`fit_wire_vector`: nonlinear least squares on the
   force's component across the modelled direction). The tension ``|F - b|`` of the points
   along the wire against the change of the wire's length ``|d0 - dx| - |d0|`` (the
   displacement along the wire) gives ``K`` and the tension at the start ``T0``
   (:func:`fit_stiffness`, linear least squares). Then ``l0 = |d0| - T0 / K``.

Each value's uncertainty comes from its fit's covariance, scaled by the fit's residuals.
The number of readings averaged a point is chosen from the noise measured at the start so
that K and the wire's length come out to ``precision`` (relative, one standard deviation)
and the bias to ``tare_std_mN`` (see docs/calibrate.md for the expressions). The scenario's
stiffness and natural length (as the arms are told them: ``[belief]``, else ``[wire]``) only
size the first steps and the sideways sweep; no estimate depends on them.

Units: um, mN, mN/um, rad.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

__all__ = ["Arm", "CalibrationPlan", "Calibration", "CalibrationError", "SimulatedArm", "SensorStageArm",
           "calibrate", "calibrate_scenario", "fit_hinge", "fit_stiffness", "fit_wire_vector", "calibration_figure",
           "JSON_KEYS"]

#: The keys of :meth:`Calibration.to_dict` (``comanip calibrate --json``), with their units.
JSON_KEYS = {
    "stiffness": "mN/um, K",
    "stiffness_std": "mN/um, its standard deviation",
    "natural_length": "um, l0",
    "natural_length_std": "um",
    "wire_length": "um, |d| at the start",
    "wire_length_std": "um",
    "bias_mN": "mN, (3,): the sensor's reading with the wire slack",
    "bias_std_mN": "mN, (3,)",
    "start_tension_mN": "mN, |F - bias| at the start (the stiffness fit's intercept)",
    "noise_mN": "mN per axis, one reading's standard deviation (pooled over every point)",
    "readings_per_point": "readings averaged at each point along and across the wire",
    "stiffness_residual_rms_mN": "mN, the stiffness fit's residuals",
    "direction_residual_rms_mN": "mN per axis, the force across the fitted wire direction",
    "tare_residual_rms_mN": "mN per axis, the hinge fit's residuals",
    "points": "{'tare', 'along', 'across'}: points of each kind",
    "readings": "readings taken in all",
    "moves": "moves commanded (each through the guard)",
    "guard_scaled": "moves the guard cut short",
    "peak_force_mN": "mN, the largest |reading - bias| of the calibration",
    "max_force_mN": "mN, the scenario's limit",
    "end_error_um": "um, |end - start| of the arm's stage",
}


class CalibrationError(RuntimeError):
    """The wire cannot be measured from here (slack at the start, never slack, a sensor whose
    axes are not the stage's, a guard that stopped): one line saying which."""


@runtime_checkable
class Arm(Protocol):
    """One arm as the calibration drives it (the other arm stays still)."""

    def read_force(self) -> np.ndarray:
        """One reading (mN, (3,)): the wire's pull on this gripper, in the stage's axes (NaN: none)."""
        ...

    def read_position(self) -> np.ndarray:
        """The stage's position (um, (3,), its own frame)."""
        ...

    def move_by(self, delta_um) -> None:
        """Move by ``delta_um`` (um, (3,)) and return once the move is over."""
        ...


# --------------------------------------------------------------------------- the plan

@dataclass(frozen=True)
class CalibrationPlan:
    """How the wire is stepped and how many readings a point takes.

    ``readings``: readings averaged a point along and across the wire (0: chosen from the
    noise read at the start, for ``precision``); ``probe_readings``: readings at the start
    (the noise estimate); ``tare_readings``: readings a point of the tare (0: chosen for
    ``tare_std_mN``); ``min_readings``/``max_readings`` bound the chosen counts.
    ``force_fraction``: the highest tension, a fraction of ``max_force``; ``low_fraction``:
    the lowest, a fraction of the highest; ``amplitudes``: amplitudes each way about the
    centre; ``repeats``: passes over the points along and across. ``across_fraction``: the
    tension across the wire, a fraction of the highest; ``turn_rad`` (rad): how far the
    sideways sweep turns the wire; ``across_points``: points each side. ``tare_points``:
    flat steps in a row that make the wire slack; ``max_tare_steps``: the most steps towards
    the other arm. ``precision``: the relative standard deviation aimed at for K and the
    wire's length; ``tare_std_mN`` (mN per axis) for the bias.
    """

    readings: int = 0
    probe_readings: int = 30
    tare_readings: int = 0
    min_readings: int = 5
    max_readings: int = 2000
    force_fraction: float = 0.5
    low_fraction: float = 0.2
    amplitudes: int = 4
    repeats: int = 2
    across_fraction: float = 0.8
    turn_rad: float = 0.1
    across_points: int = 4
    tare_points: int = 5
    max_tare_steps: int = 60
    precision: float = 0.002
    tare_std_mN: float = 0.1

    def __post_init__(self):
        from comanip.config import ConfigError
        ints = {"readings": (0, 100_000), "probe_readings": (2, 100_000), "tare_readings": (0, 100_000),
                "min_readings": (2, 100_000), "max_readings": (2, 100_000), "amplitudes": (1, 100),
                "repeats": (1, 100), "across_points": (1, 100), "tare_points": (2, 100),
                "max_tare_steps": (3, 10_000)}
        for name, (lo, hi) in ints.items():
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not lo <= v <= hi:
                raise ConfigError(f"calibration {name}: expected a whole number in [{lo}, {hi}], got {v!r}")
        if self.min_readings > self.max_readings:
            raise ConfigError(f"calibration min_readings ({self.min_readings}) is above max_readings "
                              f"({self.max_readings})")
        floats = {"force_fraction": (0.0, 0.9), "low_fraction": (0.0, 0.9), "across_fraction": (0.0, 1.0),
                  "turn_rad": (0.0, 0.5), "precision": (0.0, 0.5), "tare_std_mN": (0.0, 1e6)}
        for name, (lo, hi) in floats.items():
            v = getattr(self, name)
            ok = not isinstance(v, bool) and isinstance(v, (int, float, np.floating, np.integer)) \
                and math.isfinite(float(v)) and lo < float(v) <= hi
            if not ok:
                raise ConfigError(f"calibration {name}: expected a number in ({lo:g}, {hi:g}], got {v!r}")


# --------------------------------------------------------------------------- the fits

def fit_hinge(s_um, forces_mN, weights=None):
    """The tare's fit: ``F(s) = b + g max(k - s, 0)`` by least squares.

    ``s_um`` (N,): displacement towards the other arm (um); ``forces_mN`` (N, 3): the mean
    reading at each (mN); ``weights`` (N,): readings per point (default 1). The knee ``k``
    (um) is searched on a fine grid over the span of ``s`` and refined; for each knee the
    bias ``b`` (mN, (3,)) and slope ``g`` (mN/um, (3,)) are linear. Returns a dict: ``bias``,
    ``bias_cov`` (3, 3; per axis from the residual variance), ``slope``, ``knee``,
    ``residuals`` (N, 3), ``taut`` (N,) bool (``s < k``). Needs two points beyond the knee.
    """
    s = np.asarray(s_um, float)
    F = np.asarray(forces_mN, float)
    w = np.ones(len(s)) if weights is None else np.asarray(weights, float)
    if s.ndim != 1 or F.shape != (len(s), 3) or len(s) < 3:
        raise ValueError("fit_hinge: expected N >= 3 displacements and N x 3 forces")

    def solve(k):
        h = np.maximum(k - s, 0.0)
        X = np.column_stack([np.ones_like(s), h])
        sw = np.sqrt(w)[:, None]
        A = X * sw
        if np.linalg.matrix_rank(A) < 2:
            return None
        beta, *_ = np.linalg.lstsq(A, F * sw, rcond=None)
        r = F - X @ beta
        return float(np.sum(w[:, None] * r * r)), beta, X, r

    order = np.sort(s)
    lo, hi = order[0], order[-2]          # at least two points beyond the knee
    grid = np.linspace(lo, hi, 801)
    best = None
    for k in grid:
        out = solve(k)
        if out is not None and (best is None or out[0] < best[0]):
            best = (out[0], k)
    if best is None:
        raise ValueError("fit_hinge: the displacements do not span a knee")
    step = (hi - lo) / 800 if hi > lo else 0.0
    a, b = max(best[1] - step, lo), min(best[1] + step, hi)
    g = (math.sqrt(5) - 1) / 2
    for _ in range(60):                   # golden-section refinement of the knee
        c, d = b - g * (b - a), a + g * (b - a)
        fc, fd = solve(c), solve(d)
        if fc is None or fd is None:
            break
        if fc[0] < fd[0]:
            b = d
        else:
            a = c
    k = 0.5 * (a + b)
    out = solve(k) or solve(best[1])
    ssr, beta, X, r = out
    n = len(s)
    dof = max(n - 3, 1)
    var = np.sum(w[:, None] * r * r, axis=0) / dof          # per axis
    xtwx_inv = np.linalg.pinv((X * w[:, None]).T @ X)
    return {"bias": beta[0].copy(), "bias_cov": np.diag(var * xtwx_inv[0, 0]), "slope": beta[1].copy(),
            "knee": float(k), "residuals": r, "taut": s < k}


def fit_stiffness(length_change_um, tension_mN, weights=None):
    """The wire law along the wire (:mod:`comanip.wire`), ``|F| = T0 + K e``, by linear least squares.

    ``length_change_um`` (N,): the change of the wire's length from the start, ``e`` (um);
    ``tension_mN`` (N,): ``|F - bias|`` (mN); ``weights`` (N,): readings per point. Returns
    ``(stiffness mN/um, start tension T0 mN, cov (2, 2) of (K, T0), residuals (N,) mN)``;
    the covariance is scaled by the weighted residual variance (N - 2 degrees of freedom).
    """
    e = np.asarray(length_change_um, float)
    y = np.asarray(tension_mN, float)
    w = np.ones(len(e)) if weights is None else np.asarray(weights, float)
    if e.shape != y.shape or e.ndim != 1 or len(e) < 3:
        raise ValueError("fit_stiffness: expected N >= 3 length changes and tensions")
    X = np.column_stack([e, np.ones_like(e)])
    xtwx = (X * w[:, None]).T @ X
    if np.linalg.cond(xtwx) > 1e12:
        raise CalibrationError("the steps along the wire did not change its length (a stage whose resolution "
                               "is coarser than the steps?)")
    beta = np.linalg.solve(xtwx, (X * w[:, None]).T @ y)
    r = y - X @ beta
    s2 = float(np.sum(w * r * r) / max(len(e) - 2, 1))
    cov = s2 * np.linalg.inv(xtwx)
    return float(beta[0]), float(beta[1]), cov, r


def _directions_residuals(d, dx, F):
    """Residuals (N, 3) and Jacobian (N, 3, 3) of the force across the modelled direction."""
    v = d[None, :] - dx
    L = np.linalg.norm(v, axis=1)
    u = v / L[:, None]
    fu = np.sum(F * u, axis=1)
    r = F - fu[:, None] * u
    eye = np.eye(3)
    proj = eye[None] - u[:, :, None] * u[:, None, :]                     # I - u u^T
    dr_du = -(u[:, :, None] * F[:, None, :] + fu[:, None, None] * eye[None])  # -(u F^T + (F.u) I)
    J = np.einsum("nij,njk->nik", dr_du, proj) / L[:, None, None]
    return r, J


def fit_wire_vector(displacements_um, forces_mN, start_um, weights=None, iterations: int = 100):
    """The wire vector at the start, ``d0`` (um), from the directions of the forces.

    Model: the force at displacement ``dx_i`` (um, this arm's stage from the start) points
    along ``d0 - dx_i`` (the other arm stays still). Minimises the force's component across
    that direction, ``r_i = F_i - (F_i . u_i) u_i`` (mN), by damped Gauss-Newton from
    ``start_um``. ``displacements_um`` (N, 3), ``forces_mN`` (N, 3) (bias removed),
    ``weights`` (N,) readings per point. Returns ``(d0 (3,), cov (3, 3), residuals (N, 3))``;
    the covariance is scaled by the weighted residual variance (2N - 3 degrees of freedom:
    each residual lies in the plane across the wire).
    """
    dx = np.asarray(displacements_um, float)
    F = np.asarray(forces_mN, float)
    w = np.ones(len(dx)) if weights is None else np.asarray(weights, float)
    d = np.asarray(start_um, float).copy()
    if dx.shape != F.shape or dx.ndim != 2 or dx.shape[1] != 3 or len(dx) < 2:
        raise ValueError("fit_wire_vector: expected N >= 2 displacements and forces, N x 3 each")
    sw = np.sqrt(w)

    def cost(dd):
        r, _ = _directions_residuals(dd, dx, F)
        return float(np.sum(w[:, None] * r * r))

    lam = 1e-3
    c = cost(d)
    for _ in range(iterations):
        r, J = _directions_residuals(d, dx, F)
        A = (J * sw[:, None, None]).reshape(-1, 3)
        b = (r * sw[:, None]).reshape(-1)
        H = A.T @ A
        g = A.T @ b
        improved = False
        for _ in range(30):
            try:
                step = -np.linalg.solve(H + lam * np.diag(np.diag(H) + 1e-30), g)
            except np.linalg.LinAlgError:
                lam *= 10
                continue
            trial = d + step
            ct = cost(trial)
            if ct <= c:
                d, c, improved = trial, ct, True
                lam = max(lam / 10, 1e-12)
                break
            lam *= 10
        if not improved or np.linalg.norm(step) < 1e-12 * max(np.linalg.norm(d), 1.0):
            break
    r, J = _directions_residuals(d, dx, F)
    A = (J * sw[:, None, None]).reshape(-1, 3)
    dof = max(2 * len(dx) - 3, 1)
    s2 = float(np.sum(w[:, None] * r * r) / dof)
    cov = s2 * np.linalg.pinv(A.T @ A)
    return d, cov, r


# --------------------------------------------------------------------------- the result

@dataclass
class Calibration:
    """What :func:`calibrate` measured (um, mN, mN/um), with the points it fitted.

    ``points`` holds one dict a point: ``kind`` (start, tare, along, across, end),
    ``position`` (um, own frame), ``force`` (mN, the mean raw reading), ``std`` (mN per
    axis, the readings' spread), ``n`` (readings). ``details`` holds the fits' inputs and
    residuals for the figure.
    """

    stiffness: float
    stiffness_std: float
    natural_length: float
    natural_length_std: float
    wire_length: float
    wire_length_std: float
    bias_mN: np.ndarray
    bias_std_mN: np.ndarray
    start_tension_mN: float
    noise_mN: float
    readings_per_point: int
    stiffness_residual_rms_mN: float
    direction_residual_rms_mN: float
    tare_residual_rms_mN: float
    readings: int
    moves: int
    guard_scaled: int
    peak_force_mN: float
    max_force_mN: float
    start_um: np.ndarray
    end_um: np.ndarray
    points: list = field(default_factory=list)
    details: dict = field(default_factory=dict)
    source: dict = field(default_factory=dict)

    @property
    def end_error_um(self) -> float:
        """``|end - start|`` (um) of the arm's stage."""
        return float(np.linalg.norm(self.end_um - self.start_um))

    def counts(self) -> dict:
        """Points of each kind: ``{"tare": .., "along": .., "across": ..}``."""
        out = {"tare": 0, "along": 0, "across": 0}
        for p in self.points:
            kind = "along" if p["kind"] in ("start", "end") else p["kind"]
            out[kind] = out.get(kind, 0) + 1
        return out

    def to_dict(self) -> dict:
        """One JSON-ready object (the keys of :data:`JSON_KEYS`, then ``source``'s)."""
        def r(x, nd=6):
            return round(float(x), nd)
        out = {
            "stiffness": r(self.stiffness), "stiffness_std": r(self.stiffness_std, 8),
            "natural_length": r(self.natural_length, 4), "natural_length_std": r(self.natural_length_std, 4),
            "wire_length": r(self.wire_length, 4), "wire_length_std": r(self.wire_length_std, 4),
            "bias_mN": [r(v, 5) for v in self.bias_mN], "bias_std_mN": [r(v, 6) for v in self.bias_std_mN],
            "start_tension_mN": r(self.start_tension_mN, 4), "noise_mN": r(self.noise_mN, 6),
            "readings_per_point": int(self.readings_per_point),
            "stiffness_residual_rms_mN": r(self.stiffness_residual_rms_mN),
            "direction_residual_rms_mN": r(self.direction_residual_rms_mN),
            "tare_residual_rms_mN": r(self.tare_residual_rms_mN),
            "points": self.counts(), "readings": int(self.readings), "moves": int(self.moves),
            "guard_scaled": int(self.guard_scaled), "peak_force_mN": r(self.peak_force_mN, 4),
            "max_force_mN": r(self.max_force_mN, 4), "end_error_um": r(self.end_error_um, 6),
        }
        out.update(self.source)
        return out

    def fragment(self) -> str:
        """A scenario fragment (TOML): ``[wire]`` stiffness and natural length, ``[sensor]``
        bias; ``--set-file`` lays it over any scenario (``comanip run``, ``agent``, ``demo``)."""
        src = ", ".join(f"{k} {v}" for k, v in self.source.items() if k in ("scenario", "role", "bench", "seed"))
        bias = ", ".join(_toml_float(v) for v in self.bias_mN)
        bstd = ", ".join(f"{v:.3g}" for v in self.bias_std_mN)
        return (f"# comanip calibrate ({src}). Lay it over a scenario with --set-file THIS_FILE.\n"
                f"[wire]\n"
                f"stiffness = {_toml_float(self.stiffness)}          # mN/um, +- {self.stiffness_std:.3g}\n"
                f"natural_length = {_toml_float(self.natural_length)}     # um, +- {self.natural_length_std:.3g}"
                f" (the wire {self.wire_length:.2f} um long at the start)\n"
                f"\n[sensor]\n"
                f"bias_mN = [{bias}]     # mN, +- [{bstd}]; the reading with the wire slack\n")

    def summary(self) -> str:
        """The values with their uncertainties and the fits' residuals, as printed by the command."""
        c = self.counts()
        b = ", ".join(f"{v:.3f}" for v in self.bias_mN)
        bs = ", ".join(f"{v:.3f}" for v in self.bias_std_mN)
        lines = [
            f"  stiffness        {self.stiffness:.4f} +- {self.stiffness_std:.4f} mN/um"
            f"   ({c['along']} points along the wire; residual rms {self.stiffness_residual_rms_mN:.3f} mN)",
            f"  natural length   {self.natural_length:.2f} +- {self.natural_length_std:.2f} um"
            f"   (wire {self.wire_length:.2f} +- {self.wire_length_std:.2f} um at the start; {c['across']} points "
            f"across it; residual rms {self.direction_residual_rms_mN:.3f} mN across the wire)",
            f"  sensor bias      [{b}] +- [{bs}] mN   ({c['tare']} tare points; residual rms "
            f"{self.tare_residual_rms_mN:.3f} mN)",
            f"  reading noise    {self.noise_mN:.3f} mN per axis; {self.readings_per_point} readings a point, "
            f"{self.readings} in all",
            f"  peak force read  {self.peak_force_mN:.1f} mN (max_force {self.max_force_mN:g} mN); {self.moves} moves "
            f"through the guard ({self.guard_scaled} cut short); back at the start within {self.end_error_um:.3f} um",
        ]
        return "\n".join(lines)

    def plot(self, path: str | Path | None = None):
        """The figure of the fits (:func:`calibration_figure`); saved to ``path`` when given."""
        fig = calibration_figure(self)
        if path is not None:
            from comanip.files import save_figure
            save_figure(fig, path, dpi=110)
        return fig


def _toml_float(x: float) -> str:
    text = f"{float(x):.10g}"
    return text if any(ch in text for ch in ".en") else text + ".0"


# --------------------------------------------------------------------------- the procedure

def _unit(v):
    n = float(np.linalg.norm(v))
    return v / n if n > 0 else v


def _across_axes(u):
    """Two unit vectors across ``u`` and across each other."""
    a = np.eye(3)[int(np.argmin(np.abs(u)))]
    e1 = _unit(np.cross(u, a))
    return e1, np.cross(u, e1)


class _Session:
    """The bookkeeping of one calibration: readings, points, guarded moves."""

    def __init__(self, arm, guard, max_force_mN: float, resolution_um: float):
        self.arm, self.guard = arm, guard
        self.max_force = float(max_force_mN)
        self.resolution = float(resolution_um)
        self.bias = np.zeros(3)
        self.sequence = 0
        self.raw: list[np.ndarray] = []      # every reading taken (mN), for the peak
        self.points: list[dict] = []
        self.moves = 0
        self.scaled = 0
        self.max_step = guard.max_step_um or 10.0

    def reading(self) -> np.ndarray:
        f = np.asarray(self.arm.read_force(), float).reshape(3)
        self.sequence += 1
        if np.all(np.isfinite(f)):
            self.raw.append(f.copy())
            if np.linalg.norm(f - self.bias) > self.max_force:
                raise CalibrationError(f"a reading of {np.linalg.norm(f - self.bias):.1f} mN is above max_force "
                                       f"{self.max_force:g} mN")
        return f

    def point(self, kind: str, n: int) -> dict:
        """The mean of ``n`` good readings here (a missing one is not counted, up to ``n`` of them)."""
        got, missing = [], 0
        while len(got) < n:
            f = self.reading()
            if np.all(np.isfinite(f)):
                got.append(f)
            else:
                missing += 1
                if missing > max(n, 10):
                    raise CalibrationError(f"the sensor gave {missing} missing or faulty readings at one point")
        a = np.array(got)
        p = {"kind": kind, "position": np.asarray(self.arm.read_position(), float).copy(), "force": a.mean(axis=0),
             "std": a.std(axis=0, ddof=1) if n > 1 else np.zeros(3), "n": n}
        self.points.append(p)
        return p

    def _arrived(self, remaining) -> bool:
        tol = self.resolution / 2 + 1e-9 if self.resolution > 0 else 1e-9
        return bool(np.all(np.abs(remaining) <= tol))

    def _on_grid(self, position):
        if self.resolution > 0:
            return np.round(np.asarray(position, float) / self.resolution) * self.resolution
        return np.asarray(position, float)

    def move_to(self, target) -> np.ndarray:
        """Guarded moves towards ``target`` (um) until there (within the stage's resolution), or
        until the guard lets nothing more through; returns where the stage is.

        The path is the straight line from here to ``target``: each move aims at the point of
        the stage's step grid nearest the line, a step further along (the step the guard last
        let through, up to the arm's step limit). A step the guard cuts below the resolution is
        rounded by the stage; aiming back at the line each time keeps the path within about a
        resolution of it (rounding the cut steps one after another would wander off it)."""
        target = np.asarray(target, float)
        pos = np.asarray(self.arm.read_position(), float)
        start = pos.copy()
        chord = target - start
        total = float(np.linalg.norm(chord))
        direction = chord / total if total > 0 else np.zeros(3)
        reach = self.max_step
        limit = int(np.ceil(total / max(self.resolution, 1e-3))) + 100
        zero_in_row = 0
        for _ in range(limit):
            rem = target - pos
            if self._arrived(rem):
                return pos
            along = float(np.clip((pos - start) @ direction, 0.0, total))
            if along + reach >= total:
                aim = target - pos
            else:
                aim = self._on_grid(start + (along + reach) * direction) - pos
                if not np.any(np.abs(aim) > 1e-12):
                    aim = target - pos
            f = self.reading()
            force = f - self.bias if np.all(np.isfinite(f)) else None
            step = self.guard.filter(aim, force, self.sequence, pos)
            if self.guard.stopped:
                raise CalibrationError(f"the guard stopped the arm ({self.guard.reason})")
            if not np.any(np.abs(step) > 1e-12):
                zero_in_row += 1
                if zero_in_row >= 5:
                    return pos               # the guard lets nothing more through: measure here
                continue
            zero_in_row = 0
            if self.guard.last_scale < 1:
                self.scaled += 1
                reach = max(float(np.linalg.norm(step)), 2 * self.resolution, 1e-3)
            else:
                reach = min(2 * reach, self.max_step)
            self.arm.move_by(step)
            self.moves += 1
            new = np.asarray(self.arm.read_position(), float)
            if np.allclose(new, pos, rtol=0, atol=1e-12) and np.linalg.norm(step) >= self.resolution:
                raise CalibrationError(f"the stage did not move on a step of {np.linalg.norm(step):.3f} um")
            pos = new
        return pos

    def noise(self) -> float:
        """One reading's standard deviation (mN per axis), pooled over every point."""
        num = sum((p["n"] - 1) * float(np.mean(p["std"] ** 2)) for p in self.points if p["n"] > 1)
        den = sum(p["n"] - 1 for p in self.points if p["n"] > 1)
        return math.sqrt(num / den) if den else 0.0


def _count(value: float, lo: int, hi: int) -> int:
    if not math.isfinite(value):
        return hi
    return int(min(max(math.ceil(value), lo), hi))


def calibrate(arm: Arm, guard, *, max_force_mN: float, stiffness_guess: float, natural_length_guess: float,
              resolution_um: float = 0.0, plan: CalibrationPlan | None = None) -> Calibration:
    """Measure K, l0 and the sensor's bias with ``arm`` (the other arm still); see the module's
    docstring for the procedure. ``guard``: the arm's :class:`~comanip.planners.guard.SafetyGuard`
    (every move goes through it); ``max_force_mN``: the scenario's limit (the plan's tensions
    are fractions of it); ``stiffness_guess`` (mN/um) and ``natural_length_guess`` (um): what
    the scenario says, used only to size the first steps and the sideways sweep;
    ``resolution_um``: the stage's step (0: exact). Raises :class:`CalibrationError` if the
    wire cannot be measured; the arm is then back at the start when it could be moved there.
    """
    plan = plan or CalibrationPlan()
    sess = _Session(arm, guard, max_force_mN, resolution_um)
    x0 = np.asarray(arm.read_position(), float).copy()
    try:
        details = _procedure(sess, x0, plan, float(stiffness_guess), float(natural_length_guess))
    except CalibrationError:
        try:
            sess.move_to(x0)
        except CalibrationError:
            pass
        raise
    end = np.asarray(arm.read_position(), float)
    return _result(sess, x0, end, details)


def _procedure(sess: _Session, x0, plan: CalibrationPlan, k_guess: float, l0_guess: float) -> dict:
    res = sess.resolution
    # --- the start: the noise, and the direction towards the other arm
    p0 = sess.point("start", plan.probe_readings)
    sigma = sess.noise()
    F0 = p0["force"]
    sigma_d = math.sqrt(2.0) * max(sigma, 1e-12) / math.sqrt(plan.probe_readings)   # a change between two points
    if not np.linalg.norm(F0) > 10 * sigma_d:
        raise CalibrationError(f"the sensor reads {np.linalg.norm(F0):.3f} mN at the start, within its noise: "
                               "the wire is slack; tension it first")
    u = _unit(F0)
    n_tare = plan.tare_readings or _count(sigma ** 2 / ((plan.tare_points + 1) * plan.tare_std_mN ** 2),
                                          plan.min_readings, plan.max_readings)
    # --- 1. tare: towards the other arm until the force stops changing with position
    h = max(np.linalg.norm(F0) / (4 * k_guess), 10 * sigma_d / k_guess, res)
    if res > 0:
        h = math.ceil(h / res - 1e-9) * res
    tare = [p0]
    changes: list[float] = []
    for j in range(1, plan.max_tare_steps + 1):
        sess.move_to(x0 + j * h * u)
        p = sess.point("tare", n_tare)
        change = float(np.linalg.norm(p["force"] - tare[-1]["force"]))
        if j == 1 and np.linalg.norm(p["force"]) > np.linalg.norm(F0) + 5 * sigma_d + 0.25 * change:
            raise CalibrationError("the force rose on a step along it: the sensor's axes or sign are not the "
                                   "stage's (see --sensor-rotation, --invert-force)")
        tare.append(p)
        changes.append(change)
        tau = max(5 * math.sqrt(2.0) * sigma / math.sqrt(n_tare), 0.25 * max(changes))
        if len(changes) > plan.tare_points and all(c < tau for c in changes[-plan.tare_points:]):
            break
    else:
        raise CalibrationError(f"the wire did not go slack within {plan.max_tare_steps * h:.1f} um towards the "
                               "other arm")
    s_tare = np.array([float((p["position"] - x0) @ u) for p in tare])
    hinge = fit_hinge(s_tare, np.array([p["force"] for p in tare]), np.array([p["n"] for p in tare]))
    if max(changes) < 10 * sigma_d or int(hinge["taut"].sum()) < 1 or s_tare[0] >= hinge["knee"]:
        raise CalibrationError("the wire is slack at the start: the force did not change on the steps towards "
                               "the other arm; tension it first")
    sess.bias = hinge["bias"].copy()
    k_rough = float(np.linalg.norm(hinge["slope"])) if int(hinge["taut"].sum()) >= 2 else k_guess
    if not (math.isfinite(k_rough) and k_rough > 0):
        k_rough = k_guess
    sess.move_to(x0)
    # --- the plan in tension: along the wire from T_lo to T_hi, across at T_side
    T0 = float(np.linalg.norm(F0 - sess.bias))
    u = _unit(F0 - sess.bias)
    T_hi = plan.force_fraction * sess.max_force
    T_lo = plan.low_fraction * T_hi
    T_c = 0.5 * (T_lo + T_hi)
    T_side = plan.across_fraction * T_hi
    amps = [(i + 1) / plan.amplitudes * 0.5 * (T_hi - T_lo) for i in range(plan.amplitudes)]
    along_T = [T_c] + [T_c + sgn * a for a in amps for sgn in (1.0, -1.0)]
    L_guess = l0_guess + T_side / k_rough
    S = plan.turn_rad * L_guess
    m = plan.across_points
    offsets = [S * i / m for i in range(1, m + 1)] + [S * i / m for i in range(m - 1, -m - 1, -1)] \
        + [S * i / m for i in range(-m + 1, 1)]
    # --- readings a point, from the noise for the aimed precision
    M_along = plan.repeats * len(along_T) + 2
    M_across = plan.repeats * 2 * len(offsets)
    dT = np.asarray(along_T) - np.mean(along_T)
    dT_rms = float(np.sqrt(np.mean(dT ** 2)))
    theta_rms = float(np.sqrt(np.mean((np.asarray(offsets) / L_guess) ** 2)))
    n_k = (sigma / (dT_rms * math.sqrt(M_along) * plan.precision)) ** 2 if dT_rms > 0 else math.inf
    n_l = (sigma / (T_side * theta_rms * math.sqrt(M_across) * plan.precision)) ** 2
    n = plan.readings or _count(max(n_k, n_l), plan.min_readings, plan.max_readings)
    sess.point("along", n)                  # back at the start
    # --- 2. along the wire
    for _ in range(plan.repeats):
        for T in along_T:
            sess.move_to(x0 + (T0 - T) / k_rough * u)
            sess.point("along", n)
    # --- 3. across the wire, on the sphere about the other end the points so far predict
    d_est = u * (l0_guess + T0 / k_rough)
    x_side = x0 + (T0 - T_side) / k_rough * u
    e1, e2 = _across_axes(u)

    def taut_points():
        return [p for p in sess.points if p["kind"] in ("start", "along", "across")]

    for _ in range(plan.repeats):
        for e in (e1, e2):
            for off in offsets:
                pivot = x0 + d_est
                naive = x_side + off * e
                radius = float(np.linalg.norm(pivot - x_side))
                sess.move_to(pivot - radius * _unit(pivot - naive))
                sess.point("across", n)
                pts = taut_points()
                if any(p["kind"] == "across" for p in pts):
                    try:
                        d_new, _, _ = fit_wire_vector(np.array([p["position"] - x0 for p in pts]),
                                                      np.array([p["force"] - sess.bias for p in pts]), d_est,
                                                      np.array([p["n"] for p in pts]), iterations=20)
                        if np.all(np.isfinite(d_new)) and 0.2 < np.linalg.norm(d_new) / np.linalg.norm(d_est) < 5:
                            d_est = d_new
                    except (np.linalg.LinAlgError, ValueError):
                        pass
    # --- back to the start
    end = sess.move_to(x0)
    if not sess._arrived(end - x0) and np.linalg.norm(end - x0) > max(res, 1e-9) * 1.8:
        raise CalibrationError(f"the arm could not be brought back to its start ({np.linalg.norm(end - x0):.3f} um "
                               "away)")
    sess.point("end", n)
    return {"hinge": hinge, "s_tare": s_tare, "d_start": d_est, "k_rough": k_rough, "n": n, "n_tare": n_tare,
            "x_side": x_side, "e1": e1, "e2": e2, "u": u}


def _result(sess: _Session, x0, end, details: dict) -> Calibration:
    pts = [p for p in sess.points if p["kind"] in ("start", "along", "across", "end")]
    dx = np.array([p["position"] - x0 for p in pts])
    F = np.array([p["force"] - sess.bias for p in pts])
    w = np.array([p["n"] for p in pts], float)
    d0, d_cov, d_res = fit_wire_vector(dx, F, details["d_start"], w)
    L = float(np.linalg.norm(d0))
    u0 = d0 / L
    L_std = math.sqrt(max(float(u0 @ d_cov @ u0), 0.0))
    along = [i for i, p in enumerate(pts) if p["kind"] != "across"]
    e = np.linalg.norm(d0[None, :] - dx[along], axis=1) - L
    T = np.linalg.norm(F[along], axis=1)
    K, T0, kcov, k_res = fit_stiffness(e, T, w[along])
    K_std, T0_std = math.sqrt(max(kcov[0, 0], 0.0)), math.sqrt(max(kcov[1, 1], 0.0))
    l0 = L - T0 / K
    var_ratio = (T0 / K) ** 2 * ((T0_std / T0) ** 2 + (K_std / K) ** 2 - 2 * kcov[0, 1] / (T0 * K))
    l0_std = math.sqrt(max(L_std ** 2 + var_ratio, 0.0))
    hinge = details["hinge"]
    raw = np.array(sess.raw) if sess.raw else np.zeros((1, 3))
    peak = float(np.max(np.linalg.norm(raw - sess.bias, axis=1)))
    details = {**details, "fit_dx": dx, "fit_forces": F, "fit_kinds": [p["kind"] for p in pts],
               "direction_residuals": d_res, "d0": d0, "along_e": e, "along_T": T, "stiffness_residuals": k_res,
               "tare_forces": np.array([p["force"] for p in sess.points if p["kind"] in ("start", "tare")][
                   : len(details["s_tare"])])}
    return Calibration(
        stiffness=K, stiffness_std=K_std, natural_length=l0, natural_length_std=l0_std, wire_length=L,
        wire_length_std=L_std, bias_mN=hinge["bias"].copy(), bias_std_mN=np.sqrt(np.diag(hinge["bias_cov"])),
        start_tension_mN=T0, noise_mN=sess.noise(), readings_per_point=int(details["n"]),
        stiffness_residual_rms_mN=float(np.sqrt(np.mean(k_res ** 2))),
        direction_residual_rms_mN=float(np.sqrt(np.mean(np.sum(d_res ** 2, axis=1) / 2))),
        tare_residual_rms_mN=float(np.sqrt(np.mean(hinge["residuals"] ** 2))),
        readings=sess.sequence, moves=sess.moves, guard_scaled=sess.scaled, peak_force_mN=peak,
        max_force_mN=sess.max_force, start_um=x0.copy(), end_um=np.asarray(end, float).copy(),
        points=sess.points, details=details)


# --------------------------------------------------------------------------- the arms

class SimulatedArm:
    """One arm of the simulated bench, the other still: the start, the wire, the sensor and the
    stage as :class:`comanip.engine.Episode` builds them for ``scenario`` and ``seed``
    (:func:`~comanip.engine.initial_positions`, :func:`~comanip.engine.bench_generators`,
    :func:`~comanip.engine.sensor_records`, :class:`~comanip.bench.stage.SimStage`,
    :class:`~comanip.bench.wire.Wire`): the scenario's noise, counts, averaging, bias, drift,
    spikes, dropouts, saturation and stage resolution. The step-indexed ``[faults]`` are not
    applied. ``true_peak_mN`` is the bench's largest true ``|F|`` over every state the stage
    was in (the truth, for benchmarks; the calibration never reads it)."""

    def __init__(self, scenario, role: str = "follower", seed: int | None = None):
        from comanip.bench.stage import SimStage
        from comanip.bench.wire import Wire
        from comanip.engine import bench_generators, initial_positions, sensor_records
        from comanip.hardware.benchd import record_sensor
        if role not in ("leader", "follower"):
            raise ValueError(f"role must be leader or follower, got {role!r}")
        s = scenario
        self.role = role
        self.seed = s.seed if seed is None else int(seed)
        self.wire = Wire(s.wire.stiffness, s.wire.natural_length)
        x_a0, x_b0 = initial_positions(s)
        rng_a, rng_b, aux_a, aux_b, _faults = bench_generators(self.seed)
        model, state = sensor_records(s)
        res, travel = s.stage.resolution_um, s.stage.travel_um
        if role == "leader":
            self.stage = SimStage(x_a0, res, travel)
            self.sensor = record_sensor(model, state, rng_a, aux_a)
            self.other_um = np.asarray(x_b0, float)
        else:
            self.stage = SimStage(x_b0, res, travel, s.follower.frame_offset_um)
            self.sensor = record_sensor(model, state, rng_b, aux_b)
            self.other_um = np.asarray(x_a0, float)
        self.true_peak_mN = float(np.linalg.norm(self.true_force()))

    def true_force(self) -> np.ndarray:
        """The wire's true pull on this gripper (mN): the bench's truth."""
        here = self.stage.true_position
        if self.role == "leader":
            return -self.wire.force_on_follower(here, self.other_um)
        return self.wire.force_on_follower(self.other_um, here)

    def read_force(self) -> np.ndarray:
        return self.sensor.read(self.true_force())

    def read_position(self) -> np.ndarray:
        return self.stage.read_position()

    def move_by(self, delta_um) -> None:
        self.stage.move_by(delta_um)
        self.true_peak_mN = max(self.true_peak_mN, float(np.linalg.norm(self.true_force())))


class SensorStageArm:
    """An agent's own sensor and stage as an :class:`Arm`: a started
    :class:`~comanip.hardware.netft.NetFTClient` (``read(timeout_s)``) and a
    :class:`~comanip.hardware.stage.Stage`. ``sensor_to_stage`` (3 x 3) takes the sensor's
    force into the stage's axes (as ``comanip agent``'s ``--sensor-rotation`` and
    ``--invert-force``). A flagged record (status != 0) reads as missing (NaN). After each
    move the records already queued are dropped, and the next one too (it may have been sampled
    before the move ended and been on its way), so the next reading was sampled after it.

    ``axis_by_axis``: the controller runs its axes on commands of their own, one after another
    (a DS102: one ``GOABS`` an axis), so that between two readings the gripper passes through
    states where only some axes have moved. A sideways step then first lengthens the wire by
    the part of it its first axes carry. With it, each move is sent one axis at a time, the
    axes that shorten the wire first (those whose part of the step points along the last
    force read: the wire pulls towards the other arm), so that no state on the way stretches
    the wire more than the start or the end of the move, which the guard judged."""

    def __init__(self, sensor, stage, *, sensor_to_stage=None, sensor_timeout_s: float = 0.1,
                 move_timeout_s: float = 2.0, axis_by_axis: bool = False):
        self.sensor, self.stage = sensor, stage
        self.rotation = None if sensor_to_stage is None else np.asarray(sensor_to_stage, float)
        self.sensor_timeout_s = float(sensor_timeout_s)
        self.move_timeout_s = float(move_timeout_s)
        self.axis_by_axis = bool(axis_by_axis)
        self._last_force = np.zeros(3)       # mN, the last good reading (stage axes)

    def read_force(self) -> np.ndarray:
        reading = self.sensor.read(self.sensor_timeout_s)
        f = np.asarray(reading.force_mN, float)
        if not reading.ok or not np.all(np.isfinite(f)):
            return np.full(3, np.nan)
        f = f if self.rotation is None else self.rotation @ f
        self._last_force = f.copy()
        return f

    _position = None           # the stage's last read-back (um); only this arm moves it
    _movw = True               # until the controller says it does not know move_to_and_wait

    def read_position(self) -> np.ndarray:
        if self._position is None:
            self._position = np.asarray(self.stage.get_position(), float)
        return self._position.copy()

    def move_by(self, delta_um) -> None:
        """Move by ``delta_um`` and wait until the stage stops: one round trip
        (``move_to_and_wait``, whose answer is the new read-back) where the driver has it, else
        ``move_to`` and ``wait_move``; with ``axis_by_axis`` one such move an axis."""
        from comanip.hardware.netft import SensorTimeout
        from comanip.hardware.stage import shortening_first
        delta = np.asarray(delta_um, float)
        if self.axis_by_axis:
            for i in shortening_first(delta, self._last_force):
                if delta[i] != 0:
                    self._move_to(self.read_position() + delta[i] * np.eye(3)[i])
        else:
            self._move_to(self.read_position() + delta)
        try:
            self.sensor.read(0)              # what was queued was sampled during the move
        except SensorTimeout:
            pass
        self.sensor.read(self.sensor_timeout_s)   # and one more, that may have been on its way

    def _move_to(self, target) -> None:
        from comanip.hardware.stage import StageError
        self._position = None
        done = False
        if self._movw and hasattr(self.stage, "move_to_and_wait"):
            try:
                reply = self.stage.move_to_and_wait(target, self.move_timeout_s)
                self._position = None if reply is None else np.asarray(reply, float)
                done = True
            except StageError as e:
                if "unknown command" not in str(e):
                    raise
                self._movw = False
        if not done:
            self.stage.move_to(target)
            self.stage.wait_move(self.move_timeout_s)


def calibrate_scenario(scenario, role: str = "follower", seed: int | None = None,
                       plan: CalibrationPlan | None = None, arm=None):
    """:func:`calibrate` one arm of ``scenario``: on its simulated bench (:class:`SimulatedArm`,
    seeded by ``seed``, default the scenario's) unless ``arm`` is given. The guard is
    :func:`comanip.episode.make_guard`'s for the arm; the guesses are what the scenario tells
    the arms (``[belief]``, else ``[wire]``). Returns ``(Calibration, arm)``."""
    from comanip.episode import make_guard
    if role not in ("leader", "follower"):
        raise ValueError(f"role must be leader or follower, got {role!r}")
    if arm is None:
        arm = SimulatedArm(scenario, role, seed)
    guard = make_guard(role, scenario)
    cal = calibrate(arm, guard, max_force_mN=scenario.max_force_mN, stiffness_guess=scenario.believed_stiffness,
                    natural_length_guess=scenario.believed_natural_length,
                    resolution_um=scenario.stage.resolution_um, plan=plan)
    cal.source = {"scenario": scenario.name, "role": role,
                  "bench": "simulated" if isinstance(arm, SimulatedArm) else "sensor and stage"}
    if isinstance(arm, SimulatedArm):
        cal.source.update(seed=arm.seed, true_peak_force_mN=round(arm.true_peak_mN, 4))
    return cal, arm


# --------------------------------------------------------------------------- the figure

def calibration_figure(cal: Calibration):
    """The fits: (a) the tare, readings against the displacement towards the other arm with the
    hinge; (b) the tension against the change of the wire's length with K's line; (c) the
    force's turn across the wire against the sideways displacement with the fitted wire;
    (d-f) their residuals. Returns a matplotlib Figure."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    d = cal.details
    fig, axes = plt.subplots(2, 3, figsize=(14, 7.5), constrained_layout=True,
                             gridspec_kw={"height_ratios": [2.2, 1]})
    (a, b, c), (ra, rb, rc) = axes
    colors = ("tab:red", "tab:green", "tab:blue")
    # (a) tare
    s, Ft, hinge = d["s_tare"], d["tare_forces"], d["hinge"]
    grid = np.linspace(s.min(), s.max(), 200)
    for i, axis in enumerate("xyz"):
        a.plot(s, Ft[:, i], "o", color=colors[i], ms=4, label=f"F{axis} read")
        a.plot(grid, hinge["bias"][i] + hinge["slope"][i] * np.maximum(hinge["knee"] - grid, 0), "-",
               color=colors[i], lw=1)
        ra.plot(s, hinge["residuals"][:, i], "o", color=colors[i], ms=3)
    a.axvline(hinge["knee"], color="0.5", ls="--", lw=1, label=f"slack from {hinge['knee']:.2f} um")
    a.set_title(f"(a) tare: bias [{', '.join(f'{v:.2f}' for v in cal.bias_mN)}] mN")
    a.set_ylabel("reading (mN)")
    a.legend(fontsize=8)
    ra.axhline(0, color="0.5", lw=0.8)
    ra.set_xlabel("displacement towards the other arm (um)")
    ra.set_ylabel("residual (mN)")
    # (b) stiffness
    e, T, kr = d["along_e"], d["along_T"], d["stiffness_residuals"]
    eg = np.linspace(e.min(), e.max(), 50)
    b.plot(e, T, "o", ms=4, color="tab:blue", label="|F - bias| along the wire")
    b.plot(eg, cal.start_tension_mN + cal.stiffness * eg, "-", color="k", lw=1,
           label=f"K = {cal.stiffness:.3f} +- {cal.stiffness_std:.3f} mN/um")
    b.set_title("(b) stiffness")
    b.set_ylabel("tension (mN)")
    b.legend(fontsize=8)
    rb.plot(e, kr, "o", ms=3, color="tab:blue")
    rb.axhline(0, color="0.5", lw=0.8)
    rb.set_xlabel("change of the wire's length (um)")
    rb.set_ylabel("residual (mN)")
    # (c) the turn of the force across the wire
    dx, F, kinds, d0 = d["fit_dx"], d["fit_forces"], d["fit_kinds"], d["d0"]
    u0 = d0 / np.linalg.norm(d0)
    for e_vec, color, name, marker in ((d["e1"], "tab:purple", "e1", "o"), (d["e2"], "tab:orange", "e2", "x")):
        e_vec = e_vec - (e_vec @ u0) * u0
        e_vec = e_vec / np.linalg.norm(e_vec)
        side = dx @ e_vec
        sel = np.array([k == "across" for k in kinds]) & (np.abs(side) >= np.abs(dx @ np.cross(u0, e_vec)))
        if not sel.any():
            continue
        ang = np.arctan2(F[sel] @ e_vec, F[sel] @ u0)
        c.plot(side[sel], 1e3 * ang, marker, ms=5, ls="none", color=color, label=f"across {name}")
        sg = np.linspace(side[sel].min(), side[sel].max(), 50)
        model = [(d0 - dx_i) for dx_i in np.outer(sg, e_vec)]
        c.plot(sg, [1e3 * math.atan2(v @ e_vec, v @ u0) for v in model], "-", color=color, lw=1)
        rc.plot(side[sel], d["direction_residuals"][sel] @ e_vec, marker, ms=4, ls="none", color=color)
    c.set_title(f"(c) turn across the wire\nl0 = {cal.natural_length:.2f} +- {cal.natural_length_std:.2f} um")
    c.set_ylabel("angle of F from the wire at the start (mrad)")
    c.legend(fontsize=8, loc="lower left")
    rc.axhline(0, color="0.5", lw=0.8)
    rc.set_xlabel("sideways displacement (um)")
    rc.set_ylabel("F across the model, sideways (mN)")
    return fig
