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

__all__ = ["Scenario", "load_scenario", "scenario_names", "scenario_from_dict", "ConfigError"]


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


@dataclass(frozen=True, kw_only=True)
class SensorSpec:
    noise_mN: float = field(0.05, check="nonneg", doc="Gaussian noise per axis per sample")
    quantum_mN: float = field(0.0, check="nonneg", doc="count size; 7.8125 for a Nano-43")
    bias_mN: tuple = field((0.0, 0.0, 0.0), check="vec3")
    averaging: int = field(1, check="int_positive", doc="samples averaged per reading")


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
