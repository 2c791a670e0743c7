"""Every view takes the layout: ``parallel_env(layout=...)``, ``env(layout=...)``, the
Gymnasium ids' keyword and ``CASNEnv(layout=...)``, each checked by its framework's own
API test on the shipped sites, and a bad name or file refused naming ``layout``."""

from __future__ import annotations

import inspect

import gymnasium
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from pettingzoo.test import parallel_api_test
from site_helpers import in_regions
from torchrl.envs.utils import check_env_specs

import casn_marl
from casn_marl.gym_env import ENV_ID
from casn_marl.layouts import inside_obstacles, load_layout
from casn_marl.torchrl import CASNEnv

SITES = ("corridor", "room", "site")


def _check_placed(world, layout: str) -> None:
    """The robot of env 0 starts and aims in the layout's regions; no active worker
    starts inside an obstacle."""
    site = load_layout(layout)
    assert in_regions(site.robot_start, world.robot_position[0].tolist())
    assert in_regions(site.robot_goal, world.robot_goal[0].tolist())
    active = world.active[0]
    starts = world.position[0][active].double()
    assert not bool(inside_obstacles(site.polygons, starts).any())


def test_the_views_name_layout_in_their_signatures():
    for factory in (
        casn_marl.parallel_env,
        casn_marl.env,
        casn_marl.pettingzoo_env.CASNParallelEnv,
    ):
        assert inspect.signature(factory).parameters["layout"].default == "open"
    assert inspect.signature(CASNEnv.__init__).parameters["layout"].default == "open"
    gym_params = inspect.signature(casn_marl.gym_env.CASNGymEnv.__init__).parameters
    assert gym_params["layout"].default == "open"
    for doc in (casn_marl.pettingzoo_env.CASNParallelEnv.__doc__, CASNEnv.__doc__):
        assert "layout:" in doc


@pytest.mark.slow
@pytest.mark.parametrize("layout", SITES)
def test_parallel_env_on_a_site_passes_pettingzoos_api_test(layout):
    env = casn_marl.parallel_env(n_humans=4, layout=layout)
    assert env.config.layout == layout
    parallel_api_test(env, num_cycles=30)
    env.reset(seed=1000)
    _check_placed(env.world, layout)
    assert env._record.layout == layout
    # The AEC view takes it too.
    aec = casn_marl.env(n_humans=4, layout=layout)
    aec.reset(seed=3)
    assert aec.unwrapped.config.layout == layout


@pytest.mark.parametrize(
    "layout", ["corridor", *(pytest.param(x, marks=pytest.mark.slow) for x in ("room", "site"))]
)
def test_parallel_env_steps_on_a_site(layout):
    env = casn_marl.parallel_env(n_humans=5, layout=layout)
    env.reset(seed=1000)
    _check_placed(env.world, layout)
    for _ in range(5):
        if not env.agents:
            break
        env.step({a: env.action_space(a).sample() for a in env.agents if a == "robot_0"})
    assert env._record.layout == layout and len(env._record) > 1


@pytest.mark.slow
@pytest.mark.parametrize("layout", SITES)
def test_gym_env_on_a_site_passes_check_env(layout):
    env = gymnasium.make(ENV_ID, n_humans=4, layout=layout)
    assert env.unwrapped.config.layout == layout
    check_env(env.unwrapped)
    env.reset(seed=1000)
    _check_placed(env.unwrapped.world, layout)
    env.step(env.action_space.sample())


@pytest.mark.slow
@pytest.mark.parametrize("layout", SITES)
def test_casn_env_on_a_site_passes_check_env_specs(layout):
    env = CASNEnv(4, n_humans=5, seed=1000, layout=layout)
    assert env.config.layout == layout
    check_env_specs(env, seed=None)
    env.reset()
    _check_placed(env.world, layout)
    assert env.episode_layouts == [layout] * 4
    data = env.rollout(3, break_when_any_done=False)
    assert data.batch_size == torch.Size([4, 3])


def test_casn_env_takes_a_layout_file(tmp_path):
    """A layout file by path, as the shipped ones are read."""
    text = load_layout("corridor").source
    path = tmp_path / "my_corridor.toml"
    path.write_text(open(text).read().replace('name = "corridor"', 'name = "my_corridor"'))
    env = CASNEnv(2, n_humans=3, seed=5, layout=str(path))
    env.reset()
    assert env.config.layout == str(path)
    _check_placed(env.world, str(path))


def _bad_layout(tmp_path):
    bad = tmp_path / "bad_site.toml"
    bad.write_text('[[obstacle]]\nkind = "wall"\nvertices = [[0.0, 0.0]]\n')
    return bad


@pytest.mark.parametrize(
    "make",
    [
        lambda layout: casn_marl.parallel_env(layout=layout),
        lambda layout: casn_marl.env(layout=layout),
        lambda layout: gymnasium.make(ENV_ID, layout=layout),
        lambda layout: CASNEnv(2, layout=layout),
    ],
    ids=["parallel_env", "env", "gym", "CASNEnv"],
)
def test_a_bad_layout_is_refused_naming_layout_and_the_file(make, tmp_path):
    with pytest.raises(ValueError, match=r"^layout: 'no_such_site' is neither a shipped"):
        make("no_such_site")
    bad = _bad_layout(tmp_path)
    with pytest.raises(ValueError, match=rf"^layout: {bad}: obstacle\[0\]\.vertices"):
        make(str(bad))
    with pytest.raises(ValueError, match=r"^layout: expected a layout name"):
        make(3)
