"""``robot_action_mask_steps=2``: an allowed action leaves the robot some safe action on
the step after. With the human policy's own commands (``"policy"``) and no vehicles that
is exact: every step taken among the allowed actions is followed by a state where some
action does not collide. The pruning (envs out of two steps' reach, standing still tried
first) changes no bit against the plain composition of the step's rule."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from casn_marl import parallel_env
from casn_marl.config import CrowdConfig
from casn_marl.world import CrowdWorld
from casn_marl.world.decoding import candidate_velocities
from casn_marl.world.safety import _after_one_step, collision_free, safe_actions, safe_after


def _world(layout, prediction, b=64, n=10, seed=0, frame="world"):
    cfg = CrowdConfig(n_humans=n, layout=layout, robot_action_mask=True, action_frame=frame,
                      robot_action_mask_steps=2, robot_action_mask_prediction=prediction)  # fmt: skip
    world = CrowdWorld(cfg, b)
    world.reset(torch.arange(b) + 1000 * seed)
    return world


def _plain_two_steps(world):
    """The rule composed without pruning: every first-safe candidate of every env gets
    its second step over all 81 candidates. Returns ``(mask [B, 81], strict [B])``, where
    ``strict`` marks the envs in which some candidate passed both steps."""
    v, heading = world.candidate_actions()
    state, cfg = world.state(), world.config
    coming = world.worker_commands() if cfg.robot_action_mask_prediction == "policy" else None
    coming = state.velocity if coming is None else coming
    first = collision_free(state, v, cfg)
    env, act = first.nonzero(as_tuple=True)
    # safe_after without its stop-first pass: every candidate, directly.
    after = _after_one_step(state, env, v[env, act], heading[env, act], coming, cfg)
    second, _ = candidate_velocities(after, world.actions, cfg)
    onward = collision_free(after, second, cfg).any(-1)
    new = state.robot_position[env] + v[env, act] * cfg.time_step
    at_goal = torch.linalg.vector_norm(new - state.robot_goal[env], dim=-1)
    both = torch.zeros_like(first)
    both[env, act] = onward | (at_goal < state.robot_radius[env])
    strict = both.any(-1)
    mask = torch.where(strict[:, None], both, first)
    return mask | ~mask.any(-1, keepdim=True), strict


def _keep_playing(world, g):
    done = world.done.nonzero().squeeze(1)
    if len(done):
        world.reset(torch.randint(10**6, (len(done),), generator=g), done)


@pytest.mark.parametrize("layout", ["open", "corridor"])  # the room's robot meets few
def test_an_allowed_action_always_leaves_a_safe_next_step(layout):
    """With the policy's commands and no vehicles the second step is exact: after any
    allowed action of a strict mask, the next state has an action that does not collide,
    and the step itself never collides."""
    world = _world(layout, "policy", b=128, n=14)
    g = torch.Generator().manual_seed(4)
    checked = fewer = 0
    for _ in range(40):
        mask = world.action_mask()
        plain, strict = _plain_two_steps(world)
        assert torch.equal(mask, plain)
        one_step = safe_actions(world.state(), world.candidate_actions()[0], world.config)
        assert not (mask & ~one_step).any()  # a subset of the one-step mask
        fewer += int((mask != one_step).any(-1).sum())
        action = torch.multinomial(mask.float(), 1, generator=g)[:, 0]
        result = world.step(action)
        live = result.live & strict & ~world.done
        assert not result.info["collision"][result.live & strict].any()
        v, _ = world.candidate_actions()
        onward = collision_free(world.state(), v, world.config).any(-1)
        assert onward[live].all()
        checked += int(live.sum())
        _keep_playing(world, g)
    assert checked > 1000 and fewer > 20  # the second step masked actions the first allowed


@pytest.mark.parametrize("prediction", ["current", "policy"])
@pytest.mark.parametrize("layout", ["corridor", "site"])
def test_the_pruned_two_step_mask_equals_the_plain_rule(layout, prediction):
    world = _world(layout, prediction, b=48, n=12, seed=2, frame="goal")
    g = torch.Generator().manual_seed(5)
    for _ in range(20):
        plain, _ = _plain_two_steps(world)
        assert torch.equal(world.action_mask(), plain)
        world.step(torch.randint(81, (world.batch_size,), generator=g))
        _keep_playing(world, g)


def test_standing_still_first_gives_the_answer_of_every_candidate():
    """``safe_after``'s first pass (action 0 alone) changes nothing: the same ``[P]`` as
    trying every candidate, on states where standing still is and is not safe."""
    world = _world("corridor", "current", b=96, n=12, seed=7)
    g = torch.Generator().manual_seed(1)
    saw_stop_unsafe = False
    for _ in range(15):
        v, heading = world.candidate_actions()
        state, cfg = world.state(), world.config
        first = collision_free(state, v, cfg)
        env, act = first.nonzero(as_tuple=True)
        got = safe_after(state, env, act, v, heading, world.actions, state.velocity, cfg)
        after = _after_one_step(state, env, v[env, act], heading[env, act], state.velocity, cfg)
        every = collision_free(after, candidate_velocities(after, world.actions, cfg)[0], cfg)
        assert torch.equal(got, every.any(-1))
        saw_stop_unsafe |= bool((~every[:, 0]).any())
        world.step(torch.randint(81, (world.batch_size,), generator=g))
        _keep_playing(world, g)
    assert saw_stop_unsafe


def test_the_mask_settings_are_checked_by_name():
    with pytest.raises(ValueError, match="robot_action_mask_steps: expected at most 2"):
        CrowdConfig(robot_action_mask=True, robot_action_mask_steps=3)
    with pytest.raises(ValueError, match="robot_action_mask_steps"):
        CrowdConfig(robot_action_mask=True, robot_action_mask_steps=0)
    with pytest.raises(ValueError, match="robot_action_mask_prediction"):
        CrowdConfig(robot_action_mask=True, robot_action_mask_prediction="oracle")


def test_the_pettingzoo_view_observes_the_two_step_mask():
    env = parallel_env(n_humans=10, layout="corridor", robot_action_mask=True,
                       robot_action_mask_steps=2, robot_action_mask_prediction="policy")  # fmt: skip
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=3)
    for _ in range(40):
        if not env.agents:
            obs, _ = env.reset(seed=int(rng.integers(1000)))
        world = env.unwrapped.world
        mask = obs["robot_0"]["action_mask"]
        np.testing.assert_array_equal(mask, world.action_mask()[0].numpy())
        allowed = np.flatnonzero(mask)
        obs, *_ = env.step({"robot_0": int(rng.choice(allowed))})


def test_evaluate_policy_sets_world_fields_over_the_trained_world():
    """``evaluate_policy(world=...)``: the same weights in the two-step world, as the plain
    ``evaluate`` plays them there; a bad field is refused by name."""
    from casn_marl.evaluation import evaluate, evaluate_policy
    from casn_marl.robot_policies import resolve_policy

    two = {"robot_action_mask_steps": 2, "robot_action_mask_prediction": "policy"}
    policy = resolve_policy("pretrained:casn-site")
    _, got, _ = evaluate_policy(policy, 10, 16, layout="corridor", world=two)
    world = {**policy.trained_world(), **two, "layout": "corridor"}
    assert got == evaluate(policy, n_humans=10, episodes=16, first_seed=1000, **world).summary
    with pytest.raises(ValueError, match="robot_action_mask_steps"):
        evaluate_policy(policy, 10, 2, layout="corridor", world={"robot_action_mask_steps": 3})
