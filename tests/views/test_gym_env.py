"""The Gymnasium single-agent view."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env, data_equivalence

import casn_marl
from casn_marl.gym_env import ENV_ID, CASNGymEnv, register_gym_env
from casn_marl.pettingzoo_env import ROBOT

pytestmark = pytest.mark.filterwarnings("ignore:.*Box observation space m")


def test_registered_on_import():
    assert ENV_ID in gymnasium.registry
    register_gym_env()  # a second registration is a no-op, not a warning or an error
    env = gymnasium.make(ENV_ID, n_humans=3, scenario="square_crossing")
    assert isinstance(env.unwrapped, CASNGymEnv)
    assert env.unwrapped.config.n_humans == 3
    observation, info = env.reset(seed=5)
    assert observation["workers"].shape == (3, 11)
    observation, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert isinstance(reward, float) and isinstance(terminated, bool)
    assert "min_separation" in info


@pytest.mark.parametrize("robot_action", ["discrete", "continuous"])
def test_check_env(robot_action):
    check_env(gymnasium.make(ENV_ID, robot_action=robot_action).unwrapped)


def test_rgb_array_render():
    env = gymnasium.make(ENV_ID, n_humans=2, render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3


def test_same_trajectory_as_the_parallel_view():
    single = CASNGymEnv(n_humans=4)
    multi = casn_marl.parallel_env(n_humans=4)
    obs_single, _ = single.reset(seed=42)
    obs_multi, _ = multi.reset(seed=42)
    assert data_equivalence(obs_single, obs_multi[ROBOT])
    rng = np.random.default_rng(0)
    done = False
    while not done:
        action = int(rng.integers(81))
        obs_single, reward, terminated, truncated, info = single.step(action)
        out = multi.step({ROBOT: action})
        assert data_equivalence(obs_single, out[0][ROBOT])
        assert reward == out[1][ROBOT] and data_equivalence(info, out[4][ROBOT])
        done = terminated or truncated
    assert multi.agents == []


def test_seeding():
    env = CASNGymEnv()
    env.reset(seed=1000)
    env.reset()
    assert env.episode_seed == 1000 + 2**32  # the seed's stream
    fresh = CASNGymEnv()
    fresh.reset()  # a base seed drawn from np_random
    assert fresh.episode_seed is not None


def test_needs_a_human_policy():
    with pytest.raises(ValueError, match="human_policy"):
        CASNGymEnv(human_policy=None)
    with pytest.raises(ValueError, match="nonsense"):
        gymnasium.make(ENV_ID, nonsense=1)
