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


def _open_then(layout: str, replay: float):
    from casn_marl.curriculum import DensityCurriculum

    stages = [{"name": x, "layout": x, "n_humans": 4} for x in ("open", layout)]
    return DensityCurriculum.from_dict(
        {"defaults": {"max_frames": 1, "replay": replay}, "stage": stages}, max_humans=4
    )


@pytest.mark.parametrize("layout", ["room", "site"])
def test_the_human_policy_module_sees_each_envs_own_obstacles_and_vehicles(layout):
    """Chained after a robot policy, the module reproduces the scripted env on a stage
    whose layout is not the config's (open): it reads each env's obstacles and vehicles
    from the world, as the world's own policy call does."""
    kw = dict(n_humans=4, max_humans=4, seed=3, robot_action="continuous", layout="open")
    scripted = CASNEnv(8, curriculum=_open_then(layout, 0.5), **kw)
    marl = CASNEnv(8, curriculum=_open_then(layout, 0.5), workers_as_agents=True,
                   episode_end="robot", worker_reward="goal", **kw)  # fmt: skip
    for env in (scripted, marl):
        env.set_curriculum_stage(1)
    east = torch.tensor([0.3, 0.4]).expand(8, 1, 2).clone()
    a, m = scripted.reset(), marl.reset()
    assert set(scripted.episode_layouts) == {"open", layout}
    module = marl.human_policy_module()
    for _ in range(12):
        a["robot", "action"], m["robot", "action"] = east, east
        a, m = scripted.step(a)["next"], marl.step(module(m))["next"]
        assert torch.equal(scripted.world.position, marl.world.position)
    assert bool(marl.world.velocity.abs().sum() > 0)
    with pytest.raises(ValueError, match="human_policy_module: on a site"):
        module(m[:4])


def _stages(first: str, second: str):
    from casn_marl.curriculum import DensityCurriculum

    stages = [{"name": x, "layout": x, "n_humans": 3} for x in (first, second)]
    return DensityCurriculum.from_dict(
        {"defaults": {"max_frames": 1, "replay": 0.0}, "stage": stages}, max_humans=10
    )


@pytest.mark.parametrize("first", ["open", "corridor"])
def test_specs_fit_a_later_site_stage_from_the_start(first):
    """A curriculum whose config layout and first stage have fewer obstacles and vehicles
    than its later ``site`` stage: the specs are the site's from the start (the world knows
    every stage's layout), constant across the stages, and the site envs fill them."""
    env = CASNEnv(4, seed=0, curriculum=_stages(first, "site"), layout=first)
    site = CASNEnv(4, n_humans=3, seed=0, layout="site")
    specs = env.observation_spec.clone()
    for key in ("obstacles", "obstacle_mask", "equipment", "equipment_mask"):
        want = site.observation_spec["robot", "observation", key].shape
        assert env.observation_spec["robot", "observation", key].shape == want, key
    assert env.world.equipment_radius.shape == site.world.equipment_radius.shape
    check_env_specs(env)
    td = env.reset()
    assert not td["robot", "observation", "equipment_mask"].any()  # no vehicle in stage 0
    env.set_curriculum_stage(1)
    td = env.reset()
    assert env.episode_layouts == ["site"] * 4 and env.observation_spec == specs
    assert td["robot", "observation", "equipment_mask"].all()
    assert td["robot", "observation", "obstacle_mask"].any()
    for _ in range(3):
        td = env.rand_step(td)["next"]
        assert env.observation_spec.is_in(td.select(*env.observation_spec.keys(True, True)))
    check_env_specs(env)


def test_the_worker_group_reports_its_own_collisions_with_vehicles():
    """``("worker", "info", "collision_equipment")`` is each worker's own hit by a vehicle
    (its progress reward pays for it), not the robot's."""
    env = CASNEnv(2, n_humans=2, workers_as_agents=True, info_dtype=torch.float32, seed=0,
                  layout="site", human_policy=None)  # fmt: skip
    check_env_specs(env)
    env.reset()
    world = env.world
    centre, radius = world.equipment_position[0, 0], float(world.equipment_radius[0, 0])
    away = world.equipment_velocity[0, 0] / world.equipment_velocity[0, 0].norm()  # ahead
    world.position[0, 0] = centre + away * (radius + float(world.radius[0, 0]) + 0.1)
    td = env.full_action_spec.zero()
    td["worker", "action"][0, 0] = -away  # into the vehicle within the step
    out = env.step(td)["next"]
    hit = out["worker", "info", "collision_equipment"]
    assert hit.tolist() == [[1.0, 0.0], [0.0, 0.0]]
    assert not out["robot", "info", "collision_equipment"].any()
    assert out["worker", "reward"][0, 0, 0] < -0.5  # the penalty (-1) outweighs the rest
