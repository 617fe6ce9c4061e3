"""Named scenarios: typed, validated records loaded from TOML files.

Each ``*.toml`` file in this folder is one scenario, named by its stem; a path
to any other file works too. Every number is checked on load (an unknown key, a
negative stiffness, a NaN, a desired force above the force limit each get a one-
line :class:`~comanip.config.ConfigError` naming the key) and nothing runs before.

Units: um, mN, mN/um. Frames: the leader's goal is in the bench frame, whose
origin is the leader's start in the paper; the follower's stage reads positions
in a frame of its own (``follower.frame_offset_um``), to show it needs none of ours.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from comanip.config import ConfigError, build, field, load_toml, record_to_dict

__all__ = ["FaultSpec", "SensorSpec", "Scenario", "load_scenario", "scenario_names", "scenario_from_dict", "ConfigError"]


@dataclass(frozen=True, kw_only=True)
class WireSpec:
    stiffness: float = field(check="positive", unit="mN/um")
    natural_length: float = field(check="positive", unit="um")


@dataclass(frozen=True, kw_only=True)
class LeaderSpec:
    start_um: tuple = field((0.0, 0.0, 0.0), check="vec3")
    goal_um: tuple = field(check="vec3")
    max_step_um: float = field(5.0, check="positive")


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


def load_scenario(name_or_path: str | Path) -> Scenario:
    """A shipped scenario by name (``"paper"``) or any scenario file by path."""
    text = str(name_or_path)
    if text.endswith(".toml") or "/" in text:
        path = Path(text)
        data = load_toml(path)
        data.setdefault("name", path.stem)
        return scenario_from_dict(data, where=path.stem)
    res = resources.files(__name__).joinpath(f"{text}.toml")
    if not res.is_file():
        raise ConfigError(f"unknown scenario {text!r} (shipped: {', '.join(scenario_names())})")
    with resources.as_file(res) as path:
        data = load_toml(path)
    data.setdefault("name", text)
    return scenario_from_dict(data, where=text)
