"""``robot_action_mask_zones``: the action mask also leaves out the actions whose step
enters a work zone, where some allowed action keeps out of every one. The shield is the
metrics' own rule (a taken allowed action never violates), its pruning of far bodies
changes no bit, it only ever narrows the collision mask, and it needs that mask."""

from __future__ import annotations

import pytest
import torch

from casn_marl.config import CrowdConfig
from casn_marl.world import CrowdWorld
from casn_marl.world.rules import world_step
from casn_marl.world.safety import safe_actions, zone_free


def _worlds(layout, b=48, seed=0, **kwargs):
    """The same envs with the collision mask alone and with the zone shield."""
    worlds = []
    for shield in (False, True):
        cfg = CrowdConfig(n_humans=10, layout=layout, robot_action_mask=True,
                          robot_action_mask_zones=shield, **kwargs)  # fmt: skip
        world = CrowdWorld(cfg, b)
        world.reset(torch.arange(b) + 1000 * seed)
        worlds.append(world)
    return worlds


def _keep_playing(worlds, g):
    """Reset the ended envs of ``worlds`` (which play the same episodes) to new seeds."""
    done = worlds[0].done.nonzero().squeeze(1)
    if len(done):
        seeds = torch.randint(10**6, (len(done),), generator=g)
        for world in worlds:
            world.reset(seeds, done)


@pytest.mark.parametrize(
    "layout, kwargs",
    [("open", {}), ("corridor", {}), ("site", {}),
     ("corridor", {"robot_action_mask_steps": 2, "robot_action_mask_prediction": "policy"})],
)  # fmt: skip
def test_an_allowed_action_never_enters_a_zone_where_one_could_keep_out(layout, kwargs):
    """Actions drawn among the shield's: wherever some collision-free action keeps out of
    every zone (a worker's or a vehicle's), the step violates none, and the shield's mask
    is the collision mask narrowed to those actions; elsewhere it is the collision mask."""
    plain, shielded = _worlds(layout, **kwargs)
    g = torch.Generator().manual_seed(1)
    possible_steps = narrowed = 0
    for _ in range(60):
        collision_mask, mask = plain.action_mask(), shielded.action_mask()
        v, _ = shielded.candidate_actions()
        clear = collision_mask & zone_free(shielded.state(), v, shielded.zones, shielded.config)
        possible = clear.any(-1)
        assert torch.equal(mask[possible], clear[possible])
        assert torch.equal(mask[~possible], collision_mask[~possible])
        action = torch.multinomial(mask.float(), 1, generator=g)[:, 0]
        result = shielded.step(action)
        plain.step(action)
        violated = result.info["violation"].any(-1) | result.info["violation_equipment"]
        assert not bool((result.live & possible & violated).any())
        possible_steps += int((result.live & possible).sum())
        narrowed += int((mask != collision_mask).any(-1).sum())
        _keep_playing((plain, shielded), g)
        assert torch.equal(plain.robot_position, shielded.robot_position)
    assert possible_steps > 500 and narrowed > 20, (possible_steps, narrowed)


@pytest.mark.parametrize("layout", ["corridor", "site"])
def test_the_zone_check_is_the_steps_own_metric_for_every_action(layout):
    """``zone_free`` measures only the bodies within reach of their zone. Each of the 81
    actions taken by the world's own step (:func:`world_step`, its metrics) agrees: on a
    step that ends nothing, an action is zone-free exactly when the step counts no
    violation, a worker's or a vehicle's; a step onto the goal is zone-free."""
    _, world = _worlds(layout, b=64, seed=3)
    g = torch.Generator().manual_seed(2)
    cfg, b = world.config, world.batch_size
    ordinary_seen = inside_seen = 0
    for _ in range(12):
        v, _ = world.candidate_actions()
        state, coming = world.state(), world.worker_commands()
        free = zone_free(state, v, world.zones, cfg)  # [B, 81]
        for a in range(81):
            action = torch.full((b,), a, dtype=torch.long)
            step, metrics = world_step(state, action, coming, world.tables, cfg)
            timeout, collision, success = step.outcome
            violated = metrics["violation"].any(-1) | metrics["violation_equipment"]
            ordinary = ~(timeout | collision | success)
            assert torch.equal(free[ordinary, a], ~violated[ordinary])
            assert bool(free[success & ~timeout, a].all())
            ordinary_seen += int(ordinary.sum())
            inside_seen += int(violated.sum())
        world.step(torch.multinomial(safe_actions(state, v, cfg).float(), 1, generator=g)[:, 0])
        _keep_playing((world,), g)
    assert ordinary_seen > 10_000 and inside_seen > 500, (ordinary_seen, inside_seen)


def test_the_zone_shield_needs_the_action_mask():
    with pytest.raises(ValueError, match="robot_action_mask_zones: .*robot_action_mask=True"):
        CrowdConfig(robot_action_mask_zones=True)
    with pytest.raises(ValueError, match="robot_action_mask_zones"):
        CrowdConfig(robot_action_mask=True, robot_action_mask_zones="yes")
