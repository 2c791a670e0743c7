"""The views on a layout with obstacles: specs and spaces state the obstacle parts' true
shapes in dict and flat modes, the collision split reaches every view, and the SARL
networks take the obstacle rows (an open-world model runs on a site unchanged)."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from pettingzoo.test import api_test, parallel_api_test
from torchrl.envs.utils import check_env_specs

import casn_marl
from casn_marl.gym_env import ENV_ID
from casn_marl.metrics import COLLISION_KEYS, EPISODE_KEYS
from casn_marl.models import SARLValueNet, make_categorical_actor, make_value_module
from casn_marl.observations import robot_flat_dim, robot_part_shapes
from casn_marl.pettingzoo_env import ROBOT
from casn_marl.torchrl import CASNEnv

VIEWS = ["segments", "lidar", "both", "none"]


@pytest.mark.parametrize("view", VIEWS)
@pytest.mark.parametrize("mode", ["dict", "flat"])
def test_torchrl_specs_on_a_corridor(view, mode):
    env = CASNEnv(3, n_humans=4, layout="corridor", robot_obstacle_view=view,
                  observation_mode=mode, seed=0)  # fmt: skip
    check_env_specs(env)
    obs = env.observation_spec["robot", "observation"]
    shapes = robot_part_shapes(env.config, obstacles=True)
    if mode == "flat":
        assert obs.shape == (3, 1, robot_flat_dim(env.config, obstacles=True))
    else:
        assert set(obs.keys()) == set(shapes)
        for name, shape in shapes.items():
            assert obs[name].shape == (3, 1, *shape), name
    info = env.observation_spec["robot", "info"]
    assert all(k in info.keys() for k in COLLISION_KEYS)


def test_the_flat_observation_is_the_dict_parts_in_order():
    kw = dict(n_humans=4, layout="site", robot_obstacle_view="both", seed=5)
    flat = CASNEnv(2, observation_mode="flat", **kw).reset()["robot", "observation"]
    parts = CASNEnv(2, **kw).reset()["robot", "observation"]
    order = robot_part_shapes(CASNEnv(2, **kw).config, obstacles=True, equipment=2)
    assert list(order)[3:] == ["obstacles", "obstacle_mask", "lidar", "equipment", "equipment_mask"]
    pieces = [parts[k].reshape(2, 1, -1).to(flat.dtype) for k in order]
    assert torch.equal(flat, torch.cat(pieces, -1))


def test_open_world_specs_have_no_obstacle_part():
    env = CASNEnv(2, n_humans=4, seed=0)
    keys = set(env.observation_spec["robot", "observation"].keys())
    assert keys == {"robot_state", "workers", "worker_mask"}


def test_an_obstacle_collision_reaches_the_torchrl_episode_entries():
    env = CASNEnv(2, n_humans=0, layout="corridor", robot_action="continuous", seed=0)
    env.reset()
    env.world.robot_position[:] = torch.tensor([[-0.8, 0.0], [0.0, 0.0]])
    td = env.full_action_spec.zero()
    td["robot", "action"][0, 0] = torch.tensor([-1.0, 0.0])
    out = env.step(td)["next", "robot"]
    assert set(EPISODE_KEYS) == set(out["episode"].keys())
    assert out["info", "collision_obstacle"][:, 0].tolist() == [True, False]
    assert out["episode", "collision_obstacle"][:, 0].tolist() == [True, False]
    assert not out["episode", "collision_worker"].any()


@pytest.mark.parametrize("mode", ["dict", "flat"])
def test_pettingzoo_api_on_a_corridor(mode):
    parallel_api_test(
        casn_marl.parallel_env(n_humans=3, layout="corridor", observation_mode=mode),
        num_cycles=40,
    )
    api_test(casn_marl.env(n_humans=3, layout="corridor", observation_mode=mode), num_cycles=30)


def test_pettingzoo_observations_and_infos_on_a_site():
    env = casn_marl.parallel_env(n_humans=3, layout="site", robot_obstacle_view="both")
    obs, infos = env.reset(seed=3)
    space = env.observation_space(ROBOT)
    assert space["obstacles"].shape == (8, 11) and space["lidar"].shape == (16,)
    assert space.contains(obs[ROBOT])
    assert obs[ROBOT]["obstacle_mask"].dtype == np.int8
    assert not any(infos[ROBOT][k] for k in COLLISION_KEYS)
    _, _, _, _, infos = env.step({a: env.action_space(a).sample() for a in env.agents})
    assert all(k in infos[ROBOT] for k in COLLISION_KEYS)


def test_gymnasium_checks_a_corridor():
    check_env(gymnasium.make(ENV_ID, layout="corridor", n_humans=3).unwrapped)


def test_an_open_world_model_runs_on_a_site_and_sees_the_obstacle_rows():
    env = CASNEnv(2, n_humans=4, layout="corridor", seed=1)
    td = env.reset()
    net = SARLValueNet()
    value = make_value_module(net)
    with_rows = value(td.clone())["robot", "state_value"]
    obs = td["robot", "observation"]
    direct = net(obs["robot_state"], obs["workers"], obs["worker_mask"], obs["obstacles"],
                 obs["obstacle_mask"])  # fmt: skip
    without = net(obs["robot_state"], obs["workers"], obs["worker_mask"])
    assert torch.equal(with_rows, direct) and not torch.equal(with_rows, without)
    # the same as the obstacle rows given as extra worker rows
    rows = torch.cat([obs["workers"], obs["obstacles"]], -2)
    mask = torch.cat([obs["worker_mask"], obs["obstacle_mask"]], -1)
    assert torch.equal(direct, net(obs["robot_state"], rows, mask))
    # an actor too, and the open world's modules are unchanged
    actor = make_categorical_actor(env.full_action_spec_unbatched)
    assert actor(td.clone())["robot", "action"].shape == (2, 1)
    open_td = CASNEnv(2, n_humans=4, seed=1).reset()
    assert value(open_td)["robot", "state_value"].shape == (2, 1, 1)


def test_a_checkpoint_from_before_the_collision_split_still_loads():
    env = CASNEnv(3, n_humans=3, seed=0)
    env.rollout(30, break_when_any_done=False)
    state = env.state_dict()
    for part in ("info", "episode"):
        for key in COLLISION_KEYS:
            state["last_step"][part].pop(key)
    resumed = CASNEnv(3, n_humans=3, seed=0)
    resumed.load_state_dict(state)
    info = resumed.reset()["robot", "info"]
    # the repeated last output: every collision then was a worker's
    assert torch.equal(info["collision_worker"], info["collision"])
    assert not info["collision_obstacle"].any() and not info["collision_equipment"].any()


def test_the_worker_group_keeps_its_own_collision_worker_event():
    env = CASNEnv(2, n_humans=3, workers_as_agents=True, info_dtype=torch.float32, seed=0)
    check_env_specs(env)
    td = env.rollout(20, break_when_any_done=False)
    info = td["next", "worker", "info"]
    robot = set(td["next", "robot", "info"].keys())
    own = {"at_goal", "arrived", "collision_worker", "collision_robot", "ended"}
    # the robot's infos, with the worker's own collision_worker in place of the robot's
    assert set(info.keys()) == robot | own
    assert {"collision_obstacle", "collision_equipment"} <= set(info.keys())
    assert info["collision_worker"].shape == (2, 20, 3)
    # two workers overlapping, the robot far from them: theirs, not the robot's
    env.reset()
    world = env.world
    world.position[0, 1] = world.position[0, 0] + 0.05
    world.robot_position[0] = world.position[0, 0] + 20.0
    out = env.step(env.full_action_spec.zero())["next"]
    assert out["worker", "info", "collision_worker"][0, :2].tolist() == [1.0, 1.0]
    assert not out["robot", "info", "collision_worker"][0].any()
