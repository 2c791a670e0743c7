"""After a partial reset, ``CASNEnv`` computes the robot's observation only for the reset
envs and keeps the others' rows (``casn_marl.torchrl.observation_carry``), and the world
keeps the human policy's answer for the envs a reset leaves alone. Both are speed only:
every output equals the observation computed afresh from the world, bit for bit."""

from __future__ import annotations

import pytest
import torch

from casn_marl.torchrl import CASNEnv

TWO_STEPS = {"robot_action_mask_steps": 2, "robot_action_mask_prediction": "policy"}
SHIELD = {**TWO_STEPS, "robot_action_mask_zones": True, "robot_action_mask_zone_steps": 2}


def _env(layout, b=48, **world):
    env = CASNEnv(b, n_humans=8, layout=layout, robot_action_mask=True, time_limit=4.0, **world)
    env.set_seed(3)
    return env


def _fresh_observation(world) -> dict:
    """Every env's observation from nothing kept: the policy's answer recomputed too."""
    world._policy_memo.clear()
    return world.robot_observation()


def _assert_output_is_fresh(td, world):
    for key, value in _fresh_observation(world).items():
        assert torch.equal(td["robot", "observation", key][:, 0], value), key


@pytest.mark.parametrize(
    ("layout", "world"),
    [("corridor", TWO_STEPS), ("site", TWO_STEPS), ("corridor", {}), ("site", SHIELD)],
)
def test_partial_resets_keep_the_other_envs_observation_exactly(layout, world, monkeypatch):
    import casn_marl.torchrl.casn_env as casn_env

    carried = []
    after_reset = casn_env.observation_after_reset
    monkeypatch.setattr(
        casn_env,
        "observation_after_reset",
        lambda w, kept, ids: carried.append(kept is not None) or after_reset(w, kept, ids),
    )
    env = _env(layout, **world)
    td = env.reset()
    for _ in range(40):
        td = env.rand_action(td)
        _, td = env.step_and_maybe_reset(td)
        _assert_output_is_fresh(td, env.world)
    assert sum(carried) >= 5  # partial resets took the carried path


def test_the_world_keeps_the_policy_answer_of_the_envs_a_reset_leaves():
    env = _env("corridor", **TWO_STEPS)
    world = env.world
    env.reset()
    world.policy_actions()  # kept for the coming step
    for first in range(0, 40, 8):
        world.reset(torch.arange(first + 1000, first + 1004), torch.arange(first, first + 4))
        kept = world._policy_memo.peek(world._policy_inputs(), world._policy_of())
        assert kept is not None  # carried, not dropped
        assert torch.equal(kept, world._call_policy())


def test_a_kept_observation_stands_only_while_the_world_is_unchanged():
    from casn_marl.torchrl.observation_carry import keep_observation, kept_observation

    world = _env("corridor", **TWO_STEPS).world
    world.reset(torch.arange(48))
    some = torch.tensor([1, 5])
    kept = keep_observation(world, world.robot_observation())
    assert kept_observation(world, kept, some) is kept[0]
    assert kept_observation(world, kept, torch.arange(48)) is None  # every env: afresh
    world.position[:, 0] += 0.05  # an edit outside the env's calls
    assert kept_observation(world, kept, some) is None
    kept = keep_observation(world, world.robot_observation())
    kept[0]["workers"][0] = 0.0  # the kept tensors edited
    assert kept_observation(world, kept, some) is None
    kept = keep_observation(world, world.robot_observation())
    world.config = world.config.replace(time_limit=5.0)
    assert kept_observation(world, kept, some) is None
