"""``robot_action_mask``: the robot observes which of its 81 actions the next step lets it
take without a collision. The mask is the step's own outcome (every layout, both action
frames), its pruning of far bodies changes no bit, every view states its shape, and a
masked actor samples, clones and takes TRPO steps among the allowed actions only."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from pettingzoo.test import parallel_api_test
from torchrl.envs.utils import check_env_specs

from casn_marl import parallel_env
from casn_marl.algorithms.trpo import mean_kl
from casn_marl.config import CrowdConfig
from casn_marl.observations import robot_flat_dim
from casn_marl.torchrl import CASNEnv
from casn_marl.training.envs import actor_critic_for
from casn_marl.training.imitation import pretrain_policy_value
from casn_marl.world import CrowdWorld, step_outcomes
from casn_marl.world.rules import step_separations

LAYOUTS = ["open", "corridor", "room", "site"]


def _world(layout, frame="world", b=48, n=10, seed=0):
    cfg = CrowdConfig(n_humans=n, layout=layout, robot_action_mask=True, action_frame=frame)
    world = CrowdWorld(cfg, b)
    world.reset(torch.arange(b) + 1000 * seed)
    return world


@pytest.mark.parametrize("frame", ["world", "goal"])
@pytest.mark.parametrize("layout", LAYOUTS)
def test_a_step_collides_exactly_when_its_action_was_masked(layout, frame):
    """Random actions: where some action is allowed, the step collides iff the one taken
    was not (with a worker, an obstacle or a vehicle alike)."""
    world = _world(layout, frame)
    g = torch.Generator().manual_seed(1)
    masked_steps = collisions = 0
    for _ in range(60):
        mask = world.action_mask()
        action = torch.randint(81, (world.batch_size,), generator=g)
        allowed = mask.gather(1, action[:, None])[:, 0]
        informative = ~mask.all(1)
        result = world.step(action)
        live = result.live & informative
        collided = result.info["collision"]
        assert torch.equal(collided[live], ~allowed[live])
        masked_steps += int(live.sum())
        collisions += int((collided & live).sum())
        done = world.done.nonzero().squeeze(1)
        if len(done):  # keep every env playing
            world.reset(torch.randint(10**6, (len(done),), generator=g), done)
    assert masked_steps > 50 and collisions > 5  # the mask had work to do


@pytest.mark.parametrize("layout", LAYOUTS)
def test_the_pruned_mask_equals_the_steps_rule_on_every_body(layout):
    """``safe_actions`` checks only the bodies within the step's reach; the plain rule over
    every worker, segment and vehicle gives the same mask, bit for bit."""
    world = _world(layout, b=96, n=12, seed=3)
    g = torch.Generator().manual_seed(2)
    for _ in range(25):
        v, _ = world.candidate_actions()
        state = world.state().unsqueeze(1)
        separation, obstacles, equipment = step_separations(state, v, world.config.time_step)
        new_position = state.robot_position + v * world.config.time_step
        outcome = step_outcomes(state, separation, new_position, world.config, obstacles, equipment)
        plain = ~outcome.collision
        plain = plain | ~plain.any(-1, keepdim=True)
        assert torch.equal(world.action_mask(), plain)
        world.step(torch.randint(81, (world.batch_size,), generator=g))
        done = world.done.nonzero().squeeze(1)
        if len(done):
            world.reset(torch.randint(10**6, (len(done),), generator=g), done)


def test_the_mask_needs_discrete_actions():
    with pytest.raises(ValueError, match="robot_action_mask: .*robot_action='discrete'"):
        CrowdConfig(robot_action="continuous", robot_action_mask=True)


@pytest.mark.parametrize("mode", ["dict", "flat"])
def test_casn_env_specs_and_outputs_carry_the_mask(mode):
    env = CASNEnv(4, n_humans=6, layout="site", robot_action_mask=True,
                  observation_mode=mode, seed=0)  # fmt: skip
    check_env_specs(env)
    td = env.reset()
    if mode == "flat":
        plain = CASNEnv(4, n_humans=6, layout="site", observation_mode=mode, seed=0)
        width = robot_flat_dim(env.config, obstacles=True, equipment=2)
        assert width == robot_flat_dim(plain.config, obstacles=True, equipment=2) + 81
        assert td["robot", "observation"].shape == (4, 1, width)
        # The mask is the flat vector's last 81 entries, as 0.0 / 1.0.
        mask = env.world.action_mask()
        assert torch.equal(td["robot", "observation"][:, 0, -81:], mask.float())
    else:
        spec = env.observation_spec["robot", "observation", "action_mask"]
        assert spec.shape == (4, 1, 81) and spec.dtype == torch.bool
        assert torch.equal(td["robot", "observation", "action_mask"][:, 0], env.world.action_mask())


def test_pettingzoo_view_states_the_mask_and_passes_the_api_test():
    env = parallel_env(n_humans=4, layout="corridor", robot_action_mask=True)
    parallel_api_test(env, num_cycles=30)
    obs, _ = env.reset(seed=5)
    space = env.observation_space("robot_0")["action_mask"]
    assert space.shape == (81,) and space.dtype == np.int8
    assert obs["robot_0"]["action_mask"].dtype == np.int8
    np.testing.assert_array_equal(
        obs["robot_0"]["action_mask"], env.unwrapped.world.action_mask()[0].numpy()
    )


@pytest.mark.parametrize("layout", ["corridor", "site"])
def test_pettingzoo_masks_are_each_steps_outcome(layout):
    """The B = 1 view (its host step on a site): a masked action collides, an allowed one
    does not, over whole episodes of random actions."""
    env = parallel_env(n_humans=10, layout=layout, robot_action_mask=True)
    rng = np.random.default_rng(0)
    checked = 0
    for episode in range(4):
        obs, _ = env.reset(seed=episode)
        while env.agents:
            mask = obs["robot_0"]["action_mask"]
            action = int(rng.integers(81))
            obs, _, _, _, infos = env.step({"robot_0": action})
            if not mask.all():
                assert bool(infos["robot_0"]["collision"]) == (mask[action] == 0)
                checked += 1
    assert checked > 5


def test_a_masked_actor_samples_clones_and_steps_among_the_allowed_actions():
    env = CASNEnv(16, n_humans=10, layout="site", robot_action_mask=True, seed=4)
    actor, _ = actor_critic_for(env)
    with torch.no_grad():
        rollout = env.rollout(40, actor, break_when_any_done=False)
    mask = rollout["robot", "observation", "action_mask"]
    action = rollout["robot", "action"]
    assert not mask.all()  # some actions were masked
    assert mask.gather(-1, action[..., None]).all()
    assert torch.isfinite(rollout["robot", "action_log_prob"]).all()
    # TRPO's KL between a masked policy and itself: 0, not NaN from the masked actions.
    batch = rollout.reshape(-1)
    dist = actor.get_dist(batch)
    assert mean_kl(dist, dist).item() == 0.0
    # Cloning a demonstration whose action is masked: a finite loss from the others.
    demos = batch.select(("robot", "observation"), ("robot", "action")).clone()
    masked = (~demos["robot", "observation", "action_mask"][:, 0]).float().argmax(-1)
    has_masked = ~demos["robot", "observation", "action_mask"][:, 0].all(-1)
    demos["robot", "action"][has_masked, 0] = masked[has_masked]
    assert has_masked.any()
    losses = pretrain_policy_value(actor, None, demos, epochs=1, lr=1e-3, batch_size=64, seed=0)
    assert all(np.isfinite(losses))


def test_a_masked_q_actor_and_its_exploration_pick_allowed_actions():
    from tensordict.nn import TensorDictSequential
    from torchrl.modules import EGreedyModule

    from casn_marl.models import make_qvalue_actor

    env = CASNEnv(16, n_humans=10, layout="site", robot_action_mask=True, seed=6)
    greedy = make_qvalue_actor(env.full_action_spec_unbatched, action_mask=True)
    key = ("robot", "observation", "action_mask")
    explore = EGreedyModule(env.full_action_spec["robot", "action"], eps_init=1.0, eps_end=1.0,
                            action_key=("robot", "action"), action_mask_key=key)  # fmt: skip
    for policy in (greedy, TensorDictSequential(greedy, explore)):
        with torch.no_grad():
            rollout = env.rollout(30, policy, break_when_any_done=False)
        assert not rollout[key].all()
        assert rollout[key].gather(-1, rollout["robot", "action"][..., None]).all()


def test_the_shipped_site_model_needs_and_names_its_mask():
    from casn_marl.evaluation import evaluate
    from casn_marl.robot_policies import resolve_policy
    from casn_marl.training.loading import load_config

    policy = resolve_policy("pretrained:casn-site")
    assert policy.world_config()["robot_action_mask"] is True
    # It trained, and plays, with the two-step mask and the zone shield of its trainer file.
    trained = load_config("trainers/casn-site.toml").env.world
    for key in (
        "robot_action_mask_steps",
        "robot_action_mask_prediction",
        "robot_action_mask_zones",
    ):
        assert policy.trained_world()[key] == trained[key], key
    res = evaluate(policy, n_humans=4, episodes=2, layout="site", **policy.world_config())
    assert res.summary["episodes"] == 2
    plain = dict(policy.world_config(), robot_action_mask=False)
    with pytest.raises(ValueError, match="casn-site.*robot_action_mask=True"):
        evaluate(policy, n_humans=4, episodes=2, layout="site", **plain)
    # An open-world model needs no mask.
    assert resolve_policy("pretrained:casn-trpo").world_config()["robot_action_mask"] is False
