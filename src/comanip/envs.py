"""A Gymnasium environment for learned followers: the follower's seat on the simulated bench.

:class:`FollowerEnv` is a thin adapter over :func:`comanip.episode.episode_loop`, the loop
``run_episode`` runs: the same bench, sensor model, faults, leader and guard; only the
follower's steps come from the agent. The agent sees what the paper's follower sees and
nothing else:

- observation (10,): its own sensor's force reading (mN, the wire's pull on its gripper), its
  own stage's read-back position (um, its own frame), the desired force (mN), and 1.0 when
  the reading is a number (0.0, with the force zeroed, when the sensor gave none: a dropout);
- action (3,): the follower's increment (um); one longer than the scenario's
  ``follower.max_step_um`` is scaled to it (eq. 5's cap), and the guard, if on, filters it
  (a non-finite action then becomes a zero step; without a guard it is refused).

Reward per step: ``-|F - F_d| / |F_d|`` on the true force, and ``-limit_penalty`` more on a
step whose true force passes ``max_force`` (which ends the episode). The episode ends
(``terminated``) when the leader is done and the true force has stayed within ``tolerance``
of the desired force for ``settle_window`` steps, on a force above the limit, or on a
latched guard; it is cut (``truncated``) at the scenario's ``max_steps``. After an episode,
:attr:`FollowerEnv.result` is its :class:`~comanip.episode.EpisodeResult` (log arrays and
metrics computed as for every other method; the learned follower counts as done while the
true force is within ``tolerance`` of the desired one).

Randomness: ``reset(seed=...)`` seeds the episode (the bench's noise and faults) and the
environment's generator; without a seed the first episode uses the scenario's seed (which
also seeds the generator), and later ones draw their seeds from the generator: the same
sequence of episodes for the same scenario. The extra 'gym' (``pip install -e '.[gym]'`` in a checkout).
"""

from __future__ import annotations

import numpy as np

try:
    import gymnasium as gym
    from gymnasium import spaces
except ImportError:  # pragma: no cover - depends on the install
    raise ImportError("comanip.envs needs gymnasium: install the extra 'gym' (pip install -e '.[gym]' in a checkout)") from None

from comanip.episode import EpisodeResult, ExternalFollower, episode_loop
from comanip.scenarios import Scenario, as_scenario

__all__ = ["FollowerEnv"]


class FollowerEnv(gym.Env):
    """The follower's seat: observation (10,) = own force (mN), own position (um), desired
    force (mN), reading valid (1/0); action (3,) = increment (um). See the module docstring."""

    metadata = {"render_modes": []}

    def __init__(self, scenario: Scenario | str = "paper", leader_method: str = "proposed", params=None,
                 guard: bool | dict = False, max_steps: int | None = None, settle_window: int = 20,
                 tolerance: float = 0.1, limit_penalty: float = 10.0):
        self.scenario = as_scenario(scenario)
        self.leader_method = leader_method
        self.params, self.guard = params, guard
        self.max_steps = self.scenario.max_steps if max_steps is None else int(max_steps)
        if self.max_steps < 1:
            raise ValueError(f"max_steps must be >= 1, got {max_steps!r}")
        if int(settle_window) < 1:
            raise ValueError(f"settle_window must be >= 1 step, got {settle_window!r}")
        if not 0 < float(tolerance) < 1:
            raise ValueError(f"tolerance must be a fraction in (0, 1), got {tolerance!r}")
        self.settle_window, self.tolerance = int(settle_window), float(tolerance)
        self.limit_penalty = float(limit_penalty)
        s = self.scenario
        self._desired = np.asarray(s.follower.desired_force_mN, float)
        self._max_step = float(s.follower.max_step_um)
        low = np.full(10, -np.inf)
        high = np.full(10, np.inf)
        low[9], high[9] = 0.0, 1.0
        self.observation_space = spaces.Box(low, high, shape=(10,), dtype=np.float64)
        self.action_space = spaces.Box(-self._max_step, self._max_step, shape=(3,), dtype=np.float64)
        self._loop = None
        self._follower: ExternalFollower | None = None
        self._seen = None
        self._settled = 0
        self.result: EpisodeResult | None = None

    def _observation(self, seen: dict) -> np.ndarray:
        f = np.asarray(seen["force_mN"], float)
        valid = bool(np.isfinite(f).all())
        return np.concatenate([f if valid else np.zeros(3), seen["position_um"], self._desired,
                               [1.0 if valid else 0.0]]).astype(np.float64)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is None and self._follower is None:     # the first episode
            seed = self.scenario.seed           # everything random comes from the scenario
        super().reset(seed=seed)                # seeds np_random when a seed is given
        if self._loop is not None:
            self._loop.close()
        if seed is None:
            seed = int(self.np_random.integers(2**31 - 1))
        self._settled = 0
        self.result = None
        self._follower = ExternalFollower()
        # settle_steps = max_steps: the environment, not the loop, ends a done episode
        self._loop = episode_loop(self.scenario, self.leader_method, self.params, int(seed), self.max_steps,
                                  settle_steps=self.max_steps, guard=self.guard,
                                  external_follower=self._follower)
        self._seen = next(self._loop)
        return self._observation(self._seen), {"k": 0, "seed": int(seed)}

    def step(self, action):
        if self._loop is None:
            raise RuntimeError("FollowerEnv.step before reset (or after the episode ended)")
        a = np.asarray(action, dtype=float).reshape(3)
        if not np.isfinite(a).all():
            if not self.guard:
                raise ValueError(f"action: expected 3 finite increments (um), got {a.tolist()}")
        else:
            n = float(np.linalg.norm(a))
            if n > self._max_step:
                a = a * (self._max_step / n)
        true_force = np.asarray(self._seen["true_force_mN"], float)
        self._follower.done = self._within(true_force)
        try:
            seen = self._loop.send(a)
        except StopIteration as end:            # max_steps reached, or a latched guard
            self.result, self._loop = end.value, None
            stopped = bool(self.result.metrics.get("guard_stopped", 0.0))
            reward = self._reward(true_force)      # no reading follows the last move: the one before
            return self._observation(self._seen), reward, stopped, not stopped, \
                {"k": self._seen["k"], "guard_stopped": stopped}
        self._seen = seen
        f = np.asarray(seen["true_force_mN"], float)
        over = float(np.linalg.norm(f)) > self.scenario.max_force_mN
        within = self._within(f)
        self._settled = self._settled + 1 if within else 0
        done = over or (seen["leader_done"] and self._settled >= self.settle_window)
        info = {"k": seen["k"], "true_force_mN": f, "leader_done": seen["leader_done"], "over_limit": over}
        if done:
            self._finish()
        return self._observation(seen), self._reward(f) - (self.limit_penalty if over else 0.0), done, False, info

    def _within(self, true_force: np.ndarray) -> bool:
        return float(np.linalg.norm(true_force - self._desired)) <= self.tolerance * float(np.linalg.norm(self._desired))

    def _reward(self, true_force: np.ndarray) -> float:
        return -float(np.linalg.norm(true_force - self._desired)) / float(np.linalg.norm(self._desired))

    def _finish(self) -> None:
        """End the episode here: the loop logs the steps so far and hands back its result."""
        loop, self._loop = self._loop, None
        try:
            loop.send(None)
        except StopIteration as end:
            self.result = end.value

    def close(self) -> None:
        if self._loop is not None:
            self._loop.close()
            self._loop = None



#: The id under which :class:`FollowerEnv` is registered with Gymnasium:
#: ``gymnasium.make("comanip/Follower-v0", scenario="paper-nano43")`` once ``comanip.envs`` is imported.
ENV_ID = "comanip/Follower-v0"
if ENV_ID not in gym.registry:
    gym.register(id=ENV_ID, entry_point="comanip.envs:FollowerEnv")
