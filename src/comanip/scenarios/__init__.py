"""Named scenarios: typed, validated records loaded from TOML files.

Each ``*.toml`` file in this folder is one scenario, named by its stem; a path
to any other file works too. Every number is checked on load (an unknown key, a
negative stiffness, a NaN, a desired force above the force limit each get a one-
line :class:`~comanip.config.ConfigError` naming the key) and nothing runs before.

Units: um, mN, mN/um. Frames: the leader's goal is in the bench frame, whose
origin is the leader's start in the paper; the follower's stage reads positions
in a frame of its own (``follower.frame_offset_um``), to show it needs none of ours.
An end carried by an arm (``[leader.arm]``, ``[follower.arm]``: docs/arms.md) reads positions
from the same origin, by forward kinematics of its encoders.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from comanip.config import ConfigError, build, field, load_toml, record_to_dict

__all__ = ["ArmSpec", "ScaleSpec", "BeliefSpec", "FaultSpec", "SensorSpec", "Scenario", "as_scenario", "load_scenario", "scenario_names", "scenario_from_dict", "ConfigError"]


@dataclass(frozen=True, kw_only=True)
class WireSpec:
    stiffness: float = field(check="positive", unit="mN/um")
    natural_length: float = field(check="positive", unit="um")


@dataclass(frozen=True, kw_only=True)
class BeliefSpec:
    """What the planners and their guards are told of the wire, apart from the bench's truth.

    On a real bench K and l0 are measured, and off by some per cent; here the bench keeps
    ``[wire]`` and the arms plan with these. 0 (the default): the ``[wire]``'s own value.
    """

    stiffness: float = field(0.0, check="nonneg", unit="mN/um", doc="0: the wire's stiffness")
    natural_length: float = field(0.0, check="nonneg", unit="um", doc="0: the wire's natural length")


@dataclass(frozen=True, kw_only=True)
class ArmSpec:
    """A serial arm that carries this end instead of a Cartesian stage (``[leader.arm]``,
    ``[follower.arm]``; docs/arms.md). The arm's controller turns the planner's increment
    (um, the bench's axes) into its base frame and joint increments, and reads its position
    back by forward kinematics of its encoders (um, the bench's axes, from the origin a stage's
    would have: the leader's the bench's, the follower's ``frame_offset_um``)."""

    model: str = field(check="choice:ur5e|panda", doc="a bundled model (comanip.arms)")
    base_um: tuple = field((0.0, 0.0, 0.0), check="vec3", unit="um", doc="the base's origin in the bench frame")
    base_rpy_rad: tuple = field((0.0, 0.0, 0.0), check="vec3", unit="rad", high=7.0,
                                doc="the base's roll, pitch, yaw about the bench's x, y, z")
    initial_joints_rad: tuple = field((), check="vector", unit="rad", high=7.0,
                                      doc="the posture the start is reached from (default: the model's home)")
    unit_um: float = field(1e6, check="positive", unit="um", doc="um per model length unit (m): 1e6 full size")
    encoder_noise_rad: float = field(0.0, check="nonneg", unit="rad", high=0.1, doc="per joint and reading")
    period_s: float = field(0.05, check="positive", unit="s", doc="a step's time, for the joints' speed limits")
    margin_rad: float = field(0.02, check="nonneg", unit="rad", high=1.0, doc="kept from every joint limit")
    manipulability_floor: float = field(0.005, check="nonneg", high=1.0, doc="no step ends below it (m^3)")
    damping_threshold: float = field(0.02, check="nonneg", high=1.0, doc="steps are damped below it (m^3)")
    damping: float = field(0.01, check="nonneg", high=1.0, doc="the largest damping (m)")

    def __post_init__(self):
        from comanip.arms import ARM_MODELS
        p = ARM_MODELS[self.model]
        if self.initial_joints_rad and len(self.initial_joints_rad) != len(p.a):
            raise ValueError(f"initial_joints_rad: the {self.model} has {len(p.a)} joints, got "
                              f"{len(self.initial_joints_rad)} angles")
        for i, (q, lo, hi) in enumerate(zip(self.initial_joints_rad, p.lower, p.upper)):
            if not lo + self.margin_rad <= q <= hi - self.margin_rad:
                raise ValueError(f"initial_joints_rad[{i}]: {q:g} rad is not within the joint's limits "
                                  f"[{lo:g}, {hi:g}] rad less margin_rad {self.margin_rad:g}")


@dataclass(frozen=True, kw_only=True)
class ScaleSpec:
    """The bench's size against the paper's (``[scale]``): the planners' parameters in mN are
    multiplied by ``force``, those in um by ``length`` (1/mN divided by ``force``), and so are
    the success tolerances (10 mN, 1 um). The parameter file's values were chosen on the paper's
    bench (F_m 500 mN, x_am 5 um). Absent: 1 and 1."""

    force: float = field(1.0, check="positive", high=1e6)
    length: float = field(1.0, check="positive", high=1e6)


@dataclass(frozen=True, kw_only=True)
class LeaderSpec:
    start_um: tuple = field((0.0, 0.0, 0.0), check="vec3")
    goal_um: tuple = field(check="vec3")
    max_step_um: float = field(5.0, check="positive")
    arm: ArmSpec | None = field(None, record=ArmSpec, doc="absent: a Cartesian stage")


@dataclass(frozen=True, kw_only=True)
class FollowerSpec:
    desired_force_mN: tuple = field(check="vec3")
    initial_force_mN: tuple = field(check="vec3", doc="fixes the follower's start with the wire law")
    max_step_um: float = field(5.0, check="positive")
    frame_offset_um: tuple = field((0.0, 0.0, 0.0), check="vec3",
                                   doc="where the follower's stage zero lies in the bench frame")
    initial_slack_um: float = field(0.0, check="nonneg", unit="um",
                                    doc="> 0: start slack, |x_a - x_b| = l0 - this, along initial_force's "
                                        "direction (then only that direction is used)")
    arm: ArmSpec | None = field(None, record=ArmSpec, doc="absent: a Cartesian stage")


@dataclass(frozen=True, kw_only=True)
class SensorSpec:
    noise_mN: float = field(0.05, check="nonneg", doc="Gaussian noise per axis per sample")
    quantum_mN: float = field(0.0, check="nonneg", doc="count size; 7.8125 for a Nano-43")
    bias_mN: tuple = field((0.0, 0.0, 0.0), check="vec3")
    averaging: int = field(1, check="int_positive", doc="samples averaged per reading")
    # Realistic-sensor keys (docs/robust.md); their defaults leave a sensor as above.
    sample_rate_hz: float = field(0.0, check="nonneg", doc="> 0 with planning_rate_hz: averaging = ratio")
    planning_rate_hz: float = field(0.0, check="nonneg", doc="planning steps per second")
    drift_mN: float = field(0.0, check="nonneg", doc="random-walk step of the bias per reading, per axis")
    spike_rate: float = field(0.0, check="unit", doc="probability per sample of a spike")
    spike_mN: float = field(0.0, check="nonneg", doc="size of a spike on one axis")
    dropout_rate: float = field(0.0, check="unit", doc="probability per sample that it is missing")
    saturation_mN: float = field(0.0, check="nonneg", doc="per-axis range; 0: none")

    def __post_init__(self):
        if (self.sample_rate_hz > 0) != (self.planning_rate_hz > 0):
            raise ConfigError("sensor: sample_rate_hz and planning_rate_hz go together")
        if self.sample_rate_hz > 0 and self.sample_rate_hz < self.planning_rate_hz:
            raise ConfigError("sensor: sample_rate_hz must be >= planning_rate_hz")
        from comanip.config import MAX_SAMPLES      # the sensor draws every sample: this bounds its memory
        if self.averaging > MAX_SAMPLES:
            raise ConfigError(f"sensor.averaging: at most {MAX_SAMPLES:,} samples a reading (about 10 MB), "
                              f"got {self.averaging:,}")
        if self.sample_rate_hz > 0 and self.sample_rate_hz / self.planning_rate_hz > MAX_SAMPLES + 0.5:
            raise ConfigError(f"sensor: sample_rate_hz / planning_rate_hz (samples a reading) must be at most "
                              f"{MAX_SAMPLES:,} (about 10 MB), got {self.sample_rate_hz:g} / {self.planning_rate_hz:g}")

    @property
    def samples(self) -> int:
        """Samples averaged per reading: the rate ratio if the rates are given, else ``averaging``."""
        if self.sample_rate_hz > 0:
            return max(int(round(self.sample_rate_hz / self.planning_rate_hz)), 1)
        return self.averaging

    @property
    def reading_noise_mN(self) -> float:
        """Standard deviation (mN per axis) of a reading's noise and rounding."""
        from comanip.bench.sensor import reading_noise
        return reading_noise(self.noise_mN, self.quantum_mN, self.samples)


@dataclass(frozen=True, kw_only=True)
class FaultSpec:
    """Faults injected by :mod:`comanip.bench.faults` (steps are planning steps; 0 steps: off)."""

    block_start: int = field(0, check="int_nonneg", doc="leader's stage ignores commands from this step")
    block_steps: int = field(0, check="int_nonneg", doc="... for this many steps (an obstacle)")
    reverse_start: int = field(0, check="int_nonneg", doc="leader's stage moves opposite to commands")
    reverse_steps: int = field(0, check="int_nonneg")
    missed_step_rate: float = field(0.0, check="unit", doc="probability a stage drops a command (each arm)")
    freeze_start: int = field(0, check="int_nonneg", doc="follower's sensor repeats its last reading")
    freeze_steps: int = field(0, check="int_nonneg")
    dropout_start: int = field(0, check="int_nonneg", doc="follower's sensor gives no reading (NaN)")
    dropout_steps: int = field(0, check="int_nonneg")
    tare_step: int = field(0, check="int_nonneg", doc="a stray tare (a Net F/T BIAS command) at this step; 0: none")
    tare_arm: str = field("follower", check="choice:leader|follower|both", doc="whose sensor is tared")


@dataclass(frozen=True, kw_only=True)
class StageSpec:
    resolution_um: float = field(0.05, check="nonneg")
    travel_um: float = field(25_000.0, check="positive", doc="half-range about the stage zero")


@dataclass(frozen=True, kw_only=True)
class Scenario:
    """One bench set-up: wire, arms, sensors, stages, limits and the seed."""

    name: str = field(check="str")
    wire: WireSpec = field(record=WireSpec)
    leader: LeaderSpec = field(record=LeaderSpec)
    follower: FollowerSpec = field(record=FollowerSpec)
    description: str = field("", check="str")
    seed: int = field(0, check="int_nonneg")
    max_steps: int = field(1000, check="int_positive")
    max_force_mN: float = field(500.0, check="positive")
    sensor: SensorSpec = field(record=SensorSpec)
    stage: StageSpec = field(record=StageSpec)
    faults: FaultSpec = field(record=FaultSpec)
    belief: BeliefSpec = field(record=BeliefSpec)
    scale: ScaleSpec | None = field(None, record=ScaleSpec, doc="absent: the paper's bench")

    @property
    def force_scale(self) -> float:
        """``[scale].force`` (1 without the table)."""
        return 1.0 if self.scale is None else self.scale.force

    @property
    def length_scale(self) -> float:
        """``[scale].length`` (1 without the table)."""
        return 1.0 if self.scale is None else self.scale.length

    def planner_params(self, params):
        """``params`` (a :class:`~comanip.planners.params.PlannerParams`) for this bench: itself
        without ``[scale]``; with it, every parameter in mN times ``force``, in um times
        ``length``, in 1/mN divided by ``force`` (by the units the parameters' fields declare)."""
        if self.scale is None:
            return params
        import dataclasses
        factors = {"mN": self.scale.force, "um": self.scale.length, "1/mN": 1.0 / self.scale.force}

        def scaled(record):
            changes = {f.name: getattr(record, f.name) * factors[f.metadata["unit"]]
                       for f in dataclasses.fields(record) if f.metadata.get("unit") in factors}
            return dataclasses.replace(record, **changes)
        return dataclasses.replace(params, leader=scaled(params.leader), follower=scaled(params.follower))

    @property
    def has_arms(self) -> bool:
        """Whether an arm carries either end (``[leader.arm]`` or ``[follower.arm]``)."""
        return self.leader.arm is not None or self.follower.arm is not None

    @property
    def believed_stiffness(self) -> float:
        """The stiffness (mN/um) the planners and guards are told: ``belief``'s, else the wire's."""
        return self.belief.stiffness or self.wire.stiffness

    @property
    def believed_natural_length(self) -> float:
        """The natural length (um) the planners and guards are told: ``belief``'s, else the wire's."""
        return self.belief.natural_length or self.wire.natural_length

    def __post_init__(self):
        fd = float(np.linalg.norm(self.follower.desired_force_mN))
        f0 = float(np.linalg.norm(self.follower.initial_force_mN))
        if fd == 0:
            raise ConfigError(f"{self.name}.follower.desired_force_mN: must not be zero")
        if fd >= self.max_force_mN:
            raise ConfigError(f"{self.name}.follower.desired_force_mN: magnitude {fd:.1f} mN is not "
                              f"below max_force_mN {self.max_force_mN}")
        if f0 == 0:
            raise ConfigError(f"{self.name}.follower.initial_force_mN: must not be zero "
                              "(a slack wire does not fix the follower's start)")
        if self.follower.initial_slack_um >= self.wire.natural_length:
            raise ConfigError(f"{self.name}.follower.initial_slack_um: must be below the natural length")
        if f0 >= self.max_force_mN:
            raise ConfigError(f"{self.name}.follower.initial_force_mN: magnitude {f0:.1f} mN is not "
                              f"below max_force_mN {self.max_force_mN}")
        # Bounds on what sizes an episode or its arithmetic (comanip.config says why each).
        from dataclasses import fields
        from comanip.config import MAX_STEPS, SCENARIO_POSITION_LIMIT_UM, STIFFNESS_RANGE
        if self.max_steps > MAX_STEPS:
            raise ConfigError(f"{self.name}.max_steps: at most {MAX_STEPS:,} (an episode's log is about 3.2 KB "
                              f"a step: at most about 650 MB), got {self.max_steps:,}")
        for fault in fields(self.faults):
            value = getattr(self.faults, fault.name)
            if isinstance(value, int) and not isinstance(value, bool) and value > MAX_STEPS:
                raise ConfigError(f"{self.name}.faults.{fault.name}: at most {MAX_STEPS:,} steps (the longest "
                                  f"episode), got {value:,}")
        lo, hi = STIFFNESS_RANGE
        if not lo <= self.wire.stiffness <= hi:
            raise ConfigError(f"{self.name}.wire.stiffness: must be within [{lo:g}, {hi:g}] mN/um, "
                              f"got {self.wire.stiffness:g}")
        limit = SCENARIO_POSITION_LIMIT_UM
        for key, vec in (("leader.start_um", self.leader.start_um), ("leader.goal_um", self.leader.goal_um),
                         ("follower.frame_offset_um", self.follower.frame_offset_um)):
            if max(abs(v) for v in vec) > limit:
                raise ConfigError(f"{self.name}.{key}: must be within {limit:g} um per axis, got {list(vec)}")
        travel = self.stage.travel_um             # the leader's stage has its zero at the world's
        for key, vec in (("leader.start_um", self.leader.start_um), ("leader.goal_um", self.leader.goal_um)):
            if self.leader.arm is None and max(abs(v) for v in vec) > travel:
                raise ConfigError(f"{self.name}.{key}: {list(vec)} um is beyond the stage's travel "
                                  f"(stage.travel_um: {travel:g} um either way of its zero, per axis)")
        length = self.wire.natural_length + f0 / self.wire.stiffness
        if length > limit:
            raise ConfigError(f"{self.name}.follower.initial_force_mN: stretches the wire to {length:g} um "
                              f"(natural_length + |F| / stiffness), beyond {limit:g} um")

    def to_dict(self) -> dict:
        return record_to_dict(self)

    def with_overrides(self, **dotted: Any) -> "Scenario":
        """A copy with ``sensor.noise_mN=2`` style overrides, validated like a file."""
        data = self.to_dict()
        for key, value in dotted.items():
            node = data
            parts = key.split(".")
            for part in parts[:-1]:
                if not isinstance(node.get(part), dict):
                    raise ConfigError(f"{key}: no table {part!r} in a scenario")
                node = node[part]
            if parts[-1] not in node:
                raise ConfigError(f"{key}: unknown key {parts[-1]!r}")
            node[parts[-1]] = value
        return scenario_from_dict(data, where=data.get("name", "scenario"))


def scenario_from_dict(data: Mapping[str, Any], where: str = "scenario") -> Scenario:
    """Build and validate a :class:`Scenario` from nested mappings."""
    return build(Scenario, data, where)


def scenario_names() -> list[str]:
    """The names of the scenarios shipped with comanip."""
    return sorted(p.name[:-5] for p in resources.files(__name__).iterdir() if p.name.endswith(".toml"))


def _unknown(name: str) -> ConfigError:
    from comanip.config import show
    return ConfigError(f"unknown scenario {show(name)} (shipped: {', '.join(scenario_names())})")


def scenario_text(name: str) -> str:
    """The TOML text of the shipped scenario ``name``, comments and all (a start for one's own)."""
    if name not in scenario_names():
        raise _unknown(name)
    return resources.files(__name__).joinpath(f"{name}.toml").read_text(encoding="utf-8")


def as_scenario(scenario: Scenario | str | Path) -> Scenario:
    """A :class:`Scenario` as it is, or :func:`load_scenario` of a name or path."""
    return scenario if isinstance(scenario, Scenario) else load_scenario(scenario)


def load_scenario(name_or_path: str | Path) -> Scenario:
    """A shipped scenario by name (``"paper"``) or any scenario file by path.

    Anything that cannot be read as a scenario (a missing, empty, binary or non-UTF-8 file,
    a folder, TOML nested too deeply) is a one-line :class:`ConfigError`.
    """
    text = str(name_or_path)
    if isinstance(name_or_path, Path) or text.endswith(".toml") or "/" in text:
        path = Path(text)
        data = load_toml(path)
        if not data:
            raise ConfigError(f"{path}: empty (a scenario needs at least [wire], [leader] and [follower])")
        data.setdefault("name", path.stem)
        return scenario_from_dict(data, where=path.stem)
    if text not in scenario_names():
        if Path(text).is_file():          # a file of any name, read as TOML
            return load_scenario(Path(text))
        raise _unknown(text)
    res = resources.files(__name__).joinpath(f"{text}.toml")
    with resources.as_file(res) as path:
        data = load_toml(path)
    data.setdefault("name", text)
    return scenario_from_dict(data, where=text)
