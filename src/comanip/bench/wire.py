"""The physical wire of the bench: a tension-only spring (``comanip.wire`` is its law)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from comanip.wire import tension, wire_vector

__all__ = ["Wire"]


@dataclass(frozen=True)
class Wire:
    """A thin elastic wire: stiffness in mN/um, natural length in um."""

    stiffness: float
    natural_length: float

    def __post_init__(self):
        if not (np.isfinite(self.stiffness) and self.stiffness > 0):
            raise ValueError(f"wire stiffness must be finite and > 0 mN/um, got {self.stiffness}")
        if not (np.isfinite(self.natural_length) and self.natural_length > 0):
            raise ValueError(f"wire natural_length must be finite and > 0 um, got {self.natural_length}")

    def force_on_follower(self, leader_um: np.ndarray, follower_um: np.ndarray) -> np.ndarray:
        """The pull (mN) of the wire on the follower's gripper; minus it is the pull on the leader's."""
        return tension(np.asarray(leader_um) - np.asarray(follower_um), self.stiffness, self.natural_length)

    def follower_position_for(self, leader_um: np.ndarray, force_on_follower_mN: np.ndarray) -> np.ndarray:
        """Where the follower's gripper is (um) when the wire pulls it with this force."""
        f = np.asarray(force_on_follower_mN, float)
        if not np.linalg.norm(f) > 0:
            raise ValueError("an initial force of zero does not fix the follower's position")
        return np.asarray(leader_um, float) - wire_vector(f, self.stiffness, self.natural_length)
