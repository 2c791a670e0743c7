"""Moving equipment in the views: specs and spaces of its rows in dict and flat modes, its
info and episode keys, and the SARL networks taking its rows."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from casn_marl import parallel_env
from casn_marl.metrics import EQUIPMENT_EPISODE_KEYS, STEP_INFO_KEYS
from casn_marl.observations import robot_flat_dim
from casn_marl.world.equipment import EQUIPMENT_INFO_KEYS


@pytest.mark.parametrize("mode", ["dict", "flat"])
def test_casn_env_specs_state_the_equipment_rows(mode):
    from torchrl.envs.utils import check_env_specs

    from casn_marl.torchrl import CASNEnv

    env = CASNEnv(2, n_humans=3, layout="site", observation_mode=mode, seed=0)
    check_env_specs(env)
    td = env.rollout(3)
    obs = td["next", "robot", "observation"]
    if mode == "dict":
        assert obs["equipment"].shape == (2, 3, 1, 2, 11)
        assert obs["equipment_mask"].all()
    else:
        with_vehicles = robot_flat_dim(env.config, True, 2)
        assert obs.shape[-1] == with_vehicles == robot_flat_dim(env.config, True) + 2 * 12
    for key in EQUIPMENT_INFO_KEYS:
        assert td["next", "robot", "info", key].shape == (2, 3, 1)
    for key in EQUIPMENT_EPISODE_KEYS:
        assert td["next", "robot", "episode", key].shape == (2, 3, 1)
    open_env = CASNEnv(2, n_humans=3, observation_mode=mode, seed=0)
    keys = open_env.observation_spec.keys(True, True)
    assert not any("equipment" in str(k) for k in keys if "observation" in k)
    assert ("robot", "info", "collision_equipment") in keys
    assert ("robot", "episode", "violation_steps_equipment") not in keys


@pytest.mark.parametrize("mode", ["dict", "flat"])
def test_pettingzoo_spaces_hold_the_equipment_rows_and_infos(mode):
    env = parallel_env(n_humans=3, layout="site", observation_mode=mode)
    obs, infos = env.reset(seed=3)
    robot = env.possible_agents[0]
    space = env.observation_space(robot)
    assert space.contains(obs[robot])
    if mode == "dict":
        assert obs[robot]["equipment"].shape == (2, 11)
        assert obs[robot]["equipment_mask"].tolist() == [1, 1]
    for _ in range(5):
        obs, _, _, _, infos = env.step({a: env.action_space(a).sample() for a in env.agents})
        if robot in obs:
            assert space.contains(obs[robot])
    info = infos[robot]
    assert isinstance(info["collision_equipment"], np.bool_)
    assert set(EQUIPMENT_INFO_KEYS) <= set(info) and set(EQUIPMENT_INFO_KEYS) <= set(STEP_INFO_KEYS)


def test_sarl_networks_pool_the_equipment_rows_with_the_workers():
    from casn_marl import CrowdWorld
    from casn_marl.algorithms.sarl import evaluate_value, sarl_lookahead
    from casn_marl.models import SARLValueNet, make_value_module, merge_rows, network_keys

    world = CrowdWorld(batch_size=2, n_humans=4, layout="site")
    world.reset(torch.tensor([0, 1]))
    obs = world.robot_observation()
    assert ("robot", "observation", "equipment_mask") in network_keys()
    args = [obs[k[-1]] for k in network_keys()]  # every row group of the site
    rows, mask = merge_rows(*args[1:])
    k = obs["workers"].shape[-1]
    assert rows.shape == (2, 4 + obs["obstacles"].shape[1] + 2, k) and mask[:, -2:].all()
    torch.manual_seed(0)
    net = SARLValueNet()
    value = evaluate_value(net, obs)
    torch.testing.assert_close(evaluate_value(make_value_module(net), obs), value)
    # the vehicles' rows are pooled: moving them changes the value
    moved = dict(obs, equipment=obs["equipment"] + 1.0)
    assert not torch.allclose(evaluate_value(net, moved), value)
    without = {k: v for k, v in obs.items() if not k.startswith("equipment")}
    assert not torch.allclose(evaluate_value(net, without), value)
    # the lookahead scores the vehicles' zone in its reward
    result = sarl_lookahead(world, net)
    assert result.action.shape == (2,)
