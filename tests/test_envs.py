"""The Gymnasium environment: the follower's seat on the same episode loop as run_episode."""

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")                 # the 'gym' extra

from comanip.envs import FollowerEnv                     # noqa: E402
from comanip.episode import make_follower, run_episode  # noqa: E402
from comanip.scenarios import load_scenario              # noqa: E402


# The checker advises a [-1, 1] action space and a bounded observation; here the action is
# in um (the follower's increment, as the planners') and forces and positions are unbounded.
@pytest.mark.filterwarnings("ignore:.*(normalized space|Box observation space):UserWarning")
def test_gymnasiums_own_checker_passes():
    from gymnasium.utils.env_checker import check_env
    check_env(FollowerEnv(), skip_render_check=True)


@pytest.mark.parametrize("guard", [False, True])
def test_the_papers_follower_through_the_env_is_run_episode(guard):
    # the follower planner as the policy: each step it sees only the observation
    scenario = load_scenario("paper")
    ref = run_episode(scenario, seed=3, guard=guard)
    env = FollowerEnv(scenario, guard=guard, max_steps=ref.n_steps, settle_window=10_000)
    policy = make_follower(scenario)
    obs, info = env.reset(seed=3)
    np.testing.assert_array_equal(obs[6:9], scenario.follower.desired_force_mN)
    assert obs[9] == 1.0
    rewards, ended = [], False
    while not ended:
        obs, reward, terminated, truncated, info = env.step(policy.step(obs[:3], obs[3:6]))
        rewards.append(reward)
        ended = terminated or truncated
    assert truncated and not terminated and env.result is not None
    log = env.result.log
    for col in ("x_a", "x_b", "force_b", "force_b_meas", "step_a", "step_b"):
        np.testing.assert_array_equal(log[col], ref.log[col], err_msg=col)
    want = -np.linalg.norm(ref.log["force_b"][1:] - scenario.follower.desired_force_mN, axis=1) \
        / np.linalg.norm(scenario.follower.desired_force_mN)
    np.testing.assert_allclose(rewards[:-1], want, rtol=1e-12)


def test_a_step_past_the_limit_ends_the_episode_with_the_penalty():
    env = FollowerEnv()
    obs, _ = env.reset(seed=0)
    away = -obs[:3] / np.linalg.norm(obs[:3]) * 10.0      # 10 um straight away from the leader
    _, reward, terminated, truncated, info = env.step(away)
    assert info["over_limit"] and terminated and not truncated
    assert reward < -10.0                                 # the force error plus limit_penalty
    assert env.result is not None and env.result.n_steps == 1
    with pytest.raises(RuntimeError, match="before reset"):
        env.step(np.zeros(3))


def test_actions_are_capped_and_refused_when_not_finite():
    env = FollowerEnv(max_steps=3)
    env.reset(seed=1)
    env.step(np.array([100.0, 0.0, 0.0]))                 # scaled to max_step_um = 10 um
    with pytest.raises(ValueError, match="3 finite increments"):
        env.step(np.array([np.nan, 0.0, 0.0]))
    env.close()
    assert FollowerEnv(max_steps=2).reset(seed=5)[1] == {"k": 0, "seed": 5}


def test_the_first_episode_is_the_scenarios_seed_and_later_ones_are_seeded_from_it():
    a, b = FollowerEnv(), FollowerEnv()
    seeds_a = [a.reset()[1]["seed"] for _ in range(3)]
    seeds_b = [b.reset()[1]["seed"] for _ in range(3)]
    assert seeds_a[0] == load_scenario("paper").seed and seeds_a == seeds_b
    assert len(set(seeds_a)) == 3


def test_a_learned_follower_that_settles_the_force_is_scored_as_the_planners_are():
    scenario = load_scenario("paper")
    env, policy = FollowerEnv(scenario), make_follower(scenario)
    obs, _ = env.reset(seed=3)
    terminated = truncated = False
    while not (terminated or truncated):
        obs, _, terminated, truncated, _ = env.step(policy.step(obs[:3], obs[3:6]))
    m = env.result.metrics
    assert terminated and m["success"] == 1.0 and not np.isnan(m["done_step"])
    assert m["final_force_error_mN"] < 10.0 and m["final_position_error_um"] < 1.0


def test_a_dropout_shows_as_an_invalid_reading_and_the_guard_holds_a_nan_action():
    env = FollowerEnv("fault-dropout", guard=True, max_steps=80)
    obs, _ = env.reset()
    invalid = 0
    terminated = truncated = False
    while not (terminated or truncated):
        assert env.observation_space.contains(obs)
        invalid += obs[9] == 0.0
        action = np.full(3, np.nan) if obs[9] == 0.0 else 0.02 * (obs[6:9] - obs[:3])
        obs, reward, terminated, truncated, info = env.step(action)
        assert np.isfinite(reward)
    assert invalid >= 1
    assert env.result.log["guard_hold"].sum() >= invalid   # each invalid reading held by the guard


def test_gymnasium_makes_the_environment_by_its_id():
    from comanip.envs import ENV_ID
    env = gym.make(ENV_ID, scenario="paper-nano43")
    assert env.spec.id == ENV_ID and env.unwrapped.scenario.name == "paper-nano43"
    obs, _ = env.reset(seed=3)
    assert obs.shape == (10,)
    env.close()
