"""Client code runs on the envs unmodified (issue #12, continued): CleanRL with only the
env id changed, float infos and a global state in the PettingZoo view, CrowdNav's
"mixed" scenario, a float64 PettingZoo world."""

from __future__ import annotations

import gymnasium
import numpy as np
import torch

from casn_marl.gym_env import ENV_ID, FLAT_ENV_ID

FAST = "linear"  # a cheap human policy where the test is not about the crowd's motion
SHORT = dict(time_limit=3.0)  # 8 steps an episode


# -- CleanRL: only the env id changes ------------------------------------------------------
def _make_env(env_id, idx, capture_video=False, run_name=""):
    """CleanRL ppo.py's ``make_env``, as it is written there (no casn-marl keyword)."""

    def thunk():
        env = gymnasium.make(env_id, render_mode="rgb_array" if capture_video else None)
        return gymnasium.wrappers.RecordEpisodeStatistics(env)

    return thunk


def test_cleanrl_sync_vector_env_runs_on_the_flat_id_alone():
    envs = gymnasium.vector.SyncVectorEnv([_make_env(FLAT_ENV_ID, i) for i in range(2)])
    assert isinstance(envs.single_action_space, gymnasium.spaces.Discrete)  # ppo.py asserts
    space = envs.single_observation_space
    assert isinstance(space, gymnasium.spaces.Box) and space.dtype == np.float32
    assert space.shape == (6 + 5 * 12,)  # 1-D: np.array(shape).prod() is the MLP's input
    n_obs = int(np.array(space.shape).prod())
    net = torch.nn.Linear(n_obs, envs.single_action_space.n)
    obs, _ = envs.reset(seed=1)
    assert obs.shape == (2, n_obs) and obs.dtype == np.float32
    actions = net(torch.as_tensor(obs)).argmax(-1).numpy()
    obs, reward, terminated, truncated, infos = envs.step(actions)
    assert obs.shape == (2, n_obs) and reward.shape == terminated.shape == (2,)
    assert [e.unwrapped.episode_seed for e in envs.envs] == [1, 2]
    envs.close()
    # The flat id is the plain id with observation_mode="flat"; the keyword still works.
    plain = gymnasium.make(ENV_ID, observation_mode="flat").reset(seed=4)[0]
    flat = gymnasium.make(FLAT_ENV_ID).reset(seed=4)[0]
    np.testing.assert_array_equal(plain, flat)
    assert isinstance(gymnasium.make(FLAT_ENV_ID, observation_mode="dict").observation_space,
                      gymnasium.spaces.Dict)  # fmt: skip
    assert isinstance(gymnasium.make(ENV_ID).observation_space, gymnasium.spaces.Dict)
