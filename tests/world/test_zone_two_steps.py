"""``robot_action_mask_zone_steps=2``: the zone shield prefers the zone-free actions after
which some step is zone-free and collision-free too. With the human policy's own
commands and no vehicles that is exact: a step taken among them enters no zone and
leaves the robot a zone-free, collision-free step. Its pruning (envs with no zone within
two steps' reach, standing still tried first) changes no bit against the plain
composition of the step's rules; it only ever narrows the one-step shield."""

from __future__ import annotations

import pytest
import torch

from casn_marl.config import CrowdConfig
from casn_marl.world import CrowdWorld
from casn_marl.world.decoding import candidate_velocities
from casn_marl.world.safety import (
    _after_one_step,
    collision_free,
    outside_zones_where_possible,
    safe_actions_two_steps,
    within_two_steps,
    zone_free,
)


def _world(layout, b=64, n=12, seed=0):
    cfg = CrowdConfig(n_humans=n, layout=layout, robot_action_mask=True,
                      robot_action_mask_steps=2, robot_action_mask_prediction="policy",
                      robot_action_mask_zones=True, robot_action_mask_zone_steps=2)  # fmt: skip
    world = CrowdWorld(cfg, b)
    world.reset(torch.arange(b) + 1000 * seed)
    return world


def _plain(world):
    """The shield composed without pruning: every zone-free allowed candidate of every env
    gets its second step over all 81 candidates. Returns ``(mask [B, 81], one-step shield
    [B, 81], strict [B])``, ``strict`` marking the envs where some candidate passed both."""
    v, heading = world.candidate_actions()
    state, cfg, zones = world.state(), world.config, world.zones
    coming = world.worker_commands()
    allowed = safe_actions_two_steps(state, v, heading, world.actions, cfg, coming)
    first = allowed & zone_free(state, v, zones, cfg)
    env, act = first.nonzero(as_tuple=True)
    after = _after_one_step(state, env, v[env, act], heading[env, act], coming, cfg)
    second, _ = candidate_velocities(after, world.actions, cfg)
    onward = (zone_free(after, second, zones, cfg) & collision_free(after, second, cfg)).any(-1)
    new = state.robot_position[env] + v[env, act] * cfg.time_step
    at_goal = torch.linalg.vector_norm(new - state.robot_goal[env], dim=-1)
    both = torch.zeros_like(first)
    both[env, act] = onward | (at_goal < state.robot_radius[env])
    strict = both.any(-1)
    one_step = outside_zones_where_possible(allowed, state, v, zones, cfg)
    return torch.where(strict[:, None], both, one_step), one_step, strict


def _keep_playing(world, g):
    done = world.done.nonzero().squeeze(1)
    if len(done):
        world.reset(torch.randint(10**6, (len(done),), generator=g), done)


@pytest.mark.parametrize("layout", ["open", "corridor"])
def test_an_allowed_action_leaves_a_zone_free_step_after_it(layout):
    """No vehicles, the policy's commands: after an allowed action of a strict mask, the
    step entered no zone and collided with nothing, and the next state has an action that
    does neither."""
    world = _world(layout, b=40, n=14)
    g = torch.Generator().manual_seed(5)
    checked = narrowed = 0
    for _ in range(24):
        mask = world.action_mask()
        plain, one_step, strict = _plain(world)
        assert torch.equal(mask, plain)
        assert not (mask & ~one_step).any()  # a subset of the one-step shield
        narrowed += int((mask != one_step).any(-1).sum())
        result = world.step(torch.multinomial(mask.float(), 1, generator=g)[:, 0])
        taken = result.live & strict
        violated = result.info["violation"].any(-1) | result.info["collision"]
        assert not bool(violated[taken].any())
        live = taken & ~world.done
        v, _ = world.candidate_actions()
        state, cfg = world.state(), world.config
        onward = (zone_free(state, v, world.zones, cfg) & collision_free(state, v, cfg)).any(-1)
        assert bool(onward[live].all())
        checked += int(live.sum())
        _keep_playing(world, g)
    assert checked > 500 and narrowed > 10, (checked, narrowed)


def test_the_pruning_changes_no_bit_on_the_site():
    """With walls and vehicles (whose second step is a prediction: they keep their
    velocities), the pruned shield is still the plain composition, bit for bit."""
    world = _world("site", b=48, n=10, seed=2)
    g = torch.Generator().manual_seed(6)
    narrowed = 0
    for _ in range(20):
        mask = world.action_mask()
        plain, one_step, _ = _plain(world)
        assert torch.equal(mask, plain)
        narrowed += int((mask != one_step).any(-1).sum())
        world.step(torch.multinomial(mask.float(), 1, generator=g)[:, 0])
        _keep_playing(world, g)
    assert narrowed > 5, narrowed


def test_the_pruning_reaches_as_far_as_the_zones():
    """An env counts as near when a body's zone, not only its disc, is within two steps'
    reach: a still worker 0.1 m beyond the reach of its disc but not of its zone."""
    world = _world("open", b=1, n=1)
    world.robot_position = torch.zeros(1, 2)
    world.velocity = torch.zeros(1, 1, 2)
    v, _ = world.candidate_actions()
    cfg, zone = world.config, world.zones[world.worker_type[0, 0]]
    reach = 2 * cfg.robot_v_pref * cfg.time_step  # a still worker: the robot's own reach
    gap = reach + 0.1
    assert float(zone) > 0.1
    world.position = torch.tensor([[[gap + cfg.robot_radius + float(world.radius[0, 0]), 0.0]]])
    state, still = world.state(), torch.zeros(1, 1, 2)
    assert not bool(within_two_steps(state, v, still, cfg)[0])
    assert bool(within_two_steps(state, v, still, cfg, world.zones)[0])


def test_the_two_step_zone_shield_needs_the_zone_shield():
    with pytest.raises(ValueError, match="robot_action_mask_zone_steps: .*zones=True"):
        CrowdConfig(robot_action_mask=True, robot_action_mask_zone_steps=2)
    with pytest.raises(ValueError, match="robot_action_mask_zone_steps"):
        CrowdConfig(robot_action_mask=True, robot_action_mask_zones=True,
                    robot_action_mask_zone_steps=3)  # fmt: skip
