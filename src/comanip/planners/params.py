"""The planners' parameters: typed records whose defaults live in ``parameters.toml``.

The paper's Table II is missing, so every value is a choice of this project; the
file ``comanip/parameters.toml`` holds each one with a comment on why, and
``docs/parameters.md`` says how they were chosen. A parameter file written by
``comanip tune`` has the same two tables and overrides any subset of them.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, Mapping

from comanip.config import ConfigError, build, field, load_toml, record_to_dict

__all__ = ["LeaderParams", "FollowerParams", "PlannerParams", "load_params", "default_params"]


def _defaults() -> dict:
    with resources.files("comanip").joinpath("parameters.toml").open("rb") as fh:
        import tomllib
        return tomllib.load(fh)


_DEFAULTS = _defaults()

#: Upper bounds of the parameters that size something (a planner's memory, or a loop):
#: eq. 14's window keeps n1 (n1 + 1) / 2 weights, eq. 25's window n2 + 1 errors.
WINDOW_MAX = 1_000
DONE_WINDOW_MAX = 10_000
RAMP_STEPS_MAX = 200_000
#: The largest change of the leader's step (um a step) the robust planners may be told of: the
#: follower's filter noises and prior, the leader's growth and braking. A leader whose step
#: changes by a centimetre a step is no precision bench, and beyond it the filter's covariance
#: (its square, against a length measured to 1e-3 um) outruns a float's digits.
ROBUST_STEP_MAX_UM = 1e4
#: The largest argument of an exponential the parameters may make (exp(709) is the largest float).
EXP_ARGUMENT_MAX = 700.0


def _d(section: str, name: str):
    try:
        return _DEFAULTS[section][name]
    except KeyError:  # pragma: no cover - a packaging error, caught by the tests
        raise ConfigError(f"parameters.toml: {section}.{name} missing") from None


@dataclass(frozen=True)
class LeaderParams:
    """What the leader's planner can be tuned by (eqs. 2-4, 22-24, 26-27). Units in each field."""

    method: str = field(_d("leader", "method"), check="choice:paper|robust")
    initial_step_fraction: float = field(_d("leader", "initial_step_fraction"), check="unit",
                                         doc="share of the eq. 22 bound taken as the first step")
    k_dF: float = field(_d("leader", "k_dF"), check="positive", unit="mN", doc="k_ΔF of eq. 3")
    k_F: float = field(_d("leader", "k_F"), check="positive", unit="mN", doc="k_F of eq. 3")
    reference_force: float = field(_d("leader", "reference_force"), check="nonneg", unit="mN",
                                   doc="force at which the exponential of eq. 3 is 1")
    xi_min: float = field(_d("leader", "xi_min"), check="positive", doc="lower clip of ξ_a")
    xi_max: float = field(_d("leader", "xi_max"), check="positive", doc="upper clip of ξ_a")
    min_step: float = field(_d("leader", "min_step"), check="nonneg", unit="um",
                            doc="floor of the step length while the goal is not reached")
    goal_tolerance: float = field(_d("leader", "goal_tolerance"), check="positive", unit="um",
                                  doc="ε_a of eq. 24")
    approach_gain_max: float = field(_d("leader", "approach_gain_max"), check="unit",
                                     doc="upper bound of ξ_a in eq. 27")
    approach_gain_min: float = field(_d("leader", "approach_gain_min"), check="unit",
                                     doc="lower bound of ξ_a in eq. 27")
    ramp_steps: int = field(_d("leader", "ramp_steps"), check="int_nonneg", high=RAMP_STEPS_MAX,
                            doc="robust method: steps over which the first step ramps up; at most 200,000 "
                                "(the longest episode)")
    step_growth: float = field(_d("leader", "step_growth"), check="positive", unit="um",
                               high=ROBUST_STEP_MAX_UM,
                               doc="robust: the step grows by at most this a step (and a cut step grows back "
                                   "by at most this or one stage step)")
    brake: float = field(_d("leader", "brake"), check="positive", unit="um", high=ROBUST_STEP_MAX_UM,
                         doc="robust: near the goal a step is at most sqrt(2 brake r), r the distance left")
    stage_resolution: float = field(_d("leader", "stage_resolution"), check="nonneg", unit="um",
                                    doc="the leader's stage's resolution (0: continuous); robust: the goal is "
                                        "the nearest point it can reach, and no planned step is shorter than it")
    force_noise: float = field(_d("leader", "force_noise"), check="nonneg", unit="mN",
                               doc="std of one of the leader's force readings per axis")

    def __post_init__(self):
        # eq. 3's exponential is at most exp(reference_force / k_F); beyond exp(700) a float overflows
        if self.reference_force > EXP_ARGUMENT_MAX * self.k_F:
            raise ValueError(f"reference_force / k_F must be at most {EXP_ARGUMENT_MAX:g} (eq. 3's exponential "
                             f"overflows), got {self.reference_force:g} / {self.k_F:g}")
        if self.xi_min > self.xi_max:
            raise ValueError(f"xi_min ({self.xi_min}) must not exceed xi_max ({self.xi_max})")
        if self.approach_gain_min > self.approach_gain_max:
            raise ValueError(f"approach_gain_min ({self.approach_gain_min}) must not exceed "
                             f"approach_gain_max ({self.approach_gain_max})")


@dataclass(frozen=True)
class FollowerParams:
    """What the follower's planner can be tuned by (eqs. 5-21, 25, 28-31). Units in each field."""

    method: str = field(_d("follower", "method"), check="choice:paper|robust")
    k_p1: float = field(_d("follower", "k_p1"), check="nonneg", doc="eq. 7")
    k_i1: float = field(_d("follower", "k_i1"), check="nonneg", doc="eq. 7")
    max_angle_step: float = field(_d("follower", "max_angle_step"), check="positive", unit="rad",
                                  doc="Δθ_m of eq. 7")
    k_p2: float = field(_d("follower", "k_p2"), check="nonneg",
                        doc="eq. 10 (robust: only at the start and after a slack wire; see length_gain)")
    k_i2: float = field(_d("follower", "k_i2"), check="nonneg",
                        doc="eq. 10 (robust: only at the start and after a slack wire; see length_gain)")
    window: int = field(_d("follower", "window"), check="int_positive", high=WINDOW_MAX,
                        doc="n1 of eq. 14; at most 1,000 (the estimator keeps n1 (n1 + 1) / 2 weights: 4 MB)")
    gamma1: float = field(_d("follower", "gamma1"), check="positive", doc="γ1 of eq. 14")
    initial_confidence: float = field(_d("follower", "initial_confidence"), check="unit_positive",
                                      doc="C(0); 0 would last for ever (eq. 18 is multiplicative)")
    min_confidence: float = field(_d("follower", "min_confidence"), check="unit_positive",
                                  doc="floor of C (eq. 18 is multiplicative)")
    eps_confidence: float = field(_d("follower", "eps_confidence"), check="positive", unit="mN",
                                  doc="ε of eq. 19")
    k_xi1: float = field(_d("follower", "k_xi1"), check="nonneg", unit="1/mN", doc="eq. 19")
    k_slow: float = field(_d("follower", "k_slow"), check="nonneg", unit="1/mN", doc="k_s of eq. 20")
    k_moderate: float = field(_d("follower", "k_moderate"), check="nonneg", unit="1/mN",
                              doc="k_m of eq. 20")
    k_quick: float = field(_d("follower", "k_quick"), check="nonneg", unit="1/mN", doc="k_l of eq. 20")
    expected_force: str = field(_d("follower", "expected_force"), check="choice:estimate|wire|literal",
                                doc="form of eq. 15")
    done_tolerance: float = field(_d("follower", "done_tolerance"), check="positive", unit="mN",
                                  doc="ε_b of eq. 25")
    done_window: int = field(_d("follower", "done_window"), check="int_nonneg", high=DONE_WINDOW_MAX,
                             doc="n2 of eq. 25; at most 10,000 (each step looks at the last n2 + 1 errors)")
    leader_still: float = field(_d("follower", "leader_still"), check="positive", unit="um",
                                doc="largest estimated leader step that counts as stopped")
    slack_force: float = field(_d("follower", "slack_force"), check="nonneg", unit="mN",
                               doc="a reading below this is a slack wire")
    slack_repeat_step: float = field(_d("follower", "slack_repeat_step"), check="positive", unit="um",
                                     doc="cap of the repeated recovery steps after the first")
    slack_min_away: float = field(_d("follower", "slack_min_away"), check="unit",
                                  doc="least cosine between eq. 30's repeated step and straight away from "
                                      "the leader; below it the repeats back away along the wire")
    slack_confidence: float = field(_d("follower", "slack_confidence"), check="unit",
                                    doc="factor on C when the wire goes slack")
    # -- robust method only (planners/robust.py, docs/robust.md) --
    force_noise: float = field(_d("follower", "force_noise"), check="positive", unit="mN",
                               doc="robust: std of one force reading per axis")
    stage_resolution: float = field(_d("follower", "stage_resolution"), check="nonneg", unit="um",
                                    doc="the follower's stage's resolution (0: continuous); robust: its final "
                                        "move is chosen among the points the stage can reach")
    settle_readings: int = field(_d("follower", "settle_readings"), check="int_positive", high=DONE_WINDOW_MAX,
                                 doc="robust: readings averaged, the wire still, before the end game judges "
                                     "the force")
    settle_error: float = field(_d("follower", "settle_error"), check="positive", unit="mN",
                                doc="robust: standard error of the averaged force below which it is known "
                                    "well enough to end on")
    settle_rise: float = field(_d("follower", "settle_rise"), check="positive",
                               doc="robust: an end-game turn raises the force by at most this share of the "
                                   "desired force at two standard deviations of the mean's direction")
    direction_share: float = field(_d("follower", "direction_share"), check="positive",
                                   doc="robust: the direction compensation's step is at most this share of "
                                       "the leader's estimated step while the leader moves")
    direction_sigmas: float = field(_d("follower", "direction_sigmas"), check="nonneg",
                                    doc="robust: the part of the angle error within this many of its standard "
                                        "deviations is not compensated")
    leader_trend: float = field(_d("follower", "leader_trend"), check="nonneg",
                                doc="robust: share of the last change of the leader's step along the wire "
                                    "added to the following motion")
    length_gain: float = field(_d("follower", "length_gain"), check="positive", high=1.0,
                               doc="robust: share of the filter's wire-length error corrected in one "
                                   "tracking step (eq. 10 without its P term)")
    stiffness_learning: bool = field(_d("follower", "stiffness_learning"), check="bool",
                                     doc="robust: learn the wire's stiffness from the end game's own moves")
    stiffness_prior: float = field(_d("follower", "stiffness_prior"), check="positive",
                                   doc="robust: relative standard deviation of the stiffness told")
    leader_accel: float = field(_d("follower", "leader_accel"), check="positive", unit="um",
                                high=ROBUST_STEP_MAX_UM,
                                doc="robust: q_across, change of the leader's step per step across the wire")
    leader_accel_along: float = field(_d("follower", "leader_accel_along"), check="positive", unit="um",
                                      high=ROBUST_STEP_MAX_UM,
                                      doc="robust: q_along, the same along the wire")
    stage_noise: float = field(_d("follower", "stage_noise"), check="positive", unit="um",
                               high=ROBUST_STEP_MAX_UM,
                               doc="robust: process noise of the wire vector per step")
    initial_velocity: float = field(_d("follower", "initial_velocity"), check="positive", unit="um",
                                    high=ROBUST_STEP_MAX_UM,
                                    doc="robust: prior std of the leader's step")
    robust_confidence: str = field(_d("follower", "robust_confidence"), check="choice:filter|one",
                                   doc="robust: C from the filter's covariance, or C = 1")
    slack_sigmas: float = field(_d("follower", "slack_sigmas"), check="nonneg",
                                doc="robust: a reading below this many noise norms is slack too")
    slack_prior: float = field(_d("follower", "slack_prior"), check="unit_positive",
                               doc="robust: prior chance of a slack wire when a low reading is weighed "
                                   "against the wire filter's prediction")

    def __post_init__(self):
        # eq. 19's factor is at most exp(k_xi1 eps); beyond exp(700) a float overflows
        if self.k_xi1 * self.eps_confidence > EXP_ARGUMENT_MAX:
            raise ValueError(f"k_xi1 * eps_confidence must be at most {EXP_ARGUMENT_MAX:g} (eq. 19's exponential "
                             f"overflows), got {self.k_xi1:g} * {self.eps_confidence:g}")
        if self.gamma1 > 1:
            raise ValueError(f"gamma1 must be in (0, 1], got {self.gamma1}")


@dataclass(frozen=True)
class PlannerParams:
    """Both planners' parameters, as one file holds them."""

    leader: LeaderParams = field(record=LeaderParams)
    follower: FollowerParams = field(record=FollowerParams)


def default_params() -> PlannerParams:
    """The project's chosen values (``parameters.toml``)."""
    return PlannerParams()


def load_params(source: str | Path | Mapping[str, Any] | PlannerParams | None = None) -> PlannerParams:
    """Parameters from a TOML file, a mapping with ``leader``/``follower`` tables, or the defaults.

    Entries not given keep their defaults; unknown keys and bad values raise
    :class:`~comanip.config.ConfigError` naming the entry.
    """
    if source is None:
        return default_params()
    if isinstance(source, PlannerParams):
        return source
    if isinstance(source, (str, Path)):
        where = str(source)
        data = load_toml(source)
    else:
        where, data = "params", dict(source)
    data.pop("meta", None)  # free-form provenance written by `comanip tune`
    if isinstance(data, Mapping) and "wire" in data:
        raise ConfigError(f"{where}: a scenario (it has a [wire] table), not a parameter file: give it as "
                          "--scenario (a parameter file holds [leader] and [follower] tables of planner "
                          "parameters, as comanip tune writes)")
    return build(PlannerParams, data, where)


def params_to_toml(params: PlannerParams, header: str = "") -> str:
    """A parameter file that :func:`load_params` reads back to ``params``."""
    lines = [f"# {line}" for line in header.splitlines()] if header else []
    for section, record in (("leader", params.leader), ("follower", params.follower)):
        lines.append(f"\n[{section}]")
        for key, value in record_to_dict(record).items():
            if isinstance(value, str):
                lines.append(f'{key} = "{value}"')
            elif isinstance(value, bool):
                lines.append(f"{key} = {str(value).lower()}")
            else:
                lines.append(f"{key} = {value!r}")
    return "\n".join(lines).lstrip("\n") + "\n"


def replace(params: PlannerParams, **overrides: Any) -> PlannerParams:
    """A copy with ``leader.x`` / ``follower.y`` style overrides, validated."""
    data = {"leader": record_to_dict(params.leader), "follower": record_to_dict(params.follower)}
    for key, value in overrides.items():
        section, _, name = key.partition(".")
        if section not in data or not name:
            raise ConfigError(f"{key}: expected leader.<name> or follower.<name>")
        data[section][name] = value
    return build(PlannerParams, data, "params")


__all__ += ["params_to_toml", "replace"]
