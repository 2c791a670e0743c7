"""The "orca" and "rvo2" human policies around the same static obstacles, in the world."""

from __future__ import annotations

import pytest
import torch
from site_helpers import obstacle_gap, whole_episodes

from casn_marl import CrowdConfig, CrowdWorld
from casn_marl.humans import ORCAPolicy, make_human_policy


def rect(x0, y0, x1, y1):
    return [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]


# Inside the 4 m spawn circle, where the crossing workers meet: a column at the centre, two
# smaller ones, an L-shaped (non-convex) block and a free wall segment.
SITE = [
    rect(-0.3, -0.3, 0.3, 0.3),
    rect(1.2, 0.8, 1.6, 1.2),
    rect(-1.6, -1.4, -1.2, -1.0),
    [(0.8, -2.2), (2.0, -2.2), (2.0, -1.9), (1.2, -1.9), (1.2, -1.2), (0.8, -1.2)],
    [(-2.2, 1.2), (-1.0, 2.3)],
]


def _episodes(policy, visible, steps=110):
    """Three whole episodes (the robot stands still until the timeout): the workers'
    positions at every step ``[T, B, N, 2]`` and the world."""
    world = CrowdWorld(
        batch_size=3, n_humans=[5, 10], human_policy=policy, humans_see_robot=visible
    )
    return whole_episodes(world, torch.tensor([1000, 1001, 1002]), steps), world


@pytest.mark.parametrize("visible", [False, True])
def test_orca_and_rvo2_episodes_around_obstacles_agree(visible):
    pytest.importorskip("pyrvo")
    config = CrowdConfig(humans_see_robot=visible, n_humans=[5, 10])
    ours, world = _episodes(make_human_policy("orca", config, obstacles=SITE), visible)
    ref, _ = _episodes(make_human_policy("rvo2", config, obstacles=SITE), visible)
    assert ours.shape == ref.shape and ours.shape[0] > 60  # whole episodes, to the timeout
    assert bool(world.done.all())
    worst = float((ours - ref).abs().amax())
    print(f"\n{ours.shape[0] - 1} steps, max |dx| orca vs rvo2 {worst:.3g} m")
    assert worst <= 1e-4
    # The obstacles were in play: workers came near them, never into them, and walked
    # otherwise than in the open.
    active = world.active[None].expand(ours.shape[0], -1, -1)
    gap = obstacle_gap(SITE, ours[active], world.radius[None].expand_as(active)[active])
    assert -1e-3 < float(gap.min()) < 0.1
    open_pos, _ = _episodes("orca", visible)
    assert float((open_pos - ours).abs().amax()) > 0.5


def test_obstacle_policies_name_bad_polygons_and_keep_the_open_solver():
    with pytest.raises(ValueError, match=r"obstacles\[1\]: expected at least 2 vertices"):
        ORCAPolicy(obstacles=[rect(0, 0, 1, 1), [(0, 0)]])
    with pytest.raises(ValueError, match="obstacles: expected a list of polygons"):
        ORCAPolicy(obstacles="corridor")
    with pytest.raises(ValueError, match="compile: the compiled ORCA has no obstacles"):
        ORCAPolicy(obstacles=SITE, compile=True)
    # No obstacles (None or empty) is today's policy, bit for bit.
    for empty in (None, []):
        policy = ORCAPolicy(obstacles=empty)
        assert policy.obstacle_set(torch.float32, "cpu") is None
    config = CrowdConfig(n_humans=6)
    worlds = [
        CrowdWorld(config, 2, human_policy=p) for p in ("orca", ORCAPolicy(config, obstacles=[]))
    ]
    for w in worlds:
        w.reset(torch.tensor([3, 4]))
        for _ in range(5):
            w.step(torch.zeros(2, dtype=torch.int64))
    assert torch.equal(worlds[0].position, worlds[1].position)


def test_rvo2_policy_names_bad_polygons():
    pytest.importorskip("pyrvo")
    with pytest.raises(ValueError, match=r"obstacles\[0\]: vertices 0 and 1 coincide"):
        make_human_policy("rvo2", None, obstacles=[[(0, 0), (0, 0), (1, 1)]])
